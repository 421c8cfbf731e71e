//! The simulate stage's file writers: frames go into segments that several threads write at
//! once, and checkpoints are written in frame order, each only once every segment up to its frame
//! is finished, so a resume never starts past a frame that is not on disk.
//!
//! One writer thread keeps the layout of one segment per checkpoint interval. With more, each
//! interval is cut into as many segments (runs of consecutive frames), one a thread in turn, so a
//! GPU that hands frames over faster than one thread encodes and compresses them is not held back.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::mpsc::{Receiver, Sender, SyncSender, channel, sync_channel};
use std::thread::{Scope, ScopedJoinHandle};
use std::time::Instant;

use super::error::JobError;
use crate::checkpoint::{
    self, FrameState, Owner, Precision, RunInfo, SegmentWriter, SolverCheckpoint,
};

/// What the files of a run need besides the frames.
pub struct WriterSetup<'a> {
    pub dir: &'a Path,
    pub run: &'a RunInfo,
    /// RGBA per recorded Gaussian, for each frame's point cloud.
    pub colours: &'a [[u8; 4]],
    /// Checkpoints to keep (0: all).
    pub keep: usize,
    pub owner: Owner<'a>,
    pub precision: Precision,
}

/// How many writer threads, and how many frames each segment holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriterPlan {
    pub threads: usize,
    /// Frames a segment holds at most (the interval's last segment may hold fewer).
    pub segment_frames: u32,
    /// Hand-overs (a segment's start, its frames, its end) that may wait for each thread.
    pub depth: usize,
}

/// Frames of this many bytes or more in flight at once are not worth another writer thread: the
/// queued frames' memory is bounded by it (a one-thread plan may exceed it, as it always has).
pub const QUEUED_BYTES: u64 = 2 << 30;

impl WriterPlan {
    /// The plan for checkpoints every `every` frames with up to `threads` threads, frames of
    /// `frame_bytes` each: as many threads as keep the queued frames under [`QUEUED_BYTES`].
    pub fn new(threads: usize, every: u32, frame_bytes: u64) -> Self {
        let every = every.max(1);
        (2..=threads.min(every as usize))
            .rev()
            .map(|threads| {
                let segment_frames = every.div_ceil(threads as u32);
                // Room for a whole segment, so the simulation hands it over and goes on to the
                // next thread's.
                Self { threads, segment_frames, depth: segment_frames as usize + 2 }
            })
            .find(|p| p.queued_frames() * frame_bytes.max(1) <= QUEUED_BYTES)
            .unwrap_or(Self { threads: 1, segment_frames: every, depth: 2 })
    }

    /// Frames that may exist at once between the simulation and the files: those waiting and
    /// the one each thread writes.
    pub fn queued_frames(&self) -> u64 {
        self.threads as u64 * (self.depth.min(self.segment_frames as usize) as u64 + 1)
    }
}

/// What the simulation hands a writer thread, in order.
enum Work {
    /// Start segment `index` (counted over the run) at frame `first`.
    Begin {
        index: usize,
        first: u32,
    },
    Frame {
        state: FrameState,
        stats: serde_json::Value,
    },
    /// Finish the segment, then hand it (and the checkpoint of its last frame, if it ends an
    /// interval) to the committer.
    End {
        checkpoint: Option<SolverCheckpoint>,
    },
}

/// Seconds the writer threads spent, summed over them (they overlap the simulation).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WriterTimes {
    /// Creating, writing and finishing segments.
    pub segments: f64,
    /// Writing and pruning checkpoints.
    pub checkpoints: f64,
}

/// A finished segment, for the committer.
struct Finished {
    index: usize,
    checkpoint: Option<SolverCheckpoint>,
}

