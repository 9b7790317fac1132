//! Physical parameters of the actuator (docs/physics.md §1 and §6) and their validation.
//!
//! Names follow the paper's symbols so that a field maps to an equation: `a_p` is A_p, `v_b0`
//! is V_b at the centre, `c_l` is C_L, and so on. Units are SI throughout and stated once here.

use serde::{Deserialize, Serialize};

/// A parameter outside its allowed range. `key` is the full dotted key as it appears in a rig
/// file (`actuator.a_p`), so the message tells the user exactly what to change.
/// A non-numeric setting (a name, a table) is reported with a NaN value and no `= value`.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamError {
    pub key: String,
    pub value: f64,
    pub allowed: String,
}

impl std::fmt::Display for ParamError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.value.is_nan() {
            write!(f, "{}: must be {}", self.key, self.allowed)
        } else {
            write!(f, "{} = {}: must be {}", self.key, self.value, self.allowed)
        }
    }
}

impl std::error::Error for ParamError {}

/// Collects the first violation while walking a parameter tree.
pub(crate) struct Check<'a> {
    prefix: &'a str,
}

impl<'a> Check<'a> {
    pub(crate) fn new(prefix: &'a str) -> Self {
        Self { prefix }
    }

    fn key(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        }
    }

    pub(crate) fn that(
        &self,
        name: &str,
        value: f64,
        ok: bool,
        allowed: impl Into<String>,
    ) -> Result<(), ParamError> {
        if ok && value.is_finite() {
            Ok(())
        } else {
            Err(ParamError {
                key: self.key(name),
                value,
                allowed: allowed.into(),
            })
        }
    }

    pub(crate) fn positive(&self, name: &str, value: f64, unit: &str) -> Result<(), ParamError> {
        self.that(name, value, value > 0.0, format!("> 0 {unit}"))
    }

    pub(crate) fn non_negative(
        &self,
        name: &str,
        value: f64,
        unit: &str,
    ) -> Result<(), ParamError> {
        self.that(name, value, value >= 0.0, format!(">= 0 {unit}"))
    }
}

/// Servovalve rating. The valve coefficient of Eq (4) follows from it:
/// C_v = q_r / (i_r·sqrt(dp_r/2)).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ValveRating {
    /// Rated flow Q_r, m³/s, at the rated total pressure drop.
    pub q_r: f64,
    /// Rated total pressure drop Δp_r across both lands, Pa.
    pub dp_r: f64,
    /// Rated current i_r, A. Commands saturate here.
    pub i_r: f64,
}

impl Default for ValveRating {
    fn default() -> Self {
        Self {
            q_r: 6.333e-4,
            dp_r: 6.895e6,
            i_r: 0.050,
        }
    }
}

impl ValveRating {
    /// Valve coefficient C_v, m³/(s·A·√Pa).
    pub fn c_v(&self) -> f64 {
        self.q_r / (self.i_r * (self.dp_r / 2.0).sqrt())
    }

    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        let c = Check::new(prefix);
        c.positive("q_r", self.q_r, "m³/s")?;
        c.positive("dp_r", self.dp_r, "Pa")?;
        c.positive("i_r", self.i_r, "A")
    }
}

/// The cylinder, its oil and its supply (docs/physics.md §6 and §8): a symmetric
/// (double-rod) cylinder by `a_p` alone, a single-rod one by `a_b` and `a_t`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActuatorParams {
    /// Piston area of a symmetric cylinder, A_p = A_b = A_t, m²: the shorthand for `a_b` and
    /// `a_t` when they are absent.
    pub a_p: f64,
    /// Bottom (cap-side) piston area A_b, m², which the pressure p_b acts on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub a_b: Option<f64>,
    /// Top (rod-side) annulus area A_t, m², which the pressure p_t acts on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub a_t: Option<f64>,
    /// Moving mass m_p, kg.
    pub m_p: f64,
    /// Effective bulk modulus β_e, Pa.
    pub beta_e: f64,
    /// Bottom chamber volume at the centre (x = 0), including dead volume, m³.
    pub v_b0: f64,
    /// Top chamber volume at the centre, m³.
    pub v_t0: f64,
    /// Half stroke: the end stops sit at x = ±x_max, m.
    pub x_max: f64,
    /// Laminar cross-piston leakage coefficient C_L, m³/(s·Pa).
    pub c_l: f64,
    /// Supply pressure p_s, Pa.
    pub p_s: f64,
    /// Return pressure p_R, Pa.
    pub p_r: f64,
    /// Gravity along the axis (up positive, acting down), m/s².
    pub g: f64,
    pub valve: ValveRating,
}

