//! `physsplat run | simulate | render | encode`: a job's stages through the job layer, with
//! progress drawn here and signals turned into a stop request.
//!
//! `run` performs simulate → render → encode in this process. Each stage records its status in
//! `manifest.json`; a stage already done from the same inputs is skipped.

use std::path::Path;

use super::args::{CleanArgs, GlobalArgs, RenderArgs, RunArgs};
use super::exit::{Exit, Failure, WithExit};
use super::logging;
use super::progress::Reporter;
use super::signals::StopRequest;
use crate::job::{self, Job, OutputLayout};
use crate::video;

/// Loads the spec, creates the output folder, attaches the log file and opens the job.
fn open(args: &RunArgs) -> Result<Job, Failure> {
    let spec = job::load_spec_with(&args.job, &args.spec.overrides())?;
    let layout = OutputLayout::for_spec(&args.job, &spec, args.out.as_deref());
    layout.claim(&crate::spec::hash::content_hash(&spec), args.fresh)?;
    if let Err(e) = logging::attach_file(&layout.logs_dir.join("run.jsonl")) {
        tracing::warn!("cannot open the log file in `{}`: {e}", layout.logs_dir.display());
    }
    tracing::info!("job `{}` → {}", spec.job.name, layout.job_dir.display());
    let mut job = Job::open(&args.job, spec, layout, args.fresh, args.backend.map(Into::into))?;
    job.backends.device = args.device;
    Ok(job)
}

/// Prints the path of what a stage produced, on stdout, for scripts.
fn announce(path: &Path) {
    tracing::info!("done: {}", path.display());
    println!("{}", path.display());
}

/// Signal handlers that ask the running stage to checkpoint and stop.
fn stop_request() -> StopRequest {
    StopRequest::install().unwrap_or_else(|e| {
        tracing::warn!(
            "cannot install signal handlers ({e}); a signal will end the job without a checkpoint"
        );
        StopRequest::default()
    })
}

pub fn run(args: &RunArgs, global: &GlobalArgs) -> Result<(), Failure> {
    if job::load_spec_with(&args.job, &args.spec.overrides())?.output.video {
        // Fail before hours of simulating and rendering, not after.
        video::ffmpeg_version().exit(Exit::Transient)?;
    }
    let mut job = open(args)?;
    if !args.fresh && job.is_done() {
        tracing::info!("job already done from the same inputs");
        announce(job.result());
        return Ok(());
    }
    let stop = stop_request();
    job.run(args.fresh, stop.flag(), &mut Reporter::new(global.progress))?;
    announce(job.result());
    Ok(())
}

pub fn simulate_command(args: &RunArgs, global: &GlobalArgs) -> Result<(), Failure> {
    let mut job = open(args)?;
    let stop = stop_request();
    job.simulate(args.fresh, stop.flag(), &mut Reporter::new(global.progress))?;
    announce(&job.layout.sim_dir);
    Ok(())
}

pub fn render_command(args: &RenderArgs, global: &GlobalArgs) -> Result<(), Failure> {
    let mut job = open(&args.run)?;
    job.render(args.frames, args.run.fresh, &mut Reporter::new(global.progress))?;
    announce(&job.layout.frames_dir);
    Ok(())
}

pub fn encode_command(args: &RunArgs, global: &GlobalArgs) -> Result<(), Failure> {
    video::ffmpeg_version().exit(Exit::Transient)?;
    let mut job = open(args)?;
    job.encode(&mut Reporter::new(global.progress))?;
    announce(&job.layout.video);
    Ok(())
}

/// `physsplat clean`: removes the job's output folder (the video kept with --keep-video) and
/// prints each entry removed with its size, then the total freed, on stdout.
pub fn clean_command(args: &CleanArgs) -> Result<(), Failure> {
    let spec = job::load_spec_with(&args.job, &args.spec.overrides())?;
    let layout = OutputLayout::for_spec(&args.job, &spec, args.out.as_deref());
    let hash = crate::spec::hash::content_hash(&spec);
    let report = job::clean::clean(&layout, &hash, args.keep_video)?;
    if report.removed.is_empty() && !report.folder_removed {
        println!("nothing to remove in `{}`", layout.job_dir.display());
        return Ok(());
    }
    for r in &report.removed {
        println!("removed {} ({})", r.path.display(), job::disk::human(r.bytes));
    }
    if report.folder_removed {
        println!("removed {}", layout.job_dir.display());
    }
    for p in &report.left {
        tracing::warn!("left `{}` in place: no job writes it; remove it by hand", p.display());
    }
    println!("freed {} ({} bytes)", job::disk::human(report.bytes()), report.bytes());
    Ok(())
}
