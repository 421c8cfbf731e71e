//! The few operating-system calls the scheduler needs, through `libc`: BSD `flock` locks (from
//! `crate::lock`), passing a locked descriptor to a child, process identity from `/proc`, and
//! signalling process groups.

use std::io;
use std::os::fd::RawFd;
use std::os::unix::process::CommandExt;

pub use crate::lock::FileLock;

/// Makes `cmd`'s process keep `fd` open across exec, so it shares the lock on it.
pub fn inherit_fd(cmd: &mut std::process::Command, fd: RawFd) {
    // SAFETY: the hook runs between fork and exec and only calls fcntl, which is
    // async-signal-safe; it touches no memory of the parent.
    unsafe {
        cmd.pre_exec(move || {
            if libc::fcntl(fd, libc::F_SETFD, 0) == -1 {
                return Err(io::Error::last_os_error());
            }
            Ok(())
        });
    }
}

/// This machine's host name.
pub fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is valid for its length; gethostname writes at most that many bytes.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    if rc != 0 {
        return "localhost".to_string();
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

/// `/proc/<pid>/stat` fields after the command name: state, and the start time in ticks.
fn proc_stat(pid: u32) -> Option<(char, u64)> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name may hold spaces and parentheses; the fields start after the last `)`.
    let rest = &text[text.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let state = fields.first()?.chars().next()?;
    // Field 22 of the file is the 20th after the name.
    let start = fields.get(19)?.parse().ok()?;
    Some((state, start))
}

/// The start time of a process (Linux; `None` elsewhere or when it does not exist).
pub fn process_start(pid: u32) -> Option<u64> {
    proc_stat(pid).map(|(_, start)| start)
}

fn pid_exists(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else { return false };
    // SAFETY: signal 0 only checks that the process exists and may be signalled.
    let rc = unsafe { libc::kill(pid, 0) };
    rc == 0 || io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// Whether `pid` is still the process that started at `start` (zombies included).
fn same_process(pid: u32, start: Option<u64>) -> bool {
    match (proc_stat(pid), start) {
        (Some((_, now)), Some(then)) => now == then,
        (Some(_), None) => true,
        (None, _) => pid_exists(pid) && start.is_none(),
    }
}

/// Whether the process `pid` that started at `start` still runs (a zombie does not).
pub fn process_alive(pid: u32, start: Option<u64>) -> bool {
    match proc_stat(pid) {
        Some((state, _)) if state == 'Z' || state == 'X' => false,
        Some(_) => same_process(pid, start),
        None => same_process(pid, start),
    }
}

fn group_exists(pgid: u32) -> bool {
    let Ok(pgid) = libc::pid_t::try_from(pgid) else { return false };
    // SAFETY: signal 0 to a group only checks that it has members.
    unsafe { libc::kill(-pgid, 0) == 0 }
}

/// Whether the process group led by `pid` (started at `start`) is still that group: its leader is
/// the same process, or the leader is gone but members remain (Linux never hands out a pid that
/// is still in use as a group id, so the group cannot be someone else's).
pub fn group_is(pid: u32, start: Option<u64>) -> bool {
    if pid_exists(pid) { same_process(pid, start) } else { group_exists(pid) }
}

/// Sends `signal` to the process group `pgid`.
pub fn signal_group(pgid: u32, signal: i32) -> io::Result<()> {
    let pgid =
        libc::pid_t::try_from(pgid).map_err(|_| io::Error::from(io::ErrorKind::InvalidInput))?;
    if pgid <= 1 {
        return Err(io::Error::from(io::ErrorKind::InvalidInput));
    }
    // SAFETY: kill takes plain integers.
    if unsafe { libc::kill(-pgid, signal) } == 0 { Ok(()) } else { Err(io::Error::last_os_error()) }
}

pub const SIGTERM: i32 = libc::SIGTERM;
pub const SIGKILL: i32 = libc::SIGKILL;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lock_excludes_a_second_holder_until_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("lock");
        let a = FileLock::try_acquire(&p).unwrap().expect("free at first");
        assert!(FileLock::try_acquire(&p).unwrap().is_none(), "a second description is refused");
        drop(a);
        assert!(FileLock::try_acquire(&p).unwrap().is_some());
    }

    #[test]
    fn a_child_given_the_descriptor_keeps_the_lock_after_the_parent_lets_go() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("lock");
        let lock = FileLock::try_acquire(&p).unwrap().unwrap();
        let mut cmd = std::process::Command::new("sleep");
        cmd.arg("0.5");
        inherit_fd(&mut cmd, lock.raw_fd());
        let mut child = cmd.spawn().unwrap();
        drop(lock);
        assert!(FileLock::try_acquire(&p).unwrap().is_none(), "the child holds it");
        child.wait().unwrap();
        assert!(FileLock::try_acquire(&p).unwrap().is_some(), "released when the child ends");
    }

    #[test]
    fn children_not_given_the_descriptor_do_not_hold_the_lock() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("lock");
        let lock = FileLock::try_acquire(&p).unwrap().unwrap();
        let mut child = std::process::Command::new("sleep").arg("5").spawn().unwrap();
        drop(lock);
        // A child that another test thread forks at this moment holds a copy of the descriptor
        // until its exec closes it: allow that instant, not the 5 s the sleeping child lives.
        let start = std::time::Instant::now();
        let mut free = false;
        while !free && start.elapsed() < std::time::Duration::from_secs(1) {
            free = FileLock::try_acquire(&p).unwrap().is_some();
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        child.kill().unwrap();
        child.wait().unwrap();
        assert!(free, "the child that was not given the descriptor holds the lock");
    }

    #[test]
    fn process_identity() {
        let me = std::process::id();
        let start = process_start(me);
        assert!(process_alive(me, start));
        if let Some(s) = start {
            assert!(!process_alive(me, Some(s + 1)), "a different start time is another process");
        }
        let mut child = std::process::Command::new("sleep").arg("5").spawn().unwrap();
        let pid = child.id();
        let start = process_start(pid);
        assert!(process_alive(pid, start));
        child.kill().unwrap();
        child.wait().unwrap();
        assert!(!process_alive(pid, start), "gone once reaped");
        assert!(!hostname().is_empty());
    }
}
