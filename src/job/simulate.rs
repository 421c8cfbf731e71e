//! The simulate stage: MPM frames into `sim/` (the Gaussian map, MCAP segments of frames, and
//! full checkpoints every `simulation.checkpoint_every` frames), resuming from the newest
//! checkpoint that verifies.
//!
//! A stop request (SIGTERM, SIGINT, SIGUSR1 on the command line) is honoured at the end of the
//! frame in progress: the segment so far and a checkpoint of that frame are written, and the
//! stage reports `Interrupted`. Checkpoints are only taken at frame ends, where the solver state
//! is canonical, so a resumed run is bit-identical to one never interrupted.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use glam::Quat;
use rayon::prelude::*;
use serde_json::json;

use super::backend::{self, Backends};
use super::disk;
use super::error::JobError;
use super::inputs::JobInputs;
use super::output::{OutputLayout, stamp_folder, stamped_with};
use super::progress::Progress;
use super::setup::{self, SimulationSetup};
use super::writers::{WriterPlan, WriterSetup, WriterTimes, Writers};
use crate::backend::{BackendInfo, DeviceSeconds};
use crate::checkpoint::{
    self, FrameState, GaussianMap, Owner, Precision, RunInfo, SolverCheckpoint,
};
use crate::physics::simulation::ClampWatch;
use crate::physics::{DeformedGaussians, FrameError, FrameOutput};
use crate::spec::SegmentPrecision;
use crate::spec::resolved::Physics;

/// How the stage ended.
#[derive(Debug, Clone, PartialEq)]
pub enum SimulateOutcome {
    Done {
        /// Substeps this run took (0 when the simulation had already reached the end).
        substeps: u64,
        clamped: usize,
        info: BackendInfo,
    },
    /// Stopped by a request after writing a checkpoint of `frame`.
    Interrupted { frame: u32, info: BackendInfo },
}

/// Makes `sim/` hold only files of these inputs (none when `fresh`), without partial files.
fn prepare_sim_dir(inputs: &JobInputs, layout: &OutputLayout, fresh: bool) -> Result<(), JobError> {
    stamp_folder(&layout.sim_dir, &inputs.inputs_hash, fresh)?;
    checkpoint::clean(&layout.sim_dir)?;
    Ok(())
}

