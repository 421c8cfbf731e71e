//! `physsplat bench segment`: what writing a simulated job's frames to MCAP costs the host, per
//! frame and per Gaussian, in each segment precision, on one writer thread and on the simulate
//! stage's several, and what reading them back costs the render stage's readers. A GPU
//! simulates and renders frames faster than one thread may write or read them, so these are
//! the figures that say whether the host keeps up.

use std::path::Path;
use std::time::Instant;

use glam::{Quat, Vec3};

use super::args::{BenchSegmentArgs, SegmentPrecisionArg};
use super::exit::{Exit, Failure, WithExit};
use crate::checkpoint::{self, FrameState, Owner, Precision, RunInfo, SegmentWriter, point_colour};
use crate::job::ahead::{file_threads, in_order};
use crate::job::writers::{WriterPlan, WriterSetup, Writers};
use crate::scene::procedural::{Builtin, generate};

pub fn bench_segment(args: &BenchSegmentArgs) -> Result<(), Failure> {
    if args.count == 0 || args.frames == 0 {
        return Err(Failure::spec(anyhow::anyhow!("--count and --frames must be positive")));
    }
    let scene = generate(Builtin::Ball, args.count, 0, 7);
    let n = scene.len();
    let colours: Vec<[u8; 4]> = (0..n)
        .map(|i| {
            let dc = Vec3::from_slice(&scene.sh_of(i)[..3]);
            point_colour(dc, scene.opacity(i))
        })
        .collect();
    // Made before any timing, so the figures are the writers' alone.
    let rest = scene.covariances();
    let frames: Vec<FrameState> = (0..args.frames)
        .map(|frame| {
            // Every frame moves: a swirl about the vertical axis and a squash, so no two
            // frames' bytes repeat (a real simulation's do not).
            let t = frame as f32 * 0.05;
            let turn = Quat::from_rotation_y(t * (1.0 + 0.1 * t));
            let squash = glam::Mat3::from_diagonal(Vec3::new(1.0 + 0.1 * t, 1.0 - 0.05 * t, 1.0));
            let f = glam::Mat3::from_quat(turn) * squash;
            FrameState {
                frame,
                time: f64::from(frame + 1) / 30.0,
                positions: scene.positions.iter().map(|&x| f * x + 0.01 * t * x * x.y).collect(),
                covariances: rest.iter().map(|a| a.transformed(&f)).collect(),
                rotations: vec![turn; n],
            }
        })
        .collect();
    drop(rest);
    let dir = Scratch(args.dir.join(format!("physsplat-bench-segment-{}", std::process::id())));
    std::fs::create_dir_all(&dir.0).exit(Exit::Transient)?;
    let threads = args.file_threads.map_or_else(file_threads, usize::from);
    // The plan the simulate stage makes for checkpoints every `frames` frames of this size.
    let plan = WriterPlan::new(threads, args.frames, n as u64 * FrameState::BYTES_PER_GAUSSIAN);
    println!(
        "bench segment: {n} Gaussians (a ball, swirling), {} frames, zstd level 1, into {}; \
         writer threads: {} (segments of up to {} frames), reader threads: {threads}",
        args.frames,
        args.dir.display(),
        plan.threads,
        plan.segment_frames
    );
    println!(
        "{:>9} {:>10} {:>10} {:>12} {:>10} {:>12} {:>10} {:>12}",
        "precision",
        "s/frame",
        "min s",
        "writer CPU s",
        "MB/frame",
        "B/Gaussian",
        "N writers",
        "N readers"
    );
    let precisions = match args.precision {
        SegmentPrecisionArg::F32 => vec![Precision::F32],
        SegmentPrecisionArg::F16 => vec![Precision::F16],
        SegmentPrecisionArg::Both => vec![Precision::F32, Precision::F16],
    };
    for precision in precisions {
        let name = format!("{precision:?}").to_lowercase();
        let one = dir.0.join(&name);
        let single = write_one(&one, &frames, &colours, precision)?;
        let bytes = std::fs::metadata(&single.path).exit(Exit::Transient)?.len() as f64;
        let per_frame = bytes / f64::from(args.frames);
        let pooled = dir.0.join(format!("{name}-pool"));
        let pool = write_pooled(&pooled, plan, &frames, &colours, precision)?;
        let read = read_back(&one, args.frames, n, threads)?;
        // Gone before the row is printed: a reader that hung up ends the process at the print.
        for d in [&one, &pooled] {
            let _ = std::fs::remove_dir_all(d);
        }
        println!(
            "{:>9} {:>10.4} {:>10.4} {:>12.4} {:>10.2} {:>12.1} {:>10.4} {:>12.4}",
            name,
            single.median,
            single.min,
            single.cpu,
            per_frame / 1e6,
            per_frame / n as f64,
            pool,
            read
        );
    }
    println!(
        "s/frame, min s: one writer thread a frame (median, least); writer CPU s: that thread's \
         own CPU time a frame, apart from zstd's workers; N writers: wall-clock seconds a frame \
         on the writer threads; N readers: wall-clock seconds a frame read back on the readers"
    );
    Ok(())
}

