//! Loading and saving scene files, chosen by extension.
//!
//! This is the only part of [`crate::scene`] that touches the file system. Loading does not
//! repair the scene; callers decide between [`super::repair::drop_invalid`] and a strict
//! [`super::repair::find_invalid`].

use std::ffi::OsString;
use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use super::ply::{self, PlyError};
use super::splat::{self, SplatError};
use super::{GaussianScene, InconsistentScene};

/// Extensions [`load_scene`] understands.
pub const SUPPORTED_EXTENSIONS: [&str; 2] = ["ply", "splat"];

/// Why a scene file cannot be loaded or saved; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("cannot read scene file `{}`: {source}", path.display())]
    Read { path: PathBuf, source: io::Error },
    #[error(
        "scene file `{}` is a folder; pass the PLY inside it (3DGS training writes \
         `point_cloud/iteration_<N>/point_cloud.ply`)",
        path.display()
    )]
    IsDirectory { path: PathBuf },
    #[error("scene file `{}` is not a valid 3DGS PLY: {source}", path.display())]
    Ply { path: PathBuf, source: PlyError },
    #[error("scene file `{}` is not a valid .splat file: {source}", path.display())]
    Splat { path: PathBuf, source: SplatError },
    #[error(
        "scene file `{}` has {}; supported scene formats are .ply (3DGS) and .splat",
        path.display(),
        describe_extension(extension.as_deref())
    )]
    UnsupportedExtension { path: PathBuf, extension: Option<String> },
    #[error("cannot save scene to `{}`: the scene is inconsistent ({reason})", path.display())]
    Inconsistent { path: PathBuf, reason: InconsistentScene },
    #[error("cannot write scene file `{}`: {source}", path.display())]
    Write { path: PathBuf, source: io::Error },
}

fn describe_extension(extension: Option<&str>) -> String {
    match extension {
        Some(e) => format!("the unsupported extension `.{e}`"),
        None => "no extension".to_string(),
    }
}

#[derive(Clone, Copy)]
enum Format {
    Ply,
    Splat,
}

fn format_of(path: &Path) -> Result<Format, SceneError> {
    let extension = path.extension().map(|e| e.to_string_lossy().into_owned());
    match extension.as_deref().map(str::to_ascii_lowercase).as_deref() {
        Some("ply") => Ok(Format::Ply),
        Some("splat") => Ok(Format::Splat),
        _ => Err(SceneError::UnsupportedExtension { path: path.to_path_buf(), extension }),
    }
}

/// Parses scene bytes already read from `path`, choosing the format by the path's extension.
/// For callers that also need the bytes (to hash them, say) without reading the file twice.
pub fn parse_scene(path: &Path, bytes: &[u8]) -> Result<GaussianScene, SceneError> {
    let path_buf = || path.to_path_buf();
    let scene = match format_of(path)? {
        Format::Ply => {
            let (scene, unread) = ply::parse_counting_unread(bytes)
                .map_err(|source| SceneError::Ply { path: path_buf(), source })?;
            if unread > 0 {
                tracing::warn!(
                    "{}: {unread} bytes after the {} Gaussians the header counts are ignored; if \
                     the file holds more Gaussians, its `element vertex` count is wrong",
                    path.display(),
                    scene.len()
                );
            }
            scene
        }
        Format::Splat => {
            splat::parse(bytes).map_err(|source| SceneError::Splat { path: path_buf(), source })?
        }
    };
    tracing::debug!(
        path = %path.display(),
        gaussians = scene.len(),
        sh_degree = scene.sh_degree,
        "parsed scene"
    );
    Ok(scene)
}

/// Reads a `.ply` or `.splat` scene file (extension matched case-insensitively).
pub fn load_scene(path: &Path) -> Result<GaussianScene, SceneError> {
    if path.is_dir() {
        return Err(SceneError::IsDirectory { path: path.to_path_buf() });
    }
    // Check the extension first so an unsupported file is not read at all.
    format_of(path)?;
    let bytes =
        fs::read(path).map_err(|source| SceneError::Read { path: path.to_path_buf(), source })?;
    parse_scene(path, &bytes)
}

