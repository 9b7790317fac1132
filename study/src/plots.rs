//! The paper's figures, drawn with plotters in the house style of `eha-figures`: Fig. 3
//! (friction and its smooth approximations), Fig. 4 (friction in the plant changed), Fig. 5
//! (friction estimate changed, with a zoom on a velocity reversal).

use std::path::Path;

use eha_figures::plotters::prelude::*;
use eha_figures::{Axes, COLORS, canvas, err, key, legend};
use eha_model::FrictionSets;

use crate::robustness::{FRICTION, NOMINAL, Row};
use crate::{CaseResult, Group, Window};

type PlotResult = Result<(), String>;

/// Fig. 3: Eq 16 and its smooth form for each γ, N against m/s.
pub fn fig3(path: &Path, sets: &FrictionSets, gammas: &[f64]) -> PlotResult {
    eha_figures::fig3(
        path,
        "Fig. 3: friction (Eq 16) and its smooth approximation (Eqs 17-18)",
        sets,
        gammas,
        0.3,
    )
}

/// The samples of the window of a case: (t, value) with value mapped by `f`.
fn series(r: &CaseResult, w: &Window, f: impl Fn(usize) -> f64) -> Vec<(f64, f64)> {
    let ts = r.rig.rig.ts;
    let first = (w.start_s / ts).round() as usize;
    let last = ((w.end_s() / ts).round() as usize).min(r.trace.len());
    // At most ~4000 points per curve, keeping each bin's extreme so no peak disappears.
    let step = ((last - first) / 2000).max(1);
    let mut out = Vec::new();
    let mut k = first;
    while k < last {
        let end = (k + step).min(last);
        let (mut lo, mut hi) = (k, k);
        for j in k..end {
            if f(j) < f(lo) {
                lo = j;
            }
            if f(j) > f(hi) {
                hi = j;
            }
        }
        for j in if lo <= hi { [lo, hi] } else { [hi, lo] } {
            out.push((j as f64 * ts, f(j)));
        }
        k = end;
    }
    out
}

fn time_axes<'s>(x: (f64, f64), y: (f64, f64), y_desc: &'s str) -> Axes<'s> {
    Axes {
        x,
        y,
        x_desc: "time t (s)",
        y_desc,
    }
}

fn range(all: &[Vec<(f64, f64)>]) -> (f64, f64) {
    let (lo, hi) = all
        .iter()
        .flatten()
        .fold((f64::MAX, f64::MIN), |(l, h), (_, y)| {
            (l.min(*y), h.max(*y))
        });
    let pad = 0.08 * (hi - lo).max(1e-12);
    (lo - pad, hi + pad)
}

/// Fig. 4: tracking error and valve current of the plant-friction cases.
pub fn fig4(path: &Path, results: &[CaseResult], w: &Window) -> PlotResult {
    let cases: Vec<&CaseResult> = results.iter().filter(|r| r.in_group(Group::Fig4)).collect();
    let root = canvas(path)?;
    let (top, bottom) = root.split_vertically(eha_figures::SIZE.1 * 3 / 5);
    let x = (w.start_s, w.end_s());
    let errors: Vec<Vec<(f64, f64)>> = cases
        .iter()
        .map(|r| series(r, w, |k| r.trace.e[k] * 1e6))
        .collect();
    let (lo, hi) = range(&errors);
    // Head room for the legend above the curves: the ×2 case peaks at the top.
    let mut chart = eha_figures::chart(
        &top,
        "Fig. 4: the plant's friction changed, nominal nonlinear estimate in the controller",
        &time_axes(x, (lo, hi + 0.3 * (hi - lo)), "tracking error e (µm)"),
        20,
    )?;
    for (k, (r, s)) in cases.iter().zip(&errors).enumerate() {
        let color = COLORS[k % COLORS.len()];
        chart
            .draw_series(LineSeries::new(s.iter().copied(), color.stroke_width(2)))
            .map_err(err)?
            .label(format!(
                "plant friction ×{} (peak {:.1} µm)",
                r.rig.plant.friction.scale,
                r.metrics.peak_error_m * 1e6
            ))
            .legend(key(color));
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight, 18)?;
    let currents: Vec<Vec<(f64, f64)>> = cases
        .iter()
        .map(|r| series(r, w, |k| r.trace.i_v[k] * 1e3))
        .collect();
    let mut chart = eha_figures::chart(
        &bottom,
        "valve current",
        &time_axes(x, range(&currents), "current i_v (mA)"),
        20,
    )?;
    for (k, s) in currents.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        chart
            .draw_series(LineSeries::new(s.iter().copied(), color.stroke_width(2)))
            .map_err(err)?;
    }
    root.present().map_err(err)
}

