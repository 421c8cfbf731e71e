//! `physsplat train`: reconstruct a 3DGS scene from a NeRF-synthetic / Blender dataset, write it
//! as a 3DGS PLY with `cameras.json` beside it, and score it on a test split.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Args;
use glam::Vec3;
use indicatif::{ProgressBar, ProgressStyle};

use super::args::{GlobalArgs, ProgressMode};
use super::exit::{Exit, ExitClass, Failure, WithExit};
use super::logging;
use crate::atomic_file;
use crate::render::{Camera, CpuRenderer};
use crate::scene::{load, ply, repair};
use crate::train::dataset::{self, Background, DatasetError, load_split};
use crate::train::metrics;
use crate::train::trainer::{self, Init, TrainOptions, TrainProgress};

/// Arguments of `physsplat train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// A NeRF-synthetic / Blender dataset folder with `transforms_train.json` and its images.
    pub dataset: PathBuf,
    /// The scene to write (3DGS PLY); `cameras.json` is written beside it.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Training iterations; the SH, densification and opacity-reset schedule scales with them.
    #[arg(long, default_value_t = trainer::DEFAULT_ITERATIONS)]
    pub iterations: u32,
    /// r of the anisotropy regulariser mean(max(max S / min S, r) − r) (PhysGaussian Eq. 12),
    /// ≥ 1 (default 3). Giving it turns the regulariser on with weight 1 unless --aniso-weight
    /// says otherwise.
    #[arg(long, value_name = "R")]
    pub aniso_ratio: Option<f32>,
    /// Weight of the anisotropy regulariser, ≥ 0 (0: off). Default: 1 with --aniso-ratio, else 0
    /// (off).
    #[arg(long, value_name = "W")]
    pub aniso_weight: Option<f32>,
    /// Background the images are composited on and the scene rendered over.
    #[arg(long, value_enum, default_value_t = Background::Black)]
    pub background: Background,
    /// Seed of the initial points, the view order and the splits. Same seed, same PLY.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Split to score the result on (default: test_rest when the dataset has it).
    #[arg(long, value_name = "SPLIT")]
    pub eval: Option<String>,
    /// Do not score the result.
    #[arg(long, conflicts_with = "eval")]
    pub no_eval: bool,
    /// Start from this point cloud instead of random points in the cameras' common view: a PLY
    /// with `x y z` (and optional `red green blue`), or a 3DGS PLY (positions and DC colours).
    #[arg(long, value_name = "PLY")]
    pub init_points: Option<PathBuf>,
    /// Random initial points (without --init-points).
    #[arg(long, default_value_t = trainer::DEFAULT_INIT_POINTS, value_name = "N")]
    pub init_count: usize,
    #[command(flatten)]
    pub densify: super::args::DensifyArgs,
    /// Highest SH degree (0..=3).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(0..=3))]
    pub sh_degree: u32,
    #[command(flatten)]
    pub filter: super::args::FilterArgs,
}

/// The regulariser's weight when only --aniso-ratio is given.
const RECOMMENDED_ANISO_WEIGHT: f32 = 1.0;

pub fn train(args: &TrainArgs, global: &GlobalArgs) -> Result<(), Failure> {
    if args.iterations == 0 {
        return Err(Failure::spec(anyhow::anyhow!("--iterations must be at least 1")));
    }
    let (aniso_ratio, aniso_weight) =
        anisotropy(args.aniso_ratio, args.aniso_weight).map_err(Failure::spec)?;
    if args.init_count == 0 {
        return Err(Failure::spec(anyhow::anyhow!("--init-count must be at least 1")));
    }
    let created = prepare_output(&args.out)?;
    let result = train_into(args, global, aniso_ratio, aniso_weight);
    if result.is_err() {
        // A failed run leaves no empty folders behind; folders that hold anything are kept.
        for dir in created.iter().rev() {
            let _ = std::fs::remove_dir(dir);
        }
    }
    result
}

