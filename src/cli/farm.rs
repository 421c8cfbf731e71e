//! `physsplat submit | worker | status | cancel`: the embedded local scheduler ([`crate::farm`]).

use std::ffi::OsString;
use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use clap::Args;

use super::args::{GlobalArgs, SpecArgs};
use super::exit::{Exit, Failure};
use crate::farm::{self, CancelOutcome, FarmError, JobState, Queue, RetryPolicy, WorkerOptions};
use crate::spec::Overrides;
use crate::spec::overrides::{MAX_NAME_LEN, PREVIEW_SUFFIX, sweep_jobs};

#[derive(Debug, Clone, Args)]
pub struct QueueArg {
    /// The queue folder (default: $PHYSSPLAT_QUEUE, else `./queue`).
    #[arg(long, value_name = "DIR")]
    pub queue: Option<PathBuf>,
}

impl QueueArg {
    pub fn dir(&self) -> PathBuf {
        self.queue
            .clone()
            .or_else(|| {
                std::env::var_os("PHYSSPLAT_QUEUE").filter(|v| !v.is_empty()).map(PathBuf::from)
            })
            .unwrap_or_else(|| PathBuf::from("queue"))
    }
}

#[derive(Debug, Args)]
pub struct SubmitArgs {
    /// The job spec (TOML). It stays where it is; the queue records its absolute path (and the
    /// --set overrides and --preview, which every stage gets).
    pub job: PathBuf,
    #[command(flatten)]
    pub spec: SpecArgs,
    /// Queue one job per value of a key, e.g. `--sweep simulation.substep_dt=1e-4,5e-5`;
    /// several --sweep flags queue one job per combination (2 × 3 values: 6 jobs). Values are as
    /// for --set; a comma inside brackets, braces or quotes is part of its value
    /// (`render.background=[1, 0, 0],[0, 0, 1]`). Each job is named after the spec's
    /// `job.name` and its values, e.g. `jelly-substep_dt_1e-4` (characters a name cannot hold
    /// become `_`; names that would clash or exceed 100 characters are numbered, `jelly-1`,
    /// `jelly-2`, ...), so each has its own output folder. Applied after --set; every job is
    /// checked before any is queued. Prints one ID a line.
    #[arg(long, value_name = "KEY.PATH=V1,V2,...", value_parser = crate::spec::Sweep::parse)]
    pub sweep: Vec<crate::spec::Sweep>,
    /// Higher runs first; equal priorities run oldest first.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    pub priority: i32,
    /// Folder that receives `<job name>/`, instead of the spec's `job.output_dir`.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub queue: QueueArg,
}

#[derive(Debug, Args)]
pub struct WorkerArgs {
    #[command(flatten)]
    pub queue: QueueArg,
    /// Simulations at once (one per GPU).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub sim_slots: u32,
    /// Render and encode stages at once.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub render_slots: u32,
    /// GPUs for render and simulate stages, as `--device` indices (`physsplat devices`): each
    /// such stage is given a listed GPU no other stage holds (`--device N`), and render stages
    /// wait for one, e.g. `--gpus 0,1,2,3` with `--render-slots 4`. Each listed GPU must be
    /// there: a worker does not start with one the machine lacks.
    #[arg(long, value_delimiter = ',', value_name = "N,...")]
    pub gpus: Vec<usize>,
    /// Seconds between scans of the queue folder.
    #[arg(long, default_value = "1", value_parser = parse_seconds, value_name = "SECONDS")]
    pub poll: Duration,
    /// Exit once no job is queued or running.
    #[arg(long)]
    pub once: bool,
    /// Seconds a lease lasts without renewal before its worker is taken for dead.
    #[arg(long, default_value = "10", value_parser = parse_seconds, value_name = "SECONDS")]
    pub lease_ttl: Duration,
    /// Seconds between lease renewals (well under --lease-ttl).
    #[arg(long, default_value = "2", value_parser = parse_seconds, value_name = "SECONDS")]
    pub renew: Duration,
    /// Seconds an orphaned stage of a dead worker gets after SIGTERM before SIGKILL.
    #[arg(long, default_value = "30", value_parser = parse_seconds, value_name = "SECONDS")]
    pub kill_grace: Duration,
    /// Runs of one stage that may fail (exit 1 or 76) before the job fails.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..))]
    pub max_attempts: u32,
    /// Seconds before the first retry; each further retry waits twice as long.
    #[arg(long, default_value = "2", value_parser = parse_seconds, value_name = "SECONDS")]
    pub backoff: Duration,
    /// The longest wait between retries, in seconds.
    #[arg(long, default_value = "300", value_parser = parse_seconds, value_name = "SECONDS")]
    pub backoff_max: Duration,
    /// Shell command run (`sh -c CMD`, in its own process group) when a job this worker runs is
    /// done, with the job in its environment: PHYSSPLAT_JOB_ID, PHYSSPLAT_JOB_NAME,
    /// PHYSSPLAT_JOB_STATE (done or failed), PHYSSPLAT_JOB_DIR (the job's output folder),
    /// PHYSSPLAT_JOB_SPEC (the spec's path), PHYSSPLAT_JOB_ERROR (its last error, empty when
    /// done), PHYSSPLAT_QUEUE (the queue folder) and PHYSSPLAT_JOB_QUEUE_DIR (the job's folder in
    /// the queue). Its output goes to `QUEUE/notifications/<stamp>-<job id>-<state>.log`, with
    /// a record beside it (`.json`). Not run for cancelled jobs or requeues.
    #[arg(long, value_name = "CMD")]
    pub on_done: Option<String>,
    /// As --on-done, for a job that failed for good (after its retries, or at once for exit 2,
    /// 3 or 4).
    #[arg(long, value_name = "CMD")]
    pub on_fail: Option<String>,
    /// Seconds a --on-done or --on-fail command may run before its process group is killed. The
    /// worker waits for running ones before it leaves (--once, SIGTERM; a second signal leaves
    /// at once).
    #[arg(long, default_value = "60", value_parser = parse_seconds, value_name = "SECONDS")]
    pub notify_timeout: Duration,
}

