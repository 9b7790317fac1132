//! `eha-figures`: the one look of every PNG that eha-rig draws (the study's Figs. 3-5, the
//! friction fit's Figs. 2-3), and Fig. 3 itself, which both draw. The font is embedded
//! (DejaVu Sans), so no system font is needed.

use std::path::Path;
use std::sync::Once;

use eha_model::FrictionSets;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

pub use plotters;

/// Width and height of a full figure, px.
pub const SIZE: (u32, u32) = (1400, 900);

/// Series colours in order; the first is black (the reference curve).
pub const COLORS: [RGBColor; 6] = [
    RGBColor(0, 0, 0),
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
];

pub type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A drawing error as text (plotters' errors are generic over the backend).
pub fn err<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

/// A white figure of [`SIZE`] at `path`, with the embedded font registered.
pub fn canvas(path: &Path) -> Result<DrawingArea<BitMapBackend<'_>, Shift>, String> {
    static FONT: Once = Once::new();
    FONT.call_once(|| {
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    Ok(root)
}

/// Axis labels of a chart.
pub struct Axes<'s> {
    pub x: (f64, f64),
    pub y: (f64, f64),
    pub x_desc: &'s str,
    pub y_desc: &'s str,
}

/// A captioned chart with a mesh and axis labels; `size` is the tick-label font size (20 for a
/// full figure, 16 for an inset).
pub fn chart<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    caption: &str,
    axes: &Axes,
    size: u32,
) -> Result<Chart<'a, 'b>, String> {
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", size + 10))
        .margin(size)
        .x_label_area_size(size * 3)
        .y_label_area_size(size * 9 / 2)
        .build_cartesian_2d(axes.x.0..axes.x.1, axes.y.0..axes.y.1)
        .map_err(err)?;
    let (x_span, y_span) = (axes.x.1 - axes.x.0, axes.y.1 - axes.y.0);
    let x_label = |v: &f64| tick_label(*v, x_span);
    let y_label = |v: &f64| tick_label(*v, y_span);
    chart
        .configure_mesh()
        .x_desc(axes.x_desc)
        .y_desc(axes.y_desc)
        .x_label_formatter(&x_label)
        .y_label_formatter(&y_label)
        .label_style(("sans-serif", size))
        .axis_desc_style(("sans-serif", size + 4))
        .draw()
        .map_err(err)?;
    Ok(chart)
}

/// plotters' own tick label, except that the tick at zero reads `0.0`: the ticks are summed
/// steps, and the one at zero comes out as -3e-17, which it prints as `-0.0`.
fn tick_label(v: f64, span: f64) -> String {
    let v = if v.abs() < 1e-9 * span.abs() { 0.0 } else { v };
    <RangedCoordf64 as plotters::coord::ranged1d::ValueFormatter<f64>>::format(&v)
}

/// The legend's line sample for a series of `color`: short of the 30 px that plotters gives it,
/// so that it does not run into the label.
pub fn key(color: RGBColor) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new([(x, y), (x + 22, y)], color.stroke_width(3))
}

/// Draws the labels of the series that have one, boxed, at `position`.
pub fn legend<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    position: SeriesLabelPosition,
    size: u32,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .position(position)
        .label_font(("sans-serif", size))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()
        .map_err(err)
}

/// Fig. 3: friction by Eq 16 (each direction's set on its own side: the law is discontinuous
/// at v = 0) and its smooth approximation (Eqs 17-18) for each γ, over ±`v_max` m/s.
pub fn fig3(
    path: &Path,
    caption: &str,
    sets: &FrictionSets,
    gammas: &[f64],
    v_max: f64,
) -> Result<(), String> {
    let root = canvas(path)?;
    let f_max = sets.up.exact(v_max).max(-sets.down.exact(-v_max)) * 1.1;
    let axes = Axes {
        x: (-v_max, v_max),
        y: (-f_max, f_max),
        x_desc: "piston velocity v (m/s)",
        y_desc: "friction force F (N)",
    };
    let mut chart = chart(&root, caption, &axes, 20)?;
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
            .label(format!("smooth (Eqs 17-18), γ = {gamma} s/m"))
            .legend(key(color));
    }
    for side in [1.0, -1.0] {
        let exact = chart
            .draw_series(LineSeries::new(
                grid.iter()
                    .filter(|v| **v * side > 0.0)
                    .map(|&v| (v, sets.exact(v))),
                BLACK.stroke_width(3),
            ))
            .map_err(err)?;
        if side > 0.0 {
            exact.label("Eq 16 (up and down sets)").legend(key(BLACK));
        }
    }
    legend(&mut chart, SeriesLabelPosition::LowerRight, 22)?;
    root.present().map_err(err)
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_tick_at_zero_reads_zero() {
        let ticks: Vec<String> = (0..7)
            .map(|k| super::tick_label(-0.3 + k as f64 * 0.1, 0.6))
            .collect();
        assert_eq!(ticks, ["-0.3", "-0.2", "-0.1", "0.0", "0.1", "0.2", "0.3"]);
        assert_eq!(super::tick_label(0.865, 0.05), "0.865");
    }
}
