//! Command-line flags (clap). Parsing only; the commands live in their own modules.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

use crate::scene::procedural::Builtin;

/// Turns a trained 3D Gaussian Splatting scene into a physically simulated video.
///
/// A job is a TOML spec (scene, camera path, render settings, outputs). Exit codes: 0 done,
/// 1 failed but worth retrying, 2 invalid spec or command line, 3 bad input data, 4 simulation
/// unstable, 5 ran and found a regression (`bench lattice --baseline`), 75 interrupted after a
/// checkpoint, 76 GPU error.
#[derive(Debug, Parser)]
#[command(name = "physsplat", version, about, long_about, max_term_width = 100)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    #[command(flatten)]
    pub global: GlobalArgs,
}

#[derive(Debug, Args)]
pub struct GlobalArgs {
    /// Log detail: error, warn, info, debug or trace (RUST_LOG, when set, takes precedence).
    #[arg(long, global = true, default_value = "info", value_name = "LEVEL")]
    pub log_level: String,
    /// How to show progress: `auto` draws bars on a terminal and prints plain lines otherwise;
    /// `openjd` prints `openjd_progress:`/`openjd_status:` lines on stdout for Open Job Description
    /// runners.
    #[arg(long, global = true, value_enum, default_value_t = ProgressMode::Auto)]
    pub progress: ProgressMode,
    /// Size of the thread pool that simulates, renders, trains and evaluates (default: one
    /// thread per core). Outputs do not depend on it.
    #[arg(long, global = true, value_name = "N")]
    pub threads: Option<usize>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ProgressMode {
    Auto,
    Bar,
    Plain,
    Openjd,
    None,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a job end to end: simulate (when it has a [material]), render every frame, encode.
    ///
    /// Outputs go to `<output_dir>/<job name>/` (job.resolved.toml, manifest.json, sim/, frames/,
    /// video.mp4, logs/). Each stage resumes: the simulation from its newest valid checkpoint,
    /// the render from the frames already rendered from the same inputs. SIGTERM, SIGINT or SIGUSR1
    /// write a checkpoint and exit 75. The video's path is printed on stdout.
    Run(RunArgs),
    /// The simulate stage: MPM frames into MCAP files in `sim/`, resuming from the newest valid
    /// checkpoint unless --fresh. A job without [material] has nothing to simulate.
    Simulate(RunArgs),
    /// The render stage: frames (from `sim/` for simulated jobs) into `frames/NNNNN.png`, skipping
    /// frames already rendered from the same inputs.
    Render(RenderArgs),
    /// The encode stage: `frames/` into `video.mp4`.
    Encode(RunArgs),
    /// Remove a job's outputs: its folder under `<output_dir>/<job name>/` (sim/, frames/,
    /// logs/, manifest.json, job.resolved.toml and video.mp4 unless --keep-video). Refused for
    /// a folder another spec made and while a stage of the job runs; prints what it removed.
    Clean(CleanArgs),
    /// Queue a job for the local scheduler (validated first); prints its ID.
    Submit(crate::cli::farm::SubmitArgs),
    /// Run queued jobs stage by stage, as child processes, until stopped (or the queue is empty
    /// with --once). SIGTERM or SIGINT checkpoints the running stages and requeues them.
    #[command(alias = "serve")]
    Worker(crate::cli::farm::WorkerArgs),
    /// Show the queue: each job's state, stage, progress, attempts and last error.
    Status(crate::cli::farm::StatusArgs),
    /// Cancel a queued job, or stop a running one and mark it cancelled.
    Cancel(crate::cli::farm::CancelArgs),
    /// Queue a failed or cancelled job again, at the stage it stopped at.
    Retry(crate::cli::farm::RetryArgs),
    /// Change the priority of a queued job.
    Priority(crate::cli::farm::PriorityArgs),
    /// Serve the queue as a web page and a JSON API (queue, jobs, workers, notifications;
    /// cancel, retry, priority, submit).
    ///
    /// Listens on 127.0.0.1:8750 by default; any other address needs --token-file, and every
    /// request then needs the token (open `http://HOST:PORT/?token=TOKEN` once in a browser, or
    /// send `Authorization: Bearer TOKEN`). The API is listed at `/api` and in the README.
    Dashboard(crate::cli::dashboard::DashboardArgs),
    /// Check job specs without running them: syntax, unknown keys, types, ranges, input files.
    Validate(ValidateArgs),
    /// Print the JSON Schema of the job spec, for editor completion and validation.
    Schema,
    /// List the GPU adapters this machine has (name, API, kind, driver, buffer and dispatch
    /// limits) and say which one a job would render on with `backend = "auto"` and `"gpu"`, and
    /// why. PHYSSPLAT_ADAPTER=NAME picks an adapter by a part of its name (the only way to use a
    /// software one such as `llvmpipe`).
    Devices,
    /// Render one view of a scene file (or a built-in scene) to a PNG, for a quick look.
    RenderScene(RenderSceneArgs),
    /// Measure performance and print a table (times are medians over repeats).
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Convert an official PhysGaussian config (config/*.json) and its model folder into a job spec.
    ///
    /// Prints the TOML, or writes it to `--out`. Exit code 3 when the config or folder is unusable.
    ImportPhysgaussian(crate::cli::import::ImportArgs),
    /// Write files that run a job's stages on a farm manager: Slurm batch scripts or an Open Job
    /// Description template. Paths in them are absolute; outputs go to shared storage.
    #[command(subcommand)]
    Export(crate::cli::export::ExportCommand),
    /// Score a scene on a dataset split: render each camera, print PSNR and SSIM per image and
    /// their means. Exit code 3 when the scene or the dataset is unusable.
    Eval(crate::cli::eval::EvalArgs),
    /// Train a 3DGS scene on a NeRF-synthetic / Blender dataset (with PhysGaussian's anisotropy
    /// regulariser on request); writes the PLY and `cameras.json` and scores a test split.
    /// Exit code 3 when the dataset is unusable.
    Train(crate::cli::train::TrainArgs),
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Time the CPU rasteriser on a scene file or a built-in scene, one frame at a time.
    Render(BenchRenderArgs),
    /// Time the CPU MPM solver on the peer benchmarks' falling elastic cube.
    ///
    /// The problem of `shared/peers/*_mpm3d.py`: an m³-particle fixed-corotated cube at 8 particles
    /// per cell falling onto the floor of a [0,1]³ grid. Prints particle-substeps per second (the
    /// median of the timed windows, after warm-up), threads, memory per particle and the end state
    /// the peers print.
    Sim(BenchSimArgs),
    /// Reproduce the paper's lattice deformation table (Table 1) on Blender lattice datasets.
    ///
    /// Per dataset: train a 3DGS scene on its undeformed views (or reuse the one trained before
    /// from the same inputs, or score `--scene`), score `test_rest`, then deform the Gaussians with
    /// each `lattice_<op>.json` the way each method of the table does and score every
    /// `test_<op>` view. Writes REPORT_DIR/table.md, results.json, results.csv, per_view.csv,
    /// strips/<object>_<op>.png (ground truth | each row | error of Ours) and
    /// plots/<object>_<op>.svg (PSNR per view); trained scenes stay in REPORT_DIR/scenes/ and each
    /// operator's scores in REPORT_DIR/cells/, so a rerun (or a run killed halfway) keeps them.
    /// Exit code 5 when --baseline is given and a cell dropped by more than --tolerance.
    Lattice(BenchLatticeArgs),
    /// Time writing a simulated job's frames to an MCAP segment, as the simulate stage's writer
    /// thread does: seconds and bytes per frame and per Gaussian, in f32 and f16 precision
    /// (`output.segment_precision`). Give --dir on the disk a job writes to.
    Segment(BenchSegmentArgs),
}

#[derive(Debug, Args)]
pub struct BenchSegmentArgs {
    /// Gaussians a frame.
    #[arg(long, default_value_t = 1_000_000, value_name = "N")]
    pub count: usize,
    /// Frames to write (one checkpoint interval: one segment, or one a writer thread).
    #[arg(long, default_value_t = 10, value_name = "N")]
    pub frames: u32,
    /// Which precisions to time.
    #[arg(long, value_enum, default_value_t = SegmentPrecisionArg::Both)]
    pub precision: SegmentPrecisionArg,
    /// Where to write the segments (a temporary folder in it, removed afterwards).
    #[arg(long, default_value_os_t = std::env::temp_dir(), value_name = "DIR")]
    pub dir: PathBuf,
    /// Writer threads and reader threads [default: as the stages have them,
    /// `PHYSSPLAT_FILE_THREADS` or a quarter of the CPUs, 1 to 4].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=64))]
    pub file_threads: Option<u16>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SegmentPrecisionArg {
    F32,
    F16,
    Both,
}

#[derive(Debug, Args)]
pub struct BenchLatticeArgs {
    /// Dataset folders: NeRF-synthetic splits (transforms_train.json, transforms_test_<op>.json)
    /// with lattice_<op>.json, as in `../shared/data/lattice/` (see the README).
    #[arg(required_unless_present = "scene", value_name = "DATASET")]
    pub datasets: Vec<PathBuf>,
    /// The report folder (created when missing).
    #[arg(long, value_name = "REPORT_DIR")]
    pub out: PathBuf,
    /// Training iterations.
    #[arg(long, default_value_t = crate::train::trainer::DEFAULT_ITERATIONS)]
    pub iterations: u32,
    /// Weight of the anisotropy regulariser in training (0: off), as `physsplat train`.
    #[arg(long, default_value_t = 0.0)]
    pub aniso_weight: f32,
    /// r of the anisotropy regulariser, as `physsplat train`.
    #[arg(long, default_value_t = crate::train::trainer::DEFAULT_ANISO_RATIO)]
    pub aniso_ratio: f32,
    /// Seed of training (initial points, view order), as `physsplat train`.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Random initial points of training.
    #[arg(long, default_value_t = crate::train::trainer::DEFAULT_INIT_POINTS, value_name = "N")]
    pub init_count: usize,
    #[command(flatten)]
    pub densify: DensifyArgs,
    /// Highest SH degree of training (0..=3), as `physsplat train`.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(0..=3))]
    pub sh_degree: u32,
    /// Train and score with this screen-space filter, as `physsplat train` (a `--scene` is
    /// then rendered with it too).
    #[command(flatten)]
    pub filter: FilterArgs,
    /// Other training settings for some datasets: WHICH is `emission` or `lit` (the datasets
    /// whose meta.json records that shading) or a dataset's name, each KEY the name of one of
    /// the training flags above (iterations, sh-degree, aniso-weight, aniso-ratio, seed,
    /// init-count, max-gaussians, densify-threshold). Repeatable; a name wins over a shading,
    /// a later one over an earlier. E.g. `--for emission:sh-degree=0,iterations=12000`.
    #[arg(long = "for", value_name = "WHICH:KEY=VALUE,...", value_parser = parse_override)]
    pub for_datasets: Vec<crate::bench::training::Override>,
    /// Score a scene trained elsewhere instead of training: a 3DGS PLY in the dataset's world
    /// frame. DATASET is a dataset folder as given or its name; repeatable.
    #[arg(long, value_name = "DATASET=PLY", value_parser = parse_scene_for)]
    pub scene: Vec<(String, PathBuf)>,
    /// Score only these operators (default: every lattice_<op>.json with its test split).
    #[arg(long, value_delimiter = ',', value_name = "OP,...")]
    pub ops: Option<Vec<String>>,
    /// Score only the first N views of each test split (default: all).
    #[arg(long, value_name = "N")]
    pub views: Option<usize>,
    /// Lattice steps of the incremental row (Eq. 10) from rest to the deformed lattice.
    #[arg(long, default_value_t = crate::bench::rows::DEFAULT_INCREMENTAL_STEPS, value_name = "N")]
    pub incremental_steps: u32,
    /// The test view (index in the split) shown in the strips.
    #[arg(long, default_value_t = 0, value_name = "INDEX")]
    pub strip_view: usize,
    /// Also write every row's render of every test view as
    /// DIR/<object>/<op>/<row>/<image name>.png (8-bit RGB, on black). Operators are then scored
    /// again even when REPORT_DIR/cells/ holds their scores, since the renders are not kept there.
    #[arg(long, value_name = "DIR")]
    pub save_images: Option<PathBuf>,
    /// Train and score again even when REPORT_DIR/scenes/ holds a scene trained from the same
    /// inputs and REPORT_DIR/cells/ the scores of the same scene, split, lattice and build.
    #[arg(long)]
    pub retrain: bool,
    /// A previous run's results.json: report every cell whose PSNR dropped by more than
    /// --tolerance and exit 5 when there is one; new and missing cells are listed, not fatal.
    #[arg(long, value_name = "PREVIOUS/results.json")]
    pub baseline: Option<PathBuf>,
    /// The PSNR drop, in dB, that --baseline counts as a regression.
    #[arg(long, default_value_t = 0.3, value_name = "DB")]
    pub tolerance: f64,
}

fn parse_override(s: &str) -> Result<crate::bench::training::Override, String> {
    crate::bench::training::Override::parse(s)
}

/// Parses `DATASET=PLY`.
fn parse_scene_for(s: &str) -> Result<(String, PathBuf), String> {
    match s.split_once('=') {
        Some((d, p)) if !d.is_empty() && !p.is_empty() => Ok((d.to_string(), PathBuf::from(p))),
        _ => Err(format!(
            "`{s}` is not DATASET=PLY: give a dataset (folder or name) and a 3DGS PLY, e.g. \
             suzanne=out/suzanne.ply"
        )),
    }
}

#[derive(Debug, Args)]
pub struct BenchSimArgs {
    /// Problem sizes as M:G pairs: an M³-particle cube on a G³ grid.
    #[arg(long, value_delimiter = ',', value_parser = parse_sim_size,
          default_value = "32:64,50:96,80:128", value_name = "M:G,...")]
    pub sizes: Vec<(usize, usize)>,
    /// Substeps per timed window (default: 100, 30, 10 for up to 32³, 50³ and more particles, as
    /// the peers run them).
    #[arg(long)]
    pub substeps: Option<u32>,
    /// Untimed substeps first (default: 20, 10, 5 by size, as the peers).
    #[arg(long)]
    pub warmup: Option<u32>,
    /// Timed windows; the median is reported.
    #[arg(long, default_value_t = 3)]
    pub repeats: u32,
    /// The solver to time. On the GPU a window is one frame of substeps, one submission, timed
    /// until its checks are read back.
    #[arg(long, value_enum, default_value_t = BackendArg::Cpu)]
    pub backend: BackendArg,
    /// Time the CPU solver on the same problem too, and print the ratio.
    #[arg(long)]
    pub with_cpu: bool,
}

/// Parses `M:G` (cube side in particles, grid nodes per axis).
fn parse_sim_size(s: &str) -> Result<(usize, usize), String> {
    let bad =
        || format!("`{s}` is not a size: give M:G, e.g. 32:64 for 32³ particles on 64³ nodes");
    let (m, g) = s.trim().split_once(':').ok_or_else(bad)?;
    let (m, g) = (m.parse::<usize>().map_err(|_| bad())?, g.parse::<usize>().map_err(|_| bad())?);
    if m < 2 || g < 8 {
        return Err(bad());
    }
    Ok((m, g))
}

#[derive(Debug, Args)]
pub struct BenchRenderArgs {
    /// A 3DGS `.ply` or `.splat` file (default: the built-in scene).
    pub scene: Option<PathBuf>,
    /// Built-in scene to use when no file is given.
    #[arg(long, value_enum, default_value_t = BuiltinArg::Ball)]
    pub builtin: BuiltinArg,
    /// Gaussians in the built-in scene.
    #[arg(long, default_value_t = 1_000_000)]
    pub count: usize,
    #[arg(long, default_value_t = 1920)]
    pub width: u32,
    #[arg(long, default_value_t = 1080)]
    pub height: u32,
    /// World up axis of the scene (x, y, z, -x, -y, -z).
    #[arg(long, default_value = "z", allow_hyphen_values = true)]
    pub up: String,
    /// Timed frames (after one warm-up frame); the camera turns 360/N degrees between them.
    #[arg(long, default_value_t = 5)]
    pub repeats: u32,
    /// The renderer to time (a frame's time includes uploading the Gaussians and reading the
    /// image back).
    #[arg(long, value_enum, default_value_t = BackendArg::Auto)]
    pub backend: BackendArg,
    /// Time the CPU rasteriser on the same frames too, and print the ratio and the PSNR between
    /// the two backends' images.
    #[arg(long)]
    pub with_cpu: bool,
    /// Copy the centres, covariances and SH rotations to the device every frame, as rendering a
    /// simulated job does; otherwise the whole scene stays on the device after the first frame.
    #[arg(long)]
    pub moving: bool,
}

/// `--set` and `--preview`: changes to a spec made on the command line, checked as if written in
/// the file.
#[derive(Debug, Clone, Default, Args)]
pub struct SpecArgs {
    /// Override a spec key as if the file said so, e.g. `--set simulation.substep_dt=1e-4`
    /// (repeatable; a later one wins). VALUE is TOML (24, 1e-4, true, "text", [1, 0, 0],
    /// { kind = "walls" }); anything else is a string (`--set scene.path=scenes/a.ply`, relative
    /// to the spec's folder as in the file). A number in the path indexes an array of tables,
    /// `--set boundary.0.kind=walls`; one past the last entry adds one. Checked exactly as the
    /// file: a typo'd key or a bad value fails with the same error, naming the --set argument.
    #[arg(long = "set", value_name = "KEY.PATH=VALUE", value_parser = crate::spec::Override::parse)]
    pub set: Vec<crate::spec::Override>,
    /// A quick, cheap look at the job, in its own folder: `job.name` gets `-preview` (so outputs
    /// go to `<output_dir>/<name>-preview/`), `output.frames` is capped at 24, the image size is
    /// halved and at most 480 px wide (aspect kept; a camera file's size is kept unless the spec
    /// sets both `camera.width` and `camera.height`), and with [material] the
    /// `simulation.grid_resolution` is halved but not below 32 (`simulation.walls` thinned to a
    /// quarter of it where needed) and an enabled `scene.fill.grid_resolution` halved but not
    /// below 16. Applied after --set, to the job they make.
    #[arg(long)]
    pub preview: bool,
}

impl SpecArgs {
    pub fn overrides(&self) -> crate::spec::Overrides {
        crate::spec::Overrides { set: self.set.clone(), preview: self.preview }
    }
}

#[derive(Debug, Args)]
pub struct RunArgs {
    /// The job spec (TOML).
    pub job: PathBuf,
    #[command(flatten)]
    pub spec: SpecArgs,
    /// Folder that receives `<job name>/`, instead of the spec's `job.output_dir`.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Start over: ignore checkpoints and frames left by an earlier run.
    #[arg(long)]
    pub fresh: bool,
    /// Where to simulate and render, overriding the spec's `simulation.backend` and
    /// `render.backend`. The choice is not part of the job's identity: outputs from the same
    /// inputs are reused whichever backend made them.
    #[arg(long, value_enum, value_name = "BACKEND")]
    pub backend: Option<BackendArg>,
    /// The GPU to use: the N-th usable adapter, counted from 0 in the order `physsplat devices`
    /// lists them (a worker started with --gpus gives each GPU stage its own).
    #[arg(long, value_name = "N")]
    pub device: Option<usize>,
}

#[derive(Debug, Args)]
pub struct CleanArgs {
    /// The job spec (TOML) whose outputs to remove.
    pub job: PathBuf,
    // The --set and --preview the job ran with: they name its folder and make its identity.
    #[command(flatten)]
    pub spec: SpecArgs,
    /// Folder that holds `<job name>/`, instead of the spec's `job.output_dir`.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Keep `video.mp4`; remove everything else.
    #[arg(long)]
    pub keep_video: bool,
}

/// The backends a stage can run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BackendArg {
    /// A hardware GPU when there is one, else the CPU (logged and recorded in the manifest).
    Auto,
    /// The CPU solver and rasteriser.
    Cpu,
    /// The GPU, or exit 76 without one (software adapters only when named in
    /// PHYSSPLAT_ADAPTER, e.g. `llvmpipe`).
    Gpu,
}

impl From<BackendArg> for crate::spec::Backend {
    fn from(b: BackendArg) -> Self {
        match b {
            BackendArg::Auto => crate::spec::Backend::Auto,
            BackendArg::Cpu => crate::spec::Backend::Cpu,
            BackendArg::Gpu => crate::spec::Backend::Gpu,
        }
    }
}

#[derive(Debug, Args)]
pub struct RenderArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Render only these frames, e.g. `0-49` or `7` (farms split a job into ranges).
    #[arg(long, value_name = "A-B", value_parser = parse_frame_range)]
    pub frames: Option<(u32, u32)>,
}

/// Parses `A-B` or `A` into an inclusive range.
fn parse_frame_range(s: &str) -> Result<(u32, u32), String> {
    let bad =
        || format!("`{s}` is not a frame range: give `A-B` (inclusive) or a single frame `A`");
    let (a, b) = match s.split_once('-') {
        Some((a, b)) => {
            (a.trim().parse().map_err(|_| bad())?, b.trim().parse().map_err(|_| bad())?)
        }
        None => {
            let a = s.trim().parse().map_err(|_| bad())?;
            (a, a)
        }
    };
    if a > b {
        return Err(format!("`{s}`: the first frame is after the last"));
    }
    Ok((a, b))
}

#[derive(Debug, Args)]
pub struct ValidateArgs {
    /// One or more job specs.
    #[arg(required = true)]
    pub jobs: Vec<PathBuf>,
    // Applied to every spec given.
    #[command(flatten)]
    pub spec: SpecArgs,
    /// Print each spec with every default filled in, and its content hash.
    #[arg(long)]
    pub resolved: bool,
}

#[derive(Debug, Args)]
pub struct RenderSceneArgs {
    /// A 3DGS `.ply` or `.splat` file (omit with `--builtin`).
    #[arg(required_unless_present = "builtin")]
    pub scene: Option<PathBuf>,
    /// Render a built-in procedural scene instead of a file.
    #[arg(long, value_enum, conflicts_with = "scene")]
    pub builtin: Option<BuiltinArg>,
    /// Gaussians in the built-in scene.
    #[arg(long, default_value_t = 20_000)]
    pub count: usize,
    /// Output PNG (a name ending in .png, in a folder that exists).
    #[arg(long, short, default_value = "view.png")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 800)]
    pub width: u32,
    #[arg(long, default_value_t = 600)]
    pub height: u32,
    /// Vertical field of view in degrees.
    #[arg(long, default_value_t = 45.0)]
    pub fov: f32,
    /// Camera azimuth around the up axis, in degrees.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub azimuth: f32,
    /// Camera elevation above the horizontal plane, in degrees.
    #[arg(long, default_value_t = 20.0, allow_negative_numbers = true)]
    pub elevation: f32,
    /// Distance from the scene's centre, > 0 (default: fit the scene's bounds).
    #[arg(long)]
    pub radius: Option<f32>,
    /// World up axis: x, y, z, -x, -y or -z (3DGS captures are often -y).
    #[arg(long, default_value = "z", allow_hyphen_values = true)]
    pub up: String,
    /// Background colour as r,g,b in [0, 1].
    #[arg(long, default_value = "0,0,0", value_parser = parse_rgb, value_name = "R,G,B")]
    pub background: [f32; 3],
    /// Write RGBA (alpha = 1 − transmittance) instead of RGB.
    #[arg(long)]
    pub alpha: bool,
    /// The renderer: a hardware GPU when there is one (`auto`), the CPU, or the GPU (exit 76
    /// without one).
    #[arg(long, value_enum, default_value_t = BackendArg::Auto)]
    pub backend: BackendArg,
    /// Which usable GPU to render on (`physsplat devices` lists them).
    #[arg(long, value_name = "N")]
    pub device: Option<usize>,
    /// The screen-space filter the scene was trained with.
    #[command(flatten)]
    pub filter: FilterArgs,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BuiltinArg {
    Ball,
    Cube,
    Torus,
    Lattice,
}

impl From<BuiltinArg> for Builtin {
    fn from(b: BuiltinArg) -> Self {
        match b {
            BuiltinArg::Ball => Builtin::Ball,
            BuiltinArg::Cube => Builtin::Cube,
            BuiltinArg::Torus => Builtin::Torus,
            BuiltinArg::Lattice => Builtin::Lattice,
        }
    }
}

/// How far training's densification goes.
#[derive(Debug, Clone, Copy, Args)]
pub struct DensifyArgs {
    /// Densification never takes the Gaussian count above this.
    #[arg(long, default_value_t = crate::train::trainer::DEFAULT_MAX_GAUSSIANS, value_name = "N", value_parser = parse_count)]
    pub max_gaussians: usize,
    /// Mean screen-space positional gradient above which a Gaussian is cloned or split (3DGS's
    /// `densify_grad_threshold`). Lower values make more, smaller Gaussians.
    #[arg(
        long,
        default_value_t = crate::train::densify::DensifyOptions::default().grad_threshold,
        value_name = "G",
        value_parser = parse_densify_threshold,
        allow_hyphen_values = true
    )]
    pub densify_threshold: f32,
}

impl DensifyArgs {
    pub fn apply(&self, options: &mut crate::train::densify::DensifyOptions) {
        options.max_gaussians = self.max_gaussians;
        options.grad_threshold = self.densify_threshold;
    }
}

fn parse_count(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("`{s}` is not a whole number")),
    }
}

fn parse_densify_threshold(s: &str) -> Result<f32, String> {
    let v: f32 = s.trim().parse().map_err(|_| format!("`{s}` is not a number"))?;
    if !(v > 0.0 && v.is_finite()) {
        return Err(format!(
            "{v} is not a gradient threshold: give a number above 0 (3DGS uses 0.0002)"
        ));
    }
    Ok(v)
}

/// The screen-space filter of training and rendering; a scene renders best with the one it
/// was trained with.
#[derive(Debug, Clone, Copy, Args)]
pub struct FilterArgs {
    /// Compensate opacities for the dilation (gsplat's `antialiased` mode), so edges keep
    /// their width when the scene is seen smaller or deformed. A scene trained so is rendered
    /// so: `--antialiased` on eval, render-scene and bench lattice, `render.antialiased = true`
    /// in a job.
    #[arg(long)]
    pub antialiased: bool,
    /// Variance in pixels² added to every projected Gaussian (3DGS: 0.3). With --antialiased,
    /// the pixel filter of the training images is a good choice (Cycles' default
    /// Blackman-Harris, width 1.5: 0.043). Render with the same value (`render.dilation`).
    #[arg(
        long,
        default_value_t = crate::render::DILATION,
        value_name = "PX2",
        value_parser = parse_dilation,
        allow_hyphen_values = true
    )]
    pub dilation: f32,
}

impl FilterArgs {
    pub fn filter(&self) -> crate::render::ScreenFilter {
        crate::render::ScreenFilter { dilation: self.dilation, antialiased: self.antialiased }
    }
}

fn parse_dilation(s: &str) -> Result<f32, String> {
    let v: f32 = s.trim().parse().map_err(|_| format!("`{s}` is not a number"))?;
    if !(0.0..=crate::render::MAX_DILATION).contains(&v) {
        return Err(format!(
            "{v} is not a dilation: give a variance in pixels² from 0 to {} (3DGS uses 0.3)",
            crate::render::MAX_DILATION
        ));
    }
    Ok(v)
}

/// Parses `r,g,b` with each value in [0, 1].
fn parse_rgb(s: &str) -> Result<[f32; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let bad =
        || format!("`{s}` is not a colour: give three numbers in [0, 1] as r,g,b, e.g. 1,1,1");
    let [r, g, b] = parts.as_slice() else { return Err(bad()) };
    let mut rgb = [0.0f32; 3];
    for (out, p) in rgb.iter_mut().zip([r, g, b]) {
        *out = p.parse().map_err(|_| bad())?;
        if !(0.0..=1.0).contains(out) {
            return Err(bad());
        }
    }
    Ok(rgb)
}
