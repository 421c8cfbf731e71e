//! A benchmark dataset's operators and the hash of what training reads from it.
//!
//! These functions read the dataset folder (its file names, the training split's files); the rest
//! of the module is pure.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use super::lattice::op_of_file_name;
use super::report::REST;
use super::training::Shading;
use crate::exit::{Exit, ExitClass};
use crate::train::dataset::{self, DatasetError, parse_frame_paths, transforms_path};

/// What is wrong with a benchmark dataset.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputsError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(
        "`{}` has no lattice deformation to score: it needs lattice_<op>.json with \
         transforms_test_<op>.json for at least one op (e.g. bend){}",
        root.display(),
        if found.is_empty() { String::new() } else { format!("; it has {}", found.join(", ")) }
    )]
    NoOperators { root: PathBuf, found: Vec<String> },
    #[error(
        "`{}` has no operator `{op}`; it has {}",
        root.display(),
        available.join(", ")
    )]
    UnknownOperator { root: PathBuf, op: String, available: Vec<String> },
    #[error("cannot read `{}`: {message}", path.display())]
    Unreadable { path: PathBuf, message: String },
}

impl ExitClass for InputsError {
    fn exit(&self) -> Exit {
        match self {
            // A file that exists but cannot be read now may be readable on a retry.
            InputsError::Unreadable { .. } => Exit::Transient,
            _ => Exit::BadInput,
        }
    }
}

/// The deformation operators of a dataset: every `<op>` with both `lattice_<op>.json` and
/// `transforms_test_<op>.json`, except `rest`; `bend` and `twist` first, the others by name.
/// Also the names of lattice files left out for want of a test split, so the caller can say so.
pub fn operators(root: &Path) -> Result<(Vec<String>, Vec<String>), InputsError> {
    let entries = std::fs::read_dir(root).map_err(|e| {
        if root.exists() {
            InputsError::Unreadable { path: root.into(), message: e.to_string() }
        } else {
            DatasetError::FolderMissing { root: root.into() }.into()
        }
    })?;
    let mut names: Vec<String> =
        entries.filter_map(|e| e.ok()?.file_name().into_string().ok()).collect();
    names.sort();
    let mut ops = Vec::new();
    let mut unpaired = Vec::new();
    for name in &names {
        let Some(op) = op_of_file_name(name) else { continue };
        if op == REST {
            continue;
        }
        if transforms_path(root, &format!("test_{op}")).is_file() {
            ops.push(op.to_string());
        } else {
            unpaired.push(name.clone());
        }
    }
    ops.sort_by_key(|op| (op != "bend", op != "twist", op.clone()));
    if ops.is_empty() {
        return Err(InputsError::NoOperators { root: root.into(), found: unpaired });
    }
    Ok((ops, unpaired))
}

/// `wanted` (when given) checked against the dataset's operators, in the dataset's order.
pub fn select_operators(
    root: &Path,
    available: &[String],
    wanted: Option<&[String]>,
) -> Result<Vec<String>, InputsError> {
    let Some(wanted) = wanted else { return Ok(available.to_vec()) };
    for op in wanted {
        if !available.contains(op) {
            return Err(InputsError::UnknownOperator {
                root: root.into(),
                op: op.clone(),
                available: available.to_vec(),
            });
        }
    }
    Ok(available.iter().filter(|op| wanted.contains(op)).cloned().collect())
}

/// Frames in a split's transforms file (the views a split will score), read without the images.
pub fn frame_count(root: &Path, split: &str) -> Result<usize, InputsError> {
    let (path, bytes) = read_transforms(root, split)?;
    let text = String::from_utf8(bytes)
        .map_err(|e| InputsError::Unreadable { path: path.clone(), message: e.to_string() })?;
    Ok(parse_frame_paths(&path, &text)?.len())
}

/// The path and bytes of `transforms_<split>.json`; a missing file is the dataset error that
/// lists what the folder has.
fn read_transforms(root: &Path, split: &str) -> Result<(PathBuf, Vec<u8>), InputsError> {
    let path = transforms_path(root, split);
    match std::fs::read(&path) {
        Ok(bytes) => Ok((path, bytes)),
        Err(e) if path.exists() => Err(InputsError::Unreadable { path, message: e.to_string() }),
        Err(_) => Err(DatasetError::NoTransforms { path, available: Vec::new() }.into()),
    }
}

/// SHA-256 of what training reads from the dataset: `transforms_train.json` and every image it
/// names, each as its name relative to the root, its length and its bytes, in the file's order.
pub fn training_digest(root: &Path) -> Result<String, InputsError> {
    split_digest(root, "train")
}

/// SHA-256 of a split: `transforms_<split>.json` and every image it names (see
/// [`training_digest`]).
pub fn split_digest(root: &Path, split: &str) -> Result<String, InputsError> {
    let (path, text) = read_transforms(root, split)?;
    let mut hash = Sha256::new();
    let mut add = |name: &str, bytes: &[u8]| {
        hash.update((name.len() as u64).to_le_bytes());
        hash.update(name.as_bytes());
        hash.update((bytes.len() as u64).to_le_bytes());
        hash.update(bytes);
    };
    let file_name = format!("transforms_{split}.json");
    add(&file_name, &text);
    let json = String::from_utf8_lossy(&text);
    for (index, file_path) in parse_frame_paths(&path, &json)?.iter().enumerate() {
        let image = dataset::frame_image_path(root, file_path);
        let bytes = std::fs::read(&image).map_err(|_| DatasetError::MissingImage {
            transforms: path.clone(),
            index,
            file_path: file_path.clone(),
            image: image.clone(),
        })?;
        add(file_path, &bytes);
    }
    Ok(hex(&hash.finalize()))
}

