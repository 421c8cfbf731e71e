//! The queue folder: job folders, their records, leases, locks, cancel requests and logs, and
//! `submit`. The layout is described in the module docs of `farm`.

use std::fs;
use std::io::{self, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

use super::state::{
    JobRecord, JobState, Lease, LeaseView, RECORD_FORMAT, Stage, StageExit, Transition, lease_view,
};
use super::sys::FileLock;
use super::time;
use crate::atomic_file;
use crate::spec::{Overrides, SpecErrors};

const JOBS: &str = "jobs";
const JOB_FILE: &str = "job.json";
const LEASE_FILE: &str = "lease.json";
const LOCK_FILE: &str = "lock";
const CANCEL_FILE: &str = "cancel";
const LOGS: &str = "logs";
const WORKERS: &str = "workers";
const NOTIFICATIONS: &str = "notifications";
/// Prefix of a job folder being created; it is renamed into place when complete.
const NEW_PREFIX: &str = ".new-";

/// What can go wrong in the scheduler.
#[derive(Debug, thiserror::Error)]
pub enum FarmError {
    #[error("`{}`: {source}", path.display())]
    Io { path: PathBuf, source: io::Error },
    #[error("`{}` is not a valid record: {source}", path.display())]
    Record { path: PathBuf, source: serde_json::Error },
    #[error("{0}")]
    Spec(#[from] SpecErrors),
    #[error("no job `{id}` in the queue `{}`", queue.display())]
    UnknownJob { id: String, queue: PathBuf },
    #[error("`{id}` matches several jobs: {matches}; give more of the ID")]
    AmbiguousJob { id: String, matches: String },
    #[error(
        "`{}` is the output folder of another spec ({owner}); give this job another \
         `job.name` or `--out`, or remove that folder once its job is finished",
        job_dir.display()
    )]
    FolderOfAnotherSpec { job_dir: PathBuf, owner: String },
    #[error("{0}")]
    Runtime(String),
}

/// A file's modification time and length, `None` when it cannot be read: a cheap sign that a
/// file replaced by atomic rename has changed.
pub type FileStamp = Option<(std::time::SystemTime, u64)>;

pub fn file_stamp(path: &Path) -> FileStamp {
    let m = fs::metadata(path).ok()?;
    Some((m.modified().ok()?, m.len()))
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> FarmError + '_ {
    move |source| FarmError::Io { path: path.to_path_buf(), source }
}

/// A queue folder.
#[derive(Debug, Clone)]
pub struct Queue {
    root: PathBuf,
}

impl Queue {
    /// The queue at `root` (made absolute); nothing is created.
    pub fn at(root: &Path) -> Result<Self, FarmError> {
        let root = std::path::absolute(root).map_err(io_err(root))?;
        Ok(Self { root })
    }

    /// The queue at `root`, creating its folders.
    pub fn create(root: &Path) -> Result<Self, FarmError> {
        let q = Self::at(root)?;
        let jobs = q.root.join(JOBS);
        fs::create_dir_all(&jobs).map_err(io_err(&jobs))?;
        Ok(q)
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn job_dir(&self, id: &str) -> PathBuf {
        self.root.join(JOBS).join(id)
    }

    /// `workers/`: one `<worker id>.json` per worker seen on the queue ([`super::registry`]).
    pub fn workers_dir(&self) -> PathBuf {
        self.root.join(WORKERS)
    }

    /// `notifications/`: the records and logs of `--on-done`/`--on-fail` commands
    /// ([`super::notify`]).
    pub fn notifications_dir(&self) -> PathBuf {
        self.root.join(NOTIFICATIONS)
    }

    /// Every job ID, in ID order (which is submit order to the second).
    pub fn ids(&self) -> Result<Vec<String>, FarmError> {
        let dir = self.root.join(JOBS);
        let entries = match fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(vec![]),
            Err(e) => return Err(io_err(&dir)(e)),
        };
        let mut ids = vec![];
        for entry in entries {
            let entry = entry.map_err(io_err(&dir))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if !name.starts_with('.') && entry.path().join(JOB_FILE).is_file() {
                ids.push(name);
            }
        }
        ids.sort();
        Ok(ids)
    }

