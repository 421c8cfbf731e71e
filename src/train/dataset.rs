//! NeRF-synthetic / BlenderNeRF datasets: `transforms_<split>.json` and its RGBA PNGs, composited
//! onto a chosen background, as training and evaluation views.
//!
//! Conventions (as in 3DGS `scene/dataset_readers.py::readCamerasFromTransforms`):
//! - `transform_matrix` is camera-to-world with Blender / OpenGL axes (the camera looks along its
//!   −Z, +Y is up in the image); it becomes the project's OpenCV [`Camera`] by flipping Y and Z.
//! - `file_path` usually has no extension: `.png` is appended unless it already names a `.png`.
//! - Images hold straight (not premultiplied) alpha; a view's colour is rgb·a + bg·(1 − a), with the
//!   stored values used as they are (no gamma change). RGB images without alpha are opaque.
//! - Intrinsics come from `fl_x`/`fl_y`/`cx`/`cy` or `camera_angle_x` (fx = W / 2 / tan(angle / 2));
//!   see [`crate::render::camera_files::parse_nerf_transforms`].
//!
//! The parsing functions take the file contents; [`load_split`] is the only one that reads files.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde_json::Value;

use crate::render::Camera;
use crate::render::camera_files::{CameraFileError, NerfFrame, parse_nerf_transforms};

/// The colour behind the object, used both to composite the ground truth and to render.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    clap::ValueEnum,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Background {
    #[default]
    Black,
    White,
}

impl Background {
    /// The background as linear RGB in [0, 1].
    pub fn rgb(self) -> [f32; 3] {
        match self {
            Background::Black => [0.0; 3],
            Background::White => [1.0; 3],
        }
    }

    /// The lower-case name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Background::Black => "black",
            Background::White => "white",
        }
    }
}

/// One image of a split with the camera that took it.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    pub camera: Camera,
    /// `width · height · 3` values, row-major from the top-left pixel, composited on the
    /// background, linear [0, 1] as stored in the PNG.
    pub rgb: Vec<f32>,
    /// The image's file name without extension (`r_0`).
    pub name: String,
}

/// The views of one split of a dataset, all of the same size.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub root: PathBuf,
    pub split: String,
    pub views: Vec<View>,
    pub background: Background,
}

impl Dataset {
    /// Image width and height of the split's views ((0, 0) for an empty dataset).
    pub fn image_size(&self) -> (u32, u32) {
        self.views.first().map_or((0, 0), |v| (v.camera.width, v.camera.height))
    }
}

/// What is wrong with a dataset folder, naming the file and what to do about it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DatasetError {
    #[error(
        "dataset folder `{}` does not exist: give the folder that holds transforms_<split>.json",
        root.display()
    )]
    FolderMissing { root: PathBuf },
    #[error(
        "`{}` is not a folder: give the dataset folder that holds transforms_<split>.json",
        root.display()
    )]
    NotAFolder { root: PathBuf },
    #[error("`{}` does not exist: {}", path.display(), splits_text(available))]
    NoTransforms { path: PathBuf, available: Vec<String> },
    #[error("cannot read `{}`: {message}", path.display())]
    Unreadable { path: PathBuf, message: String },
    #[error("`{}` is not valid JSON: {message} (line {line}, column {column}){hint}", path.display())]
    InvalidJson { path: PathBuf, line: usize, column: usize, message: String, hint: String },
    #[error("`{}` holds no frames: add at least one entry to `frames`", path.display())]
    NoFrames { path: PathBuf },
    #[error("`{}`: {detail}", path.display())]
    Transforms { path: PathBuf, detail: String },
    #[error(
        "`{}`: {context}: `transform_matrix` is not an invertible rigid camera-to-world transform: \
         {problem}; fix or remove this frame",
        path.display()
    )]
    BadMatrix { path: PathBuf, context: String, problem: String },
    #[error(
        "`{}`: frame {index} has no `file_path`: each frame must name its image (without `.png`)",
        path.display()
    )]
    NoFilePath { path: PathBuf, index: usize },
    #[error(
        "frame {index} of `{}`: image `{}` does not exist (tried `file_path` \"{file_path}\" with \
         `.png` appended); add the image or remove the frame",
        transforms.display(),
        image.display()
    )]
    MissingImage { transforms: PathBuf, index: usize, file_path: String, image: PathBuf },
    #[error(
        "frame {index}: image `{}` cannot be decoded as a PNG: {message}; re-export it as an 8- or \
         16-bit PNG",
        image.display()
    )]
    UndecodableImage { index: usize, image: PathBuf, message: String },
    #[error(
        "images of different sizes in one split: `{}` is {}×{} but `{}` is {}×{}; resize them to \
         one size",
        first.display(), first_size.0, first_size.1, other.display(), other_size.0, other_size.1
    )]
    SizeMismatch { first: PathBuf, first_size: (u32, u32), other: PathBuf, other_size: (u32, u32) },
    #[error(
        "`{}`: frame {index} says the image is {}×{} (`w`, `h`) but `{}` is {}×{}; fix `w`/`h` \
         or the image",
        transforms.display(), stated.0, stated.1, image.display(), actual.0, actual.1
    )]
    StatedSizeMismatch {
        transforms: PathBuf,
        index: usize,
        stated: (u32, u32),
        image: PathBuf,
        actual: (u32, u32),
    },
}