/// The writer threads of one run of the simulate stage. The simulation hands it frames with
/// [`Writers::frame`] and ends segments with [`Writers::checkpoint`]; [`Writers::finish`] waits
/// for every file and returns the first error. A segment not ended, or `Writers` dropped
/// without `finish`, leaves no partial file.
pub struct Writers<'scope> {
    plan: WriterPlan,
    lanes: Vec<SyncSender<Work>>,
    threads: Vec<ScopedJoinHandle<'scope, Result<f64, JobError>>>,
    committer: Option<ScopedJoinHandle<'scope, Result<f64, JobError>>>,
    /// Segments begun so far, and the open one's first frame and frame count.
    begun: usize,
    open: Option<(u32, u32)>,
}

impl<'scope> Writers<'scope> {
    pub fn start<'env>(
        scope: &'scope Scope<'scope, 'env>,
        plan: WriterPlan,
        setup: &'env WriterSetup<'env>,
    ) -> Self {
        let (done_tx, done_rx) = channel::<Finished>();
        let mut lanes = Vec::with_capacity(plan.threads);
        let mut threads = Vec::with_capacity(plan.threads);
        for _ in 0..plan.threads {
            let (tx, rx) = sync_channel(plan.depth);
            let done = done_tx.clone();
            threads.push(scope.spawn(move || write_segments(rx, done, setup)));
            lanes.push(tx);
        }
        drop(done_tx);
        let committer = scope.spawn(move || commit_checkpoints(done_rx, setup));
        Self { plan, lanes, threads, committer: Some(committer), begun: 0, open: None }
    }

    /// Hands over the next frame (frames come in order); blocks while its thread is behind.
    pub fn frame(&mut self, state: FrameState, stats: serde_json::Value) -> Result<(), JobError> {
        match self.open {
            Some((_, n)) if n >= self.plan.segment_frames => self.end(None)?,
            _ => {}
        }
        if self.open.is_none() {
            self.send(Work::Begin { index: self.begun, first: state.frame })?;
            self.open = Some((state.frame, 0));
        }
        self.send(Work::Frame { state, stats })?;
        if let Some((_, n)) = &mut self.open {
            *n += 1;
        }
        Ok(())
    }

    /// Ends the open segment with the checkpoint of its last frame (the frame handed over last).
    pub fn checkpoint(&mut self, checkpoint: SolverCheckpoint) -> Result<(), JobError> {
        if self.open.is_none() {
            return Err(JobError::Writer);
        }
        self.end(Some(checkpoint))
    }

    /// Ends the open segment without a checkpoint (a run that keeps none).
    pub fn end_segment(&mut self) -> Result<(), JobError> {
        if self.open.is_none() {
            return Ok(());
        }
        self.end(None)
    }

    /// Waits for every thread and returns the seconds they spent, or the first error (a
    /// thread's own before the hang-up it caused). A segment still open is abandoned: its
    /// partial file is deleted, as after a failed simulation.
    pub fn finish(mut self) -> Result<WriterTimes, JobError> {
        let (times, mut errors) = self.join();
        errors.sort_by_key(|e| matches!(e, JobError::Writer));
        errors.into_iter().next().map_or(Ok(times), Err)
    }

    fn end(&mut self, checkpoint: Option<SolverCheckpoint>) -> Result<(), JobError> {
        self.send(Work::End { checkpoint })?;
        self.open = None;
        self.begun += 1;
        Ok(())
    }

    /// Sends to the thread of the open (or next) segment.
    fn send(&self, work: Work) -> Result<(), JobError> {
        self.lanes[self.begun % self.lanes.len()].send(work).map_err(|_| JobError::Writer)
    }

    /// Hangs up and waits for the threads: their seconds and their errors, the committer's
    /// first.
    fn join(&mut self) -> (WriterTimes, Vec<JobError>) {
        self.lanes.clear();
        let mut errors = Vec::new();
        let handles = std::mem::take(&mut self.threads);
        let results: Vec<_> = handles.into_iter().map(|t| t.join()).collect();
        let mut times = WriterTimes::default();
        if let Some(c) = self.committer.take() {
            times.checkpoints = seconds_of(c.join(), &mut errors);
        }
        times.segments = results.into_iter().map(|r| seconds_of(r, &mut errors)).sum();
        (times, errors)
    }
}

