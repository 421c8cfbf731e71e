//! The simulate stage: MPM frames into `sim/` (MCAP segments of frames, and full checkpoints every
//! `simulation.checkpoint_every` frames), resuming from the newest checkpoint that verifies.
//!
//! A stop request (SIGTERM, SIGINT, SIGUSR1) is honoured at the end of the frame in progress: the
//! segment so far and a checkpoint of that frame are written, and the stage returns `Interrupted`.
//! Checkpoints are only taken at frame ends, where the solver state is canonical, so a resumed run
//! is bit-identical to one never interrupted.

use std::collections::BTreeMap;
use std::fs;

use glam::Quat;
use serde_json::json;

use super::args::GlobalArgs;
use super::exit::{Exit, Failure, WithExit};
use super::job::PreparedJob;
use super::output::{OutputLayout, write_file};
use super::progress::Progress;
use super::signals::StopRequest;
use crate::checkpoint::{self, FrameState, RunInfo, SegmentWriter, SolverCheckpoint};
use crate::physics::fast::Workspace;
use crate::physics::setup::{self, Simulation};
use crate::physics::simulation::RenderLayout;

/// How the stage ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SimulateOutcome {
    Done {
        substeps: u64,
        clamped: usize,
    },
    /// Stopped by a signal after writing a checkpoint of `frame`.
    Interrupted {
        frame: u32,
    },
}

fn failure(e: impl std::fmt::Display) -> Failure {
    Failure::transient(anyhow::anyhow!("{e}"))
}

/// Makes `sim/` hold only files of these inputs (none when `fresh`).
fn prepare_sim_dir(job: &PreparedJob, layout: &OutputLayout, fresh: bool) -> Result<(), Failure> {
    let stamp = layout.sim_dir.join("INPUTS");
    let previous = fs::read_to_string(&stamp).unwrap_or_default();
    if fresh || previous.trim() != job.inputs_hash {
        fs::remove_dir_all(&layout.sim_dir).ok();
        fs::create_dir_all(&layout.sim_dir).exit(Exit::Transient)?;
        write_file(&stamp, job.inputs_hash.as_bytes())?;
    }
    checkpoint::clean(&layout.sim_dir).map_err(failure)?;
    Ok(())
}

