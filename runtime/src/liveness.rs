//! The station's own view of whether the rig's controller process lives.
//!
//! A controller holds the rig's controller part ([`eha_bus::hold`]): an exclusive `flock`
//! on a file that keeps its pid. A thread of the station finds that holder, opens a pidfd of
//! it and blocks in `poll` until the process ends; the kernel makes the pidfd readable as the
//! process exits, however it exits (kill -9 included), whoever started it. Between
//! controllers (before the first, after a death, during a restart's backoff) the thread looks
//! for a new holder every millisecond.
//!
//! The pidfd is readable only once the kernel has torn the process down, which takes it
//! 1.2-1.5 ms for a controller on the VM of BENCHMARKS.md (0.3 ms for `sleep`): six ticks at
//! 5 kHz. A killed process stops answering at once, though, and the kernel marks it exiting
//! (`PF_EXITING` in `/proc/<pid>/stat`) before that teardown. So while a command is late the
//! station also reads that flag ([`ControllerWatch::gone`]), every [`PROBE_EVERY_NS`] from
//! [`PROBE_AFTER_NS`] after the sample on: an answer in time costs the tick one atomic load.
//!
//! A process that answers on `command` without holding the controller part has no pid to
//! watch: for such a controller the station's watchdog is the only detector.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU64, Ordering};
use std::time::Duration;

use eha_bus::{BusError, Role, lock_path};

/// A command this late makes the station look at the controller's exiting flag, and again
/// this often while it stays away, ns (a read of `/proc/<pid>/stat` takes 2-5 µs).
pub const PROBE_AFTER_NS: u64 = 20_000;
pub const PROBE_EVERY_NS: u64 = 20_000;
/// `PF_EXITING` of the kernel's task flags: set as the process starts to exit.
const PF_EXITING: u64 = 0x4;

/// How long the thread waits in one `poll` before it looks at its stop flag, ms.
const POLL_MS: i32 = 50;
/// How often the thread looks for a holder while there is none.
const SEARCH: Duration = Duration::from_millis(1);

/// What the thread found: the holder now (0: none), the deaths so far and the pid of the
/// latest.
#[derive(Default)]
struct Seen {
    holder: AtomicI32,
    deaths: AtomicU64,
    last_dead: AtomicI32,
}

/// Counts the deaths of the rig's controller processes, from a thread of its own, and looks
/// at whether the current one is exiting.
pub struct ControllerWatch {
    seen: Arc<Seen>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    /// `/proc/<pid>/stat` of the holder, opened by the station's loop when the holder changes.
    stat: Option<(i32, std::fs::File)>,
    deaths_seen: u64,
    /// The pid whose death [`ControllerWatch::gone`] reported last: each death is reported
    /// once, by whichever of the flag and the pidfd shows it first.
    reported: i32,
    next_probe_ns: u64,
}

