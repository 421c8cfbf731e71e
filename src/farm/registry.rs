//! The worker registry: each worker keeps `QUEUE/workers/<worker id>.json` up to date, so that
//! whoever reads the queue (a dashboard, `status`) can list every worker seen on it, its slots,
//! GPUs and running stages, and tell a live one from a stopped or dead one.
//!
//! A worker writes its file (atomic rename, like `job.json`) when it starts, on every lease
//! renewal tick (`renew_every`, idle or not), whenever a stage starts or ends, when a signal
//! asks it to stop (`stopping`) and once more when it leaves (`stopped`). Workers never delete
//! their files: stopped and dead workers stay listed, and a reader may leave old stopped ones
//! out of its view. A worker that cannot write its file logs a warning once and runs on.

use std::fs;
use std::io;

use serde::{Deserialize, Serialize};

use super::queue::{FarmError, Queue, read_json, write_json};
use super::state::Stage;

/// Version of the `workers/<id>.json` layout.
pub const REGISTRY_FORMAT: u32 = 1;

/// Where a worker is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WorkerState {
    /// Taking and running stages.
    Running,
    /// A signal asked it to leave: it takes no new stages and waits for its running stages
    /// (stopped with SIGTERM and requeued) and notifications to end.
    Stopping,
    /// It left. Its last write; `running` lists the stages it left running, if a second signal
    /// made it leave without waiting (their leases run out and another worker recovers them).
    Stopped,
}

/// `workers/<id>.json`: one worker as it last described itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorkerInfo {
    pub format: u32,
    /// The ID the worker puts in leases and run records (`host-pid-xxxx`); the file's name.
    pub id: String,
    pub host: String,
    pub pid: u32,
    /// When it started, in milliseconds since the Unix epoch.
    pub started_ms: u64,
    /// When it wrote this file.
    pub heartbeat_ms: u64,
    /// Its lease ttl: a worker not stopped whose heartbeat is older than this is dead.
    pub ttl_ms: u64,
    pub sim_slots: u32,
    pub render_slots: u32,
    /// `--gpus`: the `--device` indices its stages are given.
    pub gpus: Vec<usize>,
    /// It found a usable GPU adapter when it started (else it leaves GPU-only stages to others).
    pub has_gpu: bool,
    pub state: WorkerState,
    /// Its running stages, in job ID order.
    pub running: Vec<RunningStage>,
}

/// A stage a worker runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunningStage {
    /// The job's ID.
    pub job: String,
    pub stage: Stage,
    /// The run's number, as in the job's history and its log `logs/<stage>-<run>.log`.
    pub run: u32,
    pub started_ms: u64,
    /// The GPU it was given (`--device`), from the worker's `gpus`.
    pub device: Option<usize>,
}

impl WorkerInfo {
    /// Neither stopped nor heard from within its ttl.
    pub fn is_dead(&self, now_ms: u64) -> bool {
        self.state != WorkerState::Stopped && now_ms.saturating_sub(self.heartbeat_ms) > self.ttl_ms
    }
}

/// The registry of a queue.
#[derive(Debug, Clone, Serialize)]
pub struct WorkerList {
    /// In ID order.
    pub workers: Vec<WorkerInfo>,
    /// Files that could not be read or parsed, in ID order.
    pub unreadable: Vec<UnreadableWorker>,
}

/// A worker file that could not be read.
#[derive(Debug, Clone, Serialize)]
pub struct UnreadableWorker {
    /// The file's name without `.json`.
    pub id: String,
    pub error: String,
}

const SUFFIX: &str = ".json";

/// Every worker file of the queue, in id order; a file that cannot be read is listed as an error,
/// never skipped. No `workers/` folder is an empty list.
pub fn read_workers(queue: &Queue) -> Result<WorkerList, FarmError> {
    let dir = queue.workers_dir();
    let mut list = WorkerList { workers: vec![], unreadable: vec![] };
    let entries = match fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(list),
        Err(source) => return Err(FarmError::Io { path: dir, source }),
    };
    let mut ids = vec![];
    for entry in entries {
        let entry = entry.map_err(|source| FarmError::Io { path: dir.clone(), source })?;
        let name = entry.file_name().to_string_lossy().into_owned();
        // Dot files are writes in progress (`atomic_file`'s `.NAME.partial`).
        if let Some(id) = name.strip_suffix(SUFFIX).filter(|_| !name.starts_with('.')) {
            ids.push(id.to_string());
        }
    }
    ids.sort();
    for id in ids {
        let path = dir.join(format!("{id}{SUFFIX}"));
        let error = match read_json::<WorkerInfo>(&path) {
            Ok(info) if info.format > REGISTRY_FORMAT => format!(
                "format {} is newer than this physsplat reads ({REGISTRY_FORMAT})",
                info.format
            ),
            Ok(info) if info.id != id => format!("the file names worker `{}`", info.id),
            Ok(info) => {
                list.workers.push(info);
                continue;
            }
            Err(e) => e.to_string(),
        };
        list.unreadable.push(UnreadableWorker { id, error });
    }
    Ok(list)
}