pub fn simulate_stage(
    job: &PreparedJob,
    layout: &OutputLayout,
    fresh: bool,
    stop: &StopRequest,
    global: &GlobalArgs,
) -> Result<SimulateOutcome, Failure> {
    let spec = &job.spec;
    let frames = spec.output.frames;
    let every = spec.simulation.as_ref().map_or(10, |s| s.checkpoint_every).max(1);
    let keep = spec.simulation.as_ref().map_or(0, |s| s.keep_checkpoints) as usize;
    prepare_sim_dir(job, layout, fresh)?;
    let dir = &layout.sim_dir;

    let mut sim = setup::build(spec, &job.scene).map_err(Failure::spec)?;
    log_simulation(&sim);
    let mut incremental = sim.incremental_state();
    let mut next_frame = 0;
    match checkpoint::latest_valid_checkpoint(dir).map(|r| r.checkpoint.map(|(_, c)| c)) {
        Ok(Some(c)) if c.frame + 1 < frames => {
            tracing::info!(
                "resuming from the checkpoint of frame {} (substep {})",
                c.frame,
                c.state.substep
            );
            sim.state = c.state;
            incremental = c.incremental.or(incremental);
            next_frame = c.frame + 1;
        }
        Ok(Some(c)) => {
            tracing::info!("the simulation already reached frame {}", c.frame);
            return Ok(SimulateOutcome::Done { substeps: sim.state.substep, clamped: 0 });
        }
        Ok(None) => {}
        Err(e) => tracing::warn!("no usable checkpoint ({e}); simulating from the start"),
    }
    // Nothing recorded past the resume point may survive to be mistaken for this run's output.
    if next_frame == 0 {
        prepare_sim_dir(job, layout, true)?;
    } else {
        checkpoint::remove_after(dir, next_frame - 1).map_err(failure)?;
    }

    let run = RunInfo {
        spec_toml: toml::to_string(spec).unwrap_or_default(),
        metadata: BTreeMap::from([
            ("spec_hash".to_string(), job.spec_hash.clone()),
            ("inputs_hash".to_string(), job.inputs_hash.clone()),
            ("physsplat_version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
            ("backend".to_string(), "cpu".to_string()),
        ]),
    };
    let mut work = Workspace::new(&sim.params);
    let mut gaussians = RenderLayout::new(&sim, &job.scene);
    let colours = gaussians.particle_colours();
    let mut progress = Progress::new(global.progress, "simulate", frames as u64);
    progress.set(next_frame as u64);
    let (mut clamped, mut substeps) = (0usize, 0u64);
    let mut frame = next_frame;
    while frame < frames {
        let mut segment = SegmentWriter::create(dir, frame, &run).map_err(failure)?;
        let last = (frame / every * every + every - 1).min(frames - 1);
        let mut interrupted = false;
        while frame <= last {
            let mut stats = json!({});
            if frame > 0 {
                let s = sim
                    .advance_frame(frame, &mut work, incremental.as_mut())
                    .map_err(|e| Failure::new(Exit::Unstable, e))?;
                clamped += s.clamped;
                substeps += s.substeps as u64;
                stats = json!({ "substeps": s.substeps, "max_speed": s.max_speed, "clamped": s.clamped });
            }
            gaussians.update(&sim, incremental.as_ref());
            segment
                .write_frame(&frame_state(&gaussians, frame, sim.state.time), &colours, &stats)
                .map_err(failure)?;
            let secs = progress.elapsed();
            if substeps > 0 && secs > 0.0 {
                progress.set_message(format!("{:.0} substeps/s", substeps as f64 / secs));
            }
            progress.set(frame as u64 + 1);
            frame += 1;
            if stop.requested() && frame <= last {
                interrupted = true;
                break;
            }
        }
        segment.finish().map_err(failure)?;
        let done = frame - 1;
        let ckpt = SolverCheckpoint {
            frame: done,
            state: sim.state.clone(),
            incremental: incremental.clone(),
        };
        checkpoint::write_checkpoint(dir, &ckpt, &run).map_err(failure)?;
        checkpoint::prune_states(dir, keep).map_err(failure)?;
        if interrupted || (stop.requested() && frame < frames) {
            return Ok(SimulateOutcome::Interrupted { frame: done });
        }
    }
    let secs = progress.elapsed();
    drop(progress);
    let rate = substeps as f64 * sim.state.particles.len() as f64 / secs.max(1e-9);
    tracing::info!("simulated {substeps} substeps in {secs:.2} s ({rate:.3e} particle-substeps/s)");
    if clamped > 0 {
        tracing::warn!(
            "{clamped} particle positions were clamped back into the grid's safe region"
        );
    } else {
        tracing::info!("no particle left the grid's safe region");
    }
    Ok(SimulateOutcome::Done { substeps, clamped })
}

fn frame_state(layout: &RenderLayout<'_>, frame: u32, time: f64) -> FrameState {
    let (positions, covariances, rotations) = layout.particle_state();
    FrameState {
        frame,
        time,
        positions: positions.to_vec(),
        covariances: covariances.to_vec(),
        rotations: rotations.iter().map(|r| Quat::from_mat3(r).normalize()).collect(),
    }
}

fn log_simulation(sim: &Simulation) {
    let c = &sim.clock;
    tracing::info!(
        "simulating {} particles ({} Gaussians, {} filled; {} static Gaussians, {} dropped by opacity) \
         on a {}³ grid (dx {:.4})",
        sim.state.particles.len(),
        sim.gaussian_particles,
        sim.state.particles.len() - sim.gaussian_particles,
        sim.static_gaussians.len(),
        sim.dropped,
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