impl ControllerWatch {
    /// Watches the controller part of `rig_id`.
    pub fn start(rig_id: &str) -> Result<Self, BusError> {
        let path = lock_path(rig_id, Role::Controller)?;
        let seen = Arc::new(Seen::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (d, s) = (seen.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("controller-watch".into())
            .spawn(move || watch(&path, &d, &s))
            .map_err(|e| BusError::Iox {
                what: "controller watch".into(),
                detail: e.to_string(),
            })?;
        Ok(Self {
            seen,
            stop,
            thread: Some(thread),
            stat: None,
            deaths_seen: 0,
            reported: 0,
            next_probe_ns: u64::MAX,
        })
    }

    /// How many controller processes have ended since [`ControllerWatch::start`].
    pub fn deaths(&self) -> u64 {
        self.seen.deaths.load(Ordering::Acquire)
    }

    /// A command is awaited from `since_ns` on: [`ControllerWatch::gone`] probes the exiting
    /// flag from [`PROBE_AFTER_NS`] after it.
    pub fn await_from(&mut self, since_ns: u64) {
        self.next_probe_ns = since_ns + PROBE_AFTER_NS;
    }

    /// Whether a controller died (or is dying) that this method has not reported yet. At
    /// `now_ns` after [`ControllerWatch::await_from`]'s probe time, it also reads the
    /// holder's exiting flag.
    pub fn gone(&mut self, now_ns: u64) -> bool {
        let deaths = self.deaths();
        if deaths != self.deaths_seen {
            self.deaths_seen = deaths;
            self.stat = None;
            let pid = self.seen.last_dead.load(Ordering::Acquire);
            return std::mem::replace(&mut self.reported, pid) != pid;
        }
        if now_ns < self.next_probe_ns {
            return false;
        }
        self.next_probe_ns = now_ns + PROBE_EVERY_NS;
        let holder = self.seen.holder.load(Ordering::Acquire);
        if holder == 0 || holder == self.reported || !self.exiting(holder) {
            return false;
        }
        self.reported = holder;
        self.stat = None;
        true
    }

    fn exiting(&mut self, holder: i32) -> bool {
        if self.stat.as_ref().is_none_or(|(pid, _)| *pid != holder) {
            match std::fs::File::open(format!("/proc/{holder}/stat")) {
                Ok(f) => self.stat = Some((holder, f)),
                Err(_) => return false,
            }
        }
        let (_, file) = self.stat.as_ref().expect("opened above");
        exiting(file)
    }
}

/// Whether the process of a `/proc/<pid>/stat` file has started to exit (or is gone).
fn exiting(stat: &std::fs::File) -> bool {
    use std::os::unix::fs::FileExt;
    let mut buf = [0u8; 512];
    let Ok(n) = stat.read_at(&mut buf, 0) else {
        return true;
    };
    task_flags(&buf[..n]).is_none_or(|f| f & PF_EXITING != 0)
}

/// The `flags` field of a `/proc/<pid>/stat` line: the seventh after the command name, which
/// is in parentheses and may hold any character.
fn task_flags(stat: &[u8]) -> Option<u64> {
    let after = stat.iter().rposition(|&b| b == b')')? + 1;
    let text = std::str::from_utf8(&stat[after..]).ok()?;
    text.split_ascii_whitespace().nth(6)?.parse().ok()
}

impl Drop for ControllerWatch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn watch(path: &std::path::Path, seen: &Seen, stop: &AtomicBool) {
    while !stop.load(Ordering::Acquire) {
        let Some((pid, pidfd)) = holder(path) else {
            std::thread::sleep(SEARCH);
            continue;
        };
        tracing::debug!(pid, "watching the controller process");
        seen.holder.store(pid, Ordering::Release);
        let ended = wait_exit(&pidfd, stop);
        seen.holder.store(0, Ordering::Release);
        match ended {
            Ok(true) => {
                seen.last_dead.store(pid, Ordering::Release);
                seen.deaths.fetch_add(1, Ordering::AcqRel);
                tracing::warn!(pid, "the controller process ended");
            }
            Ok(false) => return,
            Err(e) => {
                tracing::warn!(pid, "watching the controller process: {e}");
                std::thread::sleep(SEARCH);
            }
        }
    }
}

/// The live process that holds the lock at `path`, with a pidfd of it. `None` when the file
/// is missing, names no pid, or nobody holds its lock (a stale pid, maybe reused by now).
fn holder(path: &std::path::Path) -> Option<(i32, OwnedFd)> {
    let file = std::fs::File::open(path).ok()?;
    let pid = read_pid(&file)?;
    let pidfd = pidfd_open(pid).ok()?;
    // Opened before the lock test: if the pid is held now, the pidfd is of that holder, not
    // of a process that reuses the pid later.
    if !is_locked(&file) || read_pid(&file) != Some(pid) {
        return None;
    }
    Some((pid, pidfd))
}

fn read_pid(file: &std::fs::File) -> Option<i32> {
    use std::io::{Read, Seek};
    let mut f = file;
    f.rewind().ok()?;
    let mut text = String::new();
    f.read_to_string(&mut text).ok()?;
    text.trim().parse().ok().filter(|&p: &i32| p > 0)
}

/// Whether another process holds an exclusive lock on `file`. The shared lock this takes to
/// find out lasts a few µs; a claim waits such holds out ([`eha_bus::claim`]).
fn is_locked(file: &std::fs::File) -> bool {
    let fd = file.as_raw_fd();
    // SAFETY: flock on a descriptor we own.
    if unsafe { libc::flock(fd, libc::LOCK_SH | libc::LOCK_NB) } == 0 {
        // SAFETY: as above.
        unsafe { libc::flock(fd, libc::LOCK_UN) };
        return false;
    }
    std::io::Error::last_os_error().kind() == std::io::ErrorKind::WouldBlock
}

fn pidfd_open(pid: i32) -> std::io::Result<OwnedFd> {
    // SAFETY: pidfd_open takes a pid and flags and returns a new descriptor or -1.
    let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid, 0) };
    if fd < 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: the kernel just gave us this descriptor.
    Ok(unsafe { OwnedFd::from_raw_fd(fd as i32) })
}