    /// The full ID of `id`, which may be a unique prefix.
    pub fn resolve(&self, id: &str) -> Result<String, FarmError> {
        let ids = self.ids()?;
        if ids.iter().any(|i| i == id) {
            return Ok(id.to_string());
        }
        let matches: Vec<&String> = ids.iter().filter(|i| i.starts_with(id)).collect();
        match matches.as_slice() {
            [one] if !id.is_empty() => Ok((*one).clone()),
            [] | [_] => Err(FarmError::UnknownJob { id: id.to_string(), queue: self.root.clone() }),
            many => Err(FarmError::AmbiguousJob {
                id: id.to_string(),
                matches: many.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", "),
            }),
        }
    }

    pub fn read_job(&self, id: &str) -> Result<JobRecord, FarmError> {
        read_json(&self.job_dir(id).join(JOB_FILE))
    }

    /// The stamp of `job.json`: what tells a worker that a final record was rewritten (by a
    /// retry) without reading it.
    pub fn job_file_stamp(&self, id: &str) -> FileStamp {
        file_stamp(&self.job_dir(id).join(JOB_FILE))
    }

    /// Replaces `job.json` by atomic rename. Callers hold the job's lock (or created the job).
    pub fn write_job(&self, job: &JobRecord) -> Result<(), FarmError> {
        write_json(&self.job_dir(&job.id).join(JOB_FILE), job)
    }

    pub fn read_lease(&self, id: &str) -> Result<Option<Lease>, FarmError> {
        let path = self.job_dir(id).join(LEASE_FILE);
        match fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes)
                .map(Some)
                .map_err(|source| FarmError::Record { path, source }),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(io_err(&path)(e)),
        }
    }

    pub fn write_lease(&self, id: &str, lease: &Lease) -> Result<(), FarmError> {
        write_json(&self.job_dir(id).join(LEASE_FILE), lease)
    }

    pub fn remove_lease(&self, id: &str) -> Result<(), FarmError> {
        let path = self.job_dir(id).join(LEASE_FILE);
        match fs::remove_file(&path) {
            Err(e) if e.kind() != io::ErrorKind::NotFound => Err(io_err(&path)(e)),
            _ => Ok(()),
        }
    }

    /// Takes the job's lock without waiting; `None` while a stage of it runs.
    pub fn try_lock(&self, id: &str) -> Result<Option<FileLock>, FarmError> {
        let path = self.job_dir(id).join(LOCK_FILE);
        FileLock::try_acquire(&path).map_err(io_err(&path))
    }

    pub fn cancel_requested(&self, id: &str) -> bool {
        self.job_dir(id).join(CANCEL_FILE).exists()
    }

    /// Leaves a cancel request for whichever worker runs the job.
    pub fn request_cancel(&self, id: &str) -> Result<(), FarmError> {
        let path = self.job_dir(id).join(CANCEL_FILE);
        atomic_file::write(&path, time::format_utc(time::now_ms()).as_bytes())
            .map_err(io_err(&path))
    }

    /// `logs/<stage>-<run>.log`, relative to the job's folder.
    pub fn log_name(stage: Stage, run: u32) -> String {
        format!("{LOGS}/{stage}-{run}.log")
    }

    /// Adds a job record under a fresh ID; the folder appears complete or not at all.
    fn add(&self, mut record: JobRecord) -> Result<JobRecord, FarmError> {
        let jobs = self.root.join(JOBS);
        for salt in 0..100u64 {
            let id =
                format!("{}-{}", time::id_stamp(record.submitted_ms), time::random_suffix(salt));
            let dir = jobs.join(&id);
            if dir.exists() {
                continue;
            }
            let tmp = jobs.join(format!("{NEW_PREFIX}{id}"));
            fs::create_dir(&tmp).map_err(io_err(&tmp))?;
            record.id = id.clone();
            let filled = (|| {
                fs::create_dir(tmp.join(LOGS))?;
                fs::File::create(tmp.join(LOCK_FILE))?;
                let bytes = serde_json::to_vec_pretty(&record).map_err(io::Error::other)?;
                atomic_file::write(&tmp.join(JOB_FILE), &bytes)
            })();
            if let Err(e) = filled {
                let _ = fs::remove_dir_all(&tmp);
                return Err(io_err(&tmp)(e));
            }
            match fs::rename(&tmp, &dir) {
                Ok(()) => {
                    // Makes the new job's name durable, as atomic_file does for files.
                    if let Ok(d) = fs::File::open(&jobs) {
                        let _ = d.sync_all();
                    }
                    return Ok(record);
                }
                // Taken meanwhile by another submit: try another suffix.
                Err(_) if dir.exists() => {
                    let _ = fs::remove_dir_all(&tmp);
                }
                Err(e) => {
                    let _ = fs::remove_dir_all(&tmp);
                    return Err(io_err(&dir)(e));
                }
            }
        }
        Err(FarmError::Runtime(format!("cannot find a free job ID in `{}`", jobs.display())))
    }

    /// Removes folders of submits that crashed half-way.
    pub fn remove_partial_jobs(&self) {
        let Ok(entries) = fs::read_dir(self.root.join(JOBS)) else { return };
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(NEW_PREFIX) {
                let old =
                    e.metadata().and_then(|m| m.modified()).ok().and_then(|t| t.elapsed().ok());
                // Only old ones: a young one may be a submit still in progress.
                if old.is_some_and(|age| age.as_secs() > 3600) {
                    let _ = fs::remove_dir_all(e.path());
                }
            }
        }
    }
}

