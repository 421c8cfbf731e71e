//! Black-box tests of datasets and `physsplat eval`: malformed NeRF-synthetic folders must fail
//! with exit 3 and a message naming the file, and a dataset rendered by physsplat itself must score
//! its own scene (near-)perfectly.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use glam::Vec3;
use physsplat::render::{Camera, RenderOptions, SceneSplats, rasterize};
use physsplat::scene::procedural::{Builtin, generate};
use physsplat::scene::{GaussianScene, load};

fn physsplat(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_physsplat"))
        .args(args)
        .current_dir(dir)
        .env("RUST_LOG", "physsplat=warn")
        .output()
        .expect("the physsplat binary runs")
}

fn code(out: &Output) -> i32 {
    out.status.code().unwrap_or(-1)
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

const SIZE: u32 = 48;
/// Horizontal field of view of the test cameras, radians.
const ANGLE_X: f32 = 0.8;

fn scene() -> GaussianScene {
    generate(Builtin::Ball, 400, 1, 7)
}

/// Cameras on a ring around the origin at distance 4, aimed at it.
fn cameras(count: usize) -> Vec<Camera> {
    let fov_deg = ANGLE_X.to_degrees(); // square images: the same angle vertically
    (0..count)
        .map(|i| {
            let a = i as f32 * std::f32::consts::TAU / count as f32;
            let eye = Vec3::new(4.0 * a.cos(), 4.0 * a.sin(), 1.0 + 0.3 * i as f32);
            Camera::look_at(eye, Vec3::ZERO, Vec3::Z, fov_deg, SIZE, SIZE)
        })
        .collect()
}

/// Blender / OpenGL camera-to-world rows (x right, y up, z back) of an OpenCV camera.
fn blender_matrix(camera: &Camera) -> serde_json::Value {
    let c2w = camera.rotation.transpose();
    let (x, y, z) = (c2w.x_axis, -c2w.y_axis, -c2w.z_axis);
    let t = camera.position();
    serde_json::json!([
        [x.x, y.x, z.x, t.x],
        [x.y, y.y, z.y, t.y],
        [x.z, y.z, z.z, t.z],
        [0.0, 0.0, 0.0, 1.0]
    ])
}

/// Straight-alpha RGBA8 PNG of a render on black (colour C, alpha 1 − T): rgb = C / α.
fn straight_alpha_png(scene: &GaussianScene, camera: &Camera) -> Vec<u8> {
    let splats = SceneSplats::new(scene);
    let input = splats.input();
    let image = rasterize(&input, camera, &RenderOptions::default());
    let to_u8 = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
    let data: Vec<u8> = image
        .rgba
        .chunks_exact(4)
        .flat_map(|p| {
            let a = p[3];
            let straight = |c: f32| if a > 0.0 { c / a } else { 0.0 };
            [to_u8(straight(p[0])), to_u8(straight(p[1])), to_u8(straight(p[2])), to_u8(a)]
        })
        .collect();
    png(&data, camera.width, camera.height)
}

fn png(rgba: &[u8], width: u32, height: u32) -> Vec<u8> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(rgba, width, height, image::ExtendedColorType::Rgba8)
        .unwrap();
    out
}

/// Writes a NeRF-synthetic split `split` of `scene` seen by `cameras` into `root`.
fn write_split(root: &Path, split: &str, scene: &GaussianScene, cameras: &[Camera]) {
    std::fs::create_dir_all(root.join(split)).unwrap();
    let frames: Vec<serde_json::Value> = cameras
        .iter()
        .enumerate()
        .map(|(i, cam)| {
            std::fs::write(root.join(format!("{split}/r_{i}.png")), straight_alpha_png(scene, cam))
                .unwrap();
            serde_json::json!({
                "file_path": format!("./{split}/r_{i}"),
                "transform_matrix": blender_matrix(cam),
            })
        })
        .collect();
    let doc = serde_json::json!({ "camera_angle_x": ANGLE_X, "frames": frames });
    let text = serde_json::to_string_pretty(&doc).unwrap();
    std::fs::write(root.join(format!("transforms_{split}.json")), text).unwrap();
}

