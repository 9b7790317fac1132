//! `[controller]`.

use serde::{Deserialize, Serialize};

use crate::*;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LawKind {
    /// The near input-output linearizing law (Eq 15, docs/physics.md §3).
    NearIo,
    /// Proportional position control, for friction-identification experiments.
    P,
    /// A program of the user's, `controller.command`, in the controller's place.
    External,
}

/// Closed-loop poles of the error dynamics (Eq 14), 1/s: three real, or one real and a pair.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(
    untagged,
    expecting = "expected three real poles [p1, p2, p3] or { real = p, pair_re = a, pair_im = b } (1/s)"
)]
pub enum Poles {
    Real([f64; 3]),
    RealAndPair {
        real: f64,
        pair_re: f64,
        pair_im: f64,
    },
}

impl Default for Poles {
    fn default() -> Self {
        Poles::Real([-300.0; 3])
    }
}

/// How sgn(i_v) in g_F is chosen (docs/physics.md §3.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SignMode {
    /// The sign of the previous sample's current (the paper's "near" IO linearization).
    Previous,
    /// sgn(N), the exact resolution of the implicit equation.
    Exact,
}

/// Where the ẍ of the law comes from (docs/physics.md §3.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AccelSource {
    Accelerometer,
    /// â = (A p_L − F̂_f − F_L)/m − g.
    Model,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EstimateMode {
    /// Smoothed Eq 16 (Eqs 17-18) with its analytic derivative.
    Nonlinear,
    /// F̂ = F_v^± v.
    Viscous,
    None,
}

/// The controller's friction estimate: its own parameters, independent of the plant's truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimateConfig {
    pub mode: EstimateMode,
    /// Smoothing γ of Eqs 17-18, s/m.
    pub gamma: f64,
    pub up: StribeckSet,
    pub down: StribeckSet,
    /// A friction file written by `eha friction-id fit`, relative to the rig file. Its `[up]`
    /// and `[down]` replace the two tables above when the rig file is loaded; the resolved rig
    /// file carries the values and names the file in `notes.friction_file`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub file: Option<std::path::PathBuf>,
}

impl Default for EstimateConfig {
    fn default() -> Self {
        Self {
            mode: EstimateMode::Nonlinear,
            gamma: 500.0,
            up: StribeckSet::UP,
            down: StribeckSet::DOWN,
            file: None,
        }
    }
}

impl EstimateConfig {
    pub fn sets(&self) -> FrictionSets {
        FrictionSets {
            up: self.up,
            down: self.down,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VelocityEstimatorKind {
    /// Steady-state kinematic Kalman filter: accelerometer as input, LVDT as measurement.
    Kalman,
    /// Backward difference of the LVDT through a first-order low-pass.
    Difference,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VelocityConfig {
    pub kind: VelocityEstimatorKind,
    /// Kalman: assumed position noise, m.
    pub sigma_x: f64,
    /// Kalman: assumed accelerometer noise, m/s².
    pub sigma_a: f64,
    /// Difference: low-pass cut-off, Hz.
    pub cutoff_hz: f64,
}

impl Default for VelocityConfig {
    fn default() -> Self {
        Self {
            kind: VelocityEstimatorKind::Kalman,
            sigma_x: 1e-6,
            sigma_a: 0.05,
            cutoff_hz: 500.0,
        }
    }
}

/// The controller's own model of the actuator (`[controller.model]`), apart from the plant's
/// truth in `[actuator]`: a real rig's nominal values, or a mismatch to study. An absent key
/// takes the actuator's value; the law keeps the actuator's areas, stroke and gravity.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Effective bulk modulus β_e, Pa.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub beta_e: Option<f64>,
    /// Bottom chamber volume at the centre, m³.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub v_b0: Option<f64>,
    /// Top chamber volume at the centre, m³.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub v_t0: Option<f64>,
    /// Valve coefficient C_v, m³/(s·A·√Pa); the actuator's valve rating's when absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub c_v: Option<f64>,
    /// Cross-piston leakage C_L, m³/(s·Pa).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub c_l: Option<f64>,
    /// Moving mass m_p, kg.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub m_p: Option<f64>,
    /// Supply pressure p_s, Pa. Given, the law takes it (and the actuator's p_r) in place of
    /// the pressure transducers' supply and return readings.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub p_s: Option<f64>,
}

impl ModelConfig {
    /// The actuator as the law sees it, and its valve coefficient C_v.
    pub fn apply(&self, act: &ActuatorParams) -> (ActuatorParams, f64) {
        let mut a = act.clone();
        let take = |v: Option<f64>, into: &mut f64| {
            if let Some(v) = v {
                *into = v;
            }
        };
        take(self.beta_e, &mut a.beta_e);
        take(self.v_b0, &mut a.v_b0);
        take(self.v_t0, &mut a.v_t0);
        take(self.c_l, &mut a.c_l);
        take(self.m_p, &mut a.m_p);
        take(self.p_s, &mut a.p_s);
        (a, self.c_v.unwrap_or_else(|| act.valve.c_v()))
    }

    /// Validates the keys given, and the actuator they make, under `controller.model`.
    pub fn validate(&self, act: &ActuatorParams) -> Result<(), ParamError> {
        if let Some(c_v) = self.c_v
            && !(c_v.is_finite() && c_v > 0.0)
        {
            return Err(ParamError {
                key: "controller.model.c_v".into(),
                value: c_v,
                allowed: "> 0 m³/(s·A·√Pa)".into(),
            });
        }
        self.apply(act).0.validate("controller.model")
    }
}

/// The rig file's `[controller]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    pub law: LawKind,
    /// `law = "external"`: the program and its arguments; `eha up` adds the rig file and the
    /// run folder, as for `eha controller`.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub command: Vec<String>,
    pub poles: Poles,
    pub sign_mode: SignMode,
    pub accel_source: AccelSource,
    /// Floor ε of the square-root argument of g_F.
    pub sqrt_floor: f64,
    /// Current limit, A; the valve's rated current when absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub i_max: Option<f64>,
    /// P law: gain, A/m.
    pub p_gain: f64,
    /// P law: add the no-load valve current for the reference velocity.
    pub feedforward: bool,
    /// After the station comes out of its safe state (`eha reset`), the reference blends from
    /// where the actuator is back onto the programmed one over this time, s.
    pub resume_time: f64,
    /// The external load the law compensates (Ḟ_L = k v + c ẍ); none by default.
    pub load: LoadParams,
    pub model: ModelConfig,
    pub estimate: EstimateConfig,
    pub velocity: VelocityConfig,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            law: LawKind::NearIo,
            command: Vec::new(),
            poles: Poles::default(),
            sign_mode: SignMode::Previous,
            accel_source: AccelSource::Accelerometer,
            sqrt_floor: 1e-3,
            i_max: None,
            p_gain: 2.0,
            feedforward: true,
            resume_time: 1.0,
            load: LoadParams::default(),
            model: ModelConfig::default(),
            estimate: EstimateConfig::default(),
            velocity: VelocityConfig::default(),
        }
    }
}

