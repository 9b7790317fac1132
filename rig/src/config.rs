//! The rig file (DESIGN §5): one TOML file that describes a whole rig. Every table rejects
//! unknown keys, and every value is validated with a message that names its key.
//!
//! Physical sections reuse the model's types ([`ActuatorParams`], [`PlantConfig`]); the
//! controller's and the reference's types live here so that every stage reads the same file.

use std::collections::BTreeMap;
use std::path::Path;

use eha_model::{ActuatorParams, FrictionSets, LoadParams, ParamError, PlantConfig, StribeckSet};
use serde::{Deserialize, Serialize};

/// A rig file that cannot be used: a one-line reason that names the file, key or flag.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: {source}")]
    Invalid { path: String, source: ParamError },
    #[error("--set {arg}: {message}")]
    Override { arg: String, message: String },
}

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

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LawKind {
    /// The near input-output linearizing law (Eq 15, physics.md §3).
    NearIo,
    /// Proportional position control, for friction-identification experiments.
    P,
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

/// How sgn(i_v) in g_F is chosen (physics.md §3.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SignMode {
    /// The sign of the previous sample's current (the paper's "near" IO linearization).
    Previous,
    /// sgn(N), the exact resolution of the implicit equation.
    Exact,
}

/// Where the ẍ of the law comes from (physics.md §3.4).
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

/// One direction of a friction file: the coefficients of Eq 16 and, for the `memory` model,
/// the frictional-memory time constant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionFileSet {
    /// N·s/m
    pub f_v: f64,
    /// N
    pub f_c: f64,
    /// N
    pub f_s: f64,
    /// m/s
    pub c_s: f64,
    pub delta: f64,
    /// s
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau_s: Option<f64>,
}

impl FrictionFileSet {
    pub fn set(&self) -> StribeckSet {
        StribeckSet {
            f_v: self.f_v,
            f_c: self.f_c,
            f_s: self.f_s,
            c_s: self.c_s,
            delta: self.delta,
        }
    }
}

/// The quality of one direction's fit (`[fit.up]`, `[fit.down]`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FitQuality {
    pub samples: u64,
    pub r2: f64,
    pub rmse_n: f64,
    pub nrmse: f64,
    /// Area of the friction-velocity hysteresis loop of the data, N·m/s.
    pub loop_area_w: f64,
    pub f_v_se: f64,
    pub f_c_se: f64,
    pub f_s_se: f64,
    pub c_s_se: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau_s_se: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FitSection {
    /// `static` or `memory`.
    pub model: String,
    /// The logs the fit was made from.
    #[serde(default)]
    pub logs: Vec<String>,
    pub up: FitQuality,
    pub down: FitQuality,
}

/// The file `eha friction-id fit` writes and the controller reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrictionFile {
    pub up: FrictionFileSet,
    pub down: FrictionFileSet,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitSection>,
}

impl FrictionFile {
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: origin.clone(),
            source,
        })?;
        let file: FrictionFile = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: origin.clone(),
            message: one_line(&e.to_string()),
        })?;
        file.sets()
            .validate("")
            .map_err(|source| ConfigError::Invalid {
                path: origin,
                source,
            })?;
        Ok(file)
    }

    pub fn sets(&self) -> FrictionSets {
        FrictionSets {
            up: self.up.set(),
            down: self.down.set(),
        }
    }
}

/// The rig file's `[controller]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    pub law: LawKind,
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
    pub estimate: EstimateConfig,
    pub velocity: VelocityConfig,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            law: LawKind::NearIo,
            poles: Poles::default(),
            sign_mode: SignMode::Previous,
            accel_source: AccelSource::Accelerometer,
            sqrt_floor: 1e-3,
            i_max: None,
            p_gain: 2.0,
            feedforward: true,
            resume_time: 1.0,
            load: LoadParams::default(),
            estimate: EstimateConfig::default(),
            velocity: VelocityConfig::default(),
        }
    }
}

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

