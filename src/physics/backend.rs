//! The simulation backend seam: one trait that runs a simulation a frame at a time, whatever
//! device it runs on. The CPU solver ([`super::cpu::CpuSimulation`]) is its first implementation;
//! the job layer picks one, and nothing below the job knows which one runs.
//!
//! A backend is made from a [`super::Simulation`] (state at rest and parameters), may load a
//! checkpoint's state instead, advances whole output frames (the safety checks are reported once
//! per frame), reads its state back in canonical order for checkpoints, and hands out the frame's
//! deformed Gaussians in simulation space.

use glam::{Mat3, Vec3};
use rayon::prelude::*;

use super::Particles;
use super::kinematics;
use super::simulation::{FrameStats, IncrementalState, Unstable};
use super::solver::SimState;
pub use crate::backend::{BackendError, BackendInfo, DeviceSeconds};
use crate::exit::{Exit, ExitClass};
use crate::math::Covariance;

/// Why a frame did not complete.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error(transparent)]
    Unstable(#[from] Unstable),
    #[error(transparent)]
    Backend(#[from] BackendError),
}

impl ExitClass for FrameError {
    fn exit(&self) -> Exit {
        match self {
            FrameError::Unstable(e) => e.exit(),
            FrameError::Backend(e) => e.exit(),
        }
    }
}

/// The Gaussians of particle ids `0..count` after a frame, in simulation space, indexed by id:
/// centres, covariances (F·A⁰·Fᵀ, or the incremental ones) and SH rotations R (Eq. 9).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DeformedGaussians {
    pub positions: Vec<Vec3>,
    pub covariances: Vec<Covariance>,
    pub rotations: Vec<Mat3>,
}

impl DeformedGaussians {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Sizes every array for `count` Gaussians (contents unspecified until written).
    pub fn resize(&mut self, count: usize) {
        self.positions.resize(count, Vec3::ZERO);
        self.covariances.resize(count, Covariance::default());
        self.rotations.resize(count, Mat3::IDENTITY);
    }

    /// The deformed Gaussians of particle ids `0..count` of `particles` (in any order): from
    /// the total F and the rest covariances `rest` (by id), or from the incremental state.
    pub fn fill(
        &mut self,
        particles: &Particles,
        rest: &[Covariance],
        incremental: Option<&IncrementalState>,
        count: usize,
    ) {
        let p = particles;
        self.resize(count);
        let computed: Vec<_> = (0..p.len())
            .into_par_iter()
            .filter_map(|i| {
                let id = p.id[i] as usize;
                if id >= count {
                    return None;
                }
                let (a, r) = match incremental {
                    Some(inc) => (inc.covariances[id], inc.rotations[id]),
                    None => (
                        kinematics::deformed_covariance(&rest[id], &p.f[i]),
                        kinematics::sh_rotation(&p.f[i]),
                    ),
                };
                Some((id, p.x[i], a, r))
            })
            .collect();
        for (id, x, a, r) in computed {
            self.positions[id] = x;
            self.covariances[id] = a;
            self.rotations[id] = r;
        }
    }
}

/// One frame as [`SimulationBackend::run_frames`] hands it over.
#[derive(Debug, Clone, Copy)]
pub struct FrameOutput<'a> {
    pub frame: u32,
    /// Simulated time at the frame's end, seconds.
    pub time: f64,
    pub stats: FrameStats,
    pub gaussians: &'a DeformedGaussians,
}

/// A simulation that runs a frame at a time on some device.
pub trait SimulationBackend {
    /// The backend and device that run this simulation.
    fn info(&self) -> BackendInfo;

    /// Continues from a checkpoint's state (solver state and, in the incremental mode, the
    /// kinematic state) instead of the rest state.
    fn load_state(
        &mut self,
        state: SimState,
        incremental: Option<IncrementalState>,
    ) -> Result<(), BackendError>;

    /// Runs the substeps of output frame `frame` (frame k ends at k · frame_dt). A frame that
    /// succeeds leaves the state canonical, so every frame end is a checkpoint boundary.
    fn advance_frame(&mut self, frame: u32) -> Result<FrameStats, FrameError>;

    /// The state in canonical order, for a checkpoint: a run resumed from it with
    /// [`Self::load_state`] continues bit for bit as the run that never stopped.
    fn checkpoint_state(&self) -> Result<(SimState, Option<IncrementalState>), BackendError>;

    /// Writes the deformed Gaussians of particle ids `0..count` into `out`, resized to `count`.
    fn deformed_gaussians(
        &self,
        count: usize,
        out: &mut DeformedGaussians,
    ) -> Result<(), BackendError>;

    /// Runs the frames of `frames` in order and hands each one's stats and deformed Gaussians
    /// (ids `0..count`) to `each`, which says whether to go on. A device backend computes the
    /// next frame while `each` handles one, so when `each` says stop, the frame already under
    /// way is finished and handed over too, whatever `each` answers for it. Returns how many
    /// frames were handed over; the state is at the last of them.
    fn run_frames(
        &mut self,
        frames: std::ops::Range<u32>,
        count: usize,
        each: &mut dyn FnMut(FrameOutput<'_>) -> bool,
    ) -> Result<u32, FrameError> {
        let mut gaussians = DeformedGaussians::default();
        let mut done = 0;
        for frame in frames {
            let stats = self.advance_frame(frame)?;
            self.deformed_gaussians(count, &mut gaussians)?;
            done += 1;
            let time = self.time();
            if !each(FrameOutput { frame, time, stats, gaussians: &gaussians }) {
                break;
            }
        }
        Ok(done)
    }

    /// Simulated time, seconds.
    fn time(&self) -> f64;

    /// Substeps taken since the start of the simulation.
    fn substep(&self) -> u64;

    /// Number of particles (Gaussians and filled ones).
    fn particle_count(&self) -> usize;

    /// Where the device's time went in the frames [`Self::run_frames`] ran, where the device
    /// measures it (a GPU with timestamps); `None` for the CPU.
    fn device_seconds(&self) -> Option<DeviceSeconds> {
        None
    }
}
