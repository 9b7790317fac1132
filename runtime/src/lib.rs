//! `eha-runtime`: the loops that run a stage's task, and what they need of the machine.
//!
//! - [`station`]: the clock master's loop (pacing, deadline, watchdog, safe state, status),
//!   around an [`eha_msg::Backend`];
//! - [`reactor`]: the controller's loop with its wait strategy, around an [`eha_msg::Controller`];
//! - [`in_process`]: a backend and a task stepped in one thread, in the station's order (the
//!   reference the multi-process rig is checked against);
//! - [`detect`]: the station's limit and error detectors;
//! - [`liveness`]: the station's watch on the controller process;
//! - [`clock`], [`stats`], [`rt`]: absolute sleeps, latency statistics, real-time settings;
//! - [`scratch`]: temporary folders that outlive no process;
//! - [`stage`]: what every stage's main shares (exit codes, the ready line, the rig file);
//! - [`child`]: child processes tied to their parent, and what /proc says of a process.

pub mod child;
pub mod clock;
pub mod detect;
pub mod in_process;
pub mod liveness;
pub mod reactor;
pub mod rt;
pub mod scratch;
pub mod stage;
pub mod station;
pub mod stats;
