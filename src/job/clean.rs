//! `physsplat clean`: removes a job's output folder, or all of it but the video.
//!
//! Only a folder whose manifest names the same spec is cleaned (the check
//! [`OutputLayout::claim`](super::OutputLayout::claim) makes), only while no simulate or encode
//! stage of the job runs (their locks are taken for the whole removal), and only the entries a
//! job writes. Symbolic links are removed as links: nothing outside the job folder is touched.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use super::error::JobError;
use super::manifest::{Manifest, Stage};
use super::output::OutputLayout;
use crate::atomic_file::partial_path;

/// One removed entry of the job folder and the bytes of the files it held.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Removed {
    pub path: PathBuf,
    pub bytes: u64,
}

/// What [`clean`] did.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct CleanReport {
    /// The entries removed, in the order they went.
    pub removed: Vec<Removed>,
    /// Whether the job folder itself was removed (it stays when it holds the kept video or
    /// entries no job writes, which are left alone).
    pub folder_removed: bool,
    /// Entries left in the folder that are not the job's.
    pub left: Vec<PathBuf>,
}

impl CleanReport {
    pub fn bytes(&self) -> u64 {
        self.removed.iter().map(|r| r.bytes).sum()
    }
}

/// The names of the entries a job writes in its folder, besides the partial files of each.
fn job_entries(layout: &OutputLayout) -> Vec<PathBuf> {
    let mut entries = vec![
        layout.sim_dir.clone(),
        layout.frames_dir.clone(),
        layout.logs_dir.clone(),
        layout.video.clone(),
        layout.resolved_spec.clone(),
        layout.manifest.clone(),
    ];
    let partials: Vec<PathBuf> = entries.iter().map(|p| partial_path(p)).collect();
    entries.extend(partials);
    entries
}

