//! A simulation ready to run: state, parameters, clock and kinematics mode, and what a frame of
//! substeps observes (the safety checks reported once per frame).

use glam::Mat3;

use super::clock::{CflBound, Clock};
use super::solver::{SimParams, SimState};
use crate::math::Covariance;

/// How Gaussian covariances follow the deformation (paper Sec. 3.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Kinematics {
    /// a = F A⁰ Fᵀ from the total deformation gradient (Eq. 8).
    #[default]
    TotalF,
    /// The rate form a ← a + dt (∇v a + a ∇vᵀ) (Eq. 10), integrated every substep.
    Incremental,
}

/// The physics of a job, set up and at rest: what a simulation backend loads.
#[derive(Debug, Clone)]
pub struct Simulation {
    pub state: SimState,
    pub params: SimParams,
    pub clock: Clock,
    pub cfl: CflBound,
    pub kinematics: Kinematics,
    /// Rest covariances A⁰ in simulation space, indexed by particle id.
    pub rest_covariances: Vec<Covariance>,
}

impl Simulation {
    /// The incremental kinematics state at rest, when the job asks for that mode.
    pub fn incremental_state(&self) -> Option<IncrementalState> {
        (self.kinematics == Kinematics::Incremental).then(|| IncrementalState {
            covariances: self.rest_covariances.clone(),
            rotations: vec![Mat3::IDENTITY; self.rest_covariances.len()],
        })
    }
}

/// Why a frame stopped: the simulation went unstable (exit 4).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Unstable {
    #[error(
        "the simulation went unstable at frame {frame}, substep {substep}: {count} particles have \
         NaN or infinite state; lower `simulation.substep_dt` (or use \"auto\"), soften the material \
         or raise the grid resolution"
    )]
    NonFinite { frame: u32, substep: u64, count: usize },
    #[error(
        "the simulation ran away at frame {frame}, substep {substep}: a particle moves at {speed:.3} \
         m/s, more than a cell ({dx}) per substep of {dt:e} s; lower `simulation.substep_dt` or \
         `simulation.cfl`"
    )]
    Runaway { frame: u32, substep: u64, speed: f32, dx: f32, dt: f32 },
    #[error(
        "particles keep leaving the grid: {clamped} were clamped back into its safe region during \
         frame {frame}, after clamps in each of the {frames} frames before; keep \
         `simulation.walls` above 0 or add a floor (`[[boundary]]` with `kind = \"surface\"`), and \
         check that the object fits in the domain"
    )]
    Escaping { frame: u32, frames: u32, clamped: usize },
}

impl crate::exit::ExitClass for Unstable {
    fn exit(&self) -> crate::exit::Exit {
        crate::exit::Exit::Unstable
    }
}

/// What a frame of substeps observed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameStats {
    pub substeps: u32,
    /// Particles clamped back into the grid's safe region during the frame.
    pub clamped: usize,
    pub max_speed: f32,
}

/// Frames in a row with clamped particles after which the simulation is declared unstable.
pub const CLAMPED_FRAMES_LIMIT: u32 = 5;

/// Watches for particles that keep being clamped into the grid: a clamp now and then is a
/// particle grazing the safe region, clamps frame after frame mean the boundaries do not hold
/// the material (no walls, an object larger than the domain).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ClampWatch {
    /// Consecutive frames so far with at least one clamp.
    frames: u32,
}

impl ClampWatch {
    /// Records a frame's statistics; an error once clamps have lasted [`CLAMPED_FRAMES_LIMIT`]
    /// frames in a row.
    pub fn observe(&mut self, frame: u32, stats: &FrameStats) -> Result<(), Unstable> {
        if stats.clamped == 0 {
            self.frames = 0;
            return Ok(());
        }
        self.frames += 1;
        if self.frames >= CLAMPED_FRAMES_LIMIT {
            return Err(Unstable::Escaping {
                frame,
                frames: self.frames - 1,
                clamped: stats.clamped,
            });
        }
        Ok(())
    }
}

/// Per-particle state of the incremental kinematics (Eq. 10), indexed by particle id.
#[derive(Debug, Clone, PartialEq)]
pub struct IncrementalState {
    pub covariances: Vec<Covariance>,
    pub rotations: Vec<Mat3>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamps_frame_after_frame_are_an_error_and_an_occasional_one_is_not() {
        let clamped = |n| FrameStats { substeps: 10, clamped: n, max_speed: 1.0 };
        let mut watch = ClampWatch::default();
        for frame in 1..100 {
            // A clamp every other frame never adds up.
            watch.observe(frame, &clamped(frame as usize % 2)).unwrap();
        }
        let mut watch = ClampWatch::default();
        for frame in 1..CLAMPED_FRAMES_LIMIT {
            watch.observe(frame, &clamped(3)).unwrap();
        }
        let e = watch.observe(CLAMPED_FRAMES_LIMIT, &clamped(7)).unwrap_err();
        assert_eq!(e, Unstable::Escaping { frame: CLAMPED_FRAMES_LIMIT, frames: 4, clamped: 7 });
        assert!(e.to_string().contains("simulation.walls"), "{e}");
    }
}
