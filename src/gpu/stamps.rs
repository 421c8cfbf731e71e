//! GPU timestamps between the commands of an encoder, for profiling: where the device's time
//! goes, kernel by kernel, without the host's clock or a readback between them.

use super::context::Gpu;
use crate::backend::DeviceSeconds;

/// The most timestamps one query set holds (wgpu's `QUERY_SET_MAX_QUERIES`).
pub const MAX_STAMPS: u32 = 4096;

/// A set of `count` timestamps and the buffer they are resolved into.
pub struct Stamps {
    set: wgpu::QuerySet,
    resolved: wgpu::Buffer,
    count: u32,
    /// Nanoseconds a tick.
    period: f64,
}

impl Gpu {
    /// `count` timestamps (at most [`MAX_STAMPS`]), or `None` where the device cannot write
    /// them between commands.
    pub fn stamps(&self, count: u32) -> Option<Stamps> {
        if !self.has_timestamps() || count == 0 || count > MAX_STAMPS {
            return None;
        }
        let set = self.device.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("timestamps"),
            ty: wgpu::QueryType::Timestamp,
            count,
        });
        let resolved = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("resolved timestamps"),
            size: u64::from(count) * 8,
            usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let period = f64::from(self.queue.get_timestamp_period());
        Some(Stamps { set, resolved, count, period })
    }
}

impl Stamps {
    pub fn count(&self) -> u32 {
        self.count
    }

    /// Writes timestamp `index` once every command encoded before it has finished.
    pub fn write(&self, encoder: &mut wgpu::CommandEncoder, index: u32) {
        encoder.write_timestamp(&self.set, index);
    }

    /// Resolves every timestamp into the buffer [`Stamps::part`] reads back.
    pub fn resolve(&self, encoder: &mut wgpu::CommandEncoder) {
        encoder.resolve_query_set(&self.set, 0..self.count, &self.resolved, 0);
    }

    /// The resolved timestamps, as a part of a readback.
    pub fn part(&self) -> (&wgpu::Buffer, u64) {
        (&self.resolved, u64::from(self.count) * 8)
    }

    /// The ticks in the bytes read back (which need not be aligned for u64).
    pub fn ticks(bytes: &[u8]) -> Vec<u64> {
        bytemuck::pod_collect_to_vec(bytes)
    }

    /// Seconds from timestamp `from` to `to`.
    pub fn seconds(&self, ticks: &[u64], from: u32, to: u32) -> f64 {
        let (a, b) = (ticks[from as usize], ticks[to as usize]);
        b.saturating_sub(a) as f64 * self.period * 1e-9
    }
}

/// Three timestamps a frame: its start, its work done, and its results copied out (written by
/// [`Gpu::submit_with_readback_stamped`], which also reads the set back as the frame's last
/// part). What the stages log as the device's own account of their time.
pub struct FrameStamps(Stamps);

impl Gpu {
    /// A frame's three timestamps, or `None` where the device cannot write them.
    pub fn frame_stamps(&self) -> Option<FrameStamps> {
        self.stamps(3).map(FrameStamps)
    }
}

impl FrameStamps {
    /// Before the frame's first command.
    pub fn start(&self, encoder: &mut wgpu::CommandEncoder) {
        self.0.write(encoder, 0);
    }

    /// After its last command, before its results are copied out.
    pub fn work_done(&self, encoder: &mut wgpu::CommandEncoder) {
        self.0.write(encoder, 1);
    }

    /// What [`Gpu::submit_with_readback_stamped`] takes: the set and the timestamp it writes
    /// once the copies are done.
    pub fn after_copies(&self) -> (&Stamps, u32) {
        (&self.0, 2)
    }

    /// Adds the frame's computing and copying seconds, from its read-back timestamps, to
    /// `total` (its frame count is the caller's to keep).
    pub fn add_times(&self, bytes: &[u8], total: &mut DeviceSeconds) {
        let ticks = Stamps::ticks(bytes);
        if ticks.len() == 3 {
            total.compute += self.0.seconds(&ticks, 0, 1);
            total.copy_out += self.0.seconds(&ticks, 1, 2);
        }
    }
}