/// Runs the simulate stage of `inputs` (which must have physics) on `backends.simulation`.
pub fn simulate_stage(
    inputs: &JobInputs,
    physics: &Physics,
    layout: &OutputLayout,
    backends: &Backends,
    fresh: bool,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
) -> Result<SimulateOutcome, JobError> {
    let frames = inputs.spec.output.frames;
    let every = physics.simulation.checkpoint_every.max(1);
    let keep = physics.simulation.keep_checkpoints as usize;
    let precision = match inputs.spec.output.segment_precision {
        SegmentPrecision::F32 => Precision::F32,
        SegmentPrecision::F16 => Precision::F16,
    };
    prepare_sim_dir(inputs, layout, fresh)?;
    let dir = &layout.sim_dir;
    let owner = Owner::job(&inputs.inputs_hash);

    let setup = setup::build(&inputs.spec.scene, physics, &inputs.scene)?;
    log_simulation(&setup);
    let rendered = setup.rendered();
    let setup_sizes = (rendered as u64, setup.simulation.state.particles.len() as u64);
    let map = setup.map;
    let mut sim =
        backend::simulation_backend(backends.simulation, backends.device, setup.simulation)?;
    let info = sim.info();
    let mut next_frame = 0;
    match checkpoint::latest_valid_checkpoint(dir, owner).map(|r| r.checkpoint) {
        Ok(Some((path, c))) if c.frame + 1 < frames => {
            tracing::info!(
                "resuming from the checkpoint of frame {} (substep {})",
                c.frame,
                c.state.substep
            );
            log_backend_change(&path, &info);
            next_frame = c.frame + 1;
            sim.load_state(c.state, c.incremental)?;
        }
        Ok(Some((_, c))) => {
            tracing::info!("the simulation already reached frame {}", c.frame);
            return Ok(SimulateOutcome::Done { substeps: 0, clamped: 0, info });
        }
        Ok(None) => {}
        Err(e) => tracing::warn!("no usable checkpoint ({e}); simulating from the start"),
    }
    check_space(inputs, physics, layout, &setup_sizes, next_frame)?;
    // Nothing recorded past the resume point may survive to be mistaken for this run's output.
    if next_frame == 0 {
        prepare_sim_dir(inputs, layout, true)?;
    } else {
        checkpoint::remove_after(dir, next_frame - 1, owner)?;
    }

    let run = RunInfo {
        spec_toml: toml::to_string(&inputs.spec).unwrap_or_default(),
        metadata: BTreeMap::from([
            ("spec_hash".to_string(), inputs.spec_hash.clone()),
            ("inputs_hash".to_string(), inputs.inputs_hash.clone()),
            ("physsplat_version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
            ("backend".to_string(), info.backend.to_string()),
            ("device".to_string(), info.device.clone()),
        ]),
    };
    checkpoint::write_gaussian_map(dir, &map, &run)?;
    let colours = point_colours(inputs, &map);
    let mut deformed = DeformedGaussians::default();
    progress.begin("simulate", frames as u64, next_frame as u64);
    let started = Instant::now();
    let (mut clamped, mut substeps) = (0usize, 0u64);
    let mut clamp_watch = ClampWatch::default();
    let mut frame = next_frame;
    // The files are written on threads of their own, behind the simulation, so MCAP encoding
    // and compression overlap the next frames' compute; a checkpoint is written once every
    // segment up to its frame is finished, as a resume requires.
    let files = WriterSetup { dir, run: &run, colours: &colours, keep, owner, precision };
    let frame_bytes = rendered as u64 * FrameState::BYTES_PER_GAUSSIAN;
    let plan = WriterPlan::new(super::ahead::file_threads(), every, frame_bytes);
    if plan.threads > 1 {
        tracing::info!(
            "writing frames on {} threads, in segments of up to {} frames",
            plan.threads,
            plan.segment_frames
        );
    }
    // Seconds the simulation's thread spent converting frames to world space and waiting for
    // the writer threads; the rest of its time is the backend's (compute and readback).
    let (mut converting, mut waiting) = (0.0, 0.0);
    let mut written = WriterTimes::default();
    let outcome = std::thread::scope(|scope| -> Result<Option<u32>, JobError> {
        let mut writers = Writers::start(scope, plan, &files);
        let mut simulate = || -> Result<Option<u32>, JobError> {
            while frame < frames {
                let last = (frame / every * every + every - 1).min(frames - 1);
                let mut report = |frame: u32, substeps: u64| {
                    let secs = started.elapsed().as_secs_f64();
                    if substeps > 0 && secs > 0.0 {
                        progress.message(format!("{:.0} substeps/s", substeps as f64 / secs));
                    }
                    progress.set(frame as u64 + 1);
                };
                let segment_start = frame;
                if frame == 0 {
                    sim.deformed_gaussians(rendered, &mut deformed)?;
                    let state =
                        timed(&mut converting, || frame_state(&deformed, &map, 0, sim.time()));
                    timed(&mut waiting, || writers.frame(state, json!({})))?;
                    report(0, substeps);
                    frame = 1;
                }
                // The segment's other frames; the backend may compute one while the one before
                // is converted and sent to the writer. A stop already requested still runs one
                // frame when the segment has none yet (a segment holds at least one).
                let mut failed = None;
                let stopped = frame > segment_start && stop.load(Ordering::Relaxed);
                if frame <= last && !stopped {
                    let mut each = |out: FrameOutput<'_>| {
                        if failed.is_some() {
                            return false;
                        }
                        let s = out.stats;
                        if let Err(e) = clamp_watch.observe(out.frame, &s) {
                            failed = Some(JobError::from(FrameError::from(e)));
                            return false;
                        }
                        clamped += s.clamped;
                        substeps += s.substeps as u64;
                        let stats = json!({ "substeps": s.substeps, "max_speed": s.max_speed, "clamped": s.clamped });
                        let state = timed(&mut converting, || {
                            frame_state(out.gaussians, &map, out.frame, out.time)
                        });
                        if let Err(e) = timed(&mut waiting, || writers.frame(state, stats)) {
                            failed = Some(e);
                            return false;
                        }
                        report(out.frame, substeps);
                        !stop.load(Ordering::Relaxed)
                    };
                    frame += sim.run_frames(frame..last + 1, rendered, &mut each)?;
                }
                if let Some(e) = failed {
                    return Err(e);
                }
                let interrupted = frame <= last;
                let done = frame - 1;
                let (state, incremental) = sim.checkpoint_state()?;
                let checkpoint = SolverCheckpoint { frame: done, state, incremental };
                timed(&mut waiting, || writers.checkpoint(checkpoint))?;
                if interrupted || (stop.load(Ordering::Relaxed) && frame < frames) {
                    return Ok(Some(done));
                }
            }
            Ok(None)
        };
        let simulated = simulate();
        // A failed write stops the simulation (its thread hangs up): report the write's error.
        written = writers.finish()?;
        simulated
    })?;
    if let Some(done) = outcome {
        progress.end();
        return Ok(SimulateOutcome::Interrupted { frame: done, info });
    }
    progress.end();
    let secs = started.elapsed().as_secs_f64();
    let rate = substeps as f64 * sim.particle_count() as f64 / secs.max(1e-9);
    // A GPU's own account of that time, from timestamps between its commands.
    let device = DeviceSeconds::log_note(sim.device_seconds(), "frames");
    tracing::info!(
        "simulated {substeps} substeps in {secs:.2} s ({rate:.3e} particle-substeps/s): the \
         backend computed and returned frames for {:.2} s{device}, this thread converted them \
         for {:.2} s and waited {:.2} s for the writers, which wrote segments for {:.2} s on {} \
         and checkpoints for {:.2} s",
        (secs - converting - waiting).max(0.0),
        converting,
        waiting,
        written.segments,
        super::ahead::threads_text(plan.threads),
        written.checkpoints
    );
    if clamped > 0 {
        tracing::warn!(
            "{clamped} particle positions were clamped back into the grid's safe region"
        );
    } else {
        tracing::info!("no particle left the grid's safe region");
    }
    Ok(SimulateOutcome::Done { substeps, clamped, info })
}

