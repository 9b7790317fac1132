//! `[rig]`.

use serde::{Deserialize, Serialize};

use crate::*;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RigSection {
    /// Rig id: service names are `eha/<id>/<topic>`.
    pub id: String,
    /// Control tick Ts, s.
    pub ts: f64,
    /// Run length of `eha up` when `--duration` is not given, s.
    pub duration: f64,
}

impl Default for RigSection {
    fn default() -> Self {
        Self {
            id: "default".into(),
            ts: 2e-4,
            duration: 10.0,
        }
    }
}

/// What a rig id may be: it is part of service names (`eha/<id>/<topic>`) and of lock-file
/// names.
pub const RIG_ID_RULE: &str = "1-64 characters of [A-Za-z0-9_-]";

pub fn rig_id_ok(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 64
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// `--rig-id ID` checked as a command-line value.
pub fn rig_id_arg(id: &str) -> Result<String, String> {
    if rig_id_ok(id) {
        Ok(id.to_string())
    } else {
        Err(format!("must be {RIG_ID_RULE}"))
    }
}

impl RigSection {
    pub fn validate(&self) -> Result<(), ParamError> {
        let bad = |key: &str, value: f64, allowed: &str| ParamError {
            key: key.into(),
            value,
            allowed: allowed.into(),
        };
        if !rig_id_ok(&self.id) {
            return Err(bad("rig.id", f64::NAN, RIG_ID_RULE));
        }
        if !(self.ts.is_finite() && (1e-5..=0.1).contains(&self.ts)) {
            return Err(bad("rig.ts", self.ts, "in [1e-5, 0.1] s"));
        }
        if !(self.duration.is_finite() && self.duration > 0.0) {
            return Err(bad("rig.duration", self.duration, "> 0 s"));
        }
        Ok(())
    }

    /// Ts in whole nanoseconds (the station's clock unit).
    pub fn ts_ns(&self) -> u64 {
        (self.ts * 1e9).round() as u64
    }

    /// Number of ticks in `seconds`.
    pub fn ticks(&self, seconds: f64) -> u64 {
        (seconds / self.ts).round() as u64
    }
}
