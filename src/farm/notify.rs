//! Notifications: `worker --on-done CMD` and `--on-fail CMD` run `sh -c CMD` when a job the
//! worker runs ends `done` or `failed` (never for a cancel or a requeue), with the job in its
//! environment ([`job_env`]). Each leaves `QUEUE/notifications/<stamp>-<job id>-<state>.json`
//! ([`Notification`], written when the command starts and again when it ends) beside the
//! command's stdout and stderr, `<stamp>-<job id>-<state>.log`. The stamp is the start time,
//! `YYYYMMDD-HHMMSS-mmm` (UTC, milliseconds), so the names sort by it.
//!
//! This file is the pure part (which command, which environment, the record and its files); the
//! worker spawns the command, kills its process group after `--notify-timeout`, and rewrites the
//! record.

use std::ffi::OsString;
use std::fs;
use std::io;

use serde::{Deserialize, Serialize};

use super::queue::{FarmError, Queue, read_json, write_json};
use super::state::{JobRecord, JobState, StageExit};
use super::time;

/// Version of the `notifications/*.json` layout.
pub const NOTIFY_FORMAT: u32 = 1;

/// `notifications/<stamp>-<job id>-<state>.json`: one run of a notification command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Notification {
    pub format: u32,
    /// The job's ID.
    pub job: String,
    /// The job's name (`job.name` of its spec).
    pub name: String,
    /// `done` or `failed`.
    pub state: JobState,
    /// The shell command, as given to `--on-done` or `--on-fail`.
    pub command: String,
    /// The ID of the worker that ran it (as in `workers/`).
    pub worker: String,
    pub started_ms: u64,
    /// When it ended; none while it runs (or if its worker left without waiting for it).
    pub ended_ms: Option<u64>,
    /// How it ended: `Code`, `Signal` (`Signal(9)` with `timed_out` when it was killed for
    /// running past the timeout) or `SpawnFailed`; none while it runs.
    pub exit: Option<StageExit>,
    #[serde(default)]
    pub timed_out: bool,
    /// Its stdout and stderr, a file name relative to `QUEUE/notifications/`.
    pub log: String,
}

impl Notification {
    /// The record of `command` starting now for `job`, which has reached its final state.
    pub fn new(job: &JobRecord, command: &str, worker: &str, started_ms: u64) -> Self {
        let stem = file_stem(started_ms, &job.id, job.state);
        Self {
            format: NOTIFY_FORMAT,
            job: job.id.clone(),
            name: job.name.clone(),
            state: job.state,
            command: command.to_string(),
            worker: worker.to_string(),
            started_ms,
            ended_ms: None,
            exit: None,
            timed_out: false,
            log: format!("{stem}.log"),
        }
    }

    /// `<stamp>-<job id>-<state>`: the name of its files without `.json` or `.log`.
    pub fn stem(&self) -> String {
        file_stem(self.started_ms, &self.job, self.state)
    }
}

/// `YYYYMMDD-HHMMSS-mmm-<job id>-<state>`, for a notification started at `ms`.
pub fn file_stem(ms: u64, job: &str, state: JobState) -> String {
    format!("{}-{:03}-{job}-{state}", time::id_stamp(ms), ms % 1000)
}

/// The command to run for a job that has reached `state`: `on_done` for done, `on_fail` for
/// failed, none for any other state (a cancelled job, a requeue, the next stage).
pub fn command_for<'a>(
    state: JobState,
    on_done: Option<&'a str>,
    on_fail: Option<&'a str>,
) -> Option<&'a str> {
    match state {
        JobState::Done => on_done,
        JobState::Failed => on_fail,
        JobState::Queued | JobState::Running | JobState::Cancelled => None,
    }
}

/// The variables a notification command gets, beside the worker's own environment.
pub fn job_env(queue: &Queue, job: &JobRecord) -> Vec<(&'static str, OsString)> {
    vec![
        ("PHYSSPLAT_JOB_ID", job.id.clone().into()),
        ("PHYSSPLAT_JOB_NAME", job.name.clone().into()),
        ("PHYSSPLAT_JOB_STATE", job.state.name().into()),
        ("PHYSSPLAT_JOB_DIR", job.job_dir.clone().into()),
        ("PHYSSPLAT_JOB_SPEC", job.spec.clone().into()),
        ("PHYSSPLAT_JOB_ERROR", job.last_error.clone().unwrap_or_default().into()),
        ("PHYSSPLAT_QUEUE", queue.root().into()),
        ("PHYSSPLAT_JOB_QUEUE_DIR", queue.job_dir(&job.id).into()),
    ]
}