impl ControllerConfig {
    pub fn validate(&self, rated_current: f64) -> Result<(), ParamError> {
        let err = |key: &str, value: f64, allowed: &str| {
            Err(ParamError {
                key: format!("controller.{key}"),
                value,
                allowed: allowed.into(),
            })
        };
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

/// Which station is the clock master.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StationKind {
    /// The plant emulator (`eha plant`).
    Emulator,
    /// The hardware station (`eha io`): a DAQ behind a backend, and its calibration.
    Io,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum IoBackend {
    /// A microcontroller or FPGA DAQ over UDP (docs/daq-protocol.md).
    Udp,
    /// A recorded log's sensor columns, played at the recorded rate.
    Replay,
}

/// counts → SI: value = offset + gain·counts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelCalibration {
    /// SI units per count.
    pub gain: f64,
    /// SI units at zero counts.
    #[serde(default)]
    pub offset: f64,
}

/// Calibration of every DAQ channel. The defaults are 16-bit converters (±32767 counts)
/// spanning: LVDT ±50.8 mm, accelerometer ±50 g, pressures 0-34.5 MPa (5000 psi), valve
/// current monitor and DAC ±60 mA.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Calibration {
    pub x: ChannelCalibration,
    pub a: ChannelCalibration,
    pub p_t: ChannelCalibration,
    pub p_b: ChannelCalibration,
    pub p_s: ChannelCalibration,
    pub p_r: ChannelCalibration,
    pub i_meas: ChannelCalibration,
    /// The valve current output: DAC counts = (i_v − offset)/gain.
    pub i_v: ChannelCalibration,
}

impl Default for Calibration {
    fn default() -> Self {
        let full = 32_767.0;
        let pressure = ChannelCalibration {
            gain: 34.5e6 / 65_535.0,
            offset: 34.5e6 / 2.0,
        };
        let current = ChannelCalibration {
            gain: 0.060 / full,
            offset: 0.0,
        };
        Self {
            x: ChannelCalibration {
                gain: 0.0508 / full,
                offset: 0.0,
            },
            a: ChannelCalibration {
                gain: 50.0 * 9.806_65 / full,
                offset: 0.0,
            },
            p_t: pressure,
            p_b: pressure,
            p_s: pressure,
            p_r: pressure,
            i_meas: current,
            i_v: current,
        }
    }
}

impl Calibration {
    /// The channels in the wire order of an input frame.
    pub fn inputs(&self) -> [ChannelCalibration; 7] {
        [
            self.x,
            self.a,
            self.p_t,
            self.p_b,
            self.p_s,
            self.p_r,
            self.i_meas,
        ]
    }
}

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

/// The rig file's `[station.io]`: the hardware station's backend.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IoConfig {
    pub backend: IoBackend,
    /// UDP: the address the io station receives input frames on.
    pub bind: String,
    /// UDP: the DAQ's address, where output frames go.
    pub device: String,
    /// UDP: no input frame for this many ticks trips the station (DAQ silence).
    pub silence_ticks: u32,
    /// UDP: `eha up` also starts the emulator playing the DAQ board (`eha plant --daq`).
    pub emulated_daq: bool,
    /// Replay: the run folder (or log file) whose sensor columns are played.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub replay_log: Option<std::path::PathBuf>,
    pub calibration: Calibration,
}

impl Default for IoConfig {
    fn default() -> Self {
        Self {
            backend: IoBackend::Udp,
            bind: "127.0.0.1:7700".into(),
            device: "127.0.0.1:7701".into(),
            silence_ticks: 5,
            emulated_daq: false,
            replay_log: None,
            calibration: Calibration::default(),
        }
    }
}

impl IoConfig {
    pub fn validate(&self) -> Result<(), ParamError> {
        let bad = |key: &str, value: f64, allowed: &str| ParamError {
            key: format!("station.io.{key}"),
            value,
            allowed: allowed.into(),
        };
        for (key, addr) in [("bind", &self.bind), ("device", &self.device)] {
            if addr.parse::<std::net::SocketAddr>().is_err() {
                return Err(bad(key, f64::NAN, "an IP:PORT address like 127.0.0.1:7700"));
            }
        }
        if !(1..=10_000).contains(&self.silence_ticks) {
            return Err(bad(
                "silence_ticks",
                self.silence_ticks as f64,
                "in [1, 10000]",
            ));
        }
        if self.backend == IoBackend::Replay && self.replay_log.is_none() {
            return Err(bad("replay_log", f64::NAN, "set for the replay backend"));
        }
        let cal = &self.calibration;
        for (name, c) in [
            ("x", cal.x),
            ("a", cal.a),
            ("p_t", cal.p_t),
            ("p_b", cal.p_b),
            ("p_s", cal.p_s),
            ("p_r", cal.p_r),
            ("i_meas", cal.i_meas),
            ("i_v", cal.i_v),
        ] {
            if !(c.gain.is_finite() && c.gain != 0.0) {
                return Err(bad(
                    &format!("calibration.{name}.gain"),
                    c.gain,
                    "finite and non-zero",
                ));
            }
            if !c.offset.is_finite() {
                return Err(bad(
                    &format!("calibration.{name}.offset"),
                    c.offset,
                    "finite",
                ));
            }
        }
        Ok(())
    }
}

