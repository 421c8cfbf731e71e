//! Errors of the checkpoint module: each names the file and what is wrong with it.

use std::fmt;
use std::io;
use std::path::PathBuf;

use super::layout::PayloadError;
use super::payload::StateError;

/// Why a checkpoint or segment file cannot be used.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Unusable {
    /// It could not be opened or read (permissions, I/O error).
    Unreadable(String),
    /// It ends early: no footer or end magic (a file cut short, e.g. by a full disk).
    Truncated,
    /// Its content does not match its checksum (SHA-256 of the state, or an MCAP CRC).
    BadChecksum(String),
    /// It ends properly but has no summary or no chunk index to find its messages by.
    IndexMissing,
    /// It is a readable MCAP file but not one this program wrote, or its content is inconsistent.
    Invalid(String),
    /// It was written for another job: its run metadata records other inputs (or none).
    Foreign { found: Option<String>, expected: String },
    /// A frame or state message in it cannot be decoded.
    Payload(PayloadError),
}

impl fmt::Display for Unusable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Unusable::Unreadable(why) => write!(f, "it cannot be read ({why})"),
            Unusable::Truncated => {
                write!(f, "it is truncated (no MCAP footer at its end; the write did not finish)")
            }
            Unusable::BadChecksum(what) => write!(f, "its checksum does not match ({what})"),
            Unusable::IndexMissing => write!(f, "it has no summary or chunk index"),
            Unusable::Invalid(what) => write!(f, "its content is not valid ({what})"),
            Unusable::Foreign { found: Some(found), expected } => write!(
                f,
                "it belongs to another job (its inputs hash is {found}, this job's is {expected})"
            ),
            Unusable::Foreign { found: None, expected } => write!(
                f,
                "it records no inputs hash, so it cannot be shown to belong to this job \
                 (inputs hash {expected})"
            ),
            Unusable::Payload(why) => write!(f, "its content is not valid ({why})"),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("could not {action} {}: {source}", path.display())]
    Io {
        action: &'static str,
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{} is not usable: {reason}", path.display())]
    Unusable { path: PathBuf, reason: Unusable },
    #[error("no finished segment in {} holds frame {frame}", dir.display())]
    NoSuchFrame { dir: PathBuf, frame: u32 },
    #[error("cannot write {}: {what}", path.display())]
    BadInput { path: PathBuf, what: String },
    #[error("cannot write {}: {problem}", path.display())]
    BadState { path: PathBuf, problem: StateError },
}

impl CheckpointError {
    pub(crate) fn io(action: &'static str, path: impl Into<PathBuf>, source: io::Error) -> Self {
        Self::Io { action, path: path.into(), source }
    }

    pub(crate) fn unusable(path: impl Into<PathBuf>, reason: Unusable) -> Self {
        Self::Unusable { path: path.into(), reason }
    }

    /// The underlying I/O error kind, when there is one (e.g. `StorageFull` for a full disk).
    pub fn io_kind(&self) -> Option<io::ErrorKind> {
        match self {
            Self::Io { source, .. } => Some(source.kind()),
            _ => None,
        }
    }
}
