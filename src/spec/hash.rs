//! A stable content hash of a resolved spec.

use sha2::{Digest, Sha256};

use super::{Backend, JobSpec};

/// SHA-256 (hex) of the resolved spec's canonical JSON: field order is the struct's, defaults are
/// filled in, so comments, formatting, key order and spelled-out defaults do not change it. The
/// backends are left out (set to one fixed value before hashing, `cpu`, the value hashes were
/// first taken with): where a job runs is not what it is.
pub fn content_hash(spec: &JobSpec) -> String {
    let mut spec = spec.clone();
    spec.render.backend = Backend::Cpu;
    if let Some(sim) = spec.simulation.as_mut() {
        sim.backend = Backend::Cpu;
    }
    let canonical = serde_json::to_vec(&spec).unwrap_or_default();
    hex(&Sha256::digest(&canonical))
}

/// Lower-case hex of bytes.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::parse;

    fn hash(text: &str) -> String {
        content_hash(&parse(text, "job.toml").unwrap())
    }

    #[test]
    fn hash_ignores_formatting_order_and_spelled_out_defaults() {
        let a = hash(
            "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[output]\nframes = 10\nfps = 24.0\n",
        );
        let b = hash(
            "# comment\n[output]\nfps   = 24\nframes = 10\n\n[job]\nname='a'\noutput_dir = \"out\"\n\
             [scene]\nbuiltin = \"ball\"\n",
        );
        assert_eq!(a, b);
        assert_eq!(a.len(), 64);
    }

    #[test]
    fn hash_changes_with_any_value() {
        let a = hash("[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n");
        assert_ne!(a, hash("[job]\nname = \"b\"\n[scene]\nbuiltin = \"ball\"\n"));
        assert_ne!(
            a,
            hash(
                "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n[render]\nbackground = [1.0, 0.0, 0.0]\n"
            )
        );
        assert_ne!(a, hash("[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\nseed = 1\n"));
    }

    #[test]
    fn the_screen_filter_keys_change_the_hash_only_when_not_the_default() {
        let base = "[job]\nname = \"a\"\n[scene]\nbuiltin = \"ball\"\n";
        let a = hash(base);
        for (default, other) in
            [("antialiased = false", "antialiased = true"), ("dilation = 0.3", "dilation = 0.043")]
        {
            assert_eq!(a, hash(&format!("{base}[render]\n{default}\n")), "{default}");
            assert_ne!(a, hash(&format!("{base}[render]\n{other}\n")), "{other}");
        }
    }

    #[test]
    fn canonical_form_is_field_ordered_json() {
        // Changing the canonical form changes every job's identity: do it deliberately.
        let json = serde_json::to_string(
            &parse("[job]\nname = \"pinned\"\n[scene]\nbuiltin = \"ball\"\n", "x").unwrap(),
        )
        .unwrap();
        assert!(
            json.starts_with("{\"job\":{\"name\":\"pinned\",\"output_dir\":\"out\"},\"scene\":{"),
            "{json}"
        );
    }
}
