//! `physsplat bench`: performance figures printed as a table, and the lattice deformation
//! benchmark of the paper's Table 1 (`bench lattice`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use super::args::{BenchLatticeArgs, BenchRenderArgs, BenchSimArgs, GlobalArgs};
use super::exit::{Exit, Failure, WithExit};
use super::progress::Progress;
use super::render_scene::parse_axis;
use crate::atomic_file;
use crate::bench::rows::Row;
use crate::bench::score::{ScoreOptions, score_operator};
use crate::bench::training::{Shading, Training, Which};
use crate::bench::{inputs, lattice, report, strip};
use crate::job::backend::SimDevice;
use crate::job::inputs::fitting_radius;
use crate::physics::fast::falling_cube;
use crate::physics::solver::{Workspace, step};
use crate::physics::{Particles, PlasticState};
use crate::render::camera_path::{Orbit, OrbitBasis};
use crate::render::{CpuRenderer, Image, RenderOptions, Renderer, SceneSplats};
use crate::scene::{GaussianScene, load, procedural, repair};
use crate::train::dataset::{Background, load_split, transforms_path};
use crate::train::trainer::{self, Init, TrainOptions};

pub fn bench_render(args: &BenchRenderArgs) -> Result<(), Failure> {
    let up = parse_axis(&args.up).ok_or_else(|| {
        Failure::spec(anyhow::anyhow!("--up {}: expected x, y, z, -x, -y or -z", args.up))
    })?;
    if args.repeats == 0 || args.width == 0 || args.height == 0 {
        return Err(Failure::spec(anyhow::anyhow!(
            "--repeats, --width and --height must be positive"
        )));
    }
    let load_start = Instant::now();
    let (mut scene, source) = match &args.scene {
        Some(path) => (load::load_scene(path).exit(Exit::BadInput)?, path.display().to_string()),
        None => {
            let kind = args.builtin.into();
            let name =
                format!("built-in {} ({} Gaussians)", procedural::Builtin::name(&kind), args.count);
            (procedural::generate(kind, args.count, 3, 0), name)
        }
    };
    repair::drop_invalid(&mut scene);
    let Some(bounds) = scene.bounds() else {
        return Err(Failure::input(anyhow::anyhow!("{source} has no usable Gaussians")));
    };
    let load_secs = load_start.elapsed().as_secs_f64();
    let splats = SceneSplats::new(&scene);
    let mut input = splats.input();
    if args.moving {
        input.keys.geometry = None;
    }
    let fov = 45.0;
    let orbit = Orbit {
        center: bounds.center(),
        up,
        radius: fitting_radius(bounds, fov, args.width, args.height),
        azimuth_deg: 0.0,
        elevation_deg: 20.0,
        delta_azimuth_deg: 360.0 / args.repeats as f32,
        delta_elevation_deg: 0.0,
        delta_radius: 0.0,
        fov_y_deg: fov,
        width: args.width,
        height: args.height,
        basis: OrbitBasis::Axis,
    };
    let options = RenderOptions::default();
    let mut renderer = crate::job::backend::renderer(args.backend.into(), None)?;
    let timing = time_frames(renderer.as_mut(), &input, &orbit, &options, args.repeats)?;
    println!("scene      {source}");
    println!("gaussians  {} (SH degree {})", scene.len(), scene.sh_degree);
    println!("image      {}x{}", args.width, args.height);
    println!("load       {load_secs:.3} s");
    timing.print(renderer.as_ref());
    if renderer.info().backend != "cpu" {
        // One more frame, timed stage by stage on the device.
        let (_, _, stages) = renderer.profile8(&input, &orbit.camera_at(0), &options)?;
        match stages {
            Some(stages) => {
                println!("kernels    device time a frame: {}", stage_shares(&stages, 1))
            }
            None => println!("kernels    no timestamps on this device: no time per kernel"),
        }
        println!("sort       {}", sort_setting());
    }
    if args.with_cpu && renderer.info().backend != "cpu" {
        let cpu = time_frames(&mut CpuRenderer, &input, &orbit, &options, args.repeats)?;
        cpu.print(&CpuRenderer);
        println!(
            "speed-up  {:.2}x (CPU median / {} median)",
            cpu.median / timing.median,
            renderer.info().backend
        );
        println!(
            "PSNR       {:.1} dB (first frame, {} against CPU)",
            crate::train::metrics::psnr(&timing.first.rgba, &cpu.first.rgba),
            renderer.info().backend
        );
    }
    Ok(())
}

/// Frame times of one renderer over the benchmark's orbit.
struct FrameTiming {
    median: f64,
    min: f64,
    max: f64,
    frames: usize,
    pairs: usize,
    /// Bytes the last frame copied to the device, for renderers with one.
    upload: Option<u64>,
    /// The first timed frame, to compare backends.
    first: crate::render::Image,
    /// Median seconds of a frame rendered into 8 bits a channel, as the render stage asks.
    median8: f64,
    /// Median seconds of encoding that frame as the PNG the render stage writes, on one thread.
    png: f64,
}

