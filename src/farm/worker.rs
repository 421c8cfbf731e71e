//! The worker: runs queued jobs stage by stage as child processes (`physsplat simulate|render|
//! encode SPEC --out OUT`), holding each job's lock and renewing its lease while a stage runs.
//! Decisions come from `state`; this file is the process, file and tokio glue around them. It
//! also keeps the worker's registry file (`registry`) and runs the `--on-done`/`--on-fail`
//! notification commands (`notify`).

use std::collections::{HashMap, HashSet};
use std::ffi::OsString;
use std::fs::File;
use std::io::Write;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{ExitStatus, Stdio};
use std::time::Duration;

use tokio::signal::unix::{SignalKind, signal};
use tokio::sync::mpsc;
use tokio::time::Instant;

use super::notify::{self, Notification};
use super::queue::{FarmError, FileStamp, Queue, log_errors};
use super::registry::{REGISTRY_FORMAT, RunningStage, WorkerInfo, WorkerState, write_worker};
use super::state::{
    Action, ExitContext, JobRecord, JobState, Lease, OrphanAction, RECORD_FORMAT, RetryPolicy,
    Slot, Stage, StageExit, Transition, lease_view, next_action, on_exit, orphan_action,
    schedule_order,
};
use super::sys::{self, FileLock};
use super::time::{self, now_ms};

/// How a worker runs.
#[derive(Debug, Clone)]
pub struct WorkerOptions {
    pub queue: PathBuf,
    /// Simulations at once (one per GPU).
    pub sim_slots: usize,
    /// Render and encode stages at once.
    pub render_slots: usize,
    /// GPUs (`--device` indices) for render stages: one render stage per GPU at once, each
    /// told its own. Empty: render stages choose their adapter themselves.
    pub gpus: Vec<usize>,
    /// A usable GPU adapter was found when the worker started: render stages of jobs that
    /// insist on the GPU are left to other workers without one.
    pub has_gpu: bool,
    /// How often the queue folder is scanned for work.
    pub poll: Duration,
    /// Exit once no job of the queue is queued or running.
    pub once: bool,
    /// A lease not renewed for this long is taken for its worker's death.
    pub lease_ttl: Duration,
    pub renew_every: Duration,
    /// How long an orphaned stage gets to checkpoint after SIGTERM before SIGKILL.
    pub kill_grace: Duration,
    pub policy: RetryPolicy,
    /// The `physsplat` executable that runs the stages.
    pub exe: PathBuf,
    /// Global flags given to every stage before its subcommand.
    pub stage_args: Vec<OsString>,
    /// Shell command (`sh -c`) run when a job this worker runs is done ([`notify`]).
    pub on_done: Option<String>,
    /// Shell command run when a job this worker runs has failed for good.
    pub on_fail: Option<String>,
    /// A notification command still running after this long has its process group killed.
    pub notify_timeout: Duration,
}

/// What a worker did, once it exits.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WorkerReport {
    pub worker: String,
    pub stages_started: usize,
    pub stages_finished: usize,
    /// It left because of SIGTERM or SIGINT.
    pub signalled: bool,
}

/// Runs a worker until the queue is empty (`once`) or a signal asks it to stop.
pub fn run(options: WorkerOptions) -> Result<WorkerReport, FarmError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| FarmError::Runtime(format!("cannot start the async runtime: {e}")))?;
    runtime.block_on(run_async(options))
}

struct Identity {
    id: String,
    host: String,
    pid: u32,
    start: Option<u64>,
}

/// A stage this worker runs.
struct Running {
    stage: Stage,
    run: u32,
    /// Held for the whole stage; the child holds it too (it inherited the descriptor).
    lock: FileLock,
    lease: Lease,
    pgid: Option<u32>,
    log: PathBuf,
    cancel: bool,
    stop_sent: bool,
    /// Another worker took the lease over: the record is no longer ours to write.
    lost: bool,
    /// The GPU the stage was given (`--device`), from [`WorkerOptions::gpus`].
    device: Option<usize>,
}