#[derive(Debug, Args)]
pub struct StatusArgs {
    #[command(flatten)]
    pub queue: QueueArg,
    /// Print JSON (`{"queue": …, "jobs": […]}`) instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct CancelArgs {
    /// The job's ID (or a unique beginning of it).
    pub id: String,
    #[command(flatten)]
    pub queue: QueueArg,
}

#[derive(Debug, Args)]
pub struct RetryArgs {
    /// The job's ID (or a unique beginning of it).
    pub id: String,
    #[command(flatten)]
    pub queue: QueueArg,
}

#[derive(Debug, Args)]
pub struct PriorityArgs {
    /// The job's ID (or a unique beginning of it).
    pub id: String,
    /// The new priority: higher runs first.
    #[arg(allow_negative_numbers = true)]
    pub priority: i32,
    #[command(flatten)]
    pub queue: QueueArg,
}

/// Parses a positive number of seconds, fractions allowed.
fn parse_seconds(s: &str) -> Result<Duration, String> {
    let bad = || format!("`{s}` is not a number of seconds: give e.g. 2 or 0.5");
    let v: f64 = s.trim().parse().map_err(|_| bad())?;
    if !v.is_finite() || v <= 0.0 || v > 1e9 {
        return Err(bad());
    }
    Ok(Duration::from_secs_f64(v))
}

/// Maps a scheduler error to its exit code.
fn failure(e: FarmError) -> Failure {
    match e {
        FarmError::Spec(errors) => Failure::spec(errors),
        e @ (FarmError::UnknownJob { .. }
        | FarmError::AmbiguousJob { .. }
        | FarmError::FolderOfAnotherSpec { .. }) => Failure::spec(e),
        e => Failure::transient(e),
    }
}

pub fn submit(args: &SubmitArgs) -> Result<(), Failure> {
    let jobs = sweep_overrides(args)?;
    // What `validate` refuses would fail at once in a worker: refuse it here, with its message,
    // and for a sweep before any of its jobs is queued.
    for overrides in &jobs {
        crate::job::check::check_file(&args.job, args.out.as_deref(), overrides)?;
    }
    let queue = Queue::create(&args.queue.dir()).map_err(failure)?;
    for overrides in &jobs {
        let now = farm::time::now_ms();
        let s = farm::submit_with(
            &queue,
            &args.job,
            args.out.as_deref(),
            args.priority,
            now,
            overrides,
        )
        .map_err(failure)?;
        if !s.same_output.is_empty() {
            tracing::warn!(
                "job(s) {} write to the same folder `{}` and are not finished",
                s.same_output.join(", "),
                s.record.job_dir.display()
            );
        }
        tracing::info!(
            "queued {} ({}: {}) in {}",
            s.record.id,
            s.record.name,
            s.record.stages.iter().map(|s| s.command()).collect::<Vec<_>>().join(" → "),
            queue.root().display()
        );
        println!("{}", s.record.id);
    }
    Ok(())
}

/// The overrides of each job to queue: the --set ones, with each combination of the --sweep
/// values and its job name after them (one job without --sweep).
fn sweep_overrides(args: &SubmitArgs) -> Result<Vec<Overrides>, Failure> {
    let base = args.spec.overrides();
    if args.sweep.is_empty() {
        return Ok(vec![base]);
    }
    // The sweep's jobs are named after the spec's name as --set leaves it.
    let named = Overrides { set: base.set.clone(), preview: false };
    let spec = crate::job::load_spec_with(&args.job, &named)?;
    let room = MAX_NAME_LEN - if base.preview { PREVIEW_SUFFIX.len() } else { 0 };
    let jobs = sweep_jobs(&spec.job.name, &args.sweep, room)
        .map_err(|e| Failure::spec(anyhow::anyhow!("--sweep: {e}")))?;
    Ok(jobs
        .into_iter()
        .map(|job| {
            let mut overrides = base.clone();
            overrides.set.extend(job.overrides);
            overrides
        })
        .collect())
}

