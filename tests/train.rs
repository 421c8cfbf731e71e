//! Training end to end on scenes physsplat renders itself: the loss falls and the views are
//! reproduced, runs are deterministic, and a timing probe of the differentiable rasteriser.
//!
//! The finite-difference checks of every gradient group live beside the code, in
//! `src/train/diff_raster.rs` (rasteriser) and `src/train/trainer.rs` (anisotropy regulariser).

use std::path::PathBuf;

use glam::Vec3;
use physsplat::render::{Camera, RenderOptions, SceneSplats, rasterize};
use physsplat::scene::procedural::{Builtin, generate};
use physsplat::scene::{GaussianScene, load};
use physsplat::train::adam::{Adam, StepRates};
use physsplat::train::dataset::{Background, Dataset, View};
use physsplat::train::diff_raster::{self, RasterOptions};
use physsplat::train::metrics;
use physsplat::train::params::GaussianParams;
use physsplat::train::trainer::{self, Init, TrainOptions};

/// Cameras on a sphere of radius 3.2 around the origin (Fibonacci directions), looking at it.
fn sphere_cameras(n: usize, size: u32) -> Vec<Camera> {
    let golden = std::f32::consts::PI * (3.0 - 5.0f32.sqrt());
    (0..n)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
            let r = (1.0 - y * y).sqrt();
            let a = golden * i as f32;
            let eye = 3.2 * Vec3::new(r * a.cos(), y, r * a.sin());
            let up = if y.abs() > 0.95 { Vec3::X } else { Vec3::Y };
            Camera::look_at(eye, Vec3::ZERO, up, 40.0, size, size)
        })
        .collect()
}

fn render(scene: &GaussianScene, camera: &Camera, background: Background) -> Vec<f32> {
    let splats = SceneSplats::new(scene);
    let input = splats.input();
    let options =
        RenderOptions { background: Vec3::from(background.rgb()), ..RenderOptions::default() };
    let img = rasterize(&input, camera, &options);
    img.rgba.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect()
}

/// A multi-view dataset of a procedural scene, rendered by the reference rasteriser.
fn procedural_dataset(kind: Builtin, count: usize, cameras: &[Camera], split: &str) -> Dataset {
    let scene = generate(kind, count, 1, 3);
    let views = cameras
        .iter()
        .enumerate()
        .map(|(i, c)| View {
            camera: *c,
            rgb: render(&scene, c, Background::Black),
            name: format!("r_{i}"),
        })
        .collect();
    Dataset {
        root: PathBuf::from("(procedural)"),
        split: split.into(),
        views,
        background: Background::Black,
    }
}

fn tiny_options(iterations: u32, seed: u64) -> TrainOptions {
    let mut o = TrainOptions::for_iterations(iterations);
    o.seed = seed;
    o.init = Init::Random { count: 500 };
    o.sh_degree = 1;
    // 3DGS's densification rhythm (every 100 views) is too slow for a few hundred iterations,
    // and an opacity reset needs more iterations after it than the run has.
    o.densify.interval = 20;
    o.densify.from_iter = 40;
    o.densify.until_iter = iterations * 3 / 4;
    o.densify.opacity_reset_interval = 0;
    o.densify.max_gaussians = 4000;
    o
}

fn mean_psnr(params: &GaussianParams, set: &Dataset) -> f32 {
    metrics::evaluate(
        &mut physsplat::render::CpuRenderer,
        &params.to_scene(),
        set,
        Default::default(),
    )
    .unwrap()
    .mean_psnr
}

/// Loss of the initial Gaussians on the training views (what training starts from).
fn initial_loss(set: &Dataset, options: &TrainOptions) -> f32 {
    let cameras: Vec<Camera> = set.views.iter().map(|v| v.camera).collect();
    let params = trainer::initial_params(&options.init, &cameras, 1, options.seed).unwrap();
    let raster = RasterOptions { sh_degree: 0, ..RasterOptions::default() };
    let total: f32 = set
        .views
        .iter()
        .map(|v| {
            let fwd = diff_raster::forward(&params, &v.camera, &raster);
            metrics::training_loss(&fwd.rgb, &v.rgb, 32, 32, 0.2).0
        })
        .sum();
    total / set.views.len() as f32
}

