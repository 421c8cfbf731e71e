//! `physsplat export slurm | openjd`: files that run a job's stages on a farm manager.
//!
//! The spec is read and checked here; the text comes from [`crate::farm::export`]. Every path in
//! the files is absolute, so they can be submitted from anywhere.

use std::path::{Path, PathBuf};

use anyhow::anyhow;
use clap::{Args, Subcommand};

use super::exit::{Exit, Failure, WithExit};
use crate::farm::export::{self, ExportFile, OpenJdOptions, Plan, SlurmOptions};
use crate::job::output::write_file;

#[derive(Debug, Subcommand)]
pub enum ExportCommand {
    /// Slurm batch scripts: simulate as a requeueable job, render as a job array over frame
    /// ranges after it, encode after that, and `submit.sh`, which submits them.
    ///
    /// Writes `simulate.sbatch`, `render.sbatch`, `encode.sbatch` and `submit.sh` into `--out`.
    /// Before its time limit the simulate job checkpoints and requeues itself (USR1, see
    /// `--signal-lead`); a requeue or preemption resumes it from its newest checkpoint. The spec,
    /// the binary and `--job-out` must be on storage every node sees. Run `DIR/submit.sh` to
    /// submit; it prints the job ids.
    Slurm(SlurmArgs),
    /// An Open Job Description job template (`job.template.yaml`, jobtemplate-2023-09) with the
    /// steps simulate, render (one task per frame range) and encode, for AWS Deadline Cloud or any
    /// OpenJD runner.
    Openjd(OpenJdArgs),
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The job spec (TOML).
    pub job: PathBuf,
    // Every stage of the export gets them after the spec.
    #[command(flatten)]
    pub spec: crate::cli::args::SpecArgs,
    /// Folder to write the files into (created when missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Folder on shared storage that receives `<job name>/` (the stages' `--out`; default: the
    /// spec's `job.output_dir`).
    #[arg(long, value_name = "DIR")]
    pub job_out: Option<PathBuf>,
    /// Frames per render task.
    #[arg(long, default_value_t = 10, value_name = "N",
          value_parser = clap::value_parser!(u32).range(1..))]
    pub frames_per_task: u32,
    /// The physsplat binary the nodes run (default: this one).
    #[arg(long, value_name = "PATH")]
    pub physsplat: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct SlurmArgs {
    #[command(flatten)]
    pub common: ExportArgs,
    /// Partition of every job.
    #[arg(long)]
    pub partition: Option<String>,
    /// Generic resources of the simulate job, e.g. `gpu:1`.
    #[arg(long, value_name = "GRES")]
    pub gres: Option<String>,
    /// Generic resources of each render task (default `gpu:1` when the spec has
    /// `render.backend = "gpu"`, none otherwise).
    #[arg(long, value_name = "GRES")]
    pub render_gres: Option<String>,
    /// Time limit of each job, as sbatch takes it (`MM`, `HH:MM:SS`, `D-HH`).
    #[arg(long)]
    pub time: Option<String>,
    /// CPUs of each job.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub cpus_per_task: Option<u32>,
    /// Memory of each job, as sbatch takes it (`16G`).
    #[arg(long)]
    pub mem: Option<String>,
    /// Seconds before the time limit at which Slurm tells the simulate job (USR1) to checkpoint
    /// and requeue itself; leave more than a frame and a checkpoint take.
    #[arg(long, default_value_t = 120, value_name = "SECONDS")]
    pub signal_lead: u32,
}

#[derive(Debug, Args)]
pub struct OpenJdArgs {
    #[command(flatten)]
    pub common: ExportArgs,
    /// Seconds a cancelled simulate task has to finish its frame and write a checkpoint before it
    /// is killed (1 to 600).
    #[arg(long, default_value_t = 120, value_name = "SECONDS",
          value_parser = clap::value_parser!(u32).range(1..=600))]
    pub notify_period: u32,
}

pub fn export(command: &ExportCommand) -> Result<(), Failure> {
    match command {
        ExportCommand::Slurm(a) => {
            let plan = plan(&a.common)?;
            let opts = SlurmOptions {
                partition: a.partition.clone(),
                gres: a.gres.clone(),
                render_gres: a.render_gres.clone(),
                time: a.time.clone(),
                cpus_per_task: a.cpus_per_task,
                mem: a.mem.clone(),
                signal_lead: a.signal_lead,
            };
            let dir = absolute(&a.common.out)?;
            let files = export::slurm(&plan, &opts, &dir).map_err(Failure::spec)?;
            write_all(&dir, &files)?;
            tracing::info!("submit with {}", dir.join("submit.sh").display());
            Ok(())
        }
        ExportCommand::Openjd(a) => {
            let plan = plan(&a.common)?;
            let opts = OpenJdOptions { notify_period: a.notify_period };
            let dir = absolute(&a.common.out)?;
            let files = export::openjd(&plan, &opts).map_err(Failure::spec)?;
            write_all(&dir, &files)
        }
    }
}

fn absolute(path: &Path) -> Result<PathBuf, Failure> {
    // Not canonicalised: a shared mount's symlinked name is often the one every node knows.
    std::path::absolute(path)
        .map_err(|e| Failure::spec(anyhow!("cannot make `{}` absolute: {e}", path.display())))
}

fn plan(args: &ExportArgs) -> Result<Plan, Failure> {
    // The farm would run what `validate` refuses and fail on every node: refuse it here.
    let overrides = args.spec.overrides();
    let spec =
        crate::job::check::check_file(&args.job, args.job_out.as_deref(), &overrides)?.inputs.spec;
    let spec_path = absolute(&args.job)?;
    let job_out = match &args.job_out {
        Some(dir) => absolute(dir)?,
        None => {
            let base = spec_path.parent().map(Path::to_path_buf).unwrap_or_default();
            absolute(&base.join(&spec.job.output_dir))?
        }
    };
    let physsplat = match &args.physsplat {
        Some(p) => absolute(p)?,
        None => std::env::current_exe()
            .map_err(|e| Failure::transient(anyhow!("cannot find this program's path: {e}")))?,
    };
    Ok(Plan {
        job_name: spec.job.name.clone(),
        spec: spec_path,
        job_out,
        physsplat,
        frames: spec.output.frames,
        frames_per_task: args.frames_per_task,
        simulate: spec.material.is_some(),
        encode: spec.output.video,
        keep_frames: spec.output.keep_frames,
        render_on_gpu: spec.render.backend == crate::spec::Backend::Gpu,
        simulate_on_gpu: spec
            .simulation
            .as_ref()
            .is_some_and(|s| s.backend == crate::spec::Backend::Gpu),
        spec_args: overrides.stage_args(),
    })
}

/// Writes the files and prints their paths on stdout, one a line.
fn write_all(dir: &Path, files: &[ExportFile]) -> Result<(), Failure> {
    std::fs::create_dir_all(dir)
        .map_err(|e| Failure::transient(anyhow!("cannot create `{}`: {e}", dir.display())))?;
    for f in files {
        let path = dir.join(f.name);
        write_file(&path, f.contents.as_bytes())?;
        if f.executable {
            make_executable(&path)?;
        }
        println!("{}", path.display());
    }
    Ok(())
}

#[cfg(unix)]
fn make_executable(path: &Path) -> Result<(), Failure> {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755)).exit(Exit::Transient)
}

#[cfg(not(unix))]
fn make_executable(_: &Path) -> Result<(), Failure> {
    Ok(())
}