const SUFFIX: &str = ".json";

/// Replaces the record `notifications/<stem>.json` by atomic rename, creating the folder.
pub fn write_notification(queue: &Queue, n: &Notification) -> Result<(), FarmError> {
    let dir = queue.notifications_dir();
    fs::create_dir_all(&dir).map_err(|source| FarmError::Io { path: dir.clone(), source })?;
    write_json(&dir.join(format!("{}{SUFFIX}", n.stem())), n)
}

/// Newest first, at most `limit`; unreadable files are skipped with their names in the second vec.
/// Newest is by the start stamp the names begin with; the second vec names (`….json`, relative
/// to `QUEUE/notifications/`) the unreadable files met among the newest, newest first. No
/// `notifications/` folder: nothing.
pub fn read_notifications(
    queue: &Queue,
    limit: usize,
) -> Result<(Vec<Notification>, Vec<String>), FarmError> {
    let dir = queue.notifications_dir();
    let entries = match fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok((vec![], vec![])),
        Err(source) => return Err(FarmError::Io { path: dir, source }),
    };
    let mut names = vec![];
    for entry in entries {
        let entry = entry.map_err(|source| FarmError::Io { path: dir.clone(), source })?;
        let name = entry.file_name().to_string_lossy().into_owned();
        // Dot files are writes in progress (`atomic_file`'s `.NAME.partial`).
        if name.ends_with(SUFFIX) && !name.starts_with('.') {
            names.push(name);
        }
    }
    names.sort_unstable_by(|a, b| b.cmp(a));
    let (mut found, mut unreadable) = (vec![], vec![]);
    for name in names {
        if found.len() >= limit {
            break;
        }
        match read_json::<Notification>(&dir.join(&name)) {
            Ok(n) if n.format <= NOTIFY_FORMAT => found.push(n),
            _ => unreadable.push(name),
        }
    }
    Ok((found, unreadable))
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;
    use crate::farm::state::RECORD_FORMAT;

    fn job(id: &str, state: JobState, error: Option<&str>) -> JobRecord {
        JobRecord {
            format: RECORD_FORMAT,
            id: id.to_string(),
            name: "jelly".to_string(),
            spec_hash: String::new(),
            spec: PathBuf::from("/specs/jelly.toml"),
            overrides: vec![],
            preview: false,
            needs_gpu: false,
            simulate_needs_gpu: false,
            spec_dir: PathBuf::from("/specs"),
            out: PathBuf::from("/out"),
            job_dir: PathBuf::from("/out/jelly"),
            frames: 2,
            stages: vec![crate::farm::Stage::Render],
            remove_frames: false,
            priority: 0,
            submitted_ms: 0,
            state,
            stage: None,
            attempts: 0,
            not_before_ms: 0,
            last_error: error.map(str::to_string),
            updated_ms: 0,
            history: vec![],
        }
    }

    #[test]
    fn only_done_and_failed_jobs_run_a_command() {
        let (d, f) = (Some("notify done"), Some("notify failed"));
        assert_eq!(command_for(JobState::Done, d, f), d);
        assert_eq!(command_for(JobState::Failed, d, f), f);
        for s in [JobState::Cancelled, JobState::Queued, JobState::Running] {
            assert_eq!(command_for(s, d, f), None, "{s}");
        }
        assert_eq!(command_for(JobState::Done, None, f), None);
    }

    #[test]
    fn the_environment_names_the_job_and_its_folders() {
        let q = Queue::at(std::path::Path::new("/q")).unwrap();
        let id = "20261214-231500-abcd";
        let env: std::collections::BTreeMap<_, _> =
            job_env(&q, &job(id, JobState::Failed, Some("exit 3: no scene"))).into_iter().collect();
        let get = |k: &str| env[k].to_str().unwrap().to_string();
        assert_eq!(env.len(), 8);
        assert_eq!(get("PHYSSPLAT_JOB_ID"), id);
        assert_eq!(get("PHYSSPLAT_JOB_NAME"), "jelly");
        assert_eq!(get("PHYSSPLAT_JOB_STATE"), "failed");
        assert_eq!(get("PHYSSPLAT_JOB_DIR"), "/out/jelly");
        assert_eq!(get("PHYSSPLAT_JOB_SPEC"), "/specs/jelly.toml");
        assert_eq!(get("PHYSSPLAT_JOB_ERROR"), "exit 3: no scene");
        assert_eq!(get("PHYSSPLAT_QUEUE"), "/q");
        assert_eq!(get("PHYSSPLAT_JOB_QUEUE_DIR"), format!("/q/jobs/{id}"));
        let done: std::collections::BTreeMap<_, _> =
            job_env(&q, &job(id, JobState::Done, None)).into_iter().collect();
        assert_eq!(done["PHYSSPLAT_JOB_ERROR"], "", "empty when done");
        assert_eq!(done["PHYSSPLAT_JOB_STATE"], "done");
    }

    #[test]
    fn names_carry_the_start_to_the_millisecond() {
        // 2026-12-14T23:15:00.042Z.
        let n = Notification::new(
            &job("20261214-231459-abcd", JobState::Done, None),
            "true",
            "h-1-w",
            1_797_290_100_042,
        );
        assert_eq!(n.stem(), "20261214-231500-042-20261214-231459-abcd-done");
        assert_eq!(n.log, format!("{}.log", n.stem()));
        assert_eq!((n.ended_ms, n.exit, n.timed_out), (None, None, false));
        let v = serde_json::to_value(&n).unwrap();
        assert_eq!(v["state"], "done");
        assert_eq!(v["exit"], serde_json::Value::Null);
        let killed = Notification { exit: Some(StageExit::Signal(9)), timed_out: true, ..n };
        let v = serde_json::to_value(&killed).unwrap();
        assert_eq!(v["exit"], serde_json::json!({ "signal": 9 }));
        assert_eq!(v["timed_out"], true);
    }

    #[test]
    fn records_round_trip_newest_first_and_unreadable_ones_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let q = Queue::create(dir.path()).unwrap();
        assert_eq!(read_notifications(&q, 10).unwrap(), (vec![], vec![]));
        let base = 1_797_290_100_000;
        let mut written = vec![];
        // Out of order, and two within one second: the milliseconds keep them in order.
        for (i, ms) in [base + 1_500, base, base + 1_020, base + 60_000].into_iter().enumerate() {
            let state = if i % 2 == 0 { JobState::Done } else { JobState::Failed };
            let mut n = Notification::new(
                &job(&format!("20261214-231500-000{i}"), state, None),
                "echo hi",
                "h-1-w",
                ms,
            );
            write_notification(&q, &n).unwrap();
            n.ended_ms = Some(ms + 5);
            n.exit = Some(StageExit::Code(i as i32));
            write_notification(&q, &n).unwrap();
            written.push(n);
        }
        let (all, bad) = read_notifications(&q, 10).unwrap();
        assert!(bad.is_empty());
        let starts: Vec<u64> = all.iter().map(|n| n.started_ms).collect();
        assert_eq!(starts, [base + 60_000, base + 1_500, base + 1_020, base]);
        assert_eq!(all[0], written[3], "rewritten in place, read back whole");
        let (two, _) = read_notifications(&q, 2).unwrap();
        assert_eq!(two, all[..2]);
        assert!(read_notifications(&q, 0).unwrap().0.is_empty());

        let d = q.notifications_dir();
        fs::write(d.join("20261214-231600-000-x-done.json"), "{ not json").unwrap();
        fs::write(d.join(".20261214-231700-000-x-done.json.partial"), "{").unwrap();
        let (two, bad) = read_notifications(&q, 2).unwrap();
        assert_eq!(bad, ["20261214-231600-000-x-done.json"]);
        assert_eq!(two, all[..2], "an unreadable file does not take a place");
        // Logs are not records.
        fs::write(d.join(&all[0].log), "hi\n").unwrap();
        assert_eq!(read_notifications(&q, 10).unwrap().0.len(), 4);
    }
}