#[test]
fn tiny_training_run_reproduces_the_views() {
    // 16 training views and 8 others of a torus at 32×32; 400 iterations.
    let all = sphere_cameras(24, 32);
    // Every third camera is held out, so the test views lie between training views.
    let every_third = |keep: bool| -> Vec<Camera> {
        all.iter().enumerate().filter(|(i, _)| (i % 3 == 0) == keep).map(|(_, c)| *c).collect()
    };
    let (held, seen) = (every_third(true), every_third(false));
    let train = procedural_dataset(Builtin::Torus, 1500, &seen, "train");
    let test = procedural_dataset(Builtin::Torus, 1500, &held, "test");
    let options = tiny_options(400, 1);
    let start_loss = initial_loss(&train, &options);
    let mut reports = Vec::new();
    let out = trainer::train(&train, &options, &mut |p| reports.push(*p)).unwrap();
    let end = reports.last().unwrap();
    let train_psnr = mean_psnr(&out.params, &train);
    let test_psnr = mean_psnr(&out.params, &test);
    println!(
        "start loss {start_loss:.4}, end loss {:.4}, train PSNR {train_psnr:.2}, held-out PSNR \
         {test_psnr:.2}, {} Gaussians",
        end.loss,
        out.params.len()
    );
    assert_eq!(end.iteration, 400);
    assert_eq!(reports.len(), 40);
    // Measured: loss 0.360 → 0.035 (10×), train PSNR 26.0 dB, held-out 24.8 dB.
    assert!(end.loss < start_loss / 6.0, "loss {start_loss} → {} fell less than 6×", end.loss);
    assert!(train_psnr >= 24.0, "train PSNR {train_psnr}");
    assert!(test_psnr >= 22.0, "held-out PSNR {test_psnr}");
    // Densification ran: the count moved away from the 500 initial points.
    assert_ne!(out.params.len(), 500);
}

#[test]
fn anisotropy_regulariser_keeps_kernels_round() {
    let cams = sphere_cameras(16, 32);
    let train = procedural_dataset(Builtin::Torus, 1500, &cams, "train");
    let p99 = |weight: f32| {
        let mut options = tiny_options(300, 2);
        options.aniso_weight = weight;
        options.aniso_ratio = 3.0;
        let out = trainer::train(&train, &options, &mut |_| {}).unwrap();
        trainer::anisotropy_percentile(&out.params.log_scales, 0.99)
    };
    let (free, regularised) = (p99(0.0), p99(1.0));
    println!("p99 of max S / min S: {free:.2} without, {regularised:.2} with the regulariser");
    // Measured: 4.23 without, 2.91 with.
    assert!(free > 3.8, "the unregularised run must need the regulariser: {free}");
    assert!(regularised <= 3.5, "p99 {regularised} above r + 0.5");
}

#[test]
fn same_seed_same_ply_other_seed_other_ply() {
    let cams = sphere_cameras(8, 32);
    let train = procedural_dataset(Builtin::Ball, 800, &cams, "train");
    let dir = tempfile::tempdir().unwrap();
    let run = |seed: u64, name: &str| {
        let out = trainer::train(&train, &tiny_options(120, seed), &mut |_| {}).unwrap();
        let path = dir.path().join(name);
        load::save_ply(&path, &out.params.to_scene()).unwrap();
        std::fs::read(&path).unwrap()
    };
    let a = run(5, "a.ply");
    let b = run(5, "b.ply");
    let c = run(6, "c.ply");
    assert!(a == b, "same seed gave different PLY bytes");
    assert!(a != c, "a different seed gave the same PLY");
    // Stronger than required: the thread count does not matter either.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let one = pool.install(|| run(5, "one_thread.ply"));
    assert!(a == one, "one thread gave a different PLY");
}

