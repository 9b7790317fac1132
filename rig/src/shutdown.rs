//! SIGINT/SIGTERM through signal-hook: a flag the loops poll at every tick. iceoryx2's own
//! signal handling is disabled on every node (see [`crate::bus::Bus::open`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

#[derive(Clone, Debug)]
pub struct Shutdown(Arc<AtomicBool>);

impl Shutdown {
    /// Registers SIGINT and SIGTERM. A second signal of either kind terminates the process at
    /// once (a stuck stage can still be killed from the keyboard).
    pub fn install() -> std::io::Result<Self> {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register_conditional_shutdown(sig, 130, flag.clone())?;
            signal_hook::flag::register(sig, flag.clone())?;
        }
        Ok(Self(flag))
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
