//! The scheduler's state machine, free of processes, files and clocks: what a job record says,
//! what to do with a job now (`next_action`), and where a stage's exit takes it (`on_exit`, then
//! `JobRecord::apply`). Every time is passed in as milliseconds since the Unix epoch.

use std::fmt;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// Version of the `job.json` and `lease.json` layouts.
pub const RECORD_FORMAT: u32 = 1;

pub use crate::job::Stage;

impl Stage {
    /// Which kind of worker slot the stage occupies.
    pub fn slot(self) -> Slot {
        match self {
            Stage::Simulate => Slot::Sim,
            Stage::Render | Stage::Encode => Slot::Render,
        }
    }
}

/// Worker slots: simulations (one per GPU) and render/encode work.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Slot {
    Sim,
    Render,
}

/// Where a job is. `Running` always has a current stage; final states change only by a retry
/// by hand ([`JobRecord::retry`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    Queued,
    Running,
    Done,
    Failed,
    Cancelled,
}

impl JobState {
    pub fn is_final(self) -> bool {
        matches!(self, JobState::Done | JobState::Failed | JobState::Cancelled)
    }

    pub fn name(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running => "running",
            JobState::Done => "done",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
    }
}

impl fmt::Display for JobState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// How a stage process ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StageExit {
    /// It exited with this code.
    Code(i32),
    /// A signal ended it.
    Signal(i32),
    /// Its worker died, so nobody saw it end.
    Lost,
    /// It could not be started at all.
    SpawnFailed,
}

impl fmt::Display for StageExit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StageExit::Code(c) => write!(f, "exit {c}"),
            StageExit::Signal(s) => write!(f, "signal {s}"),
            StageExit::Lost => f.write_str("lost with its worker"),
            StageExit::SpawnFailed => f.write_str("could not be started"),
        }
    }
}

/// What the exit codes of `reference/checkpoints-and-farm.md` mean, for messages.
pub fn exit_meaning(code: i32) -> &'static str {
    match code {
        0 => "done",
        1 => "failed, worth retrying",
        2 => "invalid job spec",
        3 => "bad input data",
        4 => "the simulation went unstable",
        75 => "interrupted after a checkpoint",
        76 => "GPU error",
        _ => "unexpected exit code",
    }
}

/// What the scheduler made of a run, in the job's history.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The stage succeeded and the next one was queued.
    Next,
    /// The stage succeeded and was the last.
    Done,
    /// Failed; queued again after a backoff.
    Retry,
    /// Failed for good.
    Failed,
    /// Interrupted or lost; queued again without counting an attempt.
    Requeued,
    /// Ended because the job was cancelled.
    Cancelled,
}

/// One run of one stage, as the job's history keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    pub stage: Stage,
    /// 1, 2, … per stage; names the log `logs/<stage>-<run>.log`.
    pub run: u32,
    pub worker: String,
    pub host: String,
    pub started_ms: u64,
    /// When the run was seen to end; for a lost run, when its lock was found free (no later than
    /// the process really ended, since the process held the lock while it lived).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ended_ms: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exit: Option<StageExit>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outcome: Option<Outcome>,
    /// The log, relative to the job's queue folder.
    pub log: String,
}

/// `job.json`: everything the scheduler knows about a job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobRecord {
    pub format: u32,
    pub id: String,
    /// `job.name` of the spec.
    pub name: String,
    /// The spec's content hash when it was submitted: the identity that owns `job_dir` (empty in
    /// records written before it was kept).
    #[serde(default)]
    pub spec_hash: String,
    /// Absolute path of the spec, which stays where it was submitted from.
    pub spec: PathBuf,
    /// `--set` overrides (`key.path=value`) of the spec, given to every stage as they were
    /// given at submit (a sweep's values and job name among them).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub overrides: Vec<String>,
    /// `--preview`, given to every stage after the overrides.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub preview: bool,
    /// The spec insists on the GPU for rendering (`render.backend = "gpu"`): only a worker with
    /// a usable adapter takes its render stage.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub needs_gpu: bool,
    /// The spec insists on the GPU for simulating (`simulation.backend = "gpu"`): only a worker
    /// with a usable adapter takes its simulate stage.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub simulate_needs_gpu: bool,
    /// The spec's folder: its relative paths resolve against it.
    pub spec_dir: PathBuf,
    /// Absolute folder given to every stage as `--out`.
    pub out: PathBuf,
    /// `out/<name>`, where the stages write.
    pub job_dir: PathBuf,
    pub frames: u32,
    /// The stages to run, in order, fixed at submit time.
    pub stages: Vec<Stage>,
    /// Remove `frames/` once the job is done, as `run` does without `keep_frames`.
    pub remove_frames: bool,
    pub priority: i32,
    pub submitted_ms: u64,
    pub state: JobState,
    /// The stage running or to run next; none once done.
    pub stage: Option<Stage>,
    /// Failed runs of the current stage that counted.
    pub attempts: u32,
    /// A retry waits until this time.
    pub not_before_ms: u64,
    pub last_error: Option<String>,
    pub updated_ms: u64,
    pub history: Vec<RunRecord>,
}

