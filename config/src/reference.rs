//! `[reference]`.

use serde::{Deserialize, Serialize};

use crate::*;

/// One component of a multi-sine.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SineComponent {
    /// m
    pub amplitude: f64,
    /// Hz
    pub frequency: f64,
    /// rad
    #[serde(default)]
    pub phase: f64,
}

/// The rig file's `[reference]`: the desired piston position x_d(t), with analytic first three
/// derivatives. `ramp` (s) fades the amplitude in with a smooth step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ReferenceConfig {
    Sine {
        /// m
        amplitude: f64,
        /// Hz
        frequency: f64,
        /// m
        #[serde(default)]
        offset: f64,
        /// rad
        #[serde(default)]
        phase: f64,
        /// s
        #[serde(default)]
        ramp: f64,
    },
    /// A smooth step from `from` to `to` (m) starting at `start` and lasting `rise` (s).
    Step {
        #[serde(default)]
        from: f64,
        to: f64,
        #[serde(default)]
        start: f64,
        rise: f64,
    },
    Constant {
        #[serde(default)]
        position: f64,
    },
    MultiSine {
        components: Vec<SineComponent>,
        #[serde(default)]
        offset: f64,
        #[serde(default)]
        ramp: f64,
    },
    /// Strokes at constant velocity for a static friction map: `levels` velocities spaced
    /// logarithmically from `v_min` to `v_max` (m/s); at each, one stroke up and one down,
    /// starting from x = −travel/2. Each stroke holds its velocity for `hold` s (or less, when
    /// `travel` (m) runs out), with smooth blends of peak acceleration `accel` (m/s²) and a
    /// `dwell` (s) at rest between strokes.
    Strokes {
        v_min: f64,
        v_max: f64,
        levels: u32,
        #[serde(default = "default_travel")]
        travel: f64,
        #[serde(default = "default_hold")]
        hold: f64,
        #[serde(default = "default_accel")]
        accel: f64,
        #[serde(default = "default_dwell")]
        dwell: f64,
    },
}

fn default_travel() -> f64 {
    0.08
}
fn default_hold() -> f64 {
    0.5
}
fn default_accel() -> f64 {
    2.0
}
fn default_dwell() -> f64 {
    0.1
}

impl Default for ReferenceConfig {
    fn default() -> Self {
        ReferenceConfig::Sine {
            amplitude: 0.02,
            frequency: 2.0,
            offset: 0.0,
            phase: 0.0,
            ramp: 0.0,
        }
    }
}

impl ReferenceConfig {
    /// The `kind` of the rig file.
    pub fn kind(&self) -> &'static str {
        match self {
            ReferenceConfig::Sine { .. } => "sine",
            ReferenceConfig::Step { .. } => "step",
            ReferenceConfig::Constant { .. } => "constant",
            ReferenceConfig::MultiSine { .. } => "multi-sine",
            ReferenceConfig::Strokes { .. } => "strokes",
        }
    }

    pub fn validate(&self, x_max: f64) -> Result<(), ParamError> {
        let bad = |key: &str, value: f64, allowed: String| {
            Err(ParamError {
                key: format!("reference.{key}"),
                value,
                allowed,
            })
        };
        let within = |key: &str, peak: f64| {
            if peak.is_finite() && peak <= x_max {
                Ok(())
            } else {
                bad(key, peak, format!("within the stroke ±{x_max} m"))
            }
        };
        let non_negative = |key: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                bad(key, v, ">= 0".into())
            }
        };
        match self {
            ReferenceConfig::Sine {
                amplitude,
                frequency,
                offset,
                phase,
                ramp,
            } => {
                non_negative("amplitude", *amplitude)?;
                if !(frequency.is_finite() && *frequency > 0.0) {
                    return bad("frequency", *frequency, "> 0 Hz".into());
                }
                non_negative("ramp", *ramp)?;
                if !phase.is_finite() {
                    return bad("phase", *phase, "finite".into());
                }
                within("amplitude", offset.abs() + amplitude)
            }
            ReferenceConfig::Step {
                from,
                to,
                start,
                rise,
            } => {
                within("from", from.abs())?;
                within("to", to.abs())?;
                non_negative("start", *start)?;
                if !(rise.is_finite() && *rise > 0.0) {
                    return bad("rise", *rise, "> 0 s".into());
                }
                Ok(())
            }
            ReferenceConfig::Constant { position } => within("position", position.abs()),
            ReferenceConfig::MultiSine {
                components,
                offset,
                ramp,
            } => {
                non_negative("ramp", *ramp)?;
                let mut peak = offset.abs();
                for (k, c) in components.iter().enumerate() {
                    non_negative(&format!("components[{k}].amplitude"), c.amplitude)?;
                    if !(c.frequency.is_finite() && c.frequency > 0.0) {
                        return bad(
                            &format!("components[{k}].frequency"),
                            c.frequency,
                            "> 0 Hz".into(),
                        );
                    }
                    peak += c.amplitude;
                }
                within("components", peak)
            }
            ReferenceConfig::Strokes {
                v_min,
                v_max,
                levels,
                travel,
                hold,
                accel,
                dwell,
            } => {
                if !(v_min.is_finite() && *v_min > 0.0) {
                    return bad("v_min", *v_min, "> 0 m/s".into());
                }
                if !(v_max.is_finite() && v_max >= v_min) {
                    return bad("v_max", *v_max, format!(">= v_min = {v_min} m/s"));
                }
                if !(1..=1000).contains(levels) {
                    return bad("levels", *levels as f64, "in [1, 1000]".into());
                }
                if !(travel.is_finite() && *travel > 0.0) {
                    return bad("travel", *travel, "> 0 m".into());
                }
                within("travel", travel / 2.0)?;
                for (key, v) in [("hold", *hold), ("accel", *accel)] {
                    if !(v.is_finite() && v > 0.0) {
                        return bad(key, v, "> 0".into());
                    }
                }
                non_negative("dwell", *dwell)?;
                // The fastest stroke must fit its two blends into the travel.
                let blend = 35.0 / 16.0 * v_max / accel;
                if v_max * blend > *travel {
                    return bad(
                        "v_max",
                        *v_max,
                        format!(
                            "such that accelerating and braking fit in travel = {travel} m \
                             (raise accel or travel)"
                        ),
                    );
                }
                Ok(())
            }
        }
    }
}