impl Default for ActuatorParams {
    fn default() -> Self {
        Self {
            a_p: 1.235e-3,
            a_b: None,
            a_t: None,
            m_p: 11.0,
            beta_e: 6.89e8,
            v_b0: 8.27e-5,
            v_t0: 8.27e-5,
            x_max: 0.0508,
            c_l: 5e-13,
            p_s: 20.7e6,
            p_r: 0.345e6,
            g: 9.81,
            valve: ValveRating::default(),
        }
    }
}

impl ActuatorParams {
    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        let c = Check::new(prefix);
        c.positive("a_p", self.a_p, "m²")?;
        match (self.a_b, self.a_t) {
            (Some(a_b), Some(a_t)) => {
                c.positive("a_b", a_b, "m²")?;
                c.positive("a_t", a_t, "m²")?;
            }
            (None, None) => {}
            (a_b, _) => {
                let (key, value) = if a_b.is_some() {
                    ("a_t", f64::NAN)
                } else {
                    ("a_b", f64::NAN)
                };
                c.that(key, value, false, "given with the other of a_b and a_t (a single-rod cylinder has both; a symmetric one takes a_p alone)")?;
            }
        }
        c.positive("m_p", self.m_p, "kg")?;
        c.positive("beta_e", self.beta_e, "Pa")?;
        c.positive("v_b0", self.v_b0, "m³")?;
        c.positive("v_t0", self.v_t0, "m³")?;
        c.positive("x_max", self.x_max, "m")?;
        // Both chambers must keep a positive volume at either end stop, or the capacitance of
        // Eq (3) diverges inside the stroke.
        for (key, volume, area) in [
            ("v_b0", self.v_b0, self.a_b()),
            ("v_t0", self.v_t0, self.a_t()),
        ] {
            let swept = area * self.x_max;
            let side = if key == "v_b0" { "a_b" } else { "a_t" };
            c.that(
                key,
                volume,
                volume > swept,
                format!("> {side}·x_max = {swept:.4e} m³ (positive volume over the whole stroke)"),
            )?;
        }
        c.non_negative("c_l", self.c_l, "m³/(s·Pa)")?;
        c.non_negative("p_r", self.p_r, "Pa")?;
        c.that(
            "p_s",
            self.p_s,
            self.p_s > self.p_r,
            format!("> p_r = {} Pa", self.p_r),
        )?;
        c.non_negative("g", self.g, "m/s²")?;
        self.valve.validate(&join(prefix, "valve"))
    }

    /// Bottom (cap-side) area A_b, m².
    pub fn a_b(&self) -> f64 {
        self.a_b.unwrap_or(self.a_p)
    }

    /// Top (rod-side) area A_t, m².
    pub fn a_t(&self) -> f64 {
        self.a_t.unwrap_or(self.a_p)
    }

    /// A_b = A_t: the paper's cylinder, for which Merritt's p_b + p_t = p_s + p_R holds and
    /// the three-state model and the law's p_L form apply.
    pub fn is_symmetric(&self) -> bool {
        self.a_b() == self.a_t()
    }

    /// Area ratio α = A_t / A_b (1 for a symmetric cylinder).
    pub fn area_ratio(&self) -> f64 {
        self.a_t() / self.a_b()
    }

    /// Piston force A_b p_b − A_t p_t, N. A symmetric cylinder takes A (p_b − p_t), the form
    /// its load pressure p_L gives, so that its numbers do not depend on the generalization.
    pub fn piston_force(&self, p_b: f64, p_t: f64) -> f64 {
        if self.is_symmetric() {
            self.a_b() * (p_b - p_t)
        } else {
            self.a_b() * p_b - self.a_t() * p_t
        }
    }

    /// Chamber volumes (V_b + A_b x, V_t − A_t x) at position x, m³. x is clamped to the
    /// stroke so that an end-stop penetration never produces a zero or negative volume.
    pub fn volumes(&self, x: f64) -> (f64, f64) {
        let x = x.clamp(-self.x_max, self.x_max);
        (self.v_b0 + self.a_b() * x, self.v_t0 - self.a_t() * x)
    }

    /// Capacitance factor c(x) = 1/(V_b + A x) + 1/(V_t − A x), 1/m³, of a symmetric cylinder
    /// (docs/physics.md §3.1).
    pub fn capacitance(&self, x: f64) -> f64 {
        let (vb, vt) = self.volumes(x);
        1.0 / vb + 1.0 / vt
    }

    /// Hydraulic stiffness β (A_b²/V_b + A_t²/V_t) at position x, N/m.
    pub fn hydraulic_stiffness(&self, x: f64) -> f64 {
        let (vb, vt) = self.volumes(x);
        let (a_b, a_t) = (self.a_b(), self.a_t());
        self.beta_e * (a_b * a_b / vb + a_t * a_t / vt)
    }

    /// Hydraulic natural frequency ω_h(x) = sqrt(β (A_b²/V_b + A_t²/V_t) / m), rad/s
    /// (docs/physics.md §7.1; β A² c(x) / m for a symmetric cylinder).
    pub fn hydraulic_frequency(&self, x: f64) -> f64 {
        (self.hydraulic_stiffness(x) / self.m_p).sqrt()
    }
}

