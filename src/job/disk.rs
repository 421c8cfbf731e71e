//! Disk space: how many bytes a job will still write, and whether the output folder's file system
//! can hold them. The simulate stage checks before it simulates, so a job that cannot finish
//! fails at once, with the figures, instead of hours later on a full disk.
//!
//! The estimate is an upper bound: it counts the bytes as written before compression (segments
//! and checkpoints are zstd-compressed, frames are PNG), so a job the check lets through does not
//! run out of space on account of its own outputs.

use std::path::Path;

use super::error::JobError;

/// Bytes per recorded Gaussian per frame in a segment: the `physsplat.frame.v1` payload
/// (positions 3 × f32, covariances 6 × f32, rotations 4 × f32) plus the `foxglove.PointCloud`
/// point (x, y, z as f32 and RGBA as 4 × u8, a 16-byte stride).
pub const SEGMENT_BYTES_PER_GAUSSIAN: u64 = (3 + 6 + 4) * 4 + 16;
/// [`SEGMENT_BYTES_PER_GAUSSIAN`] with `output.segment_precision = "f16"`: positions and the
/// covariance scale in f32, the covariance factor (6) and rotation (4) in f16.
pub const SEGMENT_BYTES_PER_GAUSSIAN_F16: u64 = (3 + 1) * 4 + (6 + 4) * 2 + 16;
/// Bytes per frame in a segment besides the Gaussians: the payload header, three MCAP message
/// records, the stats JSON, the point cloud's header and the message index entries.
pub const SEGMENT_BYTES_PER_FRAME: u64 = 1024;
/// Bytes per simulated particle in a checkpoint (`physsplat.state.v2`): x, v (3 × f32 each),
/// C, F (9 × f32 each), yield stress, log Jp, volume, mass (f32 each), material and id (u32).
pub const STATE_BYTES_PER_PARTICLE: u64 = (3 + 3 + 9 + 9 + 4) * 4 + 2 * 4;
/// Bytes per recorded Gaussian a checkpoint adds with incremental kinematics: a covariance
/// (6 × f32) and a rotation (9 × f32).
pub const STATE_BYTES_PER_INCREMENTAL: u64 = (6 + 9) * 4;
/// Bytes of every MCAP file besides its messages and the resolved spec it carries: header,
/// schemas (the point cloud's protobuf descriptors among them), metadata, summary and footer.
pub const FILE_OVERHEAD: u64 = 16 * 1024;
/// Bytes per pixel of a frame, as uncompressed 8-bit RGBA (a PNG is smaller), plus its header.
pub const FRAME_BYTES_PER_PIXEL: u64 = 4;
const FRAME_OVERHEAD: u64 = 1024;
/// The video at two bytes per pixel-frame is far above what H.264 at any CRF writes for these
/// frames; it is a small part of a job's outputs beside the segments.
const VIDEO_BYTES_PER_PIXEL: u64 = 2;
const VIDEO_OVERHEAD: u64 = 64 * 1024;

/// What a job still has to write, as the estimate counts it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Work {
    /// The job's frames, and the first one the simulate stage has still to simulate (0 when it
    /// starts from the beginning, `frames` when it has nothing left).
    pub frames: u32,
    pub first_frame: u32,
    /// Gaussians recorded per frame (the moving slots), and particles simulated (Gaussians and
    /// filled particles: what a checkpoint holds).
    pub recorded: u64,
    pub particles: u64,
    /// Whether checkpoints carry incremental kinematics (`simulation.kinematics = "incremental"`).
    pub incremental: bool,
    /// Segment bytes per recorded Gaussian per frame ([`SEGMENT_BYTES_PER_GAUSSIAN`] or the
    /// f16 figure).
    pub segment_bytes_per_gaussian: u64,
    /// `simulation.checkpoint_every` (a segment per this many frames, then a checkpoint) and
    /// `simulation.keep_checkpoints` (0: all).
    pub checkpoint_every: u32,
    pub keep_checkpoints: u32,
    /// Bytes of the resolved spec every MCAP file carries as an attachment.
    pub spec_bytes: u64,
    /// Frames still to render, their size, and whether a video is still to encode.
    pub frames_to_render: u32,
    pub width: u32,
    pub height: u32,
    pub video: bool,
}

