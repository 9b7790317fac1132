//! `eha-controller`: control laws, reference trajectories and state estimation, as pure code
//! (no bus, no I/O), plus the in-process closed loop.
//!
//! - [`law`]: the near input-output linearizing law (Eq 15 with physics.md §2-3) and a P law;
//! - [`gains`]: pole placement for Eq 14;
//! - [`reference`](mod@reference): x_d(t) with analytic derivatives up to the jerk;
//! - [`estimator`]: velocity from LVDT and accelerometer;
//! - [`closed_loop`]: plant and law stepped together, tick by tick.

pub mod closed_loop;
pub mod estimator;
pub mod gains;
pub mod law;
pub mod reference;

pub use closed_loop::{ClosedLoop, TickRecord};
pub use law::Controller;
