//! An exclusive BSD `flock` on a file: the scheduler's job locks and the job layer's stage locks.
//! The lock belongs to the open file description, so it lasts while this value lives and while
//! any child that was given the descriptor lives, and it goes with the process, however it ends.

use std::fs::{File, OpenOptions};
use std::io;
use std::os::fd::{AsRawFd, RawFd};
use std::path::Path;

/// An exclusive `flock` on a file, held while this value lives (and while any child that was
/// given the descriptor lives: a BSD lock belongs to the open file description, not the process).
#[derive(Debug)]
pub struct FileLock {
    file: File,
}

impl FileLock {
    /// Takes the lock without waiting; `None` when someone holds it.
    pub fn try_acquire(path: &Path) -> io::Result<Option<Self>> {
        Self::lock(path, libc::LOCK_EX | libc::LOCK_NB)
    }

    /// Takes the lock, waiting while someone holds it. For short critical sections only (a
    /// read-modify-write of one small file): a holder that never lets go blocks the caller.
    pub fn acquire(path: &Path) -> io::Result<Self> {
        Self::lock(path, libc::LOCK_EX)?.ok_or_else(|| io::Error::from(io::ErrorKind::WouldBlock))
    }

    fn lock(path: &Path, operation: libc::c_int) -> io::Result<Option<Self>> {
        // std opens with O_CLOEXEC, so other children never inherit the lock by accident.
        let file =
            OpenOptions::new().read(true).write(true).create(true).truncate(false).open(path)?;
        loop {
            // SAFETY: flock on a descriptor this function owns; no memory is involved.
            let rc = unsafe { libc::flock(file.as_raw_fd(), operation) };
            if rc == 0 {
                return Ok(Some(Self { file }));
            }
            let e = io::Error::last_os_error();
            match e.raw_os_error() {
                Some(libc::EINTR) => continue,
                Some(libc::EWOULDBLOCK) => return Ok(None),
                _ => return Err(e),
            }
        }
    }

    pub fn raw_fd(&self) -> RawFd {
        self.file.as_raw_fd()
    }
}
