//! Choosing the backends: the spec's `simulation.backend` and `render.backend`, or the
//! `--backend` override, turned into the objects behind the simulation and rendering seams.
//! `auto` opens a hardware GPU when there is one and falls back to the CPU otherwise, saying so
//! in the log and in the backend record the manifest keeps.

use crate::backend::{BackendError, BackendInfo};
use crate::gpu::{AdapterRequest, Gpu, GpuError, GpuRenderer, GpuSimulation};
use crate::physics::{CpuSimulation, DeformedGaussians, Simulation, SimulationBackend};
use crate::render::{
    Camera, CpuRenderer, Image, Image8, RenderOptions, RenderStats, Renderer, SplatInput,
    StageSeconds,
};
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

/// The simulation backend `choice` loaded with `sim`, on the adapter the environment names and
/// `device` counts to (as for [`renderer`]). `auto` falls back to the CPU, saying why.
pub fn simulation_backend(
    choice: Backend,
    device: Option<usize>,
    sim: Simulation,
) -> Result<Box<dyn SimulationBackend>, BackendError> {
    let request = &AdapterRequest { index: device, ..AdapterRequest::from_env() };
    match choice {
        Backend::Cpu => Ok(Box::new(CpuSimulation::new(sim))),
        Backend::Gpu => Ok(Box::new(open_simulation(request, sim)?)),
        Backend::Auto => match open_simulation(request, sim.clone()) {
            Ok(s) => {
                tracing::info!("simulating on the GPU: {}", s.info().device);
                Ok(Box::new(s))
            }
            Err(e) => {
                let note = format!("auto: no usable GPU ({e}); simulated on the CPU");
                tracing::info!("{note}");
                let cpu: Box<dyn SimulationBackend> = Box::new(CpuSimulation::new(sim));
                Ok(Box::new(Noted { inner: cpu, note }))
            }
        },
    }
}

/// Where a solver runs, chosen without loading a simulation: for tools that build their own
/// problems (`bench sim`).
#[derive(Debug, Clone)]
pub enum SimDevice {
    Cpu,
    Gpu(AdapterRequest),
}

impl SimDevice {
    pub fn short(&self) -> &'static str {
        match self {
            SimDevice::Cpu => "cpu",
            SimDevice::Gpu(_) => "gpu",
        }
    }

    pub fn describe(&self) -> String {
        match self {
            SimDevice::Cpu => "cpu".into(),
            SimDevice::Gpu(r) => match Gpu::open(r) {
                Ok(g) => format!("gpu ({})", g.report.describe()),
                Err(e) => format!("gpu (unavailable: {e})"),
            },
        }
    }
}

/// The device `choice` would simulate on: `gpu` fails without a usable adapter, `auto` falls
/// back to the CPU (logged).
pub fn simulation_device(
    choice: Backend,
    device: Option<usize>,
) -> Result<SimDevice, BackendError> {
    let request = AdapterRequest { index: device, ..AdapterRequest::from_env() };
    match choice {
        Backend::Cpu => Ok(SimDevice::Cpu),
        Backend::Gpu => {
            Gpu::open(&request)?;
            Ok(SimDevice::Gpu(request))
        }
        Backend::Auto => match Gpu::open(&request) {
            Ok(_) => Ok(SimDevice::Gpu(request)),
            Err(e) => {
                tracing::info!("auto: no usable GPU ({e}); the CPU");
                Ok(SimDevice::Cpu)
            }
        },
    }
}

fn open_simulation(request: &AdapterRequest, sim: Simulation) -> Result<GpuSimulation, GpuError> {
    GpuSimulation::new(Gpu::open(request)?, sim)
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

    fn render8(
        &mut self,
        input: &SplatInput,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<(Image8, RenderStats), BackendError> {
        self.inner.render8(input, camera, options)
    }

    fn last_upload_bytes(&self) -> Option<u64> {
        self.inner.last_upload_bytes()
    }

    fn profile8(
        &mut self,
        input: &SplatInput,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<(Image8, RenderStats, Option<StageSeconds>), BackendError> {
        self.inner.profile8(input, camera, options)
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
        out: &mut DeformedGaussians,
    ) -> Result<(), BackendError> {
        self.inner.deformed_gaussians(count, out)
    }

    fn run_frames(
        &mut self,
        frames: std::ops::Range<u32>,
        count: usize,
        each: &mut dyn FnMut(crate::physics::FrameOutput<'_>) -> bool,
    ) -> Result<u32, crate::physics::FrameError> {
        self.inner.run_frames(frames, count, each)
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