/// `f`'s result, its seconds added to `seconds`.
fn timed<T>(seconds: &mut f64, f: impl FnOnce() -> T) -> T {
    let start = Instant::now();
    let out = f();
    *seconds += start.elapsed().as_secs_f64();
    out
}

/// Logs a resume from a checkpoint another backend or device wrote: the run goes on, within
/// the backends' stated tolerance of each other, but not bit for bit as either alone.
fn log_backend_change(path: &std::path::Path, info: &BackendInfo) {
    let Some(meta) = checkpoint::run_metadata(path) else { return };
    let (backend, device) = (meta.get("backend"), meta.get("device"));
    if backend.map(String::as_str) != Some(info.backend) || device != Some(&info.device) {
        tracing::warn!(
            "change of backend: the checkpoint `{}` was written on {} ({}), the run continues on \
             {} ({}); the result is within the backends' tolerance of an uninterrupted run, not \
             bit-identical to it",
            path.display(),
            backend.map_or("?", |s| s.as_str()),
            device.map_or("?", |s| s.as_str()),
            info.backend,
            info.device
        );
    }
}

/// Refuses to start when the output folder's file system cannot hold what the job still writes
/// from `first_frame` on ([`disk::estimate`]); `sizes` are the recorded Gaussians and simulated
/// particles. When the free space cannot be measured, the stage goes on with a warning.
fn check_space(
    inputs: &JobInputs,
    physics: &Physics,
    layout: &OutputLayout,
    sizes: &(u64, u64),
    first_frame: u32,
) -> Result<(), JobError> {
    let estimate = disk::estimate(&remaining_work(inputs, physics, layout, sizes, first_frame));
    match disk::free_bytes(&layout.job_dir) {
        Ok(free) => {
            tracing::info!(
                "this job still writes up to {} ({} into `{}`); {} free there",
                disk::human(estimate.total()),
                disk::human(estimate.simulation()),
                layout.sim_dir.display(),
                disk::human(free)
            );
            disk::check_space(&estimate, free, &layout.job_dir)
        }
        Err(e) => {
            tracing::warn!(
                "cannot measure the free space in `{}` ({e}); simulating without checking it",
                layout.job_dir.display()
            );
            Ok(())
        }
    }
}

