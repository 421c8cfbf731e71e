//! `physsplat bench segment`: what writing a simulated job's frames to MCAP costs the host, per
//! frame and per Gaussian, in each segment precision. A GPU simulation hands frames over faster
//! than one writer thread may take them, so this is the figure that says whether the host keeps
//! up.

use std::time::Instant;

use glam::{Quat, Vec3};

use super::args::{BenchSegmentArgs, SegmentPrecisionArg};
use super::exit::{Exit, Failure, WithExit};
use crate::checkpoint::{FrameState, Precision, RunInfo, SegmentWriter, point_colour};
use crate::scene::procedural::{Builtin, generate};

pub fn bench_segment(args: &BenchSegmentArgs) -> Result<(), Failure> {
    if args.count == 0 || args.frames == 0 {
        return Err(Failure::spec(anyhow::anyhow!("--count and --frames must be positive")));
    }
    let scene = generate(Builtin::Ball, args.count, 0, 7);
    let n = scene.len();
    let rest = scene.covariances();
    let colours: Vec<[u8; 4]> = (0..n)
        .map(|i| {
            let dc = Vec3::from_slice(&scene.sh_of(i)[..3]);
            point_colour(dc, scene.opacity(i))
        })
        .collect();
    let dir = Scratch(args.dir.join(format!("physsplat-bench-segment-{}", std::process::id())));
    std::fs::create_dir_all(&dir.0).exit(Exit::Transient)?;
    println!(
        "bench segment: {n} Gaussians (a ball, swirling), {} frames a segment, zstd level 1, into {}",
        args.frames,
        args.dir.display()
    );
    println!(
        "{:>9} {:>10} {:>10} {:>10} {:>12} {:>10}",
        "precision", "s/frame", "min s", "MB/frame", "B/Gaussian", "frames/s"
    );
    let precisions = match args.precision {
        SegmentPrecisionArg::F32 => vec![Precision::F32],
        SegmentPrecisionArg::F16 => vec![Precision::F16],
        SegmentPrecisionArg::Both => vec![Precision::F32, Precision::F16],
    };
    for precision in precisions {
        let sub = dir.0.join(format!("{precision:?}"));
        std::fs::create_dir_all(&sub).exit(Exit::Transient)?;
        let mut writer = SegmentWriter::create(&sub, 0, &RunInfo::default())
            .exit(Exit::Transient)?
            .with_precision(precision);
        let mut times = Vec::new();
        for frame in 0..args.frames {
            // Every frame moves: a swirl about the vertical axis and a squash, so no two
            // frames' bytes repeat (a real simulation's do not).
            let t = frame as f32 * 0.05;
            let turn = Quat::from_rotation_y(t * (1.0 + 0.1 * t));
            let squash = glam::Mat3::from_diagonal(Vec3::new(1.0 + 0.1 * t, 1.0 - 0.05 * t, 1.0));
            let f = glam::Mat3::from_quat(turn) * squash;
            let state = FrameState {
                frame,
                time: f64::from(frame + 1) / 30.0,
                positions: scene.positions.iter().map(|&x| f * x + 0.01 * t * x * x.y).collect(),
                covariances: rest.iter().map(|a| a.transformed(&f)).collect(),
                rotations: vec![turn; n],
            };
            let start = Instant::now();
            writer.write_frame(&state, &colours, &serde_json::json!({})).exit(Exit::Transient)?;
            times.push(start.elapsed().as_secs_f64());
        }
        let start = Instant::now();
        let path = writer.finish().exit(Exit::Transient)?;
        let finish = start.elapsed().as_secs_f64();
        // The summary, indexes and fsync are the segment's: spread them over its frames.
        times.iter_mut().for_each(|t| *t += finish / f64::from(args.frames));
        times.sort_by(f64::total_cmp);
        let bytes = std::fs::metadata(&path).exit(Exit::Transient)?.len() as f64;
        let per_frame = bytes / f64::from(args.frames);
        let median = times[times.len() / 2];
        println!(
            "{:>9} {:>10.4} {:>10.4} {:>10.2} {:>12.1} {:>10.2}",
            format!("{precision:?}").to_lowercase(),
            median,
            times[0],
            per_frame / 1e6,
            per_frame / n as f64,
            1.0 / median
        );
    }
    Ok(())
}

/// A folder removed when the bench ends, however it ends.
struct Scratch(std::path::PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