impl ControllerConfig {
    pub fn validate(&self, rated_current: f64) -> Result<(), ParamError> {
        let err = |key: &str, value: f64, allowed: &str| {
            Err(ParamError {
                key: format!("controller.{key}"),
                value,
                allowed: allowed.into(),
            })
        };
        match (self.law, self.command.first()) {
            (LawKind::External, None) => {
                return err(
                    "command",
                    f64::NAN,
                    "a program and its arguments for law = \"external\", e.g. [\"target/release/my-controller\"]",
                );
            }
            (LawKind::External, Some(p)) if p.trim().is_empty() => {
                return err("command", f64::NAN, "a program name, not an empty string");
            }
            (LawKind::NearIo | LawKind::P, Some(_)) => {
                return err("command", f64::NAN, "given only with law = \"external\"");
            }
            _ => {}
        }
        match self.poles {
            Poles::Real(p) => {
                for (k, p) in p.iter().enumerate() {
                    if !(p.is_finite() && *p < 0.0) {
                        return err(&format!("poles[{k}]"), *p, "< 0 1/s (stable)");
                    }
                }
            }
            Poles::RealAndPair {
                real,
                pair_re,
                pair_im,
            } => {
                if !(real.is_finite() && real < 0.0) {
                    return err("poles.real", real, "< 0 1/s (stable)");
                }
                if !(pair_re.is_finite() && pair_re < 0.0) {
                    return err("poles.pair_re", pair_re, "< 0 1/s (stable)");
                }
                if !pair_im.is_finite() {
                    return err("poles.pair_im", pair_im, "finite");
                }
            }
        }
        if !(self.sqrt_floor.is_finite() && self.sqrt_floor > 0.0 && self.sqrt_floor < 1.0) {
            return err("sqrt_floor", self.sqrt_floor, "in (0, 1)");
        }
        if let Some(i) = self.i_max
            && !(i.is_finite() && i > 0.0 && i <= rated_current)
        {
            return err(
                "i_max",
                i,
                &format!("in (0, {rated_current}] A (the valve's rated current)"),
            );
        }
        if !(self.p_gain.is_finite() && self.p_gain >= 0.0) {
            return err("p_gain", self.p_gain, ">= 0 A/m");
        }
        if !(self.resume_time.is_finite() && self.resume_time > 0.0) {
            return err("resume_time", self.resume_time, "> 0 s");
        }
        if !(self.estimate.gamma.is_finite() && self.estimate.gamma > 0.0) {
            return err("estimate.gamma", self.estimate.gamma, "> 0 s/m");
        }
        self.estimate.sets().validate("controller.estimate")?;
        self.load.validate("controller.load")?;
        if self.load.profile.is_some() || self.load.repeat {
            return err(
                "load.profile",
                f64::NAN,
                "absent: a load profile is the plant's ([plant.load]), a disturbance the law does not know",
            );
        }
        let v = &self.velocity;
        if !(v.sigma_x.is_finite() && v.sigma_x > 0.0) {
            return err("velocity.sigma_x", v.sigma_x, "> 0 m");
        }
        if !(v.sigma_a.is_finite() && v.sigma_a > 0.0) {
            return err("velocity.sigma_a", v.sigma_a, "> 0 m/s²");
        }
        if !(v.cutoff_hz.is_finite() && v.cutoff_hz > 0.0) {
            return err("velocity.cutoff_hz", v.cutoff_hz, "> 0 Hz");
        }
        Ok(())
    }
}
