//! The CPU simulation backend: the fast deterministic solver ([`fast::step`]) behind the
//! [`SimulationBackend`] seam. Bit-identical results for any thread count.

use rayon::prelude::*;

use super::backend::{BackendError, BackendInfo, DeformedGaussians, FrameError, SimulationBackend};
use super::fast::{self, Workspace};
use super::kinematics;
use super::simulation::{FrameStats, IncrementalState, Simulation, Unstable};
use super::solver::SimState;

/// A simulation on the CPU with its workspace.
pub struct CpuSimulation {
    sim: Simulation,
    work: Workspace,
    incremental: Option<IncrementalState>,
}

impl CpuSimulation {
    /// Loads a simulation at rest.
    pub fn new(sim: Simulation) -> Self {
        let work = Workspace::new(&sim.params);
        let incremental = sim.incremental_state();
        Self { sim, work, incremental }
    }

    /// The simulation as it stands (state, parameters, clock).
    pub fn simulation(&self) -> &Simulation {
        &self.sim
    }
}

impl SimulationBackend for CpuSimulation {
    fn info(&self) -> BackendInfo {
        BackendInfo::cpu()
    }

    fn load_state(
        &mut self,
        state: SimState,
        incremental: Option<IncrementalState>,
    ) -> Result<(), BackendError> {
        self.sim.state = state;
        // A checkpoint of a total-F run has no kinematic state; keep the rest state then.
        if incremental.is_some() {
            self.incremental = incremental;
        }
        // A fresh workspace: resuming must not depend on what the old one held.
        self.work = Workspace::new(&self.sim.params);
        Ok(())
    }

    fn advance_frame(&mut self, frame: u32) -> Result<FrameStats, FrameError> {
        let sim = &mut self.sim;
        let mut stats = FrameStats::default();
        let dx = sim.params.grid.dx;
        let dt = sim.params.dt;
        for _ in 0..sim.clock.substeps_per_frame {
            let s = fast::step(&mut sim.state, &sim.params, &mut self.work);
            stats.substeps += 1;
            stats.clamped += s.clamped;
            stats.max_speed = stats.max_speed.max(s.max_speed);
            let substep = sim.state.substep;
            if s.non_finite > 0 {
                return Err(Unstable::NonFinite { frame, substep, count: s.non_finite }.into());
            }
            if s.max_speed * dt > dx {
                let speed = s.max_speed;
                return Err(Unstable::Runaway { frame, substep, speed, dx, dt }.into());
            }
            if let Some(inc) = self.incremental.as_mut() {
                advance_incremental(inc, &sim.state.particles, dt);
            }
        }
        // One sort per frame; it also restores the lazy sort's drift budget.
        fast::canonicalize(&mut sim.state, &sim.params, &mut self.work);
        Ok(stats)
    }

    fn checkpoint_state(&self) -> Result<(SimState, Option<IncrementalState>), BackendError> {
        Ok((self.sim.state.clone(), self.incremental.clone()))
    }

    fn deformed_gaussians(
        &self,
        count: usize,
        out: &mut DeformedGaussians,
    ) -> Result<(), BackendError> {
        out.fill(
            &self.sim.state.particles,
            &self.sim.rest_covariances,
            self.incremental.as_ref(),
            count,
        );
        Ok(())
    }

    fn time(&self) -> f64 {
        self.sim.state.time
    }

    fn substep(&self) -> u64 {
        self.sim.state.substep
    }

    fn particle_count(&self) -> usize {
        self.sim.state.particles.len()
    }
}

fn advance_incremental(inc: &mut IncrementalState, particles: &super::Particles, dt: f32) {
    // Particle arrays are in solver order; the kinematic state is by id.
    let updates: Vec<_> = (0..particles.len())
        .into_par_iter()
        .map(|p| {
            let id = particles.id[p] as usize;
            let c = &particles.c[p];
            let a = kinematics::advance_covariance(&inc.covariances[id], c, dt);
            let r = kinematics::advance_rotation(&inc.rotations[id], c, dt);
            (id, a, r)
        })
        .collect();
    for (id, a, r) in updates {
        inc.covariances[id] = a;
        inc.rotations[id] = r;
    }
}