type Exited = (String, std::io::Result<ExitStatus>);

/// How a process ended, as the records keep it.
fn exit_of(status: ExitStatus) -> StageExit {
    match (status.code(), status.signal()) {
        (Some(c), _) => StageExit::Code(c),
        (None, Some(sig)) => StageExit::Signal(sig),
        (None, None) => StageExit::Code(1),
    }
}

struct Worker {
    opts: WorkerOptions,
    queue: Queue,
    me: Identity,
    running: HashMap<String, Running>,
    /// Jobs in a final state, with their `job.json`'s modification time and length then: a
    /// final state changes only by a retry by hand (`farm::retry`), which rewrites the record.
    finished: HashMap<String, FileStamp>,
    /// Jobs whose render stage needs a GPU this worker does not have, reported once.
    waiting_for_gpu: HashSet<String>,
    /// Records that do not parse, reported once.
    unreadable: HashSet<String>,
    /// When SIGTERM was sent to an orphaned stage, per job.
    orphans: HashMap<String, u64>,
    tx: mpsc::UnboundedSender<Exited>,
    /// Notification commands that run, by the stem of their files; each sends its record back
    /// on `notified` when it ends.
    notifying: HashSet<String>,
    notified: mpsc::UnboundedSender<Notification>,
    /// What the registry file says; `Stopping` once a signal asked the worker to leave.
    state: WorkerState,
    started_ms: u64,
    /// A registry write failed and was reported; later failures are not.
    registry_warned: bool,
    report: WorkerReport,
}

/// What a scan of the queue found.
struct Scan {
    /// No job is queued or running.
    idle: bool,
    /// The earliest retry that waits for its backoff.
    wake_at_ms: Option<u64>,
}

fn ms(d: Duration) -> u64 {
    d.as_millis().min(u128::from(u64::MAX)) as u64
}

async fn run_async(opts: WorkerOptions) -> Result<WorkerReport, FarmError> {
    let queue = Queue::create(&opts.queue)?;
    queue.remove_partial_jobs();
    let pid = std::process::id();
    let host = sys::hostname();
    let id = format!("{host}-{pid}-{}", time::random_suffix(u64::from(pid)));
    let me = Identity { id: id.clone(), host, pid, start: sys::process_start(pid) };
    let (tx, mut rx) = mpsc::unbounded_channel::<Exited>();
    let (notified, mut notified_rx) = mpsc::unbounded_channel::<Notification>();
    let signals = |kind: SignalKind| {
        signal(kind).map_err(|e| FarmError::Runtime(format!("cannot listen for signals: {e}")))
    };
    let mut term = signals(SignalKind::terminate())?;
    let mut int = signals(SignalKind::interrupt())?;
    let mut w = Worker {
        opts,
        queue,
        me,
        running: HashMap::new(),
        finished: HashMap::new(),
        unreadable: HashSet::new(),
        waiting_for_gpu: HashSet::new(),
        orphans: HashMap::new(),
        tx,
        notifying: HashSet::new(),
        notified,
        state: WorkerState::Running,
        started_ms: now_ms(),
        registry_warned: false,
        report: WorkerReport { worker: id, ..Default::default() },
    };
    tracing::info!(
        "worker {} on {} ({} simulate slot(s), {} render slot(s))",
        w.me.id,
        w.queue.root().display(),
        w.opts.sim_slots,
        w.opts.render_slots
    );
    w.announce();
    let mut next_scan = Instant::now();
    let mut next_renew = Instant::now() + w.opts.renew_every;
    loop {
        let now = Instant::now();
        if now >= next_renew {
            w.renew();
            w.announce();
            next_renew = now + w.opts.renew_every;
        }
        if !w.stopping() && now >= next_scan {
            let started = w.report.stages_started;
            let scan = w.scan();
            if w.report.stages_started != started {
                w.announce();
            }
            next_scan = now + w.opts.poll;
            if let Some(at) = scan.wake_at_ms {
                let wait = Duration::from_millis(at.saturating_sub(now_ms()));
                next_scan = next_scan.min(now + wait);
            }
            if w.opts.once && scan.idle && w.running.is_empty() && w.notifying.is_empty() {
                tracing::info!("the queue is empty");
                break;
            }
        }
        if w.stopping() && w.running.is_empty() && w.notifying.is_empty() {
            break;
        }
        let deadline = if w.stopping() { next_renew } else { next_scan.min(next_renew) };
        tokio::select! {
            Some((job, status)) = rx.recv() => {
                w.finish(&job, status);
                w.announce();
                // A slot is free: look for work at once.
                next_scan = Instant::now();
            }
            Some(n) = notified_rx.recv() => {
                w.notification_ended(n);
                // With `--once`, the last one may be all the worker waited for.
                next_scan = Instant::now();
            }
            _ = term.recv() => if w.on_signal("SIGTERM") { break },
            _ = int.recv() => if w.on_signal("SIGINT") { break },
            () = tokio::time::sleep_until(deadline) => {}
        }
    }
    w.state = WorkerState::Stopped;
    w.announce();
    tracing::info!(
        "worker {} leaves: {} stage run(s) started, {} finished",
        w.me.id,
        w.report.stages_started,
        w.report.stages_finished
    );
    Ok(w.report)
}