/// What the job still writes when the simulate stage starts at `first_frame`, for
/// [`disk::estimate`]: frames not yet rendered from these inputs count, and the video.
pub(crate) fn remaining_work(
    inputs: &JobInputs,
    physics: &Physics,
    layout: &OutputLayout,
    sizes: &(u64, u64),
    first_frame: u32,
) -> disk::Work {
    let spec = &inputs.spec;
    let frames = spec.output.frames;
    let frames_to_render = if stamped_with(&layout.frames_dir, &inputs.inputs_hash) {
        (0..frames)
            .filter(|&f| !layout.frames_dir.join(crate::video::frame_file_name(f)).exists())
            .count() as u32
    } else {
        frames
    };
    let (width, height) = inputs.image_size();
    disk::Work {
        frames,
        first_frame,
        recorded: sizes.0,
        particles: sizes.1,
        incremental: physics.simulation.kinematics == crate::spec::physics::Kinematics::Incremental,
        segment_bytes_per_gaussian: match spec.output.segment_precision {
            SegmentPrecision::F32 => disk::SEGMENT_BYTES_PER_GAUSSIAN,
            SegmentPrecision::F16 => disk::SEGMENT_BYTES_PER_GAUSSIAN_F16,
        },
        checkpoint_every: physics.simulation.checkpoint_every,
        keep_checkpoints: physics.simulation.keep_checkpoints,
        spec_bytes: toml::to_string(spec).map_or(0, |s| s.len() as u64),
        frames_to_render,
        width,
        height,
        video: spec.output.video,
    }
}

/// A frame's render state in the world frame, from the deformed Gaussians in simulation space.
fn frame_state(d: &DeformedGaussians, map: &GaussianMap, frame: u32, time: f64) -> FrameState {
    let t = &map.transform;
    let positions = d.positions.par_iter().map(|&x| t.point_to_world(x)).collect();
    let covariances = d.covariances.par_iter().map(|a| t.covariance_to_world(a)).collect();
    let rotations = d
        .rotations
        .par_iter()
        .map(|r| Quat::from_mat3(&t.rotation_to_world(r)).normalize())
        .collect();
    FrameState { frame, time, positions, covariances, rotations }
}

/// RGBA of each moving slot from its Gaussian's SH DC term and opacity, for point-cloud previews.
fn point_colours(inputs: &JobInputs, map: &GaussianMap) -> Vec<[u8; 4]> {
    let scene = &inputs.scene;
    map.sources
        .iter()
        .map(|&g| {
            let dc = scene.sh_of(g as usize);
            checkpoint::point_colour(
                glam::Vec3::new(dc[0], dc[1], dc[2]),
                scene.opacity(g as usize),
            )
        })
        .collect()
}

fn log_simulation(setup: &SimulationSetup) {
    let sim = &setup.simulation;
    let c = &sim.clock;
    let particles = sim.state.particles.len();
    tracing::info!(
        "simulating {} particles ({} Gaussians, {} filled; {} static Gaussians, {} dropped by opacity) \
         on a {}³ grid (dx {:.4})",
        particles,
        setup.gaussian_particles,
        particles - setup.gaussian_particles,
        setup.map.static_gaussians.len(),
        setup.map.dropped,
        sim.params.grid.n[0],
        sim.params.grid.dx
    );
    tracing::info!(
        "substep dt {:.3e} s, {} substeps per frame of {:.4} s (CFL bound {:.3e} s: wave speed {:.2} m/s, \
         prescribed speed {:.2} m/s)",
        c.substep_dt,
        c.substeps_per_frame,
        c.frame_dt,
        sim.cfl.max_dt(),
        sim.cfl.wave_speed,
        sim.cfl.max_speed
    );
}
