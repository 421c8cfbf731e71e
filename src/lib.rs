//! physsplat: PhysGaussian-style simulation and rendering of 3D Gaussian Splatting scenes.
//!
//! The library is organised as a pipeline (see ARCHITECTURE.md): [`spec`] turns a TOML job spec into
//! validated types, [`scene`] holds and reads Gaussian scenes, [`render`] projects and splats them on the
//! CPU, [`video`] encodes frames through the system ffmpeg, and [`cli`] ties the stages together.

pub mod atomic_file;
pub mod backend;
pub mod bench;
pub mod checkpoint;
pub mod cli;
pub mod dashboard;
pub mod exit;
pub mod farm;
pub mod gpu;
pub mod job;
pub mod lock;
pub mod math;
pub mod physics;
pub mod render;
pub mod scene;
pub mod spec;
pub mod train;
pub mod video;