fn splits_text(available: &[String]) -> String {
    if available.is_empty() {
        "the folder has no transforms_<split>.json at all (is it a NeRF-synthetic dataset?)".into()
    } else {
        // Which flag picks the split is the command's to say (`eval --split`, `train --eval`).
        format!("the splits here are {}", available.join(", "))
    }
}

/// The transforms file of a split: `ROOT/transforms_<split>.json`.
pub fn transforms_path(root: &Path, split: &str) -> PathBuf {
    root.join(format!("transforms_{split}.json"))
}

/// The image a frame's `file_path` names, relative to the dataset root: `.png` is appended unless
/// the path already ends in `.png` (NeRF-synthetic omits it, some exporters write it).
pub fn frame_image_path(root: &Path, file_path: &str) -> PathBuf {
    let relative = file_path.strip_prefix("./").unwrap_or(file_path);
    if relative.to_ascii_lowercase().ends_with(".png") {
        root.join(relative)
    } else {
        root.join(format!("{relative}.png"))
    }
}

/// The split names of the `transforms_<split>.json` files among `file_names`, sorted.
pub fn splits_among<'a>(file_names: impl IntoIterator<Item = &'a str>) -> Vec<String> {
    let mut splits: Vec<String> = file_names
        .into_iter()
        .filter_map(|n| n.strip_prefix("transforms_")?.strip_suffix(".json"))
        .filter(|s| !s.is_empty())
        .map(str::to_string)
        .collect();
    splits.sort();
    splits
}

/// The `file_path` of every frame of a transforms file, in order. `path` only names the file in
/// messages.
pub fn parse_frame_paths(path: &Path, json: &str) -> Result<Vec<String>, DatasetError> {
    let root: Value = serde_json::from_str(json).map_err(|e| invalid_json(path, json, &e))?;
    let frames = match root.get("frames") {
        Some(Value::Array(frames)) if !frames.is_empty() => frames,
        Some(Value::Array(_)) => return Err(DatasetError::NoFrames { path: path.into() }),
        // A missing or mistyped `frames` is reported by the camera parser with the key's name.
        _ => return Err(camera_error(path, parse_nerf_transforms(json, Some((1, 1))).err())),
    };
    frames
        .iter()
        .enumerate()
        .map(|(index, frame)| match frame.get("file_path") {
            Some(Value::String(s)) if !s.is_empty() => Ok(s.clone()),
            _ => Err(DatasetError::NoFilePath { path: path.into(), index }),
        })
        .collect()
}

/// The cameras of a transforms file; `image_size` is used where the file has no `w`/`h`.
/// `path` only names the file in messages.
pub fn parse_frames(
    path: &Path,
    json: &str,
    image_size: (u32, u32),
) -> Result<Vec<NerfFrame>, DatasetError> {
    parse_nerf_transforms(json, Some(image_size)).map_err(|e| camera_error(path, Some(e)))
}

fn camera_error(path: &Path, error: Option<CameraFileError>) -> DatasetError {
    let path = path.to_path_buf();
    match error {
        None => DatasetError::Transforms { path, detail: "`frames` is not an array".into() },
        Some(CameraFileError::Empty { .. }) => DatasetError::NoFrames { path },
        Some(CameraFileError::InvalidJson { line, column, message, .. }) => {
            DatasetError::InvalidJson { path, line, column, message, hint: String::new() }
        }
        Some(CameraFileError::NotRigid { context, problem, .. }) => {
            DatasetError::BadMatrix { path, context, problem }
        }
        Some(other) => {
            // The camera parser names its file generically; the path replaces that name.
            let text = other.to_string();
            let detail = text
                .strip_prefix("transforms.json: ")
                .or_else(|| text.strip_prefix("transforms.json "))
                .unwrap_or(&text)
                .to_string();
            DatasetError::Transforms { path, detail }
        }
    }
}