/// The rig file's `[station]`: timing, watchdog and status of the clock master (DESIGN §4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StationConfig {
    pub kind: StationKind,
    /// The hardware station's backend (for `kind = "io"`).
    pub io: IoConfig,
    /// Command deadline after the sample, s; Ts/2 when absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub deadline: Option<f64>,
    /// Consecutive missed deadlines that trip the station to its safe state.
    pub watchdog_misses: u32,
    /// Lockstep: how long to wait for a command before counting a miss, s.
    pub lockstep_timeout: f64,
    /// Period of the `status` topic, s.
    pub status_period: f64,
    /// Real time: busy-wait this long before each tick instead of sleeping, s (0: sleep; the
    /// wake-up latency then shows as tick jitter, not as missed deadlines).
    pub spin: f64,
    /// Busy-wait this long for the command before blocking on its event, s.
    pub command_spin: f64,
    /// How long to wait at start for a controller to connect, s.
    pub connect_timeout: f64,
    pub detectors: Detectors,
}

impl Default for StationConfig {
    fn default() -> Self {
        Self {
            kind: StationKind::Emulator,
            io: IoConfig::default(),
            deadline: None,
            watchdog_misses: 2,
            lockstep_timeout: 1.0,
            status_period: 0.01,
            spin: 0.0,
            command_spin: 2e-5,
            connect_timeout: 10.0,
            detectors: Detectors::default(),
        }
    }
}

impl StationConfig {
    /// The command deadline after the sample, s.
    pub fn deadline(&self, ts: f64) -> f64 {
        self.deadline.unwrap_or(ts / 2.0)
    }

    pub fn validate(&self, ts: f64) -> Result<(), ParamError> {
        let err = |key: &str, value: f64, allowed: String| {
            Err(ParamError {
                key: format!("station.{key}"),
                value,
                allowed,
            })
        };
        let d = self.deadline(ts);
        if !(d.is_finite() && d > 0.0 && d < ts) {
            return err("deadline", d, format!("in (0, {ts}) s (inside the tick)"));
        }
        if !(1..=1000).contains(&self.watchdog_misses) {
            return err(
                "watchdog_misses",
                self.watchdog_misses as f64,
                "in [1, 1000]".into(),
            );
        }
        for (key, v) in [
            ("lockstep_timeout", self.lockstep_timeout),
            ("status_period", self.status_period),
            ("connect_timeout", self.connect_timeout),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return err(key, v, "> 0 s".into());
            }
        }
        if !(self.spin.is_finite() && self.spin >= 0.0 && self.spin < ts) {
            return err("spin", self.spin, format!("in [0, {ts}) s"));
        }
        if !(self.command_spin.is_finite() && self.command_spin >= 0.0) {
            return err("command_spin", self.command_spin, ">= 0 s".into());
        }
        self.detectors.validate(ts)?;
        if self.kind == StationKind::Io {
            self.io.validate()?;
        }
        Ok(())
    }
}

/// The largest `recorder.batch_rows`: the recorder writes a batch from its join ring.
pub const MAX_BATCH_ROWS: usize = 8192;

