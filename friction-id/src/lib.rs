//! `eha-friction-id`: identify piston friction from logged experiments (paper §IV,
//! docs/physics.md §5) and write the friction file the controller reads.
//!
//! 1. [`data`]: read the logs (Parquet from the recorder, or CSV);
//! 2. [`sg`]: velocity by a Savitzky–Golay derivative of the LVDT;
//! 3. friction from Eq 7 with the accelerometer: F_f = A p_L − m ẍ − m g − F_L;
//! 4. leave out the ramp-in and the slow samples;
//! 5. [`fit`]: bounded Levenberg–Marquardt, `static` (Eq 16) or `memory` (lagged Stribeck term);
//! 6. report the coefficients with standard errors, R², RMSE, NRMSE, the hysteresis loop area;
//! 7. [`plots`]: Fig. 2 (data and fit) and Fig. 3 (the fit and its smooth approximation).

pub mod data;
pub mod fit;
pub mod plots;
pub mod sg;

use std::path::PathBuf;

use eha_config::RigFile;
use eha_config::{FitQuality, FitSection, FrictionFile, FrictionFileSet};

pub use data::Mapping;
pub use fit::{FitData, FitResult};

/// A problem with the input: exit code 2 with this one line.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    #[error("{0}")]
    Input(String),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Model {
    Static,
    Memory,
}

impl Model {
    pub fn name(self) -> &'static str {
        match self {
            Model::Static => "static",
            Model::Memory => "memory",
        }
    }
}

pub struct Options {
    pub logs: Vec<PathBuf>,
    /// The rig whose actuator (area, mass, gravity, load) turns pressures into forces.
    pub rig: RigFile,
    pub model: Model,
    pub maps: Vec<Mapping>,
    /// Leave out the first `skip_s` of each log (the ramp-in), s.
    pub skip_s: f64,
    /// Leave out samples slower than this, m/s.
    pub v_min: f64,
    /// Leave out the first `settle_m` of travel after each start or reversal, m: there the
    /// seals are still in pre-sliding (friction builds up over a displacement of about
    /// F_s/σ₀, tens of µm) and no sliding model applies.
    pub settle_m: f64,
    pub sg_window: usize,
    pub sg_order: usize,
    /// Stribeck exponent δ (fixed).
    pub delta: f64,
}

/// Below this many samples in a direction the fit is refused.
pub const MIN_SAMPLES: usize = 200;

/// Default speed threshold, m/s: below it pre-sliding and sticking dominate (docs/physics.md §5.4).
pub const V_MIN: f64 = 1.5e-3;

/// Default travel left out after each start or reversal, m (a few pre-sliding displacements
/// of a hydraulic seal).
pub const SETTLE_M: f64 = 2e-4;

pub struct Outcome {
    pub result: FitResult,
    pub data: FitData,
    pub model: Model,
    /// Hysteresis loop area of the data per direction, N·m/s (see [`loop_area`]).
    pub loop_area_up: f64,
    pub loop_area_down: f64,
    pub nan_rows: usize,
    pub logs: Vec<String>,
}

/// The friction force of every usable sample of every log.
pub fn prepare(opts: &Options) -> Result<(FitData, usize), FitError> {
    let weights = sg::derivative_weights(opts.sg_window, opts.sg_order).map_err(FitError::Input)?;
    let act = &opts.rig.actuator;
    let load = &opts.rig.plant.load;
    let mut data = FitData::default();
    let mut nan_rows = 0;
    for path in &opts.logs {
        let e = data::load(path, &opts.maps)?;
        nan_rows += e.nan_rows;
        let v = sg::derivative(&e.x, &e.valid, e.dt, &weights);
        let series = data.series.len();
        // Most samples are kept: one allocation instead of a doubling's copies and faults.
        data.points.reserve(v.len());
        // Travel since the piston last started or reversed.
        let mut travel = 0.0;
        let mut last_sign = 0.0;
        for (k, &vk) in v.iter().enumerate() {
            let moving = vk.is_finite() && vk.abs() >= opts.v_min;
            if !moving || vk.signum() != last_sign {
                travel = 0.0;
                last_sign = if moving { vk.signum() } else { 0.0 };
            } else {
                travel += vk.abs() * e.dt;
            }
            if !(moving && e.valid[k] && e.t[k] >= opts.skip_s && travel >= opts.settle_m) {
                continue;
            }
            // Eq 7: m ẍ = A_b p_b − A_t p_t − F_L − F_f − m g.
            let f = act.piston_force(e.p_b[k], e.p_t[k])
                - act.m_p * e.a[k]
                - act.m_p * act.g
                - load.force_at(e.t[k], e.x[k], vk);
            data.points.push(fit::Point {
                series,
                index: k,
                v: vk,
                f,
            });
        }
        data.series.push(fit::Series { v, dt: e.dt });
    }
    for (up, name) in [(true, "up"), (false, "down")] {
        let n = data.points.iter().filter(|p| p.up() == up).count();
        if n < MIN_SAMPLES {
            return Err(FitError::Input(format!(
                "only {n} usable samples moving {name} (faster than {} m/s, {} m past each start, \
                 after the first {} s); a fit needs at least {MIN_SAMPLES}",
                opts.v_min, opts.settle_m, opts.skip_s
            )));
        }
    }
    Ok((data, nan_rows))
}