fn invalid_json(path: &Path, json: &str, e: &serde_json::Error) -> DatasetError {
    let (line, column) = (e.line(), e.column());
    let full = e.to_string();
    let message =
        full.strip_suffix(&format!(" at line {line} column {column}")).unwrap_or(&full).to_string();
    // Python's json module writes NaN / Infinity, which JSON does not allow: name the frame.
    let bad_line = json.lines().nth(line.saturating_sub(1)).unwrap_or("");
    let mut hint = String::new();
    if ["NaN", "Infinity"].iter().any(|w| bad_line.contains(w)) {
        if let Some(frame) = frame_with_non_finite_matrix(json) {
            return DatasetError::BadMatrix {
                path: path.into(),
                context: frame,
                problem: format!("it holds NaN or Infinity (line {line}, column {column})"),
            };
        }
        hint = "; the file holds a non-finite number (NaN or Infinity), which JSON does not \
                allow: re-export the dataset"
            .into();
    }
    DatasetError::InvalidJson { path: path.into(), line, column, message, hint }
}

/// The first frame (`frame 3 ("./train/r_3")`) whose `transform_matrix` holds NaN or Infinity,
/// read with those words taken as nulls.
fn frame_with_non_finite_matrix(json: &str) -> Option<String> {
    let lenient =
        json.replace("-Infinity", "null").replace("Infinity", "null").replace("NaN", "null");
    let root: Value = serde_json::from_str(&lenient).ok()?;
    let frames = root.get("frames")?.as_array()?;
    let has_null = |v: &Value| -> bool {
        v.as_array().is_some_and(|rows| {
            rows.iter()
                .any(|r| r.is_null() || r.as_array().is_some_and(|r| r.iter().any(Value::is_null)))
        })
    };
    let index = frames.iter().position(|f| f.get("transform_matrix").is_some_and(has_null))?;
    Some(match frames[index].get("file_path").and_then(Value::as_str) {
        Some(name) => format!("frame {index} (\"{name}\")"),
        None => format!("frame {index}"),
    })
}

/// Decodes a PNG (8 or 16 bits; grey, RGB or RGBA) and composites it on `background`: returns
/// width, height and `width · height · 3` linear values. `index` and `image` name it in messages.
pub fn decode_composited(
    index: usize,
    image: &Path,
    bytes: &[u8],
    background: Background,
) -> Result<(u32, u32, Vec<f32>), DatasetError> {
    let decoded =
        ::image::load_from_memory_with_format(bytes, ::image::ImageFormat::Png).map_err(|e| {
            let message = e.to_string().trim_end_matches('.').to_string();
            DatasetError::UndecodableImage { index, image: image.into(), message }
        })?;
    // Integer samples become v / (2^bits − 1); an image without alpha gets alpha 1.
    let rgba = decoded.to_rgba32f();
    let (width, height) = rgba.dimensions();
    let bg = background.rgb();
    let mut rgb = Vec::with_capacity(width as usize * height as usize * 3);
    for p in rgba.pixels() {
        let a = p.0[3];
        rgb.extend(p.0[..3].iter().zip(bg).map(|(&v, b)| v * a + b * (1.0 - a)));
    }
    Ok((width, height, rgb))
}