/// Fig. 5: tracking error of the estimate cases, with a zoom around the reversal of the
/// largest error.
pub fn fig5(path: &Path, results: &[CaseResult], w: &Window) -> PlotResult {
    let cases: Vec<&CaseResult> = results.iter().filter(|r| r.in_group(Group::Fig5)).collect();
    let root = canvas(path)?;
    let x = (w.start_s, w.end_s());
    let errors: Vec<Vec<(f64, f64)>> = cases
        .iter()
        .map(|r| series(r, w, |k| r.trace.e[k] * 1e6))
        .collect();
    let (lo, hi) = range(&errors);
    // Head room for the inset above the curves.
    let mut chart = eha_figures::chart(
        &root,
        "Fig. 5: the controller's friction estimate changed, nominal friction in the plant",
        &time_axes(x, (lo, hi + 1.2 * (hi - lo)), "tracking error e (µm)"),
        20,
    )?;
    let label = |r: &CaseResult| {
        format!(
            "estimate {} (peak {:.1} µm)",
            match r.rig.controller.estimate.mode {
                eha_config::EstimateMode::Nonlinear => "nonlinear",
                eha_config::EstimateMode::Viscous => "viscous",
                eha_config::EstimateMode::None => "none",
            },
            r.metrics.peak_error_m * 1e6
        )
    };
    for (k, (r, s)) in cases.iter().zip(&errors).enumerate() {
        let color = COLORS[k % COLORS.len()];
        chart
            .draw_series(LineSeries::new(s.iter().copied(), color.stroke_width(2)))
            .map_err(err)?
            .label(label(r))
            .legend(key(color));
    }
    legend(&mut chart, SeriesLabelPosition::UpperLeft, 18)?;

    // The inset: ±25 ms around the reversal nearest to the largest peak of any case.
    let worst = cases
        .iter()
        .max_by(|a, b| a.metrics.peak_error_m.total_cmp(&b.metrics.peak_error_m))
        .ok_or("no Fig. 5 case")?;
    let t_peak = worst.metrics.peak_time_s;
    let (t0, t1) = (t_peak - 0.025, t_peak + 0.025);
    let zoom: Vec<Vec<(f64, f64)>> = cases
        .iter()
        .map(|r| {
            let ts = r.rig.rig.ts;
            let a = ((t0 / ts).max(0.0) as usize).min(r.trace.len());
            let b = ((t1 / ts) as usize).min(r.trace.len());
            (a..b)
                .map(|k| (k as f64 * ts, r.trace.e[k] * 1e6))
                .collect()
        })
        .collect();
    let (w_px, h_px) = eha_figures::SIZE;
    let inset = root
        .clone()
        .shrink((w_px * 45 / 100, 110), (w_px * 52 / 100, h_px * 40 / 100));
    inset.fill(&WHITE).map_err(err)?;
    let mut zc = eha_figures::chart(
        &inset,
        "zoom on a velocity reversal",
        &time_axes((t0, t1), range(&zoom), "e (µm)"),
        16,
    )?;
    for (k, s) in zoom.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        zc.draw_series(LineSeries::new(s.iter().copied(), color.stroke_width(2)))
            .map_err(err)?;
    }
    root.present().map_err(err)
}

/// The tornado figure of `eha study --robustness`: per rig, each model error's peak tracking
/// error over the rig's nominal case's, on a log axis (a law made unstable by one error and
/// a 10 % change by another both read), largest at the top; the paper's friction question in
/// black, errors that make it worse in red, better in blue.
pub fn tornado(path: &Path, rows: &[Row]) -> PlotResult {
    let mut rigs: Vec<&str> = rows.iter().map(|r| r.rig.as_str()).collect();
    rigs.dedup();
    let root = canvas(path)?;
    let panels = root.split_evenly((1, rigs.len().max(1)));
    let finite = || {
        rows.iter()
            .map(|r| r.ratio)
            .filter(|r| r.is_finite() && *r > 0.0)
    };
    let span = (
        finite().fold(0.5, f64::min) / 1.5,
        finite().fold(2.0, f64::max) * 1.5,
    );
    for (area, rig) in panels.iter().zip(&rigs) {
        let mut cases: Vec<&Row> = rows
            .iter()
            .filter(|r| r.rig == *rig && r.case != NOMINAL)
            .collect();
        cases.sort_by(|a, b| a.ratio.ln().abs().total_cmp(&b.ratio.ln().abs()));
        tornado_panel(area, rig, &cases, span)?;
    }
    root.present().map_err(err)
}

/// One rig's bars, the smallest change at the bottom, over the ratio axis `(lo, hi)`.
fn tornado_panel(
    area: &DrawingArea<BitMapBackend<'_>, eha_figures::plotters::coord::Shift>,
    rig: &str,
    cases: &[&Row],
    (lo, hi): (f64, f64),
) -> PlotResult {
    let n = cases.len();
    let label = |y: &f64| {
        let k = y.round();
        match cases.get(k as usize) {
            Some(r) if (y - k).abs() < 1e-6 && k >= 0.0 => r.case.to_string(),
            _ => String::new(),
        }
    };
    let x_label = |x: &f64| format!("{x}×");
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!("rig {rig}: peak tracking error"),
            ("sans-serif", 26),
        )
        .margin(16)
        .x_label_area_size(60)
        .y_label_area_size(170)
        .build_cartesian_2d((lo..hi).log_scale(), -0.6..(n as f64 - 0.4))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("over the nominal case's (log scale)")
        .x_label_formatter(&x_label)
        .y_labels(n.max(1))
        .y_label_formatter(&label)
        .disable_y_mesh()
        .label_style(("sans-serif", 18))
        .axis_desc_style(("sans-serif", 22))
        .draw()
        .map_err(err)?;
    let bar = |(k, r): (usize, &&Row)| {
        let color = match r.case {
            FRICTION => COLORS[0],
            _ if r.ratio > 1.0 => COLORS[1],
            _ => COLORS[2],
        };
        let y = k as f64;
        Rectangle::new(
            [(1.0, y - 0.35), (r.ratio.clamp(lo, hi), y + 0.35)],
            color.filled(),
        )
    };
    chart
        .draw_series(cases.iter().enumerate().map(bar))
        .map_err(err)?;
    chart
        .draw_series(std::iter::once(PathElement::new(
            [(1.0, -0.6), (1.0, n as f64 - 0.4)],
            BLACK.stroke_width(2),
        )))
        .map_err(err)?;
    Ok(())
}