impl Worker {
    fn slots(&self, slot: Slot) -> usize {
        match slot {
            Slot::Sim => self.opts.sim_slots,
            Slot::Render => self.opts.render_slots,
        }
    }

    fn free(&self, slot: Slot) -> bool {
        let used = self.running.values().filter(|r| r.stage.slot() == slot).count();
        used < self.slots(slot)
    }

    /// Whether `stage` can start now: a free slot, and for a render stage on a worker with
    /// GPUs, a GPU no running stage holds.
    fn free_for(&self, stage: Stage) -> bool {
        self.free(stage.slot())
            && (stage != Stage::Render || self.opts.gpus.is_empty() || self.free_gpu().is_some())
    }

    /// The first listed GPU that no running stage holds.
    fn free_gpu(&self) -> Option<usize> {
        self.opts.gpus.iter().copied().find(|g| self.running.values().all(|r| r.device != Some(*g)))
    }

    /// A signal asked the worker to leave: it starts no stage and waits for its running ones.
    fn stopping(&self) -> bool {
        self.state == WorkerState::Stopping
    }

    /// Remembers that job `id` is final, so scans skip it until its record changes.
    fn mark_finished(&mut self, id: &str) {
        let stamp = self.queue.job_file_stamp(id);
        self.finished.insert(id.to_string(), stamp);
    }