pub fn worker(args: &WorkerArgs, global: &GlobalArgs) -> Result<(), Failure> {
    if args.renew >= args.lease_ttl {
        return Err(Failure::spec(anyhow::anyhow!(
            "--renew ({:?}) must be shorter than --lease-ttl ({:?}), or leases run out while renewed",
            args.renew,
            args.lease_ttl
        )));
    }
    let exe = std::env::current_exe().map_err(|e| {
        Failure::transient(anyhow::anyhow!("cannot find the physsplat executable: {e}"))
    })?;
    let mut stage_args: Vec<OsString> = vec!["--log-level".into(), global.log_level.clone().into()];
    if let Some(n) = global.threads {
        stage_args.extend(["--threads".into(), n.to_string().into()]);
    }
    let mut gpus = args.gpus.clone();
    gpus.sort_unstable();
    if gpus.windows(2).any(|w| w[0] == w[1]) {
        return Err(Failure::spec(anyhow::anyhow!(
            "--gpus {:?}: a GPU is listed twice; list each once",
            args.gpus
        )));
    }
    let reports = crate::gpu::survey();
    let request = crate::gpu::AdapterRequest::from_env();
    let has = crate::gpu::choose(&reports, &request);
    if let Err(e) = &has {
        let hint = crate::gpu::driver_hint::nvidia_without_vulkan(&reports)
            .map(|h| format!("; {h}"))
            .unwrap_or_default();
        tracing::info!(
            "this worker has no usable GPU ({e}{hint}): it leaves GPU-only render stages to others"
        );
    }
    let usable = crate::gpu::qualifying(&reports, &request).map(|q| q.len());
    listed_gpus_exist(&args.gpus, usable)?;
    let options = WorkerOptions {
        queue: args.queue.dir(),
        sim_slots: args.sim_slots as usize,
        render_slots: args.render_slots as usize,
        gpus: args.gpus.clone(),
        has_gpu: has.is_ok(),
        poll: args.poll,
        once: args.once,
        lease_ttl: args.lease_ttl,
        renew_every: args.renew,
        kill_grace: args.kill_grace,
        policy: RetryPolicy {
            max_attempts: args.max_attempts,
            backoff_base_ms: args.backoff.as_millis() as u64,
            backoff_max_ms: args.backoff_max.as_millis() as u64,
        },
        exe,
        stage_args,
        on_done: args.on_done.clone().filter(|c| !c.trim().is_empty()),
        on_fail: args.on_fail.clone().filter(|c| !c.trim().is_empty()),
        notify_timeout: args.notify_timeout,
    };
    farm::worker::run(options).map_err(failure)?;
    Ok(())
}

/// Fails when `--gpus` lists a GPU this machine does not have (`usable`: how many adapters
/// `--device` counts here, or why there are none), rather than giving its stages a `--device`
/// that fails each of them.
fn listed_gpus_exist(
    gpus: &[usize],
    usable: Result<usize, crate::gpu::NoAdapter>,
) -> Result<(), Failure> {
    let Some(&highest) = gpus.iter().max() else { return Ok(()) };
    let list = gpus.iter().map(ToString::to_string).collect::<Vec<_>>().join(",");
    match usable {
        Err(e) => Err(Failure::new(Exit::Gpu, anyhow::anyhow!("--gpus {list}: {e}"))),
        Ok(count) if highest >= count => Err(Failure::spec(anyhow::anyhow!(
            "--gpus {list}: this machine has {count} usable GPU{} (numbered from 0, as `physsplat \
             devices` lists them), so there is no GPU {highest}",
            if count == 1 { "" } else { "s" }
        ))),
        Ok(_) => Ok(()),
    }
}

