//! Progress of long work: an indicatif bar on a terminal, plain log lines otherwise, or Open Job
//! Description lines (`openjd_progress: N`) on stdout.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

use super::args::ProgressMode;
use super::logging;

/// Reports progress of one stage.
pub struct Progress {
    label: &'static str,
    total: u64,
    bar: Option<ProgressBar>,
    plain: bool,
    openjd: bool,
    started: Instant,
    last_line: Instant,
    /// Shown after the counts: the stage's own rate or state.
    message: String,
    /// The count last reported, so a repeated final count prints no second line.
    reported: Option<u64>,
    /// The count when the stage began (a resumed stage starts past 0), and when the last
    /// progress record went to the job's log.
    first: Option<u64>,
    last_record: Option<Instant>,
}

/// Progress records in the job's JSON-lines log at most this often: the wall-clock rates a
/// dashboard plots come from them (never from the outputs, which must stay byte-identical).
const RECORD_INTERVAL: Duration = Duration::from_secs(1);

/// Plain progress lines at most this often.
const PLAIN_INTERVAL: Duration = Duration::from_secs(5);

impl Progress {
    pub fn new(mode: ProgressMode, label: &'static str, total: u64) -> Self {
        let terminal = std::io::stderr().is_terminal();
        let use_bar = matches!(mode, ProgressMode::Bar) || (mode == ProgressMode::Auto && terminal);
        let bar = use_bar.then(|| {
            let bar = ProgressBar::new(total);
            let style = ProgressStyle::with_template(
                "{prefix:>8} [{bar:36.cyan/blue}] {pos}/{len} {per_sec} ETA {eta} {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
            bar.set_style(style);
            bar.set_prefix(label);
            logging::set_active_bar(Some(bar.clone()));
            bar
        });
        let openjd = mode == ProgressMode::Openjd;
        if openjd {
            println!("openjd_status: {label}");
        }
        let now = Instant::now();
        Self {
            label,
            total,
            bar,
            plain: mode == ProgressMode::Plain || (mode == ProgressMode::Auto && !terminal),
            openjd,
            started: now,
            last_line: now,
            message: String::new(),
            reported: None,
            first: None,
            last_record: None,
        }
    }

    /// `done` items of `total` are finished.
    pub fn set(&mut self, done: u64) {
        if let Some(bar) = &self.bar {
            bar.set_position(done);
        }
        if self.reported == Some(done) {
            return;
        }
        self.reported = Some(done);
        let now = Instant::now();
        let last = done >= self.total;
        let first = *self.first.get_or_insert(done);
        if last || self.last_record.is_none_or(|t| now - t >= RECORD_INTERVAL) {
            let elapsed_s = (now - self.started).as_secs_f64();
            tracing::debug!(
                target: crate::job::progress::RECORD_TARGET,
                stage = self.label,
                done,
                total = self.total,
                first,
                elapsed_s,
                "progress"
            );
            self.last_record = Some(now);
        }
        if self.plain && (now - self.last_line >= PLAIN_INTERVAL || last) {
            let secs = (now - self.started).as_secs_f64();
            let rate = if secs > 0.0 { done as f64 / secs } else { 0.0 };
            let msg =
                if self.message.is_empty() { String::new() } else { format!(" {}", self.message) };
            tracing::info!("{}: {done}/{} ({rate:.2}/s){msg}", self.label, self.total);
            self.last_line = now;
        }
        if self.openjd {
            let pct = if self.total == 0 { 100.0 } else { 100.0 * done as f64 / self.total as f64 };
            println!("openjd_progress: {pct:.1}");
            let _ = std::io::stdout().flush();
        }
    }

    /// Text shown after the counts from the next update on (e.g. `812 substeps/s`).
    pub fn set_message(&mut self, message: String) {
        if let Some(bar) = &self.bar {
            bar.set_message(message.clone());
        }
        self.message = message;
    }

    /// Seconds since the stage started.
    pub fn elapsed(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
            logging::set_active_bar(None);
        }
    }
}

/// The job layer's progress sink: one [`Progress`] per stage, in the chosen mode.
pub struct Reporter {
    mode: ProgressMode,
    stage: Option<Progress>,
}

impl Reporter {
    pub fn new(mode: ProgressMode) -> Self {
        Self { mode, stage: None }
    }
}

impl crate::job::Progress for Reporter {
    fn begin(&mut self, stage: &'static str, total: u64, done: u64) {
        // The previous stage's bar goes first, so two never share the screen.
        self.stage = None;
        let mut p = Progress::new(self.mode, stage, total);
        p.set(done);
        self.stage = Some(p);
    }

    fn set(&mut self, done: u64) {
        if let Some(p) = &mut self.stage {
            p.set(done);
        }
    }

    fn message(&mut self, text: String) {
        if let Some(p) = &mut self.stage {
            p.set_message(text);
        }
    }

    fn end(&mut self) {
        self.stage = None;
    }
}
