//! Benchmarks: one plant tick at default fidelity, one controller step, and the
//! real-time factor of the in-process closed loop for the paper's default case.
//!
//! `cargo bench -p eha-plant --bench core`

use std::hint::black_box;

use eha_config::RigFile;
use eha_controller::Law;
use eha_controller::initial_state;
use eha_model::Plant;
use eha_msg::{SensorSample, TelemetrySample};

fn main() {
    divan::main();
    realtime_factor();
}

#[divan::bench]
fn plant_tick(bencher: divan::Bencher) {
    let rig = RigFile::default();
    let mut plant =
        Plant::new(&rig.actuator, &rig.plant, rig.rig.ts, &initial_state(&rig)).unwrap();
    let mut k = 0u64;
    bencher.bench_local(|| {
        k += 1;
        // A current that keeps the piston near the centre.
        let i = 0.014 * ((k % 2500) as f64 * 2.5e-3).cos();
        plant.step(black_box(i));
        black_box(plant.truth())
    });
}

#[divan::bench]
fn controller_step(bencher: divan::Bencher) {
    let rig = RigFile::default();
    let mut ctrl = Law::new(&rig).unwrap();
    let a = &rig.actuator;
    let mut tel = TelemetrySample::default();
    let mut seq = 0u64;
    bencher.bench_local(|| {
        seq += 1;
        let t = seq as f64 * rig.rig.ts;
        let s = SensorSample {
            seq,
            x: 0.02 * (4.0 * std::f64::consts::PI * t).sin(),
            a: -3.0 * (4.0 * std::f64::consts::PI * t).sin(),
            p_b: (a.p_s + a.p_r) / 2.0 + 2e5,
            p_t: (a.p_s + a.p_r) / 2.0 - 2e5,
            p_s: a.p_s,
            p_r: a.p_r,
            ..Default::default()
        };
        black_box(ctrl.step(black_box(&s), &mut tel))
    });
}

/// Simulated seconds per wall second of the default rig in process (best of 5 runs of 10 s).
fn realtime_factor() {
    let rig = RigFile::default();
    let factor = eha_plant::realtime_factor(&rig, 10.0, 5).unwrap();
    println!(
        "in-process closed loop, default rig (20 mm / 2 Hz, smooth friction, Ts 200 us, {} RK4 substeps): {:.0}x real time ({:.3} s wall for 10 s simulated)",
        rig.plant.substeps,
        factor,
        10.0 / factor
    );
}
