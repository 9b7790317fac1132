//! The controller's slot: what the controller loop runs at each tick. A controller owns only
//! its law; the loop owns waiting, timing, publishing and tuning requests.

use crate::{Channel, CommandSample, SensorSample, TelemetrySample, TuningSample};

/// A controller: one command per sensor sample, and settings that `eha set` may change between
/// two steps. The built-in laws of the rig file implement it like any other controller.
///
/// **Safe state.** While the station is tripped, every sample carries
/// [`sensor_flags::SAFE`](crate::sensor_flags::SAFE): the valve is at 0 A whatever the
/// command says, and the actuator does not follow the law. A controller should then follow
/// the actuator (reset integrators, hold its reference where the piston is) so that after
/// `eha reset` it takes over without a jump; the built-in laws blend their reference from
/// where the actuator stopped back onto the trajectory over `controller.resume_time`.
pub trait Controller {
    /// Answers sensor sample `s` with the command of the same tick (`seq` = `s.seq`, `i_v` in
    /// A) and fills what applies of `tel` (reference, error, estimates); the loop fills
    /// `compute_ns`.
    fn step(&mut self, s: &SensorSample, tel: &mut TelemetrySample) -> CommandSample;

    /// Channels of the controller's own, `(name, unit)`, at most [`CHANNELS`](crate::CHANNELS):
    /// asked once, before the first step, and logged as `telemetry.<name>` columns and shown
    /// as viewer series beside the built-in telemetry. Names are `[a-z_][a-z0-9_]*` and not a
    /// field of [`TelemetrySample`]; the loop refuses to start on a bad one. By default none.
    fn channels(&self) -> &[Channel<'_>] {
        &[]
    }

    /// Writes this tick's value of each of [`Controller::channels`], in their order, into
    /// `values` (as long as the declaration); called after each step.
    fn channel_values(&self, values: &mut [f64]) {
        let _ = values;
    }

    /// Applies `KEY=VALUE` changes (from `eha set`) from tick `tick` on, all or none; the
    /// reason of a refusal. By default nothing can be changed.
    fn tune(&mut self, changes: &[String], tick: u64) -> Result<(), String> {
        let _ = tick;
        Err(format!(
            "this controller has no settings that eha set can change (asked: {})",
            changes.join(", ")
        ))
    }

    /// The current settings as `key = value` lines, for `eha get` and the reply to `eha set`,
    /// and as the log's `tuning.*` row. By default none.
    fn settings(&self) -> (String, TuningSample) {
        (String::new(), TuningSample::default())
    }
}
