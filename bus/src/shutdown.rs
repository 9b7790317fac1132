//! SIGINT/SIGTERM through signal-hook: a flag the loops poll at every tick. iceoryx2's own
//! signal handling is disabled on every node (see [`crate::Bus::open`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The signal a stage gets when its launcher dies (`PR_SET_PDEATHSIG`).
pub const PARENT_GONE: std::ffi::c_int = signal_hook::consts::SIGHUP;

/// A stage's stop request: from a signal, or from the stage itself when it cannot go on
/// ([`Shutdown::fail`]).
#[derive(Clone, Debug)]
pub struct Shutdown {
    flag: Arc<AtomicBool>,
    failure: Arc<std::sync::OnceLock<String>>,
    /// When this process first asked how long ago the stop came ([`Shutdown::since_stop`]).
    stopping: Arc<std::sync::OnceLock<std::time::Instant>>,
}

impl Shutdown {
    /// Registers SIGINT, SIGTERM and SIGHUP. A second SIGINT or SIGTERM terminates the process
    /// at once (a stuck stage can still be killed from the keyboard). SIGHUP stops gracefully
    /// however often it comes: it is a stage's parent-death signal ([`PARENT_GONE`]), which the
    /// kernel sends again each time the dying launcher's children pass to another of its
    /// threads, and a closed terminal sends it too.
    ///
    /// A thread of its own takes the signals for the loops, which [`shield`] themselves.
    pub fn install() -> std::io::Result<Self> {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register_conditional_shutdown(sig, 130, flag.clone())?;
            signal_hook::flag::register(sig, flag.clone())?;
        }
        signal_hook::flag::register(PARENT_GONE, flag.clone())?;
        std::thread::Builder::new()
            .name("signals".into())
            .spawn(|| {
                // Whatever mask this thread inherited (a launcher's shielded thread), it takes
                // the signals.
                let _ = mask_stop_signals(libc::SIG_UNBLOCK);
                loop {
                    std::thread::park();
                }
            })?;
        Ok(Self::with(flag))
    }

    /// Runs `f` on a thread of its own when a stop signal arrives; until then the thread
    /// is blocked. It has the scheduling class of the caller at this call, whatever the
    /// caller's threads do later.
    pub fn on_signal(f: impl FnOnce() + Send + 'static) -> std::io::Result<()> {
        let mut signals = signal_hook::iterator::Signals::new([
            signal_hook::consts::SIGINT,
            signal_hook::consts::SIGTERM,
            PARENT_GONE,
        ])?;
        std::thread::Builder::new()
            .name("on-signal".into())
            .spawn(move || {
                if signals.forever().next().is_some() {
                    f();
                }
            })?;
        Ok(())
    }

    fn with(flag: Arc<AtomicBool>) -> Self {
        Self {
            flag,
            failure: Default::default(),
            stopping: Default::default(),
        }
    }

    /// A flag that no signal sets (tests, in-process use).
    pub fn never() -> Self {
        Self::with(Arc::new(AtomicBool::new(false)))
    }

    pub fn requested(&self) -> bool {
        self.flag.load(Ordering::Relaxed)
    }

    pub fn request(&self) {
        self.flag.store(true, Ordering::Relaxed)
    }

    /// Stops the stage in order because it cannot go on; the first reason is kept.
    pub fn fail(&self, why: String) {
        let _ = self.failure.set(why);
        self.request();
    }

    /// How long this process has been stopping: from the first call after the request, on
    /// any clone (a signal sets only a flag), so that every port of the process shares one
    /// patience; `None` before a request.
    pub fn since_stop(&self) -> Option<std::time::Duration> {
        self.requested()
            .then(|| self.stopping.get_or_init(std::time::Instant::now).elapsed())
    }

    /// Why the stage stopped itself, if it did ([`Shutdown::fail`]).
    pub fn failure(&self) -> Option<&str> {
        self.failure.get().map(String::as_str)
    }
}

/// Keeps the stop signals off the calling thread until dropped (the [`Shutdown::install`]
/// thread takes them). A loop holds one: a signal that lands on it ends its wait early
/// (EINTR), and iceoryx2's wait for room in a full lossless queue then fails the send
/// ("adaptive wait failed"), which ended a stage without its report.
pub struct Shield(libc::sigset_t);

pub fn shield() -> std::io::Result<Shield> {
    mask_stop_signals(libc::SIG_BLOCK).map(Shield)
}

impl Drop for Shield {
    fn drop(&mut self) {
        // SAFETY: restores the mask pthread_sigmask gave back when the shield was made.
        unsafe { libc::pthread_sigmask(libc::SIG_SETMASK, &self.0, std::ptr::null_mut()) };
    }
}

/// Blocks or unblocks SIGINT, SIGTERM and SIGHUP for the calling thread; returns the mask
/// before.
fn mask_stop_signals(how: libc::c_int) -> std::io::Result<libc::sigset_t> {
    // SAFETY: both sets are initialised (sigemptyset, zeroed) before use; pthread_sigmask
    // reads the one and writes the other.
    let (rc, old) = unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        let mut old: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        for sig in [libc::SIGINT, libc::SIGTERM, PARENT_GONE] {
            libc::sigaddset(&mut set, sig);
        }
        (libc::pthread_sigmask(how, &set, &mut old), old)
    };
    if rc == 0 {
        Ok(old)
    } else {
        Err(std::io::Error::from_raw_os_error(rc))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every clone of a shutdown counts the stop from one instant.
    #[test]
    fn clones_share_the_time_since_the_stop() {
        let a = Shutdown::never();
        let b = a.clone();
        assert!(a.since_stop().is_none());
        a.request();
        let first = a.since_stop().unwrap();
        std::thread::sleep(std::time::Duration::from_millis(20));
        assert!(b.since_stop().unwrap() >= first + std::time::Duration::from_millis(20));
    }

    #[test]
    fn on_signal_runs_its_action_when_sigterm_arrives() {
        let (tx, rx) = std::sync::mpsc::channel();
        Shutdown::on_signal(move || tx.send(()).unwrap()).unwrap();
        assert!(rx.try_recv().is_err(), "not before the signal");
        // SAFETY: raise(3) with a signal that on_signal handles.
        unsafe { libc::raise(libc::SIGTERM) };
        rx.recv_timeout(std::time::Duration::from_secs(10))
            .expect("the action ran after SIGTERM");
    }
}
