//! The command line: flags, commands, exit codes, progress and logs. The only layer that uses
//! `anyhow`, prints, and touches the output folder.

pub mod args;
pub mod bench;
pub mod bench_segment;
pub mod dashboard;
pub mod devices;
pub mod eval;
pub mod exit;
pub mod export;
pub mod farm;
pub mod import;
pub mod logging;
pub mod progress;
pub mod render_scene;
pub mod run;
pub mod signals;
pub mod train;
pub mod validate;

use std::process::ExitCode;

use clap::Parser;

use args::{Cli, Command};
use exit::{Exit, Failure};

/// Entry point of the `physsplat` binary.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let _ = e.print();
            // Help and version requests are successes; every other parse problem is a usage error.
            return match e.kind() {
                clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion => {
                    ExitCode::SUCCESS
                }
                _ => ExitCode::from(Exit::InvalidSpec.code()),
            };
        }
    };
    // Past a file-size limit (`ulimit -f`) a write should fail with an error we report, not kill
    // the process with SIGXFSZ before it can say why.
    // SAFETY: setting a signal's disposition to SIG_IGN at start-up, before any thread exists.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    // Mesa's device-select Vulkan layer asks a Wayland display which GPU to rank first; without
    // XDG_RUNTIME_DIR (CI, containers, batch jobs) libwayland then prints "error:
    // XDG_RUNTIME_DIR is invalid" on every GPU command, which reads as ours. physsplat chooses
    // its adapter itself, so there the layer is turned off (its own switch, unless set).
    if std::env::var_os("XDG_RUNTIME_DIR").is_none()
        && std::env::var_os("NODEVICE_SELECT").is_none()
    {
        // SAFETY: at start-up, before any thread exists.
        unsafe {
            std::env::set_var("NODEVICE_SELECT", "1");
        }
    }
    // In a container of NVIDIA's runtime, its Vulkan manifest is mounted where the loader does
    // not look; given to the loader, Vulkan sees the GPU.
    let added_manifest = crate::gpu::driver_hint::manifest_to_add();
    if let Some(manifest) = added_manifest {
        // SAFETY: at start-up, before any thread exists.
        unsafe {
            std::env::set_var("VK_ADD_DRIVER_FILES", manifest);
        }
    }
    // A command whose output goes to a reader that has gone (`physsplat status | head`) ends
    // quietly, as Unix tools do, instead of panicking on the failed print. The long-running
    // servers keep the default of ignoring it: a client that hangs up must not end them.
    if !matches!(cli.command, Command::Worker(_) | Command::Dashboard(_)) {
        // SAFETY: as above, at start-up before any thread exists.
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        }
    }
    if let Err(e) = logging::init(&cli.global.log_level) {
        eprintln!("error: {e}");
        return ExitCode::from(Exit::InvalidSpec.code());
    }
    if let Some(manifest) = added_manifest {
        tracing::debug!("VK_ADD_DRIVER_FILES={manifest}: NVIDIA's mounted Vulkan manifest");
    }
    if let Some(n) = cli.global.threads {
        if n == 0 {
            eprintln!("error: --threads must be at least 1");
            return ExitCode::from(Exit::InvalidSpec.code());
        }
        if let Err(e) = rayon::ThreadPoolBuilder::new().num_threads(n).build_global() {
            tracing::warn!("cannot set the thread count: {e}");
        }
    }
    let result = match &cli.command {
        Command::Run(a) => run::run(a, &cli.global),
        Command::Simulate(a) => run::simulate_command(a, &cli.global),
        Command::Render(a) => run::render_command(a, &cli.global),
        Command::Encode(a) => run::encode_command(a, &cli.global),
        Command::Clean(a) => run::clean_command(a),
        Command::Submit(a) => farm::submit(a),
        Command::Worker(a) => farm::worker(a, &cli.global),
        Command::Status(a) => farm::status(a),
        Command::Cancel(a) => farm::cancel(a),
        Command::Retry(a) => farm::retry(a),
        Command::Priority(a) => farm::priority(a),
        Command::Dashboard(a) => dashboard::dashboard(a),
        Command::Validate(a) => validate::validate(a),
        Command::Schema => validate::schema(),
        Command::Devices => devices::devices(),
        Command::RenderScene(a) => render_scene::render_scene(a),
        Command::ImportPhysgaussian(a) => import::import_physgaussian(a),
        Command::Export(a) => export::export(a),
        Command::Eval(a) => eval::eval(a),
        Command::Train(a) => train::train(a, &cli.global),
        Command::Bench(args::BenchCommand::Render(a)) => bench::bench_render(a),
        Command::Bench(args::BenchCommand::Sim(a)) => bench::bench_sim(a),
        Command::Bench(args::BenchCommand::Lattice(a)) => bench::bench_lattice(a, &cli.global),
        Command::Bench(args::BenchCommand::Segment(a)) => bench_segment::bench_segment(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => report(f),
    }
}

fn report(f: Failure) -> ExitCode {
    if !f.quiet {
        print_error(&f.error);
        if f.exit == Exit::Transient {
            eprintln!("(exit code 1: this may succeed if retried)");
        }
    }
    ExitCode::from(f.exit.code())
}

/// Prints an error on stderr, one `error:` line per problem of a spec.
pub fn print_error(error: &anyhow::Error) {
    let spec_errors = error.downcast_ref::<crate::spec::SpecErrors>().or_else(|| {
        match error.downcast_ref::<crate::job::JobError>() {
            Some(crate::job::JobError::Spec(errors)) => Some(errors),
            _ => None,
        }
    });
    match spec_errors {
        Some(errors) => errors.0.iter().for_each(|e| eprintln!("error: {e}")),
        None => eprintln!("error: {}", error_text(error)),
    }
}

/// The error and its causes, `: `-separated, leaving out a cause whose text the message already
/// holds (many error types print their source inside their own message).
fn error_text(error: &anyhow::Error) -> String {
    let mut text = error.to_string();
    for cause in error.chain().skip(1) {
        let cause = cause.to_string();
        if !text.contains(&cause) {
            text.push_str(": ");
            text.push_str(&cause);
        }
    }
    text
}

#[cfg(test)]
mod tests {
    use super::error_text;

    #[test]
    fn a_cause_already_in_the_message_is_not_repeated() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let e = crate::scene::load::SceneError::Write { path: "/x/s.ply".into(), source: io };
        let text = error_text(&anyhow::Error::new(e));
        assert_eq!(text, "cannot write scene file `/x/s.ply`: no such file");
        let wrapped = anyhow::anyhow!("outer").context("context");
        assert_eq!(error_text(&wrapped), "context: outer");
    }
}