impl FrameTiming {
    fn print(&self, renderer: &dyn Renderer) {
        let info = renderer.info();
        println!("backend    {} ({})", info.backend, info.device);
        if let Some(note) = &info.note {
            println!("           {note}");
        }
        println!(
            "frame      median {:.4} s  min {:.4} s  max {:.4} s  ({} frames)",
            self.median, self.min, self.max, self.frames
        );
        println!("fps        {:.2}", 1.0 / self.median);
        println!(
            "8-bit      median {:.4} s, {:.2} fps (the frame in 8 bits a channel, as jobs write it)",
            self.median8,
            1.0 / self.median8
        );
        println!(
            "png        median {:.4} s a frame on one thread (the render stage here encodes on \
             {})",
            self.png,
            crate::job::ahead::threads_text(crate::job::ahead::file_threads())
        );
        println!("tile pairs {} (most in one frame)", self.pairs);
        if let Some(bytes) = self.upload {
            println!("upload     {:.1} MB a frame to the device", bytes as f64 / 1e6);
        }
    }
}

fn time_frames(
    renderer: &mut dyn Renderer,
    input: &crate::render::SplatInput,
    orbit: &Orbit,
    options: &RenderOptions,
    repeats: u32,
) -> Result<FrameTiming, Failure> {
    // One warm-up frame: pipelines, allocations, caches.
    renderer.render(input, &orbit.camera_at(0), options)?;
    let mut times = Vec::new();
    let mut pairs = 0;
    let mut first = None;
    for k in 0..repeats {
        let start = Instant::now();
        let (image, stats) = renderer.render(input, &orbit.camera_at(k), options)?;
        times.push(start.elapsed().as_secs_f64());
        pairs = pairs.max(stats.tile_gaussian_pairs);
        first.get_or_insert(image);
    }
    times.sort_by(f64::total_cmp);
    let (mut times8, mut png) = (Vec::new(), Vec::new());
    for k in 0..repeats {
        let start = Instant::now();
        let (image, _) = renderer.render8(input, &orbit.camera_at(k), options)?;
        times8.push(start.elapsed().as_secs_f64());
        let start = Instant::now();
        std::hint::black_box(image.encode_png(false));
        png.push(start.elapsed().as_secs_f64());
    }
    times8.sort_by(f64::total_cmp);
    png.sort_by(f64::total_cmp);
    Ok(FrameTiming {
        png: png[png.len() / 2],
        median8: times8[times8.len() / 2],
        median: times[times.len() / 2],
        min: times[0],
        max: times[times.len() - 1],
        frames: times.len(),
        pairs,
        upload: renderer.last_upload_bytes(),
        first: first.unwrap_or_else(|| crate::render::Image::new(0, 0)),
    })
}

/// The peers' printed end state after 20 + 3 × 100 substeps of the 32³ cube on a 64³ grid.
const PEER_STATE: (usize, usize, u64, [f64; 3]) = (32, 64, 320, [0.132326, 0.038383, -1.68932]);

pub fn bench_sim(args: &BenchSimArgs) -> Result<(), Failure> {
    if args.repeats == 0 || args.substeps == Some(0) {
        return Err(Failure::spec(anyhow::anyhow!("--repeats and --substeps must be positive")));
    }
    let device = crate::job::backend::simulation_device(args.backend.into(), None)?;
    let mut backends = vec![device];
    if args.with_cpu && !matches!(backends[0], SimDevice::Cpu) {
        backends.push(SimDevice::Cpu);
    }
    println!(
        "bench sim: fixed-corotated cube, 8 particles/cell, E 1e5, nu 0.3, rho 1000, dt 1e-4, \
         v0 -3 m/s, g -9.8, walls 3 nodes; CPU threads {}",
        rayon::current_num_threads()
    );
    for b in &backends {
        println!("backend    {}", b.describe());
    }
    println!(
        "{:>4} {:>8} {:>5} {:>6} {:>6} {:>4} {:>11} {:>11} {:>11} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "on",
        "N",
        "grid",
        "warmup",
        "window",
        "reps",
        "median/s",
        "min/s",
        "max/s",
        "ns/p-sub",
        "B/part",
        "sorts(%t)",
        "mean_z",
        "min_z",
        "mean_vz"
    );
    for &(m, n_grid) in &args.sizes {
        let (state, params) = falling_cube(m, n_grid);
        let dx = params.grid.dx;
        // The peers' fit rule: the cube must clear the walls with two cells to spare.
        if m as f32 * 0.5 * dx > 1.0 - 2.0 * 5.0 * dx {
            return Err(Failure::spec(anyhow::anyhow!(
                "a cube of {m}³ particles at 8 per cell does not fit a {n_grid}³ grid"
            )));
        }
        let n = state.particles.len();
        let (warmup, window) = match n {
            0..=32_768 => (20, 100),
            32_769..=125_000 => (10, 30),
            _ => (5, 10),
        };
        let warmup = args.warmup.unwrap_or(warmup);
        let window = args.substeps.unwrap_or(window);
        let mut medians = Vec::new();
        for backend in &backends {
            let t = match backend {
                SimDevice::Cpu => time_cpu(state.clone(), &params, warmup, window, args.repeats),
                SimDevice::Gpu(request) => {
                    time_gpu(request, state.clone(), &params, warmup, window, args.repeats)?
                }
            };
            let mut sorted = t.rates.clone();
            sorted.sort_by(f64::total_cmp);
            let median = sorted[sorted.len() / 2];
            medians.push(median);
            let p = &t.state.particles;
            let mean =
                |it: &mut dyn Iterator<Item = f32>| it.map(f64::from).sum::<f64>() / n as f64;
            let mean_z = mean(&mut p.x.iter().map(|x| x.z));
            let min_z = p.x.iter().map(|x| x.z).fold(f32::INFINITY, f32::min) as f64;
            let mean_vz = mean(&mut p.v.iter().map(|v| v.z));
            println!(
                "{:>4} {:>8} {:>4}³ {:>6} {:>6} {:>4} {:>11.4e} {:>11.4e} {:>11.4e} {:>9.1} {:>9.1} \
                 {:>9} {:>9.6} {:>9.6} {:>9.5}",
                backend.short(),
                n,
                n_grid,
                warmup,
                window,
                args.repeats,
                median,
                sorted[0],
                sorted[sorted.len() - 1],
                1e9 / median,
                t.bytes as f64 / n as f64,
                t.sorts,
                mean_z,
                min_z,
                mean_vz
            );
            if let Some(k) = &t.kernels {
                println!("         {} kernels, {k}", backend.short());
            }
            if backend.short() == "gpu" {
                println!("         gpu sort, {}", sort_setting());
            }
            let (pm, pg, steps, want) = PEER_STATE;
            if (m, n_grid, t.state.substep) == (pm, pg, steps) {
                let got = [mean_z, min_z, mean_vz];
                let ok = got.iter().zip(want).all(|(g, w)| ((g - w) / w).abs() < 1e-3);
                println!(
                    "         end state vs the peers' {want:?} after {steps} substeps: {}",
                    if ok { "agrees to 3 digits" } else { "DIFFERS" }
                );
            }
        }
        if let [first, cpu] = medians[..] {
            println!("         {} / cpu: {:.2}×", backends[0].short(), first / cpu);
        }
    }
    Ok(())
}