/// Trains and writes `--out`, whose folder exists.
fn train_into(
    args: &TrainArgs,
    global: &GlobalArgs,
    aniso_ratio: f32,
    aniso_weight: f32,
) -> Result<(), Failure> {
    let train_set = load_split(&args.dataset, "train", args.background).exit(Exit::BadInput)?;
    let eval_split = match (&args.eval, args.no_eval) {
        (_, true) => None,
        (Some(split), false) => Some(split.clone()),
        (None, false) => dataset::transforms_path(&args.dataset, "test_rest")
            .is_file()
            .then(|| "test_rest".to_string()),
    };
    // Load the evaluation split first, so a broken one fails before minutes of training.
    let eval_set = match &eval_split {
        Some(split) => Some(load_split(&args.dataset, split, args.background).map_err(|e| {
            let flag = match e {
                DatasetError::NoTransforms { .. } => "; choose one with --eval, or --no-eval",
                _ => "",
            };
            Failure::input(anyhow::anyhow!("{e}{flag}"))
        })?),
        None => None,
    };

    let mut options = TrainOptions::for_iterations(args.iterations);
    options.seed = args.seed;
    options.background = args.background;
    options.aniso_ratio = aniso_ratio;
    options.aniso_weight = aniso_weight;
    options.sh_degree = args.sh_degree;
    options.filter = args.filter.filter();
    args.densify.apply(&mut options.densify);
    options.init = match &args.init_points {
        Some(path) => point_cloud(path)?,
        None => Init::Random { count: args.init_count },
    };
    let (w, h) = train_set.image_size();
    tracing::info!(
        "training on {} views of {}×{} from {} for {} iterations",
        train_set.views.len(),
        w,
        h,
        args.dataset.display(),
        args.iterations
    );

    let mut bar = TrainBar::new(global.progress, args.iterations);
    let start = Instant::now();
    let output = trainer::train(&train_set, &options, &mut |p| bar.update(p)).map_err(|e| {
        let exit = match e {
            trainer::TrainError::Diverged { .. } => Exit::Unstable,
            _ => Exit::BadInput,
        };
        Failure::new(exit, e)
    })?;
    let seconds = start.elapsed().as_secs_f64();
    drop(bar);

    let scene = output.params.to_scene();
    load::save_ply(&args.out, &scene).exit(Exit::Transient)?;
    let cameras_path = args.out.with_file_name("cameras.json");
    let cameras: Vec<(String, Camera)> =
        train_set.views.iter().map(|v| (v.name.clone(), v.camera)).collect();
    atomic_file::write(&cameras_path, cameras_json(&cameras).as_bytes()).map_err(|e| {
        Failure::transient(anyhow::anyhow!("cannot write `{}`: {e}", cameras_path.display()))
    })?;
    let p99 = trainer::anisotropy_percentile(&scene.log_scales, 0.99);
    println!(
        "wrote {} ({} Gaussians) and {}",
        args.out.display(),
        scene.len(),
        cameras_path.display()
    );
    println!(
        "training: {} iterations in {:.1} s, final loss {:.4}, train PSNR {:.2} dB",
        args.iterations, seconds, output.last.loss, output.last.psnr
    );
    println!("Gaussians {}  p99 max S / min S {:.3}", scene.len(), p99);
    if let Some(eval_set) = eval_set {
        let e = metrics::evaluate(&mut CpuRenderer, &scene, &eval_set, args.filter.filter())?;
        println!(
            "{}: mean PSNR {:.2} SSIM {:.4} over {} views",
            e.split,
            e.mean_psnr,
            e.mean_ssim,
            e.images.len()
        );
    }
    Ok(())
}

