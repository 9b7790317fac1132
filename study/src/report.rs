//! `study.csv` (one row per case) and `study.md` (the table and the paper's claims).

use std::fmt::Write as _;
use std::path::Path;

use eha_config::{AccelSource, EstimateMode, SignMode};

use crate::claims::Claim;
use crate::{CaseResult, Group, Window};
use eha_config::RigFile;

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
        crate::metrics::NEAR_REVERSAL * ctx.window.period_s * 1e3,
        ctx.wall_s
    );
    let _ = writeln!(s, "## What the paper found, and whether this rig agrees\n");
    for c in claims {
        let _ = writeln!(
            s,
            "- **{}** {}  \n  {}{}",
            c.verdict.label(),
            c.claim,
            c.evidence,
            match &c.verdict {
                crate::claims::Verdict::Partly(why) => format!("  \n  What fails: {why}."),
                _ => String::new(),
            }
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

fn reference(rig: &eha_config::RigFile) -> String {
    match &rig.reference {
        eha_config::ReferenceConfig::Sine {
            amplitude,
            frequency,
            ..
        } => format!("{} mm / {} Hz sine", amplitude * 1e3, frequency),
        _ => "non-sine".into(),
    }
}

fn pole_text(rig: &eha_config::RigFile) -> String {
    match rig.controller.poles {
        eha_config::Poles::Real([a, b, c]) if a == b && b == c => {
            format!("a triple closed-loop pole at {a} s⁻¹")
        }
        eha_config::Poles::Real([a, b, c]) => format!("closed-loop poles {a}, {b}, {c} s⁻¹"),
        eha_config::Poles::RealAndPair {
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

/// One sweep of the study: (the swept value of each case's rig, its peak error µm), sorted by
/// the value.
fn sweep(results: &[CaseResult], g: Group, value: impl Fn(&RigFile) -> f64) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = results
        .iter()
        .filter(|r| r.in_group(g))
        .map(|r| (value(&r.rig), r.metrics.peak_error_m * 1e6))
        .collect();
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    out
}

fn joined(values: impl Iterator<Item = String>) -> String {
    values.collect::<Vec<_>>().join(" / ")
}

/// The change from `a` to `b`, in words and percent.
fn change(a: f64, b: f64) -> String {
    let d = (b - a) / a * 100.0;
    if d.abs() < 1.0 {
        format!("within 1 % ({d:+.2} %)")
    } else if d > 0.0 {
        format!("{d:.0} % higher")
    } else {
        format!("{:.0} % lower", -d)
    }
}

/// What the sweeps beyond the paper show: every number, label and comparison from the cases
/// that ran.
fn beyond(results: &[CaseResult]) -> String {
    let mut s = String::new();
    let plant_gamma = results[0].rig.plant.friction.gamma;
    let gammas = sweep(results, Group::Gamma, |r| r.controller.estimate.gamma);
    if let Some(&(best, low)) = gammas.iter().min_by(|a, b| a.1.total_cmp(&b.1)) {
        let high = gammas.iter().map(|g| g.1).fold(f64::MIN, f64::max);
        let _ = writeln!(
            s,
            "- **γ of the estimate**: peak error {} µm for γ = {} s/m. The lowest is at γ = {best} \
             s/m{}; the highest is {} than it.",
            joined(gammas.iter().map(|g| format!("{:.1}", g.1))),
            joined(gammas.iter().map(|g| format!("{}", g.0))),
            if best == plant_gamma {
                ", the plant's own γ".to_string()
            } else {
                format!(" (the plant's γ is {plant_gamma} s/m)")
            },
            change(low, high)
        );
    }
    let ts = sweep(results, Group::Ts, |r| r.rig.ts * 1e3);
    if let (Some(first), Some(last)) = (ts.first(), ts.last()) {
        let rising = ts.windows(2).all(|w| w[1].1 > w[0].1);
        let _ = writeln!(
            s,
            "- **Ts**: peak error {} µm at Ts = {} ms: it {} with the tick, ×{:.1} from {} to {} ms.",
            joined(ts.iter().map(|t| format!("{:.1}", t.1))),
            joined(ts.iter().map(|t| format!("{}", t.0))),
            if rising {
                "grows at every step"
            } else {
                "does not grow monotonically"
            },
            last.1 / first.1,
            first.0,
            last.0
        );
    }
    let pair = |g: Group, label: fn(&RigFile) -> &'static str| -> Vec<(&'static str, f64)> {
        results
            .iter()
            .filter(|r| r.in_group(g))
            .map(|r| (label(&r.rig), r.metrics.peak_error_m * 1e6))
            .collect()
    };
    if let [(a_label, a), (b_label, b)] = pair(Group::Sign, |r| sign(r.controller.sign_mode))[..] {
        let _ = writeln!(
            s,
            "- **sgn(i_v) in g_F**: `{a_label}` {a:.3} µm, `{b_label}` {b:.3} µm: `{b_label}` is {}.",
            change(a, b)
        );
    }
    if let [(a_label, a), (b_label, b)] =
        pair(Group::Accel, |r| accel(r.controller.accel_source))[..]
    {
        let _ = writeln!(
            s,
            "- **ẍ of the law**: from the {a_label} {a:.1} µm, from the {b_label} {b:.1} µm: the \
             {b_label} is {}.",
            change(a, b)
        );
    }
    s
}