#[test]
fn wrong_background_is_refused() {
    let cams = sphere_cameras(4, 16);
    let train = procedural_dataset(Builtin::Ball, 100, &cams, "train");
    let mut options = tiny_options(10, 0);
    options.background = Background::White;
    let err = trainer::train(&train, &options, &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("same background"), "{err}");
}

/// Milliseconds per forward + backward at 200×200; run with
/// `cargo test --release --test train -- --ignored --nocapture timing`.
#[test]
#[ignore = "timing probe, prints figures instead of checking them (tests never assert times)"]
fn timing_probe_forward_backward_200() {
    let cam = sphere_cameras(3, 200)[1];
    for count in [20_000usize, 50_000] {
        let params = GaussianParams::from_scene(&generate(Builtin::Ball, count, 3, 1));
        let opts = RasterOptions::default();
        let d = vec![1e-3f32; 200 * 200 * 3];
        let mut adam = Adam::new(&params);
        let mut stepped = params.clone();
        let rates = StepRates {
            position: 1e-4,
            sh_dc: 1e-3,
            sh_rest: 1e-4,
            opacity: 0.05,
            scaling: 5e-3,
            rotation: 1e-3,
        };
        let mut times = Vec::new();
        for _ in 0..12 {
            let t = std::time::Instant::now();
            let fwd = diff_raster::forward(&params, &cam, &opts);
            let t_fwd = t.elapsed().as_secs_f64() * 1e3;
            let b = diff_raster::backward(&params, &fwd, &d);
            let t_all = t.elapsed().as_secs_f64() * 1e3;
            let t = std::time::Instant::now();
            let loss = metrics::training_loss(&fwd.rgb, &d, 200, 200, 0.2);
            let t_loss = t.elapsed().as_secs_f64() * 1e3;
            let t = std::time::Instant::now();
            adam.step(&mut stepped, &b.grads, &rates);
            let t_adam = t.elapsed().as_secs_f64() * 1e3;
            std::hint::black_box((b, loss));
            times.push((t_fwd, t_all, t_loss, t_adam));
        }
        times.sort_by(|a, b| a.1.total_cmp(&b.1));
        let (f, all, l, a) = times[times.len() / 2];
        println!(
            "{count} Gaussians, 200×200, {} threads: forward {f:.1} ms, forward+backward {all:.1} ms, \
             loss {l:.1} ms, Adam {a:.1} ms (median of 12)",
            rayon::current_num_threads()
        );
    }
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

/// Writes split `split` of `set` as a NeRF-synthetic folder: opaque RGBA PNGs and transforms.
fn write_split(root: &std::path::Path, split: &str, set: &Dataset) {
    std::fs::create_dir_all(root.join(split)).unwrap();
    let frames: Vec<serde_json::Value> = set
        .views
        .iter()
        .map(|v| {
            let rgba = v.rgb.chunks_exact(3).flat_map(|p| [p[0], p[1], p[2], 1.0]).collect();
            let (width, height) = (v.camera.width, v.camera.height);
            let png = physsplat::render::Image { width, height, rgba }.encode_png(true);
            std::fs::write(root.join(format!("{split}/{}.png", v.name)), png).unwrap();
            serde_json::json!({
                "file_path": format!("./{split}/{}", v.name),
                "transform_matrix": blender_matrix(&v.camera),
            })
        })
        .collect();
    let cam = set.views[0].camera;
    let angle_x = 2.0 * (0.5 * cam.width as f32 / cam.fx).atan();
    let doc = serde_json::json!({ "camera_angle_x": angle_x, "frames": frames });
    std::fs::write(root.join(format!("transforms_{split}.json")), doc.to_string()).unwrap();
}

fn physsplat(dir: &std::path::Path, args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_physsplat"))
        .args(args)
        .current_dir(dir)
        .env("RUST_LOG", "physsplat=warn")
        .output()
        .expect("the physsplat binary runs")
}

#[test]
fn train_command_writes_ply_and_cameras_and_scores_test_rest() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let all = sphere_cameras(12, 32);
    write_split(&data, "train", &procedural_dataset(Builtin::Ball, 600, &all[..8], "train"));
    write_split(&data, "test_rest", &procedural_dataset(Builtin::Ball, 600, &all[8..], "test"));
    std::fs::create_dir_all(tmp.path().join("out")).unwrap();
    let args =
        ["train", "data", "--out", "out/scene.ply", "--iterations", "60", "--init-count", "300"];
    let out = physsplat(tmp.path(), &args);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("test_rest: mean PSNR"), "{stdout}");
    assert!(stdout.contains("p99 max S / min S"), "{stdout}");
    let scene = load::load_scene(&tmp.path().join("out/scene.ply")).unwrap();
    assert!(!scene.is_empty() && scene.sh_degree == 3);
    // cameras.json in the 3DGS format, read back by the project's own parser.
    let json = std::fs::read_to_string(tmp.path().join("out/cameras.json")).unwrap();
    let cams = physsplat::render::camera_files::parse_3dgs_cameras(&json).unwrap();
    assert_eq!(cams.len(), 8);
    for (got, want) in cams.iter().zip(&all[..8]) {
        assert!((got.position() - want.position()).length() < 1e-4);
        assert!((got.rotation - want.rotation).abs_diff_eq(glam::Mat3::ZERO, 1e-5));
        assert!((got.fx - want.fx).abs() < 1e-3);
    }

    // A plain ASCII point cloud as the start.
    let points = generate(Builtin::Ball, 200, 0, 9);
    let mut ply = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\n\
         property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n\
         end_header\n",
        points.len()
    );
    for p in &points.positions {
        ply.push_str(&format!("{} {} {} 200 100 50\n", p.x, p.y, p.z));
    }
    std::fs::write(tmp.path().join("points.ply"), ply).unwrap();
    let args = [
        "train",
        "data",
        "--out",
        "out/from_points.ply",
        "--iterations",
        "20",
        "--init-points",
        "points.ply",
        "--no-eval",
    ];
    let out = physsplat(tmp.path(), &args);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let from_points = load::load_scene(&tmp.path().join("out/from_points.ply")).unwrap();
    assert!(from_points.len() >= 100, "started from the 200 points: {}", from_points.len());
    std::fs::write(tmp.path().join("junk.ply"), "ply\nnonsense").unwrap();
    let args = ["train", "data", "--out", "y.ply", "--init-points", "junk.ply", "--no-eval"];
    let out = physsplat(tmp.path(), &args);
    assert_eq!(out.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&out.stderr).contains("junk.ply"));

    // Bad input: exit 3 with the dataset named; bad flags: exit 2.
    let out = physsplat(tmp.path(), &["train", "nowhere", "--out", "out/x.ply"]);
    assert_eq!(out.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&out.stderr).contains("nowhere"));
    let out = physsplat(tmp.path(), &["train", "data", "--out", "x.ply", "--eval", "test_bend"]);
    assert_eq!(out.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&out.stderr).contains("test_bend"));
    assert!(!tmp.path().join("x.ply").exists(), "nothing is trained before the splits load");
    let out = physsplat(tmp.path(), &["train", "data", "--out", "x.ply", "--aniso-ratio", "0.5"]);
    assert_eq!(out.status.code(), Some(2));
    // An unusable --out is refused before training, not after it.
    let out = physsplat(tmp.path(), &["train", "data", "--out", "out", "--no-eval"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("is a folder"));
    std::fs::write(tmp.path().join("file"), "").unwrap();
    let start = std::time::Instant::now();
    let args = ["train", "data", "--out", "file/x.ply", "--iterations", "100000", "--no-eval"];
    let out = physsplat(tmp.path(), &args);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cannot create the folder") && err.contains("file"), "{err}");
    assert!(start.elapsed().as_secs() < 60, "it failed before 100000 iterations of training");
}