/// Checks before minutes of training that the scene can be written: `--out` is not a folder, and
/// its folder exists (created when missing) and takes files. Returns the folders it created,
/// outermost first.
fn prepare_output(out: &Path) -> Result<Vec<PathBuf>, Failure> {
    if out.is_dir() {
        return Err(Failure::spec(anyhow::anyhow!(
            "--out `{}` is a folder; give the scene file to write, e.g. `{}`",
            out.display(),
            out.join("scene.ply").display()
        )));
    }
    let dir = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let created: Vec<PathBuf> = {
        let mut missing: Vec<PathBuf> = dir
            .ancestors()
            .take_while(|d| !d.as_os_str().is_empty() && !d.exists())
            .map(Path::to_path_buf)
            .collect();
        missing.reverse();
        missing
    };
    let remove_created = || {
        for d in created.iter().rev() {
            let _ = std::fs::remove_dir(d);
        }
    };
    std::fs::create_dir_all(&dir).map_err(|e| {
        remove_created();
        Failure::transient(anyhow::anyhow!("cannot create the folder `{}`: {e}", dir.display()))
    })?;
    let probe = dir.join(format!(".physsplat-write-test-{}", std::process::id()));
    std::fs::write(&probe, b"").map_err(|e| {
        remove_created();
        Failure::transient(anyhow::anyhow!("cannot write into `{}`: {e}", dir.display()))
    })?;
    let _ = std::fs::remove_file(&probe);
    Ok(created)
}

/// The initial point cloud: a plain PLY point cloud (`x y z`, optional `red green blue`, as
/// COLMAP's `points3D.ply` or 3DGS's random `points3d.ply`), or a 3DGS PLY (positions and DC
/// colours).
fn point_cloud(path: &Path) -> Result<Init, Failure> {
    let bytes = std::fs::read(path).map_err(|e| {
        Failure::input(anyhow::anyhow!("cannot read the point cloud `{}`: {e}", path.display()))
    })?;
    let (positions, colors) =
        match ply::parse_points(&bytes) {
            Ok(points) => (points.positions, points.colors),
            Err(plain_error) => {
                let mut scene = load::parse_scene(path, &bytes).map_err(|e| {
                Failure::new(plain_error.exit(), anyhow::anyhow!(
                    "`{}` is neither a PLY point cloud ({plain_error}) nor a 3DGS scene ({e})",
                    path.display()
                ))
            })?;
                let report = repair::drop_invalid(&mut scene);
                if !report.is_clean() {
                    tracing::warn!("{}: {report}", path.display());
                }
                let k = scene.sh_coeffs() * 3;
                let colors = scene
                    .sh
                    .chunks_exact(k)
                    .map(|c| {
                        let rgb = crate::render::sh::dc_to_rgb(Vec3::new(c[0], c[1], c[2]));
                        rgb.clamp(Vec3::ZERO, Vec3::ONE)
                    })
                    .collect();
                (scene.positions, colors)
            }
        };
    // Only finite points are usable.
    let (positions, colors): (Vec<Vec3>, Vec<Vec3>) =
        positions.into_iter().zip(colors).filter(|(p, c)| p.is_finite() && c.is_finite()).unzip();
    if positions.is_empty() {
        return Err(Failure::input(anyhow::anyhow!(
            "the point cloud `{}` has no usable points",
            path.display()
        )));
    }
    Ok(Init::Points { positions, colors })
}

/// 3DGS `cameras.json`: per camera id, img_name, width, height, position, rotation
/// (camera-to-world, rows, OpenCV axes), fy, fx.
pub fn cameras_json(cameras: &[(String, Camera)]) -> String {
    let entries: Vec<serde_json::Value> = cameras
        .iter()
        .enumerate()
        .map(|(id, (name, cam))| {
            let c2w = cam.rotation.transpose();
            let rows: Vec<[f32; 3]> = (0..3).map(|r| c2w.row(r).to_array()).collect();
            serde_json::json!({
                "id": id,
                "img_name": name,
                "width": cam.width,
                "height": cam.height,
                "position": cam.position().to_array(),
                "rotation": rows,
                "fy": cam.fy,
                "fx": cam.fx,
            })
        })
        .collect();
    serde_json::Value::Array(entries).to_string()
}