/// Removes the outputs of the job whose spec hash is `spec_hash` from `layout`'s folder, the
/// video too unless `keep_video`. A folder that does not exist is nothing to clean.
pub fn clean(
    layout: &OutputLayout,
    spec_hash: &str,
    keep_video: bool,
) -> Result<CleanReport, JobError> {
    let dir = &layout.job_dir;
    match fs::symlink_metadata(dir) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(CleanReport::default()),
        Err(e) => return Err(JobError::io("read", dir, e)),
        Ok(m) if !m.is_dir() => {
            let why = if m.is_symlink() { "is a symbolic link" } else { "is not a folder" };
            return Err(JobError::NotAJobFolder { dir: dir.clone(), why });
        }
        Ok(_) => {}
    }
    let manifest = Manifest::read(&layout.manifest).ok_or_else(|| JobError::NotAJobFolder {
        dir: dir.clone(),
        why: "holds no readable `manifest.json`",
    })?;
    if manifest.spec_hash != spec_hash {
        return Err(JobError::CleanOtherJob {
            dir: dir.clone(),
            found: manifest.spec_hash,
            this: spec_hash.to_string(),
        });
    }
    // Held until the end: a stage that starts meanwhile finds the lock taken and waits its turn.
    let mut locks = Vec::new();
    let mut lock_files = Vec::new();
    for stage in [Stage::Simulate, Stage::Encode] {
        let path = dir.join(format!(".{stage}.lock"));
        match crate::lock::FileLock::try_acquire(&path) {
            Ok(Some(lock)) => locks.push(lock),
            Ok(None) => return Err(JobError::StageRunning { stage, dir: dir.clone() }),
            Err(e) => return Err(JobError::io("lock", path, e)),
        }
        lock_files.push(path);
    }
    let manifest_lock = super::ManifestFile::lock(&layout.manifest)?;
    lock_files.push(layout.manifest.with_file_name(".manifest.lock"));
    lock_files.extend([&layout.sim_dir, &layout.frames_dir].map(|d| super::output::stamp_lock(d)));

    let mut report = CleanReport::default();
    for path in job_entries(layout) {
        if keep_video && path == layout.video {
            continue;
        }
        if let Some(bytes) = remove_tree(&path)? {
            report.removed.push(Removed { path, bytes });
        }
    }
    drop(manifest_lock);
    drop(locks);
    for path in lock_files {
        remove_tree(&path)?;
    }
    let mut left: Vec<PathBuf> = fs::read_dir(dir)
        .map_err(|e| JobError::io("read", dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    left.sort();
    if left.is_empty() {
        fs::remove_dir(dir).map_err(|e| JobError::io("remove", dir, e))?;
        report.folder_removed = true;
    } else {
        report.left = left.into_iter().filter(|p| !(keep_video && *p == layout.video)).collect();
    }
    Ok(report)
}

/// Removes `path` (a folder with all it holds, a file, or a link without what it points to),
/// returning the bytes of the files removed, or `None` when there was nothing.
pub(crate) fn remove_tree(path: &Path) -> Result<Option<u64>, JobError> {
    let meta = match fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(JobError::io("read", path, e)),
    };
    if !meta.is_dir() {
        // A file, or a link (removed itself, never what it points to).
        fs::remove_file(path).map_err(|e| JobError::io("remove", path, e))?;
        return Ok(Some(if meta.is_file() { meta.len() } else { 0 }));
    }
    let mut bytes = 0;
    for entry in fs::read_dir(path).map_err(|e| JobError::io("read", path, e))? {
        let entry = entry.map_err(|e| JobError::io("read", path, e))?;
        bytes += remove_tree(&entry.path())?.unwrap_or(0);
    }
    fs::remove_dir(path).map_err(|e| JobError::io("remove", path, e))?;
    Ok(Some(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout(tmp: &Path) -> OutputLayout {
        let layout = OutputLayout::new(&tmp.join("out"), "job");
        layout.claim("hash", true).unwrap();
        let manifest = serde_json::json!({
            "physsplat_version": "0", "job": "job", "spec_hash": "hash", "inputs_hash": "i",
            "scene": "s", "gaussians": 1, "gaussians_dropped": 0, "frames": 1, "width": 1, "height": 1, "fps": 1.0,
            "simulated": true, "stages": {}
        });
        fs::write(&layout.manifest, manifest.to_string()).unwrap();
        fs::write(layout.sim_dir.join("seg-00000-00000.mcap"), [0u8; 100]).unwrap();
        fs::write(layout.frames_dir.join("00000.png"), [0u8; 10]).unwrap();
        fs::write(&layout.video, [0u8; 7]).unwrap();
        layout
    }

    #[test]
    fn a_job_folder_is_removed_and_links_out_of_it_are_not_followed() {
        let tmp = tempfile::tempdir().unwrap();
        let layout = layout(tmp.path());
        let outside = tmp.path().join("precious");
        fs::create_dir(&outside).unwrap();
        fs::write(outside.join("keep.txt"), b"mine").unwrap();
        std::os::unix::fs::symlink(&outside, layout.frames_dir.join("link")).unwrap();
        std::os::unix::fs::symlink(&outside, layout.logs_dir.join("run.jsonl")).unwrap();
        let manifest_bytes = fs::metadata(&layout.manifest).unwrap().len();

        let report = clean(&layout, "hash", false).unwrap();
        assert!(report.folder_removed, "{report:?}");
        assert!(!layout.job_dir.exists());
        assert_eq!(report.bytes(), 100 + 10 + 7 + manifest_bytes);
        assert_eq!(fs::read(outside.join("keep.txt")).unwrap(), b"mine");
        // Cleaning again finds nothing.
        assert_eq!(clean(&layout, "hash", false).unwrap(), CleanReport::default());
    }

    #[test]
    fn the_video_can_be_kept_and_other_entries_are_left_alone() {
        let tmp = tempfile::tempdir().unwrap();
        let layout = layout(tmp.path());
        fs::write(layout.job_dir.join("notes.txt"), b"n").unwrap();
        let report = clean(&layout, "hash", true).unwrap();
        assert!(!report.folder_removed);
        assert_eq!(report.left, [layout.job_dir.join("notes.txt")]);
        assert_eq!(fs::read(&layout.video).unwrap(), [0u8; 7]);
        assert!(!layout.sim_dir.exists() && !layout.manifest.exists());
    }

    #[test]
    fn a_folder_of_another_spec_or_of_no_job_or_in_use_is_refused() {
        use crate::exit::{Exit, ExitClass};
        let tmp = tempfile::tempdir().unwrap();
        let layout = layout(tmp.path());
        let e = clean(&layout, "other", false).unwrap_err();
        assert!(matches!(e, JobError::CleanOtherJob { .. }), "{e}");
        assert_eq!(e.exit(), Exit::InvalidSpec);
        let held =
            crate::lock::FileLock::try_acquire(&layout.job_dir.join(".simulate.lock")).unwrap();
        let e = clean(&layout, "hash", false).unwrap_err();
        assert!(matches!(e, JobError::StageRunning { stage: Stage::Simulate, .. }), "{e}");
        assert_eq!(e.exit(), Exit::Transient);
        drop(held);
        assert!(layout.sim_dir.exists(), "nothing is removed when refused");

        fs::remove_file(&layout.manifest).unwrap();
        let e = clean(&layout, "hash", false).unwrap_err();
        assert!(e.to_string().contains("holds no readable `manifest.json`"), "{e}");
        assert!(layout.sim_dir.exists());

        // A job folder that is a link to elsewhere is not followed.
        let elsewhere = tmp.path().join("elsewhere");
        fs::create_dir(&elsewhere).unwrap();
        fs::copy(layout.sim_dir.join("seg-00000-00000.mcap"), elsewhere.join("x")).unwrap();
        let linked = OutputLayout::new(&tmp.path().join("out"), "linked");
        std::os::unix::fs::symlink(&elsewhere, &linked.job_dir).unwrap();
        let e = clean(&linked, "hash", false).unwrap_err();
        assert!(e.to_string().contains("is a symbolic link"), "{e}");
        assert!(elsewhere.join("x").exists());
    }
}