impl JobRecord {
    /// The stage after `stage`, if any.
    pub fn stage_after(&self, stage: Stage) -> Option<Stage> {
        let i = self.stages.iter().position(|&s| s == stage)?;
        self.stages.get(i + 1).copied()
    }

    /// The number the next run of `stage` gets.
    pub fn next_run(&self, stage: Stage) -> u32 {
        self.history.iter().filter(|r| r.stage == stage).map(|r| r.run).max().unwrap_or(0) + 1
    }

    /// The run in progress, if the record says one is.
    pub fn open_run(&self) -> Option<&RunRecord> {
        self.history.last().filter(|r| r.ended_ms.is_none())
    }

    /// Records that `stage` starts as run `run` on `worker`.
    pub fn start(
        &mut self,
        stage: Stage,
        run: u32,
        worker: &str,
        host: &str,
        log: String,
        now: u64,
    ) {
        self.state = JobState::Running;
        self.stage = Some(stage);
        self.updated_ms = now;
        self.history.push(RunRecord {
            stage,
            run,
            worker: worker.to_string(),
            host: host.to_string(),
            started_ms: now,
            ended_ms: None,
            exit: None,
            outcome: None,
            log,
        });
    }

    /// Applies a transition after the open run ended with `exit`. `detail` (the stage's own error
    /// lines) is added to the error a failure leaves.
    pub fn apply(
        &mut self,
        exit: StageExit,
        transition: &Transition,
        detail: Option<&str>,
        now: u64,
    ) {
        let outcome = transition.outcome();
        if let Some(r) = self.history.last_mut().filter(|r| r.ended_ms.is_none()) {
            r.ended_ms = Some(now);
            r.exit = Some(exit);
            r.outcome = Some(outcome);
        }
        self.updated_ms = now;
        let with_detail = |reason: &str| match detail {
            Some(d) if !d.is_empty() => format!("{reason}: {d}"),
            _ => reason.to_string(),
        };
        match transition {
            Transition::Next(next) => {
                self.state = JobState::Queued;
                self.stage = Some(*next);
                self.attempts = 0;
                self.not_before_ms = 0;
                self.last_error = None;
            }
            Transition::Done => {
                self.state = JobState::Done;
                self.stage = None;
                self.attempts = 0;
                self.last_error = None;
            }
            Transition::Retry { attempts, not_before_ms, reason } => {
                self.state = JobState::Queued;
                self.attempts = *attempts;
                self.not_before_ms = *not_before_ms;
                self.last_error = Some(with_detail(reason));
            }
            Transition::Failed { attempts, reason } => {
                self.state = JobState::Failed;
                self.attempts = *attempts;
                self.last_error = Some(with_detail(reason));
            }
            Transition::Requeued => {
                self.state = JobState::Queued;
                self.not_before_ms = 0;
            }
            Transition::Cancelled => {
                self.state = JobState::Cancelled;
                self.last_error = Some("cancelled".to_string());
            }
        }
    }

    /// Cancels a job that runs nothing.
    pub fn cancel(&mut self, now: u64) {
        self.state = JobState::Cancelled;
        self.updated_ms = now;
        self.last_error = Some("cancelled".to_string());
    }

    /// Queues a failed or cancelled job again, by hand (`physsplat retry`, the dashboard): from
    /// the stage it stopped at (its first stage if it never started one), with a fresh count of
    /// attempts. The only way out of a final state; a done job stays done. Returns whether it
    /// changed anything.
    pub fn retry(&mut self, now: u64) -> bool {
        if !matches!(self.state, JobState::Failed | JobState::Cancelled) {
            return false;
        }
        self.state = JobState::Queued;
        if self.stage.is_none() {
            self.stage = self.stages.first().copied();
        }
        self.attempts = 0;
        self.not_before_ms = 0;
        self.last_error = None;
        self.updated_ms = now;
        true
    }
}

