//! Servovalve: current saturation, spool dynamics and the per-land orifice flows.
//!
//! The spool position is carried as an equivalent current i_s (A): the flow of the lands is that
//! of a static valve driven by i_s. Ideal dynamics make i_s the saturated command itself.

use serde::{Deserialize, Serialize};

use crate::params::{Check, ParamError};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SpoolModel {
    /// The spool follows the command instantly (the paper's controller assumption).
    Ideal,
    /// τ di_s/dt = i − i_s.
    FirstOrder,
    /// d²i_s/dt² + 2ζω di_s/dt + ω² i_s = ω² i.
    SecondOrder,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ValveDynamics {
    pub kind: SpoolModel,
    /// First-order time constant τ_v, s.
    pub tau: f64,
    /// Second-order natural frequency ω_v, rad/s.
    pub omega: f64,
    /// Second-order damping ratio ζ_v.
    pub zeta: f64,
}

impl Default for ValveDynamics {
    fn default() -> Self {
        Self {
            kind: SpoolModel::Ideal,
            tau: 1e-3,
            omega: 2.0 * std::f64::consts::PI * 150.0,
            zeta: 0.7,
        }
    }
}

impl ValveDynamics {
    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        let c = Check::new(prefix);
        match self.kind {
            SpoolModel::Ideal => Ok(()),
            SpoolModel::FirstOrder => c.positive("tau", self.tau, "s"),
            SpoolModel::SecondOrder => {
                c.positive("omega", self.omega, "rad/s")?;
                c.positive("zeta", self.zeta, "")
            }
        }
    }

    /// Spool rates (di_s/dt, d²i_s/dt²) for saturated command `u`.
    pub fn rates(&self, u: f64, i_s: f64, i_s_dot: f64) -> (f64, f64) {
        match self.kind {
            SpoolModel::Ideal => (0.0, 0.0),
            SpoolModel::FirstOrder => ((u - i_s) / self.tau, 0.0),
            SpoolModel::SecondOrder => (
                i_s_dot,
                self.omega * self.omega * (u - i_s) - 2.0 * self.zeta * self.omega * i_s_dot,
            ),
        }
    }
}

/// Clamps a commanded current to ±i_max. A non-finite command is the valve's safe value, 0 A.
pub fn saturate(i: f64, i_max: f64) -> f64 {
    if i.is_finite() {
        i.clamp(-i_max, i_max)
    } else {
        0.0
    }
}

/// Signed square root: sgn(y)·sqrt(|y|), so a reversed pressure drop reverses the flow.
pub fn signed_sqrt(y: f64) -> f64 {
    y.signum() * y.abs().sqrt()
}

/// Flows into the bottom and into the top chamber (q_b, q_t), m³/s, of a matched, critically
/// centred four-way valve at spool current `i`: each land is a turbulent orifice
/// q = C_v·i·sgn(Δp)·sqrt(|Δp|) (docs/physics.md §3.6, plant side).
pub fn land_flows(c_v: f64, i: f64, p_b: f64, p_t: f64, p_s: f64, p_r: f64) -> (f64, f64) {
    if i >= 0.0 {
        (
            c_v * i * signed_sqrt(p_s - p_b),
            -c_v * i * signed_sqrt(p_t - p_r),
        )
    } else {
        (
            c_v * i * signed_sqrt(p_b - p_r),
            -c_v * i * signed_sqrt(p_s - p_t),
        )
    }
}

/// Load flow of the three-state model, Eq (4) form with a signed root:
/// q_L = C_v·i·sgnsqrt((p_s − p_R − sgn(i)·p_L)/2), m³/s.
pub fn load_flow(c_v: f64, i: f64, p_l: f64, p_s: f64, p_r: f64) -> f64 {
    let sign = if i >= 0.0 { 1.0 } else { -1.0 };
    c_v * i * signed_sqrt((p_s - p_r - sign * p_l) / 2.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::ActuatorParams;

    /// docs/physics.md §7.4: q_L(i, p_L) = −q_L(−i, −p_L), and the rated flow is recovered.
    #[test]
    fn load_flow_is_odd_and_recovers_rated_flow() {
        let a = ActuatorParams::default();
        let c_v = a.valve.c_v();
        for (i, p_l) in [(0.01, 1e6), (0.05, -3e6), (0.002, 19e6), (0.03, -25e6)] {
            let q = load_flow(c_v, i, p_l, a.p_s, a.p_r);
            let q_neg = load_flow(c_v, -i, -p_l, a.p_s, a.p_r);
            assert!(
                (q + q_neg).abs() <= 1e-15 * q.abs().max(1e-12),
                "{q} {q_neg}"
            );
        }
        let p_l = a.p_s - a.p_r - a.valve.dp_r;
        let q = load_flow(c_v, a.valve.i_r, p_l, a.p_s, a.p_r);
        assert!((q - a.valve.q_r).abs() / a.valve.q_r < 1e-12);
    }

    #[test]
    fn land_flows_reduce_to_load_flow_under_merritt() {
        let a = ActuatorParams::default();
        let c_v = a.valve.c_v();
        for (i, p_l) in [(0.02, 2e6), (-0.03, -5e6), (0.01, -1e6)] {
            let p_b = (a.p_s + a.p_r + p_l) / 2.0;
            let p_t = (a.p_s + a.p_r - p_l) / 2.0;
            let (q_b, q_t) = land_flows(c_v, i, p_b, p_t, a.p_s, a.p_r);
            let q_l = load_flow(c_v, i, p_l, a.p_s, a.p_r);
            assert!((q_b - q_l).abs() < 1e-15);
            assert!((q_t + q_l).abs() < 1e-15);
        }
    }

    #[test]
    fn saturation_and_nan() {
        assert_eq!(saturate(0.1, 0.05), 0.05);
        assert_eq!(saturate(-0.1, 0.05), -0.05);
        assert_eq!(saturate(f64::NAN, 0.05), 0.0);
        assert_eq!(saturate(0.01, 0.05), 0.01);
    }
}
