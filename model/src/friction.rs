//! Piston friction (paper §IV, docs/physics.md §2.1, §3.3 and §4).
//!
//! One parameter set per direction ([`StribeckSet`], the ± superscripts of Eq 16). The same
//! functions serve the plant (its truth) and the controller (its estimate), so an estimate with
//! the plant's parameters is exactly the plant's friction.

use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_2_PI;

use crate::params::{Check, ParamError, join};

/// One direction's coefficients of Eq 16 (with velocity in the exponent, docs/physics.md §2.1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StribeckSet {
    /// Viscous coefficient F_v, N·s/m.
    pub f_v: f64,
    /// Coulomb level F_c, N.
    pub f_c: f64,
    /// Static (breakaway) level F_s, N.
    pub f_s: f64,
    /// Stribeck velocity C_s, m/s.
    pub c_s: f64,
    /// Stribeck exponent δ (1 as in Eq 16; 2 is the Gaussian LuGre form).
    #[serde(default = "one")]
    pub delta: f64,
}

fn one() -> f64 {
    1.0
}

impl StribeckSet {
    pub const UP: Self = Self {
        f_v: 1500.0,
        f_c: 250.0,
        f_s: 400.0,
        c_s: 0.025,
        delta: 1.0,
    };
    pub const DOWN: Self = Self {
        f_v: 1200.0,
        f_c: 200.0,
        f_s: 320.0,
        c_s: 0.020,
        delta: 1.0,
    };

    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        let c = Check::new(prefix);
        c.non_negative("f_v", self.f_v, "N·s/m")?;
        c.non_negative("f_c", self.f_c, "N")?;
        c.that(
            "f_s",
            self.f_s,
            self.f_s >= self.f_c,
            format!(">= f_c = {} N", self.f_c),
        )?;
        c.positive("c_s", self.c_s, "m/s")?;
        c.that(
            "delta",
            self.delta,
            (1.0..=4.0).contains(&self.delta),
            "in [1, 4]",
        )
    }

    pub fn scaled(&self, k: f64) -> Self {
        Self {
            f_v: self.f_v * k,
            f_c: self.f_c * k,
            f_s: self.f_s * k,
            ..*self
        }
    }

    /// The velocity-dependent level g(|v|) = F_c + (F_s − F_c)·exp(−(|v|/C_s)^δ), N.
    pub fn stribeck(&self, speed: f64) -> f64 {
        self.f_c + (self.f_s - self.f_c) * self.decay(speed.abs() / self.c_s)
    }

    fn decay(&self, r: f64) -> f64 {
        if self.delta == 1.0 {
            (-r).exp()
        } else {
            (-r.powf(self.delta)).exp()
        }
    }

    /// Eq 16 (corrected): F_v v + sgn(v)·g(|v|), N. Zero at v = 0.
    pub fn exact(&self, v: f64) -> f64 {
        if v == 0.0 {
            0.0
        } else {
            self.f_v * v + v.signum() * self.stribeck(v)
        }
    }

    /// Eqs 17-18 applied to Eq 16: sgn(v) ≈ s(v) = (2/π)atan(γv), |v| ≈ v·s(v).
    /// Returns (F̂, dF̂/dv) in N and N·s/m; the derivative is analytic (docs/physics.md §3.3).
    pub fn smooth(&self, gamma: f64, v: f64) -> (f64, f64) {
        let gv = gamma * v;
        let s = FRAC_2_PI * gv.atan();
        let ds = FRAC_2_PI * gamma / (1.0 + gv * gv);
        let a = v * s;
        let da = s + v * ds;
        // The reciprocal does not wait for atan, so only a multiply is on the path from v to F̂
        // (the plant evaluates this path 17 times a tick, one after the other).
        let inv_c_s = 1.0 / self.c_s;
        let r = a * inv_c_s;
        let (e, de) = if self.delta == 1.0 {
            let e = (-r).exp();
            (e, -da * inv_c_s * e)
        } else {
            let rd = r.powf(self.delta);
            let e = (-rd).exp();
            let drd = if r > 0.0 { self.delta * rd / r } else { 0.0 };
            (e, -drd * da * inv_c_s * e)
        };
        let span = self.f_s - self.f_c;
        let level = self.f_c + span * e;
        let f = self.f_v * v + s * level;
        let df = self.f_v + ds * level + s * span * de;
        (f, df)
    }
}