/// Retries of transient failures (exit 1, exit 76, unexpected ends).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RetryPolicy {
    /// Runs of one stage that may fail before the job fails.
    pub max_attempts: u32,
    /// The wait after the first failure; it doubles with each further one.
    pub backoff_base_ms: u64,
    pub backoff_max_ms: u64,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        Self { max_attempts: 5, backoff_base_ms: 2_000, backoff_max_ms: 300_000 }
    }
}

impl RetryPolicy {
    /// The wait after `failures` counted failures (1 → base, 2 → 2·base, … up to the cap).
    pub fn backoff_ms(&self, failures: u32) -> u64 {
        let doublings = failures.saturating_sub(1).min(40);
        self.backoff_base_ms.saturating_mul(1u64 << doublings).min(self.backoff_max_ms)
    }
}

/// `lease.json`: who runs a job's stage, renewed while it runs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Lease {
    pub format: u32,
    pub worker: String,
    pub host: String,
    pub worker_pid: u32,
    /// The worker's start time (clock ticks since boot, Linux), so a reused pid is not taken for it.
    pub worker_start: Option<u64>,
    pub stage: Stage,
    pub run: u32,
    /// The stage process, leader of its own process group.
    pub child_pid: Option<u32>,
    pub child_start: Option<u64>,
    pub acquired_ms: u64,
    pub renewed_ms: u64,
    pub expires_ms: u64,
}

impl Lease {
    pub fn expired(&self, now: u64) -> bool {
        now >= self.expires_ms
    }
}

/// A lease as seen by a worker that holds the job's lock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LeaseView {
    /// No lease file.
    None,
    /// Unexpired and from another host: that host may run the stage on a file system whose locks
    /// do not reach across machines, so keep off.
    Live,
    /// Expired, or from this host (where holding the lock proves its owner runs nothing).
    Void,
}

/// How to read a lease found while holding the job's lock.
pub fn lease_view(lease: Option<&Lease>, host: &str, now: u64) -> LeaseView {
    match lease {
        None => LeaseView::None,
        Some(l) if l.host == host || l.expired(now) => LeaseView::Void,
        Some(_) => LeaseView::Live,
    }
}

/// What to do with a job, decided while holding its lock.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Action {
    /// Finished: nothing to do, ever.
    Idle,
    /// Another host holds a live lease.
    Busy,
    /// The record says a stage runs, but nobody runs it: close the run as lost and requeue.
    Recover,
    /// Queued and cancelled: mark it so.
    Cancel,
    /// A retry in backoff.
    Wait {
        until_ms: u64,
    },
    Start(Stage),
}

/// The next action for a job whose lock this worker holds.
pub fn next_action(job: &JobRecord, lease: LeaseView, cancel_requested: bool, now: u64) -> Action {
    if job.state.is_final() {
        return Action::Idle;
    }
    if lease == LeaseView::Live {
        return Action::Busy;
    }
    if job.state == JobState::Running {
        return Action::Recover;
    }
    if cancel_requested {
        return Action::Cancel;
    }
    match job.stage {
        // A queued record without a stage is malformed; leave it alone rather than guess.
        None => Action::Idle,
        Some(_) if now < job.not_before_ms => Action::Wait { until_ms: job.not_before_ms },
        Some(stage) => Action::Start(stage),
    }
}

/// What the worker knew about a run when it ended.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ExitContext {
    /// `cancel` was asked for while it ran.
    pub cancel_requested: bool,
    /// The worker itself sent SIGTERM because it is shutting down.
    pub stop_requested: bool,
}

/// Where a stage's end takes the job.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Transition {
    Next(Stage),
    Done,
    Retry { attempts: u32, not_before_ms: u64, reason: String },
    Failed { attempts: u32, reason: String },
    Requeued,
    Cancelled,
}

impl Transition {
    pub fn outcome(&self) -> Outcome {
        match self {
            Transition::Next(_) => Outcome::Next,
            Transition::Done => Outcome::Done,
            Transition::Retry { .. } => Outcome::Retry,
            Transition::Failed { .. } => Outcome::Failed,
            Transition::Requeued => Outcome::Requeued,
            Transition::Cancelled => Outcome::Cancelled,
        }
    }
}