/// The estimate, by kind of file, in bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Estimate {
    pub segments: u64,
    pub checkpoints: u64,
    /// `sim/gaussians.mcap`.
    pub map: u64,
    pub frames: u64,
    pub video: u64,
}

impl Estimate {
    /// What the simulate stage writes into `sim/`.
    pub fn simulation(&self) -> u64 {
        self.segments + self.checkpoints + self.map
    }

    pub fn total(&self) -> u64 {
        self.simulation() + self.frames + self.video
    }
}

/// The bytes `work` will write. Pure: no file is looked at.
///
/// Segments: one per `checkpoint_every` frames from `first_frame`, each recorded Gaussian taking
/// [`SEGMENT_BYTES_PER_GAUSSIAN`] per frame. Checkpoints: one per segment, all of them kept when
/// `keep_checkpoints` is 0, else at most `keep_checkpoints + 1` at once (a new one is written
/// before the oldest is pruned).
pub fn estimate(work: &Work) -> Estimate {
    let frames_left = u64::from(work.frames.saturating_sub(work.first_frame));
    let every = work.checkpoint_every.max(1);
    let segments_left = if frames_left == 0 {
        0
    } else {
        u64::from((work.frames - 1) / every - work.first_frame / every + 1)
    };
    let file = FILE_OVERHEAD + work.spec_bytes;
    let segments = segments_left * file
        + frames_left * (work.recorded * work.segment_bytes_per_gaussian + SEGMENT_BYTES_PER_FRAME);
    let kept = match work.keep_checkpoints {
        0 => segments_left,
        keep => segments_left.min(u64::from(keep) + 1),
    };
    let incremental =
        if work.incremental { work.recorded * STATE_BYTES_PER_INCREMENTAL } else { 0 };
    let state = file + work.particles * STATE_BYTES_PER_PARTICLE + incremental;
    let map = if frames_left == 0 { 0 } else { file + 4 * work.recorded.max(work.particles) };
    let pixels = u64::from(work.width) * u64::from(work.height);
    let frames =
        u64::from(work.frames_to_render) * (pixels * FRAME_BYTES_PER_PIXEL + FRAME_OVERHEAD);
    let video = if work.video {
        u64::from(work.frames) * pixels * VIDEO_BYTES_PER_PIXEL + VIDEO_OVERHEAD
    } else {
        0
    };
    Estimate { segments, checkpoints: kept * state, map, frames, video }
}

/// Refuses `estimate` when the `free` bytes of `dir`'s file system cannot hold it. Pure: the
/// free space is measured by the caller ([`free_bytes`]).
pub fn check_space(estimate: &Estimate, free: u64, dir: &Path) -> Result<(), JobError> {
    if estimate.total() <= free {
        return Ok(());
    }
    Err(JobError::NoSpace { dir: dir.to_path_buf(), needed: *estimate, free })
}

/// The bytes an unprivileged user can still write on the file system holding `dir`.
pub fn free_bytes(dir: &Path) -> std::io::Result<u64> {
    use std::os::unix::ffi::OsStrExt;
    let path = std::ffi::CString::new(dir.as_os_str().as_bytes())
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
    let mut stat = std::mem::MaybeUninit::<libc::statvfs>::zeroed();
    // SAFETY: `path` is a NUL-terminated C string that outlives the call, and `stat` points to
    // writable memory the size of a `statvfs`, which the call fills in when it returns 0.
    let rc = unsafe { libc::statvfs(path.as_ptr(), stat.as_mut_ptr()) };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: statvfs returned 0, so it initialised the struct (and it was zeroed before).
    let stat = unsafe { stat.assume_init() };
    #[allow(clippy::unnecessary_cast)] // the field types differ between platforms
    Ok(stat.f_bavail as u64 * stat.f_frsize as u64)
}

