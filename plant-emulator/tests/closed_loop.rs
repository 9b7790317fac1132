//! docs/physics.md, "Checks": checks 4, 8, 9, 11, 12 and 13, and the integration-step convergence test, on
//! the in-process closed loop.

use eha_config::RigFile;
use eha_config::{EstimateMode, ReferenceConfig, SignMode};
use eha_controller::{Law, initial_state};
use eha_model::{FrictionLaw, HydraulicModel};
use eha_msg::{SensorSample, TelemetrySample};
use eha_runtime::in_process::TickRecord;

fn paper() -> RigFile {
    RigFile::default()
}

/// Records from `from_s` on (after the start-up transient).
fn steady(records: &[TickRecord], rig: &RigFile, from_s: f64) -> Vec<TickRecord> {
    let first = rig.rig.ticks(from_s);
    records
        .iter()
        .filter(|r| r.sensor.seq >= first)
        .copied()
        .collect()
}

fn peak_error(records: &[TickRecord]) -> f64 {
    records
        .iter()
        .map(|r| r.telemetry.e.abs())
        .fold(0.0, f64::max)
}

fn peak_current(records: &[TickRecord]) -> f64 {
    records
        .iter()
        .map(|r| r.command.i_v.abs())
        .fold(0.0, f64::max)
}

fn run(rig: &RigFile, seconds: f64) -> Vec<TickRecord> {
    eha_plant::run(rig, rig.rig.ticks(seconds)).expect("valid rig")
}

/// Determinism: the multi-process rig is checked against this loop number for number.
#[test]
fn the_loop_is_deterministic() {
    let mut rig = paper();
    rig.plant.sensors.x.noise = 1e-6;
    rig.plant.sensors.a.noise = 0.01;
    let a = run(&rig, 0.2);
    let b = run(&rig, 0.2);
    assert_eq!(a, b);
}

/// §7.8: with the three-state plant identical to the controller's model, the true
/// acceleration and a fine tick, the error follows e⃛ + k₃ë + k₂ė + k₁e = 0:
/// e(t) = e₀(1 + pt + p²t²/2)e^{−pt}.
#[test]
fn exact_linearization_error_dynamics() {
    let mut rig = paper();
    rig.rig.ts = 2e-5;
    rig.plant.model = HydraulicModel::ThreeState;
    rig.plant.substeps = 2;
    rig.plant.friction.model = FrictionLaw::None;
    rig.controller.estimate.mode = EstimateMode::None;
    rig.reference = ReferenceConfig::Constant { position: 0.0 };
    let e0 = 10e-6;
    let init = eha_model::Plant::equilibrium(&rig.actuator, &rig.plant, e0, 0.0, 0.0);
    let mut plant = eha_model::Plant::new(&rig.actuator, &rig.plant, rig.rig.ts, &init).unwrap();
    let mut ctrl = Law::new(&rig).unwrap();
    let p = 300.0;
    let mut worst: f64 = 0.0;
    for seq in 0..(0.04 / rig.rig.ts) as u64 {
        let truth = plant.truth();
        let m = plant.measure(&truth);
        let s = eha_plant::sensor_sample(seq, 0, &m);
        let mut tel = TelemetrySample::default();
        let cmd = ctrl.step(&s, &mut tel);
        let t = seq as f64 * rig.rig.ts;
        let pt = p * t;
        let want = e0 * (1.0 + pt + pt * pt / 2.0) * (-pt).exp();
        worst = worst.max((tel.e - want).abs());
        plant.step(cmd.i_v);
    }
    assert!(
        worst < 0.01 * e0,
        "max deviation {worst:e} m of e0 = {e0:e} m"
    );
}

/// §7.11: peak current ≈ 0.29 i_r for the paper's sine, within 2 % across the friction
/// cases, and never saturated.
#[test]
fn current_is_the_feasibility_estimate_across_friction_cases() {
    let mut peaks = Vec::new();
    for scale in [1.0, 2.0, 0.5, 0.0] {
        let mut rig = paper();
        rig.plant.friction.scale = scale;
        let records = run(&rig, 1.0);
        assert!(
            records.iter().all(|r| r.telemetry.saturated == 0),
            "scale {scale}"
        );
        peaks.push(peak_current(&steady(&records, &rig, 0.5)));
    }
    let nominal = peaks[0];
    assert!((nominal / 0.05 - 0.29).abs() < 0.01, "{nominal} A");
    for p in &peaks {
        assert!((p - nominal).abs() / nominal < 0.02, "{peaks:?}");
    }
}

/// §7.12: the two sign modes agree to within 1 µm; in exact mode sgn(i_v) = sgn(N) at every
/// sample (N = g_F·i_v with g_F > 0).
#[test]
fn sign_modes_agree() {
    let previous = run(&paper(), 1.0);
    let mut rig = paper();
    rig.controller.sign_mode = SignMode::Exact;
    let exact = run(&rig, 1.0);
    for (a, b) in previous.iter().zip(&exact) {
        assert!((a.telemetry.e - b.telemetry.e).abs() < 1e-6);
        let t = &b.telemetry;
        assert!(t.g_big_f > 0.0);
        if b.command.i_v != 0.0 {
            assert_eq!(b.command.i_v.signum(), t.sign_used, "seq {}", t.seq);
        }
    }
}