/// The mean area of the data's friction-velocity loop per run of one direction, N·m/s:
/// ∮|F| d|v| over the speeds both the accelerating and the decelerating branch of the run
/// cover. Positive when friction is higher while accelerating, the direction of the paper's
/// Fig. 2.
pub fn loop_area(data: &FitData, up: bool) -> f64 {
    mean(loops(data, up).into_iter())
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { 0.0 } else { sum / n as f64 }
}

/// A static fit is said to miss hysteresis when the branch explains more than this share of
/// its residual ([`hysteresis_share`]). On the emulated LuGre actuator of
/// `launch/friction-sine.toml`: 0.000 without frictional memory, 0.014 downward (τ = 5 ms),
/// 0.106 upward (τ = 20 ms, the strong loop of the paper's Fig. 2); on the steps experiment
/// 0.001.
pub const HYSTERESIS_SHARE: f64 = 0.05;

/// The share of a static fit's residual sum of squares that the branch explains: the samples
/// of one direction split by whether their speed is rising or falling, the between-branch
/// sum of squares over the total. A single-valued map leaves the branches' mean residuals
/// apart by the hysteresis it cannot represent; noise puts them together.
pub fn hysteresis_share(data: &FitData, side: &fit::Side, delta: f64, up: bool) -> f64 {
    let c = &side.coeffs;
    let model = |v: f64| {
        let d = v.signum();
        c.f_v * v + d * (c.f_c + (c.f_s - c.f_c) * (-(v.abs() / c.c_s).powf(delta)).exp())
    };
    let (mut sums, mut counts, mut total) = ([0.0f64; 2], [0usize; 2], 0.0);
    for p in data.points.iter().filter(|p| p.up() == up) {
        let v = &data.series[p.series].v;
        let (Some(&before), Some(&after)) = (v.get(p.index.wrapping_sub(1)), v.get(p.index + 1))
        else {
            continue;
        };
        let rising = (after.abs() > before.abs()) as usize;
        let r = model(p.v) - p.f;
        sums[rising] += r;
        counts[rising] += 1;
        total += r * r;
    }
    let between: f64 = (0..2)
        .filter(|&b| counts[b] > 0)
        .map(|b| sums[b] * sums[b] / counts[b] as f64)
        .sum();
    if total > 0.0 { between / total } else { 0.0 }
}

/// The area ∮|F| d|v| of each run of one direction's loop, N·m/s.
fn loops(data: &FitData, up: bool) -> Vec<f64> {
    let mut areas = Vec::new();
    let mut run: Vec<(f64, f64)> = Vec::new();
    let mut close = |run: &mut Vec<(f64, f64)>| {
        if run.len() > 2 {
            let peak = run
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.0.total_cmp(&b.1.0))
                .map_or(0, |(i, _)| i);
            let low = |part: &[(f64, f64)]| part.iter().map(|p| p.0).fold(f64::MAX, f64::min);
            if peak > 0 && peak + 1 < run.len() {
                let v_lo = low(&run[..=peak]).max(low(&run[peak..]));
                let area: f64 = run
                    .windows(2)
                    .filter(|w| w[0].0 >= v_lo && w[1].0 >= v_lo)
                    .map(|w| 0.5 * (w[0].1 + w[1].1) * (w[1].0 - w[0].0))
                    .sum();
                areas.push(area);
            }
        }
        run.clear();
    };
    let mut prev: Option<&fit::Point> = None;
    for p in &data.points {
        let continues = prev
            .is_some_and(|q| q.series == p.series && q.index + 1 == p.index && q.up() == p.up());
        if !continues {
            close(&mut run);
        }
        if p.up() == up {
            run.push((p.v.abs(), p.f.abs()));
        }
        prev = Some(p);
    }
    close(&mut run);
    areas
}

/// The fit's settings, checked before any log is read: δ in [1, 4], a speed floor > 0, a
/// settling distance and a skipped start >= 0.
pub fn check_settings(
    delta: f64,
    v_min: f64,
    settle_m: f64,
    skip_s: Option<f64>,
) -> Result<(), FitError> {
    if !(1.0..=4.0).contains(&delta) {
        return Err(FitError::Input(format!(
            "--delta {delta}: must be in [1, 4]"
        )));
    }
    for (flag, v, lo) in [
        ("--v-min", v_min, f64::MIN_POSITIVE),
        ("--settle", settle_m, 0.0),
        ("--skip", skip_s.unwrap_or(0.0), 0.0),
    ] {
        if !(v.is_finite() && v >= lo) {
            let bound = if lo > 0.0 { "> 0" } else { ">= 0" };
            return Err(FitError::Input(format!(
                "{flag} {v}: must be finite and {bound}"
            )));
        }
    }
    Ok(())
}