    /// Reads every unfinished job, recovers lost stages, stops orphans and fills free slots,
    /// highest priority first, then oldest.
    fn scan(&mut self) -> Scan {
        let ids = match self.queue.ids() {
            Ok(ids) => ids,
            Err(e) => {
                tracing::warn!("cannot read the queue: {e}");
                return Scan { idle: false, wake_at_ms: None };
            }
        };
        let mut pending = 0usize;
        let mut candidates = vec![];
        for id in ids {
            if self.unreadable.contains(&id) {
                continue;
            }
            if let Some(seen) = self.finished.get(&id) {
                if *seen == self.queue.job_file_stamp(&id) {
                    continue;
                }
                self.finished.remove(&id);
            }
            pending += 1;
            if self.running.contains_key(&id) {
                continue;
            }
            match self.queue.read_job(&id) {
                Ok(job) if job.state.is_final() => {
                    pending -= 1;
                    // A worker killed between writing the final record and removing the lease
                    // leaves the lease behind; under the lock it is stale.
                    if matches!(self.queue.read_lease(&id), Ok(Some(_)))
                        && let Ok(Some(_lock)) = self.queue.try_lock(&id)
                    {
                        let _ = self.queue.remove_lease(&id);
                    }
                    self.mark_finished(&id);
                }
                Ok(job) => candidates.push(job),
                Err(e @ FarmError::Record { .. }) => {
                    tracing::error!("job {id} is skipped: {e}");
                    pending -= 1;
                    self.unreadable.insert(id);
                }
                // A passing I/O problem (a network file system): try again next time.
                Err(e) => tracing::warn!("job {id}: {e}"),
            }
        }
        candidates.sort_by(schedule_order);
        let now = now_ms();
        let mut wake_at_ms: Option<u64> = None;
        let mut wake = |t: u64| wake_at_ms = Some(wake_at_ms.map_or(t, |w| w.min(t)));
        for job in candidates {
            if job.state == JobState::Queued {
                let cancel = self.queue.cancel_requested(&job.id);
                if job.not_before_ms > now && !cancel {
                    wake(job.not_before_ms);
                    continue;
                }
                let gpu_only = match job.stage {
                    Some(Stage::Render) => job.needs_gpu.then_some("renders"),
                    Some(Stage::Simulate) => job.simulate_needs_gpu.then_some("simulates"),
                    _ => None,
                };
                if let Some(what) = gpu_only.filter(|_| !self.opts.has_gpu) {
                    // Left for a worker with a GPU; not pending here, so `--once` can end.
                    if self.waiting_for_gpu.insert(job.id.clone()) {
                        tracing::info!(
                            "job {} ({}) {what} on the GPU only; this worker has none, so it is left for another",
                            job.id,
                            job.name
                        );
                    }
                    pending -= 1;
                    continue;
                }
                let slot_free = job.stage.is_some_and(|s| self.free_for(s));
                if !slot_free && !cancel {
                    continue;
                }
            }
            match self.queue.try_lock(&job.id) {
                Ok(Some(lock)) => {
                    self.orphans.remove(&job.id);
                    if let Some(t) = self.with_lock(&job.id, lock) {
                        wake(t);
                    }
                }
                Ok(None) if job.state == JobState::Running => self.check_orphan(&job),
                Ok(None) => {}
                Err(e) => tracing::warn!("job {}: {e}", job.id),
            }
        }
        Scan { idle: pending == 0, wake_at_ms }
    }

    /// Acts on a job whose lock this worker just took; returns when to look again for a retry.
    fn with_lock(&mut self, id: &str, lock: FileLock) -> Option<u64> {
        let mut job = match self.queue.read_job(id) {
            Ok(j) => j,
            Err(e) => {
                tracing::warn!("job {id}: {e}");
                return None;
            }
        };
        let mut lease = self.queue.read_lease(id).unwrap_or_else(|e| {
            tracing::warn!("job {id}: ignoring its lease: {e}");
            None
        });
        loop {
            let now = now_ms();
            let cancel = self.queue.cancel_requested(id);
            let view = lease_view(lease.as_ref(), &self.me.host, now);
            match next_action(&job, view, cancel, now) {
                Action::Idle => {
                    if job.state.is_final() {
                        self.mark_finished(id);
                    }
                    return None;
                }
                Action::Busy => return None,
                Action::Recover => {
                    let stage = job.stage?;
                    let run = job.open_run().map_or(0, |r| r.run);
                    let ctx = ExitContext { cancel_requested: cancel, stop_requested: false };
                    let t = on_exit(&job, stage, StageExit::Lost, ctx, &self.opts.policy, now);
                    job.apply(StageExit::Lost, &t, None, now);
                    tracing::warn!(
                        "job {id} ({}): {stage} run {run} was lost with its worker; {}",
                        job.name,
                        if t == Transition::Cancelled { "cancelled" } else { "queued again" }
                    );
                    if let Err(e) = self.queue.write_job(&job) {
                        tracing::warn!("job {id}: {e}");
                        return None;
                    }
                    let _ = self.queue.remove_lease(id);
                    lease = None;
                }
                Action::Cancel => {
                    job.cancel(now);
                    if let Err(e) = self.queue.write_job(&job) {
                        tracing::warn!("job {id}: {e}");
                        return None;
                    }
                    let _ = self.queue.remove_lease(id);
                    tracing::info!("job {id} ({}): cancelled", job.name);
                    self.mark_finished(id);
                    return None;
                }
                Action::Wait { until_ms } => return Some(until_ms),
                Action::Start(stage) => {
                    if self.free_for(stage) {
                        self.start(job, stage, lock);
                    }
                    return None;
                }
            }
        }
    }