/// A temporary folder with `scene.ply` and a 4-view `data/` dataset (splits train and test).
fn fixture() -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene();
    load::save_ply(&tmp.path().join("scene.ply"), &scene).unwrap();
    let data = tmp.path().join("data");
    let cams = cameras(4);
    write_split(&data, "test", &scene, &cams);
    write_split(&data, "train", &scene, &cams[..2]);
    (tmp, data)
}

fn eval(dir: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["eval", "scene.ply", "data", "--split", "test"];
    args.extend_from_slice(extra);
    physsplat(dir, &args)
}

/// The mean PSNR and SSIM of the final text line.
fn means(out: &Output) -> (f32, f32) {
    let text = stdout(out);
    let last = text.lines().last().unwrap_or("");
    let words: Vec<&str> = last.split_whitespace().collect();
    assert_eq!(words.first(), Some(&"mean"), "{text}");
    (words[2].parse().unwrap(), words[4].parse().unwrap())
}

#[test]
fn eval_of_the_scene_that_made_the_dataset_is_near_perfect() {
    let (tmp, _) = fixture();
    for background in ["black", "white"] {
        let out = eval(tmp.path(), &["--background", background]);
        assert_eq!(code(&out), 0, "{}", stderr(&out));
        let text = stdout(&out);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 5, "{text}");
        assert!(lines[0].starts_with("r_0  PSNR ") && lines[0].contains("  SSIM "), "{text}");
        assert!(lines[4].ends_with("over 4 images"), "{text}");
        let (psnr, ssim) = means(&out);
        println!("{background}: {}", lines[4]);
        // Only 8-bit quantisation of the straight-alpha PNGs separates render and ground truth.
        assert!(psnr > 40.0 && ssim > 0.99, "{background}: PSNR {psnr} SSIM {ssim}");
    }
}

#[test]
fn eval_of_a_perturbed_scene_scores_lower() {
    let (tmp, _) = fixture();
    let same = eval(tmp.path(), &[]);
    assert_eq!(code(&same), 0, "{}", stderr(&same));
    let mut moved = scene();
    for p in &mut moved.positions {
        *p += Vec3::new(0.08, -0.05, 0.03);
    }
    load::save_ply(&tmp.path().join("scene.ply"), &moved).unwrap();
    let out = eval(tmp.path(), &[]);
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    let ((p0, s0), (p1, s1)) = (means(&same), means(&out));
    println!("same scene: PSNR {p0} SSIM {s0}; moved: PSNR {p1} SSIM {s1}");
    assert!(p1 < p0 - 10.0 && p1 < 35.0, "PSNR {p0} → {p1}");
    assert!(s1 < s0, "SSIM {s0} → {s1}");
}

#[test]
fn eval_json_parses_and_saves_images() {
    let (tmp, _) = fixture();
    let out = eval(tmp.path(), &["--json", "--save-images", "renders"]);
    assert_eq!(code(&out), 0, "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).expect("--json prints JSON");
    let images = v["images"].as_array().unwrap();
    assert_eq!(images.len(), 4);
    assert_eq!(images[2]["name"], "r_2");
    assert_eq!((v["split"].as_str(), v["background"].as_str()), (Some("test"), Some("black")));
    let mean_psnr = v["mean_psnr"].as_f64().unwrap();
    let from_images: f64 =
        images.iter().map(|i| i["psnr"].as_f64().unwrap()).sum::<f64>() / images.len() as f64;
    assert!((mean_psnr - from_images).abs() < 1e-3 && mean_psnr > 40.0, "{v}");
    assert!(v["mean_ssim"].as_f64().unwrap() > 0.99);
    let render = image::open(tmp.path().join("renders/r_3.png")).unwrap();
    assert_eq!((render.width(), render.height()), (SIZE, SIZE));
}

/// Runs eval on the fixture after `break_it` damaged its dataset; expects exit 3 and every piece
/// of `expected` in the message.
fn assert_bad_dataset(break_it: impl FnOnce(&Path), expected: &[&str]) {
    let (tmp, data) = fixture();
    break_it(&data);
    let out = eval(tmp.path(), &[]);
    let err = stderr(&out);
    assert_eq!(code(&out), 3, "{err}");
    for piece in expected {
        assert!(err.contains(piece), "expected {piece:?} in: {err}");
    }
}

fn edit_transforms(data: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = data.join("transforms_test.json");
    let mut doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut doc);
    std::fs::write(path, serde_json::to_string_pretty(&doc).unwrap()).unwrap();
}