/// The rig file's `[recorder]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    pub enabled: bool,
    /// A log file is closed and the next one started past this size, bytes.
    pub max_file_bytes: u64,
    /// ... or past this much sample time, s: a Parquet file is readable only once closed (its
    /// footer), so this bounds what a recorder killed with SIGKILL or a power cut can lose.
    pub max_file_seconds: f64,
    /// Rows per Parquet row group (and per write). 2048 rows of samples and their columns
    /// stay in a core's L2 cache from the join to the write: 8192 cost the recorder ~10 %
    /// more CPU in a lockstep rig, and 1024 more again (measured in the recorder's writer
    /// bench). At most
    /// [`MAX_BATCH_ROWS`]: a batch is written from the recorder's join ring.
    pub batch_rows: usize,
    /// When the log cannot be written (the disk is full): `stop` the rig (the station goes
    /// safe first), or `continue` the run without a log. Either way the fault is reported and
    /// the files closed before it stay readable.
    pub on_error: RecorderOnError,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RecorderOnError {
    Stop,
    Continue,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_file_bytes: 256 << 20,
            max_file_seconds: 10.0,
            batch_rows: 2048,
            on_error: RecorderOnError::Stop,
        }
    }
}

impl RecorderConfig {
    pub fn validate(&self) -> Result<(), ParamError> {
        if !(self.max_file_seconds.is_finite() && self.max_file_seconds > 0.0) {
            return Err(ParamError {
                key: "recorder.max_file_seconds".into(),
                value: self.max_file_seconds,
                allowed: "> 0 s".into(),
            });
        }
        if self.max_file_bytes < 1 << 16 {
            return Err(ParamError {
                key: "recorder.max_file_bytes".into(),
                value: self.max_file_bytes as f64,
                allowed: ">= 65536 bytes".into(),
            });
        }
        if !(64..=MAX_BATCH_ROWS).contains(&self.batch_rows) {
            return Err(ParamError {
                key: "recorder.batch_rows".into(),
                value: self.batch_rows as f64,
                allowed: format!("in [64, {MAX_BATCH_ROWS}]"),
            });
        }
        Ok(())
    }
}

/// How `eha up` shows a run in rerun.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ViewerMode {
    /// No viewer stage.
    Off,
    /// Spawn a viewer when a `rerun` binary of the SDK's version is on PATH, else save
    /// `DIR/run.rrd`.
    Auto,
    Spawn,
    Save,
    /// Stream to `url` over gRPC (a viewer on another machine).
    Connect,
}

/// The rig file's `[viewer]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ViewerConfig {
    pub mode: ViewerMode,
    /// Display rate of every series, Hz.
    pub rate: f64,
    /// gRPC address of a running viewer, for `connect`.
    pub url: String,
}

