//! An open device: the wgpu device and queue of the chosen adapter, with buffer creation that
//! checks the adapter's limits first and errors that come back as values instead of panics.

use std::sync::{Arc, Mutex};

use wgpu::util::DeviceExt;

use super::adapter::{AdapterReport, AdapterRequest, NoAdapter, choose};
use super::stamps::Stamps;
use crate::backend::{BackendError, BackendInfo};

/// Why the GPU could not do what was asked. Every case exits 76, which the scheduler retries
/// (on another worker, where one has a usable GPU).
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter qualified; with what to do about it where this machine shows why.
    #[error("{reason}{}", hint.as_ref().map(|h| format!(" ({h})")).unwrap_or_default())]
    NoAdapter { reason: NoAdapter, hint: Option<String> },
    #[error("the adapter {adapter} refused a device: {reason}")]
    Device { adapter: String, reason: String },
    #[error(
        "{what} needs {bytes} bytes in one buffer, over the adapter's limit of {limit} bytes ({fix})"
    )]
    OverLimit { what: String, bytes: u64, limit: u64, fix: String },
    #[error("the GPU ran out of memory: {0}")]
    OutOfMemory(String),
    #[error("the GPU device was lost: {0}")]
    Lost(String),
    #[error("the GPU rejected a command: {0}")]
    Validation(String),
    /// The adapter lacks a limit or feature the work needs.
    #[error("the adapter cannot run this: {0}")]
    Unsupported(String),
}

/// The buffers of `results`, or the first error among them: for arrays of buffers made alike.
pub fn all_ok<T, const N: usize>(results: [Result<T, GpuError>; N]) -> Result<[T; N], GpuError> {
    let values: Vec<T> = results.into_iter().collect::<Result<_, _>>()?;
    Ok(values.try_into().unwrap_or_else(|v: Vec<T>| panic!("{} of {N} values", v.len())))
}

/// What to do about a buffer over the limit when the caller knows no better.
const SMALLER_OR_CPU: &str = "render or simulate less, or use the CPU backend";

impl GpuError {
    /// A buffer of `bytes` over `limit`.
    pub fn over_limit(
        what: impl Into<String>,
        bytes: u64,
        limit: u64,
        fix: impl Into<String>,
    ) -> Self {
        GpuError::OverLimit { what: what.into(), bytes, limit, fix: fix.into() }
    }

    /// The same error with `fix` as its advice, when it is a buffer over the limit.
    pub fn with_fix(self, fix: impl FnOnce(&str, u64) -> String) -> Self {
        match self {
            GpuError::OverLimit { what, bytes, limit, .. } => {
                let fix = fix(&what, limit);
                GpuError::OverLimit { what, bytes, limit, fix }
            }
            other => other,
        }
    }
}

impl From<GpuError> for BackendError {
    fn from(e: GpuError) -> Self {
        BackendError { backend: "gpu", source: Box::new(e) }
    }
}

/// Every adapter wgpu sees on this machine (Vulkan, Metal, DX12; no GL).
pub fn survey() -> Vec<AdapterReport> {
    survey_adapters().1
}

fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = wgpu::Backends::PRIMARY;
    wgpu::Instance::new(desc)
}

/// What timestamps between the commands of an encoder take.
const TIMESTAMPS: wgpu::Features =
    wgpu::Features::TIMESTAMP_QUERY.union(wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS);

fn survey_adapters() -> (Vec<wgpu::Adapter>, Vec<AdapterReport>) {
    let adapters = pollster::block_on(instance().enumerate_adapters(wgpu::Backends::PRIMARY));
    let reports = adapters
        .iter()
        .enumerate()
        .map(|(index, a)| {
            let info = a.get_info();
            let limits = a.limits();
            AdapterReport {
                index,
                name: info.name.clone(),
                api: format!("{:?}", info.backend),
                kind: format!("{:?}", info.device_type),
                driver: format!("{} {}", info.driver, info.driver_info).trim().to_string(),
                software: info.device_type == wgpu::DeviceType::Cpu,
                max_binding: limits.max_storage_buffer_binding_size,
                max_buffer: limits.max_buffer_size,
                max_workgroups: limits.max_compute_workgroups_per_dimension,
                max_storage_buffers: limits.max_storage_buffers_per_shader_stage,
                timestamps: a.features().contains(TIMESTAMPS),
            }
        })
        .collect();
    (adapters, reports)
}

