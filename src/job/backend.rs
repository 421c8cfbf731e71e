//! Choosing the backends: the spec's `simulation.backend` and `render.backend`, or the
//! `--backend` override, turned into the objects behind the simulation and rendering seams.
//! `auto` opens a hardware GPU when there is one and falls back to the CPU otherwise, saying so
//! in the log and in the backend record the manifest keeps.

use crate::backend::{BackendError, BackendInfo};
use crate::gpu::{AdapterRequest, Gpu, GpuError, GpuRenderer};
use crate::physics::{CpuSimulation, Simulation, SimulationBackend};
use crate::render::{Camera, CpuRenderer, Image, RenderOptions, RenderStats, Renderer, SplatInput};
use crate::spec::{Backend, JobSpec};

/// The backends a job runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Backends {
    pub simulation: Backend,
    pub render: Backend,
    /// Which usable adapter a GPU backend opens (`--device N`); None: the preferred one.
    pub device: Option<usize>,
}

impl Backends {
    /// The spec's choices, or `choice` for both when given.
    pub fn of(spec: &JobSpec, choice: Option<Backend>) -> Self {
        let sim = spec.simulation.as_ref().map_or(Backend::default(), |s| s.backend);
        Self {
            simulation: choice.unwrap_or(sim),
            render: choice.unwrap_or(spec.render.backend),
            device: None,
        }
    }
}

/// The simulation backend `choice` loaded with `sim`. The solver runs on the CPU for every
/// choice today: `gpu` from `--backend` (the spec's own `gpu` is refused by `validate`) is
/// logged and recorded as such.
pub fn simulation_backend(choice: Backend, sim: Simulation) -> Box<dyn SimulationBackend> {
    let cpu: Box<dyn SimulationBackend> = Box::new(CpuSimulation::new(sim));
    match choice {
        Backend::Cpu | Backend::Auto => cpu,
        Backend::Gpu => {
            let note = "the GPU does not simulate yet; simulated on the CPU".to_string();
            tracing::warn!("--backend gpu: {note}");
            Box::new(Noted { inner: cpu, note })
        }
    }
}

/// The renderer `choice`, on the adapter the environment names ([`AdapterRequest::from_env`])
/// and `device` counts to (`--device N`).
pub fn renderer(choice: Backend, device: Option<usize>) -> Result<Box<dyn Renderer>, BackendError> {
    let request = &AdapterRequest { index: device, ..AdapterRequest::from_env() };
    match choice {
        Backend::Cpu => Ok(Box::new(CpuRenderer)),
        Backend::Gpu => Ok(Box::new(open_renderer(request)?)),
        Backend::Auto => match open_renderer(request) {
            Ok(r) => {
                tracing::info!("rendering on the GPU: {}", r.info().device);
                Ok(Box::new(r))
            }
            Err(e) => {
                let note = format!("auto: no usable GPU ({e}); rendered on the CPU");
                tracing::info!("{note}");
                Ok(Box::new(Noted { inner: CpuRenderer, note }))
            }
        },
    }
}

fn open_renderer(request: &AdapterRequest) -> Result<GpuRenderer, GpuError> {
    Ok(GpuRenderer::new(Gpu::open(request)?))
}

/// A backend whose record carries why it ran.
struct Noted<B> {
    inner: B,
    note: String,
}

impl<B> Noted<B> {
    fn noted(&self, mut info: BackendInfo) -> BackendInfo {
        info.note = Some(self.note.clone());
        info
    }
}

impl<R: Renderer> Renderer for Noted<R> {
    fn info(&self) -> BackendInfo {
        self.noted(self.inner.info())
    }

    fn render(
        &mut self,
        input: &SplatInput,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<(Image, RenderStats), BackendError> {
        self.inner.render(input, camera, options)
    }
}

impl SimulationBackend for Noted<Box<dyn SimulationBackend>> {
    fn info(&self) -> BackendInfo {
        self.noted(self.inner.info())
    }

    fn load_state(
        &mut self,
        state: crate::physics::SimState,
        incremental: Option<crate::physics::IncrementalState>,
    ) -> Result<(), BackendError> {
        self.inner.load_state(state, incremental)
    }

    fn advance_frame(
        &mut self,
        frame: u32,
    ) -> Result<crate::physics::FrameStats, crate::physics::FrameError> {
        self.inner.advance_frame(frame)
    }

    fn checkpoint_state(
        &self,
    ) -> Result<(crate::physics::SimState, Option<crate::physics::IncrementalState>), BackendError>
    {
        self.inner.checkpoint_state()
    }

    fn deformed_gaussians(
        &self,
        count: usize,
        out: &mut crate::physics::DeformedGaussians,
    ) -> Result<(), BackendError> {
        self.inner.deformed_gaussians(count, out)
    }

    fn time(&self) -> f64 {
        self.inner.time()
    }

    fn substep(&self) -> u64 {
        self.inner.substep()
    }

    fn particle_count(&self) -> usize {
        self.inner.particle_count()
    }
}
