//! The device layer: the only module that names wgpu. Adapter choice ([`adapter`]), an open
//! device with checked buffers and errors as values ([`context`]), and the GPU kernels, whose
//! WGSL lives in `shaders/` and is built into the binary.
//!
//! Every GPU path is tested against the CPU code on Mesa's lavapipe in CI
//! (`PHYSSPLAT_ADAPTER=llvmpipe`); a test that finds no adapter fails.

pub mod adapter;
pub mod context;
pub mod driver_hint;
#[cfg(test)]
pub(crate) mod hardware_rounding;
pub mod mpm;
pub mod render;
pub mod scan;
pub mod sort;
pub mod stamps;

pub use adapter::{ADAPTER_ENV, AdapterReport, AdapterRequest, NoAdapter, choose, qualifying};
pub use context::{Gpu, GpuError, grid_2d, survey};
pub use mpm::GpuSimulation;
pub use render::GpuRenderer;
pub use scan::PrefixSum;
pub use sort::{RadixSort, SortScratch};

/// The device GPU tests run on: the adapter [`ADAPTER_ENV`] names, `llvmpipe` when unset. It
/// panics when none opens, so a machine without a Vulkan driver fails the tests rather than
/// skipping them.
#[cfg(test)]
pub(crate) fn test_gpu() -> Gpu {
    test_gpu_with(|_| {})
}

/// A kernel for [`run_test_kernel`]: the input `a` (vec4s, `inputs` of them a thread), the
/// output `o` (an array of `output`), and `main`, which runs `body` for each thread `i` whose
/// inputs there are.
#[cfg(test)]
pub(crate) fn test_kernel(inputs: u32, output: &str, body: &str) -> String {
    format!(
        "@group(0) @binding(0) var<storage, read> a: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read_write> o: array<{output}>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {{
    let i = gid.x;
    if i >= arrayLength(&a) / {inputs}u {{
        return;
    }}
{body}
}}
"
    )
}

/// What `entry` of the WGSL `source` writes to its `binding(1)` (`out_bytes` of it), given
/// `input` at `binding(0)`, over `threads` invocations in workgroups of 64: for tests of one
/// kernel function against the host.
#[cfg(test)]
pub(crate) fn run_test_kernel(
    gpu: &Gpu,
    source: &str,
    input: &[u8],
    out_bytes: u64,
    threads: usize,
) -> Vec<u8> {
    let pipeline = gpu.pipeline("test kernel", source, "main");
    let a = gpu.upload("test input", input).unwrap();
    let o = gpu.storage("test output", out_bytes).unwrap();
    let bind = gpu.bind(&pipeline, &[&a, &o]);
    let mut encoder = gpu.encoder();
    {
        let mut pass = encoder.begin_compute_pass(&Default::default());
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &bind, &[]);
        pass.dispatch_workgroups(threads.div_ceil(64) as u32, 1, 1);
    }
    gpu.submit_and_read(encoder, &[(&o, out_bytes)]).unwrap().remove(0)
}

/// [`test_gpu`] with storage bindings of at most `bytes`, enforced by wgpu: tests split inputs
/// across bindings with small scenes, and binding more is a validation error.
#[cfg(test)]
pub(crate) fn test_gpu_with_binding_limit(bytes: u64) -> Gpu {
    test_gpu_with(|limits| {
        let limit = &mut limits.max_storage_buffer_binding_size;
        *limit = (*limit).min(bytes);
    })
}

#[cfg(test)]
fn test_gpu_with(lower: impl FnOnce(&mut wgpu::Limits)) -> Gpu {
    let name = std::env::var(ADAPTER_ENV).ok().filter(|s| !s.is_empty());
    let request =
        AdapterRequest { name: Some(name.unwrap_or_else(|| "llvmpipe".into())), index: None };
    match Gpu::open_with(&request, lower) {
        Ok(gpu) => gpu,
        Err(e) => panic!(
            "GPU tests need an adapter ({e}); install Mesa's lavapipe (ci/install-deps.sh) or set \
             {ADAPTER_ENV}"
        ),
    }
}

/// splitmix64: a small deterministic generator for GPU test data.
#[cfg(test)]
pub(crate) struct SplitMix(pub u64);

/// The 32-bit linear congruential generator of Numerical Recipes, for kernel-function tests'
/// inputs: 24 bits a draw.
#[cfg(test)]
pub(crate) struct Lcg(pub u32);

#[cfg(test)]
impl Lcg {
    /// In [0, 1).
    pub fn unit(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (self.0 >> 8) as f32 / (1u32 << 24) as f32
    }

    /// In [−1, 1).
    pub fn signed(&mut self) -> f32 {
        2.0 * self.unit() - 1.0
    }
}

#[cfg(test)]
impl SplitMix {
    pub fn next_u32(&mut self) -> u32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 32) as u32
    }
}
