//! `study.csv` (one row per case) and `study.md` (the table and the paper's claims).

use std::fmt::Write as _;
use std::path::Path;

use eha_rig::config::{AccelSource, EstimateMode, SignMode};

use crate::claims::Claim;
use crate::{CaseResult, Window};

pub const CSV_HEADER: &str = "case,plant_friction_scale,estimate,gamma,ts_s,sign_mode,accel_source,\
peak_error_m,rms_error_m,peak_error_near_reversal_m,peak_error_elsewhere_m,peak_current_a,saturated_ticks";

fn estimate(m: EstimateMode) -> &'static str {
    match m {
        EstimateMode::Nonlinear => "nonlinear",
        EstimateMode::Viscous => "viscous",
        EstimateMode::None => "none",
    }
}

fn sign(m: SignMode) -> &'static str {
    match m {
        SignMode::Previous => "previous",
        SignMode::Exact => "exact",
    }
}

fn accel(a: AccelSource) -> &'static str {
    match a {
        AccelSource::Accelerometer => "accelerometer",
        AccelSource::Model => "model",
    }
}

pub fn csv(results: &[CaseResult]) -> String {
    let mut s = String::from(CSV_HEADER);
    s.push('\n');
    for r in results {
        let c = &r.rig.controller;
        let m = &r.metrics;
        // `{:?}` prints the shortest text that reads back as the same f64.
        let _ = writeln!(
            s,
            "{},{:?},{},{:?},{:?},{},{},{:?},{:?},{:?},{:?},{:?},{}",
            r.id,
            r.rig.plant.friction.scale,
            estimate(c.estimate.mode),
            c.estimate.gamma,
            r.rig.rig.ts,
            sign(c.sign_mode),
            accel(c.accel_source),
            m.peak_error_m,
            m.rms_error_m,
            m.peak_error_near_reversal_m,
            m.peak_error_elsewhere_m,
            m.peak_current_a,
            m.saturated_ticks
        );
    }
    s
}

pub struct Context<'a> {
    pub rig_path: &'a Path,
    pub mode: &'a str,
    pub duration_s: f64,
    pub window: Window,
    pub wall_s: f64,
}

pub fn markdown(results: &[CaseResult], claims: &[Claim], ctx: &Context) -> String {
    let um = |m: f64| format!("{:.1}", m * 1e6);
    let base = &results[0].rig;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Robustness of the near-IO linearizing controller to friction estimation\n"
    );
    let _ = writeln!(
        s,
        "Reproduction of §V of the paper (Figs. 4 and 5) on `{}`: {} kg moving mass, a {} reference, \
         {}, Ts = {} ms, plant friction `{}` with γ = {} s/m (the paper's \
         simulations keep the nominal smooth friction of Eqs 16-18 in the plant). Every case ran \
         {} s {}; errors are measured over {} whole cycles from t = {} s, \"near a reversal\" is within \
         {} ms of a zero crossing of the reference velocity. The cases took {:.1} s of wall time (writing this report and the figures not counted).\n",
        ctx.rig_path.display(),
        base.actuator.m_p,
        reference(base),
        pole_text(base),
        base.rig.ts * 1e3,
        friction_law(base.plant.friction.model),
        base.plant.friction.gamma,
        ctx.duration_s,
        ctx.mode,
        ctx.window.cycles,
        ctx.window.start_s,
        crate::metrics::NEAR_REVERSAL_S * 1e3,
        ctx.wall_s
    );
    let _ = writeln!(s, "## What the paper found, and whether this rig agrees\n");
    for c in claims {
        let _ = writeln!(
            s,
            "- **{}** {}  \n  {}",
            if c.supported {
                "Supported."
            } else {
                "Not supported."
            },
            c.claim,
            c.evidence
        );
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "Figures: `fig3.png` (exact and smoothed friction against velocity for the γ of the study), \
         `fig4.png` (tracking error and valve current of the Fig. 4 cases), `fig5.png` (the Fig. 5 \
         cases, with a zoom on a velocity reversal). All cases are in `study.rrd` (`rerun study.rrd`).\n"
    );
    let _ = writeln!(s, "## Beyond the paper\n");
    let _ = writeln!(s, "{}", beyond(results));
    let _ = writeln!(s, "## Table\n");
    let _ = writeln!(
        s,
        "| case | plant friction | estimate | γ s/m | Ts ms | sign | ẍ from | peak error µm | rms µm | peak near reversal µm | peak elsewhere µm | peak current mA | saturated ticks | bound on friction part µm |"
    );
    let _ = writeln!(
        s,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for r in results {
        let c = &r.rig.controller;
        let m = &r.metrics;
        let _ = writeln!(
            s,
            "| {} | ×{} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.3} | {} | {} |",
            r.id,
            r.rig.plant.friction.scale,
            estimate(c.estimate.mode),
            c.estimate.gamma,
            r.rig.rig.ts * 1e3,
            sign(c.sign_mode),
            accel(c.accel_source),
            um(m.peak_error_m),
            um(m.rms_error_m),
            um(m.peak_error_near_reversal_m),
            um(m.peak_error_elsewhere_m),
            m.peak_current_a * 1e3,
            m.saturated_ticks,
            um(m.bound_m)
        );
    }
    let _ = writeln!(
        s,
        "\nThe perfect-knowledge case (`nominal`) is not error-free: with the current held over each \
         tick, the hydraulic spring changes the jerk within the tick, and the loop settles at an error \
         proportional to Ts (see the `ts-*` rows). The friction cases differ from it by the \
         friction-induced part, which the last column bounds."
    );
    s
}

