//! SIGINT/SIGTERM through signal-hook: a flag the loops poll at every tick. iceoryx2's own
//! signal handling is disabled on every node (see [`crate::bus::Bus::open`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The signal a stage gets when its launcher dies (`PR_SET_PDEATHSIG`).
pub const PARENT_GONE: std::ffi::c_int = signal_hook::consts::SIGHUP;

#[derive(Clone, Debug)]
pub struct Shutdown(Arc<AtomicBool>);

impl Shutdown {
    /// Registers SIGINT, SIGTERM and SIGHUP. A second SIGINT or SIGTERM terminates the process
    /// at once (a stuck stage can still be killed from the keyboard). SIGHUP stops gracefully
    /// however often it comes: it is a stage's parent-death signal ([`PARENT_GONE`]), which the
    /// kernel sends again each time the dying launcher's children pass to another of its
    /// threads, and a closed terminal sends it too.
    pub fn install() -> std::io::Result<Self> {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register_conditional_shutdown(sig, 130, flag.clone())?;
            signal_hook::flag::register(sig, flag.clone())?;
        }
        signal_hook::flag::register(PARENT_GONE, flag.clone())?;
        Ok(Self(flag))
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

    /// A flag that no signal sets (tests, in-process use).
    pub fn never() -> Self {
        Self(Arc::new(AtomicBool::new(false)))
    }

    pub fn requested(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }

    pub fn request(&self) {
        self.0.store(true, Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
