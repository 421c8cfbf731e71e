//! What the simulation and rendering seams share: the record of which backend and device ran,
//! a device's own account of its time, and the error of a device that failed. The traits
//! themselves are [`crate::physics::SimulationBackend`] and [`crate::render::Renderer`].

use crate::exit::{Exit, ExitClass};

/// Which backend ran, on which device: what manifests and checkpoints record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BackendInfo {
    /// `cpu` or `gpu`.
    pub backend: &'static str,
    /// The device in words: the thread count for the CPU, the adapter for a GPU.
    pub device: String,
    /// Why this backend ran when the spec left the choice open (`auto` without a usable GPU).
    pub note: Option<String>,
}

impl BackendInfo {
    /// The CPU backend on the current thread pool.
    pub fn cpu() -> Self {
        Self {
            backend: "cpu",
            device: format!("{} threads", rayon::current_num_threads()),
            note: None,
        }
    }
}

/// Where a device backend's time went, as the device measured it (timestamps between its
/// commands), summed over the frames it ran or rendered.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DeviceSeconds {
    /// The frames' work: substeps, reordering and deformed Gaussians, or a render's kernels.
    pub compute: f64,
    /// Copying each frame's results (stats and Gaussians, or the image) out to memory the
    /// host reads.
    pub copy_out: f64,
    /// Frames measured.
    pub frames: u32,
}

impl DeviceSeconds {
    /// " (on the device: computing A s, copying the `results` out B s)" for a stage's log
    /// line, or nothing where no frame was measured.
    pub fn log_note(seconds: Option<Self>, results: &str) -> String {
        match seconds {
            Some(d) if d.frames > 0 => format!(
                " (on the device: computing {:.2} s, copying the {results} out {:.2} s)",
                d.compute, d.copy_out
            ),
            _ => String::new(),
        }
    }
}

/// A backend's device failed (lost, out of memory, over a limit): retry elsewhere (exit 76).
#[derive(Debug, thiserror::Error)]
#[error("the {backend} backend failed: {source}")]
pub struct BackendError {
    pub backend: &'static str,
    #[source]
    pub source: Box<dyn std::error::Error + Send + Sync>,
}

impl ExitClass for BackendError {
    fn exit(&self) -> Exit {
        Exit::Gpu
    }
}