/// The transition after `stage` of `job` ended with `exit`.
pub fn on_exit(
    job: &JobRecord,
    stage: Stage,
    exit: StageExit,
    ctx: ExitContext,
    policy: &RetryPolicy,
    now: u64,
) -> Transition {
    if exit == StageExit::Code(0) {
        return match job.stage_after(stage) {
            None => Transition::Done,
            Some(_) if ctx.cancel_requested => Transition::Cancelled,
            Some(next) => Transition::Next(next),
        };
    }
    if ctx.cancel_requested {
        return Transition::Cancelled;
    }
    let transient = match exit {
        StageExit::Code(75) | StageExit::Lost => return Transition::Requeued,
        StageExit::Signal(_) if ctx.stop_requested => return Transition::Requeued,
        StageExit::Code(code @ 2..=4) => {
            return Transition::Failed {
                attempts: job.attempts + 1,
                reason: format!("{stage}: exit {code} ({}), not retried", exit_meaning(code)),
            };
        }
        StageExit::Code(code) => format!("exit {code} ({})", exit_meaning(code)),
        other => other.to_string(),
    };
    let attempts = job.attempts + 1;
    if attempts >= policy.max_attempts {
        Transition::Failed {
            attempts,
            reason: format!("{stage}: {transient}, {attempts} attempts made"),
        }
    } else {
        let wait = policy.backoff_ms(attempts);
        Transition::Retry {
            attempts,
            not_before_ms: now + wait,
            reason: format!(
                "{stage}: {transient}, attempt {attempts} of {}; retrying in {:.1} s",
                policy.max_attempts,
                wait as f64 / 1000.0
            ),
        }
    }
}

/// What a worker does about a stage whose lock is held by someone else.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OrphanAction {
    Leave,
    /// Ask the orphan's process group to checkpoint and stop.
    Term,
    /// It ignored SIGTERM for the grace period.
    Kill,
}

/// Decides about a held lock: only a stage process of this host whose worker is dead and whose
/// lease ran out is an orphan to stop. Elsewhere the lock alone keeps it exclusive.
pub fn orphan_action(
    lease: &Lease,
    host: &str,
    worker: &str,
    owner_alive: bool,
    term_sent_ms: Option<u64>,
    grace_ms: u64,
    now: u64,
) -> OrphanAction {
    let orphan = lease.host == host
        && lease.worker != worker
        && lease.expired(now)
        && !owner_alive
        && lease.child_pid.is_some();
    match term_sent_ms {
        _ if !orphan => OrphanAction::Leave,
        None => OrphanAction::Term,
        Some(t) if now >= t.saturating_add(grace_ms) => OrphanAction::Kill,
        Some(_) => OrphanAction::Leave,
    }
}