impl Default for ViewerConfig {
    fn default() -> Self {
        Self {
            mode: ViewerMode::Off,
            rate: 500.0,
            url: "rerun+http://127.0.0.1:9876/proxy".into(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    Never,
    OnFailure,
}

/// How a reactive stage waits for its next sample (DESIGN §4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaitStrategy {
    /// Busy-poll: lowest latency, one core at 100 %.
    Spin,
    /// Sleep through most of the expected gap, busy-poll around the expected arrival, then block.
    SpinThenBlock,
    /// Block on the publisher's event only.
    Block,
}

/// The rig file's `[process.<name>]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProcessConfig {
    pub restart: RestartPolicy,
    /// Restarts allowed with `on-failure` before the rig stops.
    pub max_restarts: u32,
    /// Delay before the first restart, s; doubled after each one.
    pub backoff: f64,
    /// Reactive stages only (the controller).
    pub wait: WaitStrategy,
    /// Real-time priority under SCHED_FIFO (1-99); absent: the normal scheduler.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sched_fifo: Option<u8>,
    /// CPUs the process may run on; empty: any.
    pub cpus: Vec<usize>,
    /// Lock all pages in memory (mlockall), so the loop never waits for a page-in.
    pub mlockall: bool,
    /// Touch this much stack at start so that the loop's stack pages are resident, KiB.
    pub prefault_stack_kib: u32,
}

impl Default for ProcessConfig {
    fn default() -> Self {
        Self {
            restart: RestartPolicy::Never,
            max_restarts: 3,
            backoff: 0.2,
            wait: WaitStrategy::SpinThenBlock,
            sched_fifo: None,
            cpus: Vec::new(),
            mlockall: false,
            prefault_stack_kib: 0,
        }
    }
}

impl ProcessConfig {
    pub fn validate(&self, stage: &str) -> Result<(), ParamError> {
        let err = |key: &str, value: f64, allowed: &str| ParamError {
            key: format!("process.{stage}.{key}"),
            value,
            allowed: allowed.into(),
        };
        if let Some(p) = self.sched_fifo
            && !(1..=99).contains(&p)
        {
            return Err(err("sched_fifo", p as f64, "1..=99"));
        }
        // The machine's CPUs, not this process's affinity: a stage validates its rig file again
        // after pinning itself (the law's constructor, `eha set`) and then sees only its own.
        // SAFETY: sysconf reads a system setting; no memory is passed.
        let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
        let cores = usize::try_from(online).unwrap_or(1).max(1);
        if let Some(&c) = self.cpus.iter().find(|c| **c >= cores) {
            return Err(err(
                "cpus",
                c as f64,
                &format!("CPU numbers 0..={} on this machine", cores - 1),
            ));
        }
        if self.prefault_stack_kib > 7 * 1024 {
            return Err(err(
                "prefault_stack_kib",
                self.prefault_stack_kib as f64,
                "<= 7168 KiB (the main thread's stack is 8 MiB)",
            ));
        }
        if !(self.backoff.is_finite() && self.backoff >= 0.0) {
            return Err(err("backoff", self.backoff, ">= 0 s"));
        }
        // A restarted station would start a new plant, or a new DAQ session, at tick 0 in the
        // middle of a run's log.
        if ["plant", "io"].contains(&stage) && self.restart == RestartPolicy::OnFailure {
            return Err(err(
                "restart",
                f64::NAN,
                "\"never\": the station is the run's clock, and the run ends with it",
            ));
        }
        Ok(())
    }
}

/// What `eha set` may change on a running rig (the rest needs a restart).
pub const TUNABLE: &[&str] = &[
    "controller.poles",
    "controller.estimate.gamma",
    "controller.estimate.mode",
    "controller.p_gain",
    "reference.amplitude",
    "reference.frequency",
];

/// The stages a rig file may configure in `[process.<name>]`.
pub const STAGES: &[&str] = &["plant", "io", "daq", "controller", "recorder", "viewer"];

/// A whole rig.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RigFile {
    pub rig: RigSection,
    pub actuator: ActuatorParams,
    pub plant: PlantConfig,
    pub controller: ControllerConfig,
    pub reference: ReferenceConfig,
    pub station: StationConfig,
    pub recorder: RecorderConfig,
    pub viewer: ViewerConfig,
    pub process: BTreeMap<String, ProcessConfig>,
    /// Free-form notes (who, what specimen); carried into the run's sidecar.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub notes: BTreeMap<String, String>,
}

