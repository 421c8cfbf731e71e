//! What `physsplat status` shows: each job's state and progress, read from its record, its lease,
//! its output folder (`sim/` segments and `frames/`) and the `openjd_progress` lines of the
//! running stage's log. Reading only; nothing here takes a lock.

use std::fs;
use std::path::Path;

use serde::Serialize;

use super::queue::{FarmError, Queue, log_progress};
use super::state::{JobRecord, JobState, Stage};
use super::time;

/// One job as `status` reports it.
#[derive(Debug, Clone, Serialize)]
pub struct JobStatus {
    pub id: String,
    pub name: String,
    pub state: JobState,
    pub stage: Option<Stage>,
    pub priority: i32,
    pub submitted: String,
    pub attempts: u32,
    pub runs: usize,
    pub last_error: Option<String>,
    pub cancel_requested: bool,
    /// The worker holding the lease of the running stage.
    pub worker: Option<String>,
    /// Until when a retry waits, when it does.
    pub retry_at: Option<String>,
    pub progress: Progress,
    pub spec: String,
    pub output: String,
}

/// How far a job got.
#[derive(Debug, Clone, Serialize)]
pub struct Progress {
    pub frames: u32,
    /// Frames in finished `sim/` segments (simulated jobs only).
    pub simulated: Option<u32>,
    pub rendered: u32,
    /// The running stage's own figure, from its `openjd_progress` lines.
    pub stage_percent: Option<f64>,
    /// The whole job, every stage weighted alike.
    pub percent: f64,
}

/// Frames covered by finished segments `seg-FIRST-LAST.mcap` (a final name is complete).
fn simulated_frames(sim: &Path) -> u32 {
    let Ok(entries) = fs::read_dir(sim) else { return 0 };
    entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let (_, last) = name.strip_prefix("seg-")?.strip_suffix(".mcap")?.split_once('-')?;
            last.parse::<u32>().ok().map(|l| l + 1)
        })
        .max()
        .unwrap_or(0)
}

/// The numbers below `frames` of the finished PNG frames `NNNNN.png` in `dir` (partial files
/// and other names left out), in no order.
pub fn frame_numbers(dir: &Path, frames: u32) -> impl Iterator<Item = u32> {
    fs::read_dir(dir).into_iter().flatten().flatten().filter_map(move |e| {
        let name = e.file_name();
        let k: u32 = name.to_str()?.strip_suffix(".png").filter(|s| s.len() == 5)?.parse().ok()?;
        (k < frames).then_some(k)
    })
}

/// PNG frames `NNNNN.png` of the job in `frames/`.
fn rendered_frames(dir: &Path, frames: u32) -> u32 {
    frame_numbers(dir, frames).count() as u32
}

fn progress(queue: &Queue, job: &JobRecord) -> Progress {
    let frames = job.frames;
    let done = job.state == JobState::Done;
    let simulated = job.stages.contains(&Stage::Simulate).then(|| {
        if done { frames } else { simulated_frames(&job.job_dir.join("sim")).min(frames) }
    });
    let rendered = if done { frames } else { rendered_frames(&job.job_dir.join("frames"), frames) };
    let stage_percent = job
        .open_run()
        .filter(|_| job.state == JobState::Running)
        .and_then(|r| log_progress(&queue.job_dir(&job.id).join(&r.log)));
    let fraction = |n: u32| if frames == 0 { 1.0 } else { f64::from(n) / f64::from(frames) };
    let parts: Vec<f64> = job
        .stages
        .iter()
        .map(|s| match s {
            _ if done => 1.0,
            Stage::Simulate => fraction(simulated.unwrap_or(0)),
            Stage::Render => fraction(rendered),
            Stage::Encode if job.stage == Some(Stage::Encode) => {
                stage_percent.map_or(0.0, |p| p / 100.0)
            }
            Stage::Encode => 0.0,
        })
        .collect();
    let percent = 100.0 * parts.iter().sum::<f64>() / parts.len().max(1) as f64;
    Progress {
        frames,
        simulated,
        rendered,
        stage_percent,
        percent: (percent * 10.0).round() / 10.0,
    }
}

/// The status of one job.
pub fn job_status(queue: &Queue, job: &JobRecord) -> JobStatus {
    let worker = match job.state {
        JobState::Running => queue.read_lease(&job.id).ok().flatten().map(|l| l.worker),
        _ => None,
    };
    let retry_at = (job.state == JobState::Queued && job.not_before_ms > time::now_ms())
        .then(|| time::format_utc(job.not_before_ms));
    JobStatus {
        id: job.id.clone(),
        name: job.name.clone(),
        state: job.state,
        stage: job.stage,
        priority: job.priority,
        submitted: time::format_utc(job.submitted_ms),
        attempts: job.attempts,
        runs: job.history.len(),
        last_error: job.last_error.clone(),
        cancel_requested: !job.state.is_final() && queue.cancel_requested(&job.id),
        worker,
        retry_at,
        progress: progress(queue, job),
        spec: job.spec.display().to_string(),
        output: job.job_dir.display().to_string(),
    }
}

/// A job folder whose `job.json` cannot be read (damaged, or written by another version): listed
/// so that the job does not silently vanish from `status`.
#[derive(Debug, Clone, Serialize)]
pub struct UnreadableJob {
    pub id: String,
    pub error: String,
}

/// The queue as `status` reports it.
#[derive(Debug, Clone, Serialize)]
pub struct QueueStatus {
    /// Every job with a readable record, oldest first.
    pub jobs: Vec<JobStatus>,
    /// Jobs whose record cannot be read, in ID order.
    pub unreadable: Vec<UnreadableJob>,
}

/// Every record of the queue, oldest first, and the jobs whose records cannot be read.
pub fn read_records(queue: &Queue) -> Result<(Vec<JobRecord>, Vec<UnreadableJob>), FarmError> {
    let mut jobs: Vec<JobRecord> = Vec::new();
    let mut unreadable = Vec::new();
    for id in queue.ids()? {
        match queue.read_job(&id) {
            Ok(job) => jobs.push(job),
            Err(e) => unreadable.push(UnreadableJob { id, error: e.to_string() }),
        }
    }
    jobs.sort_by(|a, b| a.submitted_ms.cmp(&b.submitted_ms).then_with(|| a.id.cmp(&b.id)));
    Ok((jobs, unreadable))
}

/// Every job of the queue, oldest first, and the jobs whose records cannot be read.
pub fn queue_status(queue: &Queue) -> Result<QueueStatus, FarmError> {
    let (jobs, unreadable) = read_records(queue)?;
    let jobs = jobs.iter().map(|j| job_status(queue, j)).collect();
    Ok(QueueStatus { jobs, unreadable })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_counted_from_segment_names_and_pngs() {
        let dir = tempfile::tempdir().unwrap();
        let sim = dir.path().join("sim");
        let frames = dir.path().join("frames");
        fs::create_dir_all(&sim).unwrap();
        fs::create_dir_all(&frames).unwrap();
        for name in
            ["seg-00000-00009.mcap", "seg-00010-00014.mcap", ".seg-00015-00019.mcap.partial"]
        {
            fs::write(sim.join(name), b"").unwrap();
        }
        assert_eq!(simulated_frames(&sim), 15);
        for name in ["00000.png", "00001.png", "INPUTS", ".00002.png.partial", "00099.png"] {
            fs::write(frames.join(name), b"").unwrap();
        }
        assert_eq!(rendered_frames(&frames, 10), 2);
        assert_eq!(simulated_frames(&dir.path().join("missing")), 0);
    }
}
