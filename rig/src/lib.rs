//! `eha-rig`: the framework every stage shares.
//!
//! - [`msg`]: the fixed-layout samples (ARCHITECTURE.md, "Processes and data flow") and their layout fingerprints;
//! - [`config`]: the rig file (every key in docs/rig-file.md);
//! - [`bus`]: the iceoryx2 node, one builder per service, layout checks, dead-node cleanup;
//! - [`detect`]: the station's limit and error detectors;
//! - [`liveness`]: the station's watch on the controller process;
//! - [`station`]: the clock master's loop (pacing, deadline, watchdog, safe state, status);
//! - [`reactor`]: the controller-side loop with its wait strategy;
//! - [`clock`], [`stats`], [`shutdown`]: absolute sleeps, latency statistics, signals;
//! - [`scratch`]: temporary folders that outlive no process.

pub mod bus;
pub mod clock;
pub mod config;
pub mod detect;
pub mod liveness;
pub mod msg;
pub mod reactor;
pub mod rt;
pub mod scratch;
pub mod shutdown;
pub mod station;
pub mod stats;

pub use config::{ConfigError, RigFile};
pub use msg::{
    CommandSample, Message, SensorSample, StageSample, StatusSample, TelemetrySample, TruthSample,
    TuningSample,
};