/// §7.12: a load pressure beyond p_s − p_R gives a finite, saturated current, never a NaN.
#[test]
fn clamped_square_root_is_finite() {
    let rig = paper();
    let a = &rig.actuator;
    let mut ctrl = Law::new(&rig).unwrap();
    let p_l = 1.1 * (a.p_s - a.p_r);
    for x in [-0.01, 0.0, 0.01] {
        let s = SensorSample {
            seq: 1,
            x,
            a: 0.0,
            p_b: (a.p_s + a.p_r + p_l) / 2.0,
            p_t: (a.p_s + a.p_r - p_l) / 2.0,
            p_s: a.p_s,
            p_r: a.p_r,
            ..Default::default()
        };
        let mut tel = TelemetrySample::default();
        let cmd = ctrl.step(&s, &mut tel);
        assert!(cmd.i_v.is_finite() && tel.g_big_f.is_finite() && tel.g_big_f > 0.0);
        assert!(cmd.i_v.abs() <= rig.i_max());
    }
    // Garbage pressures (a dead transducer) still give a finite command.
    let s = SensorSample {
        seq: 2,
        p_s: f64::NAN,
        ..Default::default()
    };
    let cmd = ctrl.step(&s, &mut TelemetrySample::default());
    assert!(cmd.i_v.is_finite());
}

/// §7.13: holding x_d = 0, p_L settles at m g/A and the current at the leakage current.
#[test]
fn hold_position() {
    let mut rig = paper();
    rig.reference = ReferenceConfig::Constant { position: 0.0 };
    let init = eha_model::Plant::equilibrium(&rig.actuator, &rig.plant, 0.001, 0.0, 0.0);
    let mut plant = eha_model::Plant::new(&rig.actuator, &rig.plant, rig.rig.ts, &init).unwrap();
    let mut ctrl = Law::new(&rig).unwrap();
    let mut last = 0.0;
    for seq in 0..rig.rig.ticks(1.0) {
        let truth = plant.truth();
        let s = eha_plant::sensor_sample(seq, 0, &plant.measure(&truth));
        let cmd = ctrl.step(&s, &mut TelemetrySample::default());
        plant.step(cmd.i_v);
        last = cmd.i_v;
    }
    let a = &rig.actuator;
    let p_l = plant.load_pressure();
    assert!((p_l - 87.4e3).abs() < 0.1e3, "p_L = {p_l}");
    let want = a.c_l * p_l / (a.valve.c_v() * ((a.p_s - a.p_r - p_l) / 2.0).sqrt());
    assert!((want - 2.0e-6).abs() < 0.05e-6, "{want}");
    assert!(
        (last - want).abs() < 0.01 * want,
        "i = {last}, expected {want}"
    );
    assert!(plant.state().x.abs() < 1e-9);
}

/// §7.4: both plant variants track alike, and the four-state sum pressure stays near
/// p_s + p_R.
#[test]
fn plant_variants_agree() {
    let four = run(&paper(), 1.0);
    let mut rig = paper();
    rig.plant.model = HydraulicModel::ThreeState;
    let three = run(&rig, 1.0);
    let (e4, e3) = (
        peak_error(&steady(&four, &rig, 0.5)),
        peak_error(&steady(&three, &rig, 0.5)),
    );
    assert!((e4 - e3).abs() / e3 < 0.05, "{e4} vs {e3}");
    let a = &rig.actuator;
    for r in &four {
        let sum = r.truth.p_b + r.truth.p_t;
        assert!(
            (sum - (a.p_s + a.p_r)).abs() / (a.p_s + a.p_r) < 0.01,
            "{sum}"
        );
    }
}

/// Halving the integration step changes the peak tracking error of a 1 s run by < 1 %.
#[test]
fn integration_step_convergence() {
    let mut rig = paper();
    let base = peak_error(&run(&rig, 1.0));
    rig.plant.substeps *= 2;
    let fine = peak_error(&run(&rig, 1.0));
    assert!((base - fine).abs() / fine < 0.01, "{base} vs {fine}");
}

/// §7.9: the perfect-knowledge error scales with Ts.
#[test]
fn error_scales_with_the_tick() {
    let mut errors = Vec::new();
    for ts in [2e-4, 1e-4, 5e-5] {
        let mut rig = paper();
        rig.rig.ts = ts;
        errors.push(peak_error(&steady(&run(&rig, 1.0), &rig, 0.5)));
    }
    for w in errors.windows(2) {
        let ratio = w[0] / w[1];
        assert!((1.7..2.4).contains(&ratio), "{errors:?}");
    }
}

/// The loop starts on the reference, so nothing saturates at t = 0.
#[test]
fn start_on_the_reference_is_smooth() {
    let mut cl = eha_plant::in_process(&paper()).unwrap();
    let first = cl.tick();
    assert_eq!(first.telemetry.e, 0.0);
    assert_eq!(first.telemetry.saturated, 0);
}