    /// Records the start of `stage`, writes the lease and spawns the stage process.
    fn start(&mut self, mut job: JobRecord, stage: Stage, lock: FileLock) {
        let id = job.id.clone();
        let run = job.next_run(stage);
        let log_name = Queue::log_name(stage, run);
        let log = self.queue.job_dir(&id).join(&log_name);
        let now = now_ms();
        let mut lease = Lease {
            format: RECORD_FORMAT,
            worker: self.me.id.clone(),
            host: self.me.host.clone(),
            worker_pid: self.me.pid,
            worker_start: self.me.start,
            stage,
            run,
            child_pid: None,
            child_start: None,
            acquired_ms: now,
            renewed_ms: now,
            expires_ms: now + ms(self.opts.lease_ttl),
        };
        // Lease first: a crash after it leaves a lease that runs out, never a run without one.
        if let Err(e) = self.queue.write_lease(&id, &lease) {
            tracing::warn!("job {id}: {e}");
            return;
        }
        job.start(stage, run, &self.me.id, &self.me.host, log_name, now);
        if let Err(e) = self.queue.write_job(&job) {
            tracing::warn!("job {id}: {e}");
            let _ = self.queue.remove_lease(&id);
            return;
        }
        // Both stages that can run on a GPU get one of the listed ones that no stage holds.
        let device =
            if matches!(stage, Stage::Render | Stage::Simulate) { self.free_gpu() } else { None };
        let child = match self.spawn(&job, stage, run, device, &lock, &log) {
            Ok(c) => c,
            Err(e) => {
                let now = now_ms();
                let exit = StageExit::SpawnFailed;
                let t = on_exit(&job, stage, exit, ExitContext::default(), &self.opts.policy, now);
                let detail = format!("cannot start `{}`: {e}", self.opts.exe.display());
                tracing::error!("job {id}: {detail}");
                job.apply(exit, &t, Some(&detail), now);
                if self.queue.write_job(&job).is_ok() {
                    let _ = self.queue.remove_lease(&id);
                    if job.state.is_final() {
                        self.mark_finished(&id);
                        self.notify(&job);
                    }
                }
                return;
            }
        };
        let pgid = child.id();
        lease.child_pid = pgid;
        lease.child_start = pgid.and_then(sys::process_start);
        if let Err(e) = self.queue.write_lease(&id, &lease) {
            tracing::warn!("job {id}: {e}");
        }
        tracing::info!(
            "job {id} ({}): {stage} run {run} started (pid {})",
            job.name,
            pgid.map_or_else(|| "?".to_string(), |p| p.to_string())
        );
        let tx = self.tx.clone();
        let key = id.clone();
        let mut child = child;
        tokio::spawn(async move {
            let status = child.wait().await;
            let _ = tx.send((key, status));
        });
        self.report.stages_started += 1;
        self.running.insert(
            id,
            Running {
                stage,
                run,
                lock,
                lease,
                pgid,
                log,
                cancel: false,
                stop_sent: false,
                lost: false,
                device,
            },
        );
    }

    fn spawn(
        &self,
        job: &JobRecord,
        stage: Stage,
        run: u32,
        device: Option<usize>,
        lock: &FileLock,
        log: &std::path::Path,
    ) -> std::io::Result<tokio::process::Child> {
        let mut out = File::create(log)?;
        writeln!(
            out,
            "physsplat worker {}: job {} {stage} run {run}, {}",
            self.me.id,
            job.id,
            time::format_utc(now_ms())
        )?;
        let err = out.try_clone()?;
        let mut cmd = std::process::Command::new(&self.opts.exe);
        cmd.args(&self.opts.stage_args)
            .args(["--progress", "openjd", stage.command()])
            .arg(&job.spec)
            .args(job.overrides.iter().flat_map(|o| ["--set", o.as_str()]))
            .args(job.preview.then_some("--preview"))
            .args(device.into_iter().flat_map(|d| ["--device".to_string(), d.to_string()]))
            .arg("--out")
            .arg(&job.out)
            .env("PHYSSPLAT_FARM_JOB", &job.id)
            .env("PHYSSPLAT_FARM_LOCK_FD", lock.raw_fd().to_string())
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            // Its own group: a terminal's Ctrl-C reaches only the worker, which forwards SIGTERM,
            // and signals reach the stage's own children (ffmpeg) too.
            .process_group(0);
        // The stage holds the job's lock for as long as it lives, even if this worker dies.
        sys::inherit_fd(&mut cmd, lock.raw_fd());
        tokio::process::Command::from(cmd).spawn()
    }

