//! Logs through tracing: human lines on stderr (colour only on a terminal), and JSON lines in the job's
//! `logs/` folder once it is known.

use std::fs::{File, OpenOptions};
use std::io::{self, IsTerminal, Write};
use std::path::Path;
use std::sync::Mutex;

use indicatif::ProgressBar;
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::MakeWriter;
use tracing_subscriber::prelude::*;

use crate::job::progress::RECORD_TARGET;

/// The JSON-lines log file of the current job, once `attach_file` has opened it.
static LOG_FILE: Mutex<Option<File>> = Mutex::new(None);
/// The progress bar on screen, so log lines print above it instead of through it.
static ACTIVE_BAR: Mutex<Option<ProgressBar>> = Mutex::new(None);

/// Sets up the global subscriber. `level` is used unless RUST_LOG is set.
pub fn init(level: &str) -> Result<(), String> {
    let filter = |progress: &str| {
        match std::env::var("RUST_LOG") {
            Ok(v) if !v.is_empty() => EnvFilter::try_new(format!("{v},{RECORD_TARGET}={progress}")),
            _ => EnvFilter::try_new(format!("warn,physsplat={level},{RECORD_TARGET}={progress}")),
        }
        .map_err(|e| {
            format!("invalid log level `{level}`: {e}; use error, warn, info, debug or trace")
        })
    };
    let stderr_layer = tracing_subscriber::fmt::layer()
        .with_writer(StderrWriter)
        .with_ansi(io::stderr().is_terminal())
        .with_target(false)
        .with_filter(filter("off")?);
    let file_layer = tracing_subscriber::fmt::layer()
        .json()
        .with_writer(FileWriter)
        .with_ansi(false)
        .with_filter(filter("debug")?);
    tracing_subscriber::registry()
        .with(stderr_layer)
        .with(file_layer)
        .try_init()
        .map_err(|e| e.to_string())
}

/// Appends JSON log lines to `path` from now on.
pub fn attach_file(path: &Path) -> io::Result<()> {
    let f = OpenOptions::new().create(true).append(true).open(path)?;
    *LOG_FILE.lock().unwrap_or_else(|e| e.into_inner()) = Some(f);
    Ok(())
}

/// Registers (or clears) the bar that log lines must not overwrite.
pub fn set_active_bar(bar: Option<ProgressBar>) {
    *ACTIVE_BAR.lock().unwrap_or_else(|e| e.into_inner()) = bar;
}

struct StderrWriter;

impl Write for StderrWriter {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let bar = ACTIVE_BAR.lock().unwrap_or_else(|e| e.into_inner()).clone();
        match bar {
            Some(bar) => bar.suspend(|| io::stderr().write_all(buf))?,
            None => io::stderr().write_all(buf)?,
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        io::stderr().flush()
    }
}

impl<'a> MakeWriter<'a> for StderrWriter {
    type Writer = StderrWriter;
    fn make_writer(&'a self) -> Self::Writer {
        StderrWriter
    }
}

struct FileWriter;

impl Write for FileWriter {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if let Some(f) = LOG_FILE.lock().unwrap_or_else(|e| e.into_inner()).as_mut() {
            f.write_all(buf)?;
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl<'a> MakeWriter<'a> for FileWriter {
    type Writer = FileWriter;
    fn make_writer(&'a self) -> Self::Writer {
        FileWriter
    }
}
