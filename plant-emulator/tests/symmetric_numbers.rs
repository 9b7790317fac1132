//! The symmetric double-rod rig's numbers, bit for bit: a digest of every tick of one second
//! in process, for the rig variants the paper's study and the friction experiments use. The
//! digests were taken before the emulator and the law learnt single-rod cylinders, laminar
//! orifice flow near zero pressure drop and the controller's own model, none of which may move
//! a symmetric rig's numbers. A deliberate change of the symmetric numbers updates them here,
//! in the commit that says why.

use eha_config::{AccelSource, EstimateMode, LawKind, RigFile, SignMode};
use eha_model::{FrictionLaw, HydraulicModel, SpoolModel};

/// FNV-1a over the bits of the columns that every later stage sees.
fn digest(rig: &RigFile) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for r in eha_plant::run(rig, rig.rig.ticks(1.0)).unwrap() {
        let values = [
            r.sensor.x,
            r.sensor.a,
            r.sensor.p_b,
            r.sensor.p_t,
            r.command.i_v,
            r.truth.v,
            r.truth.f_friction,
            r.truth.z,
            r.truth.spool,
            r.telemetry.g_big_f,
            r.telemetry.v_hat,
        ];
        for v in values {
            for b in v.to_bits().to_le_bytes() {
                h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
    }
    h
}

fn variants() -> Vec<(&'static str, RigFile)> {
    let base = RigFile::default();
    let with = |f: &dyn Fn(&mut RigFile)| {
        let mut r = base.clone();
        f(&mut r);
        r
    };
    vec![
        ("default", base.clone()),
        (
            "three-state",
            with(&|r| r.plant.model = HydraulicModel::ThreeState),
        ),
        ("p law", with(&|r| r.controller.law = LawKind::P)),
        (
            "lugre",
            with(&|r| {
                r.plant.friction.model = FrictionLaw::Lugre;
                r.plant.substeps = 20;
            }),
        ),
        (
            "second-order spool",
            with(&|r| r.plant.valve.kind = SpoolModel::SecondOrder),
        ),
        (
            "exact sign, model acceleration, viscous estimate",
            with(&|r| {
                r.controller.sign_mode = SignMode::Exact;
                r.controller.accel_source = AccelSource::Model;
                r.controller.estimate.mode = EstimateMode::Viscous;
            }),
        ),
        (
            "spring load, friction x2",
            with(&|r| {
                r.plant.load.stiffness = 2e5;
                r.plant.load.damping = 500.0;
                r.controller.load = r.plant.load.clone();
                r.plant.friction.scale = 2.0;
            }),
        ),
    ]
}

const DIGESTS: &[u64] = &[
    0x0e04_f4ec_a457_d9c0,
    0xef6d_7eb1_4b23_9dff,
    0xe1c2_e7e0_c88a_a9f9,
    0xdeaa_48a6_df4e_49ee,
    0xd9c8_b77a_1e1c_b69d,
    0x465b_a150_bba6_2a28,
    0x7092_8911_6f07_4093,
];

#[test]
fn the_symmetric_rigs_numbers_are_unchanged() {
    let got: Vec<u64> = variants().iter().map(|(_, r)| digest(r)).collect();
    for ((name, _), d) in variants().iter().zip(&got) {
        eprintln!("{name}: {d:#018x}");
    }
    assert_eq!(got, DIGESTS);
}
