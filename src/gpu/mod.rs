//! The device layer: the only module that names wgpu. Adapter choice ([`adapter`]), an open
//! device with checked buffers and errors as values ([`context`]), and the GPU kernels, whose
//! WGSL lives in `shaders/` and is built into the binary.
//!
//! Every GPU path is tested against the CPU code on Mesa's lavapipe in CI
//! (`PHYSSPLAT_ADAPTER=llvmpipe`); a test that finds no adapter fails.

pub mod adapter;
pub mod context;

pub use adapter::{ADAPTER_ENV, AdapterReport, AdapterRequest, NoAdapter, choose};
pub use context::{Gpu, GpuError, grid_2d, survey};

/// The device GPU tests run on: the adapter [`ADAPTER_ENV`] names, `llvmpipe` when unset. It
/// panics when none opens, so a machine without a Vulkan driver fails the tests rather than
/// skipping them.
#[cfg(test)]
pub(crate) fn test_gpu() -> Gpu {
    let name = std::env::var(ADAPTER_ENV).ok().filter(|s| !s.is_empty());
    let request =
        AdapterRequest { name: Some(name.unwrap_or_else(|| "llvmpipe".into())), index: None };
    match Gpu::open(&request) {
        Ok(gpu) => gpu,
        Err(e) => panic!(
            "GPU tests need an adapter ({e}); install Mesa's lavapipe (ci/install-deps.sh) or set \
             {ADAPTER_ENV}"
        ),
    }
}