/// Reads split `split` of the dataset at `root`: every frame's camera and its image composited on
/// `background`. The only function here that touches files.
pub fn load_split(
    root: &Path,
    split: &str,
    background: Background,
) -> Result<Dataset, DatasetError> {
    if !root.exists() {
        return Err(DatasetError::FolderMissing { root: root.into() });
    }
    if !root.is_dir() {
        return Err(DatasetError::NotAFolder { root: root.into() });
    }
    let path = transforms_path(root, split);
    if !path.is_file() {
        let names: Vec<String> = std::fs::read_dir(root)
            .map(|entries| {
                entries.filter_map(|e| e.ok()?.file_name().into_string().ok()).collect::<Vec<_>>()
            })
            .unwrap_or_default();
        let available = splits_among(names.iter().map(String::as_str));
        return Err(DatasetError::NoTransforms { path, available });
    }
    let json = std::fs::read_to_string(&path)
        .map_err(|e| DatasetError::Unreadable { path: path.clone(), message: e.to_string() })?;
    let file_paths = parse_frame_paths(&path, &json)?;
    let images: Vec<(PathBuf, u32, u32, Vec<f32>)> = file_paths
        .par_iter()
        .enumerate()
        .map(|(index, file_path)| {
            let image = frame_image_path(root, file_path);
            let bytes = match std::fs::read(&image) {
                Ok(bytes) => bytes,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                    return Err(DatasetError::MissingImage {
                        transforms: path.clone(),
                        index,
                        file_path: file_path.clone(),
                        image,
                    });
                }
                Err(e) => {
                    return Err(DatasetError::Unreadable { path: image, message: e.to_string() });
                }
            };
            let (w, h, rgb) = decode_composited(index, &image, &bytes, background)?;
            Ok((image, w, h, rgb))
        })
        .collect::<Result<_, _>>()?;
    let first_size = (images[0].1, images[0].2);
    if let Some(other) = images.iter().find(|(_, w, h, _)| (*w, *h) != first_size) {
        return Err(DatasetError::SizeMismatch {
            first: images[0].0.clone(),
            first_size,
            other: other.0.clone(),
            other_size: (other.1, other.2),
        });
    }
    let frames = parse_frames(&path, &json, first_size)?;
    let views = frames
        .into_iter()
        .zip(images)
        .enumerate()
        .map(|(index, (frame, (image, w, h, rgb)))| {
            let stated = (frame.camera.width, frame.camera.height);
            if stated != (w, h) {
                return Err(DatasetError::StatedSizeMismatch {
                    transforms: path.clone(),
                    index,
                    stated,
                    image,
                    actual: (w, h),
                });
            }
            let name = image
                .file_stem()
                .map_or_else(|| format!("frame_{index}"), |s| s.to_string_lossy().into_owned());
            Ok(View { camera: frame.camera, rgb, name })
        })
        .collect::<Result<_, _>>()?;
    Ok(Dataset { root: root.into(), split: split.into(), views, background })
}

#[cfg(test)]
mod tests {
    use super::*;

    use glam::Vec3;

    fn png_rgba8(width: u32, height: u32, pixels: &[[u8; 4]]) -> Vec<u8> {
        use ::image::ImageEncoder;
        let data: Vec<u8> = pixels.iter().flatten().copied().collect();
        let mut out = Vec::new();
        ::image::codecs::png::PngEncoder::new(&mut out)
            .write_image(&data, width, height, ::image::ExtendedColorType::Rgba8)
            .unwrap();
        out
    }

    #[test]
    fn straight_alpha_is_composited_on_the_background() {
        let png = png_rgba8(2, 1, &[[255, 0, 51, 255], [255, 102, 0, 51]]);
        let path = Path::new("x.png");
        let (w, h, black) = decode_composited(0, path, &png, Background::Black).unwrap();
        assert_eq!((w, h), (2, 1));
        let (_, _, white) = decode_composited(0, path, &png, Background::White).unwrap();
        // Opaque pixel: the stored colour whatever the background.
        assert_eq!(&black[..3], &[1.0, 0.0, 0.2]);
        assert_eq!(&white[..3], &[1.0, 0.0, 0.2]);
        // α = 0.2: rgb·0.2 + bg·0.8.
        let expect_black = [0.2, 0.4 * 0.2, 0.0];
        let expect_white = [1.0, 0.4 * 0.2 + 0.8, 0.8];
        for c in 0..3 {
            assert!((black[3 + c] - expect_black[c]).abs() < 1e-6, "{black:?}");
            assert!((white[3 + c] - expect_white[c]).abs() < 1e-6, "{white:?}");
        }
    }

