//! How the stages report progress: a sink the caller implements (bars or log lines on the
//! command line, nothing in tests), so the job layer draws nothing itself.

/// The tracing target of the progress records (fields `stage`, `done`, `total`, `first`,
/// `elapsed_s`) that the command line writes to a job's `logs/run.jsonl` and the dashboard reads
/// its rates from.
pub const RECORD_TARGET: &str = "physsplat::progress";

/// Receives the progress of one stage at a time.
pub trait Progress {
    /// A stage starts: `total` items, `done` of them finished already (a resumed run).
    fn begin(&mut self, stage: &'static str, total: u64, done: u64);
    /// `done` of the stage's items are finished.
    fn set(&mut self, done: u64);
    /// Text shown after the counts from the next update on (e.g. `812 substeps/s`).
    fn message(&mut self, text: String);
    /// The stage ended (done, failed or interrupted).
    fn end(&mut self);
}

/// Reports nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoProgress;

impl Progress for NoProgress {
    fn begin(&mut self, _: &'static str, _: u64, _: u64) {}
    fn set(&mut self, _: u64) {}
    fn message(&mut self, _: String) {}
    fn end(&mut self) {}
}
