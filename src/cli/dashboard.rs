//! `physsplat dashboard`: serves [`crate::dashboard`] until SIGINT or SIGTERM.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Args;

use super::exit::{Exit, Failure};
use super::farm::QueueArg;
use crate::dashboard::{Dashboard, DashboardError, DashboardOptions, read_token};

#[derive(Debug, Args)]
pub struct DashboardArgs {
    #[command(flatten)]
    pub queue: QueueArg,
    /// Address and port to listen on (port 0 picks a free one; the address is printed).
    #[arg(long, default_value = "127.0.0.1:8750", value_name = "ADDR:PORT")]
    pub listen: SocketAddr,
    /// A file whose first line is the secret (16 or more characters) every request must carry;
    /// required to listen on an address other than loopback.
    #[arg(long, value_name = "FILE")]
    pub token_file: Option<PathBuf>,
    /// Relative paths in specs submitted through the page are relative to this folder (default:
    /// the current folder). The specs themselves are saved in the queue's `dashboard/specs/`.
    #[arg(long, value_name = "DIR")]
    pub specs_root: Option<PathBuf>,
}

fn failure(e: DashboardError) -> Failure {
    match e {
        e @ (DashboardError::NeedsToken(_) | DashboardError::ShortToken { .. }) => Failure::spec(e),
        e @ DashboardError::Io { .. } => Failure::new(Exit::BadInput, e),
        e => Failure::transient(e),
    }
}

pub fn dashboard(args: &DashboardArgs) -> Result<(), Failure> {
    let token = args.token_file.as_deref().map(read_token).transpose().map_err(failure)?;
    let opts = DashboardOptions {
        queue: args.queue.dir(),
        listen: args.listen,
        token,
        specs_root: args.specs_root.clone().unwrap_or_else(|| PathBuf::from(".")),
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| {
            Failure::transient(anyhow::anyhow!("cannot start the server's runtime: {e}"))
        })?;
    runtime.block_on(async {
        let dashboard = Dashboard::bind(opts.clone()).await.map_err(failure)?;
        let addr = dashboard.addr();
        // The one line on stdout: scripts (and the tests) read the address from it.
        println!("dashboard on http://{addr}/ for the queue {}", opts.queue.display());
        tracing::info!("serving the queue {} on http://{addr}/", opts.queue.display());
        dashboard.serve(shutdown_signal()).await.map_err(failure)
    })
}

async fn shutdown_signal() {
    use tokio::signal::unix::{SignalKind, signal};
    let (Ok(mut term), Ok(mut int)) =
        (signal(SignalKind::terminate()), signal(SignalKind::interrupt()))
    else {
        return std::future::pending().await;
    };
    tokio::select! {
        _ = term.recv() => {}
        _ = int.recv() => {}
    }
    tracing::info!("the dashboard stops");
}
