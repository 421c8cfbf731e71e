//! 3DGS reconstruction: datasets, image metrics and the training loss, the differentiable
//! rasteriser, Adam, densification and the anisotropy regulariser (PhysGaussian Sec. 3.6).

pub mod adam;
pub mod dataset;
pub mod densify;
pub mod diff_raster;
pub mod metrics;
pub mod params;
pub mod trainer;
