//! The embedded local scheduler: a queue folder, and workers that run its jobs stage by stage as
//! child processes. No server: `physsplat submit` adds a job, `physsplat worker` runs them (any
//! number of workers, on one machine or on machines sharing the folder), `physsplat status`,
//! `cancel`, `retry` and `priority` read and steer it, and `physsplat dashboard` does all that
//! from a browser (`crate::dashboard`).
//!
//! # The queue folder
//!
//! ```text
//! QUEUE/jobs/<id>/job.json      the job record (JobRecord): spec path, its --set overrides and
//!                               --preview, out folder, priority, submit time, state, current
//!                               stage, attempts, last error, history
//!                    lease.json the lease of the running stage (Lease): worker, host, pids, expiry
//!                    lock       the file a stage holds an exclusive flock on while it runs
//!                    cancel     present once `cancel` was asked for
//!                    logs/<stage>-<run>.log   stdout and stderr of each run of each stage
//! QUEUE/jobs/.new-<id>/         a submit in progress, renamed to jobs/<id>/ once complete
//! QUEUE/workers/<worker id>.json
//!                               the registry (registry::WorkerInfo): a worker's host, pid,
//!                               slots, GPUs, state (running, stopping, stopped), running stages
//!                               and heartbeat; written at start, every renew_every, when a stage
//!                               starts or ends, and on exit; never deleted (dead: not stopped
//!                               and its heartbeat older than its ttl)
//! QUEUE/notifications/<stamp>-<job id>-<state>.json
//!                               a run of a `--on-done`/`--on-fail` command
//!                               (notify::Notification): command, worker, start, end, exit;
//!                               stamp: YYYYMMDD-HHMMSS-mmm of its start, UTC
//!                    <stamp>-<job id>-<state>.log   its stdout and stderr
//! QUEUE/dashboard/specs/<stamp>-<name>.toml
//!                               specs submitted through `physsplat dashboard` (its own folder;
//!                               relative paths made absolute under its --specs-root)
//! ```
//!
//! IDs are `YYYYMMDD-HHMMSS-xxxx` (UTC submit time, four random characters), so they sort by
//! submit time to the second; the scheduler orders by the millisecond time in the record.
//! `job.json`, `lease.json` and the worker and notification records are replaced by atomic
//! rename (`crate::atomic_file`), so a crash never leaves half a record. The spec file stays
//! where it was submitted from: the record keeps its absolute path (relative paths in it still
//! resolve against its own folder) and an absolute output folder that every stage gets as
//! `--out`, and the `--set` overrides and `--preview` of the submit, which every stage gets too. Editing the spec after submitting changes what runs;
//! the stage list (simulate when it has `[material]`, render, encode when `video`) is fixed at
//! submit time.
//!
//! States: `queued` → `running` (a stage) → `queued` (the next stage, a retry after its backoff, or
//! a requeue) … → `done` | `failed` | `cancelled`. Only the holder of a job's lock writes its
//! `job.json`; a new job's folder appears complete by rename. A `failed` or `cancelled` job goes
//! back to `queued` only by hand ([`queue::retry`], from the dashboard), at the stage it stopped
//! at; `done` is for good. The priority of a queued job may change ([`queue::set_priority`]),
//! under its lock like every other write.
//!
//! # Exit codes
//!
//! 0: the next stage, or done. 1, 76, a signal nobody sent, or a failed start: retried after
//! 2 s, 4 s, 8 s … (capped), up to `max_attempts` runs of that stage, then failed with the stage's
//! `error:` lines and its log. 2, 3, 4: failed at once. 75, or a stage lost with a dead worker:
//! queued again without counting an attempt.
//!
//! # Mutual exclusion: a lock that the stage itself holds
//!
//! A stage runs only while its worker holds an exclusive, non-blocking BSD `flock` on the job's
//! `lock` file. The worker spawns the stage with that descriptor left open across `exec` (its
//! close-on-exec flag is cleared in the child only). A `flock` belongs to the open file
//! description, not to a process, so the lock lives as long as either the worker or the stage (or
//! a child of the stage, such as ffmpeg) does. SIGKILL the worker and its stage keeps the job
//! locked until it ends: no new run can start beside it, on this host or on another that shares
//! the folder over a file system whose locks reach across machines (NFSv4, CephFS, Lustre with
//! `flock`). POSIX `fcntl` locks would not do: they belong to a process and die with the worker.
//! `libc::flock` is called directly: `libc` is already needed for the descriptor hand-over, process
//! groups and signals, and a wrapper crate would hide that the scheme depends on `flock` semantics.
//! Lock files are never deleted, so two holders can never lock different inodes of one name.
//!
//! # Leases: telling a dead worker from a busy one
//!
//! While a stage runs, its worker rewrites `lease.json` every `renew_every` (2 s) with an expiry
//! `lease_ttl` (10 s) ahead; the lease names the worker (id, host, pid and start time) and the stage
//! process (pid, which is also its process group, and start time). A worker that scans a job whose
//! record says `running`:
//! - takes the lock: nobody runs the stage, whatever the record says (on this host the lock
//!   proves it; a lease from another host must also have expired, in case its locks do not reach
//!   here). The run is closed as lost, at the time the lock was found free, which is no earlier
//!   than the process really ended, and the stage is queued again;
//! - cannot take it, and the lease expired, is from this host, and its worker process is gone:
//!   the stage is an orphan of a killed worker. Its process group gets SIGTERM (a simulation
//!   checkpoints and exits 75), then SIGKILL after `kill_grace`; the group is signalled only if its
//!   leader is still the recorded process (same start time) or gone with members left, so a reused
//!   pid is never hit. Once it ends the lock is free and the case above applies;
//! - otherwise leaves it: a live worker, or another host's stage, which the lock guards.
//!
//! A worker that finds its own lease rewritten by another worker (possible only where locks do
//! not reach across hosts and clocks or stalls let the lease run out) kills its stage and leaves
//! the record to the new owner. Hosts sharing a queue need clocks in step to well within the ttl.
//! Parent-death signals (`PR_SET_PDEATHSIG`) are not used: they fire when the spawning *thread*
//! ends, which a thread pool does at will, and an orphan that runs on to its end wastes no work.
//!
//! # Signals and cancel
//!
//! SIGTERM or SIGINT to a worker: no new stages; SIGTERM to each running stage's process group
//! (each stage has its own group, so a terminal's Ctrl-C reaches only the worker); wait; requeue;
//! exit 0. A second signal leaves at once. `cancel` on an idle job marks it cancelled under its
//! lock; on a running one it leaves the `cancel` file, and the worker sends SIGTERM at its next
//! lease renewal and ends the job `cancelled` (unless its last stage finished anyway).
//!
//! # Notifications
//!
//! `worker --on-done CMD` / `--on-fail CMD`: when a job that this worker runs ends `done` (its
//! last stage exited 0) or `failed` (for good), the worker runs `sh -c CMD` in its own process
//! group with the job in `PHYSSPLAT_JOB_*` variables ([`notify::job_env`]), without waiting for
//! it in the scheduler loop, and kills the group after `--notify-timeout` (60 s). Cancelled jobs
//! and requeues run nothing. A worker leaves (`--once`, or after SIGTERM) only once its
//! notifications have ended, which the timeout bounds; a second signal leaves at once and leaves
//! them running, their records without an end.
//!
//! The decisions are pure functions in [`state`] (`next_action`, `on_exit`, `orphan_action`),
//! tested without processes; [`worker`] is the tokio glue around them. [`export`] writes the
//! files that run the same stages on Slurm or an Open Job Description farm instead.

pub mod export;
pub mod notify;
pub mod queue;
pub mod registry;
pub mod state;
pub mod status;
pub mod sys;
pub mod time;
pub mod worker;

pub use notify::{NOTIFY_FORMAT, Notification, read_notifications};
pub use queue::{
    CancelOutcome, FarmError, PriorityOutcome, Queue, RetryOutcome, Submitted, cancel, retry,
    set_priority, submit, submit_with,
};
pub use registry::{
    REGISTRY_FORMAT, RunningStage, UnreadableWorker, WorkerInfo, WorkerList, WorkerState,
    read_workers, write_worker,
};
pub use state::{JobRecord, JobState, Lease, RetryPolicy, RunRecord, Stage, StageExit};
pub use status::{JobStatus, QueueStatus, UnreadableJob, queue_status};
pub use worker::{WorkerOptions, WorkerReport};