fn seconds_of(r: std::thread::Result<Result<f64, JobError>>, errors: &mut Vec<JobError>) -> f64 {
    match r {
        Ok(Ok(secs)) => secs,
        Ok(Err(e)) => {
            errors.push(e);
            0.0
        }
        Err(panic) => std::panic::resume_unwind(panic),
    }
}

impl Drop for Writers<'_> {
    fn drop(&mut self) {
        if !self.threads.is_empty() || self.committer.is_some() {
            if std::thread::panicking() {
                self.lanes.clear();
            } else {
                let _ = self.join();
            }
        }
    }
}

/// One writer thread: the segments `rx` brings, until the simulation hangs up; returns the
/// seconds it spent writing. A segment left unfinished then deletes its partial file.
fn write_segments(
    rx: Receiver<Work>,
    done: Sender<Finished>,
    setup: &WriterSetup,
) -> Result<f64, JobError> {
    let mut segment = None;
    let mut busy = 0.0;
    for work in rx {
        let start = Instant::now();
        match work {
            Work::Begin { index, first } => {
                let w = SegmentWriter::create(setup.dir, first, setup.run)?;
                segment = Some((index, w.with_precision(setup.precision)));
            }
            Work::Frame { state, stats } => {
                let (_, s) = segment.as_mut().ok_or(JobError::Writer)?;
                s.write_frame(&state, setup.colours, &stats)?;
            }
            Work::End { checkpoint } => {
                let (index, s) = segment.take().ok_or(JobError::Writer)?;
                s.finish()?;
                done.send(Finished { index, checkpoint }).map_err(|_| JobError::Writer)?;
            }
        }
        busy += start.elapsed().as_secs_f64();
    }
    Ok(busy)
}

/// The committer: writes each checkpoint once its segment and every earlier one are finished,
/// in order, and prunes old ones. Segments that finished after a segment that never did (its
/// thread failed) get no checkpoint.
fn commit_checkpoints(rx: Receiver<Finished>, setup: &WriterSetup) -> Result<f64, JobError> {
    let mut waiting = BTreeMap::new();
    let mut next = 0;
    let mut busy = 0.0;
    for f in rx {
        waiting.insert(f.index, f.checkpoint);
        while let Some(checkpoint) = waiting.remove(&next) {
            next += 1;
            if let Some(checkpoint) = checkpoint {
                let start = Instant::now();
                checkpoint::write_checkpoint(setup.dir, &checkpoint, setup.run)?;
                drop(checkpoint);
                checkpoint::prune_states(setup.dir, setup.keep, setup.owner)?;
                busy += start.elapsed().as_secs_f64();
            }
        }
    }
    Ok(busy)
}

#[cfg(test)]
mod tests {
    use glam::{Quat, Vec3};

    use super::*;
    use crate::checkpoint::FileKind;
    use crate::math::Covariance;
    use crate::physics::{Particles, SimState};

    const N: usize = 50;

    fn frame(frame: u32) -> FrameState {
        let t = frame as f32;
        FrameState {
            frame,
            time: f64::from(frame + 1) / 30.0,
            positions: (0..N).map(|i| Vec3::new(i as f32, t, 0.5 * t)).collect(),
            covariances: (0..N)
                .map(|i| Covariance([1.0 + t, 0.0, 0.1, i as f32, 0.0, 2.0]))
                .collect(),
            rotations: vec![Quat::from_rotation_z(0.1 * t); N],
        }
    }

    fn solver_checkpoint(frame: u32) -> SolverCheckpoint {
        let mut particles = Particles::default();
        particles.x.push(Vec3::splat(frame as f32));
        particles.v.push(Vec3::ZERO);
        particles.c.push(glam::Mat3::ZERO);
        particles.f.push(glam::Mat3::IDENTITY);
        particles.plastic.push(Default::default());
        particles.volume0.push(1.0);
        particles.mass.push(1.0);
        particles.material.push(0);
        particles.id.push(0);
        let state = SimState { particles, time: f64::from(frame + 1) / 30.0, substep: 7 };
        SolverCheckpoint { frame, state, incremental: None }
    }

