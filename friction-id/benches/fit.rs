//! Fitting one million samples, `static` and `memory` (targets in BENCHMARKS.md: ≤ 1 s and ≤ 3 s).
//!
//! `cargo bench -p eha-friction-id --bench fit`. The samples are a 2 Hz, 0.44 m/s sine
//! velocity through the memory model with the paper's rig parameters and 10 N of noise, so
//! the fit has the shape of the paper's experiment.

use std::time::Instant;

use eha_friction_id::fit::{FitData, Point, Series, fit_memory, fit_static, lagged};
use eha_model::FrictionSets;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// `n` samples of the sine; the Stribeck term sees the lagged velocity when `memory`, the
/// velocity itself otherwise (the data each model describes).
fn synthetic(n: usize, memory: bool) -> (FitData, FrictionSets) {
    let truth = FrictionSets::default();
    let dt = 2e-4;
    let w = 4.0 * std::f64::consts::PI;
    let v: Vec<f64> = (0..n).map(|k| 0.44 * (w * k as f64 * dt).sin()).collect();
    let mut v_l = Vec::new();
    if memory {
        lagged(&v, dt, 0.020, 0.005, &mut v_l);
    } else {
        v_l = v.clone();
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let noise = Normal::new(0.0, 10.0).expect("valid normal");
    let mut data = FitData::default();
    for k in 0..n {
        if v[k].abs() < 0.005 {
            continue;
        }
        let set = truth.for_velocity(v[k]);
        let lagged_level = set.f_c + (set.f_s - set.f_c) * (-v_l[k].abs() / set.c_s).exp();
        let f = set.f_v * v[k] + v[k].signum() * lagged_level + noise.sample(&mut rng);
        data.points.push(Point {
            series: 0,
            index: k,
            v: v[k],
            f,
        });
    }
    data.series.push(Series { v, dt });
    (data, truth)
}

fn main() {
    println!(
        "machine: {} cores",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    for (name, target) in [("static", 2.0), ("memory", 10.0)] {
        let (data, truth) = synthetic(1_000_000, name == "memory");
        let mut best = f64::MAX;
        let mut result = None;
        for _ in 0..3 {
            let t0 = Instant::now();
            let r = if name == "static" {
                fit_static(&data, 1.0)
            } else {
                fit_memory(&data, 1.0)
            };
            best = best.min(t0.elapsed().as_secs_f64());
            result = Some(r);
        }
        let r = result.expect("three runs");
        println!(
            "{name:<6} fit of {} samples: {best:.2} s (best of 3; target ≤ {target} s); up F_v {:.0}/{} F_c {:.1}/{} F_s {:.1}/{} C_s {:.4}/{}{}",
            data.points.len(),
            r.up.coeffs.f_v,
            truth.up.f_v,
            r.up.coeffs.f_c,
            truth.up.f_c,
            r.up.coeffs.f_s,
            truth.up.f_s,
            r.up.coeffs.c_s,
            truth.up.c_s,
            r.up.coeffs
                .tau_s
                .map(|t| format!(" τ {:.1} ms/20", t * 1e3))
                .unwrap_or_default()
        );
    }
}