/// The two directions: `up` for v ≥ 0, `down` for v < 0. The switch by sgn(v) keeps the smooth
/// form continuous at v = 0 because s(0) = 0 (docs/physics.md §2.6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionSets {
    pub up: StribeckSet,
    pub down: StribeckSet,
}

impl Default for FrictionSets {
    fn default() -> Self {
        Self {
            up: StribeckSet::UP,
            down: StribeckSet::DOWN,
        }
    }
}

impl FrictionSets {
    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        self.up.validate(&join(prefix, "up"))?;
        self.down.validate(&join(prefix, "down"))
    }

    pub fn for_velocity(&self, v: f64) -> &StribeckSet {
        if v >= 0.0 { &self.up } else { &self.down }
    }

    pub fn scaled(&self, k: f64) -> Self {
        Self {
            up: self.up.scaled(k),
            down: self.down.scaled(k),
        }
    }

    /// Eq 16 with the set of the motion's direction, N.
    pub fn exact(&self, v: f64) -> f64 {
        self.for_velocity(v).exact(v)
    }

    /// Smoothed Eq 16 (Eqs 17-18) and its derivative, (N, N·s/m).
    pub fn smooth(&self, gamma: f64, v: f64) -> (f64, f64) {
        self.for_velocity(v).smooth(gamma, v)
    }

    /// Viscous part only, (F_v^± v, F_v^±).
    pub fn viscous(&self, v: f64) -> (f64, f64) {
        let f_v = self.for_velocity(v).f_v;
        (f_v * v, f_v)
    }
}

/// Which friction law the plant's truth follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FrictionLaw {
    None,
    Viscous,
    /// Eq 16 as is: discontinuous at v = 0 (needs a small integration step).
    Static,
    /// Eqs 17-18 applied to Eq 16, the paper's plant in its simulations.
    Smooth,
    /// Asymmetric LuGre whose steady sliding equals Eq 16, with frictional memory.
    Lugre,
}

/// LuGre bristle dynamics with a lagged Stribeck velocity (docs/physics.md §4.1-4.2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LugreParams {
    /// Bristle stiffness σ₀, N/m.
    pub sigma_0: f64,
    /// Bristle damping σ₁, N·s/m.
    pub sigma_1: f64,
    /// Velocity scale of the σ₁ fade-out σ₁·exp(−(v/v_d)²), m/s; 0 keeps σ₁ constant.
    pub v_d: f64,
    /// Frictional-memory time constant for upward motion τ_L+, s (0: no memory).
    pub tau_up: f64,
    /// Frictional-memory time constant for downward motion τ_L−, s.
    pub tau_down: f64,
}

impl Default for LugreParams {
    fn default() -> Self {
        Self {
            sigma_0: 1e7,
            sigma_1: 1.0e4,
            v_d: 0.025,
            tau_up: 0.020,
            tau_down: 0.005,
        }
    }
}

impl LugreParams {
    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        let c = Check::new(prefix);
        c.positive("sigma_0", self.sigma_0, "N/m")?;
        c.non_negative("sigma_1", self.sigma_1, "N·s/m")?;
        c.non_negative("v_d", self.v_d, "m/s")?;
        c.non_negative("tau_up", self.tau_up, "s")?;
        c.non_negative("tau_down", self.tau_down, "s")
    }
}

