//! The general near-IO law on a single-rod cylinder (docs/physics.md §8), and the controller's
//! own model apart from the plant's truth, on the in-process closed loop.

use eha_config::{EstimateMode, ReferenceConfig, RigFile, SignMode};
use eha_controller::Law;
use eha_model::{FrictionLaw, HydraulicModel};
use eha_msg::TelemetrySample;
use eha_runtime::in_process::TickRecord;

fn single_rod() -> RigFile {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../launch/single-rod.toml");
    RigFile::load(std::path::Path::new(path), &[]).unwrap()
}

/// Peak |e| from `from_s` on.
fn peak_error(rig: &RigFile, seconds: f64, from_s: f64) -> f64 {
    let first = rig.rig.ticks(from_s);
    eha_plant::run(rig, rig.rig.ticks(seconds))
        .unwrap()
        .iter()
        .filter(|r| r.sensor.seq >= first)
        .map(|r| r.telemetry.e.abs())
        .fold(0.0, f64::max)
}

/// With perfect knowledge the law on the single-rod four-state plant places the poles: from
/// e(0) = 10 µm, e(t) = e0 (1 + pt + p²t²/2) e^{−pt} for the triple pole p = 300 1/s, to 1 %.
#[test]
fn the_general_law_places_the_poles_on_a_single_rod_cylinder() {
    let mut rig = single_rod();
    assert!(!rig.actuator.is_symmetric());
    rig.rig.ts = 2e-5;
    rig.plant.model = HydraulicModel::FourState;
    rig.plant.substeps = 2;
    rig.plant.friction.model = FrictionLaw::None;
    rig.controller.estimate.mode = EstimateMode::None;
    rig.controller.sign_mode = SignMode::Exact;
    rig.reference = ReferenceConfig::Constant { position: 0.0 };
    rig.validate().unwrap();
    let e0 = 10e-6;
    let init = eha_model::Plant::equilibrium(&rig.actuator, &rig.plant, e0, 0.0, 0.0);
    let mut plant = eha_model::Plant::new(&rig.actuator, &rig.plant, rig.rig.ts, &init).unwrap();
    let mut ctrl = Law::new(&rig).unwrap();
    let p = 300.0;
    let mut worst: f64 = 0.0;
    for seq in 0..(0.04 / rig.rig.ts) as u64 {
        let m = plant.measure(&plant.truth());
        let s = eha_plant::sensor_sample(seq, 0, &m);
        let mut tel = TelemetrySample::default();
        let cmd = ctrl.step(&s, &mut tel);
        let pt = p * seq as f64 * rig.rig.ts;
        worst = worst.max((tel.e - e0 * (1.0 + pt + pt * pt / 2.0) * (-pt).exp()).abs());
        plant.step(cmd.i_v);
    }
    assert!(
        worst < 0.01 * e0,
        "max deviation {worst:e} m of e0 = {e0:e} m"
    );
}

/// The single-rod rig tracks the default sine with an error of the same order as the
/// symmetric rig (both with the plant's friction known to the law): 122 µm against 50 µm on
/// this build. What is left is the sampling of a law that holds its current over a tick:
/// halving the tick cuts both by more than half. The single-rod cylinder's is the larger
/// because its oil column is stiffer (ω_h = 2025 against 1520 rad/s at the centre), so more of
/// the force dynamics the law cancels happens inside one held tick.
#[test]
fn the_single_rod_rig_tracks_like_the_symmetric_one() {
    let at = |rig: &RigFile, ts: f64| {
        let mut rig = rig.clone();
        rig.rig.ts = ts;
        peak_error(&rig, 2.0, 1.0)
    };
    let (sym, single) = (RigFile::default(), single_rod());
    let (e_sym, e_single) = (at(&sym, 2e-4), at(&single, 2e-4));
    eprintln!("peak tracking error: symmetric {e_sym:e} m, single-rod {e_single:e} m");
    assert!(
        e_single < 3.0 * e_sym && e_single > e_sym / 3.0,
        "{e_single:e} vs {e_sym:e}"
    );
    assert!(at(&sym, 1e-4) < e_sym / 2.0);
    assert!(at(&single, 1e-4) < e_single / 2.0);
    let w = |rig: &RigFile| rig.actuator.hydraulic_frequency(0.0);
    assert!(w(&single) > 1.3 * w(&sym), "{} {}", w(&single), w(&sym));
}

fn first_tick(rig: &RigFile) -> TickRecord {
    eha_plant::run(rig, 1).unwrap()[0]
}

/// `[controller.model]` reaches the law and not the plant: with β doubled in the law's model
/// the plant starts in the same state, bit for bit, and the law's f_F and g_F (both ∝ β) are
/// doubled exactly; the law's own supply pressure leaves the plant's (truth.p_s) alone.
#[test]
fn the_controllers_model_reaches_the_law_and_not_the_plant() {
    for base in [RigFile::default(), single_rod()] {
        let nominal = first_tick(&base);
        let mut rig = base.clone();
        rig.controller.model.beta_e = Some(2.0 * base.actuator.beta_e);
        rig.validate().unwrap();
        let mismatched = first_tick(&rig);
        assert_eq!(nominal.truth, mismatched.truth);
        assert_eq!(nominal.sensor, mismatched.sensor);
        let (n, m) = (nominal.telemetry, mismatched.telemetry);
        assert_eq!((2.0 * n.f_big_f).to_bits(), m.f_big_f.to_bits());
        assert_eq!((2.0 * n.g_big_f).to_bits(), m.g_big_f.to_bits());

        let mut rig = base.clone();
        rig.controller.model.p_s = Some(0.9 * base.actuator.p_s);
        let records = eha_plant::run(&rig, 500).unwrap();
        assert!(records.iter().all(|r| r.truth.p_s == base.actuator.p_s));
        assert_ne!(records[0].telemetry.g_big_f, nominal.telemetry.g_big_f);
    }
}