pub(crate) fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() {
        name.to_string()
    } else {
        format!("{prefix}.{name}")
    }
}

/// External load F_L(t, x, v) = k x + c v + F_0 + F_p(t) (tensile positive, Eq 7), N: a
/// specimen's spring and damper, a constant force and a force profile over time. Zero by
/// default (the paper's 11 kg mass without specimen).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoadParams {
    /// Specimen stiffness k, N/m.
    pub stiffness: f64,
    /// Specimen damping c, N·s/m.
    pub damping: f64,
    /// Constant force F_0, N (a press's or a dead weight's).
    pub force: f64,
    /// A CSV file of `t,F` rows (s, N; a header line is allowed), relative to the rig file:
    /// F_p(t), linear between rows, the last row's force after it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub profile: Option<std::path::PathBuf>,
    /// Repeat the profile with the period of its last row's time (a fatigue test's cycle).
    pub repeat: bool,
    /// The profile's rows, read when the rig file is loaded.
    #[serde(skip)]
    pub samples: LoadSamples,
}

/// A force profile's rows (t ascending from 0, s; F, N).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LoadSamples {
    pub t: Vec<f64>,
    pub f: Vec<f64>,
}

impl LoadSamples {
    /// Parses `t,F` rows; a first line that is not numbers is a header. The error names the
    /// line.
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut out = Self::default();
        for (k, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            let nums: Option<Vec<f64>> = cells.iter().map(|c| c.parse().ok()).collect();
            let row = match nums {
                Some(v) if v.len() == 2 && v.iter().all(|x: &f64| x.is_finite()) => v,
                _ if out.t.is_empty() && k == 0 => continue,
                _ => {
                    return Err(format!(
                        "line {}: expected `t,F` (two finite numbers, s and N), found `{line}`",
                        k + 1
                    ));
                }
            };
            if out.t.last().is_some_and(|&last| row[0] <= last) || row[0] < 0.0 {
                return Err(format!(
                    "line {}: t = {} s must be >= 0 and after the row before",
                    k + 1,
                    row[0]
                ));
            }
            out.t.push(row[0]);
            out.f.push(row[1]);
        }
        if out.t.is_empty() {
            return Err("no `t,F` rows".into());
        }
        Ok(out)
    }

    /// F_p(t), N: linear between rows, held before the first and after the last, or with
    /// `repeat` periodic in the last row's time.
    pub fn at(&self, t: f64, repeat: bool) -> f64 {
        let (ts, fs) = (&self.t, &self.f);
        let Some(&end) = ts.last() else { return 0.0 };
        let t = if repeat && end > 0.0 {
            t.rem_euclid(end)
        } else {
            t
        };
        let k = ts.partition_point(|&x| x <= t);
        if k == 0 {
            return fs[0];
        }
        if k == ts.len() {
            return fs[k - 1];
        }
        let w = (t - ts[k - 1]) / (ts[k] - ts[k - 1]);
        fs[k - 1] + w * (fs[k] - fs[k - 1])
    }
}

