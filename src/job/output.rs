//! The job's output folder `OUT/<job>/`: `job.resolved.toml` (the spec with every default),
//! `manifest.json` (hashes, counts, each stage's status), `sim/` (MCAP segments, checkpoints and
//! the Gaussian map), `frames/NNNNN.png`, `video.mp4` and `logs/run.jsonl`. Every file appears
//! by atomic rename.

use std::fs;
use std::path::{Path, PathBuf};

use super::error::JobError;
use crate::atomic_file;
use crate::lock::FileLock;
use crate::spec::JobSpec;

/// The job's output paths.
#[derive(Debug, Clone)]
pub struct OutputLayout {
    pub job_dir: PathBuf,
    pub sim_dir: PathBuf,
    pub frames_dir: PathBuf,
    pub logs_dir: PathBuf,
    pub video: PathBuf,
    pub manifest: PathBuf,
    pub resolved_spec: PathBuf,
}

impl OutputLayout {
    pub fn new(out_root: &Path, job_name: &str) -> Self {
        let job_dir = out_root.join(job_name);
        Self {
            sim_dir: job_dir.join("sim"),
            frames_dir: job_dir.join("frames"),
            logs_dir: job_dir.join("logs"),
            video: job_dir.join("video.mp4"),
            manifest: job_dir.join("manifest.json"),
            resolved_spec: job_dir.join("job.resolved.toml"),
            job_dir,
        }
    }

    /// The layout of the job `spec` read from `spec_path`: under `out` when given, else under
    /// the spec's `job.output_dir` (relative to the spec's folder). `.` and `..` components are
    /// resolved lexically, so printed paths read as a user expects (`out/x`, not `jobs/../out/x`).
    pub fn for_spec(spec_path: &Path, spec: &JobSpec, out: Option<&Path>) -> Self {
        let base = spec_path.parent().map(Path::to_path_buf).unwrap_or_default();
        let root = match out {
            Some(out) => out.to_path_buf(),
            None => base.join(&spec.job.output_dir),
        };
        Self::new(&normalize(&root), &spec.job.name)
    }

    /// Makes the folder this spec's (its hash `spec_hash`) and creates its subfolders. A folder
    /// belongs to the spec that made it, as its manifest records: another spec under the same
    /// name would interleave its files with the first one's, so it is refused unless `fresh`.
    ///
    /// Partial files a crash left are not removed here: render frame ranges of one job may run
    /// at once, and one must not delete the file another is writing. Each is overwritten when
    /// its file is written again; `sim/` is cleaned by the simulate stage under its lock.
    pub fn claim(&self, spec_hash: &str, fresh: bool) -> Result<(), JobError> {
        if !fresh {
            let found = super::Manifest::read(&self.manifest);
            if let Some(found) = found.filter(|m| m.spec_hash != spec_hash) {
                return Err(JobError::FolderOfAnotherJob {
                    dir: self.job_dir.clone(),
                    found: found.spec_hash,
                    this: spec_hash.to_string(),
                });
            }
        }
        for d in [&self.job_dir, &self.sim_dir, &self.frames_dir, &self.logs_dir] {
            fs::create_dir_all(d).map_err(|e| super::check::folder_error(d, e))?;
        }
        Ok(())
    }
}

/// Removes `.` components and folds `name/..` pairs, without touching the file system (a `..`
/// that would climb above the start of a relative path is kept).
fn normalize(path: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => match out.components().next_back() {
                Some(Component::Normal(_)) => {
                    out.pop();
                }
                Some(Component::RootDir | Component::Prefix(_)) => {}
                _ => out.push(".."),
            },
            other => out.push(other),
        }
    }
    if out.as_os_str().is_empty() { PathBuf::from(".") } else { out }
}

/// Makes `dir` hold only files made from `inputs_hash`: when its `INPUTS` stamp names other
/// inputs, or `fresh`, the folder is emptied and stamped anew. Under a lock beside the folder, so
/// that render ranges starting at once on a new folder do not empty it under each other.
pub fn stamp_folder(dir: &Path, inputs_hash: &str, fresh: bool) -> Result<(), JobError> {
    let lock_path = stamp_lock(dir);
    if let Some(parent) = lock_path.parent() {
        fs::create_dir_all(parent).map_err(|e| JobError::io("create the folder", parent, e))?;
    }
    let _lock = FileLock::acquire(&lock_path).map_err(|e| JobError::io("lock", &lock_path, e))?;
    let stamp = dir.join("INPUTS");
    let previous = fs::read_to_string(&stamp).unwrap_or_default();
    if fresh || previous.trim() != inputs_hash {
        fs::remove_dir_all(dir).ok();
        fs::create_dir_all(dir).map_err(|e| JobError::io("create the folder", dir, e))?;
        write_file(&stamp, inputs_hash.as_bytes())?;
    }
    Ok(())
}

/// The lock [`stamp_folder`] holds for `dir`: `.NAME.lock` beside it.
pub fn stamp_lock(dir: &Path) -> PathBuf {
    let name = dir.file_name().map_or_else(|| "folder".into(), |n| n.to_string_lossy());
    dir.with_file_name(format!(".{name}.lock"))
}

/// Whether `dir`'s `INPUTS` stamp names `inputs_hash`.
pub fn stamped_with(dir: &Path, inputs_hash: &str) -> bool {
    fs::read_to_string(dir.join("INPUTS")).is_ok_and(|s| s.trim() == inputs_hash)
}

/// Writes `bytes` to `path` atomically.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), JobError> {
    atomic_file::write(path, bytes).map_err(|e| JobError::io("write", path, e))
}

#[cfg(test)]
mod tests {
    use super::normalize;
    use std::path::Path;

    #[test]
    fn paths_are_normalised_lexically() {
        assert_eq!(normalize(Path::new("jobs/../out")), Path::new("out"));
        assert_eq!(normalize(Path::new("./a/./b/../c")), Path::new("a/c"));
        assert_eq!(normalize(Path::new("../x/../../y")), Path::new("../../y"));
        assert_eq!(normalize(Path::new("/a/../../b")), Path::new("/b"));
        assert_eq!(normalize(Path::new("a/..")), Path::new("."));
    }
}
