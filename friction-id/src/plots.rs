//! `fig2.png`: the measured friction against velocity with the fitted curves (the paper's
//! Fig. 2); `fig3.png`: the fitted model and its smooth approximation for the rig's γ (Fig. 3).

use std::path::Path;
use std::sync::Once;

use eha_model::{FrictionSets, StribeckSet};
use plotters::prelude::*;

use crate::{FitError, Outcome};

const SIZE: (u32, u32) = (1400, 900);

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

fn curve(
    set: &StribeckSet,
    v_max: f64,
    up: bool,
    f: impl Fn(&StribeckSet, f64) -> f64,
) -> Vec<(f64, f64)> {
    (1..=2000)
        .map(|k| {
            let v = v_max * k as f64 / 2000.0 * if up { 1.0 } else { -1.0 };
            (v, f(set, v))
        })
        .collect()
}

pub fn fig2(path: &Path, o: &Outcome) -> Result<(), FitError> {
    fonts();
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (v_max, f_lo, f_hi) = bounds(o);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Fig. 2: measured friction and the {} fit", o.model.name()),
            ("sans-serif", 30),
        )
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(90)
        .build_cartesian_2d(-v_max..v_max, f_lo..f_hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("piston velocity v (m/s)")
        .y_desc("friction force F_f = A p_L − m ẍ − m g (N)")
        .label_style(("sans-serif", 20))
        .axis_desc_style(("sans-serif", 24))
        .draw()
        .map_err(err)?;
    // At most 40 000 dots, evenly through time.
    let step = (o.data.points.len() / 40_000).max(1);
    chart
        .draw_series(
            o.data
                .points
                .iter()
                .step_by(step)
                .map(|p| Circle::new((p.v, p.f), 1, RGBColor(120, 120, 120).mix(0.4).filled())),
        )
        .map_err(err)?
        .label("data")
        .legend(|(x, y)| Circle::new((x + 15, y), 4, RGBColor(120, 120, 120).filled()));
    let s = sets(o);
    for (up, set, color, name) in [
        (true, &s.up, RGBColor(214, 39, 40), "fit, up (v > 0)"),
        (false, &s.down, RGBColor(31, 119, 180), "fit, down (v < 0)"),
    ] {
        chart
            .draw_series(LineSeries::new(
                curve(set, v_max, up, |s, v| s.exact(v)),
                color.stroke_width(3),
            ))
            .map_err(err)?
            .label(format!("{name}, steady sliding"))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 30, y)], color.stroke_width(3)));
    }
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

pub fn fig3(path: &Path, o: &Outcome, gamma: f64) -> Result<(), FitError> {
    fonts();
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let s = sets(o);
    let v_max = bounds(o).0;
    let f_max = s.up.exact(v_max).max(-s.down.exact(-v_max)) * 1.1;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Fig. 3: the fitted Eq 16 and its smooth approximation, γ = {gamma} s/m"),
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
    for up in [true, false] {
        let set = if up { &s.up } else { &s.down };
        let exact = chart
            .draw_series(LineSeries::new(
                curve(set, v_max, up, |s, v| s.exact(v)),
                BLACK.stroke_width(3),
            ))
            .map_err(err)?;
        if up {
            exact
                .label("fitted Eq 16")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 30, y)], BLACK.stroke_width(3)));
        }
    }
    let grid: Vec<f64> = (0..=4000)
        .map(|k| -v_max + 2.0 * v_max * k as f64 / 4000.0)
        .collect();
    let red = RGBColor(214, 39, 40);
    chart
        .draw_series(LineSeries::new(
            grid.iter().map(|&v| (v, s.smooth(gamma, v).0)),
            red.stroke_width(2),
        ))
        .map_err(err)?
        .label(format!("smooth (Eqs 17-18), γ = {gamma} s/m"))
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 30, y)], red.stroke_width(3)));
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
