//! The error type that carries an exit code out of a command.

use std::fmt;

pub use crate::exit::{Exit, ExitClass};

/// An error on its way out of the program, with the exit code it maps to.
pub struct Failure {
    pub exit: Exit,
    pub error: anyhow::Error,
    /// Already reported to the user; print nothing more.
    pub quiet: bool,
}

impl Failure {
    pub fn new(exit: Exit, error: impl Into<anyhow::Error>) -> Self {
        Self { exit, error: error.into(), quiet: false }
    }
    pub fn spec(error: impl Into<anyhow::Error>) -> Self {
        Self::new(Exit::InvalidSpec, error)
    }
    pub fn input(error: impl Into<anyhow::Error>) -> Self {
        Self::new(Exit::BadInput, error)
    }
    pub fn transient(error: impl Into<anyhow::Error>) -> Self {
        Self::new(Exit::Transient, error)
    }
    /// Marks the failure as already reported.
    pub fn quiet(mut self) -> Self {
        self.quiet = true;
        self
    }
}

/// A library error that knows its exit class becomes a failure with that class.
impl<E> From<E> for Failure
where
    E: ExitClass + std::error::Error + Send + Sync + 'static,
{
    fn from(error: E) -> Self {
        Self::new(error.exit(), error)
    }
}

impl fmt::Debug for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?} ({:?})", self.error, self.exit)
    }
}

/// Adds an exit code to a `Result`'s error.
pub trait WithExit<T> {
    fn exit(self, exit: Exit) -> Result<T, Failure>;
}

impl<T, E: Into<anyhow::Error>> WithExit<T> for Result<T, E> {
    fn exit(self, exit: Exit) -> Result<T, Failure> {
        self.map_err(|e| Failure::new(exit, e))
    }
}