/// An open GPU device.
pub struct Gpu {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    pub report: AdapterReport,
    limits: wgpu::Limits,
    /// The most bytes one storage binding may hold (the adapter's, or less in tests).
    binding_limit: u64,
    /// The first error wgpu reported outside an error scope, returned by the next [`Gpu::check`].
    errors: Arc<Mutex<Option<GpuError>>>,
    /// Whether timestamps can be written between commands (for profiling).
    timestamps: bool,
}

impl std::fmt::Debug for Gpu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Gpu").field("adapter", &self.report.describe()).finish()
    }
}

impl Gpu {
    /// Opens the adapter `request` chooses, with every limit the adapter offers.
    pub fn open(request: &AdapterRequest) -> Result<Self, GpuError> {
        Self::open_with(request, |_| {})
    }

    /// [`Gpu::open`] with the limits `lower` sets on the device (tests ask for less than the
    /// adapter offers, which wgpu then enforces).
    pub(crate) fn open_with(
        request: &AdapterRequest,
        lower: impl FnOnce(&mut wgpu::Limits),
    ) -> Result<Self, GpuError> {
        let (adapters, reports) = survey_adapters();
        let chosen = choose(&reports, request).map_err(|reason| GpuError::NoAdapter {
            reason,
            hint: super::driver_hint::nvidia_without_vulkan(&reports),
        })?;
        let adapter = &adapters[chosen];
        let report = reports[chosen].clone();
        let mut limits = adapter.limits();
        lower(&mut limits);
        // Timestamps between commands, where the adapter has them: profiling needs nothing else.
        let timestamps = report.timestamps;
        let mut features = if timestamps { TIMESTAMPS } else { wgpu::Features::empty() };
        // The tests' model of a hardware GPU's rounding fuses multiply-adds in f64.
        if cfg!(test) {
            features |= adapter.features() & wgpu::Features::SHADER_F64;
        }
        let desc = wgpu::DeviceDescriptor {
            label: Some("physsplat"),
            required_features: features,
            required_limits: limits.clone(),
            ..Default::default()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&desc))
            .map_err(|e| GpuError::Device { adapter: report.describe(), reason: e.to_string() })?;
        let errors: Arc<Mutex<Option<GpuError>>> = Arc::default();
        let sink = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let e = match e {
                wgpu::Error::OutOfMemory { .. } => GpuError::OutOfMemory(e.to_string()),
                other => GpuError::Validation(other.to_string()),
            };
            sink.lock().unwrap_or_else(|p| p.into_inner()).get_or_insert(e);
        }));
        let lost = errors.clone();
        device.set_device_lost_callback(move |reason, message| {
            if reason != wgpu::DeviceLostReason::Destroyed {
                lost.lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .get_or_insert(GpuError::Lost(message));
            }
        });
        let binding_limit = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
        Ok(Self { device, queue, report, limits, binding_limit, errors, timestamps })
    }

    /// Opens the adapter the environment asks for ([`AdapterRequest::from_env`]).
    pub fn open_default() -> Result<Self, GpuError> {
        Self::open(&AdapterRequest::from_env())
    }

    /// Whether [`Gpu::stamps`] can give timestamps on this device.
    pub fn has_timestamps(&self) -> bool {
        self.timestamps
    }

    /// The backend record for manifests and checkpoints.
    pub fn info(&self) -> BackendInfo {
        BackendInfo { backend: "gpu", device: self.report.describe(), note: None }
    }

    pub fn limits(&self) -> &wgpu::Limits {
        &self.limits
    }

    /// The error wgpu reported since the last check, if any.
    pub fn check(&self) -> Result<(), GpuError> {
        match self.errors.lock().unwrap_or_else(|p| p.into_inner()).take() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// The most bytes one storage binding may hold.
    pub fn binding_limit(&self) -> u64 {
        self.binding_limit
    }

    /// Lowers the workgroups a dispatch dimension may hold, so tests reach two-dimensional
    /// dispatches with small inputs.
    #[cfg(test)]
    pub(crate) fn with_max_workgroups(mut self, count: u32) -> Self {
        let limit = &mut self.limits.max_compute_workgroups_per_dimension;
        *limit = (*limit).min(count);
        self
    }

    /// Lowers the bytes one buffer may hold, so tests read back through several staging
    /// buffers with small arrays.
    #[cfg(test)]
    pub(crate) fn with_max_buffer_size(mut self, bytes: u64) -> Self {
        self.limits.max_buffer_size = self.limits.max_buffer_size.min(bytes);
        self
    }

    /// Lowers the storage buffers a kernel may bind, to test what needs more.
    #[cfg(test)]
    pub(crate) fn with_storage_buffers_per_kernel(mut self, count: u32) -> Self {
        let limit = &mut self.limits.max_storage_buffers_per_shader_stage;
        *limit = (*limit).min(count);
        self
    }

    /// Offsets of bound windows into a buffer are multiples of this many bytes.
    pub fn storage_offset_alignment(&self) -> u64 {
        u64::from(self.limits.min_storage_buffer_offset_alignment)
    }

    /// Fails with [`GpuError::Unsupported`] when a kernel of `what` may not bind `count`
    /// storage buffers on this adapter.
    pub fn require_storage_buffers(&self, what: &str, count: u32) -> Result<(), GpuError> {
        let bindable = self.limits.max_storage_buffers_per_shader_stage;
        if bindable < count {
            return Err(GpuError::Unsupported(format!(
                "{what} binds {count} storage buffers in one kernel and this adapter allows \
                 {bindable}: use the CPU backend"
            )));
        }
        Ok(())
    }

    /// Fails with [`GpuError::OverLimit`] when `bytes` do not fit one storage binding.
    pub fn check_binding(&self, what: &str, bytes: u64) -> Result<(), GpuError> {
        if bytes > self.binding_limit {
            let limit = self.binding_limit;
            return Err(GpuError::over_limit(what, bytes, limit, SMALLER_OR_CPU));
        }
        Ok(())
    }

    /// A storage buffer of `bytes` that may be larger than one binding (up to the adapter's
    /// largest buffer): kernels see it through windows ([`Gpu::bind_windows`]) of at most
    /// [`Gpu::binding_limit`] bytes.
    pub fn large_storage(&self, what: &str, bytes: u64) -> Result<wgpu::Buffer, GpuError> {
        let size = bytes.max(4).next_multiple_of(4);
        let limit = self.limits.max_buffer_size;
        if size > limit {
            return Err(GpuError::over_limit(what, size, limit, SMALLER_OR_CPU));
        }
        Ok(self.create_storage(what, size))
    }

    /// A storage buffer of `bytes` (at least 4, as empty bindings are invalid), unfilled.
    pub fn storage(&self, what: &str, bytes: u64) -> Result<wgpu::Buffer, GpuError> {
        let size = bytes.max(4).next_multiple_of(4);
        self.check_binding(what, size)?;
        Ok(self.create_storage(what, size))
    }

    /// A buffer of three u32 workgroup counts that a kernel writes and an indirect dispatch
    /// reads.
    pub fn indirect_args(&self, what: &str) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(what),
            size: 12,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::INDIRECT,
            mapped_at_creation: false,
        })
    }

    fn create_storage(&self, what: &str, size: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(what),
            size,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// A storage buffer holding `data` (padded to 4 bytes at least).
    pub fn upload(&self, what: &str, data: &[u8]) -> Result<wgpu::Buffer, GpuError> {
        if data.len() < 4 || !data.len().is_multiple_of(4) {
            let mut padded = data.to_vec();
            padded.resize(data.len().max(4).next_multiple_of(4), 0);
            return self.upload(what, &padded);
        }
        self.check_binding(what, data.len() as u64)?;
        Ok(self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(what),
            contents: data,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
        }))
    }

    /// A uniform buffer holding `data`.
    pub fn uniform(&self, what: &str, data: &[u8]) -> wgpu::Buffer {
        self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(what),
            contents: data,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        })
    }

    /// A compute pipeline of `entry` in WGSL `source`, its bind group layout inferred.
    pub fn pipeline(&self, label: &str, source: &str, entry: &str) -> wgpu::ComputePipeline {
        self.pipeline_with(label, source, entry, &[])
    }

    /// [`Gpu::pipeline`] with values for the module's `override` constants (by name).
    pub fn pipeline_with(
        &self,
        label: &str,
        source: &str,
        entry: &str,
        constants: &[(&str, f64)],
    ) -> wgpu::ComputePipeline {
        #[cfg(test)]
        assert!(
            !source.starts_with("enable wgpu_f64;")
                || self.device.features().contains(wgpu::Features::SHADER_F64),
            "the tests' model of a hardware GPU's rounding needs f64 in shaders \
             (wgpu::Features::SHADER_F64), which {} lacks",
            self.report.describe()
        );
        let module = self.device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(label),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        self.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(label),
            layout: None,
            module: &module,
            entry_point: Some(entry),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants,
                ..Default::default()
            },
            cache: None,
        })
    }

    /// A bind group of `pipeline`'s group 0 with `buffers` at bindings 0, 1, 2, ...
    pub fn bind(
        &self,
        pipeline: &wgpu::ComputePipeline,
        buffers: &[&wgpu::Buffer],
    ) -> wgpu::BindGroup {
        let windows: Vec<wgpu::BufferBinding> =
            buffers.iter().map(|b| b.as_entire_buffer_binding()).collect();
        self.bind_windows(pipeline, &windows)
    }

    /// [`Gpu::bind`] with a window of each buffer: `offset` a multiple of
    /// [`Gpu::storage_offset_alignment`], `size` (`None`: to the end) within the binding limit.
    pub fn bind_windows(
        &self,
        pipeline: &wgpu::ComputePipeline,
        windows: &[wgpu::BufferBinding],
    ) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = windows
            .iter()
            .enumerate()
            .map(|(i, w)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: wgpu::BindingResource::Buffer(w.clone()),
            })
            .collect();
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        })
    }

    /// Submits `encoder` and waits for the device to finish it.
    pub fn submit(&self, encoder: wgpu::CommandEncoder) -> Result<(), GpuError> {
        self.queue.submit([encoder.finish()]);
        self.wait()?;
        self.check()
    }

    fn wait(&self) -> Result<(), GpuError> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| GpuError::Lost(e.to_string()))
    }

    /// Copies `bytes` from the start of `buffer` to the host (waits for the GPU).
    pub fn read(&self, buffer: &wgpu::Buffer, bytes: u64) -> Result<Vec<u8>, GpuError> {
        let mut parts = self.submit_and_read(self.encoder(), &[(buffer, bytes)])?;
        Ok(parts.remove(0))
    }

    /// Submits `encoder` with copies of the first bytes of each buffer of `parts` appended, into
    /// one staging buffer, and returns them once the device has finished: one round trip for
    /// the work and everything it read back.
    pub fn submit_and_read(
        &self,
        encoder: wgpu::CommandEncoder,
        parts: &[(&wgpu::Buffer, u64)],
    ) -> Result<Vec<Vec<u8>>, GpuError> {
        self.submit_with_readback(encoder, parts).wait(self)
    }

    /// [`Gpu::submit_and_read`] without waiting: the copies are made when the device reaches
    /// them, and [`Readback::wait`] waits for this submission only, so the host may queue more
    /// work (a next frame) before collecting these bytes.
    pub fn submit_with_readback(
        &self,
        encoder: wgpu::CommandEncoder,
        parts: &[(&wgpu::Buffer, u64)],
    ) -> Readback {
        self.submit_with_readback_stamped(encoder, parts, None)
    }

    /// [`Gpu::submit_with_readback`], and with `stamps` = (set, index) timestamp `index` of
    /// the set written once the parts are copied, and the whole set read back as one more
    /// part: the time the copies took on the device, against a timestamp written before them.
    pub fn submit_with_readback_stamped(
        &self,
        mut encoder: wgpu::CommandEncoder,
        parts: &[(&wgpu::Buffer, u64)],
        stamps: Option<(&Stamps, u32)>,
    ) -> Readback {
        let mut parts = parts.to_vec();
        if let Some((set, _)) = stamps {
            parts.push(set.part());
        }
        let copied = parts.len() - usize::from(stamps.is_some());
        // Copies start and end on 4-byte boundaries (wgpu's COPY_BUFFER_ALIGNMENT).
        let sizes: Vec<u64> = parts.iter().map(|&(_, b)| b.max(4).next_multiple_of(4)).collect();
        // The parts in staging buffers of at most the adapter's largest buffer each: a
        // checkpoint of many millions of particles is larger than one allocation may be.
        let groups = staging_groups(&sizes, self.limits.max_buffer_size);
        let staging: Vec<wgpu::Buffer> = groups
            .iter()
            .map(|group| {
                self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("readback"),
                    size: sizes[group.clone()].iter().sum::<u64>().max(4),
                    usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                })
            })
            .collect();
        for (group, target) in groups.iter().zip(&staging) {
            let mut offset = 0;
            for k in group.clone() {
                // The timestamps' own part comes last, once the others are copied.
                if k == copied
                    && let Some((set, index)) = stamps
                {
                    set.write(&mut encoder, index);
                    set.resolve(&mut encoder);
                }
                encoder.copy_buffer_to_buffer(parts[k].0, 0, target, offset, sizes[k]);
                offset += sizes[k];
            }
        }
        let submission = self.queue.submit([encoder.finish()]);
        let staged = staging
            .into_iter()
            .zip(groups)
            .map(|(buffer, group)| {
                let (tx, mapped) = std::sync::mpsc::channel();
                buffer.slice(..).map_async(wgpu::MapMode::Read, move |r| {
                    let _ = tx.send(r);
                });
                let parts = group.map(|k| (parts[k].1, sizes[k])).collect();
                Staged { buffer, mapped, parts }
            })
            .collect();
        Readback { staged, submission }
    }

    /// [`Gpu::read`] as u32 values.
    pub fn read_u32(&self, buffer: &wgpu::Buffer, count: usize) -> Result<Vec<u32>, GpuError> {
        let bytes = self.read(buffer, count as u64 * 4)?;
        Ok(bytemuck::pod_collect_to_vec(&bytes))
    }

    /// A new command encoder.
    pub fn encoder(&self) -> wgpu::CommandEncoder {
        self.device.create_command_encoder(&Default::default())
    }
}

