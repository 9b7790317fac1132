//! `[detectors]`.

use serde::{Deserialize, Serialize};

use crate::*;

/// What a detector of `[station.detectors]` does when it fires.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Action {
    /// Trip the station to its safe state (latched until `eha reset`).
    #[default]
    Trip,
    /// Count it, name it on `status`, in the log and the summary, and go on.
    Warn,
}

/// The rig file's `[station.detectors]`: the limit and error detectors of every station, as
/// servo-hydraulic controllers have them. Each has its limits and an action.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Detectors {
    /// Tracking error |x − x_d|, m: the controller runtime evaluates it for every controller
    /// and flags its command; the station acts on the flag.
    pub tracking_error: f64,
    pub tracking_error_action: Action,
    /// Position, m.
    pub x_min: f64,
    pub x_max: f64,
    pub position_action: Action,
    /// Speed |v|, m/s, from the position over the last millisecond.
    pub velocity: f64,
    pub velocity_action: Action,
    /// Chamber pressures p_t and p_b, Pa (below p_min the chamber cavitates, or the
    /// transducer is broken).
    pub p_min: f64,
    pub p_max: f64,
    pub pressure_action: Action,
    /// Valve current at the law's limit for longer than this, s.
    pub saturation: f64,
    pub saturation_action: Action,
    /// More than this fraction of the ticks of the last `miss_window` s missed their command
    /// deadline: held commands are then a loop running at a fraction of its rate.
    pub miss_rate: f64,
    pub miss_window: f64,
    pub miss_rate_action: Action,
}

impl Default for Detectors {
    fn default() -> Self {
        Self {
            tracking_error: 0.005,
            tracking_error_action: Action::Trip,
            x_min: -0.048,
            x_max: 0.048,
            position_action: Action::Trip,
            velocity: 0.8,
            velocity_action: Action::Trip,
            p_min: -0.5e6,
            p_max: 24e6,
            pressure_action: Action::Trip,
            saturation: 0.1,
            saturation_action: Action::Trip,
            miss_rate: 0.1,
            miss_window: 0.1,
            miss_rate_action: Action::Trip,
        }
    }
}

impl Detectors {
    pub fn validate(&self, ts: f64) -> Result<(), ParamError> {
        let bad = |key: &str, value: f64, allowed: String| ParamError {
            key: format!("station.detectors.{key}"),
            value,
            allowed,
        };
        for (key, v) in [
            ("tracking_error", self.tracking_error),
            ("velocity", self.velocity),
            ("saturation", self.saturation),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(key, v, "finite and > 0".into()));
            }
        }
        for (key, lo, hi) in [("x", self.x_min, self.x_max), ("p", self.p_min, self.p_max)] {
            if !lo.is_finite() {
                return Err(bad(&format!("{key}_min"), lo, "finite".into()));
            }
            if !hi.is_finite() || hi <= lo {
                return Err(bad(&format!("{key}_max"), hi, format!("finite and > {lo}")));
            }
        }
        if !(self.miss_rate > 0.0 && self.miss_rate < 1.0) {
            return Err(bad("miss_rate", self.miss_rate, "in (0, 1)".into()));
        }
        if !(self.miss_window.is_finite() && self.miss_window >= 10.0 * ts) {
            return Err(bad(
                "miss_window",
                self.miss_window,
                format!(">= 10 ticks ({} s)", 10.0 * ts),
            ));
        }
        Ok(())
    }
}