/// Training progress: a bar with loss, PSNR and Gaussian count on a terminal, plain log lines
/// otherwise, or Open Job Description lines (as `super::progress::Progress`).
struct TrainBar {
    bar: Option<ProgressBar>,
    plain: bool,
    openjd: bool,
    last_line: Instant,
}

const PLAIN_INTERVAL: Duration = Duration::from_secs(5);

impl TrainBar {
    fn new(mode: ProgressMode, total: u32) -> Self {
        let terminal = std::io::stderr().is_terminal();
        let use_bar = matches!(mode, ProgressMode::Bar) || (mode == ProgressMode::Auto && terminal);
        let bar = use_bar.then(|| {
            let bar = ProgressBar::new(total as u64);
            let style = ProgressStyle::with_template(
                "{prefix:>8} [{bar:30.cyan/blue}] {pos}/{len} {per_sec} ETA {eta} {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
            bar.set_style(style);
            bar.set_prefix("train");
            logging::set_active_bar(Some(bar.clone()));
            bar
        });
        let openjd = mode == ProgressMode::Openjd;
        if openjd {
            println!("openjd_status: train");
        }
        Self {
            bar,
            plain: mode == ProgressMode::Plain || (mode == ProgressMode::Auto && !terminal),
            openjd,
            last_line: Instant::now(),
        }
    }

    fn update(&mut self, p: &TrainProgress) {
        let msg = format!(
            "loss {:.4} PSNR {:.2} Gaussians {} SH {}",
            p.loss, p.psnr, p.gaussians, p.sh_degree
        );
        if let Some(bar) = &self.bar {
            bar.set_position(p.iteration as u64);
            bar.set_message(msg.clone());
        }
        let now = Instant::now();
        let last = p.iteration >= p.iterations;
        if self.plain && (now - self.last_line >= PLAIN_INTERVAL || last) {
            tracing::info!("train: {}/{} {msg}", p.iteration, p.iterations);
            self.last_line = now;
        }
        if self.openjd {
            let pct = 100.0 * p.iteration as f64 / p.iterations.max(1) as f64;
            println!("openjd_progress: {pct:.1}");
            let _ = std::io::stdout().flush();
        }
    }
}

impl Drop for TrainBar {
    fn drop(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
            logging::set_active_bar(None);
        }
    }
}

/// The regulariser's (r, weight) from `--aniso-ratio` and `--aniso-weight`. A ratio given asks for
/// the regulariser: with the weight at its default of 0 it would do nothing, so a ratio alone
/// takes the weight PhysGaussian recommends, 1.
fn anisotropy(ratio: Option<f32>, weight: Option<f32>) -> Result<(f32, f32), anyhow::Error> {
    let r = ratio.unwrap_or(trainer::DEFAULT_ANISO_RATIO);
    if !(r >= 1.0 && r.is_finite()) {
        anyhow::bail!("--aniso-ratio must be a number ≥ 1 (max scale / min scale), got {r}");
    }
    let w = weight.unwrap_or(if ratio.is_some() { RECOMMENDED_ANISO_WEIGHT } else { 0.0 });
    if !(w >= 0.0 && w.is_finite()) {
        anyhow::bail!("--aniso-weight must be a number ≥ 0, got {w}");
    }
    Ok((r, w))
}

#[cfg(test)]
mod anisotropy_tests {
    use super::*;

    #[test]
    fn a_ratio_alone_turns_the_regulariser_on() {
        let r = trainer::DEFAULT_ANISO_RATIO;
        assert_eq!(anisotropy(None, None).unwrap(), (r, 0.0));
        assert_eq!(anisotropy(Some(3.0), None).unwrap(), (3.0, 1.0));
        assert_eq!(anisotropy(Some(3.0), Some(0.0)).unwrap(), (3.0, 0.0));
        assert_eq!(anisotropy(None, Some(2.0)).unwrap(), (r, 2.0));
        assert!(anisotropy(Some(0.5), None).unwrap_err().to_string().contains("≥ 1"));
        assert!(anisotropy(None, Some(-1.0)).unwrap_err().to_string().contains("≥ 0"));
    }
}
