//! `eha-rig`: the framework every stage shares.
//!
//! - [`msg`]: the fixed-layout samples (DESIGN §3) and their layout fingerprints;
//! - [`config`]: the rig file (DESIGN §5).

pub mod config;
pub mod msg;

pub use config::{ConfigError, RigFile};
pub use msg::{CommandSample, Message, SensorSample, StatusSample, TelemetrySample, TruthSample};
