//! The paper's figures, drawn with plotters: Fig. 3 (friction and its smooth approximations),
//! Fig. 4 (friction in the plant changed), Fig. 5 (friction estimate changed, with a zoom on a
//! velocity reversal). The font is embedded (DejaVu Sans), so no system font is needed.

use std::path::Path;
use std::sync::Once;

use eha_model::FrictionSets;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::{CaseResult, Group, Window};

const W: u32 = 1400;
const H: u32 = 900;
const COLORS: [RGBColor; 6] = [
    RGBColor(0, 0, 0),
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
];

type PlotResult = Result<(), String>;

fn fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

fn err<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

/// Fig. 3: Eq 16 (exact, both directions) and its smooth form for each γ, N against m/s.
pub fn fig3(path: &Path, sets: &FrictionSets, gammas: &[f64]) -> PlotResult {
    fonts();
    let root = BitMapBackend::new(path, (W, H)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let v_max = 0.3;
    let f_max = sets.up.exact(v_max).max(-sets.down.exact(-v_max)) * 1.1;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Fig. 3: friction (Eq 16) and its smooth approximation (Eqs 17-18)",
            ("sans-serif", 30),
        )
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(90)
        .build_cartesian_2d(-v_max..v_max, -f_max..f_max)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("piston velocity v (m/s)")
        .y_desc("friction force F (N)")
        .label_style(("sans-serif", 20))
        .axis_desc_style(("sans-serif", 24))
        .draw()
        .map_err(err)?;
    let n = 4001;
    let grid: Vec<f64> = (0..n)
        .map(|k| -v_max + 2.0 * v_max * k as f64 / (n - 1) as f64)
        .collect();
    for (k, gamma) in gammas.iter().enumerate() {
        let color = COLORS[(k + 1) % COLORS.len()];
        chart
            .draw_series(LineSeries::new(
                grid.iter().map(|&v| (v, sets.smooth(*gamma, v).0)),
                color.stroke_width(2),
            ))
            .map_err(err)?
            .label(format!("smooth, γ = {gamma} s/m"))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 30, y)], color.stroke_width(3)));
    }
    // The exact law is discontinuous at v = 0: draw each direction on its own.
    for side in [1.0, -1.0] {
        chart
            .draw_series(LineSeries::new(
                grid.iter()
                    .filter(|v| **v * side > 0.0)
                    .map(|&v| (v, sets.exact(v))),
                BLACK.stroke_width(3),
            ))
            .map_err(err)?;
    }
    chart
        .draw_series(std::iter::once(PathElement::new(
            [(0.0, 0.0), (0.0, 0.0)],
            BLACK.stroke_width(3),
        )))
        .map_err(err)?
        .label("exact Eq 16 (up and down sets)")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 30, y)], BLACK.stroke_width(3)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .label_font(("sans-serif", 22))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)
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

type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

fn time_chart<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    caption: &str,
    x: (f64, f64),
    y: (f64, f64),
    y_desc: &str,
    label_size: u32,
) -> Result<Chart<'a, 'b>, String> {
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", label_size + 6))
        .margin(12)
        .x_label_area_size(label_size * 2 + 10)
        .y_label_area_size(label_size * 4)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("time t (s)")
        .y_desc(y_desc)
        .label_style(("sans-serif", label_size))
        .axis_desc_style(("sans-serif", label_size + 2))
        .draw()
        .map_err(err)?;
    Ok(chart)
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
    fonts();
    let cases: Vec<&CaseResult> = results.iter().filter(|r| r.in_group(Group::Fig4)).collect();
    let root = BitMapBackend::new(path, (W, H)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (top, bottom) = root.split_vertically(H * 3 / 5);
    let x = (w.start_s, w.end_s());
    let errors: Vec<Vec<(f64, f64)>> = cases
        .iter()
        .map(|r| series(r, w, |k| r.trace.e[k] * 1e6))
        .collect();
    let mut chart = time_chart(
        &top,
        "Fig. 4: the plant's friction changed, nominal nonlinear estimate in the controller",
        x,
        range(&errors),
        "tracking error e (µm)",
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
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 30, y)], color.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(("sans-serif", 18))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    let currents: Vec<Vec<(f64, f64)>> = cases
        .iter()
        .map(|r| series(r, w, |k| r.trace.i_v[k] * 1e3))
        .collect();
    let mut chart = time_chart(
        &bottom,
        "valve current",
        x,
        range(&currents),
        "current i_v (mA)",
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
    fonts();
    let cases: Vec<&CaseResult> = results.iter().filter(|r| r.in_group(Group::Fig5)).collect();
    let root = BitMapBackend::new(path, (W, H)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let x = (w.start_s, w.end_s());
    let errors: Vec<Vec<(f64, f64)>> = cases
        .iter()
        .map(|r| series(r, w, |k| r.trace.e[k] * 1e6))
        .collect();
    let (lo, hi) = range(&errors);
    // Head room for the inset above the curves.
    let mut chart = time_chart(
        &root,
        "Fig. 5: the controller's friction estimate changed, nominal friction in the plant",
        x,
        (lo, hi + 1.2 * (hi - lo)),
        "tracking error e (µm)",
        20,
    )?;
    let label = |r: &CaseResult| {
        format!(
            "estimate {} (peak {:.1} µm)",
            match r.rig.controller.estimate.mode {
                eha_rig::config::EstimateMode::Nonlinear => "nonlinear",
                eha_rig::config::EstimateMode::Viscous => "viscous",
                eha_rig::config::EstimateMode::None => "none",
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
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 30, y)], color.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(("sans-serif", 18))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;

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
    let inset = root
        .clone()
        .shrink((W * 45 / 100, 110), (W * 52 / 100, H * 40 / 100));
    inset.fill(&WHITE).map_err(err)?;
    let mut zc = time_chart(
        &inset,
        "zoom on a velocity reversal",
        (t0, t1),
        range(&zoom),
        "e (µm)",
        16,
    )?;
    for (k, s) in zoom.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        zc.draw_series(LineSeries::new(s.iter().copied(), color.stroke_width(2)))
            .map_err(err)?;
    }
    root.present().map_err(err)
}