    #[test]
    fn sixteen_bit_and_rgb_pngs_decode() {
        use ::image::ImageEncoder;
        // 16-bit RGBA (the encoder takes native-endian samples): alpha ≈ 1/2.
        let samples: [u16; 4] = [65535, 32768, 0, 32768];
        let bytes: Vec<u8> = samples.iter().flat_map(|s| s.to_ne_bytes()).collect();
        let mut png = Vec::new();
        ::image::codecs::png::PngEncoder::new(&mut png)
            .write_image(&bytes, 1, 1, ::image::ExtendedColorType::Rgba16)
            .unwrap();
        let (_, _, rgb) =
            decode_composited(0, Path::new("a.png"), &png, Background::Black).unwrap();
        let a = 32768.0 / 65535.0;
        assert!((rgb[0] - a).abs() < 1e-6 && (rgb[1] - a * a).abs() < 1e-6 && rgb[2] == 0.0);
        let mut png = Vec::new();
        ::image::codecs::png::PngEncoder::new(&mut png)
            .write_image(&[10, 20, 30], 1, 1, ::image::ExtendedColorType::Rgb8)
            .unwrap();
        let (_, _, rgb) =
            decode_composited(0, Path::new("b.png"), &png, Background::White).unwrap();
        let expect = [10.0 / 255.0, 20.0 / 255.0, 30.0 / 255.0];
        assert!(rgb.iter().zip(expect).all(|(a, b)| (a - b).abs() < 1e-7), "{rgb:?}");
        let err = decode_composited(4, Path::new("c.png"), b"not a png", Background::Black);
        let msg = err.unwrap_err().to_string();
        assert!(msg.contains("frame 4") && msg.contains("`c.png`"), "{msg}");
    }

    #[test]
    fn image_paths_append_png_only_when_missing() {
        let root = Path::new("/d");
        assert_eq!(frame_image_path(root, "./train/r_0"), Path::new("/d/train/r_0.png"));
        assert_eq!(frame_image_path(root, "train/0001.png"), Path::new("/d/train/0001.png"));
        let names = ["transforms_train.json", "transforms_test.json", "x.json", "transforms_.json"];
        assert_eq!(splits_among(names), ["test", "train"]);
    }