/// The plant's friction: law, truth parameters and a scale factor (the paper's ±100 % cases).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantFriction {
    pub model: FrictionLaw,
    /// Multiplies F_v, F_c and F_s of both directions (1 nominal, 2 = +100 %, 0 = none).
    pub scale: f64,
    /// Smoothing γ of Eqs 17-18 for the `smooth` law, s/m (docs/physics.md §2.5).
    pub gamma: f64,
    pub up: StribeckSet,
    pub down: StribeckSet,
    pub lugre: LugreParams,
}

impl Default for PlantFriction {
    fn default() -> Self {
        Self {
            model: FrictionLaw::Smooth,
            scale: 1.0,
            gamma: 500.0,
            up: StribeckSet::UP,
            down: StribeckSet::DOWN,
            lugre: LugreParams::default(),
        }
    }
}

impl PlantFriction {
    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        let c = Check::new(prefix);
        c.non_negative("scale", self.scale, "")?;
        c.positive("gamma", self.gamma, "s/m")?;
        self.sets().validate(prefix)?;
        self.lugre.validate(&join(prefix, "lugre"))
    }

    pub fn sets(&self) -> FrictionSets {
        FrictionSets {
            up: self.up,
            down: self.down,
        }
    }

    /// The sets the plant actually feels (after `scale`).
    pub fn effective_sets(&self) -> FrictionSets {
        self.sets().scaled(self.scale)
    }

    /// The law that actually runs: a zero scale is no friction at all (and keeps LuGre from
    /// dividing by a zero Stribeck level).
    pub fn effective_law(&self) -> FrictionLaw {
        if self.scale == 0.0 {
            FrictionLaw::None
        } else {
            self.model
        }
    }
}

/// Friction as the plant evaluates it each derivative call: memoryless laws ignore the states.
#[derive(Debug, Clone, Copy)]
pub struct Friction {
    law: FrictionLaw,
    sets: FrictionSets,
    gamma: f64,
    lugre: LugreParams,
}

/// Friction force and the rates of its two internal states (bristle z, lagged velocity v_L).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionOutput {
    pub force: f64,
    pub z_dot: f64,
    pub v_l_dot: f64,
}

impl Friction {
    pub fn new(cfg: &PlantFriction) -> Self {
        Self {
            law: cfg.effective_law(),
            sets: cfg.effective_sets(),
            gamma: cfg.gamma,
            lugre: cfg.lugre,
        }
    }

    pub fn law(&self) -> FrictionLaw {
        self.law
    }

    pub fn sets(&self) -> &FrictionSets {
        &self.sets
    }

    /// Steady-sliding force at constant velocity v, N: Eq 16 for `static` and `lugre`.
    pub fn steady(&self, v: f64) -> f64 {
        match self.law {
            FrictionLaw::None => 0.0,
            FrictionLaw::Viscous => self.sets.viscous(v).0,
            FrictionLaw::Static | FrictionLaw::Lugre => self.sets.exact(v),
            FrictionLaw::Smooth => self.sets.smooth(self.gamma, v).0,
        }
    }

    /// Steady-state internal states at constant velocity v: (z, v_L).
    pub fn steady_states(&self, v: f64) -> (f64, f64) {
        match self.law {
            FrictionLaw::Lugre => {
                let z = if v == 0.0 {
                    0.0
                } else {
                    v.signum() * self.sets.for_velocity(v).stribeck(v) / self.lugre.sigma_0
                };
                (z, v)
            }
            _ => (0.0, v),
        }
    }

    /// Force and state rates at velocity v with bristle state z and lagged velocity v_l.
    #[inline]
    pub fn evaluate(&self, v: f64, z: f64, v_l: f64) -> FrictionOutput {
        match self.law {
            FrictionLaw::None => FrictionOutput {
                force: 0.0,
                z_dot: 0.0,
                v_l_dot: 0.0,
            },
            FrictionLaw::Viscous => FrictionOutput {
                force: self.sets.viscous(v).0,
                z_dot: 0.0,
                v_l_dot: 0.0,
            },
            FrictionLaw::Static => FrictionOutput {
                force: self.sets.exact(v),
                z_dot: 0.0,
                v_l_dot: 0.0,
            },
            FrictionLaw::Smooth => FrictionOutput {
                force: self.sets.smooth(self.gamma, v).0,
                z_dot: 0.0,
                v_l_dot: 0.0,
            },
            FrictionLaw::Lugre => self.lugre(v, z, v_l),
        }
    }

