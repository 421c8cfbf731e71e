//! The GPU rasteriser behind the rendering seam: the CPU reference's three stages as WGSL
//! kernels (`shaders/splat_*.wgsl`).
//!
//! 1. `project`: one thread per Gaussian (3DGS `preprocessCUDA`), in the CPU's float order;
//! 2. binning without a host round trip: the Gaussians sorted by depth (stable radix sort, so
//!    equal depths stay in input order), their tile counts gathered in that order and prefix
//!    summed, one (tile, Gaussian) entry per covered tile emitted, the entries sorted stably by
//!    tile, and each tile's range found. Each tile's list is then in (depth, index) order, the
//!    CPU's order;
//! 3. `blend`: one 16×16 workgroup per tile, front to back.
//!
//! The one number the host needs is the entry count, to size the entry list: the list keeps a
//! capacity across frames, and a frame that needed more is rendered again with room (the count
//! comes back with the image, so steady state has no extra round trip).

use std::collections::HashMap;

use bytemuck::{Pod, Zeroable};

use super::context::{Gpu, GpuError, all_ok, grid_2d};
use super::scan::PrefixSum;
use super::sort::{RadixSort, SortScratch};
use super::stamps::{FrameStamps, Stamps};
use crate::backend::{BackendError, BackendInfo, DeviceSeconds};
use crate::render::image::u8_thresholds;
use crate::render::rasterize::TILE_SIZE;
use crate::render::rasterize::project::ViewProjection;
use crate::render::{
    Camera, Image, Image8, RenderOptions, RenderStats, Renderer, SplatInput, StageSeconds,
};

/// The most bytes a Gaussian takes in any one per-Gaussian output (the splat is split in three
/// arrays of 16, the tile rectangles are 16), so one binding holds the outputs of its size over
/// this many Gaussians.
const OUTPUT_BYTES: u64 = 16;

/// What to do when the per-Gaussian outputs exceed the adapter's binding `limit`.
fn too_many_gaussians(_what: &str, limit: u64) -> String {
    format!(
        "this adapter's bindings hold the per-Gaussian outputs of at most {} Gaussians \
         ({OUTPUT_BYTES} bytes each in the widest array): render fewer Gaussians, or use the CPU \
         backend",
        limit / OUTPUT_BYTES
    )
}

/// Storage buffers the renderer's widest kernel binds (`splat_project`).
const STORAGE_BUFFERS: u32 = 13;

/// What to do when a frame's buffers exceed the adapter's bindings.
const RENDER_LESS: &str = "render fewer Gaussians or a smaller image, or use the CPU backend";

const PROJECT: &str = include_str!("../../shaders/splat_project.wgsl");
const GATHER: &str = include_str!("../../shaders/splat_gather.wgsl");
const EMIT: &str = include_str!("../../shaders/splat_emit.wgsl");
const RANGES: &str = include_str!("../../shaders/splat_ranges.wgsl");
const BLEND: &str = include_str!("../../shaders/splat_blend.wgsl");
const PACK: &str = include_str!("../../shaders/splat_pack.wgsl");