pub(super) fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T, FarmError> {
    let bytes = fs::read(path).map_err(io_err(path))?;
    serde_json::from_slice(&bytes)
        .map_err(|source| FarmError::Record { path: path.to_path_buf(), source })
}

pub(super) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), FarmError> {
    let bytes = serde_json::to_vec_pretty(value)
        .map_err(|source| FarmError::Record { path: path.to_path_buf(), source })?;
    atomic_file::write(path, &bytes).map_err(io_err(path))
}

/// A submitted job, and the unfinished jobs that write to the same output folder.
#[derive(Debug)]
pub struct Submitted {
    pub record: JobRecord,
    pub same_output: Vec<String>,
}

/// Validates the spec at `spec_path` and queues it. The spec stays where it is: the record keeps
/// its absolute path, so its relative paths still resolve against its own folder, and every stage
/// gets an absolute `--out` (`out`, else the spec's `job.output_dir`).
pub fn submit(
    queue: &Queue,
    spec_path: &Path,
    out: Option<&Path>,
    priority: i32,
    now: u64,
) -> Result<Submitted, FarmError> {
    submit_with(queue, spec_path, out, priority, now, &Overrides::none())
}

/// [`submit`] with command-line overrides of the spec (`--set`, `--preview`): the record keeps
/// them and every stage gets them, so the job is the spec as overridden (its name, folder and
/// hash included).
pub fn submit_with(
    queue: &Queue,
    spec_path: &Path,
    out: Option<&Path>,
    priority: i32,
    now: u64,
    overrides: &Overrides,
) -> Result<Submitted, FarmError> {
    let spec = crate::spec::load_file_with(spec_path, overrides)?;
    let spec_abs = fs::canonicalize(spec_path).map_err(io_err(spec_path))?;
    let spec_dir = spec_abs.parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("/"));
    let out = match out {
        Some(o) => std::path::absolute(o).map_err(io_err(o))?,
        None => spec_dir.join(&spec.job.output_dir),
    };
    let job_dir = out.join(&spec.job.name);
    let spec_hash = crate::spec::hash::content_hash(&spec);
    let mut stages = vec![];
    if spec.material.is_some() {
        stages.push(Stage::Simulate);
    }
    stages.push(Stage::Render);
    if spec.output.video {
        stages.push(Stage::Encode);
    }
    let record = JobRecord {
        format: RECORD_FORMAT,
        id: String::new(),
        name: spec.job.name.clone(),
        spec_hash,
        spec: spec_abs,
        overrides: overrides.set.iter().map(|o| o.arg().to_string()).collect(),
        preview: overrides.preview,
        needs_gpu: spec.render.backend == crate::spec::Backend::Gpu,
        simulate_needs_gpu: spec
            .simulation
            .as_ref()
            .is_some_and(|s| s.backend == crate::spec::Backend::Gpu),
        spec_dir,
        out,
        job_dir,
        frames: spec.output.frames,
        stage: stages.first().copied(),
        stages,
        remove_frames: spec.output.video && !spec.output.keep_frames,
        priority,
        submitted_ms: now,
        state: JobState::Queued,
        attempts: 0,
        not_before_ms: 0,
        last_error: None,
        updated_ms: now,
        history: vec![],
    };
    // A folder belongs to one spec: another spec's files there would be refused by every stage
    // (or, worse, interleaved with this job's), so the job is refused now, not on a worker.
    if let Some(found) = crate::job::Manifest::read(&record.job_dir.join("manifest.json"))
        .filter(|m| m.spec_hash != record.spec_hash)
    {
        let owner = format!("spec hash {}, this spec's is {}", found.spec_hash, record.spec_hash);
        return Err(FarmError::FolderOfAnotherSpec { job_dir: record.job_dir, owner });
    }
    let mut same_output = vec![];
    for id in queue.ids()? {
        if let Ok(other) = queue.read_job(&id) {
            if !other.state.is_final() && other.job_dir == record.job_dir {
                if !other.spec_hash.is_empty() && other.spec_hash != record.spec_hash {
                    let owner = format!("queued job {id}, not finished");
                    return Err(FarmError::FolderOfAnotherSpec { job_dir: record.job_dir, owner });
                }
                same_output.push(id);
            }
        }
    }
    let jobs = queue.root.join(JOBS);
    fs::create_dir_all(&jobs).map_err(io_err(&jobs))?;
    let record = queue.add(record)?;
    Ok(Submitted { record, same_output })
}