/// Bytes on their way back from the device ([`Gpu::submit_with_readback`]).
pub struct Readback {
    staged: Vec<Staged>,
    /// `None` where the backend cannot wait for one submission: then the latest is waited for.
    submission: Option<wgpu::SubmissionIndex>,
}

/// One staging buffer of a [`Readback`] and the parts it holds.
struct Staged {
    buffer: wgpu::Buffer,
    mapped: std::sync::mpsc::Receiver<Result<(), wgpu::BufferAsyncError>>,
    /// Each part's bytes and its room in `buffer` (rounded up to 4 bytes).
    parts: Vec<(u64, u64)>,
}

/// Consecutive runs of parts of `sizes` bytes whose sums stay within `max` (a part larger
/// than `max` alone in its run): the parts each staging buffer holds.
fn staging_groups(sizes: &[u64], max: u64) -> Vec<std::ops::Range<usize>> {
    let mut groups = Vec::new();
    let (mut start, mut sum) = (0, 0u64);
    for (k, &size) in sizes.iter().enumerate() {
        if k > start && sum + size > max {
            groups.push(start..k);
            (start, sum) = (k, 0);
        }
        sum += size;
    }
    groups.push(start..sizes.len());
    groups
}

impl Readback {
    /// Waits for the submission and returns each part's bytes.
    pub fn wait(self, gpu: &Gpu) -> Result<Vec<Vec<u8>>, GpuError> {
        self.wait_with(gpu, |parts| parts.iter().map(|p| p.to_vec()).collect())
    }

