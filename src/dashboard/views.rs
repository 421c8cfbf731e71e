//! What the dashboard's pages and API show, read from the queue folder through the `farm`
//! module's own types and from the jobs' output folders. Reading only: nothing here takes a lock
//! or writes a file, so the views are safe while workers run.

use std::collections::HashMap;
use std::fs;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::checkpoint::{Owner, SegmentReader};
use crate::farm;
use crate::farm::queue::{FileStamp, file_stamp};
use crate::farm::status::{frame_numbers, job_status, read_records};
use crate::farm::time::format_utc;
use crate::farm::{
    FarmError, JobRecord, JobState, JobStatus, Queue, RunRecord, Stage, UnreadableJob, WorkerInfo,
    WorkerState, read_notifications, read_workers,
};
use crate::job::progress::RECORD_TARGET;

/// How much of the end of a log file is read for its last lines.
const TAIL_BYTES: u64 = 64 * 1024;
/// How much of `run.jsonl` is read for rates (the newest records are at its end).
const RUN_LOG_BYTES: u64 = 4 * 1024 * 1024;

/// A job as the queue page lists it: what `physsplat status --json` gives, and the times and
/// rate the page sorts and estimates by.
#[derive(Debug, Clone, Serialize)]
pub struct JobRow {
    #[serde(flatten)]
    pub status: JobStatus,
    pub submitted_ms: u64,
    pub updated_ms: u64,
    pub age_s: f64,
    /// The running stage's rate and time left, from its progress records.
    pub rate: Option<Rate>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Rate {
    pub frames_per_s: f64,
    /// Seconds left at that rate.
    pub eta_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct QueueView {
    pub queue: String,
    pub now_ms: u64,
    pub jobs: Vec<JobRow>,
    pub unreadable: Vec<UnreadableJob>,
}

/// Every job of the queue, oldest first, and a row for each record that cannot be read.
pub fn queue_view(queue: &Queue, now: u64) -> Result<QueueView, FarmError> {
    let (jobs, unreadable) = read_records(queue)?;
    let jobs = jobs.iter().map(|j| job_row(queue, j, now)).collect();
    Ok(QueueView { queue: queue.root().display().to_string(), now_ms: now, jobs, unreadable })
}

pub fn job_row(queue: &Queue, job: &JobRecord, now: u64) -> JobRow {
    let rate = match (job.state, job.open_run()) {
        (JobState::Running, Some(run)) => running_rate(&job.job_dir, run),
        _ => None,
    };
    JobRow {
        status: job_status(queue, job),
        submitted_ms: job.submitted_ms,
        updated_ms: job.updated_ms,
        age_s: now.saturating_sub(job.submitted_ms) as f64 / 1000.0,
        rate,
    }
}

/// A progress record of a stage, from the job's JSON-lines log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProgressRecord {
    pub stage: Stage,
    pub time_ms: u64,
    pub done: u64,
    pub total: u64,
    /// The count when the stage's process began (past 0 when it resumed).
    pub first: u64,
    pub elapsed_s: f64,
}

impl ProgressRecord {
    fn rate(&self) -> Option<Rate> {
        let frames = self.done.saturating_sub(self.first) as f64;
        if frames <= 0.0 || self.elapsed_s <= 0.0 {
            return None;
        }
        let frames_per_s = frames / self.elapsed_s;
        let left = self.total.saturating_sub(self.done) as f64;
        Some(Rate { frames_per_s, eta_s: left / frames_per_s })
    }
}

/// Parses one line of `run.jsonl`; `None` unless it is a progress record.
pub fn parse_progress(line: &str) -> Option<ProgressRecord> {
    if !line.contains(RECORD_TARGET) {
        return None;
    }
    let v: Value = serde_json::from_str(line).ok()?;
    if v.get("target")?.as_str()? != RECORD_TARGET {
        return None;
    }
    let f = v.get("fields")?;
    Some(ProgressRecord {
        stage: Stage::deserialize(f.get("stage")?).ok()?,
        time_ms: parse_rfc3339_ms(v.get("timestamp")?.as_str()?)?,
        done: f.get("done")?.as_u64()?,
        total: f.get("total")?.as_u64()?,
        first: f.get("first")?.as_u64()?,
        elapsed_s: f.get("elapsed_s")?.as_f64()?,
    })
}

/// The progress records in the end of `run.jsonl`, oldest first.
pub fn progress_records(job_dir: &Path) -> Vec<ProgressRecord> {
    let text = tail(&job_dir.join("logs").join("run.jsonl"), RUN_LOG_BYTES).unwrap_or_default();
    text.lines().filter_map(parse_progress).collect()
}

/// The rate of the open run: its stage's newest progress record written since the run began.
fn running_rate(job_dir: &Path, run: &RunRecord) -> Option<Rate> {
    let text = tail(&job_dir.join("logs").join("run.jsonl"), TAIL_BYTES)?;
    text.lines()
        .rev()
        .filter_map(parse_progress)
        .find(|p| p.stage == run.stage)
        .filter(|p| p.time_ms + 1000 >= run.started_ms)
        .and_then(|p| p.rate())
}

/// `2026-12-17T12:47:38.347399Z` as milliseconds since the Unix epoch (UTC only, as the logs
/// write it).
pub fn parse_rfc3339_ms(s: &str) -> Option<u64> {
    let s = s.strip_suffix('Z')?;
    let (date, time) = s.split_once('T')?;
    let mut d = date.splitn(3, '-').map(|x| x.parse::<i64>().ok());
    let (y, m, day) = (d.next()??, d.next()??, d.next()??);
    let (hms, frac) = time.split_once('.').unwrap_or((time, "0"));
    let mut t = hms.splitn(3, ':').map(|x| x.parse::<i64>().ok());
    let (hh, mm, ss) = (t.next()??, t.next()??, t.next()??);
    let ms: i64 = format!("{frac:0<3}")[..3].parse().ok()?;
    // Days from the civil date (Howard Hinnant's algorithm).
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    let secs = days * 86_400 + hh * 3600 + mm * 60 + ss;
    u64::try_from(secs * 1000 + ms).ok()
}

/// The end of a file, from a line start, at most `max` bytes.
fn tail(path: &Path, max: u64) -> Option<String> {
    let mut f = fs::File::open(path).ok()?;
    let len = f.metadata().ok()?.len();
    let start = len.saturating_sub(max);
    f.seek(SeekFrom::Start(start)).ok()?;
    let mut bytes = Vec::new();
    f.take(max).read_to_end(&mut bytes).ok()?;
    let text = String::from_utf8_lossy(&bytes).into_owned();
    Some(match (start > 0, text.find('\n')) {
        (true, Some(i)) => text[i + 1..].to_string(),
        _ => text,
    })
}

/// The last `n` lines of a text file.
pub fn last_lines(path: &Path, n: usize) -> Vec<String> {
    let Some(text) = tail(path, TAIL_BYTES) else { return vec![] };
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].iter().map(|l| l.to_string()).collect()
}