#[test]
fn missing_transforms_file_lists_the_splits_there() {
    assert_bad_dataset(
        |data| std::fs::remove_file(data.join("transforms_test.json")).unwrap(),
        &["data/transforms_test.json` does not exist", "the splits here are train"],
    );
    let (tmp, _) = fixture();
    let out = physsplat(tmp.path(), &["eval", "scene.ply", "nowhere", "--split", "test"]);
    assert_eq!(code(&out), 3, "{}", stderr(&out));
    assert!(stderr(&out).contains("dataset folder `nowhere` does not exist"), "{}", stderr(&out));
}

#[test]
fn missing_image_names_the_frame_and_the_path_tried() {
    assert_bad_dataset(
        |data| std::fs::remove_file(data.join("test/r_2.png")).unwrap(),
        &["frame 2 of `data/transforms_test.json`", "`data/test/r_2.png` does not exist"],
    );
}

#[test]
fn wrong_size_image_names_both_images() {
    assert_bad_dataset(
        |data| {
            let small = png(&vec![255; 20 * 10 * 4], 20, 10);
            std::fs::write(data.join("test/r_3.png"), small).unwrap();
        },
        &["`data/test/r_0.png` is 48×48", "`data/test/r_3.png` is 20×10"],
    );
}

#[test]
fn undecodable_image_is_named() {
    assert_bad_dataset(
        |data| std::fs::write(data.join("test/r_1.png"), b"\x89PNG broken").unwrap(),
        &["frame 1", "`data/test/r_1.png` cannot be decoded"],
    );
}

#[test]
fn singular_matrix_names_the_frame() {
    assert_bad_dataset(
        |data| {
            edit_transforms(data, |doc| {
                doc["frames"][1]["transform_matrix"][2] = serde_json::json!([0.0, 0.0, 0.0, 1.0]);
            })
        },
        &["data/transforms_test.json", "frame 1", "not an invertible rigid", "determinant 0"],
    );
    // Python's json writes NaN, which is not JSON: the frame is still named.
    assert_bad_dataset(
        |data| {
            let path = data.join("transforms_test.json");
            let text = std::fs::read_to_string(&path).unwrap();
            let mut doc: serde_json::Value = serde_json::from_str(&text).unwrap();
            doc["frames"][2]["transform_matrix"][0][3] = serde_json::json!("NAN_HERE");
            let text = serde_json::to_string_pretty(&doc).unwrap().replace("\"NAN_HERE\"", "NaN");
            std::fs::write(path, text).unwrap();
        },
        &["data/transforms_test.json", "frame 2 (\"./test/r_2\")", "holds NaN or Infinity"],
    );
}

#[test]
fn bad_json_gives_line_and_column() {
    assert_bad_dataset(
        |data| {
            let path = data.join("transforms_test.json");
            let text = std::fs::read_to_string(&path).unwrap();
            std::fs::write(path, text.replacen("\"frames\":", "\"frames\"", 1)).unwrap();
        },
        &["data/transforms_test.json` is not valid JSON", "(line 3, column"],
    );
}

#[test]
fn missing_focal_length_and_empty_frames_are_explained() {
    assert_bad_dataset(
        |data| {
            edit_transforms(data, |doc| drop(doc.as_object_mut().unwrap().remove("camera_angle_x")))
        },
        &["data/transforms_test.json", "frame 0", "no focal length", "`camera_angle_x`"],
    );
    assert_bad_dataset(
        |data| edit_transforms(data, |doc| doc["frames"] = serde_json::json!([])),
        &["data/transforms_test.json` holds no frames"],
    );
}

#[test]
fn bad_scene_and_bad_flags_have_their_exit_codes() {
    let (tmp, _) = fixture();
    std::fs::write(tmp.path().join("scene.ply"), b"ply\nformat ascii 1.0\nend_header\n").unwrap();
    let out = eval(tmp.path(), &[]);
    assert_eq!(code(&out), 3, "{}", stderr(&out));
    assert!(stderr(&out).contains("scene.ply"), "{}", stderr(&out));
    let out = eval(tmp.path(), &["--background", "green"]);
    assert_eq!(code(&out), 2, "{}", stderr(&out));
}