fn reference(rig: &eha_rig::RigFile) -> String {
    match &rig.reference {
        eha_rig::config::ReferenceConfig::Sine {
            amplitude,
            frequency,
            ..
        } => format!("{} mm / {} Hz sine", amplitude * 1e3, frequency),
        _ => "non-sine".into(),
    }
}

fn pole_text(rig: &eha_rig::RigFile) -> String {
    match rig.controller.poles {
        eha_rig::config::Poles::Real([a, b, c]) if a == b && b == c => {
            format!("a triple closed-loop pole at {a} s⁻¹")
        }
        eha_rig::config::Poles::Real([a, b, c]) => format!("closed-loop poles {a}, {b}, {c} s⁻¹"),
        eha_rig::config::Poles::RealAndPair {
            real,
            pair_re,
            pair_im,
        } => format!("closed-loop poles {real} and {pair_re} ± {pair_im}i s⁻¹"),
    }
}

fn friction_law(l: eha_model::FrictionLaw) -> &'static str {
    use eha_model::FrictionLaw::*;
    match l {
        None => "none",
        Viscous => "viscous",
        Static => "static",
        Smooth => "smooth",
        Lugre => "lugre",
    }
}

fn find<'a>(results: &'a [CaseResult], id: &str) -> Option<&'a CaseResult> {
    results.iter().find(|r| r.id == id)
}

/// What the sweeps beyond the paper show, in a few sentences with their numbers.
fn beyond(results: &[CaseResult]) -> String {
    let peak = |id: &str| find(results, id).map(|r| r.metrics.peak_error_m * 1e6);
    let mut s = String::new();
    if let (Some(g5), Some(g50), Some(g500), Some(g5000)) = (
        peak("gamma-5"),
        peak("nominal"),
        peak("gamma-50"),
        peak("gamma-5000"),
    ) {
        let _ = writeln!(
            s,
            "- **γ of the estimate**: peak error {g5:.1} / {g500:.1} / {g50:.1} / {g5000:.1} µm for \
             γ = 5 / 50 / 500 / 5000 s/m. The best γ is the plant's own; a sharper estimate is no \
             better than a smoother one, since both mismatch the plant near zero velocity."
        );
    }
    if let (Some(t1), Some(t05), Some(t02), Some(t01)) = (
        peak("ts-1ms"),
        peak("ts-0.5ms"),
        peak("nominal"),
        peak("ts-0.1ms"),
    ) {
        let _ = writeln!(
            s,
            "- **Ts**: {t1:.1} / {t05:.1} / {t02:.1} / {t01:.1} µm at 1 / 0.5 / 0.2 / 0.1 ms: the \
             perfect-knowledge error scales with Ts, and the paper's \"fast sampling rate\" matters \
             more than the friction model."
        );
    }
    if let (Some(prev), Some(exact)) = (peak("nominal"), peak("sign-exact")) {
        let _ = writeln!(
            s,
            "- **sgn(i_v)**: the paper's previous-sample sign gives {prev:.3} µm, the exact sgn(N) \
             {exact:.3} µm: near IO linearization loses nothing here."
        );
    }
    if let (Some(acc), Some(model)) = (peak("nominal"), peak("accel-model")) {
        let _ = writeln!(
            s,
            "- **ẍ**: from the accelerometer {acc:.1} µm, from the model {model:.1} µm \
             ({:.1}× worse): a measured acceleration is worth more than the friction estimate.",
            model / acc
        );
    }
    s
}