    /// Waits for the submission and hands `read` each part's bytes where the device left
    /// them, so they are copied once, into their final place.
    pub fn wait_with<R>(self, gpu: &Gpu, read: impl FnOnce(&[&[u8]]) -> R) -> Result<R, GpuError> {
        gpu.device
            .poll(wgpu::PollType::Wait { submission_index: self.submission, timeout: None })
            .map_err(|e| GpuError::Lost(e.to_string()))?;
        gpu.check()?;
        let mut views = Vec::with_capacity(self.staged.len());
        for staged in &self.staged {
            match staged.mapped.recv() {
                Ok(Ok(())) => {}
                Ok(Err(e)) => {
                    return Err(GpuError::Validation(format!("reading a buffer back: {e}")));
                }
                Err(_) => return Err(GpuError::Lost("the readback never completed".into())),
            }
            let view = staged
                .buffer
                .slice(..)
                .get_mapped_range()
                .map_err(|e| GpuError::Validation(format!("mapping a buffer: {e}")))?;
            views.push(view);
        }
        let mut parts = Vec::new();
        for (staged, view) in self.staged.iter().zip(&views) {
            let mut offset = 0;
            for &(bytes, size) in &staged.parts {
                let start = offset as usize;
                parts.push(&view[start..start + bytes as usize]);
                offset += size;
            }
        }
        Ok(read(&parts))
    }
}