/// Writes the scene as a 3DGS PLY atomically: to `<path>.tmp` in the same folder, synced, then
/// renamed over `path`, so readers never see a half-written file.
pub fn save_ply(path: &Path, scene: &GaussianScene) -> Result<(), SceneError> {
    scene
        .check_lengths()
        .map_err(|reason| SceneError::Inconsistent { path: path.to_path_buf(), reason })?;
    let bytes = ply::write(scene);
    let mut tmp_name: OsString = path.file_name().map(OsString::from).unwrap_or_default();
    tmp_name.push(".tmp");
    let tmp = path.with_file_name(tmp_name);
    let write_err = |source| SceneError::Write { path: path.to_path_buf(), source };
    let result = (|| -> io::Result<()> {
        let mut file = fs::File::create(&tmp)?;
        file.write_all(&bytes)?;
        file.sync_all()?;
        drop(file);
        fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        // Leave no stray temporary file behind; the original error is the one to report.
        let _ = fs::remove_file(&tmp);
        return Err(write_err(e));
    }
    // Syncing the folder makes the rename durable; not every platform allows it.
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
        && let Ok(d) = fs::File::open(dir)
    {
        let _ = d.sync_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::procedural::{Builtin, generate};

    #[test]
    fn save_then_load_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ball.ply");
        let scene = generate(Builtin::Ball, 200, 2, 5);
        save_ply(&path, &scene).unwrap();
        assert!(!dir.path().join("ball.ply.tmp").exists());
        assert_eq!(load_scene(&path).unwrap(), scene);
        // Overwriting works and upper-case extensions load too.
        let upper = dir.path().join("CUBE.PLY");
        save_ply(&upper, &generate(Builtin::Cube, 10, 0, 1)).unwrap();
        save_ply(&upper, &scene).unwrap();
        assert_eq!(load_scene(&upper).unwrap(), scene);
    }

    #[test]
    fn errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("x.ply");
        let err = load_scene(&missing).unwrap_err();
        assert!(matches!(err, SceneError::Read { .. }));
        let msg = err.to_string();
        assert!(
            msg.starts_with(&format!("cannot read scene file `{}`: ", missing.display())),
            "{msg}"
        );

        let bad = dir.path().join("bad.ply");
        fs::write(&bad, b"hello").unwrap();
        let msg = load_scene(&bad).unwrap_err().to_string();
        assert!(msg.contains("bad.ply` is not a valid 3DGS PLY: not a PLY file"), "{msg}");

        let splat = dir.path().join("s.splat");
        fs::write(&splat, [0u8; 33]).unwrap();
        assert!(matches!(load_scene(&splat), Err(SceneError::Splat { .. })));
        fs::write(&splat, [0u8; 64]).unwrap();
        assert_eq!(load_scene(&splat).unwrap().len(), 2);

        let obj = dir.path().join("mesh.obj");
        let msg = load_scene(&obj).unwrap_err().to_string();
        assert!(msg.contains("unsupported extension `.obj`") && msg.contains(".ply"), "{msg}");
        let msg = load_scene(&dir.path().join("noext")).unwrap_err().to_string();
        assert!(msg.contains("has no extension"), "{msg}");
        assert!(matches!(load_scene(dir.path()), Err(SceneError::IsDirectory { .. })));
        // Parsing bytes in hand dispatches the same way.
        assert_eq!(parse_scene(Path::new("a.SPLAT"), &[0u8; 32]).unwrap().len(), 1);
        assert!(matches!(
            parse_scene(Path::new("a.ply"), &[0u8; 32]),
            Err(SceneError::Ply { source: PlyError::NotPly, .. })
        ));
    }

    #[test]
    fn inconsistent_scene_is_not_saved() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.ply");
        let mut scene = generate(Builtin::Torus, 10, 1, 1);
        scene.opacity_logits.pop();
        let want = InconsistentScene::Length { array: "opacity", found: 9, expected: 10 };
        assert!(matches!(
            save_ply(&path, &scene),
            Err(SceneError::Inconsistent { reason, .. }) if reason == want
        ));
        assert!(!path.exists());
        let err =
            save_ply(&dir.path().join("no/such/dir/a.ply"), &generate(Builtin::Ball, 3, 0, 0));
        assert!(matches!(err, Err(SceneError::Write { .. })));
    }
}
