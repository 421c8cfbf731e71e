//! Moving a spec's text to another folder without changing what it means: the relative paths it
//! holds (which resolve against the spec's own folder) become absolute paths under the folder
//! they were written for. The dashboard saves a pasted spec in a folder of its own inside the
//! queue, while the user wrote its paths relative to `--specs-root`. Pure: no I/O.

use std::path::{Path, PathBuf};

use toml_edit::{DocumentMut, Item, Value};

use super::overrides::{Override, Segment};

/// Every key whose value is a path relative to the spec's folder.
pub const PATH_KEYS: &[&[&str]] = &[
    &["job", "output_dir"],
    &["scene", "path"],
    &["camera", "cameras_json", "path"],
    &["camera", "transforms_json", "path"],
    &["camera", "nerfstudio", "path"],
];

/// The spec text with each relative path of [`PATH_KEYS`] made absolute under `base`, and the
/// output folder written out when the text leaves it to its default (`out`, beside the spec),
/// so it lands under `base` too. Comments and layout are kept. Text that is not TOML is
/// returned as it is: parsing it again gives the user the located error.
pub fn absolute_paths(text: &str, base: &Path) -> String {
    let Ok(mut doc) = text.parse::<DocumentMut>() else { return text.to_string() };
    for key in PATH_KEYS {
        let Some(item) = lookup(doc.as_item_mut(), key) else { continue };
        if let Some(Value::String(s)) = item.as_value() {
            if let Some(abs) = absolute(s.value(), base) {
                let mut v = Value::from(abs.display().to_string());
                *v.decor_mut() = s.decor().clone();
                *item = Item::Value(v);
            }
        }
    }
    // `job.output_dir` unset: the default is relative to the spec's folder.
    if let Some(job) = doc.get_mut("job").and_then(Item::as_table_like_mut) {
        if job.get("output_dir").is_none() {
            let out = base.join(super::default_output_dir());
            job.insert("output_dir", toml_edit::value(out.display().to_string()));
        }
    }
    doc.to_string()
}

/// `o` with its value made absolute under `base` when it sets one of [`PATH_KEYS`] to a
/// relative path; otherwise `o` itself.
pub fn absolute_override(o: &Override, base: &Path) -> Override {
    let keys: Vec<&str> = o
        .path()
        .iter()
        .map(|s| match s {
            Segment::Key(k) => k.as_str(),
            Segment::Index(_) => "",
        })
        .collect();
    if !PATH_KEYS.contains(&keys.as_slice()) {
        return o.clone();
    }
    let Ok(Value::String(s)) = o.value_text().parse::<Value>() else { return o.clone() };
    match absolute(s.value(), base) {
        Some(abs) => {
            let value = Value::from(abs.display().to_string()).to_string();
            Override::parse(&format!("{}={}", keys.join("."), value.trim()))
                .unwrap_or_else(|_| o.clone())
        }
        None => o.clone(),
    }
}

fn absolute(path: &str, base: &Path) -> Option<PathBuf> {
    let p = Path::new(path);
    (!path.is_empty() && p.is_relative()).then(|| base.join(p))
}

fn lookup<'a>(mut item: &'a mut Item, key: &[&str]) -> Option<&'a mut Item> {
    for k in key {
        item = item.as_table_like_mut()?.get_mut(k)?;
    }
    Some(item)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_paths_become_absolute_and_the_rest_is_kept() {
        let text = "# a comment\n[job]\nname = \"j\"\n\n[scene]\npath = \"scenes/a.ply\"  # the scene\n\
                    [camera.cameras_json]\npath = \"/abs/cameras.json\"\n";
        let out = absolute_paths(text, Path::new("/base"));
        let spec = crate::spec::parse(&out, "x.toml").unwrap();
        assert_eq!(spec.scene.path.as_deref(), Some(Path::new("/base/scenes/a.ply")));
        assert_eq!(spec.job.output_dir, Path::new("/base/out"));
        assert!(out.contains("# a comment") && out.contains("# the scene"), "{out}");
        assert!(out.contains("path = \"/abs/cameras.json\""), "absolute paths stay: {out}");
        let written = "[job]\nname = \"j\"\noutput_dir = \"../o\"\n[scene]\nbuiltin = \"ball\"\n";
        let spec = crate::spec::parse(&absolute_paths(written, Path::new("/b/c")), "x").unwrap();
        assert_eq!(spec.job.output_dir, Path::new("/b/c/../o"));
        assert_eq!(absolute_paths("[job\n", Path::new("/b")), "[job\n", "not TOML: unchanged");
    }

    #[test]
    fn path_overrides_are_made_absolute_and_others_are_not() {
        let o = Override::parse("scene.path=scenes/b.ply").unwrap();
        assert_eq!(
            absolute_override(&o, Path::new("/base")).arg(),
            "scene.path=\"/base/scenes/b.ply\""
        );
        let o = Override::parse("output.frames=5").unwrap();
        assert_eq!(absolute_override(&o, Path::new("/base")).arg(), "output.frames=5");
        let o = Override::parse("scene.path=/x.ply").unwrap();
        assert_eq!(absolute_override(&o, Path::new("/base")).arg(), "scene.path=/x.ply");
    }
}