/// Workgroups for `items` threads of `size` a workgroup, as an (x, y) grid within the
/// per-dimension limit `max` (kernels rebuild the linear index as y·x_count + x). The grid
/// holds at most `max`² workgroups; past that `y` exceeds `max` and the dispatch is refused.
pub fn grid_2d(items: u32, size: u32, max: u32) -> (u32, u32) {
    let groups = items.div_ceil(size).max(1);
    if groups <= max {
        (groups, 1)
    } else {
        let y = groups.div_ceil(max);
        (groups.div_ceil(y), y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_covers_every_item_within_the_limit() {
        for (items, size, max) in
            [(0, 64, 10), (1, 64, 10), (640, 64, 10), (641, 64, 10), (1 << 19, 64, 100)]
        {
            let (x, y) = grid_2d(items, size, max);
            assert!(x <= max && y <= max, "{items}: {x}×{y}");
            assert!(u64::from(x) * u64::from(y) * u64::from(size) >= u64::from(items));
        }
    }

    #[test]
    fn staging_groups_keep_each_buffer_within_the_limit() {
        assert_eq!(staging_groups(&[8, 8, 8], 100), vec![0..3]);
        assert_eq!(staging_groups(&[8, 8, 8], 16), vec![0..2, 2..3]);
        assert_eq!(staging_groups(&[20, 8, 8], 16), vec![0..1, 1..3]);
        assert_eq!(staging_groups(&[8, 20, 8], 16), vec![0..1, 1..2, 2..3]);
        assert_eq!(staging_groups(&[4], 4), vec![0..1]);
    }

    /// Parts that together pass the largest buffer come back whole, each in its place, through
    /// one staging buffer for each part here.
    #[test]
    fn a_readback_larger_than_one_buffer_comes_back_whole() {
        let gpu = crate::gpu::test_gpu().with_max_buffer_size(4096);
        // 2999 bytes: a part that does not end on a 4-byte boundary.
        let arrays: Vec<Vec<u8>> = (0..5u32)
            .map(|k| (0..2999u32).map(|i| (i.wrapping_mul(7) ^ k.wrapping_mul(91)) as u8).collect())
            .collect();
        let buffers: Vec<wgpu::Buffer> =
            arrays.iter().map(|a| gpu.upload("readback test", a).unwrap()).collect();
        let parts: Vec<(&wgpu::Buffer, u64)> =
            buffers.iter().zip(&arrays).map(|(b, a)| (b, a.len() as u64)).collect();
        let readback = gpu.submit_with_readback(gpu.encoder(), &parts);
        assert_eq!(readback.staged.len(), 5, "one staging buffer for each 3000-byte part");
        assert_eq!(readback.wait(&gpu).unwrap(), arrays);
    }
}
