//! A spec submitted through the dashboard: checked as `physsplat submit` checks a file (its
//! errors located by line and column in the text as pasted), saved in the dashboard's own folder
//! inside the queue with its relative paths made absolute under `--specs-root` (where the user
//! wrote them for), then queued by `farm::submit_with`.

use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::farm::{self, Queue};
use crate::job::check;
use crate::spec::relocate::{absolute_override, absolute_paths};
use crate::spec::{self, Override, Overrides, SpecErrors};

/// The folder, inside the queue, that holds the specs submitted through the dashboard.
pub const SPECS_DIR: &str = "dashboard/specs";

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SubmitRequest {
    pub toml: String,
    #[serde(default)]
    pub file_name: Option<String>,
    /// `key.path=value` overrides, as `--set` takes them.
    #[serde(default)]
    pub set: Vec<String>,
    #[serde(default)]
    pub preview: bool,
    #[serde(default)]
    pub priority: i32,
}

#[derive(Debug, Clone, Serialize)]
pub struct SubmitResponse {
    pub ids: Vec<String>,
    pub spec: String,
    pub message: String,
}

/// One mistake, as `validate` prints it and located for the form.
#[derive(Debug, Clone, Serialize)]
pub struct ErrorView {
    pub message: String,
    pub line: Option<usize>,
    pub column: Option<usize>,
    pub text: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct SubmitError {
    pub error: String,
    pub errors: Vec<ErrorView>,
}

impl SubmitError {
    fn one(error: impl Into<String>) -> Self {
        let error = error.into();
        let text = format!("error: {error}");
        Self {
            errors: vec![ErrorView { message: error.clone(), line: None, column: None, text }],
            error,
        }
    }

    fn spec(errors: &SpecErrors) -> Self {
        let errors: Vec<ErrorView> = errors
            .0
            .iter()
            .map(|e| ErrorView {
                message: e.message.clone(),
                line: e.location.map(|l| l.line),
                column: e.location.map(|l| l.column),
                text: format!("error: {e}"),
            })
            .collect();
        Self { error: "the spec has errors".into(), errors }
    }
}

/// A name for the saved spec: the given file name's safe characters, ending in `.toml`.
pub fn safe_file_name(name: Option<&str>) -> String {
    let stem: String = name
        .unwrap_or("job.toml")
        .rsplit(['/', '\\'])
        .next()
        .unwrap_or("")
        .trim_end_matches(".toml")
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || matches!(c, '-' | '_') { c } else { '_' })
        .take(80)
        .collect();
    let stem = stem.trim_matches('_');
    format!("{}.toml", if stem.is_empty() { "job" } else { stem })
}

/// Checks, saves and queues `req`; `specs_root` is the folder its relative paths are relative to.
pub fn submit(
    queue: &Queue,
    specs_root: &Path,
    req: &SubmitRequest,
    now: u64,
) -> Result<SubmitResponse, SubmitError> {
    let name = safe_file_name(req.file_name.as_deref());
    let mut set = Vec::new();
    for arg in &req.set {
        let arg = arg.trim();
        if arg.is_empty() {
            continue;
        }
        set.push(Override::parse(arg).map_err(|e| SubmitError::one(format!("--set {arg}: {e}")))?);
    }
    let overrides = Overrides { set, preview: req.preview };
    // Located in the text as the user sees it in the form.
    spec::parse_with(&req.toml, &name, &overrides).map_err(|e| SubmitError::spec(&e))?;

    let relocated = Overrides {
        set: overrides.set.iter().map(|o| absolute_override(o, specs_root)).collect(),
        preview: overrides.preview,
    };
    let dir = queue.root().join(SPECS_DIR);
    fs::create_dir_all(&dir).map_err(|e| SubmitError::one(format!("`{}`: {e}", dir.display())))?;
    let path = unused_path(&dir, &farm::time::id_stamp(now), &name);
    crate::atomic_file::write(&path, absolute_paths(&req.toml, specs_root).as_bytes())
        .map_err(|e| SubmitError::one(format!("`{}`: {e}", path.display())))?;
    let queued = check_saved(&path, &relocated).and_then(|()| {
        farm::submit_with(queue, &path, None, req.priority, now, &relocated).map_err(|e| match e {
            farm::FarmError::Spec(errors) => SubmitError::spec(&errors),
            e => SubmitError::one(e.to_string()),
        })
    });
    match queued {
        Ok(s) => {
            let mut message = format!("queued {} ({})", s.record.id, s.record.name);
            if !s.same_output.is_empty() {
                message.push_str(&format!(
                    "; unfinished jobs write to the same folder: {}",
                    s.same_output.join(", ")
                ));
            }
            Ok(SubmitResponse { ids: vec![s.record.id], spec: path.display().to_string(), message })
        }
        Err(e) => {
            let _ = fs::remove_file(&path);
            Err(e)
        }
    }
}

/// What `validate` checks beyond the text: the inputs it names, the set-up, the output folder.
fn check_saved(path: &Path, overrides: &Overrides) -> Result<(), SubmitError> {
    check::check_file(path, None, overrides).map(|_| ()).map_err(|e| match e {
        crate::job::JobError::Spec(errors) => SubmitError::spec(&errors),
        e => SubmitError::one(e.to_string()),
    })
}

fn unused_path(dir: &Path, stamp: &str, name: &str) -> PathBuf {
    let first = dir.join(format!("{stamp}-{name}"));
    if !first.exists() {
        return first;
    }
    (1..).map(|i| dir.join(format!("{stamp}-{i}-{name}"))).find(|p| !p.exists()).unwrap_or(first)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saved_names_keep_only_safe_characters() {
        assert_eq!(safe_file_name(None), "job.toml");
        assert_eq!(safe_file_name(Some("jelly drop.toml")), "jelly_drop.toml");
        assert_eq!(safe_file_name(Some("../../etc/passwd")), "passwd.toml");
        assert_eq!(safe_file_name(Some("..")), "job.toml");
        assert_eq!(safe_file_name(Some("C:\\x\\a.toml")), "a.toml");
    }
}