/// What one backend's timed run of a problem gives.
struct SimTiming {
    /// Particle-substeps per second of each timed window.
    rates: Vec<f64>,
    /// The end state.
    state: crate::physics::SimState,
    /// Bytes held per the whole problem (particles and workspace).
    bytes: usize,
    /// Sorts and their share of the time (CPU), or "-".
    sorts: String,
    /// Where the device's time goes, kernel by kernel (GPU).
    kernels: Option<String>,
}

fn time_cpu(
    mut state: crate::physics::SimState,
    params: &crate::physics::SimParams,
    warmup: u32,
    window: u32,
    repeats: u32,
) -> SimTiming {
    let n = state.particles.len();
    let mut work = Workspace::new(params);
    for _ in 0..warmup {
        step(&mut state, params, &mut work);
    }
    let mut rates = Vec::new();
    let (sorts0, sort_seconds0, timed) = (work.sorts, work.sort_seconds, Instant::now());
    for _ in 0..repeats {
        let start = Instant::now();
        for _ in 0..window {
            step(&mut state, params, &mut work);
        }
        rates.push(n as f64 * window as f64 / start.elapsed().as_secs_f64());
    }
    let timed = timed.elapsed().as_secs_f64();
    let sort_share = (work.sort_seconds - sort_seconds0) / timed;
    let bytes = particle_bytes(&state.particles) + work.bytes();
    let sorts = format!("{}({:.1})", work.sorts - sorts0, 100.0 * sort_share);
    SimTiming { rates, state, bytes, sorts, kernels: None }
}

/// The GPU radix sort's tile shape, for the benchmarks' reports.
fn sort_setting() -> String {
    let env = crate::gpu::sort::SORT_PAIRS_ENV;
    format!(
        "{} pairs a thread in a tile ({env} sets 4, 8 or 16)",
        crate::gpu::sort::sort_pairs_per_thread()
    )
}

/// "device time a substep (over 10 substeps): keys 0.100 ms (3%), sort ..., 3.100 ms in all".
fn kernel_shares(k: &crate::gpu::mpm::KernelTimes) -> String {
    format!(
        "device time a substep (over {} substeps): {}",
        k.substeps,
        stage_shares(&k.stages, k.substeps)
    )
}

/// "keys 0.100 ms (3%), sort ..., 3.100 ms in all": each stage's milliseconds per one of
/// `over` repeats and its share.
fn stage_shares(stages: &[(&str, f64)], over: u32) -> String {
    let total: f64 = stages.iter().map(|s| s.1).sum();
    let per = |secs: f64| 1e3 * secs / f64::from(over.max(1));
    let each: Vec<String> = stages
        .iter()
        .map(|&(name, secs)| {
            format!("{name} {:.3} ms ({:.0}%)", per(secs), 100.0 * secs / total.max(1e-30))
        })
        .collect();
    format!("{}; {:.3} ms in all", each.join(", "), per(total))
}