    /// Records how a stage ended and lets go of its job.
    fn finish(&mut self, id: &str, status: std::io::Result<ExitStatus>) {
        let Some(r) = self.running.remove(id) else { return };
        self.report.stages_finished += 1;
        let exit = match status {
            Ok(s) => exit_of(s),
            Err(e) => {
                tracing::warn!("job {id}: cannot wait for its {}: {e}", r.stage);
                StageExit::Lost
            }
        };
        if r.lost {
            tracing::warn!("job {id}: {} ended ({exit}) after its lease was taken over", r.stage);
            return;
        }
        let mut job = match self.queue.read_job(id) {
            Ok(j) => j,
            Err(e) => {
                // The lease is kept: it runs out and the next scan recovers the run.
                tracing::warn!("job {id}: {e}");
                return;
            }
        };
        let now = now_ms();
        let ctx = ExitContext {
            cancel_requested: r.cancel || self.queue.cancel_requested(id),
            stop_requested: r.stop_sent,
        };
        let t = on_exit(&job, r.stage, exit, ctx, &self.opts.policy, now);
        let detail = matches!(t, Transition::Retry { .. } | Transition::Failed { .. }).then(|| {
            match log_errors(&r.log) {
                Some(e) => format!("{e} (log: {})", r.log.display()),
                None => format!("see {}", r.log.display()),
            }
        });
        job.apply(exit, &t, detail.as_deref(), now);
        if let Err(e) = self.queue.write_job(&job) {
            tracing::warn!("job {id}: {e}");
            return;
        }
        // The lease goes before the lock, so a lease seen under the lock is always stale.
        let _ = self.queue.remove_lease(id);
        drop(r.lock);
        let what = match &t {
            Transition::Next(next) => format!("{next} queued"),
            Transition::Done => "job done".to_string(),
            Transition::Retry { reason, .. } | Transition::Failed { reason, .. } => reason.clone(),
            Transition::Requeued => "queued again".to_string(),
            Transition::Cancelled => "job cancelled".to_string(),
        };
        tracing::info!("job {id} ({}): {} run {} {exit}: {what}", job.name, r.stage, r.run);
        if job.state == JobState::Done && job.remove_frames {
            let frames = job.job_dir.join("frames");
            if let Err(e) = std::fs::remove_dir_all(&frames) {
                tracing::warn!("job {id}: cannot remove `{}`: {e}", frames.display());
            }
        }
        if job.state.is_final() {
            self.mark_finished(id);
            self.notify(&job);
        }
    }