    #[test]
    fn transform_errors_name_the_file_and_the_frame() {
        let path = Path::new("/d/transforms_train.json");
        let good = r#"{"camera_angle_x": 0.7, "frames": [
            {"file_path": "./train/r_0",
             "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]}]}"#;
        assert_eq!(parse_frame_paths(path, good).unwrap(), ["./train/r_0"]);
        assert_eq!(parse_frames(path, good, (8, 6)).unwrap().len(), 1);
        let singular = good.replace("[0,0,1,4]", "[0,0,0,4]");
        let msg = parse_frames(path, &singular, (8, 6)).unwrap_err().to_string();
        assert!(
            msg.contains("/d/transforms_train.json")
                && msg.contains("frame 0")
                && msg.contains("not an invertible rigid"),
            "{msg}"
        );
        let no_focal = good.replace("\"camera_angle_x\": 0.7,", "");
        let msg = parse_frames(path, &no_focal, (8, 6)).unwrap_err().to_string();
        assert!(msg.starts_with("`/d/transforms_train.json`: frame 0"), "{msg}");
        assert!(msg.contains("`fl_x`") && msg.contains("`camera_angle_x`"), "{msg}");
        let nan = good.replace("[0,0,1,4]", "[0,0,1,NaN]");
        let msg = parse_frame_paths(path, &nan).unwrap_err().to_string();
        assert!(msg.contains("frame 0 (\"./train/r_0\")"), "{msg}");
        assert!(msg.contains("holds NaN or Infinity (line 3"), "{msg}");
        let nan_elsewhere = good.replace("0.7", "NaN");
        let msg = parse_frame_paths(path, &nan_elsewhere).unwrap_err().to_string();
        assert!(msg.contains("line 1") && msg.contains("which JSON does not allow"), "{msg}");
        let empty = r#"{"camera_angle_x": 0.7, "frames": []}"#;
        let err = parse_frame_paths(path, empty).unwrap_err();
        assert!(matches!(err, DatasetError::NoFrames { .. }), "{err}");
        let no_frames = r#"{"camera_angle_x": 0.7}"#;
        let msg = parse_frame_paths(path, no_frames).unwrap_err().to_string();
        assert!(msg.contains("missing key `frames`"), "{msg}");
        let no_path = good.replace("\"file_path\": \"./train/r_0\",", "");
        let err = parse_frame_paths(path, &no_path).unwrap_err();
        assert!(matches!(err, DatasetError::NoFilePath { index: 0, .. }), "{err}");
    }

    /// Vertex positions of a binary little-endian PLY mesh whose vertices start with float x y z.
    fn mesh_vertices(bytes: &[u8]) -> Vec<Vec3> {
        let marker = b"end_header\n";
        let end = bytes.windows(marker.len()).position(|w| w == marker).unwrap() + marker.len();
        let header = std::str::from_utf8(&bytes[..end]).unwrap();
        assert!(header.contains("binary_little_endian"), "{header}");
        let mut count = 0;
        let mut stride = 0;
        let mut in_vertex = false;
        for line in header.lines() {
            let words: Vec<&str> = line.split_whitespace().collect();
            match words.as_slice() {
                ["element", "vertex", n] => {
                    count = n.parse().unwrap();
                    in_vertex = true;
                }
                ["element", ..] => in_vertex = false,
                ["property", kind, _] if in_vertex => {
                    stride += match *kind {
                        "float" | "int" | "uint" => 4,
                        "double" => 8,
                        "uchar" | "char" => 1,
                        "short" | "ushort" => 2,
                        other => panic!("unexpected vertex property type {other}"),
                    }
                }
                _ => {}
            }
        }
        let f = |o: usize| f32::from_le_bytes(bytes[o..o + 4].try_into().unwrap());
        (0..count).map(|i| end + i * stride).map(|o| Vec3::new(f(o), f(o + 4), f(o + 8))).collect()
    }

    /// The dataset's cameras project the object's mesh onto the pixels its images cover: this pins
    /// the Blender-to-OpenCV axes, the focal length and the pixel-centre convention together.
    #[test]
    fn shared_suzanne_cameras_project_the_mesh_onto_its_silhouette() {
        let root =
            Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/lattice/suzanne"));
        if !root.is_dir() {
            println!("skipping: {} is not available", root.display());
            return;
        }
        let vertices = mesh_vertices(&std::fs::read(root.join("mesh_rest.ply")).unwrap());
        assert_eq!(vertices.len(), 14198);
        for split in ["train", "test_rest"] {
            let dataset = load_split(root, split, Background::Black).unwrap();
            assert_eq!(dataset.views.len(), 100);
            assert_eq!(dataset.image_size(), (200, 200));
            assert_eq!(dataset.views[7].name, "r_7");
            let (mut inside, mut total) = (0usize, 0usize);
            for (i, view) in dataset.views.iter().enumerate() {
                let png = std::fs::read(root.join(format!("{split}/r_{i}.png"))).unwrap();
                let alpha = ::image::load_from_memory(&png).unwrap().to_rgba8();
                let cam = view.camera;
                for v in &vertices {
                    let p = cam.to_camera(*v);
                    assert!(p.z > 0.0, "{split} view {i}: a vertex is behind the camera");
                    let u = cam.fx * p.x / p.z + cam.cx;
                    let w = cam.fy * p.y / p.z + cam.cy;
                    total += 1;
                    // Pixel (px, py) covers [px, px + 1) × [py, py + 1).
                    if u >= 0.0 && w >= 0.0 && u < 200.0 && w < 200.0 {
                        inside += (alpha.get_pixel(u as u32, w as u32).0[3] > 0) as usize;
                    }
                }
            }
            let fraction = inside as f64 / total as f64;
            println!("{split}: {:.4} of projected vertices land on covered pixels", fraction);
            assert!(fraction >= 0.95, "{split}: only {fraction:.4} of vertices on the silhouette");
            // Mirrored or flipped axes would put most vertices on the background: the check fails
            // for the image flipped upside down.
            let view = &dataset.views[0];
            let png = std::fs::read(root.join(format!("{split}/r_0.png"))).unwrap();
            let alpha = ::image::load_from_memory(&png).unwrap().to_rgba8();
            let flipped = vertices
                .iter()
                .filter(|v| {
                    let p = view.camera.to_camera(**v);
                    let u = view.camera.fx * p.x / p.z + view.camera.cx;
                    let w = 200.0 - (view.camera.fy * p.y / p.z + view.camera.cy);
                    (0.0..200.0).contains(&u)
                        && (0.0..200.0).contains(&w)
                        && alpha.get_pixel(u as u32, w as u32).0[3] > 0
                })
                .count();
            assert!((flipped as f64) < 0.95 * vertices.len() as f64, "{flipped}");
            // The background is where alpha is 0; black there.
            let white = load_split(root, split, Background::White).unwrap();
            let zero_alpha = alpha.pixels().position(|p| p.0[3] == 0).unwrap();
            assert_eq!(&view.rgb[zero_alpha * 3..zero_alpha * 3 + 3], &[0.0; 3]);
            assert_eq!(&white.views[0].rgb[zero_alpha * 3..zero_alpha * 3 + 3], &[1.0; 3]);
        }
    }
}