/// Scheduling order: highest priority first, then oldest, then by ID.
pub fn schedule_order(a: &JobRecord, b: &JobRecord) -> std::cmp::Ordering {
    b.priority
        .cmp(&a.priority)
        .then(a.submitted_ms.cmp(&b.submitted_ms))
        .then_with(|| a.id.cmp(&b.id))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job(stages: &[Stage]) -> JobRecord {
        JobRecord {
            format: RECORD_FORMAT,
            id: "20261214-231500-abcd".into(),
            name: "j".into(),
            spec_hash: String::new(),
            spec: "/s/job.toml".into(),
            overrides: vec![],
            preview: false,
            needs_gpu: false,
            simulate_needs_gpu: false,
            spec_dir: "/s".into(),
            out: "/s/out".into(),
            job_dir: "/s/out/j".into(),
            frames: 3,
            stages: stages.to_vec(),
            remove_frames: false,
            priority: 0,
            submitted_ms: 1_000,
            state: JobState::Queued,
            stage: stages.first().copied(),
            attempts: 0,
            not_before_ms: 0,
            last_error: None,
            updated_ms: 1_000,
            history: vec![],
        }
    }

    const ALL: [Stage; 3] = [Stage::Simulate, Stage::Render, Stage::Encode];
    const POLICY: RetryPolicy =
        RetryPolicy { max_attempts: 3, backoff_base_ms: 2_000, backoff_max_ms: 5_000 };

    /// Starts the current stage and ends it with `exit`, as a worker would.
    fn run_once(j: &mut JobRecord, exit: StageExit, ctx: ExitContext, now: u64) -> Transition {
        let stage = j.stage.unwrap();
        let run = j.next_run(stage);
        j.start(stage, run, "w", "h", format!("logs/{stage}-{run}.log"), now);
        let t = on_exit(j, stage, exit, ctx, &POLICY, now + 10);
        j.apply(exit, &t, Some("error: boom"), now + 10);
        t
    }

    #[test]
    fn exit_0_moves_to_the_next_stage_then_done() {
        let mut j = job(&ALL);
        let ok = StageExit::Code(0);
        assert_eq!(
            run_once(&mut j, ok, ExitContext::default(), 0),
            Transition::Next(Stage::Render)
        );
        assert_eq!((j.state, j.stage, j.attempts), (JobState::Queued, Some(Stage::Render), 0));
        assert_eq!(
            run_once(&mut j, ok, ExitContext::default(), 20),
            Transition::Next(Stage::Encode)
        );
        assert_eq!(run_once(&mut j, ok, ExitContext::default(), 40), Transition::Done);
        assert_eq!((j.state, j.stage), (JobState::Done, None));
        assert_eq!(j.history.len(), 3);
        assert!(j.history.iter().all(|r| r.ended_ms.is_some() && r.exit == Some(ok)));
        assert_eq!(next_action(&j, LeaseView::None, false, 100), Action::Idle);
    }

    #[test]
    fn exit_1_and_76_retry_with_doubling_capped_backoff_then_fail() {
        for code in [1, 76] {
            let mut j = job(&[Stage::Render]);
            let t = run_once(&mut j, StageExit::Code(code), ExitContext::default(), 0);
            assert!(
                matches!(t, Transition::Retry { attempts: 1, not_before_ms: 2_010, .. }),
                "{t:?}"
            );
            assert_eq!((j.state, j.attempts, j.not_before_ms), (JobState::Queued, 1, 2_010));
            assert!(j.last_error.as_deref().unwrap().contains("boom"));
            // Not before the backoff ends.
            assert_eq!(
                next_action(&j, LeaseView::None, false, 2_009),
                Action::Wait { until_ms: 2_010 }
            );
            assert_eq!(
                next_action(&j, LeaseView::None, false, 2_010),
                Action::Start(Stage::Render)
            );
            let t = run_once(&mut j, StageExit::Code(code), ExitContext::default(), 3_000);
            assert!(
                matches!(t, Transition::Retry { attempts: 2, not_before_ms: 7_010, .. }),
                "{t:?}"
            );
            let t = run_once(&mut j, StageExit::Code(code), ExitContext::default(), 8_000);
            assert!(matches!(t, Transition::Failed { attempts: 3, .. }), "{t:?}");
            assert_eq!(j.state, JobState::Failed);
            assert!(j.last_error.as_deref().unwrap().contains("3 attempts"));
            assert_eq!(j.history.len(), 3);
        }
    }

    #[test]
    fn backoff_doubles_up_to_the_cap() {
        let p = RetryPolicy { max_attempts: 10, backoff_base_ms: 2_000, backoff_max_ms: 30_000 };
        let waits: Vec<u64> = (1..=6).map(|n| p.backoff_ms(n)).collect();
        assert_eq!(waits, [2_000, 4_000, 8_000, 16_000, 30_000, 30_000]);
        assert_eq!(p.backoff_ms(200), 30_000);
    }

    #[test]
    fn exit_2_3_4_fail_at_once() {
        for code in [2, 3, 4] {
            let mut j = job(&ALL);
            let t = run_once(&mut j, StageExit::Code(code), ExitContext::default(), 0);
            assert!(matches!(t, Transition::Failed { attempts: 1, .. }), "{code}: {t:?}");
            assert_eq!(j.state, JobState::Failed);
            let e = j.last_error.clone().unwrap();
            assert!(e.contains(&format!("exit {code}")) && e.contains("boom"), "{e}");
        }
    }

    #[test]
    fn exit_75_requeues_without_counting_an_attempt() {
        let mut j = job(&ALL);
        j.attempts = 2;
        let t = run_once(&mut j, StageExit::Code(75), ExitContext::default(), 0);
        assert_eq!(t, Transition::Requeued);
        assert_eq!((j.state, j.stage, j.attempts), (JobState::Queued, Some(Stage::Simulate), 2));
        assert_eq!(next_action(&j, LeaseView::None, false, 20), Action::Start(Stage::Simulate));
        assert_eq!(j.next_run(Stage::Simulate), 2);
    }

    #[test]
    fn a_signal_counts_unless_the_worker_sent_it_to_stop() {
        let mut j = job(&ALL);
        let stop = ExitContext { stop_requested: true, ..Default::default() };
        assert_eq!(run_once(&mut j, StageExit::Signal(15), stop, 0), Transition::Requeued);
        assert_eq!(j.attempts, 0);
        let t = run_once(&mut j, StageExit::Signal(9), ExitContext::default(), 100);
        assert!(matches!(t, Transition::Retry { attempts: 1, .. }), "{t:?}");
        let t = run_once(&mut j, StageExit::SpawnFailed, ExitContext::default(), 10_000);
        assert!(matches!(t, Transition::Retry { attempts: 2, .. }), "{t:?}");
    }

    #[test]
    fn unexpected_codes_are_transient() {
        let mut j = job(&ALL);
        let t = run_once(&mut j, StageExit::Code(101), ExitContext::default(), 0);
        assert!(matches!(t, Transition::Retry { attempts: 1, .. }), "{t:?}");
    }

    #[test]
    fn cancel_of_a_queued_job() {
        let j = job(&ALL);
        assert_eq!(next_action(&j, LeaseView::None, true, 0), Action::Cancel);
        let mut j = j;
        j.cancel(5);
        assert_eq!(j.state, JobState::Cancelled);
        assert_eq!(next_action(&j, LeaseView::None, true, 10), Action::Idle);
    }

    #[test]
    fn cancel_of_a_running_job_ends_it_cancelled_unless_it_finished() {
        let cancel = ExitContext { cancel_requested: true, ..Default::default() };
        let mut j = job(&ALL);
        assert_eq!(run_once(&mut j, StageExit::Code(75), cancel, 0), Transition::Cancelled);
        assert_eq!(j.state, JobState::Cancelled);
        let mut j = job(&ALL);
        assert_eq!(run_once(&mut j, StageExit::Code(0), cancel, 0), Transition::Cancelled);
        // The last stage finished anyway: the outputs are complete, so the job is done.
        let mut j = job(&[Stage::Render]);
        assert_eq!(run_once(&mut j, StageExit::Code(0), cancel, 0), Transition::Done);
    }

    #[test]
    fn a_running_record_nobody_runs_is_recovered_without_counting() {
        let mut j = job(&ALL);
        j.start(Stage::Simulate, 1, "dead", "h", "logs/simulate-1.log".into(), 0);
        for view in [LeaseView::None, LeaseView::Void] {
            assert_eq!(next_action(&j, view, false, 50), Action::Recover);
        }
        assert_eq!(next_action(&j, LeaseView::Live, false, 50), Action::Busy);
        let t = on_exit(&j, Stage::Simulate, StageExit::Lost, ExitContext::default(), &POLICY, 60);
        assert_eq!(t, Transition::Requeued);
        j.apply(StageExit::Lost, &t, None, 60);
        assert_eq!((j.state, j.attempts), (JobState::Queued, 0));
        assert_eq!(j.history[0].ended_ms, Some(60));
        assert_eq!(j.history[0].outcome, Some(Outcome::Requeued));
        assert_eq!(next_action(&j, LeaseView::None, false, 60), Action::Start(Stage::Simulate));
        assert_eq!(j.next_run(Stage::Simulate), 2);
        // Cancelled meanwhile: recovery first, then the cancel.
        let mut k = job(&ALL);
        k.start(Stage::Simulate, 1, "dead", "h", "l".into(), 0);
        let cancel = ExitContext { cancel_requested: true, ..Default::default() };
        let t = on_exit(&k, Stage::Simulate, StageExit::Lost, cancel, &POLICY, 60);
        assert_eq!(t, Transition::Cancelled);
    }

    fn lease(host: &str, expires: u64) -> Lease {
        Lease {
            format: RECORD_FORMAT,
            worker: "w1".into(),
            host: host.into(),
            worker_pid: 10,
            worker_start: Some(1),
            stage: Stage::Simulate,
            run: 1,
            child_pid: Some(11),
            child_start: Some(2),
            acquired_ms: 0,
            renewed_ms: 0,
            expires_ms: expires,
        }
    }

    #[test]
    fn lease_expiry() {
        let l = lease("other", 100);
        assert_eq!(lease_view(Some(&l), "me", 99), LeaseView::Live);
        assert_eq!(lease_view(Some(&l), "me", 100), LeaseView::Void);
        // On this host the lock already proves the owner runs nothing.
        assert_eq!(lease_view(Some(&lease("me", 100)), "me", 0), LeaseView::Void);
        assert_eq!(lease_view(None, "me", 0), LeaseView::None);
        // A queued job leased by another host is left alone until the lease runs out.
        let j = job(&ALL);
        assert_eq!(next_action(&j, lease_view(Some(&l), "me", 50), false, 50), Action::Busy);
        let view = lease_view(Some(&l), "me", 150);
        assert_eq!(next_action(&j, view, false, 150), Action::Start(Stage::Simulate));
    }

    #[test]
    fn orphans_are_stopped_only_on_this_host_after_expiry_and_their_worker_died() {
        let l = lease("me", 100);
        let act =
            |host, worker, alive, sent, now| orphan_action(&l, host, worker, alive, sent, 50, now);
        assert_eq!(act("me", "w2", false, None, 99), OrphanAction::Leave, "lease still valid");
        assert_eq!(act("me", "w2", true, None, 200), OrphanAction::Leave, "its worker lives");
        assert_eq!(act("other", "w2", false, None, 200), OrphanAction::Leave, "another host");
        assert_eq!(act("me", "w1", false, None, 200), OrphanAction::Leave, "our own stage");
        assert_eq!(act("me", "w2", false, None, 200), OrphanAction::Term);
        assert_eq!(act("me", "w2", false, Some(200), 249), OrphanAction::Leave);
        assert_eq!(act("me", "w2", false, Some(200), 250), OrphanAction::Kill);
        let mut unknown = lease("me", 100);
        unknown.child_pid = None;
        let a = orphan_action(&unknown, "me", "w2", false, None, 50, 200);
        assert_eq!(a, OrphanAction::Leave, "no pid to signal: the lock keeps it exclusive");
    }

    #[test]
    fn a_failed_or_cancelled_job_retries_from_its_stage_and_a_done_one_stays_done() {
        let mut j = job(&[Stage::Simulate, Stage::Render]);
        j.stage = Some(Stage::Render);
        j.state = JobState::Failed;
        j.attempts = 3;
        j.not_before_ms = 99;
        j.last_error = Some("render: exit 3".into());
        assert!(j.retry(500));
        assert_eq!(
            (j.state, j.stage, j.attempts, j.not_before_ms),
            (JobState::Queued, Some(Stage::Render), 0, 0)
        );
        assert_eq!((j.last_error.as_deref(), j.updated_ms), (None, 500));
        assert!(!j.retry(600), "a queued job is not retried");
        let mut c = job(&[Stage::Simulate, Stage::Render]);
        c.stage = None;
        c.cancel(7);
        assert!(c.retry(8));
        assert_eq!((c.state, c.stage), (JobState::Queued, Some(Stage::Simulate)));
        let mut d = job(&[Stage::Render]);
        d.state = JobState::Done;
        d.stage = None;
        assert!(!d.retry(9));
        assert_eq!(d.state, JobState::Done);
    }

    #[test]
    fn priority_then_age_orders_candidates() {
        let mut a = job(&ALL);
        a.priority = 1;
        a.submitted_ms = 50;
        let mut b = job(&ALL);
        b.priority = 5;
        b.submitted_ms = 90;
        let mut c = job(&ALL);
        c.priority = 5;
        c.submitted_ms = 10;
        let mut v = [a.clone(), b.clone(), c.clone()];
        v.sort_by(schedule_order);
        assert_eq!(v.map(|j| j.submitted_ms), [10, 90, 50]);
    }

    #[test]
    fn records_round_trip_through_json() {
        let mut j = job(&ALL);
        run_once(&mut j, StageExit::Code(1), ExitContext::default(), 0);
        let text = serde_json::to_string(&j).unwrap();
        assert_eq!(serde_json::from_str::<JobRecord>(&text).unwrap(), j);
        let l = lease("h", 5);
        let text = serde_json::to_string(&l).unwrap();
        assert_eq!(serde_json::from_str::<Lease>(&text).unwrap(), l);
    }
}