    /// Runs the notification command for `job`, which has just reached a final state, if the
    /// worker has one for that state: `sh -c CMD` in its own process group, its output in
    /// `notifications/<stem>.log`, its record beside it. Its end comes back on `notified`.
    fn notify(&mut self, job: &JobRecord) {
        let Some(command) = notify::command_for(
            job.state,
            self.opts.on_done.as_deref(),
            self.opts.on_fail.as_deref(),
        ) else {
            return;
        };
        let id = &job.id;
        let mut n = Notification::new(job, command, &self.me.id, now_ms());
        if let Err(e) = notify::write_notification(&self.queue, &n) {
            tracing::warn!("job {id}: cannot record its notification: {e}");
        }
        let log = self.queue.notifications_dir().join(&n.log);
        // Without its log the command still runs: the notification matters more than its output.
        let (out, err) = match File::create(&log).and_then(|f| Ok((f.try_clone()?, f))) {
            Ok((o, e)) => (Stdio::from(o), Stdio::from(e)),
            Err(e) => {
                tracing::warn!("job {id}: cannot create `{}`: {e}", log.display());
                (Stdio::null(), Stdio::null())
            }
        };
        let mut cmd = std::process::Command::new("sh");
        cmd.arg("-c")
            .arg(command)
            .envs(notify::job_env(&self.queue, job))
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            // Its own group: the timeout kills what it started too, and a terminal's Ctrl-C
            // reaches only the worker.
            .process_group(0);
        let mut child = match tokio::process::Command::from(cmd).spawn() {
            Ok(c) => c,
            Err(e) => {
                tracing::warn!("job {id}: cannot start its notification `{command}`: {e}");
                n.ended_ms = Some(now_ms());
                n.exit = Some(StageExit::SpawnFailed);
                if let Err(e) = notify::write_notification(&self.queue, &n) {
                    tracing::warn!("job {id}: cannot record its notification: {e}");
                }
                return;
            }
        };
        tracing::info!("job {id} ({}) {}: running `{command}`", job.name, job.state);
        self.notifying.insert(n.stem());
        let pgid = child.id();
        let timeout = self.opts.notify_timeout;
        let tx = self.notified.clone();
        tokio::spawn(async move {
            let (status, timed_out) = match tokio::time::timeout(timeout, child.wait()).await {
                Ok(status) => (status, false),
                Err(_) => {
                    if let Some(p) = pgid {
                        let _ = sys::signal_group(p, sys::SIGKILL);
                    }
                    (child.wait().await, true)
                }
            };
            n.ended_ms = Some(now_ms());
            n.exit = status.ok().map(exit_of);
            n.timed_out = timed_out;
            let _ = tx.send(n);
        });
    }

    /// A notification command ended: rewrites its record.
    fn notification_ended(&mut self, n: Notification) {
        self.notifying.remove(&n.stem());
        if let Err(e) = notify::write_notification(&self.queue, &n) {
            tracing::warn!("job {}: cannot record its notification: {e}", n.job);
        }
        let how = n.exit.map_or_else(|| "ended".to_string(), |e| e.to_string());
        let log = self.queue.notifications_dir().join(&n.log);
        if n.timed_out {
            tracing::warn!(
                "job {}: notification `{}` ran past {:?} and was killed (log: {})",
                n.job,
                n.command,
                self.opts.notify_timeout,
                log.display()
            );
        } else if n.exit == Some(StageExit::Code(0)) {
            tracing::info!("job {}: notification `{}` {how}", n.job, n.command);
        } else {
            tracing::warn!(
                "job {}: notification `{}` {how} (log: {})",
                n.job,
                n.command,
                log.display()
            );
        }
    }

    /// Writes this worker's registry file; a failure is reported once and never stops the worker.
    fn announce(&mut self) {
        let mut running: Vec<RunningStage> = self
            .running
            .iter()
            .map(|(job, r)| RunningStage {
                job: job.clone(),
                stage: r.stage,
                run: r.run,
                started_ms: r.lease.acquired_ms,
                device: r.device,
            })
            .collect();
        running.sort_by(|a, b| a.job.cmp(&b.job));
        let info = WorkerInfo {
            format: REGISTRY_FORMAT,
            id: self.me.id.clone(),
            host: self.me.host.clone(),
            pid: self.me.pid,
            started_ms: self.started_ms,
            heartbeat_ms: now_ms(),
            ttl_ms: ms(self.opts.lease_ttl),
            sim_slots: u32::try_from(self.opts.sim_slots).unwrap_or(u32::MAX),
            render_slots: u32::try_from(self.opts.render_slots).unwrap_or(u32::MAX),
            gpus: self.opts.gpus.clone(),
            has_gpu: self.opts.has_gpu,
            state: self.state,
            running,
        };
        match write_worker(&self.queue, &info) {
            Ok(()) => {}
            Err(e) if !self.registry_warned => {
                self.registry_warned = true;
                tracing::warn!(
                    "cannot write this worker's registry file (the worker runs on; further failures are not reported): {e}"
                );
            }
            Err(e) => tracing::debug!("registry: {e}"),
        }
    }