    fn lugre(&self, v: f64, z: f64, v_l: f64) -> FrictionOutput {
        let p = &self.lugre;
        let set = self.sets.for_velocity(v);
        let tau = if v >= 0.0 { p.tau_up } else { p.tau_down };
        // Frictional memory: the Stribeck level sees a first-order lag of the velocity, so the
        // level is higher while accelerating than while decelerating (Fig. 2's loop).
        let (stribeck_v, v_l_dot) = if tau > 0.0 {
            (v_l, (v - v_l) / tau)
        } else {
            (v, 0.0)
        };
        let g = set.stribeck(stribeck_v);
        let z_dot = v - p.sigma_0 * v.abs() / g * z;
        let sigma_1 = if p.v_d > 0.0 {
            let r = v / p.v_d;
            p.sigma_1 * (-r * r).exp()
        } else {
            p.sigma_1
        };
        FrictionOutput {
            force: p.sigma_0 * z + sigma_1 * z_dot + set.f_v * v,
            z_dot,
            v_l_dot,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f64, b: f64) -> f64 {
        ((a - b) / b).abs()
    }

    /// docs/physics.md §7.5, exact values of the corrected Eq 16 (up set).
    #[test]
    fn eq16_matches_reference_values() {
        let s = FrictionSets::default();
        let v = [0.001, 0.01, 0.05, 0.1, 0.25, 0.44];
        let expect = [395.6, 365.5, 345.3, 402.7, 625.0, 910.0];
        for (v, e) in v.iter().zip(expect) {
            let f = s.exact(*v);
            assert!((f - e).abs() < 0.06, "F({v}) = {f}, expected {e}");
        }
    }

    /// docs/physics.md §7.5, smoothed values with γ = 500 s/m, both directions.
    #[test]
    fn smooth_matches_reference_values() {
        let s = FrictionSets::default();
        let v = [0.001, 0.01, 0.05, 0.1, 0.25, 0.44];
        let up = [119.0, 326.0, 339.5, 399.7, 623.7, 909.3];
        let down = [-95.1, -254.6, -265.1, -318.3, -499.0, -727.4];
        for i in 0..v.len() {
            let fu = s.smooth(500.0, v[i]).0;
            let fd = s.smooth(500.0, -v[i]).0;
            assert!((fu - up[i]).abs() < 0.06, "up F({}) = {fu}", v[i]);
            assert!((fd - down[i]).abs() < 0.06, "down F({}) = {fd}", -v[i]);
        }
    }

    #[test]
    fn smooth_is_continuous_zero_at_rest_and_tends_to_exact() {
        let s = FrictionSets::default();
        assert_eq!(s.smooth(500.0, 0.0).0, 0.0);
        let eps = 1e-12;
        assert!(s.smooth(500.0, eps).0.abs() < 1e-6);
        assert!(s.smooth(500.0, -eps).0.abs() < 1e-6);
        for v in [0.3, -0.3, 0.44] {
            assert!(rel(s.smooth(5000.0, v).0, s.exact(v)) < 1e-3);
        }
    }

    #[test]
    fn analytic_derivative_matches_central_difference() {
        let s = FrictionSets::default();
        for delta in [1.0, 2.0, 1.5] {
            let mut s = s;
            s.up.delta = delta;
            s.down.delta = delta;
            for gamma in [5.0f64, 500.0, 5000.0] {
                for v in [-0.3f64, -0.05, -0.004, -1e-4, 2e-4, 0.003, 0.02, 0.1, 0.44] {
                    // A step well inside the shortest length scale of the curve.
                    let h = 1e-3 * v.abs().min(1.0 / gamma).min(0.02);
                    let fd = (s.smooth(gamma, v + h).0 - s.smooth(gamma, v - h).0) / (2.0 * h);
                    let an = s.smooth(gamma, v).1;
                    assert!(
                        rel(an, fd) < 1e-6,
                        "δ={delta} γ={gamma} v={v}: {an} vs {fd}"
                    );
                }
            }
        }
    }

    #[test]
    fn slope_at_zero_is_fv_plus_two_gamma_over_pi_fs() {
        let s = FrictionSets::default();
        let slope = s.smooth(500.0, 0.0).1;
        assert!(rel(slope, 1500.0 + 2.0 * 500.0 / std::f64::consts::PI * 400.0) < 1e-12);
        assert!(rel(slope, 1.288e5) < 1e-3);
    }

    #[test]
    fn viscous_and_none() {
        let s = FrictionSets::default();
        assert_eq!(s.viscous(0.1), (150.0, 1500.0));
        assert_eq!(s.viscous(-0.1), (-120.0, 1200.0));
        let f = Friction::new(&PlantFriction {
            model: FrictionLaw::None,
            ..Default::default()
        });
        assert_eq!(f.evaluate(0.2, 0.0, 0.0).force, 0.0);
    }

    #[test]
    fn scale_multiplies_force() {
        let cfg = PlantFriction {
            scale: 2.0,
            ..Default::default()
        };
        let f = Friction::new(&cfg).evaluate(0.1, 0.0, 0.0).force;
        let f1 = Friction::new(&PlantFriction::default())
            .evaluate(0.1, 0.0, 0.0)
            .force;
        assert!(rel(f, 2.0 * f1) < 1e-12);
        let zero = Friction::new(&PlantFriction {
            scale: 0.0,
            model: FrictionLaw::Lugre,
            ..Default::default()
        });
        assert_eq!(zero.law(), FrictionLaw::None);
    }

    /// docs/physics.md §7.6: the LuGre steady state equals Eq 16.
    #[test]
    fn lugre_steady_sliding_equals_eq16() {
        let cfg = PlantFriction {
            model: FrictionLaw::Lugre,
            ..Default::default()
        };
        let f = Friction::new(&cfg);
        for v in [-0.44, -0.1, -0.01, 0.001, 0.01, 0.05, 0.25] {
            let (z, v_l) = f.steady_states(v);
            let out = f.evaluate(v, z, v_l);
            assert!(out.z_dot.abs() < 1e-12 * v.abs().max(1.0));
            assert!(rel(out.force, cfg.sets().exact(v)) < 1e-9, "v = {v}");
        }
    }

    #[test]
    fn validation_names_the_key() {
        let mut cfg = PlantFriction::default();
        cfg.down.f_s = 100.0;
        let e = cfg.validate("plant.friction").unwrap_err();
        assert_eq!(e.key, "plant.friction.down.f_s");
        let mut cfg = PlantFriction::default();
        cfg.up.c_s = 0.0;
        assert_eq!(
            cfg.validate("plant.friction").unwrap_err().key,
            "plant.friction.up.c_s"
        );
    }

    fn lugre(tau_up: f64, tau_down: f64) -> Friction {
        Friction::new(&PlantFriction {
            model: FrictionLaw::Lugre,
            lugre: LugreParams {
                tau_up,
                tau_down,
                ..Default::default()
            },
            ..Default::default()
        })
    }

    /// §7.6: below breakaway the bristles deflect by about F/σ₀ (pre-sliding), no sliding.
    #[test]
    fn lugre_pre_sliding_displacement() {
        let f = lugre(0.02, 0.005);
        // A force well below breakaway, ramped in slowly so the mass does not ring.
        let (m, force, ramp) = (11.0, 40.0, 0.05);
        // [x, v, z, v_l, t]
        let mut y = [0.0; 5];
        for _ in 0..200_000 {
            crate::integrate::rk4_step(&mut y, 1e-6, |y| {
                let out = f.evaluate(y[1], y[2], y[3]);
                let applied = force * (y[4] / ramp).min(1.0);
                [y[1], (applied - out.force) / m, out.z_dot, out.v_l_dot, 1.0]
            });
        }
        // x exceeds z by a few per cent: while z builds up, ż = v·(1 − σ₀ z/g) < v.
        let expect = force / 1e7;
        assert!(rel(y[0], expect) < 0.10, "x = {}, expected {expect}", y[0]);
        assert!(y[1].abs() < 1e-6);
    }

    /// Signed area of the friction-velocity loop over the upward half of a prescribed sine
    /// velocity: positive when friction is higher while accelerating (the direction of Fig. 2).
    fn loop_area(f: &Friction, v_amp: f64, hz: f64) -> f64 {
        let omega = 2.0 * std::f64::consts::PI * hz;
        let dt = 1e-6;
        let n = (1.0 / hz / dt) as usize;
        let (mut z, mut v_l) = f.steady_states(0.0);
        let mut area = 0.0;
        for cycle in 0..3 {
            for k in 0..n {
                let t = k as f64 * dt;
                let v = v_amp * (omega * t).sin();
                let dv = v_amp * omega * (omega * t).cos() * dt;
                let out = f.evaluate(v, z, v_l);
                if cycle == 2 && v > 0.0 {
                    area += out.force * dv;
                }
                z += out.z_dot * dt;
                v_l += out.v_l_dot * dt;
            }
        }
        area
    }

    /// §7.6: the hysteresis loop grows with the memory time constant and with frequency.
    #[test]
    fn lugre_loop_area_grows_with_tau_and_frequency() {
        let a0 = loop_area(&lugre(0.0, 0.0), 0.44, 2.0);
        let a5 = loop_area(&lugre(0.005, 0.005), 0.44, 2.0);
        let a20 = loop_area(&lugre(0.02, 0.005), 0.44, 2.0);
        assert!(a0 < a5 && a5 < a20 && a20 > 0.0, "{a0} {a5} {a20}");
        let a20_fast = loop_area(&lugre(0.02, 0.005), 0.44, 4.0);
        assert!(a20_fast > a20, "{a20_fast} vs {a20}");
    }

    /// §7.6: the stick-slip example of Canudas de Wit et al. (1995), unit mass pulled through a
    /// spring at 0.1 m/s: the mass alternately sticks and slips faster than the puller.
    #[test]
    fn lugre_stick_slip_of_canudas_1995() {
        let set = StribeckSet {
            f_v: 0.4,
            f_c: 1.0,
            f_s: 1.5,
            c_s: 0.001,
            delta: 2.0,
        };
        let f = Friction::new(&PlantFriction {
            model: FrictionLaw::Lugre,
            up: set,
            down: set,
            lugre: LugreParams {
                sigma_0: 1e5,
                sigma_1: 1e5f64.sqrt(),
                v_d: 0.0,
                tau_up: 0.0,
                tau_down: 0.0,
            },
            ..Default::default()
        });
        let (k, v_pull, dt) = (2.0, 0.1, 2e-5);
        // [x, v, z, t]
        let mut y = [0.0; 4];
        let (mut v_min, mut v_max) = (f64::MAX, f64::MIN);
        for step in 0..(20.0 / dt) as usize {
            crate::integrate::rk4_step(&mut y, dt, |y| {
                let out = f.evaluate(y[1], y[2], 0.0);
                [y[1], k * (v_pull * y[3] - y[0]) - out.force, out.z_dot, 1.0]
            });
            if step as f64 * dt > 5.0 {
                v_min = v_min.min(y[1]);
                v_max = v_max.max(y[1]);
            }
        }
        assert!(v_min < 0.01, "never sticks: v_min = {v_min}");
        assert!(v_max > 0.15, "never slips: v_max = {v_max}");
    }
}