/// The GPU solver: `warmup` substeps as one frame, then `repeats` frames of `window` substeps,
/// each timed from its submission until its checks are back (the state stays on the device).
fn time_gpu(
    request: &crate::gpu::AdapterRequest,
    state: crate::physics::SimState,
    params: &crate::physics::SimParams,
    warmup: u32,
    window: u32,
    repeats: u32,
) -> Result<SimTiming, Failure> {
    use crate::physics::SimulationBackend;
    let n = state.particles.len();
    let sim = |substeps: u32, state: crate::physics::SimState| crate::physics::Simulation {
        rest_covariances: vec![Default::default(); state.particles.len()],
        state,
        clock: crate::physics::clock::Clock {
            substep_dt: params.dt,
            substeps_per_frame: substeps,
            frame_dt: substeps as f64 * params.dt as f64,
        },
        cfl: crate::physics::clock::CflBound {
            dx: params.grid.dx,
            wave_speed: 0.0,
            max_speed: 0.0,
            cfl: 1.0,
        },
        params: params.clone(),
        kinematics: crate::physics::Kinematics::TotalF,
    };
    let open = |substeps: u32, state| -> Result<_, Failure> {
        let gpu = crate::gpu::Gpu::open(request).map_err(crate::backend::BackendError::from)?;
        Ok(crate::gpu::GpuSimulation::new(gpu, sim(substeps, state))
            .map_err(crate::backend::BackendError::from)?)
    };
    let mut state = state;
    if warmup > 0 {
        let mut g = open(warmup, state)?;
        g.advance_frame(1)?;
        state = g.checkpoint_state()?.0;
    }
    let mut g = open(window, state)?;
    let mut rates = Vec::new();
    for frame in 0..repeats {
        let start = Instant::now();
        g.advance_frame(frame + 2)?;
        rates.push(n as f64 * window as f64 / start.elapsed().as_secs_f64());
    }
    let state = g.checkpoint_state()?.0;
    drop(g);
    // One more frame from the end state on a copy, timed stage by stage on the device (the
    // state printed stays the timed run's).
    let kernels = open(window, state.clone())?.profile_frame(0)?;
    let nodes = params.grid.node_count();
    let bytes =
        n * crate::gpu::mpm::PARTICLE_BYTES as usize + nodes * crate::gpu::mpm::NODE_BYTES as usize;
    let kernels = Some(kernels.map_or_else(
        || "no timestamps on this device: no time per kernel".to_string(),
        |k| kernel_shares(&k),
    ));
    Ok(SimTiming { rates, state, bytes, sorts: "-".into(), kernels })
}

/// Bytes of particle state held (capacities).
fn particle_bytes(p: &Particles) -> usize {
    use std::mem::size_of;
    p.x.capacity() * size_of::<glam::Vec3>()
        + p.v.capacity() * size_of::<glam::Vec3>()
        + p.c.capacity() * size_of::<glam::Mat3>()
        + p.f.capacity() * size_of::<glam::Mat3>()
        + p.plastic.capacity() * size_of::<PlasticState>()
        + (p.volume0.capacity() + p.mass.capacity()) * size_of::<f32>()
        + (p.material.capacity() + p.id.capacity()) * size_of::<u32>()
}

/// Where a benchmark object's scene comes from.
enum SceneSource {
    /// `--scene`: a scene trained elsewhere.
    Given(PathBuf),
    /// A scene trained before from the same inputs, in REPORT_DIR/scenes/.
    Reuse,
    /// Train now.
    Train,
}

/// One dataset of `bench lattice`, resolved before any work starts.
struct Planned {
    root: PathBuf,
    name: String,
    ops: Vec<String>,
    /// Views scored per split (after --views).
    rest_views: Option<usize>,
    op_views: Vec<usize>,
    source: SceneSource,
    /// What `meta.json` records, when it does.
    shading: Option<Shading>,
    /// The training settings after `--for`.
    training: Training,
    /// The hash of the training inputs and its parts (for REPORT_DIR/scenes/<name>/inputs.json).
    inputs: serde_json::Value,
    hash: String,
}

/// The crate version and a build identifier: `PHYSSPLAT_BUILD_ID` at run time, else at build
/// time (CI sets it to the git commit), else the SHA-256 of the running executable, which changes
/// with any change to the code it was built from.
fn build_version() -> String {
    let version = env!("CARGO_PKG_VERSION");
    let id = std::env::var("PHYSSPLAT_BUILD_ID")
        .ok()
        .filter(|s| !s.trim().is_empty())
        .or_else(|| option_env!("PHYSSPLAT_BUILD_ID").map(str::to_string))
        .unwrap_or_else(|| match std::env::current_exe().and_then(std::fs::read) {
            Ok(bytes) => {
                use sha2::Digest;
                format!("exe-sha256:{}", inputs::hex(&sha2::Sha256::digest(&bytes)))
            }
            Err(_) => "unknown".into(),
        });
    format!("{version}+{id}")
}

/// The training flags, before `--for`.
fn flag_training(args: &BenchLatticeArgs) -> Training {
    Training {
        iterations: args.iterations,
        aniso_weight: args.aniso_weight,
        aniso_ratio: args.aniso_ratio,
        seed: args.seed,
        init_count: args.init_count,
        max_gaussians: args.densify.max_gaussians,
        densify_threshold: args.densify.densify_threshold,
        sh_degree: args.sh_degree,
    }
}

fn train_options(args: &BenchLatticeArgs, training: &Training) -> TrainOptions {
    let mut options = TrainOptions::for_iterations(training.iterations);
    options.seed = training.seed;
    options.background = Background::Black;
    options.aniso_ratio = training.aniso_ratio;
    options.aniso_weight = training.aniso_weight;
    options.densify.max_gaussians = training.max_gaussians;
    options.densify.grad_threshold = training.densify_threshold;
    options.init = Init::Random { count: training.init_count };
    options.sh_degree = training.sh_degree;
    options.filter = args.filter.filter();
    options
}