/// The `error:` lines at the end of a stage log (or its last line), for a job's last error.
pub fn log_errors(path: &Path) -> Option<String> {
    const TAIL: u64 = 16 * 1024;
    let mut f = fs::File::open(path).ok()?;
    let len = f.metadata().ok()?.len();
    f.seek(SeekFrom::Start(len.saturating_sub(TAIL))).ok()?;
    let mut bytes = vec![];
    f.read_to_end(&mut bytes).ok()?;
    let text = String::from_utf8_lossy(&bytes);
    let lines: Vec<&str> = text.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
    let errors: Vec<&str> = lines.iter().copied().filter(|l| l.starts_with("error:")).collect();
    let picked = if errors.is_empty() {
        lines.iter().rev().find(|l| !l.starts_with("openjd_")).map(|l| l.to_string())?
    } else {
        errors.join("; ")
    };
    const MAX: usize = 800;
    Some(match picked.char_indices().nth(MAX) {
        Some((i, _)) => format!("{}…", &picked[..i]),
        None => picked,
    })
}

/// The last `openjd_progress:` value in a stage log.
pub fn log_progress(path: &Path) -> Option<f64> {
    const TAIL: u64 = 4 * 1024;
    let mut f = fs::File::open(path).ok()?;
    let len = f.metadata().ok()?.len();
    f.seek(SeekFrom::Start(len.saturating_sub(TAIL))).ok()?;
    let mut bytes = vec![];
    f.read_to_end(&mut bytes).ok()?;
    String::from_utf8_lossy(&bytes)
        .lines()
        .rev()
        .find_map(|l| l.trim().strip_prefix("openjd_progress:").and_then(|v| v.trim().parse().ok()))
}

