//! `eha-controller`: the built-in control laws, reference trajectories, state estimation and
//! the rig file's controller, as pure code: no bus, no I/O, no iceoryx2 in the dependency tree.
//!
//! - [`law`]: the near input-output linearizing law (docs/physics.md, "The control law") and a
//!   P law;
//! - [`gains`]: pole placement for the error dynamics;
//! - [`reference`](mod@reference): x_d(t) with analytic derivatives up to the jerk;
//! - [`estimator`]: velocity from LVDT and accelerometer;
//! - [`rig_controller`]: the law of the rig file's `[controller]` as an [`eha_msg::Controller`]
//!   like any other, tunable live.

pub mod estimator;
pub mod gains;
pub mod law;
pub mod reference;
pub mod rig_controller;

pub use law::Law;
pub use rig_controller::RigController;

use eha_config::RigFile;
use eha_model::{Plant, PlantState};

/// The plant's state on the reference at t = 0: x = x_d(0), v = ẋ_d(0) and the load pressure
/// that gives ẍ_d(0) against the plant's true friction (docs/physics.md, "Initial state").
/// Where the launcher starts the emulator, so that nothing saturates at the first tick.
pub fn initial_state(rig: &RigFile) -> PlantState {
    let r = reference::Reference::new(&rig.reference).at(0.0);
    Plant::equilibrium(&rig.actuator, &rig.plant, r.x, r.v, r.a)
}