    /// Renews the leases of running stages and passes cancel requests on to them.
    fn renew(&mut self) {
        let now = now_ms();
        let ttl = ms(self.opts.lease_ttl);
        for (id, r) in &mut self.running {
            if r.lost {
                continue;
            }
            if let Ok(Some(l)) = self.queue.read_lease(id) {
                if l.worker != self.me.id {
                    // Only possible where locks do not reach across hosts: yield to the new owner.
                    tracing::error!(
                        "job {id}: worker {} took the lease of {} over; killing our run",
                        l.worker,
                        r.stage
                    );
                    r.lost = true;
                    if let Some(p) = r.pgid {
                        let _ = sys::signal_group(p, sys::SIGKILL);
                    }
                    continue;
                }
            }
            r.lease.renewed_ms = now;
            r.lease.expires_ms = now + ttl;
            if let Err(e) = self.queue.write_lease(id, &r.lease) {
                tracing::warn!("job {id}: cannot renew the lease: {e}");
            }
            if !r.cancel && self.queue.cancel_requested(id) {
                r.cancel = true;
                tracing::info!("job {id}: cancel requested; stopping its {}", r.stage);
                if let Some(p) = r.pgid {
                    let _ = sys::signal_group(p, sys::SIGTERM);
                }
            }
        }
    }

    /// A stage of a dead worker of this host still holds the job's lock: stop it, so that a new
    /// run does not wait for it (or, if it cannot be identified, leave the lock to guard it).
    fn check_orphan(&mut self, job: &JobRecord) {
        let Ok(Some(lease)) = self.queue.read_lease(&job.id) else { return };
        let now = now_ms();
        let owner_alive =
            lease.host == self.me.host && sys::process_alive(lease.worker_pid, lease.worker_start);
        let sent = self.orphans.get(&job.id).copied();
        let grace = ms(self.opts.kill_grace);
        let action =
            orphan_action(&lease, &self.me.host, &self.me.id, owner_alive, sent, grace, now);
        let Some(pid) = lease.child_pid else { return };
        let signal = match action {
            OrphanAction::Leave => return,
            OrphanAction::Term => sys::SIGTERM,
            OrphanAction::Kill => sys::SIGKILL,
        };
        if !sys::group_is(pid, lease.child_start) {
            return;
        }
        tracing::warn!(
            "job {} ({}): {} run {} (process group {pid}) outlived its worker {}; sending {}",
            job.id,
            job.name,
            lease.stage,
            lease.run,
            lease.worker,
            if signal == sys::SIGTERM { "SIGTERM" } else { "SIGKILL" }
        );
        let _ = sys::signal_group(pid, signal);
        if action == OrphanAction::Term {
            self.orphans.insert(job.id.clone(), now);
        }
    }

    /// SIGTERM or SIGINT: forward SIGTERM to every stage and leave once they ended. A second one
    /// leaves at once; the stages' leases then run out and another worker recovers them.
    fn on_signal(&mut self, name: &str) -> bool {
        self.report.signalled = true;
        if self.stopping() {
            tracing::warn!("second {name}: leaving without waiting for the stages");
            return true;
        }
        self.state = WorkerState::Stopping;
        self.announce();
        tracing::info!(
            "{name}: asking {} running stage(s) to checkpoint and stop",
            self.running.len()
        );
        if !self.notifying.is_empty() {
            tracing::info!(
                "waiting for {} notification command(s) to end (at most {:?})",
                self.notifying.len(),
                self.opts.notify_timeout
            );
        }
        for r in self.running.values_mut() {
            r.stop_sent = true;
            if let Some(p) = r.pgid {
                let _ = sys::signal_group(p, sys::SIGTERM);
            }
        }
        false
    }
}