/// What `cancel` did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CancelOutcome {
    /// Nothing ran: the job is cancelled now.
    Cancelled,
    /// A stage runs: its worker stops it at its next lease renewal and ends the job cancelled.
    Requested {
        stage: Option<Stage>,
    },
    AlreadyFinished(JobState),
}

/// Cancels job `id` (or a unique prefix of it); returns its full ID and what happened.
pub fn cancel(queue: &Queue, id: &str, now: u64) -> Result<(String, CancelOutcome), FarmError> {
    let id = queue.resolve(id)?;
    let job = queue.read_job(&id)?;
    if job.state.is_final() {
        return Ok((id, CancelOutcome::AlreadyFinished(job.state)));
    }
    // The request comes first, so a worker that claims the job meanwhile sees it.
    queue.request_cancel(&id)?;
    let requested = CancelOutcome::Requested { stage: job.stage };
    let Some(_lock) = queue.try_lock(&id)? else { return Ok((id, requested)) };
    let mut job = queue.read_job(&id)?;
    let lease = queue.read_lease(&id).unwrap_or(None);
    if lease_view(lease.as_ref(), &super::sys::hostname(), now) == LeaseView::Live {
        return Ok((id, requested));
    }
    if job.state.is_final() {
        return Ok((id, CancelOutcome::AlreadyFinished(job.state)));
    }
    if job.open_run().is_some() {
        // A run of a dead worker: close it as lost.
        job.apply(StageExit::Lost, &Transition::Cancelled, None, now);
    } else {
        job.cancel(now);
    }
    queue.write_job(&job)?;
    queue.remove_lease(&id)?;
    Ok((id, CancelOutcome::Cancelled))
}

/// What `retry` did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RetryOutcome {
    /// Queued again at this stage.
    Queued(Option<Stage>),
    /// Only failed and cancelled jobs are retried.
    NotRetryable(JobState),
}

/// Queues the failed or cancelled job `id` (or a unique prefix) again, at the stage it stopped
/// at, with a fresh count of attempts; its cancel request, if any, is withdrawn. Under the job's
/// lock, as every record write; a job whose lock is held is running, so not retryable.
pub fn retry(queue: &Queue, id: &str, now: u64) -> Result<(String, RetryOutcome), FarmError> {
    let id = queue.resolve(id)?;
    let Some(_lock) = queue.try_lock(&id)? else {
        return Ok((id, RetryOutcome::NotRetryable(JobState::Running)));
    };
    let mut job = queue.read_job(&id)?;
    if !job.retry(now) {
        return Ok((id, RetryOutcome::NotRetryable(job.state)));
    }
    // The old request goes first, so no worker sees the job queued and cancelled at once.
    let cancel = queue.job_dir(&id).join(CANCEL_FILE);
    match fs::remove_file(&cancel) {
        Err(e) if e.kind() != io::ErrorKind::NotFound => return Err(io_err(&cancel)(e)),
        _ => {}
    }
    queue.write_job(&job)?;
    Ok((id, RetryOutcome::Queued(job.stage)))
}

/// Why a priority was not changed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PriorityOutcome {
    Changed {
        from: i32,
        to: i32,
    },
    /// Only a queued job's priority changes (a running stage would keep its slot anyway).
    NotQueued(JobState),
}

