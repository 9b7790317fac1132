//! `fig2.png`: the measured friction against velocity with the fitted curves (the paper's
//! Fig. 2); `fig3.png`: the fitted model and its smooth approximation for the rig's γ (Fig. 3),
//! both in the house style of `eha-figures`.

use std::path::Path;

use eha_figures::plotters::prelude::*;
use eha_figures::{Axes, COLORS, canvas, key, legend};
use eha_model::{FrictionSets, StribeckSet};

use crate::{FitError, Outcome};

fn err<E: std::fmt::Debug>(e: E) -> FitError {
    FitError::Input(format!("plot: {e:?}"))
}

fn sets(o: &Outcome) -> FrictionSets {
    let f = o.friction_file();
    FrictionSets {
        up: f.up.set(),
        down: f.down.set(),
    }
}

fn bounds(o: &Outcome) -> (f64, f64, f64) {
    let v = o.data.points.iter().map(|p| p.v.abs()).fold(0.0, f64::max) * 1.05;
    let (lo, hi) = o
        .data
        .points
        .iter()
        .fold((f64::MAX, f64::MIN), |(l, h), p| (l.min(p.f), h.max(p.f)));
    let pad = 0.08 * (hi - lo);
    (v, lo - pad, hi + pad)
}

/// One direction's steady-sliding friction (Eq 16) over (0, v_max] or [−v_max, 0).
fn curve(set: &StribeckSet, v_max: f64, up: bool) -> Vec<(f64, f64)> {
    (1..=2000)
        .map(|k| {
            let v = v_max * k as f64 / 2000.0 * if up { 1.0 } else { -1.0 };
            (v, set.exact(v))
        })
        .collect()
}

pub fn fig2(path: &Path, o: &Outcome) -> Result<(), FitError> {
    let root = canvas(path).map_err(err)?;
    let (v_max, f_lo, f_hi) = bounds(o);
    let axes = Axes {
        x: (-v_max, v_max),
        y: (f_lo, f_hi),
        x_desc: "piston velocity v (m/s)",
        y_desc: "friction force F_f = A p_L − m ẍ − m g (N)",
    };
    let caption = format!("Fig. 2: measured friction and the {} fit", o.model.name());
    let mut chart = eha_figures::chart(&root, &caption, &axes, 20).map_err(err)?;
    // At most 40 000 dots, evenly through time.
    let step = (o.data.points.len() / 40_000).max(1);
    let grey = RGBColor(120, 120, 120);
    chart
        .draw_series(
            o.data
                .points
                .iter()
                .step_by(step)
                .map(|p| Circle::new((p.v, p.f), 1, grey.mix(0.4).filled())),
        )
        .map_err(err)?
        .label("data")
        .legend(move |(x, y)| Circle::new((x + 15, y), 4, grey.filled()));
    let s = sets(o);
    for (up, set, color, name) in [
        (true, &s.up, COLORS[1], "fit, up (v > 0)"),
        (false, &s.down, COLORS[2], "fit, down (v < 0)"),
    ] {
        chart
            .draw_series(LineSeries::new(
                curve(set, v_max, up),
                color.stroke_width(3),
            ))
            .map_err(err)?
            .label(format!("{name}, steady sliding"))
            .legend(key(color));
    }
    legend(&mut chart, SeriesLabelPosition::LowerRight, 22).map_err(err)?;
    root.present().map_err(err)
}

pub fn fig3(path: &Path, o: &Outcome, gamma: f64) -> Result<(), FitError> {
    eha_figures::fig3(
        path,
        &format!("Fig. 3: the fitted Eq 16 and its smooth approximation, γ = {gamma} s/m"),
        &sets(o),
        &[gamma],
        bounds(o).0,
    )
    .map_err(err)
}