    fn setup<'a>(dir: &'a Path, run: &'a RunInfo, colours: &'a [[u8; 4]]) -> WriterSetup<'a> {
        WriterSetup { dir, run, colours, keep: 0, owner: Owner::ANY, precision: Precision::F32 }
    }

    /// Writes `frames` frames with checkpoints every `every` as the simulate stage does.
    fn write_run(dir: &Path, plan: WriterPlan, frames: u32, every: u32) -> Result<(), JobError> {
        let (run, colours) = (RunInfo::default(), vec![[9, 8, 7, 255]; N]);
        let files = setup(dir, &run, &colours);
        std::thread::scope(|scope| {
            let mut writers = Writers::start(scope, plan, &files);
            let simulated = (|| {
                for f in 0..frames {
                    writers.frame(frame(f), serde_json::json!({ "frame": f }))?;
                    if f % every == every - 1 || f == frames - 1 {
                        writers.checkpoint(solver_checkpoint(f))?;
                    }
                }
                Ok(())
            })();
            writers.finish()?;
            simulated
        })
    }

    fn files(dir: &Path) -> (Vec<(u32, u32)>, Vec<u32>) {
        let listing = checkpoint::scan(dir, Owner::ANY).unwrap();
        assert!(listing.problems().next().is_none() && listing.partials.is_empty());
        let segments = listing.segments.iter().map(|e| match e.kind {
            FileKind::Segment { first, last } => (first, last),
            FileKind::State { .. } => unreachable!(),
        });
        let states = listing.states.iter().map(|e| match e.kind {
            FileKind::State { frame } => frame,
            FileKind::Segment { .. } => unreachable!(),
        });
        (segments.collect(), states.collect())
    }

    #[test]
    fn one_thread_writes_a_segment_an_interval_and_more_cut_each_interval() {
        assert_eq!(
            WriterPlan::new(1, 10, 1000),
            WriterPlan { threads: 1, segment_frames: 10, depth: 2 }
        );
        assert_eq!(
            WriterPlan::new(4, 10, 1000),
            WriterPlan { threads: 4, segment_frames: 3, depth: 5 }
        );
        // No more threads than frames in an interval.
        assert_eq!(WriterPlan::new(4, 2, 1000).threads, 2);
        assert_eq!(WriterPlan::new(4, 1, 1000).threads, 1);
        // Frames too big for the queue's bound: fewer threads, down to the one-thread plan.
        let big = QUEUED_BYTES / 10;
        let plan = WriterPlan::new(4, 10, big);
        assert!(plan.threads < 4 && plan.queued_frames() * big <= QUEUED_BYTES, "{plan:?}");
        assert_eq!(WriterPlan::new(4, 10, QUEUED_BYTES).threads, 1);
    }

    #[test]
    fn several_threads_write_the_same_frames_and_checkpoints_as_one() {
        let (one, three) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let (frames, every) = (23, 10);
        write_run(one.path(), WriterPlan::new(1, every, 1), frames, every).unwrap();
        let plan = WriterPlan::new(3, every, 1);
        assert_eq!(plan.segment_frames, 4);
        write_run(three.path(), plan, frames, every).unwrap();
        assert_eq!(files(one.path()), (vec![(0, 9), (10, 19), (20, 22)], vec![9, 19, 22]));
        assert_eq!(
            files(three.path()),
            (vec![(0, 3), (4, 7), (8, 9), (10, 13), (14, 17), (18, 19), (20, 22)], vec![9, 19, 22])
        );
        for f in 0..frames {
            let a = checkpoint::read_frame(one.path(), f, Owner::ANY).unwrap();
            let b = checkpoint::read_frame(three.path(), f, Owner::ANY).unwrap();
            assert_eq!(a, b, "frame {f}");
            assert_eq!(a, frame(f), "frame {f}");
        }
        for dir in [one.path(), three.path()] {
            let resume = checkpoint::latest_valid_checkpoint(dir, Owner::ANY).unwrap();
            let (_, c) = resume.checkpoint.unwrap();
            assert_eq!((c.frame, c.state.particles.x[0]), (22, Vec3::splat(22.0)));
        }
    }

    #[test]
    fn a_checkpoint_waits_for_every_earlier_segment() {
        let dir = tempfile::tempdir().unwrap();
        let (run, colours) = (RunInfo::default(), vec![[0; 4]; N]);
        let files = setup(dir.path(), &run, &colours);
        let (tx, rx) = channel();
        // Segment 1 (frames 4..=7, with the checkpoint of 7) finishes before segment 0.
        for index in 0..2u32 {
            let mut w = SegmentWriter::create(dir.path(), index * 4, &run).unwrap();
            for f in index * 4..index * 4 + 4 {
                w.write_frame(&frame(f), &colours, &serde_json::json!({})).unwrap();
            }
            w.finish().unwrap();
        }
        tx.send(Finished { index: 1, checkpoint: Some(solver_checkpoint(7)) }).unwrap();
        tx.send(Finished { index: 2, checkpoint: Some(solver_checkpoint(11)) }).unwrap();
        std::thread::scope(|scope| {
            let committer = scope.spawn(|| commit_checkpoints(rx, &files));
            std::thread::sleep(std::time::Duration::from_millis(50));
            assert_eq!(self::files(dir.path()).1, Vec::<u32>::new(), "nothing before segment 0");
            tx.send(Finished { index: 0, checkpoint: None }).unwrap();
            drop(tx);
            committer.join().unwrap().unwrap();
        });
        // Segment 2 was never written: its checkpoint came, yet its frames are not all on disk,
        // and the committer wrote it only because it came after 0 and 1. The resume passes it
        // over for the lack of frames 8..=11.
        assert_eq!(self::files(dir.path()).1, vec![7, 11]);
        let resume = checkpoint::latest_valid_checkpoint(dir.path(), Owner::ANY).unwrap();
        assert_eq!(resume.checkpoint.unwrap().1.frame, 7);
    }

    #[test]
    fn a_segment_that_never_finished_holds_back_every_later_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let (run, colours) = (RunInfo::default(), vec![[0; 4]; N]);
        let files = setup(dir.path(), &run, &colours);
        let (tx, rx) = channel();
        tx.send(Finished { index: 1, checkpoint: Some(solver_checkpoint(7)) }).unwrap();
        drop(tx);
        commit_checkpoints(rx, &files).unwrap();
        assert_eq!(self::files(dir.path()), (vec![], vec![]));
    }

    #[test]
    fn a_failed_write_is_the_error_reported_and_leaves_no_partial_file() {
        let dir = tempfile::tempdir().unwrap();
        // A file where the folder should be: the first segment cannot be created.
        let blocked = dir.path().join("sim");
        std::fs::write(&blocked, b"").unwrap();
        let err = write_run(&blocked, WriterPlan::new(3, 10, 1), 23, 10).unwrap_err();
        assert!(!matches!(err, JobError::Writer), "{err:?}");
        assert!(err.to_string().contains("sim"), "{err}");
    }

    #[test]
    fn an_abandoned_segment_leaves_no_partial_file() {
        let dir = tempfile::tempdir().unwrap();
        let (run, colours) = (RunInfo::default(), vec![[0; 4]; N]);
        let files = setup(dir.path(), &run, &colours);
        std::thread::scope(|scope| {
            let mut writers = Writers::start(scope, WriterPlan::new(2, 10, 1), &files);
            for f in 0..8 {
                writers.frame(frame(f), serde_json::json!({})).unwrap();
            }
            // The simulation failed at frame 8: no checkpoint, the run ends.
            writers.finish().unwrap();
        });
        // The first segment (0..=4) was complete and stays; the open one (5..=7) is gone.
        assert_eq!(files_of(dir.path()), vec!["seg-00000-00004.mcap".to_string()]);
    }

    fn files_of(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }
}
