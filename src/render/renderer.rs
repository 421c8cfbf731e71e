//! The rendering seam: one trait from splat input and a camera to an image. The CPU reference
//! rasteriser is its first implementation ([`CpuRenderer`]); the job layer picks one, and every
//! caller that renders (the render stage, `render-scene`, `bench render`, evaluation) goes
//! through it.

use super::rasterize::{RenderOptions, RenderStats, SplatInput, rasterize_with_stats};
use super::{Camera, Image, Image8};
pub use crate::backend::{BackendError, BackendInfo, DeviceSeconds};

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

    /// [`Self::render`] in 8 bits a channel ([`super::image::to_u8`]), as frames are written.
    /// A device renderer converts before the copy back, which then moves a quarter of the
    /// bytes; the result is the same.
    fn render8(
        &mut self,
        input: &SplatInput,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<(Image8, RenderStats), BackendError> {
        let (image, stats) = self.render(input, camera, options)?;
        Ok((image.to_image8(), stats))
    }

    /// Bytes of input the last render copied to a device (`None` for renderers without one).
    fn last_upload_bytes(&self) -> Option<u64> {
        None
    }

    /// Where the device's time went in the frames rendered so far (profiled ones aside), where
    /// the device measures it (a GPU with timestamps); `None` for the CPU.
    fn device_seconds(&self) -> Option<DeviceSeconds> {
        None
    }

    /// [`Self::render8`] with the device's seconds for each stage of the frame, in order
    /// (`None` for renderers without a device or devices without timestamps).
    fn profile8(
        &mut self,
        input: &SplatInput,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<(Image8, RenderStats, Option<StageSeconds>), BackendError> {
        let (image, stats) = self.render8(input, camera, options)?;
        Ok((image, stats, None))
    }
}

/// Seconds a device spent in each stage of a frame, in order.
pub type StageSeconds = Vec<(&'static str, f64)>;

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