/// Sets the priority of the queued job `id` (or a unique prefix), under its lock.
pub fn set_priority(
    queue: &Queue,
    id: &str,
    priority: i32,
    now: u64,
) -> Result<(String, PriorityOutcome), FarmError> {
    let id = queue.resolve(id)?;
    let Some(_lock) = queue.try_lock(&id)? else {
        return Ok((id, PriorityOutcome::NotQueued(JobState::Running)));
    };
    let mut job = queue.read_job(&id)?;
    if job.state != JobState::Queued {
        return Ok((id, PriorityOutcome::NotQueued(job.state)));
    }
    let from = job.priority;
    job.priority = priority;
    job.updated_ms = now;
    queue.write_job(&job)?;
    Ok((id, PriorityOutcome::Changed { from, to: priority }))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SPEC: &str = "[job]\nname = \"j1\"\n[scene]\nbuiltin = \"ball\"\ncount = 300\n[camera]\nwidth = 32\nheight = 24\n\
        [output]\nframes = 3\nfps = 3\n";

    #[test]
    fn submit_records_absolute_paths_and_the_stages() {
        let dir = tempfile::tempdir().unwrap();
        let spec = dir.path().join("job.toml");
        fs::write(&spec, SPEC).unwrap();
        let q = Queue::create(&dir.path().join("queue")).unwrap();
        let s = submit(&q, &spec, None, 3, 1_797_290_100_000).unwrap();
        let r = &s.record;
        assert!(r.id.starts_with("20261214-231500-") && r.id.len() == 20, "{}", r.id);
        assert!(r.spec.is_absolute() && r.out.is_absolute());
        assert_eq!(r.out, fs::canonicalize(dir.path()).unwrap().join("out"));
        assert_eq!(r.stages, [Stage::Render, Stage::Encode]);
        assert!(r.remove_frames);
        assert_eq!(q.read_job(&r.id).unwrap(), *r);
        assert_eq!(q.ids().unwrap(), vec![r.id.clone()]);
        assert!(s.same_output.is_empty());
        let again = submit(&q, &spec, None, 0, 1_797_290_100_000).unwrap();
        assert_eq!(again.same_output, vec![r.id.clone()]);
        assert_ne!(again.record.id, r.id);
        assert!(q.resolve(&r.id[..5]).is_err(), "two jobs share the prefix");
        assert_eq!(q.resolve(&r.id).unwrap(), r.id);
        assert!(matches!(q.resolve("nope"), Err(FarmError::UnknownJob { .. })));
    }

    #[test]
    fn submit_with_overrides_records_them_and_the_job_they_make() {
        let dir = tempfile::tempdir().unwrap();
        let spec = dir.path().join("job.toml");
        fs::write(&spec, SPEC).unwrap();
        let q = Queue::create(&dir.path().join("queue")).unwrap();
        let plain = submit(&q, &spec, None, 0, 0).unwrap().record;
        let set = ["job.name=j2", "output.frames=5"]
            .iter()
            .map(|a| crate::spec::Override::parse(a).unwrap())
            .collect();
        let overrides = Overrides { set, preview: true };
        let r = submit_with(&q, &spec, None, 0, 0, &overrides).unwrap().record;
        assert_eq!(r.overrides, ["job.name=j2", "output.frames=5"]);
        assert!(r.preview);
        assert_eq!((r.name.as_str(), r.frames), ("j2-preview", 5));
        assert!(r.job_dir.ends_with("out/j2-preview"));
        assert_ne!(r.spec_hash, plain.spec_hash);
        // Records without them read as before, and write as before.
        assert!(plain.overrides.is_empty() && !plain.preview);
        let text = fs::read_to_string(q.job_dir(&plain.id).join(JOB_FILE)).unwrap();
        assert!(!text.contains("overrides") && !text.contains("preview"), "{text}");
    }

    #[test]
    fn an_invalid_spec_is_refused_with_its_errors() {
        let dir = tempfile::tempdir().unwrap();
        let spec = dir.path().join("job.toml");
        fs::write(&spec, SPEC.replace("frames = 3", "fram = 3")).unwrap();
        let q = Queue::create(&dir.path().join("queue")).unwrap();
        match submit(&q, &spec, None, 0, 0) {
            Err(FarmError::Spec(e)) => assert!(e.to_string().contains("fram"), "{e}"),
            other => panic!("{other:?}"),
        }
        assert!(q.ids().unwrap().is_empty());
    }

    #[test]
    fn leases_cancel_requests_and_log_summaries() {
        let dir = tempfile::tempdir().unwrap();
        let spec = dir.path().join("job.toml");
        fs::write(&spec, SPEC).unwrap();
        let q = Queue::create(&dir.path().join("queue")).unwrap();
        let id = submit(&q, &spec, None, 0, 0).unwrap().record.id;
        assert_eq!(q.read_lease(&id).unwrap(), None);
        assert!(!q.cancel_requested(&id));
        q.request_cancel(&id).unwrap();
        assert!(q.cancel_requested(&id));
        let lock = q.try_lock(&id).unwrap().unwrap();
        assert!(q.try_lock(&id).unwrap().is_none());
        drop(lock);
        q.remove_lease(&id).unwrap();
        let log = q.job_dir(&id).join(Queue::log_name(Stage::Render, 1));
        fs::write(&log, "openjd_status: render\nopenjd_progress: 33.3\nINFO x\nerror: no scene\n")
            .unwrap();
        assert_eq!(log_errors(&log).as_deref(), Some("error: no scene"));
        assert_eq!(log_progress(&log), Some(33.3));
        fs::write(&log, "INFO a\nthread panicked\nopenjd_progress: 1\n").unwrap();
        assert_eq!(log_errors(&log).as_deref(), Some("thread panicked"));
    }

    #[test]
    fn retry_requeues_a_cancelled_job_and_priority_changes_only_while_queued() {
        let dir = tempfile::tempdir().unwrap();
        let spec = dir.path().join("job.toml");
        fs::write(&spec, SPEC).unwrap();
        let q = Queue::create(&dir.path().join("queue")).unwrap();
        let a = submit(&q, &spec, None, 0, 0).unwrap().record.id;
        assert_eq!(retry(&q, &a, 1).unwrap().1, RetryOutcome::NotRetryable(JobState::Queued));
        assert_eq!(
            set_priority(&q, &a, 7, 2).unwrap().1,
            PriorityOutcome::Changed { from: 0, to: 7 }
        );
        assert_eq!(q.read_job(&a).unwrap().priority, 7);
        cancel(&q, &a, 3).unwrap();
        assert!(q.cancel_requested(&a));
        assert_eq!(
            set_priority(&q, &a, 1, 4).unwrap().1,
            PriorityOutcome::NotQueued(JobState::Cancelled)
        );
        assert_eq!(retry(&q, &a, 5).unwrap().1, RetryOutcome::Queued(Some(Stage::Render)));
        let job = q.read_job(&a).unwrap();
        assert_eq!((job.state, job.priority, job.updated_ms), (JobState::Queued, 7, 5));
        assert!(!q.cancel_requested(&a), "the old cancel request would cancel the retry");
        // A held lock means a stage runs: nothing changes.
        let lock = q.try_lock(&a).unwrap().unwrap();
        assert_eq!(
            set_priority(&q, &a, 2, 6).unwrap().1,
            PriorityOutcome::NotQueued(JobState::Running)
        );
        drop(lock);
        assert_eq!(q.read_job(&a).unwrap().priority, 7);
    }

    #[test]
    fn cancel_marks_an_idle_job_and_only_requests_a_running_one() {
        let dir = tempfile::tempdir().unwrap();
        let spec = dir.path().join("job.toml");
        fs::write(&spec, SPEC).unwrap();
        let q = Queue::create(&dir.path().join("queue")).unwrap();
        let a = submit(&q, &spec, None, 0, 0).unwrap().record.id;
        assert_eq!(cancel(&q, &a, 5).unwrap(), (a.clone(), CancelOutcome::Cancelled));
        assert_eq!(q.read_job(&a).unwrap().state, JobState::Cancelled);
        let again = cancel(&q, &a, 6).unwrap().1;
        assert_eq!(again, CancelOutcome::AlreadyFinished(JobState::Cancelled));
        // While a stage holds the lock, only the request is left.
        let b = submit(&q, &spec, None, 0, 0).unwrap().record.id;
        let lock = q.try_lock(&b).unwrap().unwrap();
        let got = cancel(&q, &b, 7).unwrap().1;
        assert_eq!(got, CancelOutcome::Requested { stage: Some(Stage::Render) });
        assert_eq!(q.read_job(&b).unwrap().state, JobState::Queued);
        assert!(q.cancel_requested(&b));
        drop(lock);
    }
}
