//! Cameras, camera paths, spherical harmonics and the CPU reference rasteriser.
//!
//! Everything here is pure: no files, no processes. Camera files are parsed from strings that the
//! caller has read.

pub mod camera;
pub mod camera_files;
pub mod camera_path;
pub mod frame_splats;
pub mod ground;
pub mod image;
pub mod rasterize;
pub mod renderer;
pub mod sh;

pub use camera::Camera;
pub use frame_splats::FrameSplats;
pub use ground::CheckerGround;
pub use image::{Image, Image8};
pub use rasterize::{
    DILATION, InputKeys, MAX_DILATION, RenderOptions, RenderStats, SceneSplats, ScreenFilter,
    SplatInput, SplatInputError, rasterize,
};
pub use renderer::{CpuRenderer, Renderer, StageSeconds};