/// SHA-256 of a file's bytes.
pub fn file_digest(path: &Path) -> Result<String, InputsError> {
    let bytes = std::fs::read(path)
        .map_err(|e| InputsError::Unreadable { path: path.into(), message: e.to_string() })?;
    Ok(hex(&Sha256::digest(&bytes)))
}

/// The hash of everything a trained scene depends on: the training files' digest, the training
/// options as text (every field), and the trainer's version.
pub fn scene_hash(training_digest: &str, options: &str, version: &str) -> String {
    hash_parts(&[training_digest, options, version])
}

/// SHA-256 of a sequence of strings, each length-prefixed so no two sequences collide.
pub fn hash_parts(parts: &[&str]) -> String {
    let mut hash = Sha256::new();
    for part in parts {
        hash.update((part.len() as u64).to_le_bytes());
        hash.update(part.as_bytes());
    }
    hex(&hash.finalize())
}

pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The shading `meta.json` records for the dataset (`tools/lattice_dataset.py` writes it):
/// `Ok(None)` when the dataset has no `meta.json` or it names no shading, an error (for the
/// caller to warn of; the file is not required) when it cannot be read or names another.
pub fn shading(root: &Path) -> Result<Option<Shading>, String> {
    let path = root.join("meta.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("cannot read `{}`: {e}", path.display())),
    };
    let meta: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| format!("`{}` is not JSON: {e}", path.display()))?;
    match meta.get("shading") {
        None => Ok(None),
        Some(serde_json::Value::String(s)) => Shading::parse(s).map(Some).ok_or_else(|| {
            format!("`{}`: shading `{s}` is neither `emission` nor `lit`", path.display())
        }),
        Some(other) => {
            Err(format!("`{}`: shading is {other}, not `emission` or `lit`", path.display()))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn operators_pair_lattices_with_test_splits() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        for name in [
            "lattice_rest.json",
            "lattice_twist.json",
            "lattice_bend.json",
            "lattice_squash.json",
            "lattice_alone.json",
            "transforms_test_rest.json",
            "transforms_test_twist.json",
            "transforms_test_bend.json",
            "transforms_test_squash.json",
        ] {
            std::fs::write(root.join(name), "{}").unwrap();
        }
        let (ops, unpaired) = operators(root).unwrap();
        assert_eq!(ops, ["bend", "twist", "squash"]);
        assert_eq!(unpaired, ["lattice_alone.json"]);
        let picked = select_operators(root, &ops, Some(&["twist".into()])).unwrap();
        assert_eq!(picked, ["twist"]);
        let e = select_operators(root, &ops, Some(&["shear".into()])).unwrap_err().to_string();
        assert!(e.contains("`shear`") && e.contains("bend, twist, squash"), "{e}");

        let empty = tempfile::tempdir().unwrap();
        std::fs::write(empty.path().join("lattice_bend.json"), "{}").unwrap();
        let e = operators(empty.path()).unwrap_err().to_string();
        assert!(e.contains("no lattice deformation") && e.contains("lattice_bend.json"), "{e}");
    }

    #[test]
    fn the_training_digest_follows_every_training_file_and_nothing_else() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        std::fs::create_dir(root.join("train")).unwrap();
        let transforms = r#"{"camera_angle_x": 0.7, "frames": [
            {"file_path": "./train/r_0", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]},
            {"file_path": "./train/r_1", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]}]}"#;
        std::fs::write(root.join("transforms_train.json"), transforms).unwrap();
        std::fs::write(root.join("train/r_0.png"), b"zero").unwrap();
        std::fs::write(root.join("train/r_1.png"), b"one").unwrap();
        let first = training_digest(root).unwrap();
        assert_eq!(first, training_digest(root).unwrap());
        // A test split does not change what training reads.
        std::fs::write(root.join("transforms_test_bend.json"), "{}").unwrap();
        assert_eq!(first, training_digest(root).unwrap());
        std::fs::write(root.join("train/r_1.png"), b"One").unwrap();
        let second = training_digest(root).unwrap();
        assert_ne!(first, second);
        std::fs::remove_file(root.join("train/r_0.png")).unwrap();
        let e = training_digest(root).unwrap_err().to_string();
        assert!(e.contains("r_0.png"), "{e}");

        let h = scene_hash(&second, "options", "0.1.0+abc");
        assert_ne!(h, scene_hash(&second, "options", "0.1.0+abd"));
        assert_ne!(h, scene_hash(&second, "options2", "0.1.0+abc"));
        assert_eq!(h.len(), 64);
    }

    #[test]
    fn shading_is_read_from_meta_json_and_its_absence_is_no_error() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        assert_eq!(shading(root), Ok(None));
        let meta = root.join("meta.json");
        std::fs::write(&meta, r#"{"object": "knot", "shading": "lit"}"#).unwrap();
        assert_eq!(shading(root), Ok(Some(Shading::Lit)));
        std::fs::write(&meta, r#"{"shading": "emission"}"#).unwrap();
        assert_eq!(shading(root), Ok(Some(Shading::Emission)));
        std::fs::write(&meta, r#"{"object": "knot"}"#).unwrap();
        assert_eq!(shading(root), Ok(None));
        std::fs::write(&meta, r#"{"shading": "toon"}"#).unwrap();
        assert!(shading(root).unwrap_err().contains("`toon`"));
        std::fs::write(&meta, r#"{"shading": 3}"#).unwrap();
        assert!(shading(root).unwrap_err().contains("shading is 3"));
        std::fs::write(&meta, "{").unwrap();
        assert!(shading(root).unwrap_err().contains("not JSON"));
    }
}
