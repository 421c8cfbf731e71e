//! Choosing the backends: the spec's `simulation.backend` and `render.backend`, or the
//! `--backend` override, turned into the objects behind the simulation and rendering seams.

use crate::physics::{CpuSimulation, Simulation, SimulationBackend};
use crate::render::{CpuRenderer, Renderer};
use crate::spec::{Backend, JobSpec};

/// The backends a job runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Backends {
    pub simulation: Backend,
    pub render: Backend,
}

impl Backends {
    /// The spec's choices, or `choice` for both when given.
    pub fn of(spec: &JobSpec, choice: Option<Backend>) -> Self {
        let sim = spec.simulation.as_ref().map_or(Backend::default(), |s| s.backend);
        Self { simulation: choice.unwrap_or(sim), render: choice.unwrap_or(spec.render.backend) }
    }
}

/// The simulation backend `choice` loaded with `sim`.
pub fn simulation_backend(choice: Backend, sim: Simulation) -> Box<dyn SimulationBackend> {
    match choice {
        Backend::Cpu => Box::new(CpuSimulation::new(sim)),
    }
}

/// The renderer `choice`.
pub fn renderer(choice: Backend) -> Box<dyn Renderer> {
    match choice {
        Backend::Cpu => Box::new(CpuRenderer),
    }
}
