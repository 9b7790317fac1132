//! How many RK4 substeps per tick a plant needs to be integrated stably (docs/physics.md §9).
//!
//! Explicit RK4 is stable while every eigenvalue λ of the linearized right-hand side keeps
//! |λ|·dt inside its stability region (2.78 on the negative real axis, 2.83 on the imaginary
//! one). Each stiff path of the plant gets an upper bound of its |λ|, taken where it is worst
//! (the smallest chamber volume, the largest friction slope, full opening); the substep must
//! keep the largest of them under [`LIMIT`].

use std::f64::consts::FRAC_2_PI;

use crate::friction::{FrictionLaw, FrictionSets};
use crate::params::ActuatorParams;
use crate::plant::PlantConfig;
use crate::valve::SpoolModel;

/// |λ|·dt kept below RK4's stability bound with a margin of 10 %.
pub const LIMIT: f64 = 2.5;

/// The stiffest path of a plant: what it is and its rate bound |λ|, 1/s.
#[derive(Debug, Clone, PartialEq)]
pub struct Stiffest {
    pub what: String,
    pub rate: f64,
}

impl Stiffest {
    /// The smallest substep count per tick `ts` that integrates it stably.
    pub fn substeps(&self, ts: f64) -> u32 {
        (self.rate * ts / LIMIT).ceil().max(1.0) as u32
    }
}

/// The stiffest of the plant's paths.
pub fn stiffest(act: &ActuatorParams, cfg: &PlantConfig) -> Stiffest {
    let mut paths = vec![mechanical(act, cfg), pressure(act, cfg)];
    paths.extend(bristles(act, cfg));
    paths.extend(spool(cfg));
    paths
        .into_iter()
        .max_by(|a, b| a.rate.total_cmp(&b.rate))
        .expect("the mechanical and pressure paths are always there")
}

/// The largest friction slope dF_f/dv, N·s/m: F_v + 2γF_s/π for the smoothed law.
fn friction_slope(cfg: &PlantConfig) -> (f64, &'static str) {
    let f = &cfg.friction;
    let FrictionSets { up, down } = f.effective_sets();
    let max = |g: &dyn Fn(&crate::StribeckSet) -> f64| g(&up).max(g(&down));
    match f.effective_law() {
        FrictionLaw::None => (0.0, "no friction"),
        FrictionLaw::Viscous => (max(&|s| s.f_v), "F_v"),
        FrictionLaw::Static => (
            max(&|s| s.f_v + (s.f_s - s.f_c) / s.c_s),
            "F_v + (F_s − F_c)/C_s",
        ),
        FrictionLaw::Smooth => (
            max(&|s| s.f_v + FRAC_2_PI * f.gamma * s.f_s),
            "F_v + 2γF_s/π",
        ),
        FrictionLaw::Lugre => (max(&|s| s.f_v) + f.lugre.sigma_1, "F_v + σ₁"),
    }
}

/// The piston as a mass on the oil column, the end stop, the load and the friction: a damped
/// oscillator whose |λ| is at most c/m + √(k/m).
fn mechanical(act: &ActuatorParams, cfg: &PlantConfig) -> Stiffest {
    let (slope, name) = friction_slope(cfg);
    let k_oil = act
        .hydraulic_stiffness(act.x_max)
        .max(act.hydraulic_stiffness(-act.x_max));
    let mut k = k_oil + cfg.end_stop.stiffness + cfg.load.stiffness;
    if cfg.friction.effective_law() == FrictionLaw::Lugre {
        k += cfg.friction.lugre.sigma_0;
    }
    let c = slope + cfg.end_stop.damping + cfg.load.damping;
    Stiffest {
        what: format!(
            "the piston: friction slope {name} = {slope:.3e} N·s/m, oil and end-stop stiffness {k:.3e} N/m, mass {} kg",
            act.m_p
        ),
        rate: c / act.m_p + (k / act.m_p).sqrt(),
    }
}

/// A chamber's pressure against its land's flow at full opening: β/V · C_v i_r · dq/dΔp, with
/// the orifice's largest slope 5/(4√p_tr) in its laminar region, at the smallest volume.
fn pressure(act: &ActuatorParams, cfg: &PlantConfig) -> Stiffest {
    let (vb, vt) = (act.volumes(act.x_max).1, act.volumes(-act.x_max).0);
    let v_min = vb.min(vt);
    let p_tr = cfg.valve.p_laminar;
    let flow_slope = act.valve.c_v() * act.valve.i_r * 5.0 / (4.0 * p_tr.sqrt()) + act.c_l;
    Stiffest {
        what: format!(
            "a chamber's pressure: β = {} Pa over its smallest volume {v_min:.4e} m³ against the valve's flow slope at p_laminar = {p_tr} Pa",
            act.beta_e
        ),
        rate: act.beta_e / v_min * flow_slope,
    }
}

/// LuGre's bristle state relaxes at σ₀|v|/g(v): at most σ₀ v_max / F_c, with v_max the
/// no-load velocity at full opening.
fn bristles(act: &ActuatorParams, cfg: &PlantConfig) -> Option<Stiffest> {
    let f = &cfg.friction;
    if f.effective_law() != FrictionLaw::Lugre {
        return None;
    }
    let FrictionSets { up, down } = f.effective_sets();
    let f_c = up.f_c.min(down.f_c).max(f64::MIN_POSITIVE);
    let v_max = act.valve.c_v() * act.valve.i_r * ((act.p_s - act.p_r) / 2.0).sqrt()
        / act.a_b().min(act.a_t());
    let mut rate = f.lugre.sigma_0 * v_max / f_c;
    for tau in [f.lugre.tau_up, f.lugre.tau_down] {
        if tau > 0.0 {
            rate = rate.max(1.0 / tau);
        }
    }
    Some(Stiffest {
        what: format!(
            "LuGre's bristles: σ₀ = {} N/m at {v_max:.3} m/s over F_c = {f_c} N",
            f.lugre.sigma_0
        ),
        rate,
    })
}

fn spool(cfg: &PlantConfig) -> Option<Stiffest> {
    let v = &cfg.valve;
    let rate = match v.kind {
        SpoolModel::Ideal => return None,
        SpoolModel::FirstOrder => v.omega(),
        SpoolModel::SecondOrder => v.omega() * (2.0 * v.zeta).max(1.0),
    };
    Some(Stiffest {
        what: "the spool".into(),
        rate,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_rig_needs_fewer_substeps_than_it_takes() {
        let cfg = PlantConfig::default();
        let s = stiffest(&ActuatorParams::default(), &cfg);
        assert!(s.substeps(2e-4) <= cfg.substeps, "{s:?}");
    }

    #[test]
    fn a_sharper_friction_needs_more_substeps() {
        let mut cfg = PlantConfig::default();
        let act = ActuatorParams::default();
        let before = stiffest(&act, &cfg).substeps(2e-4);
        cfg.friction.gamma = 5e4;
        let s = stiffest(&act, &cfg);
        assert!(s.substeps(2e-4) > 10 * before, "{s:?}");
        assert!(s.what.contains("friction slope"), "{}", s.what);
    }
}