/// A trip and a reset in process: the valve is held shut for 0.3 s while the reference moves
/// on, then the controller drives again. Told by the SAFE flag that the valve was not its own,
/// it blends back onto the reference within `resume_time` well inside the current limit;
/// unaware of the trip, it saturates to catch up.
#[test]
fn after_a_trip_the_controller_rejoins_the_reference_without_a_slam() {
    use eha_model::Plant;
    use eha_msg::sensor_flags;
    let rig = paper();
    let ts_ns = rig.rig.ts_ns();
    let (trip, reset, end) = (rig.rig.ticks(0.6), rig.rig.ticks(0.9), rig.rig.ticks(2.5));
    let resumed = |flag_safe: bool| {
        let mut plant =
            Plant::new(&rig.actuator, &rig.plant, rig.rig.ts, &initial_state(&rig)).unwrap();
        let mut law = Law::new(&rig).unwrap();
        let (mut peak_i, mut late_e) = (0.0f64, 0.0f64);
        for seq in 0..end {
            let held = (trip..reset).contains(&seq);
            let m = plant.measure(&plant.truth());
            let mut s = eha_plant::sensor_sample(seq, seq * ts_ns, &m);
            if held && flag_safe {
                s.flags |= sensor_flags::SAFE;
            }
            let mut tel = TelemetrySample::default();
            let c = law.step(&s, &mut tel);
            plant.step(if held { 0.0 } else { c.i_v });
            if seq >= reset {
                peak_i = peak_i.max(c.i_v.abs());
            }
            if seq >= reset + rig.rig.ticks(rig.controller.resume_time + 0.1) {
                late_e = late_e.max(tel.e.abs());
            }
        }
        (peak_i, late_e)
    };
    let i_max = rig.i_max();
    let (blended_i, blended_e) = resumed(true);
    let (slam_i, _) = resumed(false);
    assert!(
        blended_i < 0.5 * i_max,
        "peak {blended_i} A after the reset"
    );
    assert!(slam_i >= i_max, "unaware: {slam_i} A");
    // Back on the programmed reference: the normal steady tracking error (≈ 50 µm).
    assert!(blended_e < 1e-4, "error {blended_e} m after the blend");
}

/// `eha set` on a running loop: a new amplitude and frequency are blended in without a step
/// in the current, new poles act at once, and a second reference change during the blend is
/// refused with nothing changed.
#[test]
fn retuning_blends_a_new_reference_in_and_keeps_tracking() {
    use eha_model::Plant;
    let rig = paper();
    let ts_ns = rig.rig.ts_ns();
    let change = rig.rig.ticks(1.0);
    let end = rig.rig.ticks(3.5);
    let mut plant =
        Plant::new(&rig.actuator, &rig.plant, rig.rig.ts, &initial_state(&rig)).unwrap();
    let mut law = Law::new(&rig).unwrap();
    let tuned = rig
        .retuned(&[
            "reference.amplitude=0.01".into(),
            "reference.frequency=3.0".into(),
            "controller.poles=[-250.0, -250.0, -250.0]".into(),
        ])
        .unwrap();
    let (mut before_i, mut blend_i, mut late_e) = (0.0f64, 0.0f64, 0.0f64);
    let mut last_x_d: Option<f64> = None;
    let mut max_dx_d = 0.0f64;
    for seq in 0..end {
        if seq == change {
            law.retune(&tuned, seq).unwrap();
            let again = tuned
                .retuned(&["reference.amplitude=0.015".into()])
                .unwrap();
            let refused = law.retune(&again, seq + 1).unwrap_err();
            assert!(refused.contains("blends in"), "{refused}");
        }
        let m = plant.measure(&plant.truth());
        let s = eha_plant::sensor_sample(seq, seq * ts_ns, &m);
        let mut tel = TelemetrySample::default();
        let c = law.step(&s, &mut tel);
        plant.step(c.i_v);
        if let Some(prev) = last_x_d {
            max_dx_d = max_dx_d.max((tel.x_d - prev).abs());
        }
        last_x_d = Some(tel.x_d);
        if seq > rig.rig.ticks(0.3) && seq < change {
            before_i = before_i.max(c.i_v.abs());
        }
        if (change..change + rig.rig.ticks(rig.controller.resume_time)).contains(&seq) {
            blend_i = blend_i.max(c.i_v.abs());
        }
        if seq > change + rig.rig.ticks(rig.controller.resume_time + 0.2) {
            late_e = late_e.max(tel.e.abs());
            // On the new reference: 10 mm at 3 Hz.
            let t = seq as f64 * rig.rig.ts;
            let want = 0.01 * (2.0 * std::f64::consts::PI * 3.0 * t).sin();
            assert!((tel.x_d - want).abs() < 1e-9, "x_d {} vs {want}", tel.x_d);
        }
    }
    // The reference moves at most its top speed (0.25 m/s) per tick: no step anywhere.
    assert!(max_dx_d < 0.26 * rig.rig.ts, "x_d stepped by {max_dx_d} m");
    assert!(
        blend_i < 1.5 * before_i,
        "{blend_i} A in the blend, {before_i} A before"
    );
    assert!(late_e < 1e-4, "error {late_e} m on the new reference");
}
