//! Exit codes (fixed: farm adapters and the scheduler rely on them) and the trait by which a
//! library error says which one it maps to, so no call site picks an exit code by hand.
//!
//! The codes are those of `reference/checkpoints-and-farm.md`.

/// The process exit codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Exit {
    /// Done.
    Done = 0,
    /// Failed, worth retrying (I/O trouble, a missing tool).
    Transient = 1,
    /// Invalid job spec or command line: never retry.
    InvalidSpec = 2,
    /// Bad input data (unreadable PLY, camera file, dataset): never retry.
    BadInput = 3,
    /// The simulation went unstable: never retry as is.
    Unstable = 4,
    /// Ran, and found a regression against a baseline (`bench lattice --baseline`): a result, not
    /// a failure to retry.
    Regression = 5,
    /// Interrupted by a signal after writing a checkpoint: requeue.
    Interrupted = 75,
    /// GPU error: retry on another host.
    Gpu = 76,
}

impl Exit {
    pub fn code(self) -> u8 {
        self as u8
    }
}

/// An error that knows its exit class.
pub trait ExitClass {
    fn exit(&self) -> Exit;
}