fn check_lattice_args(args: &BenchLatticeArgs) -> Result<(), Failure> {
    let spec = |m: String| Err(Failure::spec(anyhow::anyhow!(m)));
    if args.iterations == 0 {
        return spec("--iterations must be at least 1".into());
    }
    if !(args.aniso_ratio >= 1.0 && args.aniso_ratio.is_finite()) {
        return spec(format!("--aniso-ratio must be a number ≥ 1, got {}", args.aniso_ratio));
    }
    if !(args.aniso_weight >= 0.0 && args.aniso_weight.is_finite()) {
        return spec(format!("--aniso-weight must be a number ≥ 0, got {}", args.aniso_weight));
    }
    if args.init_count == 0 || args.incremental_steps == 0 {
        return spec("--init-count and --incremental-steps must be at least 1".into());
    }
    if args.views == Some(0) {
        return spec("--views must be at least 1".into());
    }
    if !(args.tolerance >= 0.0 && args.tolerance.is_finite()) {
        return spec(format!("--tolerance must be a number of dB ≥ 0, got {}", args.tolerance));
    }
    Ok(())
}

/// The folder's name: the object's name in the report.
fn object_name(root: &Path) -> String {
    let name = match root.file_name() {
        Some(n) => Some(n.to_owned()),
        // `.` or `..`: the name of the folder it stands for.
        None => root.canonicalize().ok().and_then(|p| p.file_name().map(|n| n.to_owned())),
    };
    name.map_or_else(|| "object".into(), |n| n.to_string_lossy().into_owned())
}

/// Resolves the datasets and `--scene`s, lists each one's operators and views, and decides which
/// scenes to train, before anything long starts.
fn plan(args: &BenchLatticeArgs, version: &str) -> Result<Vec<Planned>, Failure> {
    let mut roots: Vec<PathBuf> = args.datasets.clone();
    let mut given: Vec<Option<PathBuf>> = vec![None; roots.len()];
    for (key, ply) in &args.scene {
        let found =
            roots.iter().position(|r| r.as_os_str() == key.as_str() || object_name(r) == *key);
        match found {
            Some(i) => given[i] = Some(ply.clone()),
            None if Path::new(key).is_dir() => {
                roots.push(PathBuf::from(key));
                given.push(Some(ply.clone()));
            }
            None => {
                return Err(Failure::spec(anyhow::anyhow!(
                    "--scene {key}=…: `{key}` is neither one of the datasets given nor a dataset \
                     folder"
                )));
            }
        }
    }
    let names: Vec<String> = roots.iter().map(|r| object_name(r)).collect();
    for o in &args.for_datasets {
        if let Which::Named(n) = &o.which
            && !names.contains(n)
        {
            let candidates = names.iter().map(String::as_str).chain(["emission", "lit"]);
            let hint = crate::spec::errors::nearest(n, candidates)
                .map_or_else(String::new, |m| format!("did you mean `{m}`? "));
            return Err(Failure::spec(anyhow::anyhow!(
                "--for {}: `{n}` is no dataset of this run; {hint}give `emission`, `lit` or one \
                 of {}",
                o.text,
                names.join(", ")
            )));
        }
    }
    let by_shading = args.for_datasets.iter().any(|o| matches!(o.which, Which::Shading(_)));
    let flags = flag_training(args);
    let scenes_dir = args.out.join("scenes");
    let mut planned: Vec<Planned> = Vec::new();
    for ((root, given), name) in roots.into_iter().zip(given).zip(names) {
        if planned.iter().any(|p| p.name == name) {
            return Err(Failure::spec(anyhow::anyhow!(
                "two datasets are named `{name}`; the report names objects by folder name, so \
                 give folders of different names"
            )));
        }
        let shading = inputs::shading(&root).unwrap_or_else(|e| {
            tracing::warn!("{e}; its shading is taken as unknown");
            None
        });
        if shading.is_none() && by_shading {
            tracing::info!(
                "{name}: no shading in meta.json, so no `--for emission:`/`lit:` applies to it"
            );
        }
        let training = flags.for_dataset(&args.for_datasets, &name, shading);
        let options_text = format!("{:?}", train_options(args, &training));
        let (available, unpaired) = inputs::operators(&root)?;
        for file in unpaired {
            tracing::warn!("{}: {file} has no test split; it is left out", root.display());
        }
        let ops = inputs::select_operators(&root, &available, args.ops.as_deref())?;
        let limit = |n: usize| args.views.map_or(n, |v| v.min(n));
        let rest_views = if transforms_path(&root, "test_rest").is_file() {
            Some(limit(inputs::frame_count(&root, "test_rest")?))
        } else {
            tracing::warn!(
                "{}: no transforms_test_rest.json; the rest row is left out",
                root.display()
            );
            None
        };
        let op_views = ops
            .iter()
            .map(|op| inputs::frame_count(&root, &format!("test_{op}")).map(limit))
            .collect::<Result<Vec<_>, _>>()?;
        let digest = inputs::training_digest(&root)?;
        let hash = inputs::scene_hash(&digest, &options_text, version);
        let inputs = serde_json::json!({
            "hash": hash,
            "training_files_sha256": digest,
            "options": options_text,
            "version": version,
        });
        let source = match given {
            Some(ply) => SceneSource::Given(ply),
            None if !args.retrain
                && cached_hash(&scenes_dir.join(&name)).as_deref() == Some(&hash) =>
            {
                SceneSource::Reuse
            }
            None => SceneSource::Train,
        };
        planned.push(Planned {
            root,
            name,
            ops,
            rest_views,
            op_views,
            source,
            shading,
            training,
            inputs,
            hash,
        });
    }
    Ok(planned)
}