/// Threads per workgroup of the one-dimensional kernels.
const GROUP: u32 = 256;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ProjectParams {
    rot: [[f32; 4]; 3],
    translation: [f32; 4],
    position: [f32; 4],
    intrinsics: [f32; 4],
    limits: [f32; 4],
    near_plane: f32,
    count: u32,
    sh_degree: u32,
    sh_coeffs: u32,
    tiles_x: u32,
    tiles_y: u32,
    has_rotations: u32,
    row_threads: u32,
    first: u32,
    antialiased: u32,
    dilation: f32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GatherParams {
    count: u32,
    row_threads: u32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct EmitParams {
    count: u32,
    row_threads: u32,
    tiles_x: u32,
    capacity: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct RangesParams {
    row_threads: u32,
    capacity: u32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PackParams {
    pixels: u32,
    row_threads: u32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct BlendParams {
    width: u32,
    height: u32,
    tiles_x: u32,
    _pad: u32,
    background: [f32; 4],
}

/// Renders on a GPU: [`Renderer`] for an open [`Gpu`].
pub struct GpuRenderer {
    gpu: Gpu,
    project: wgpu::ComputePipeline,
    gather: wgpu::ComputePipeline,
    emit: wgpu::ComputePipeline,
    ranges: wgpu::ComputePipeline,
    blend: wgpu::ComputePipeline,
    pack: wgpu::ComputePipeline,
    /// The least f32 of each 8-bit level (`image::u8_thresholds`), for `pack`.
    thresholds: wgpu::Buffer,
    scan: PrefixSum,
    sort: RadixSort,
    /// Room in the tile-entry list, kept across frames.
    capacity: u32,
    /// Buffers kept across frames (a frame like the last allocates nothing).
    pool: Pool,
    /// The sorts' scratch, for the Gaussian count and the entry capacity it was made for.
    depth_scratch: Option<SortScratch>,
    entry_scratch: Option<SortScratch>,
    /// Workgroups per dispatch dimension (the adapter's limit; lowered by tests).
    max_groups: u32,
    /// Timestamps between the stages of the next frames, while one is profiled.
    stamps: Option<Stamps>,
    /// The last stamped frame's ticks.
    ticks: Vec<u64>,
    /// Three timestamps a frame that is not profiled (its start, its image done, the image
    /// copied out); `None` without timestamps.
    frame_stamps: Option<FrameStamps>,
    /// What those timestamps add up to.
    device_seconds: DeviceSeconds,
}

/// The stages of a frame on the device, in order, each timed between two timestamps.
pub const RENDER_STAGES: [&str; 9] =
    ["project", "depth sort", "gather", "scan", "emit", "tile sort", "ranges", "blend", "pack"];

impl std::fmt::Debug for GpuRenderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuRenderer").field("gpu", &self.gpu).finish()
    }
}

/// One render's outcome before the entry list is known to have been big enough.
enum Attempt {
    Done(Readout, RenderStats),
    NeedsRoom(u32),
}

/// A rendered image as it came back: in f32, or converted to 8 bits on the device.
enum Readout {
    Float(Image),
    Byte(Image8),
}

impl Readout {
    fn float(self) -> Image {
        match self {
            Readout::Float(image) => image,
            Readout::Byte(_) => unreachable!("an f32 image was asked for"),
        }
    }

    fn byte(self) -> Image8 {
        match self {
            Readout::Float(image) => image.to_image8(),
            Readout::Byte(image) => image,
        }
    }
}

impl GpuRenderer {
    /// # Panics
    /// Never for a working device: the 1 KiB threshold table is far below any binding limit.
    pub fn new(gpu: Gpu) -> Self {
        Self::with_kernels_edited(gpu, str::to_owned)
    }

    /// [`GpuRenderer::new`] with each splat kernel's source through `edit` first (tests give
    /// them a hardware GPU's rounding).
    fn with_kernels_edited(gpu: Gpu, edit: impl Fn(&str) -> String) -> Self {
        let max_groups = gpu.limits().max_compute_workgroups_per_dimension;
        let thresholds = u8_thresholds();
        let thresholds = gpu
            .upload("8-bit thresholds", bytemuck::cast_slice(&thresholds))
            .expect("1 KiB fits every storage binding");
        let kernel =
            |label: &str, source: &str, entry: &str| gpu.pipeline(label, &edit(source), entry);
        Self {
            pack: kernel("splat pack", PACK, "pack"),
            thresholds,
            project: kernel("splat project", PROJECT, "project"),
            gather: kernel("splat gather", GATHER, "gather"),
            emit: kernel("splat emit", EMIT, "emit"),
            ranges: kernel("splat ranges", RANGES, "ranges_of_tiles"),
            blend: kernel("splat blend", BLEND, "blend"),
            scan: PrefixSum::new(&gpu),
            sort: RadixSort::new(&gpu),
            capacity: 1 << 16,
            pool: Pool::default(),
            stamps: None,
            ticks: Vec::new(),
            frame_stamps: gpu.frame_stamps(),
            device_seconds: DeviceSeconds::default(),
            depth_scratch: None,
            entry_scratch: None,
            max_groups,
            gpu,
        }
    }

    /// Lowers the workgroups per dispatch dimension, so tests reach the two-dimensional
    /// dispatch with few Gaussians.
    #[cfg(test)]
    pub(crate) fn with_max_groups(mut self, max: u32) -> Self {
        self.max_groups = max.max(1);
        self
    }

    /// Renders, growing the entry list until it holds the frame's entries; in 8 bits a
    /// channel with `byte`.
    fn render_frame(
        &mut self,
        input: &SplatInput,
        camera: &Camera,
        options: &RenderOptions,
        byte: bool,
    ) -> Result<(Readout, RenderStats), GpuError> {
        loop {
            match self.attempt(input, camera, options, byte)? {
                Attempt::Done(image, stats) => return Ok((image, stats)),
                Attempt::NeedsRoom(total) => {
                    let (total, most) = (u64::from(total), self.most_entries());
                    if total > most {
                        return Err(GpuError::over_limit(
                            "the frame's (tile, Gaussian) entries",
                            total * 4,
                            self.gpu.binding_limit(),
                            RENDER_LESS,
                        ));
                    }
                    self.capacity = (total + total / 4).min(most) as u32;
                }
            }
        }
    }

    /// The most (tile, Gaussian) entries one binding holds (4 bytes each, keys and values apart).
    fn most_entries(&self) -> u64 {
        (self.gpu.binding_limit() / 4).min(u64::from(u32::MAX))
    }

    fn attempt(
        &mut self,
        input: &SplatInput,
        camera: &Camera,
        options: &RenderOptions,
        byte: bool,
    ) -> Result<Attempt, GpuError> {
        self.gpu.require_storage_buffers("the GPU renderer", STORAGE_BUFFERS)?;
        let n = input.len().min(u32::MAX as usize / 16) as u32;
        let (width, height) = (camera.width, camera.height);
        let (tiles_x, tiles_y) = (width.div_ceil(TILE_SIZE), height.div_ceil(TILE_SIZE));
        let tiles = tiles_x * tiles_y;
        let pixels = u64::from(width) * u64::from(height);
        if n == 0 || tiles == 0 {
            let image = Readout::Float(background(camera, options));
            return Ok(Attempt::Done(image, RenderStats::default()));
        }
        let capacity = (u64::from(self.capacity.max(1)).min(self.most_entries()) as u32).max(1);
        let gpu = &self.gpu;
        if self.depth_scratch.as_ref().is_none_or(|s| s.capacity() < n) {
            self.depth_scratch = Some(self.sort.scratch(gpu, n)?);
        }
        if self.entry_scratch.as_ref().is_none_or(|s| s.capacity() != capacity) {
            self.entry_scratch = Some(self.sort.scratch(gpu, capacity)?);
        }
        let (depth_scratch, entry_scratch) = match (&self.depth_scratch, &self.entry_scratch) {
            (Some(d), Some(e)) => (d, e),
            _ => unreachable!("both scratch buffers were made above"),
        };
        let pool = &mut self.pool;
        let stamps = self.stamps.as_ref();
        let mark = |encoder: &mut wgpu::CommandEncoder, k: u32| {
            if let Some(s) = stamps {
                s.write(encoder, k);
            }
        };

        // Inputs, as the kernels read them: the slices' own bytes (Vec3 is three f32, Mat3 nine
        // by columns, a covariance six), copied only when their keys say they changed.
        let nu = n as usize;
        let coeffs = input.sh_degree.saturating_add(1).saturating_pow(2);
        let sh_len = nu * coeffs as usize * 3;
        let (appearance, geometry) = (input.keys.appearance, input.keys.geometry);
        let rotations: &[u8] = match input.view_rotations {
            Some(r) => bytemuck::cast_slice(&r[..nu]),
            None => &[0; 4],
        };
        // The inputs are read by projection only, one Gaussian a thread, so they may be larger
        // than one binding: projection then runs chunk by chunk over windows of them.
        let rotations_stride = if input.view_rotations.is_some() { 36 } else { 0 };
        let strides = InputStrides { sh: u64::from(coeffs) * 12, rotations: rotations_stride };
        let chunk = projection_chunk(
            n,
            strides.widest(),
            gpu.binding_limit(),
            gpu.storage_offset_alignment(),
        )
        .ok_or_else(|| {
            GpuError::over_limit(
                "one Gaussian's inputs",
                strides.widest(),
                gpu.binding_limit(),
                RENDER_LESS,
            )
        })?;
        pool.uploaded = 0;
        let positions = bytemuck::cast_slice(&input.positions[..nu]);
        let positions = pool.upload(gpu, "positions", positions, geometry)?;
        let covariances = bytemuck::cast_slice(&input.covariances[..nu]);
        let covariances = pool.upload(gpu, "covariances", covariances, geometry)?;
        let rotations = pool.upload(gpu, "view rotations", rotations, geometry)?;
        let opacities = bytemuck::cast_slice(&input.opacities[..nu]);
        let opacities = pool.upload(gpu, "opacities", opacities, appearance)?;
        let sh = bytemuck::cast_slice(&input.sh[..sh_len]);
        let sh = pool.upload(gpu, "spherical harmonics", sh, appearance)?;

        // Per-Gaussian outputs.
        // The splats are the widest of them and made first, so they are what a binding refuses.
        let n64 = u64::from(n);
        let splats = all_ok(
            ["splats (position)", "splats (conic)", "splats (colour)"]
                .map(|what| pool.storage(gpu, what, n64 * OUTPUT_BYTES)),
        )
        .map_err(|e| e.with_fix(too_many_gaussians))?;
        let rects = pool.storage(gpu, "tile rectangles", n64 * 16)?;
        let tile_counts = pool.storage(gpu, "tile counts", n64 * 4)?;
        let depth_keys = pool.storage(gpu, "depth keys", n64 * 4)?;
        let order = pool.storage(gpu, "depth order", n64 * 4)?;
        let counts_sorted = pool.storage(gpu, "tile counts in depth order", n64 * 4)?;
        let offsets = pool.storage(gpu, "entry offsets", n64 * 4)?;
        let counters = pool.storage(gpu, "counters", 12)?;
        let total = pool.storage(gpu, "entry count", 4)?;
        let gaussian_count = pool.upload(gpu, "Gaussian count", bytemuck::bytes_of(&n), None)?;

        // Tile entries and ranges; the image.
        let entry_tiles = pool.storage(gpu, "entry tiles", u64::from(capacity) * 4)?;
        let entry_splats = pool.storage(gpu, "entry splats", u64::from(capacity) * 4)?;
        let ranges = pool.storage(gpu, "tile ranges", u64::from(tiles) * 8)?;
        let image = pool.storage(gpu, "image", pixels * 16)?;
        let packed = if byte { Some(pool.storage(gpu, "8-bit image", pixels * 4)?) } else { None };

        let view = ViewProjection::new(camera);
        let sh_degree = input.sh_degree.min(options.max_sh_degree.unwrap_or(u32::MAX)).min(3);
        let (gx, gy) = grid_2d(n, GROUP, self.max_groups);
        let row_threads = gx * GROUP;
        let cols = view.rotation.to_cols_array_2d();
        let pad = |v: [f32; 3]| [v[0], v[1], v[2], 0.0];
        let project_params = ProjectParams {
            rot: [pad(cols[0]), pad(cols[1]), pad(cols[2])],
            translation: pad(view.translation.to_array()),
            position: pad(view.position.to_array()),
            intrinsics: [view.fx, view.fy, view.cx, view.cy],
            limits: [view.lim_x_neg, view.lim_x_pos, view.lim_y_neg, view.lim_y_pos],
            near_plane: options.near_plane,
            count: n,
            sh_degree,
            sh_coeffs: coeffs,
            tiles_x,
            tiles_y,
            has_rotations: u32::from(input.view_rotations.is_some()),
            row_threads,
            first: 0,
            antialiased: u32::from(options.filter.antialiased),
            dilation: options.filter.dilation,
            _pad: 0,
        };
        let gather_params = GatherParams { count: n, row_threads, _pad: [0; 2] };
        let gather_params = gpu.uniform("gather params", bytemuck::bytes_of(&gather_params));
        let emit_params = EmitParams { count: n, row_threads, tiles_x, capacity };
        let emit_params = gpu.uniform("emit params", bytemuck::bytes_of(&emit_params));
        let (ex, ey) = grid_2d(capacity, GROUP, self.max_groups);
        let ranges_params = RangesParams { row_threads: ex * GROUP, capacity, _pad: [0; 2] };
        let ranges_params = gpu.uniform("ranges params", bytemuck::bytes_of(&ranges_params));
        let bg = options.background.to_array();
        let blend_params = BlendParams { width, height, tiles_x, _pad: 0, background: pad(bg) };
        let blend_params = gpu.uniform("blend params", bytemuck::bytes_of(&blend_params));

        let mut encoder = gpu.encoder();
        mark(&mut encoder, 0);
        // The frame's own timestamps, unless its stages are being timed.
        let frame_stamps = self.frame_stamps.as_ref().filter(|_| stamps.is_none());
        if let Some(set) = frame_stamps {
            set.start(&mut encoder);
        }
        encoder.clear_buffer(&counters, 0, None);
        encoder.clear_buffer(&ranges, 0, None);
        for first in (0..n).step_by(chunk as usize) {
            let count = chunk.min(n - first);
            let (cx, cy) = grid_2d(count, GROUP, self.max_groups);
            let params = ProjectParams { first, count, row_threads: cx * GROUP, ..project_params };
            let params = gpu.uniform("project params", bytemuck::bytes_of(&params));
            let window = |buffer, stride| input_window(buffer, stride, first, count);
            let bind = gpu.bind_windows(
                &self.project,
                &[
                    params.as_entire_buffer_binding(),
                    window(&positions, 12),
                    window(&covariances, 24),
                    window(&opacities, 4),
                    window(&sh, strides.sh),
                    window(&rotations, strides.rotations),
                    splats[0].as_entire_buffer_binding(),
                    splats[1].as_entire_buffer_binding(),
                    splats[2].as_entire_buffer_binding(),
                    rects.as_entire_buffer_binding(),
                    tile_counts.as_entire_buffer_binding(),
                    depth_keys.as_entire_buffer_binding(),
                    order.as_entire_buffer_binding(),
                    counters.as_entire_buffer_binding(),
                ],
            );
            dispatch(&mut encoder, &self.project, &bind, (cx, cy, 1));
        }
        mark(&mut encoder, 1);
        self.sort.encode(
            gpu,
            &mut encoder,
            &depth_keys,
            &order,
            &gaussian_count,
            32,
            depth_scratch,
        )?;
        mark(&mut encoder, 2);
        let bind = gpu.bind(&self.gather, &[&gather_params, &order, &tile_counts, &counts_sorted]);
        dispatch(&mut encoder, &self.gather, &bind, (gx, gy, 1));
        mark(&mut encoder, 3);
        self.scan.encode(gpu, &mut encoder, &counts_sorted, &offsets, &total, n)?;
        mark(&mut encoder, 4);
        let bind = gpu.bind(
            &self.emit,
            &[&emit_params, &order, &offsets, &rects, &tile_counts, &entry_tiles, &entry_splats],
        );
        dispatch(&mut encoder, &self.emit, &bind, (gx, gy, 1));
        mark(&mut encoder, 5);
        let tile_bits = 32 - (tiles - 1).leading_zeros();
        self.sort.encode(
            gpu,
            &mut encoder,
            &entry_tiles,
            &entry_splats,
            &total,
            tile_bits.max(1),
            entry_scratch,
        )?;
        mark(&mut encoder, 6);
        let bind = gpu.bind(&self.ranges, &[&ranges_params, &total, &entry_tiles, &ranges]);
        dispatch(&mut encoder, &self.ranges, &bind, (ex, ey, 1));
        mark(&mut encoder, 7);
        let [a, b, c] = &splats;
        let bind = gpu.bind(&self.blend, &[&blend_params, a, b, c, &entry_splats, &ranges, &image]);
        dispatch(&mut encoder, &self.blend, &bind, (tiles_x, tiles_y, 1));
        mark(&mut encoder, 8);
        let pixel_count = pixels as u32;
        let image_part = match &packed {
            Some(packed) => {
                let (px, py) = grid_2d(pixel_count, GROUP, self.max_groups);
                let params =
                    PackParams { pixels: pixel_count, row_threads: px * GROUP, _pad: [0; 2] };
                let params = gpu.uniform("pack params", bytemuck::bytes_of(&params));
                let bind = gpu.bind(&self.pack, &[&params, &self.thresholds, &image, packed]);
                dispatch(&mut encoder, &self.pack, &bind, (px, py, 1));
                (packed, pixels * 4)
            }
            None => (&image, pixels * 16),
        };
        mark(&mut encoder, 9);
        // One round trip: the work, the entry total, the counters and the image (and the
        // timestamps of a profiled frame).
        let mut parts = vec![(&total, 4), (&counters, 12), image_part];
        if let Some(s) = stamps {
            s.resolve(&mut encoder);
            parts.push(s.part());
        }
        if let Some(set) = frame_stamps {
            set.work_done(&mut encoder);
        }
        let stamped = frame_stamps.map(FrameStamps::after_copies);
        let mut read = gpu.submit_with_readback_stamped(encoder, &parts, stamped).wait(gpu)?;
        if let Some(set) = frame_stamps
            && let Some(ticks) = read.pop()
        {
            set.add_times(&ticks, &mut self.device_seconds);
        }
        if stamps.is_some() {
            self.ticks = read.pop().map(|b| Stamps::ticks(&b)).unwrap_or_default();
        }
        let [total, count, rgba]: [Vec<u8>; 3] =
            read.try_into().map_err(|_| GpuError::Validation("a readback lost a part".into()))?;
        let count: Vec<u32> = bytemuck::pod_collect_to_vec(&count);
        let needed = entry_total(bytemuck::pod_read_unaligned(&total), count[0], count[2])
            .map_err(|bound| {
                GpuError::over_limit(
                    format!("the frame's (tile, Gaussian) entries (up to {bound}, past a u32)"),
                    bound * 4,
                    self.gpu.binding_limit(),
                    RENDER_LESS,
                )
            })?;
        if needed > capacity {
            return Ok(Attempt::NeedsRoom(needed));
        }
        let image = match packed {
            Some(_) => Readout::Byte(Image8 { width, height, rgba }),
            None => {
                Readout::Float(Image { width, height, rgba: bytemuck::pod_collect_to_vec(&rgba) })
            }
        };
        let stats = RenderStats {
            gaussians: input.len(),
            visible: count[0] as usize,
            non_finite: count[1] as usize,
            tile_gaussian_pairs: needed as usize,
        };
        if frame_stamps.is_some() {
            self.device_seconds.frames += 1;
        }
        Ok(Attempt::Done(image, stats))
    }
}

/// The frame's number of (tile, Gaussian) entries from the scan's u32 total (`wrapped`), the
/// visible splats and the projection's coarse count (the tile counts of 256 or more, in 256s):
/// the total when the bound 256 · coarse + 255 · visible shows it cannot have wrapped, else
/// that bound (over 2³², far more than a binding holds).
fn entry_total(wrapped: u32, visible: u32, coarse: u32) -> Result<u32, u64> {
    let bound = 256 * u64::from(coarse) + 255 * u64::from(visible);
    if bound <= u64::from(u32::MAX) {
        // The bound holds for the true total, so the scan's can be no larger: a check on both.
        debug_assert!(u64::from(wrapped) <= bound, "{wrapped} entries over their bound {bound}");
        Ok(wrapped)
    } else {
        Err(bound)
    }
}

/// Bytes a Gaussian takes in each input buffer that differs between scenes; positions (12),
/// covariances (24) and opacities (4) are fixed.
#[derive(Debug, Clone, Copy)]
struct InputStrides {
    /// (degree + 1)² RGB coefficients of f32.
    sh: u64,
    /// A 3×3 f32 view rotation (36) when the input has them, else 0 (the kernel reads none).
    rotations: u64,
}

impl InputStrides {
    fn widest(self) -> u64 {
        [12, 24, 4, self.sh, self.rotations].into_iter().max().unwrap_or(4)
    }
}

/// Gaussians projected per dispatch so that no input window exceeds `limit` bytes: all `n`
/// when every input fits one binding, else the most that fit, a multiple of `alignment / 4`
/// Gaussians, so that every window starts on an aligned offset (every stride is a multiple of
/// 4 bytes). `None` when not even one such group fits.
fn projection_chunk(n: u32, widest: u64, limit: u64, alignment: u64) -> Option<u32> {
    if u64::from(n) * widest <= limit {
        return Some(n);
    }
    let unit = (alignment / 4).max(1);
    let fit = limit / widest.max(1) / unit * unit;
    (fit > 0).then(|| fit.min(u64::from(n)) as u32)
}

/// The window of an input buffer holding Gaussians `first .. first + count`, `stride` bytes
/// each (the whole buffer when `stride` is 0: an input the kernel does not read). Never the
/// whole buffer otherwise, even for a frame projected in one dispatch: a kept buffer may be
/// larger than one binding, from an earlier frame of more Gaussians.
fn input_window(
    buffer: &wgpu::Buffer,
    stride: u64,
    first: u32,
    count: u32,
) -> wgpu::BufferBinding<'_> {
    let size = wgpu::BufferSize::new(u64::from(count) * stride);
    if size.is_none() {
        return buffer.as_entire_buffer_binding();
    }
    wgpu::BufferBinding { buffer, offset: u64::from(first) * stride, size }
}

/// Buffers by purpose, reused while big enough, each with what it holds of an input.
#[derive(Default)]
struct Pool {
    buffers: HashMap<&'static str, Pooled>,
    /// Bytes the last frame copied to the device.
    uploaded: u64,
}

struct Pooled {
    buffer: wgpu::Buffer,
    /// The keyed input part this buffer holds, when it holds one.
    holds: Option<Held>,
}

/// An input part by its key, address and length ([`crate::render::InputKeys`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Held {
    key: u64,
    address: usize,
    bytes: usize,
}

impl Pool {
    /// A buffer of at least `bytes` for `what`, the last frame's when it is big enough; `large`
    /// buffers may exceed one binding ([`Gpu::large_storage`]).
    fn get(
        &mut self,
        gpu: &Gpu,
        what: &'static str,
        bytes: u64,
        large: bool,
    ) -> Result<&mut Pooled, GpuError> {
        let size = bytes.max(4).next_multiple_of(4);
        let fits = self.buffers.get(what).is_some_and(|p| p.buffer.size() >= size);
        if !fits {
            let buffer =
                if large { gpu.large_storage(what, size)? } else { gpu.storage(what, size)? };
            self.buffers.insert(what, Pooled { buffer, holds: None });
        }
        Ok(self.buffers.get_mut(what).expect("inserted above"))
    }

    /// A storage buffer of at least `bytes` for `what`, within one binding.
    fn storage(
        &mut self,
        gpu: &Gpu,
        what: &'static str,
        bytes: u64,
    ) -> Result<wgpu::Buffer, GpuError> {
        Ok(self.get(gpu, what, bytes, false)?.buffer.clone())
    }

    /// A buffer holding `data` at its start (written before the next submission), which may
    /// exceed one binding (then bound in windows). With a `key`, the copy is skipped when the
    /// buffer already holds that key's data at the same address and length.
    fn upload(
        &mut self,
        gpu: &Gpu,
        what: &'static str,
        data: &[u8],
        key: Option<u64>,
    ) -> Result<wgpu::Buffer, GpuError> {
        let held = key.map(|key| Held { key, address: data.as_ptr() as usize, bytes: data.len() });
        let pooled = self.get(gpu, what, data.len() as u64, true)?;
        if held.is_some() && pooled.holds == held {
            return Ok(pooled.buffer.clone());
        }
        let b = pooled.buffer.clone();
        pooled.holds = held;
        let whole = data.len() - data.len() % 4;
        gpu.queue.write_buffer(&b, 0, &data[..whole]);
        if whole < data.len() {
            let mut tail = [0u8; 4];
            tail[..data.len() - whole].copy_from_slice(&data[whole..]);
            gpu.queue.write_buffer(&b, whole as u64, &tail);
        }
        self.uploaded += data.len() as u64;
        Ok(b)
    }
}

fn dispatch(
    encoder: &mut wgpu::CommandEncoder,
    pipeline: &wgpu::ComputePipeline,
    bind: &wgpu::BindGroup,
    (x, y, z): (u32, u32, u32),
) {
    let mut pass = encoder.begin_compute_pass(&Default::default());
    pass.set_pipeline(pipeline);
    pass.set_bind_group(0, bind, &[]);
    pass.dispatch_workgroups(x, y, z);
}

/// The image of no Gaussians: the background, alpha 0.
fn background(camera: &Camera, options: &RenderOptions) -> Image {
    let mut image = Image::new(camera.width, camera.height);
    let [r, g, b] = options.background.to_array();
    for px in image.rgba.chunks_exact_mut(4) {
        px.copy_from_slice(&[r, g, b, 0.0]);
    }
    image
}

impl Renderer for GpuRenderer {
    fn info(&self) -> BackendInfo {
        self.gpu.info()
    }

    fn render(
        &mut self,
        input: &SplatInput,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<(Image, RenderStats), BackendError> {
        let (image, stats) = self.render_frame(input, camera, options, false)?;
        Ok((image.float(), stats))
    }

    fn render8(
        &mut self,
        input: &SplatInput,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<(Image8, RenderStats), BackendError> {
        let (image, stats) = self.render_frame(input, camera, options, true)?;
        Ok((image.byte(), stats))
    }

    fn last_upload_bytes(&self) -> Option<u64> {
        Some(self.pool.uploaded)
    }

    fn device_seconds(&self) -> Option<DeviceSeconds> {
        self.frame_stamps.as_ref().map(|_| self.device_seconds)
    }

    fn profile8(
        &mut self,
        input: &SplatInput,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<(Image8, RenderStats, Option<StageSeconds>), BackendError> {
        let count = RENDER_STAGES.len() as u32 + 1;
        self.stamps = self.gpu.stamps(count);
        self.ticks.clear();
        let rendered = self.render_frame(input, camera, options, true);
        let stamps = self.stamps.take();
        let (image, stats) = rendered?;
        // None also for a frame that never reached the device (nothing to draw).
        let times = stamps.filter(|_| self.ticks.len() == count as usize).map(|stamps| {
            RENDER_STAGES
                .iter()
                .enumerate()
                .map(|(k, &name)| (name, stamps.seconds(&self.ticks, k as u32, k as u32 + 1)))
                .collect()
        });
        Ok((image.byte(), stats, times))
    }
}

#[cfg(test)]
mod tests;
