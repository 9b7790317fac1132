//! The station's slot for the actuator: a driver of real hardware and a model of it implement
//! the same small trait, so the station, the controller and the log cannot tell them apart.

use crate::{SensorSample, TruthSample};

/// What the station read at one tick.
#[derive(Debug, Clone, Copy, Default)]
pub struct Reading {
    pub sensor: SensorSample,
    /// The emulator's truth; `None` on hardware.
    pub truth: Option<TruthSample>,
    /// Fault bits the backend detected in this reading (limits, invalid channels, silence).
    pub fault: u32,
    /// The backend has no more samples (a replayed log ended) or never had any (a DAQ that
    /// sent no frame): the run stops.
    pub end: bool,
}

/// The hardware or its model, as the station sees it (read / write / safe, as in ros2_control).
pub trait Backend {
    /// Samples the actuator for tick `seq` at sample time `t_ns`. A backend with its own clock
    /// may answer with a later tick in `sensor.seq` (frames were lost, or overtaken while the
    /// station was late): the station moves on to that tick, and the ticks between are gaps.
    fn read(&mut self, seq: u64, t_ns: u64) -> Reading;
    /// Applies the valve current `i_v` (A) for the coming tick.
    fn write(&mut self, i_v: f64);
    /// Puts the valve in its safe state now; later writes are 0 A.
    fn safe(&mut self);
    /// Whether this backend publishes `truth`.
    fn has_truth(&self) -> bool;
    /// Whether `read` waits for the hardware's own clock (a DAQ that samples by itself); the
    /// station then does not pace the ticks.
    fn external_clock(&self) -> bool {
        false
    }
    /// Leaves the safe state after a reset (`eha reset`).
    fn resume(&mut self) {}
}