/// Blocks until the process of `pidfd` ends (`Ok(true)`) or `stop` is set (`Ok(false)`).
fn wait_exit(pidfd: &OwnedFd, stop: &AtomicBool) -> std::io::Result<bool> {
    let mut p = libc::pollfd {
        fd: pidfd.as_raw_fd(),
        events: libc::POLLIN,
        revents: 0,
    };
    loop {
        if stop.load(Ordering::Acquire) {
            return Ok(false);
        }
        // SAFETY: one pollfd that lives on this stack frame.
        let n = unsafe { libc::poll(&mut p, 1, POLL_MS) };
        if n > 0 {
            return Ok(true);
        }
        if n < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(e);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wait_for(what: &str, f: impl Fn() -> bool) {
        for _ in 0..5000 {
            if f() {
                return;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        panic!("{what}");
    }

    /// A holder of a lock file in a child process: its death is counted once; a file nobody
    /// holds (the stale pid of a process that is gone) is not a holder.
    #[test]
    fn the_flags_come_after_the_command_name_whatever_it_holds() {
        let line = b"4242 (a ) b (c) R 1 4242 4242 0 -1 4194560 120 0 0 0";
        assert_eq!(task_flags(line), Some(4_194_560));
        assert_eq!(task_flags(b"4242 (cut"), None);
    }

    #[test]
    fn a_holders_death_is_counted_and_a_stale_pid_is_not_watched() {
        let dir = crate::scratch::fresh("eha-liveness-", "t").unwrap();
        let path = dir.join("c.lock");
        // A child that takes the lock, writes its pid and sleeps until killed.
        let script = format!(
            "exec 9>{p}; flock -x 9; echo $$ >{p}; exec sleep 60",
            p = path.display()
        );
        let mut child = std::process::Command::new("sh")
            .args(["-c", &script])
            .spawn()
            .unwrap();
        wait_for("the child holds the lock", || {
            holder(&path).is_some_and(|(p, _)| p == child.id() as i32)
        });
        let seen = Arc::new(Seen::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (d, s, p) = (seen.clone(), stop.clone(), path.clone());
        let t = std::thread::spawn(move || watch(&p, &d, &s));
        let pid = child.id() as i32;
        wait_for("the holder is seen", || {
            seen.holder.load(Ordering::Acquire) == pid
        });
        assert_eq!(seen.deaths.load(Ordering::Acquire), 0);
        let stat = std::fs::File::open(format!("/proc/{pid}/stat")).unwrap();
        assert!(!exiting(&stat));
        child.kill().unwrap();
        wait_for("the death is counted", || {
            seen.deaths.load(Ordering::Acquire) == 1
        });
        // A zombie not yet reaped is exiting too.
        assert!(exiting(&stat));
        child.wait().unwrap();
        assert!(exiting(&stat));
        // The file still names the dead child, and nobody holds its lock.
        assert!(holder(&path).is_none());
        std::thread::sleep(Duration::from_millis(20));
        assert_eq!(seen.deaths.load(Ordering::Acquire), 1);
        assert_eq!(seen.holder.load(Ordering::Acquire), 0);
        stop.store(true, Ordering::Release);
        t.join().unwrap();
    }
}
