//! SIGTERM, SIGINT and SIGUSR1 (Slurm's pre-timeout signal): the first asks the running stage to
//! stop at the next safe point and write a checkpoint (exit 75); a second ends the process at once
//! (exit 1: nothing was checkpointed, retry).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use signal_hook::consts::{SIGINT, SIGTERM, SIGUSR1};

/// Set once a stop was asked for.
#[derive(Debug, Clone, Default)]
pub struct StopRequest(Arc<AtomicBool>);

impl StopRequest {
    /// Registers the handlers. Without them (an error here) the process just cannot checkpoint on
    /// a signal, which the caller logs.
    pub fn install() -> std::io::Result<Self> {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [SIGTERM, SIGINT, SIGUSR1] {
            // Order matters: the shutdown check runs before the flag is set, so only a second
            // signal finds it set and exits.
            signal_hook::flag::register_conditional_shutdown(sig, 1, Arc::clone(&flag))?;
            signal_hook::flag::register(sig, Arc::clone(&flag))?;
        }
        Ok(Self(flag))
    }

    pub fn requested(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }

    /// The flag the job layer polls at frame ends.
    pub fn flag(&self) -> &AtomicBool {
        &self.0
    }
}