impl RigFile {
    /// Reads, overrides (`KEY=VALUE`, dotted keys) and validates a rig file. A friction file
    /// it names is read relative to the rig file's folder.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        Self::parse_in(&text, &path.display().to_string(), overrides, dir)
    }

    /// Parses rig-file text; `origin` names it in messages, files it names are relative to the
    /// working directory.
    pub fn parse(text: &str, origin: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        Self::parse_in(text, origin, overrides, Path::new("."))
    }

    fn parse_in(
        text: &str,
        origin: &str,
        overrides: &[String],
        dir: &Path,
    ) -> Result<Self, ConfigError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.into(),
            message: one_line(&e.to_string()),
        })?;
        Self::from_table(table, origin, overrides, dir)
    }

    fn from_table(
        mut table: toml::Table,
        origin: &str,
        overrides: &[String],
        dir: &Path,
    ) -> Result<Self, ConfigError> {
        for arg in overrides {
            apply_override(&mut table, arg)?;
        }
        let mut rig: RigFile =
            table
                .try_into()
                .map_err(|e: toml::de::Error| ConfigError::Parse {
                    path: origin.into(),
                    message: one_line(&e.to_string()),
                })?;
        if let Some(file) = rig.controller.estimate.file.take() {
            let path = if file.is_absolute() {
                file
            } else {
                dir.join(file)
            };
            let friction = FrictionFile::read(&path).map_err(|e| ConfigError::Parse {
                path: origin.into(),
                message: format!("controller.estimate.file: {e}"),
            })?;
            rig.controller.estimate.up = friction.up.set();
            rig.controller.estimate.down = friction.down.set();
            rig.notes
                .insert("friction_file".into(), path.display().to_string());
        }
        rig.validate().map_err(|source| ConfigError::Invalid {
            path: origin.into(),
            source,
        })?;
        Ok(rig)
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        self.rig.validate()?;
        self.actuator.validate("actuator")?;
        self.plant.validate("plant")?;
        self.controller.validate(self.actuator.valve.i_r)?;
        self.reference.validate(self.actuator.x_max)?;
        self.station.validate(self.rig.ts)?;
        self.recorder.validate()?;
        let rate = self.viewer.rate;
        if !(rate.is_finite() && rate > 0.0 && rate <= 1.0 / self.rig.ts) {
            return Err(ParamError {
                key: "viewer.rate".into(),
                value: rate,
                allowed: format!("in (0, {}] Hz (the tick rate)", 1.0 / self.rig.ts),
            });
        }
        for (name, p) in &self.process {
            if !STAGES.contains(&name.as_str()) {
                return Err(ParamError {
                    key: format!("process.{name}"),
                    value: f64::NAN,
                    allowed: format!("a stage name, one of {}", STAGES.join(", ")),
                });
            }
            p.validate(name)?;
        }
        Ok(())
    }

    /// The `[process.<name>]` settings of a stage (defaults when absent).
    pub fn process(&self, stage: &str) -> ProcessConfig {
        self.process.get(stage).cloned().unwrap_or_default()
    }

    /// This rig with the `KEY=VALUE` changes of `eha set`, validated as a whole; only keys of
    /// [`TUNABLE`] are accepted.
    pub fn retuned(&self, changes: &[String]) -> Result<RigFile, ConfigError> {
        for arg in changes {
            let key = arg.split_once('=').map_or(arg.as_str(), |(k, _)| k).trim();
            if !TUNABLE.contains(&key) {
                return Err(ConfigError::Override {
                    arg: arg.clone(),
                    message: format!(
                        "`{key}` cannot be changed on a running rig; these can: {}",
                        TUNABLE.join(", ")
                    ),
                });
            }
        }
        let table = toml::Table::try_from(self).map_err(|e| ConfigError::Parse {
            path: "the running rig".into(),
            message: one_line(&e.to_string()),
        })?;
        Self::from_table(table, "the running rig", changes, Path::new("."))
    }

    /// The current value of each [`TUNABLE`] key, as TOML (`reference.amplitude = 0.02`);
    /// keys the rig does not have (a step reference has no frequency) are left out.
    pub fn tunables(&self) -> Vec<(String, String)> {
        let Ok(table) = toml::Table::try_from(self) else {
            return Vec::new();
        };
        TUNABLE
            .iter()
            .filter_map(|key| {
                let mut node = &toml::Value::Table(table.clone());
                for part in key.split('.') {
                    node = node.get(part)?;
                }
                Some((key.to_string(), node.to_string()))
            })
            .collect()
    }

    /// The resolved file as TOML text (what a run's sidecar records).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# not serializable: {e}\n"))
    }

    /// The current limit of the law, A.
    pub fn i_max(&self) -> f64 {
        self.controller.i_max.unwrap_or(self.actuator.valve.i_r)
    }
}