impl LoadParams {
    /// The load at time t, N.
    pub fn force_at(&self, t: f64, x: f64, v: f64) -> f64 {
        let f = self.force(x, v);
        if self.samples.t.is_empty() {
            f
        } else {
            f + self.samples.at(t, self.repeat)
        }
    }

    /// The part of the load that does not depend on time, k x + c v + F_0, N.
    pub fn force(&self, x: f64, v: f64) -> f64 {
        self.stiffness * x + self.damping * v + self.force
    }

    /// Ḟ_L = k v + c a (of the spring and damper; the law takes no profile).
    pub fn force_rate(&self, v: f64, a: f64) -> f64 {
        self.stiffness * v + self.damping * a
    }

    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        let c = Check::new(prefix);
        c.non_negative("stiffness", self.stiffness, "N/m")?;
        c.non_negative("damping", self.damping, "N·s/m")?;
        c.that("force", self.force, true, "finite, N")?;
        if self.profile.is_some() && self.samples.t.is_empty() {
            return c.that(
                "profile",
                f64::NAN,
                false,
                "read with the rig file (RigFile::load); this one's rows are missing",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn valve_coefficient_matches_physics_md() {
        let c_v = ValveRating::default().c_v();
        assert!((c_v - 6.822e-6).abs() / 6.822e-6 < 1e-3, "{c_v}");
    }

    #[test]
    fn defaults_validate() {
        ActuatorParams::default().validate("actuator").unwrap();
    }

    #[test]
    fn bad_values_name_key_value_and_range() {
        let p = ActuatorParams {
            a_p: -1.0,
            ..Default::default()
        };
        let e = p.validate("actuator").unwrap_err();
        assert_eq!(e.key, "actuator.a_p");
        assert_eq!(e.value, -1.0);
        assert!(e.to_string().contains("> 0"), "{e}");

        let p = ActuatorParams {
            p_s: 1e5,
            ..Default::default()
        };
        assert_eq!(p.validate("actuator").unwrap_err().key, "actuator.p_s");

        // A stroke longer than the chamber can hold.
        let p = ActuatorParams {
            x_max: 0.1,
            ..Default::default()
        };
        assert_eq!(p.validate("actuator").unwrap_err().key, "actuator.v_b0");

        let mut p = ActuatorParams::default();
        p.valve.i_r = 0.0;
        assert_eq!(
            p.validate("actuator").unwrap_err().key,
            "actuator.valve.i_r"
        );

        let p = ActuatorParams {
            m_p: f64::NAN,
            ..Default::default()
        };
        assert_eq!(p.validate("actuator").unwrap_err().key, "actuator.m_p");
    }

    #[test]
    fn volumes_stay_positive_beyond_the_stroke() {
        let p = ActuatorParams::default();
        for x in [-1.0, -0.06, 0.0, 0.06, 1.0] {
            let (vb, vt) = p.volumes(x);
            assert!(vb > 0.0 && vt > 0.0);
        }
    }
}