/// Bytes as a person reads them: `1.5 GiB`, `320 KiB`, `12 B`.
pub fn human(bytes: u64) -> String {
    const UNITS: [&str; 5] = ["KiB", "MiB", "GiB", "TiB", "PiB"];
    if bytes < 1024 {
        return format!("{bytes} B");
    }
    let mut value = bytes as f64 / 1024.0;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    format!("{value:.1} {}", UNITS[unit])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn work() -> Work {
        Work {
            segment_bytes_per_gaussian: SEGMENT_BYTES_PER_GAUSSIAN,
            frames: 100,
            first_frame: 0,
            recorded: 1_000_000,
            particles: 1_500_000,
            incremental: false,
            checkpoint_every: 10,
            keep_checkpoints: 0,
            spec_bytes: 2000,
            frames_to_render: 100,
            width: 800,
            height: 600,
            video: true,
        }
    }

    #[test]
    fn the_estimate_counts_particles_frames_and_checkpoints() {
        let e = estimate(&work());
        let file = FILE_OVERHEAD + 2000;
        assert_eq!(e.segments, 10 * file + 100 * (1_000_000 * 68 + 1024));
        assert_eq!(e.checkpoints, 10 * (file + 1_500_000 * 120));
        assert_eq!(e.frames, 100 * (800 * 600 * 4 + 1024));
        // A million Gaussians over 100 frames: about 6.3 GiB of segments.
        assert_eq!(human(e.segments), "6.3 GiB");

        // Kept checkpoints are bounded; incremental kinematics makes each larger.
        let kept = estimate(&Work { keep_checkpoints: 2, ..work() });
        assert_eq!(kept.checkpoints, 3 * (file + 1_500_000 * 120));
        let inc = estimate(&Work { incremental: true, ..work() });
        assert_eq!(inc.checkpoints, 10 * (file + 1_500_000 * 120 + 1_000_000 * 60));
    }

    #[test]
    fn a_resumed_job_counts_only_what_is_left() {
        let full = estimate(&work());
        let half = estimate(&Work { first_frame: 50, frames_to_render: 50, ..work() });
        assert_eq!(half.segments * 2, full.segments);
        assert_eq!(half.checkpoints * 2, full.checkpoints);
        // Resuming mid-segment rewrites that segment from its resume frame on.
        let mid = estimate(&Work { first_frame: 55, ..work() });
        assert_eq!(mid.checkpoints, 5 * (FILE_OVERHEAD + 2000 + 1_500_000 * 120));
        let done =
            estimate(&Work { first_frame: 100, frames_to_render: 0, video: false, ..work() });
        assert_eq!(done.total(), 0);
    }

    #[test]
    fn too_little_space_is_refused_with_the_figures_and_the_fix() {
        let e = estimate(&work());
        let dir = Path::new("/data/out/drop");
        check_space(&e, e.total(), dir).unwrap();
        let err = check_space(&e, e.total() - 1, dir).unwrap_err();
        assert_eq!(crate::exit::ExitClass::exit(&err), crate::exit::Exit::Transient);
        let text = err.to_string();
        for part in [
            "/data/out/drop",
            &human(e.total()),
            &human(e.total() - 1),
            &human(e.segments),
            "physsplat clean",
            "--out",
        ] {
            assert!(text.contains(part), "`{part}` missing from: {text}");
        }
    }

    #[test]
    fn free_space_is_measured() {
        let tmp = tempfile::tempdir().unwrap();
        assert!(free_bytes(tmp.path()).unwrap() > 0);
        let missing = tmp.path().join("missing");
        assert!(free_bytes(&missing).is_err());
    }
}