/// The hash recorded beside a cached scene, when both are there.
fn cached_hash(dir: &Path) -> Option<String> {
    if !dir.join("scene.ply").is_file() {
        return None;
    }
    let text = std::fs::read_to_string(dir.join("inputs.json")).ok()?;
    let value: serde_json::Value = serde_json::from_str(&text).ok()?;
    value.get("hash")?.as_str().map(str::to_string)
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), Failure> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| {
            Failure::transient(anyhow::anyhow!("cannot create `{}`: {e}", dir.display()))
        })?;
    }
    atomic_file::write(path, bytes)
        .map_err(|e| Failure::transient(anyhow::anyhow!("cannot write `{}`: {e}", path.display())))
}

fn load_scene_file(path: &Path) -> Result<GaussianScene, Failure> {
    let mut scene = load::load_scene(path).exit(Exit::BadInput)?;
    let report = repair::drop_invalid(&mut scene);
    if !report.is_clean() {
        tracing::warn!("{}: {report}", path.display());
    }
    if scene.is_empty() {
        return Err(Failure::input(anyhow::anyhow!("{} has no usable Gaussians", path.display())));
    }
    Ok(scene)
}

pub fn bench_lattice(args: &BenchLatticeArgs, global: &GlobalArgs) -> Result<(), Failure> {
    check_lattice_args(args)?;
    let started = Instant::now();
    let version = build_version();
    let planned = plan(args, &version)?;
    // The baseline is read first, so a wrong path fails before the run rather than after it.
    let baseline = match &args.baseline {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|e| {
                Failure::input(anyhow::anyhow!(
                    "cannot read the baseline `{}`: {e}",
                    path.display()
                ))
            })?;
            Some(report::parse_results(&text).map_err(|e| {
                Failure::input(anyhow::anyhow!("the baseline `{}`: {e}", path.display()))
            })?)
        }
        None => None,
    };
    if let Some(dir) = &args.save_images {
        std::fs::create_dir_all(dir).map_err(|e| {
            Failure::transient(anyhow::anyhow!("cannot create `{}`: {e}", dir.display()))
        })?;
    }
    let rows = Row::ALL;
    let total: u64 = planned
        .iter()
        .map(|p| {
            let training = if matches!(p.source, SceneSource::Train) {
                p.training.iterations as u64
            } else {
                0
            };
            let scoring: usize =
                p.rest_views.unwrap_or(0) + p.op_views.iter().sum::<usize>() * rows.len();
            training + scoring as u64
        })
        .sum();
    let mut progress = Progress::new(global.progress, "bench", total);
    let mut done = 0u64;
    let mut results = report::Results::default();
    let mut scenes_meta = Vec::new();
    let mut renderer = CpuRenderer;
    let flags = flag_training(args);

    for p in &planned {
        let scene_dir = args.out.join("scenes").join(&p.name);
        let (scene, source, train_seconds) = match &p.source {
            SceneSource::Given(ply) => {
                (load_scene_file(ply)?, format!("given: {}", ply.display()), None)
            }
            SceneSource::Reuse => {
                let path = scene_dir.join("scene.ply");
                tracing::info!("{}: reusing {} (same training inputs)", p.name, path.display());
                (load_scene_file(&path)?, format!("reused: {}", path.display()), None)
            }
            SceneSource::Train => {
                progress.set_message(format!("{}: loading the training views", p.name));
                let train_set =
                    load_split(&p.root, "train", Background::Black).exit(Exit::BadInput)?;
                let start = Instant::now();
                let base = done;
                let name = p.name.clone();
                let options = train_options(args, &p.training);
                let output = trainer::train(&train_set, &options, &mut |t| {
                    progress.set_message(format!(
                        "{name}: training, loss {:.4}, {} Gaussians",
                        t.loss, t.gaussians
                    ));
                    progress.set(base + t.iteration as u64);
                })
                .map_err(|e| {
                    let exit = match e {
                        trainer::TrainError::Diverged { .. } => Exit::Unstable,
                        _ => Exit::BadInput,
                    };
                    Failure::new(exit, e)
                })?;
                done = base + p.training.iterations as u64;
                let seconds = start.elapsed().as_secs_f64();
                let scene = output.params.to_scene();
                let path = scene_dir.join("scene.ply");
                std::fs::create_dir_all(&scene_dir).map_err(|e| {
                    Failure::transient(anyhow::anyhow!(
                        "cannot create `{}`: {e}",
                        scene_dir.display()
                    ))
                })?;
                // An older record goes first, so a run killed between the two writes never
                // pairs this scene with another scene's inputs.
                let record_path = scene_dir.join("inputs.json");
                match std::fs::remove_file(&record_path) {
                    Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                        return Err(Failure::transient(anyhow::anyhow!(
                            "cannot remove `{}`: {e}",
                            record_path.display()
                        )));
                    }
                    _ => {}
                }
                load::save_ply(&path, &scene).exit(Exit::Transient)?;
                // The record goes last: a scene without its record is trained again.
                let record = serde_json::to_string_pretty(&p.inputs).unwrap_or_default();
                write_file(&record_path, record.as_bytes())?;
                tracing::info!(
                    "{}: trained {} Gaussians in {seconds:.1} s, wrote {}",
                    p.name,
                    scene.len(),
                    path.display()
                );
                (scene, format!("trained: {}", path.display()), Some(seconds))
            }
        };

        let scene_id = match &p.source {
            SceneSource::Given(ply) => inputs::file_digest(ply)?,
            _ => p.hash.clone(),
        };
        let mut object = report::ObjectResult {
            name: p.name.clone(),
            ops: Vec::new(),
            gaussians: scene.len(),
            scene: source.clone(),
        };
        let splits: Vec<(String, Option<usize>)> =
            std::iter::once((report::REST.to_string(), p.rest_views))
                .chain(p.ops.iter().cloned().zip(p.op_views.iter().map(|&n| Some(n))))
                .collect();
        for (op, views) in splits {
            let Some(views) = views else { continue };
            let is_rest = op == report::REST;
            let op_rows: &[Row] = if is_rest { &[Row::Ours] } else { &rows };
            // The scores of an earlier run from the same scene, split, lattice and build are
            // kept, so a run killed halfway continues where it stopped.
            let lattice_digest = if is_rest {
                String::new()
            } else {
                inputs::file_digest(&p.root.join(format!("lattice_{op}.json")))?
            };
            let row_keys: Vec<&str> = op_rows.iter().map(|r| r.key()).collect();
            let key = inputs::hash_parts(&[
                &scene_id,
                &inputs::split_digest(&p.root, &format!("test_{op}"))?,
                &lattice_digest,
                &views.to_string(),
                &args.incremental_steps.to_string(),
                &row_keys.join(","),
                &version,
                // The screen-space filter; empty for 3DGS's, so earlier cells stay valid.
                &args.filter.filter().describe(),
            ]);
            let cell_path = args.out.join("cells").join(&p.name).join(format!("{op}.json"));
            let cached = (!args.retrain && args.save_images.is_none())
                .then(|| std::fs::read_to_string(&cell_path).ok())
                .flatten()
                .and_then(|text| report::parse_op_result(&text, &key));
            if let Some(op_result) = cached {
                tracing::info!("{} {op}: reusing the scores of an earlier run", p.name);
                done += (op_rows.len() * views) as u64;
                progress.set(done);
                object.ops.push(op_result);
                continue;
            }
            let mut dataset = load_split(&p.root, &format!("test_{op}"), Background::Black)
                .exit(Exit::BadInput)?;
            dataset.views.truncate(views);
            let lattice = if is_rest {
                None
            } else {
                Some(lattice::load(&p.root.join(format!("lattice_{op}.json")))?)
            };
            let score_options = ScoreOptions {
                rows: op_rows,
                incremental_steps: args.incremental_steps,
                strip_view: args.strip_view.min(dataset.views.len().saturating_sub(1)),
                filter: args.filter.filter(),
            };
            let base = done;
            let name = p.name.clone();
            let mut write_error = None;
            let outcomes = score_operator(
                &mut renderer,
                &scene,
                lattice.as_ref(),
                &dataset,
                &score_options,
                &mut |s| {
                    progress.set_message(format!("{name} {op}: {}", s.row.key()));
                    progress.set(base + s.done as u64);
                    if let (Some(dir), None) = (&args.save_images, &write_error) {
                        let view = &dataset.views[s.view];
                        let path = dir
                            .join(&name)
                            .join(&op)
                            .join(s.row.key())
                            .join(format!("{}.png", view.name));
                        let image =
                            Image::from_rgb(s.rendered, view.camera.width, view.camera.height);
                        if let Err(e) = write_file(&path, &image.encode_png(false)) {
                            write_error = Some(e);
                        }
                    }
                },
            )?;
            if let Some(e) = write_error {
                return Err(e);
            }
            done = base + (outcomes.len() * dataset.views.len()) as u64;
            let op_result = report::OpResult {
                op: op.clone(),
                rows: outcomes
                    .iter()
                    .map(|o| report::RowResult {
                        row: o.row.key().to_string(),
                        psnr: o.evaluation.mean_psnr,
                        ssim: o.evaluation.mean_ssim,
                        views: o.evaluation.images.clone(),
                    })
                    .collect(),
            };
            if let Some(view) = dataset.views.get(score_options.strip_view) {
                let ours =
                    outcomes.iter().find(|o| o.row == Row::Ours).map(|o| o.strip_render.as_slice());
                let error = ours.map(|r| strip::error_map(r, &view.rgb));
                let mut panels: Vec<&[f32]> = vec![&view.rgb];
                panels.extend(outcomes.iter().map(|o| o.strip_render.as_slice()));
                if let Some(e) = &error {
                    panels.push(e);
                }
                let image = strip::strip(&panels, view.camera.width, view.camera.height);
                write_file(
                    &args.out.join("strips").join(format!("{}_{op}.png", p.name)),
                    &image.encode_png(false),
                )?;
            }
            write_file(&cell_path, report::op_result_json(&op_result, &key).as_bytes())?;
            object.ops.push(op_result);
        }
        let rest = object.cell(report::REST, Row::Ours.key()).cloned();
        for op in object.deformations() {
            let svg = report::per_view_plot(&p.name, op, rest.as_ref());
            write_file(
                &args.out.join("plots").join(format!("{}_{}.svg", p.name, op.op)),
                svg.as_bytes(),
            )?;
        }
        scenes_meta.push(serde_json::json!({
            "object": p.name,
            "dataset": p.root.display().to_string(),
            "scene": source,
            "gaussians": scene.len(),
            "training_seconds": train_seconds,
            "shading": p.shading.map(Shading::key),
            "training_differs": p.training.differences(&flags),
            "inputs_hash": p.hash,
        }));
        results.objects.push(object);
    }
    progress.set(total);
    drop(progress);

    let seconds = started.elapsed().as_secs_f64();
    let run = serde_json::json!({
        "version": version,
        "iterations": args.iterations,
        "aniso_weight": args.aniso_weight,
        "aniso_ratio": args.aniso_ratio,
        "seed": args.seed,
        "init_count": args.init_count,
        "max_gaussians": args.densify.max_gaussians,
        "densify_threshold": args.densify.densify_threshold,
        "sh_degree": args.sh_degree,
        "antialiased": args.filter.antialiased,
        "dilation": args.filter.dilation,
        "for": args.for_datasets.iter().map(|o| o.text.as_str()).collect::<Vec<_>>(),
        "views": args.views,
        "incremental_steps": args.incremental_steps,
        "background": "black",
        "strip_view": args.strip_view,
        "strip_panels": std::iter::once("ground truth".to_string())
            .chain(rows.iter().map(|r| r.key().to_string()))
            .chain(std::iter::once(format!("error of ours (x{})", strip::ERROR_GAIN)))
            .collect::<Vec<_>>(),
        "scenes": scenes_meta,
        "seconds": (seconds * 10.0).round() / 10.0,
    });
    // The datasets trained otherwise (`--for`): `; suzanne trained with iterations=12000, …`.
    let per_dataset: String = planned
        .iter()
        .map(|p| (p, p.training.differences(&flags)))
        .filter(|(p, d)| !d.is_empty() && !matches!(p.source, SceneSource::Given(_)))
        .map(|(p, d)| format!("; {} trained with {}", p.name, d.join(", ")))
        .collect();
    let notes = format!(
        "physsplat {version}; training: {} iterations, anisotropy weight {} (r = {}), seed {}, \
         {} initial points, at most {} Gaussians (densified above a gradient of {}), SH degree \
         {}{}{}; {} lattice steps for the \
         incremental row; {} test views per split; {:.0} s in all.",
        args.iterations,
        args.aniso_weight,
        args.aniso_ratio,
        args.seed,
        args.init_count,
        args.densify.max_gaussians,
        args.densify.densify_threshold,
        args.sh_degree,
        match args.filter.filter().describe() {
            d if d.is_empty() => d,
            d => format!(", {d}"),
        },
        per_dataset,
        args.incremental_steps,
        args.views.map_or("all".to_string(), |v| format!("at most {v}")),
        seconds
    );
    let out = &args.out;
    write_file(&out.join("results.json"), report::results_json(&results, run).as_bytes())?;
    write_file(&out.join("results.csv"), report::results_csv(&results).as_bytes())?;
    write_file(&out.join("per_view.csv"), report::per_view_csv(&results).as_bytes())?;
    let table = report::table_md(&results, &notes);
    write_file(&out.join("table.md"), table.as_bytes())?;
    for o in &results.objects {
        for op in &o.ops {
            let cells: Vec<String> =
                op.rows.iter().map(|r| format!("{} {:.2}", r.row, r.psnr)).collect();
            println!("{} {}: {}", o.name, op.op, cells.join("  "));
        }
    }
    println!("wrote {} in {seconds:.1} s", out.join("table.md").display());

    if let Some(baseline) = baseline {
        let c = report::compare(&baseline, &report::cells(&results), args.tolerance);
        let name = |(o, op, row): &report::CellKey| format!("{o}/{op}/{row}");
        for key in &c.new {
            println!("new cell (not in the baseline): {}", name(key));
        }
        for key in &c.missing {
            println!("missing cell (in the baseline only): {}", name(key));
        }
        for (key, then, now) in &c.regressions {
            println!("REGRESSION {}: {then:.2} → {now:.2} dB", name(key));
        }
        if !c.regressions.is_empty() {
            let list: Vec<String> = c.regressions.iter().map(|(k, _, _)| name(k)).collect();
            return Err(Failure::new(
                Exit::Regression,
                anyhow::anyhow!(
                    "{} of {} cells dropped by more than {} dB against the baseline: {}",
                    c.regressions.len(),
                    c.compared,
                    args.tolerance,
                    list.join(", ")
                ),
            ));
        }
        println!("no regression against the baseline ({} cells compared)", c.compared);
    }
    Ok(())
}