pub fn status(args: &StatusArgs) -> Result<(), Failure> {
    let queue = Queue::at(&args.queue.dir()).map_err(failure)?;
    let farm::QueueStatus { jobs, unreadable } = farm::queue_status(&queue).map_err(failure)?;
    let mut out = std::io::stdout().lock();
    if args.json {
        let value =
            serde_json::json!({ "queue": queue.root(), "jobs": jobs, "unreadable": unreadable });
        let text =
            serde_json::to_string_pretty(&value).map_err(|e| Failure::new(Exit::Transient, e))?;
        let _ = writeln!(out, "{text}");
        return Ok(());
    }
    if jobs.is_empty() && unreadable.is_empty() {
        let _ = writeln!(out, "no jobs in {}", queue.root().display());
        return Ok(());
    }
    let _ = writeln!(
        out,
        "{:<20}  {:<16}  {:<9}  {:<8}  {:>6}  {:<22}  {:>3}  last error",
        "id", "name", "state", "stage", "done", "frames", "att"
    );
    for j in &jobs {
        let p = &j.progress;
        let mut frames = match p.simulated {
            Some(s) => format!("sim {s}/{} ren {}/{}", p.frames, p.rendered, p.frames),
            None => format!("ren {}/{}", p.rendered, p.frames),
        };
        if let Some(sp) = p.stage_percent {
            frames.push_str(&format!(" ({sp:.0}%)"));
        }
        let mut state = j.state.to_string();
        if j.cancel_requested {
            state.push('*');
        }
        let stage = j.stage.map_or("-".to_string(), |s| s.to_string());
        let mut error = j.last_error.clone().unwrap_or_default();
        if let Some(at) = &j.retry_at {
            error = format!("[retry at {at}] {error}");
        }
        let _ = writeln!(
            out,
            "{:<20}  {:<16}  {:<9}  {:<8}  {:>5.1}%  {:<22}  {:>3}  {}",
            j.id, j.name, state, stage, p.percent, frames, j.attempts, error
        );
    }
    for u in &unreadable {
        // The record's columns are unknown; the row says why.
        let _ = writeln!(
            out,
            "{:<20}  {:<16}  {:<9}  {:<8}  {:>6}  {:<22}  {:>3}  {}",
            u.id, "?", "unreadable", "-", "-", "-", "-", u.error
        );
    }
    if jobs.iter().any(|j| j.cancel_requested) {
        let _ = writeln!(out, "* cancel requested; its worker stops it at the next lease renewal");
    }
    Ok(())
}

pub fn cancel(args: &CancelArgs) -> Result<(), Failure> {
    let queue = Queue::at(&args.queue.dir()).map_err(failure)?;
    let (id, outcome) = farm::cancel(&queue, &args.id, farm::time::now_ms()).map_err(failure)?;
    match outcome {
        CancelOutcome::Cancelled => println!("{id} cancelled"),
        CancelOutcome::Requested { stage } => println!(
            "{id}: cancel requested; its worker stops the running {} at its next lease renewal",
            stage.map_or("stage".to_string(), |s| s.to_string())
        ),
        CancelOutcome::AlreadyFinished(state) => {
            let verb = if state == JobState::Cancelled { "was already" } else { "is already" };
            println!("{id} {verb} {state}");
        }
    }
    Ok(())
}

pub fn retry(args: &RetryArgs) -> Result<(), Failure> {
    let queue = Queue::at(&args.queue.dir()).map_err(failure)?;
    let (id, outcome) = farm::retry(&queue, &args.id, farm::time::now_ms()).map_err(failure)?;
    match outcome {
        farm::RetryOutcome::Queued(stage) => {
            let stage = stage.map_or("first".to_string(), |s| s.to_string());
            println!("{id} queued again at its {stage} stage");
            Ok(())
        }
        farm::RetryOutcome::NotRetryable(state) => Err(Failure::spec(anyhow::anyhow!(
            "{id} is {state}: only failed and cancelled jobs are retried"
        ))),
    }
}

pub fn priority(args: &PriorityArgs) -> Result<(), Failure> {
    let queue = Queue::at(&args.queue.dir()).map_err(failure)?;
    let now = farm::time::now_ms();
    let (id, outcome) =
        farm::set_priority(&queue, &args.id, args.priority, now).map_err(failure)?;
    match outcome {
        farm::PriorityOutcome::Changed { from, to } => {
            println!("{id}: priority {from} → {to}");
            Ok(())
        }
        farm::PriorityOutcome::NotQueued(state) => Err(Failure::spec(anyhow::anyhow!(
            "{id} is {state}: only a queued job's priority changes"
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::NoAdapter;

    #[test]
    fn a_worker_refuses_gpus_the_machine_does_not_have() {
        assert!(listed_gpus_exist(&[], Err(NoAdapter::None)).is_ok());
        assert!(listed_gpus_exist(&[1, 0], Ok(2)).is_ok());
        let e = listed_gpus_exist(&[0, 5], Ok(1)).unwrap_err();
        assert_eq!(e.exit, Exit::InvalidSpec);
        let text = e.error.to_string();
        assert!(text.contains("--gpus 0,5: this machine has 1 usable GPU "), "{text}");
        assert!(text.contains("no GPU 5"), "{text}");
        let e = listed_gpus_exist(&[0], Err(NoAdapter::None)).unwrap_err();
        assert_eq!(e.exit, Exit::Gpu);
        assert!(e.error.to_string().contains("--gpus 0: no GPU adapter was found"), "{e:?}");
    }
}