pub fn run(opts: &Options) -> Result<Outcome, FitError> {
    check_settings(opts.delta, opts.v_min, opts.settle_m, Some(opts.skip_s))?;
    let (data, nan_rows) = prepare(opts)?;
    let result = match opts.model {
        Model::Static => fit::fit_static(&data, opts.delta),
        Model::Memory => fit::fit_memory(&data, opts.delta),
    };
    Ok(Outcome {
        loop_area_up: loop_area(&data, true),
        loop_area_down: loop_area(&data, false),
        result,
        data,
        model: opts.model,
        nan_rows,
        logs: opts.logs.iter().map(|p| p.display().to_string()).collect(),
    })
}

impl Outcome {
    /// The friction file: `[up]`, `[down]` for the controller, `[fit]` for the record.
    pub fn friction_file(&self) -> FrictionFile {
        let set = |s: &fit::Side| FrictionFileSet {
            f_v: s.coeffs.f_v,
            f_c: s.coeffs.f_c,
            f_s: s.coeffs.f_s,
            c_s: s.coeffs.c_s,
            delta: self.result.delta,
            tau_s: s.coeffs.tau_s,
        };
        let quality = |s: &fit::Side, area: f64| FitQuality {
            samples: s.samples as u64,
            r2: s.r2,
            rmse_n: s.rmse_n,
            nrmse: s.nrmse,
            loop_area_w: area,
            f_v_se: s.se.f_v,
            f_c_se: s.se.f_c,
            f_s_se: s.se.f_s,
            c_s_se: s.se.c_s,
            tau_s_se: s.se.tau_s,
        };
        FrictionFile {
            up: set(&self.result.up),
            down: set(&self.result.down),
            fit: Some(FitSection {
                model: self.model.name().into(),
                logs: self.logs.clone(),
                up: quality(&self.result.up, self.loop_area_up),
                down: quality(&self.result.down, self.loop_area_down),
            }),
        }
    }

    /// What one direction's fit cannot say: the coefficients it does not identify, and
    /// frictional memory that a static map cannot represent.
    fn caveats(&self, name: &str, side: &fit::Side) -> String {
        let mut s = String::new();
        let unknown = side.unidentified();
        // τ is reported on its own line above.
        let unknown: Vec<&str> = unknown.into_iter().filter(|n| *n != "τ").collect();
        if !unknown.is_empty() {
            s += &format!(
                "  {name}: {} not identified by these data (at a bound, or the fit's covariance cannot be inverted): {}\n",
                unknown.join(", "),
                match self.model {
                    Model::Static =>
                        "for data with frictional memory fit --model memory; for the static map record the steps experiment (launch/friction-steps.toml)",
                    Model::Memory =>
                        "record an experiment whose speeds cover the Stribeck region in both directions (launch/friction-sine.toml), or fit the static map to the steps experiment",
                }
            );
        }
        let share = hysteresis_share(&self.data, side, self.result.delta, name == "up");
        if self.model == Model::Static && share > HYSTERESIS_SHARE {
            s += &format!(
                "  {name}: hysteresis: whether the speed rises or falls explains {:.1} % of the residual (over {:.0} %): these data have frictional memory the static map cannot represent; fit --model memory\n",
                share * 100.0,
                HYSTERESIS_SHARE * 100.0
            );
        }
        s
    }

    /// A human report of the fit.
    pub fn report(&self) -> String {
        let mut s = format!(
            "{} fit of {} samples from {} log(s){}\n",
            self.model.name(),
            self.result.up.samples + self.result.down.samples,
            self.logs.len(),
            if self.nan_rows > 0 {
                format!(" ({} rows with NaN skipped)", self.nan_rows)
            } else {
                String::new()
            }
        );
        for (name, side, area) in [
            ("up", &self.result.up, self.loop_area_up),
            ("down", &self.result.down, self.loop_area_down),
        ] {
            let c = &side.coeffs;
            let e = &side.se;
            let pm = |v: f64, se: f64, digits: usize| {
                if se.is_finite() {
                    format!("{v:.digits$} ± {se:.digits$}")
                } else {
                    format!("{v:.digits$} (no standard error)")
                }
            };
            s += &format!(
                "  {name:<4} F_v = {} N·s/m, F_c = {} N, F_s = {} N, C_s = {} m/s{}\n",
                pm(c.f_v, e.f_v, 1),
                pm(c.f_c, e.f_c, 1),
                pm(c.f_s, e.f_s, 1),
                pm(c.c_s, e.c_s, 4),
                match (c.tau_s, e.tau_s) {
                    (Some(_), Some(se)) if se.is_nan() => {
                        ", τ not resolved (below the sample time: no frictional memory in these data)".into()
                    }
                    (Some(t), Some(se)) => format!(", τ = {:.2} ± {:.2} ms", t * 1e3, se * 1e3),
                    _ => String::new(),
                }
            );
            s += &format!(
                "       {} samples, R² = {:.4}, RMSE = {:.2} N, NRMSE = {:.2} %, loop area {:.2} N·m/s\n",
                side.samples,
                side.r2,
                side.rmse_n,
                side.nrmse * 100.0,
                area
            );
            s += &self.caveats(name, side);
        }
        s
    }
}