/// One writer thread's figures for a segment.
struct Single {
    path: std::path::PathBuf,
    median: f64,
    min: f64,
    /// Median CPU seconds of the writing thread itself a frame.
    cpu: f64,
}

fn write_one(
    dir: &Path,
    frames: &[FrameState],
    colours: &[[u8; 4]],
    precision: Precision,
) -> Result<Single, Failure> {
    std::fs::create_dir_all(dir).exit(Exit::Transient)?;
    let mut writer = SegmentWriter::create(dir, 0, &RunInfo::default())
        .exit(Exit::Transient)?
        .with_precision(precision);
    let (mut times, mut cpu_times) = (Vec::new(), Vec::new());
    for state in frames {
        let (start, cpu) = (Instant::now(), thread_cpu_seconds());
        writer.write_frame(state, colours, &serde_json::json!({})).exit(Exit::Transient)?;
        times.push(start.elapsed().as_secs_f64());
        cpu_times.push(thread_cpu_seconds() - cpu);
    }
    let start = Instant::now();
    let path = writer.finish().exit(Exit::Transient)?;
    // The summary, indexes and fsync are the segment's: spread them over its frames.
    let finish = start.elapsed().as_secs_f64() / frames.len() as f64;
    times.iter_mut().for_each(|t| *t += finish);
    times.sort_by(f64::total_cmp);
    cpu_times.sort_by(f64::total_cmp);
    Ok(Single {
        path,
        median: times[times.len() / 2],
        min: times[0],
        cpu: cpu_times[cpu_times.len() / 2],
    })
}

/// Wall-clock seconds a frame of handing `frames` to the simulate stage's writer threads and
/// waiting for the files.
fn write_pooled(
    dir: &Path,
    plan: WriterPlan,
    frames: &[FrameState],
    colours: &[[u8; 4]],
    precision: Precision,
) -> Result<f64, Failure> {
    std::fs::create_dir_all(dir).exit(Exit::Transient)?;
    let run = RunInfo::default();
    let files = WriterSetup { dir, run: &run, colours, keep: 0, owner: Owner::ANY, precision };
    let start = Instant::now();
    std::thread::scope(|scope| {
        let mut writers = Writers::start(scope, plan, &files);
        let handed = (|| {
            for state in frames {
                writers.frame(state.clone(), serde_json::json!({}))?;
            }
            writers.end_segment()
        })();
        writers.finish().and(handed)
    })
    .exit(Exit::Transient)?;
    Ok(start.elapsed().as_secs_f64() / frames.len() as f64)
}

/// Wall-clock seconds a frame of reading the segment in `dir` back as the render stage's
/// readers do, on `threads` threads: find the segment, open and check it, decompress and decode
/// a frame.
fn read_back(dir: &Path, frames: u32, n: usize, threads: usize) -> Result<f64, Failure> {
    let list: Vec<u32> = (0..frames).collect();
    let read = |frame: u32| checkpoint::read_frame(dir, frame, Owner::ANY);
    let start = Instant::now();
    std::thread::scope(|scope| -> Result<(), Failure> {
        let mut ahead = in_order(scope, &list, threads, 1, &read);
        for frame in 0..frames {
            let (state, _) = ahead
                .next()
                .ok_or_else(|| anyhow::anyhow!("a reader stopped"))
                .exit(Exit::Transient)?;
            let got = state.exit(Exit::Transient)?.positions.len();
            if got != n {
                let e = anyhow::anyhow!("frame {frame} read back with {got} Gaussians, not {n}");
                return Err(Failure::new(Exit::Transient, e));
            }
        }
        Ok(())
    })?;
    Ok(start.elapsed().as_secs_f64() / f64::from(frames))
}

/// CPU seconds the calling thread has used: what a writer thread itself spends on a frame, apart
/// from the compression zstd hands to its own workers, so the most frames a second one writer
/// takes however many cores compress.
fn thread_cpu_seconds() -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    if rc != 0 {
        return f64::NAN;
    }
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// A folder removed when the bench ends, however it ends.
struct Scratch(std::path::PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