/// Replaces `workers/<info.id>.json` by atomic rename, creating the folder.
pub fn write_worker(queue: &Queue, info: &WorkerInfo) -> Result<(), FarmError> {
    if info.id.is_empty() || info.id.starts_with('.') || info.id.contains('/') {
        return Err(FarmError::Runtime(format!("`{}` cannot name a worker file", info.id)));
    }
    let dir = queue.workers_dir();
    fs::create_dir_all(&dir).map_err(|source| FarmError::Io { path: dir.clone(), source })?;
    write_json(&dir.join(format!("{}{SUFFIX}", info.id)), info)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(id: &str, state: WorkerState) -> WorkerInfo {
        WorkerInfo {
            format: REGISTRY_FORMAT,
            id: id.to_string(),
            host: "h".to_string(),
            pid: 42,
            started_ms: 1_000,
            heartbeat_ms: 5_000,
            ttl_ms: 10_000,
            sim_slots: 1,
            render_slots: 2,
            gpus: vec![0, 3],
            has_gpu: true,
            state,
            running: vec![RunningStage {
                job: "20261214-231500-abcd".to_string(),
                stage: Stage::Render,
                run: 2,
                started_ms: 4_000,
                device: Some(3),
            }],
        }
    }

    #[test]
    fn a_worker_file_round_trips_and_rewrites_in_place() {
        let dir = tempfile::tempdir().unwrap();
        let q = Queue::create(dir.path()).unwrap();
        assert!(read_workers(&q).unwrap().workers.is_empty(), "no folder yet: no workers");
        let mut w = info("h-42-abcd", WorkerState::Running);
        write_worker(&q, &w).unwrap();
        assert_eq!(read_workers(&q).unwrap().workers, vec![w.clone()]);
        w.state = WorkerState::Stopped;
        w.running.clear();
        w.heartbeat_ms = 6_000;
        write_worker(&q, &w).unwrap();
        let list = read_workers(&q).unwrap();
        assert_eq!(list.workers, vec![w]);
        assert!(list.unreadable.is_empty());
        let text = fs::read_to_string(q.workers_dir().join("h-42-abcd.json")).unwrap();
        assert!(text.contains("\"state\": \"stopped\""), "{text}");
        let names: Vec<_> = fs::read_dir(q.workers_dir()).unwrap().flatten().collect();
        assert_eq!(names.len(), 1, "no partial file is left behind");
    }

    #[test]
    fn the_json_is_what_a_reader_codes_against() {
        let v = serde_json::to_value(info("h-42-abcd", WorkerState::Stopping)).unwrap();
        assert_eq!(v["state"], "stopping");
        assert_eq!(v["running"][0]["stage"], "render");
        assert_eq!(v["running"][0]["device"], 3);
        assert_eq!(v["gpus"], serde_json::json!([0, 3]));
        assert_eq!(v["format"], 1);
    }

    #[test]
    fn dead_means_not_stopped_and_silent_past_the_ttl() {
        let w = info("a", WorkerState::Running);
        assert!(!w.is_dead(5_000));
        assert!(!w.is_dead(15_000), "exactly the ttl is still alive");
        assert!(w.is_dead(15_001));
        assert!(!w.is_dead(0), "a clock behind the heartbeat is not death");
        assert!(info("a", WorkerState::Stopping).is_dead(15_001));
        assert!(!info("a", WorkerState::Stopped).is_dead(u64::MAX), "stopped is never dead");
    }

    #[test]
    fn workers_are_listed_in_id_order_with_unreadable_files_as_errors() {
        let dir = tempfile::tempdir().unwrap();
        let q = Queue::create(dir.path()).unwrap();
        for id in ["c-1-zzzz", "a-1-zzzz", "b-1-zzzz"] {
            write_worker(&q, &info(id, WorkerState::Running)).unwrap();
        }
        let d = q.workers_dir();
        fs::write(d.join("bad-1-xxxx.json"), "{ not json").unwrap();
        let mut newer = info("n-1-zzzz", WorkerState::Running);
        newer.format = REGISTRY_FORMAT + 1;
        fs::write(d.join("n-1-zzzz.json"), serde_json::to_vec(&newer).unwrap()).unwrap();
        let renamed = serde_json::to_vec(&info("x-1-zzzz", WorkerState::Running)).unwrap();
        fs::write(d.join("y-1-zzzz.json"), renamed).unwrap();
        // Neither a write in progress nor another kind of file is a worker.
        fs::write(d.join(".a-1-zzzz.json.partial"), "{").unwrap();
        fs::write(d.join("notes.txt"), "x").unwrap();
        let list = read_workers(&q).unwrap();
        let ids: Vec<&str> = list.workers.iter().map(|w| w.id.as_str()).collect();
        assert_eq!(ids, ["a-1-zzzz", "b-1-zzzz", "c-1-zzzz"]);
        let bad: Vec<(&str, &str)> =
            list.unreadable.iter().map(|u| (u.id.as_str(), u.error.as_str())).collect();
        assert_eq!(bad.len(), 3, "{bad:?}");
        assert_eq!(bad[0].0, "bad-1-xxxx");
        assert!(bad[0].1.contains("not a valid record"), "{}", bad[0].1);
        assert_eq!(bad[1].0, "n-1-zzzz");
        assert!(bad[1].1.contains("newer"), "{}", bad[1].1);
        assert_eq!(bad[2], ("y-1-zzzz", "the file names worker `x-1-zzzz`"));
    }

    #[test]
    fn an_id_that_is_not_a_file_name_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let q = Queue::create(dir.path()).unwrap();
        for id in ["", ".hidden", "a/b"] {
            assert!(write_worker(&q, &info(id, WorkerState::Running)).is_err(), "{id:?}");
        }
    }
}
