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
    /// τ di_s/dt = i − i_s, with τ = 1/(2π f_v).
    FirstOrder,
    /// d²i_s/dt² + 2ζω di_s/dt + ω² i_s = ω² i, with ω = 2π f_v.
    SecondOrder,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ValveDynamics {
    pub kind: SpoolModel,
    /// Bandwidth f_v, Hz, as a valve's data sheet gives it: the −3 dB frequency of the
    /// first-order spool, the −90° frequency (the natural frequency, whatever ζ) of the
    /// second-order one.
    pub bandwidth: f64,
    /// Second-order damping ratio ζ_v.
    pub zeta: f64,
    /// Transition pressure drop p_tr of each land's orifice, Pa: below it the flow is laminar
    /// ([`orifice`]), so that the flow's slope stays finite at Δp = 0 (a stalled or end-stopped
    /// piston, a land at a chamber's pressure).
    pub p_laminar: f64,
}

impl Default for ValveDynamics {
    fn default() -> Self {
        Self {
            kind: SpoolModel::Ideal,
            bandwidth: 150.0,
            zeta: 0.7,
            p_laminar: 1e5,
        }
    }
}

impl ValveDynamics {
    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        let c = Check::new(prefix);
        c.positive("p_laminar", self.p_laminar, "Pa")?;
        match self.kind {
            SpoolModel::Ideal => Ok(()),
            SpoolModel::FirstOrder => c.positive("bandwidth", self.bandwidth, "Hz"),
            SpoolModel::SecondOrder => {
                c.positive("bandwidth", self.bandwidth, "Hz")?;
                c.positive("zeta", self.zeta, "")
            }
        }
    }

    /// The bandwidth as an angular frequency, rad/s: 1/τ of the first-order spool, ω of the
    /// second-order one.
    pub fn omega(&self) -> f64 {
        std::f64::consts::TAU * self.bandwidth
    }

    /// Spool rates (di_s/dt, d²i_s/dt²) for saturated command `u`.
    pub fn rates(&self, u: f64, i_s: f64, i_s_dot: f64) -> (f64, f64) {
        match self.kind {
            SpoolModel::Ideal => (0.0, 0.0),
            SpoolModel::FirstOrder => ((u - i_s) * self.omega(), 0.0),
            SpoolModel::SecondOrder => {
                let w = self.omega();
                (i_s_dot, w * w * (u - i_s) - 2.0 * self.zeta * w * i_s_dot)
            }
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

/// The orifice's flow per unit opening at pressure drop `dp`, √Pa: turbulent, sgn(Δp)·√|Δp|,
/// above the transition drop `p_tr`; below it the odd cubic (Δp/(4√p_tr))·(5 − (Δp/p_tr)²),
/// which meets the root with the same value and slope at ±p_tr and has the finite slope
/// 5/(4√p_tr) at Δp = 0 where the root's is infinite (docs/physics.md §9). Above p_tr it is
/// the root itself, bit for bit.
pub fn orifice(dp: f64, p_tr: f64) -> f64 {
    if dp.abs() >= p_tr {
        signed_sqrt(dp)
    } else {
        let r = dp / p_tr;
        dp / (4.0 * p_tr.sqrt()) * (5.0 - r * r)
    }
}

/// Flows into the bottom and into the top chamber (q_b, q_t), m³/s, of a matched, critically
/// centred four-way valve at spool current `i`: each land an [`orifice`],
/// q = C_v·i·sgn(Δp)·sqrt(|Δp|) above the transition drop `p_tr` (docs/physics.md §3.6, plant side).
pub fn land_flows(c_v: f64, i: f64, p_b: f64, p_t: f64, p: &Supply) -> (f64, f64) {
    if i >= 0.0 {
        (
            c_v * i * orifice(p.p_s - p_b, p.p_tr),
            -c_v * i * orifice(p_t - p.p_r, p.p_tr),
        )
    } else {
        (
            c_v * i * orifice(p_b - p.p_r, p.p_tr),
            -c_v * i * orifice(p.p_s - p_t, p.p_tr),
        )
    }
}

/// What a land's flow depends on besides the chambers: supply and return pressure and the
/// orifice's transition drop, Pa.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Supply {
    pub p_s: f64,
    pub p_r: f64,
    pub p_tr: f64,
}

/// Load flow of the three-state model, Eq (4) form with an [`orifice`]:
/// q_L = C_v·i·sgnsqrt((p_s − p_R − sgn(i)·p_L)/2), m³/s.
pub fn load_flow(c_v: f64, i: f64, p_l: f64, p: &Supply) -> f64 {
    let sign = if i >= 0.0 { 1.0 } else { -1.0 };
    c_v * i * orifice((p.p_s - p.p_r - sign * p_l) / 2.0, p.p_tr)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::ActuatorParams;

    fn supply(a: &ActuatorParams) -> Supply {
        Supply {
            p_s: a.p_s,
            p_r: a.p_r,
            p_tr: ValveDynamics::default().p_laminar,
        }
    }

    /// docs/physics.md §7.4: q_L(i, p_L) = −q_L(−i, −p_L), and the rated flow is recovered.
    #[test]
    fn load_flow_is_odd_and_recovers_rated_flow() {
        let a = ActuatorParams::default();
        let c_v = a.valve.c_v();
        let p = supply(&a);
        for (i, p_l) in [(0.01, 1e6), (0.05, -3e6), (0.002, 19e6), (0.03, -25e6)] {
            let q = load_flow(c_v, i, p_l, &p);
            let q_neg = load_flow(c_v, -i, -p_l, &p);
            assert!(
                (q + q_neg).abs() <= 1e-15 * q.abs().max(1e-12),
                "{q} {q_neg}"
            );
        }
        let p_l = a.p_s - a.p_r - a.valve.dp_r;
        let q = load_flow(c_v, a.valve.i_r, p_l, &p);
        assert!((q - a.valve.q_r).abs() / a.valve.q_r < 1e-12);
    }

    #[test]
    fn land_flows_reduce_to_load_flow_under_merritt() {
        let a = ActuatorParams::default();
        let c_v = a.valve.c_v();
        let p = supply(&a);
        for (i, p_l) in [(0.02, 2e6), (-0.03, -5e6), (0.01, -1e6)] {
            let p_b = (a.p_s + a.p_r + p_l) / 2.0;
            let p_t = (a.p_s + a.p_r - p_l) / 2.0;
            let (q_b, q_t) = land_flows(c_v, i, p_b, p_t, &p);
            let q_l = load_flow(c_v, i, p_l, &p);
            assert!((q_b - q_l).abs() < 1e-15);
            assert!((q_t + q_l).abs() < 1e-15);
        }
    }

    /// The laminar region meets the root with its value and slope, is odd, and leaves the
    /// root's bits above the transition.
    #[test]
    fn the_orifice_is_laminar_below_its_transition_and_turbulent_above() {
        let p_tr = 1e5;
        let slope = |f: &dyn Fn(f64) -> f64, y: f64| (f(y + 1.0) - f(y - 1.0)) / 2.0;
        let o = |y: f64| orifice(y, p_tr);
        for y in [p_tr - 1e-6, p_tr] {
            assert!((o(y) - p_tr.sqrt()).abs() < 1e-6, "{}", o(y));
        }
        let inside = slope(&|y| o(y), p_tr - 2.0);
        let outside = slope(&|y| o(y), p_tr + 2.0);
        assert!((inside / outside - 1.0).abs() < 1e-4, "{inside} {outside}");
        assert_eq!(o(0.0), 0.0);
        assert!((slope(&|y| o(y), 0.0) - 5.0 / (4.0 * p_tr.sqrt())).abs() < 1e-9);
        for y in [1.0, 3e4, 9.9e4, 2e5, 1e7] {
            assert_eq!(o(-y), -o(y));
        }
        for y in [1e5, 2e5, 1.23e7] {
            assert_eq!(o(y).to_bits(), signed_sqrt(y).to_bits());
        }
        // Monotonic through the transition: more drop, more flow.
        let ys: Vec<f64> = (0..400).map(|k| k as f64 * 500.0).collect();
        assert!(ys.windows(2).all(|w| o(w[1]) > o(w[0])));
    }

    /// Gain and phase of the spool at `f` Hz: RK4 at 1 µs over 20 periods, the last 10 fitted
    /// against sin and cos.
    fn response(v: &ValveDynamics, f: f64) -> (f64, f64) {
        let (dt, w) = (1e-6, std::f64::consts::TAU * f);
        let n = (20.0 / f / dt) as usize;
        let (mut y, mut t, mut s, mut c) = ([0.0f64; 2], 0.0, 0.0, 0.0);
        let d = |t: f64, y: [f64; 2]| {
            let (a, b) = v.rates((w * t).sin(), y[0], y[1]);
            match v.kind {
                SpoolModel::FirstOrder => [a, 0.0],
                _ => [a, b],
            }
        };
        for k in 0..n {
            let k1 = d(t, y);
            let k2 = d(
                t + dt / 2.0,
                [y[0] + dt / 2.0 * k1[0], y[1] + dt / 2.0 * k1[1]],
            );
            let k3 = d(
                t + dt / 2.0,
                [y[0] + dt / 2.0 * k2[0], y[1] + dt / 2.0 * k2[1]],
            );
            let k4 = d(t + dt, [y[0] + dt * k3[0], y[1] + dt * k3[1]]);
            for j in 0..2 {
                y[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
            }
            t += dt;
            if k >= n / 2 {
                s += y[0] * (w * t).sin();
                c += y[0] * (w * t).cos();
            }
        }
        let m = (n - n / 2) as f64 / 2.0;
        ((s * s + c * c).sqrt() / m, c.atan2(s).to_degrees())
    }

    /// `bandwidth` is what a valve's data sheet gives: −3 dB of the first-order spool, −90° of
    /// the second-order one whatever its damping.
    #[test]
    fn the_bandwidth_is_the_data_sheets() {
        let first = ValveDynamics {
            kind: SpoolModel::FirstOrder,
            bandwidth: 80.0,
            ..Default::default()
        };
        let (gain, phase) = response(&first, 80.0);
        assert!((gain - 0.5f64.sqrt()).abs() < 1e-3, "{gain}");
        assert!((phase + 45.0).abs() < 0.1, "{phase}");
        for zeta in [0.4, 0.7, 1.2] {
            let second = ValveDynamics {
                kind: SpoolModel::SecondOrder,
                bandwidth: 120.0,
                zeta,
                ..Default::default()
            };
            let (gain, phase) = response(&second, 120.0);
            assert!((phase + 90.0).abs() < 0.1, "ζ {zeta}: {phase}");
            assert!((gain - 1.0 / (2.0 * zeta)).abs() < 1e-3, "ζ {zeta}: {gain}");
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
