//! The rendering seam: one trait from splat input and a camera to an image. The CPU reference
//! rasteriser is its first implementation ([`CpuRenderer`]); the job layer picks one, and every
//! caller that renders (the render stage, `render-scene`, `bench render`, evaluation) goes
//! through it.

use super::rasterize::{RenderOptions, RenderStats, SplatInput, rasterize_with_stats};
use super::{Camera, Image};
pub use crate::backend::{BackendError, BackendInfo};

/// Renders Gaussians as 3DGS does (RGBA: colour C + T·background, alpha 1 − T).
pub trait Renderer {
    /// The backend and device that render.
    fn info(&self) -> BackendInfo;

    /// Renders `input` seen by `camera`, with what the render counted.
    fn render(
        &mut self,
        input: &SplatInput,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<(Image, RenderStats), BackendError>;

    /// Bytes of input the last render copied to a device (`None` for renderers without one).
    fn last_upload_bytes(&self) -> Option<u64> {
        None
    }
}

/// The CPU reference rasteriser, deterministic for any thread count.
#[derive(Debug, Clone, Copy, Default)]
pub struct CpuRenderer;

impl Renderer for CpuRenderer {
    fn info(&self) -> BackendInfo {
        BackendInfo::cpu()
    }

    fn render(
        &mut self,
        input: &SplatInput,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<(Image, RenderStats), BackendError> {
        Ok(rasterize_with_stats(input, camera, options))
    }
}