/// Sets `a.b.c = value` in a TOML table; the value is parsed as TOML, else taken as a string.
fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), ConfigError> {
    let fail = |message: String| ConfigError::Override {
        arg: arg.into(),
        message,
    };
    let (key, raw) = arg
        .split_once('=')
        .ok_or_else(|| fail("expected KEY=VALUE".into()))?;
    let key = key.trim();
    let raw = raw.trim();
    let value: toml::Value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(fail("empty key".into()));
    }
    let mut node = table;
    for part in &parts[..parts.len() - 1] {
        let entry = node
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = entry
            .as_table_mut()
            .ok_or_else(|| fail(format!("`{part}` is not a table")))?;
    }
    node.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_the_papers_rig() {
        let rig = RigFile::parse("", "t", &[]).unwrap();
        assert_eq!(rig, RigFile::default());
        assert_eq!(rig.rig.ticks(2.0), 10_000);
        assert_eq!(rig.i_max(), 0.05);
    }

    #[test]
    fn unknown_key_is_refused_with_its_name() {
        let e = RigFile::parse("[actuator]\nbore = 2.0\n", "t.toml", &[]).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("bore") && msg.starts_with("t.toml"), "{msg}");
        assert!(!msg.contains('\n'));
        let e = RigFile::parse(
            "[reference]\nkind = \"sine\"\namplitude = 0.01\nfrequency = 1\nwobble = 1\n",
            "t",
            &[],
        )
        .unwrap_err();
        assert!(e.to_string().contains("wobble"), "{e}");
    }

    #[test]
    fn wrong_type_and_bad_value() {
        let e = RigFile::parse("[actuator]\na_p = \"big\"\n", "t", &[]).unwrap_err();
        assert!(e.to_string().contains("a_p"), "{e}");
        let e = RigFile::parse("[actuator]\na_p = -1e-3\n", "t", &[]).unwrap_err();
        assert!(e.to_string().contains("actuator.a_p = -0.001"), "{e}");
        let e = RigFile::parse("[controller]\npoles = [-300, 10, -300]\n", "t", &[]).unwrap_err();
        assert!(e.to_string().contains("controller.poles[1]"), "{e}");
        let e = RigFile::parse(
            "[reference]\nkind = \"sine\"\namplitude = 0.06\nfrequency = 1\n",
            "t",
            &[],
        )
        .unwrap_err();
        assert!(e.to_string().contains("reference.amplitude"), "{e}");
    }

    #[test]
    fn overrides_set_nested_keys() {
        let rig = RigFile::parse(
            "",
            "t",
            &[
                "plant.friction.scale=2".into(),
                "controller.estimate.mode=viscous".into(),
                "controller.poles={ real = -300.0, pair_re = -200.0, pair_im = 100.0 }".into(),
                "rig.id=bench-1".into(),
            ],
        )
        .unwrap();
        assert_eq!(rig.plant.friction.scale, 2.0);
        assert_eq!(rig.controller.estimate.mode, EstimateMode::Viscous);
        assert_eq!(rig.rig.id, "bench-1");
        assert!(matches!(rig.controller.poles, Poles::RealAndPair { .. }));
        let e = RigFile::parse("", "t", &["plant.friction.scale".into()]).unwrap_err();
        assert!(
            e.to_string().starts_with("--set plant.friction.scale"),
            "{e}"
        );
        let e = RigFile::parse("", "t", &["plant.friction.scale=-1".into()]).unwrap_err();
        assert!(e.to_string().contains("plant.friction.scale"), "{e}");
    }

    /// The sections of docs/rig-file.md: the tables each heading names (`[plant.load]`,
    /// `[process.<stage>]`), split into segments, and the backticked names of its text.
    fn doc_sections(doc: &str) -> Vec<(Vec<Vec<String>>, Vec<String>)> {
        let ticks = |line: &str| -> Vec<String> {
            line.split('`')
                .skip(1)
                .step_by(2)
                .map(String::from)
                .collect()
        };
        let mut sections: Vec<(Vec<Vec<String>>, Vec<String>)> = Vec::new();
        for line in doc.lines() {
            if line.starts_with('#') {
                let tables = ticks(line)
                    .iter()
                    .filter_map(|t| t.strip_prefix('[')?.strip_suffix(']').map(String::from))
                    .map(|t| t.split('.').map(String::from).collect())
                    .collect();
                sections.push((tables, Vec::new()));
            } else if let Some((_, names)) = sections.last_mut() {
                names.extend(ticks(line));
            }
        }
        sections
    }

    /// Segment `pattern` names segment `seg`: itself, or a placeholder (`<channel>`, `*`).
    fn names_segment(pattern: &str, seg: &str) -> bool {
        pattern == seg || pattern == "*" || (pattern.starts_with('<') && pattern.ends_with('>'))
    }

    /// Where docs/rig-file.md documents `key` (its segments): the section of the deepest
    /// table that holds it, if a name there is the key or ends it (`up.f_v`, `load.stiffness`,
    /// `calibration.<channel>.gain`, `up.*`) and reaches at least to that table.
    fn documented(sections: &[(Vec<Vec<String>>, Vec<String>)], key: &[&str]) -> bool {
        let holds = |t: &Vec<String>| {
            t.len() < key.len() && t.iter().zip(key).all(|(p, s)| names_segment(p, s))
        };
        let Some(depth) = sections
            .iter()
            .flat_map(|(tables, _)| tables.iter().filter(|t| holds(t)).map(Vec::len))
            .max()
        else {
            return false;
        };
        // Every section of that table counts (a table may be described in two places).
        sections
            .iter()
            .filter(|(tables, _)| tables.iter().any(|t| holds(t) && t.len() == depth))
            .flat_map(|(_, names)| names)
            .any(|name| {
                let q: Vec<&str> = name.split('.').collect();
                q.len() <= key.len()
                    && q.len() >= key.len() - depth
                    && q.iter()
                        .zip(&key[key.len() - q.len()..])
                        .all(|(p, s)| names_segment(p, s))
            })
    }

    /// docs/rig-file.md documents every key of the rig file in the section of its table.
    #[test]
    fn every_key_is_documented() {
        let doc = include_str!("../../docs/rig-file.md");
        let sections = doc_sections(doc);
        let mut rig = RigFile::default();
        rig.controller.i_max = Some(0.05);
        rig.station.deadline = Some(1e-4);
        rig.process
            .insert("controller".into(), ProcessConfig::default());
        let table: toml::Table = toml::from_str(&rig.to_toml()).unwrap();
        fn leaves(t: &toml::Table, path: &str, out: &mut Vec<String>) {
            for (k, v) in t {
                let key = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match v {
                    toml::Value::Table(inner) => leaves(inner, &key, out),
                    _ => out.push(key),
                }
            }
        }
        let mut keys = Vec::new();
        leaves(&table, "", &mut keys);
        assert!(keys.len() > 100, "{}", keys.len());
        let missing: Vec<&String> = keys
            .iter()
            .filter(|k| !documented(&sections, &k.split('.').collect::<Vec<_>>()))
            .collect();
        assert!(missing.is_empty(), "undocumented keys: {missing:?}");
        // A name in another section does not count: `velocity` is documented under
        // [station.detectors], not under [plant].
        assert!(documented(&sections, &["station", "detectors", "velocity"]));
        assert!(!documented(&sections, &["plant", "velocity"]));
        assert!(!documented(&sections, &["plant", "friction", "up", "nope"]));
    }

    #[test]
    fn a_friction_file_replaces_the_estimate_relative_to_the_rig_file() {
        let dir = std::env::temp_dir().join(format!("eha-frfile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("friction.toml"),
            "[up]\nf_v = 1400.0\nf_c = 240.0\nf_s = 390.0\nc_s = 0.024\ndelta = 1.0\ntau_s = 0.02\n\
             [down]\nf_v = 1100.0\nf_c = 190.0\nf_s = 300.0\nc_s = 0.021\ndelta = 1.0\n\
             [fit]\nmodel = \"memory\"\n[fit.up]\nsamples = 10\nr2 = 0.9\nrmse_n = 1.0\nnrmse = 0.01\n\
             loop_area_w = 1.0\nf_v_se = 1.0\nf_c_se = 1.0\nf_s_se = 1.0\nc_s_se = 0.001\n\
             [fit.down]\nsamples = 10\nr2 = 0.9\nrmse_n = 1.0\nnrmse = 0.01\nloop_area_w = 1.0\n\
             f_v_se = 1.0\nf_c_se = 1.0\nf_s_se = 1.0\nc_s_se = 0.001\n",
        )
        .unwrap();
        std::fs::write(
            dir.join("rig.toml"),
            "[controller.estimate]\nfile = \"friction.toml\"\n",
        )
        .unwrap();
        let rig = RigFile::load(&dir.join("rig.toml"), &[]).unwrap();
        assert_eq!(rig.controller.estimate.up.f_v, 1400.0);
        assert_eq!(rig.controller.estimate.down.c_s, 0.021);
        assert!(rig.controller.estimate.file.is_none());
        assert!(rig.notes["friction_file"].ends_with("friction.toml"));
        // The resolved file stands alone.
        let again = RigFile::parse(&rig.to_toml(), "resolved", &[]).unwrap();
        assert_eq!(again.controller.estimate, rig.controller.estimate);
        std::fs::write(
            dir.join("rig.toml"),
            "[controller.estimate]\nfile = \"nope.toml\"\n",
        )
        .unwrap();
        let e = RigFile::load(&dir.join("rig.toml"), &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope.toml"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn resolved_file_round_trips() {
        let text = "[reference]\nkind = \"sine\"\namplitude = 0.02\nfrequency = 2.0\n";
        let rig = RigFile::parse(text, "t", &["reference.ramp=0.5".into()]).unwrap();
        let again = RigFile::parse(&rig.to_toml(), "t", &[]).unwrap();
        assert_eq!(rig, again);
    }
}