#[derive(Debug, Clone, Serialize)]
pub struct RunView {
    pub stage: Stage,
    pub run: u32,
    pub worker: String,
    pub host: String,
    pub started: String,
    pub ended: Option<String>,
    pub duration_s: Option<f64>,
    pub exit: Option<String>,
    pub outcome: Option<Value>,
    pub log: String,
    pub log_tail: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct JobFiles {
    pub thumbnail: Option<String>,
    pub thumbnail_frame: Option<u32>,
    pub video: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct JobView {
    pub job: JobRow,
    pub record: JobRecord,
    pub resolved_spec: Option<String>,
    pub runs: Vec<RunView>,
    pub files: JobFiles,
}

/// Runs whose log tails a job page shows (the newest ones).
const RUNS_WITH_LOGS: usize = 12;
const LOG_LINES: usize = 40;

/// One job's page.
pub fn job_view(queue: &Queue, id: &str, now: u64) -> Result<JobView, FarmError> {
    let record = queue.read_job(id)?;
    let job = job_row(queue, &record, now);
    let resolved_spec = fs::read(record.job_dir.join("job.resolved.toml"))
        .ok()
        .filter(|b| b.len() <= 1 << 20)
        .map(|b| String::from_utf8_lossy(&b).into_owned());
    let n = record.history.len();
    let runs = record
        .history
        .iter()
        .enumerate()
        .map(|(i, r)| RunView {
            stage: r.stage,
            run: r.run,
            worker: r.worker.clone(),
            host: r.host.clone(),
            started: format_utc(r.started_ms),
            ended: r.ended_ms.map(format_utc),
            duration_s: r
                .ended_ms
                .or((r.ended_ms.is_none() && record.state == JobState::Running).then_some(now))
                .map(|e| e.saturating_sub(r.started_ms) as f64 / 1000.0),
            exit: r.exit.map(|e| e.to_string()),
            outcome: r.outcome.and_then(|o| serde_json::to_value(o).ok()),
            log: r.log.clone(),
            log_tail: if i + RUNS_WITH_LOGS >= n {
                last_lines(&queue.job_dir(id).join(&r.log), LOG_LINES)
            } else {
                vec![]
            },
        })
        .collect();
    let thumbnail_frame = newest_frame(&record.job_dir.join("frames"), record.frames);
    let video = (record.job_dir.join("video.mp4").is_file())
        .then(|| format!("/api/jobs/{id}/files/video.mp4"));
    let files = JobFiles {
        thumbnail: thumbnail_frame.map(|_| format!("/api/jobs/{id}/thumbnail")),
        thumbnail_frame,
        video,
    };
    Ok(JobView { job, record, resolved_spec, runs, files })
}

/// The highest-numbered finished frame `NNNNN.png` below `frames`.
pub fn newest_frame(dir: &Path, frames: u32) -> Option<u32> {
    frame_numbers(dir, frames).max()
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameStats {
    pub frame: u32,
    pub substeps: Option<u64>,
    pub max_speed: Option<f64>,
    pub clamped: Option<u64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RatePoint {
    pub frame: u64,
    pub elapsed_s: f64,
    pub frames_per_s: f64,
    pub substeps_per_s: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StatsView {
    pub frames: Vec<FrameStats>,
    pub rates: Vec<RatePoint>,
    pub error: Option<String>,
}

/// The per-frame statistics of segments already read, by path, with the modification time and
/// length they had then. A segment under its final name is complete and never changes (unless
/// a fresh run writes it again, which the stamp tells), and reading a frame's statistics reads
/// and decompresses its whole chunk, render state included: a job page polled every few seconds
/// reads each segment once.
#[derive(Debug, Default)]
pub struct StatsCache(Mutex<HashMap<PathBuf, (FileStamp, Vec<FrameStats>)>>);

impl StatsCache {
    /// The statistics of every frame of the segment at `path`.
    fn segment(&self, path: &Path) -> Result<Vec<FrameStats>, String> {
        let now = file_stamp(path);
        let cached = |c: &HashMap<PathBuf, (FileStamp, Vec<FrameStats>)>| {
            c.get(path).filter(|(s, _)| *s == now && now.is_some()).map(|(_, f)| f.clone())
        };
        if let Some(frames) = cached(&self.0.lock().unwrap_or_else(|e| e.into_inner())) {
            return Ok(frames);
        }
        let mut reader = SegmentReader::open(path, Owner::ANY).map_err(|e| e.to_string())?;
        let mut frames = Vec::new();
        for frame in reader.frames() {
            let Ok(v) = reader.read_stats(frame) else { continue };
            frames.push(FrameStats {
                frame,
                substeps: v.get("substeps").and_then(Value::as_u64),
                max_speed: v.get("max_speed").and_then(Value::as_f64),
                clamped: v.get("clamped").and_then(Value::as_u64),
            });
        }
        let mut c = self.0.lock().unwrap_or_else(|e| e.into_inner());
        c.insert(path.to_path_buf(), (now, frames.clone()));
        Ok(frames)
    }
}

/// The simulation's per-frame statistics as its segments record them, and the simulate stage's
/// wall-clock rates from its progress records.
pub fn stats_view(job_dir: &Path, cache: &StatsCache) -> StatsView {
    let (frames, error) = segment_stats(&job_dir.join("sim"), cache);
    let rates = simulate_rates(&progress_records(job_dir), &frames);
    StatsView { frames, rates, error }
}

/// Every frame's statistics, sorted by frame.
fn segment_stats(sim: &Path, cache: &StatsCache) -> (Vec<FrameStats>, Option<String>) {
    let Ok(entries) = fs::read_dir(sim) else {
        return (vec![], Some("no simulation output yet".into()));
    };
    let mut segments: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("seg-") && n.ends_with(".mcap"))
        })
        .collect();
    segments.sort();
    let mut out = Vec::new();
    let mut error = None;
    for path in segments {
        match cache.segment(&path) {
            Ok(frames) => out.extend(frames),
            Err(e) => {
                error.get_or_insert(e);
            }
        }
    }
    out.sort_by_key(|f| f.frame);
    out.dedup_by_key(|f| f.frame);
    (out, error)
}

/// Rates between consecutive progress records of one simulate process: frames per second and,
/// where the segments (`frames`, sorted by frame) give each frame's substeps, substeps per second.
pub fn simulate_rates(records: &[ProgressRecord], frames: &[FrameStats]) -> Vec<RatePoint> {
    let substeps_between = |a: u64, b: u64| -> Option<u64> {
        let mut sum = 0;
        for k in a..b {
            let k = u32::try_from(k).ok()?;
            let i = frames.binary_search_by_key(&k, |f| f.frame).ok()?;
            sum += frames[i].substeps.unwrap_or(0);
        }
        Some(sum)
    };
    let mut out = Vec::new();
    let sim: Vec<&ProgressRecord> = records.iter().filter(|r| r.stage == Stage::Simulate).collect();
    for pair in sim.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        // A new process starts its clock again: no rate across it.
        if b.first != a.first || b.elapsed_s <= a.elapsed_s || b.done <= a.done {
            continue;
        }
        let dt = b.elapsed_s - a.elapsed_s;
        out.push(RatePoint {
            frame: b.done,
            elapsed_s: b.elapsed_s,
            frames_per_s: (b.done - a.done) as f64 / dt,
            // Frame k's statistics are those of the substeps that reached it.
            substeps_per_s: substeps_between(a.done, b.done).map(|s| s as f64 / dt),
        });
    }
    out
}

#[derive(Debug, Clone, Serialize)]
pub struct RunningView {
    pub job: String,
    pub stage: Stage,
    pub run: u32,
    pub started: String,
    pub device: Option<usize>,
    /// Since the job's lease was last renewed by this worker.
    pub lease_age_s: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct WorkerRow {
    pub id: String,
    pub host: String,
    pub pid: u32,
    pub started: String,
    pub state: WorkerState,
    /// Neither stopped nor heard from within its lease ttl.
    pub dead: bool,
    pub heartbeat_age_s: f64,
    pub sim_slots: u32,
    pub render_slots: u32,
    pub gpus: Vec<usize>,
    pub has_gpu: bool,
    pub running: Vec<RunningView>,
    /// Jobs a dead (or stopped) worker left running: their records still name its run.
    pub left_jobs: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct WorkersView {
    pub now_ms: u64,
    pub workers: Vec<WorkerRow>,
    pub unreadable: Vec<farm::UnreadableWorker>,
}

/// Every worker that announced itself on the queue, newest heartbeat first.
pub fn workers_view(queue: &Queue, now: u64) -> Result<WorkersView, FarmError> {
    let list = read_workers(queue)?;
    let mut workers: Vec<WorkerRow> =
        list.workers.iter().map(|w| worker_row(queue, w, now)).collect();
    workers.sort_by(|a, b| a.heartbeat_age_s.total_cmp(&b.heartbeat_age_s).then(a.id.cmp(&b.id)));
    Ok(WorkersView { now_ms: now, workers, unreadable: list.unreadable })
}

fn worker_row(queue: &Queue, w: &WorkerInfo, now: u64) -> WorkerRow {
    let dead = w.is_dead(now);
    let running: Vec<RunningView> = w
        .running
        .iter()
        .map(|r| {
            let lease = queue.read_lease(&r.job).ok().flatten().filter(|l| l.worker == w.id);
            RunningView {
                job: r.job.clone(),
                stage: r.stage,
                run: r.run,
                started: format_utc(r.started_ms),
                device: r.device,
                lease_age_s: lease.map(|l| now.saturating_sub(l.renewed_ms) as f64 / 1000.0),
            }
        })
        .collect();
    // A live worker's stages are its own business; a silent one's are left behind while their
    // records still say this worker runs them.
    let left_jobs = if dead || w.state == WorkerState::Stopped {
        w.running
            .iter()
            .filter(|r| {
                queue.read_job(&r.job).is_ok_and(|j| {
                    j.state == JobState::Running
                        && j.open_run().is_some_and(|o| o.worker == w.id && o.run == r.run)
                })
            })
            .map(|r| r.job.clone())
            .collect()
    } else {
        vec![]
    };
    WorkerRow {
        id: w.id.clone(),
        host: w.host.clone(),
        pid: w.pid,
        started: format_utc(w.started_ms),
        state: w.state,
        dead,
        heartbeat_age_s: now.saturating_sub(w.heartbeat_ms) as f64 / 1000.0,
        sim_slots: w.sim_slots,
        render_slots: w.render_slots,
        gpus: w.gpus.clone(),
        has_gpu: w.has_gpu,
        running,
        left_jobs,
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct NotificationRow {
    pub job: String,
    pub name: String,
    pub state: JobState,
    pub command: String,
    pub worker: String,
    pub started: String,
    pub ended: Option<String>,
    pub exit: Option<String>,
    pub timed_out: bool,
    pub log_tail: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct NotificationsView {
    pub notifications: Vec<NotificationRow>,
    pub unreadable: Vec<String>,
}

/// The newest notifications the workers ran (`worker --on-done/--on-fail`).
pub fn notifications_view(queue: &Queue, limit: usize) -> Result<NotificationsView, FarmError> {
    let (list, unreadable) = read_notifications(queue, limit)?;
    let dir = queue.notifications_dir();
    let notifications = list
        .into_iter()
        .map(|n| NotificationRow {
            log_tail: last_lines(&dir.join(&n.log), 20),
            job: n.job,
            name: n.name,
            state: n.state,
            command: n.command,
            worker: n.worker,
            started: format_utc(n.started_ms),
            ended: n.ended_ms.map(format_utc),
            exit: n.exit.map(|e| e.to_string()),
            timed_out: n.timed_out,
        })
        .collect();
    Ok(NotificationsView { notifications, unreadable })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_timestamps_parse_to_epoch_milliseconds() {
        assert_eq!(parse_rfc3339_ms("1970-01-01T00:00:00Z"), Some(0));
        assert_eq!(parse_rfc3339_ms("1970-01-01T00:00:01.5Z"), Some(1500));
        // The ID test's instant: 2026-12-14 23:15:00 UTC.
        assert_eq!(parse_rfc3339_ms("2026-12-14T23:15:00.000000Z"), Some(1_797_290_100_000));
        assert_eq!(parse_rfc3339_ms("2024-02-29T12:00:00.123456Z"), Some(1_709_208_000_123));
        assert_eq!(parse_rfc3339_ms("2026-12-14 23:15:00"), None);
    }

    #[test]
    fn progress_records_give_rates_and_the_time_left() {
        let line = r#"{"timestamp":"2026-12-14T23:15:00.000000Z","level":"DEBUG","fields":{"message":"progress","stage":"simulate","done":30,"total":50,"first":10,"elapsed_s":4.0},"target":"physsplat::progress"}"#;
        let r = parse_progress(line).unwrap();
        assert_eq!((r.stage, r.done, r.total, r.first), (Stage::Simulate, 30, 50, 10));
        let rate = r.rate().unwrap();
        assert_eq!(rate, Rate { frames_per_s: 5.0, eta_s: 4.0 });
        assert!(parse_progress(&line.replace("physsplat::progress", "physsplat::job")).is_none());
        assert!(parse_progress(&line.replace("\"simulate\"", "\"paint\"")).is_none());
        let frames: Vec<FrameStats> = (0..40)
            .map(|k| FrameStats { frame: k, substeps: Some(10), max_speed: None, clamped: None })
            .collect();
        let later = ProgressRecord { done: 35, elapsed_s: 5.0, ..r };
        let resumed = ProgressRecord { first: 33, done: 36, elapsed_s: 0.5, ..r };
        let rates = simulate_rates(&[r, later, resumed], &frames);
        assert_eq!(rates.len(), 1, "no rate across a restart: {rates:?}");
        assert_eq!((rates[0].frame, rates[0].frames_per_s), (35, 5.0));
        assert_eq!(rates[0].substeps_per_s, Some(50.0));
    }

    #[test]
    fn tails_start_at_a_line_and_frames_are_found_by_number() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("a.log");
        let text: String = (0..20_000).map(|i| format!("line {i}\n")).collect();
        fs::write(&log, text).unwrap();
        assert_eq!(last_lines(&log, 2), ["line 19998", "line 19999"]);
        let t = tail(&log, 100).unwrap();
        assert!(t.starts_with("line "), "{t}");
        let frames = dir.path().join("frames");
        fs::create_dir(&frames).unwrap();
        for n in ["00000.png", "00007.png", "00120.png", ".00008.png.partial", "INPUTS"] {
            fs::write(frames.join(n), b"").unwrap();
        }
        assert_eq!(newest_frame(&frames, 100), Some(7));
        assert_eq!(newest_frame(&dir.path().join("none"), 100), None);
    }
}
