//! The controller's slot: what the controller loop runs at each tick. The task owns only its
//! law; the loop owns waiting, timing, publishing and tuning requests.

use crate::{CommandSample, SensorSample, TelemetrySample, TuningSample};

/// What the controller loop runs: a law with one step per sample, and settings that `eha set` may
/// change between two steps.
pub trait Task {
    /// Answers sensor sample `s` with the command of the same tick, and fills `tel`.
    fn step(&mut self, s: &SensorSample, tel: &mut TelemetrySample) -> CommandSample;
    /// Applies `KEY=VALUE` changes from tick `tick` on, all or none; the reason of a refusal.
    fn tune(&mut self, changes: &[String], tick: u64) -> Result<(), String>;
    /// The current settings, for `eha get`, the reply to `eha set` and the log.
    fn settings(&self) -> (String, TuningSample);
}
