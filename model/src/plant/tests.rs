//! docs/physics.md §7 checks 1-4 on the plant alone.

use super::*;
use crate::friction::{FrictionLaw, StribeckSet};
use crate::params::LoadSamples;

fn frictionless() -> PlantConfig {
    PlantConfig {
        friction: PlantFriction {
            model: FrictionLaw::None,
            ..Default::default()
        },
        ..Default::default()
    }
}

/// Times of the upward zero crossings of a sampled signal (linear interpolation).
fn up_crossings(dt: f64, y: &[f64]) -> Vec<f64> {
    let mut out = Vec::new();
    for k in 1..y.len() {
        if y[k - 1] < 0.0 && y[k] >= 0.0 {
            out.push(dt * ((k - 1) as f64 + y[k - 1] / (y[k - 1] - y[k])));
        }
    }
    out
}

/// Free ringing of the valve-closed actuator from p_L(0) = 0.1 MPa; returns velocity samples.
fn ringing(model: HydraulicModel, act: &ActuatorParams, cfg: &PlantConfig, x0: f64) -> Vec<f64> {
    let cfg = PlantConfig {
        model,
        substeps: 1,
        ..cfg.clone()
    };
    let p_l = 0.1e6;
    let init = PlantState {
        x: x0,
        p_b: (act.p_s + act.p_r + p_l) / 2.0,
        p_t: (act.p_s + act.p_r - p_l) / 2.0,
        ..Default::default()
    };
    let mut plant = Plant::new(act, &cfg, 1e-6, &init).unwrap();
    (0..40_000)
        .map(|_| {
            plant.step(0.0);
            plant.state().v
        })
        .collect()
}

/// §7.1: the hydraulic natural frequency, at the centre and off-centre.
#[test]
fn hydraulic_natural_frequency() {
    let act = ActuatorParams {
        c_l: 0.0,
        g: 0.0,
        ..Default::default()
    };
    let expected = act.hydraulic_frequency(0.0);
    assert!((expected - 1520.0).abs() / 1520.0 < 5e-3, "{expected}");
    for model in [HydraulicModel::ThreeState, HydraulicModel::FourState] {
        for x0 in [0.0, 0.03] {
            let v = ringing(model, &act, &frictionless(), x0);
            let t = up_crossings(1e-6, &v);
            let period = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64;
            let omega = 2.0 * std::f64::consts::PI / period;
            let want = act.hydraulic_frequency(x0);
            assert!(
                (omega - want).abs() / want < 5e-3,
                "{model:?} x0={x0}: ω = {omega}, expected {want}"
            );
        }
    }
    // Minimal at the centre.
    assert!(act.hydraulic_frequency(0.03) > expected);
}

/// §7.2: logarithmic decrement with leakage and viscous friction only.
#[test]
fn hydraulic_damping() {
    let act = ActuatorParams {
        g: 0.0,
        ..Default::default()
    };
    let viscous = StribeckSet {
        f_v: 1500.0,
        f_c: 0.0,
        f_s: 0.0,
        c_s: 1.0,
        delta: 1.0,
    };
    let cfg = PlantConfig {
        friction: PlantFriction {
            model: FrictionLaw::Viscous,
            up: viscous,
            down: viscous,
            ..Default::default()
        },
        ..Default::default()
    };
    let v_tot = act.v_b0 + act.v_t0;
    let expected = act.c_l / act.a_p * (act.beta_e * act.m_p / v_tot).sqrt()
        + 1500.0 / (4.0 * act.a_p) * (v_tot / (act.beta_e * act.m_p)).sqrt();
    assert!((expected - 0.048).abs() < 0.001, "{expected}");
    let v = ringing(HydraulicModel::FourState, &act, &cfg, 0.0);
    // Positive peaks of the velocity.
    let peaks: Vec<f64> = (1..v.len() - 1)
        .filter(|&k| v[k] > v[k - 1] && v[k] >= v[k + 1] && v[k] > 0.0)
        .map(|k| v[k])
        .collect();
    let n = 4;
    let delta = (peaks[0] / peaks[n]).ln() / n as f64;
    let zeta = delta / (4.0 * std::f64::consts::PI.powi(2) + delta * delta).sqrt();
    assert!(
        (zeta - expected).abs() / expected < 0.10,
        "ζ = {zeta}, expected {expected}"
    );
}

/// Independent root-solve of C_v i sqrt((p_s − p_R − p_L)/2) = A v + C_L p_L with
/// p_L = (F_f(v) + m g)/A (docs/physics.md §7.3).
fn steady_velocity(act: &ActuatorParams, friction: &Friction, i: f64) -> (f64, f64) {
    let c_v = act.valve.c_v();
    let residual = |v: f64| {
        let p_l = (friction.steady(v) + act.m_p * act.g) / act.a_p;
        c_v * i * ((act.p_s - act.p_r - p_l) / 2.0).sqrt() - act.a_p * v - act.c_l * p_l
    };
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if residual(mid) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let v = 0.5 * (lo + hi);
    (v, (friction.steady(v) + act.m_p * act.g) / act.a_p)
}

fn run_open_loop(model: HydraulicModel, cfg: &PlantConfig, i: f64, seconds: f64) -> Plant {
    let act = ActuatorParams::default();
    let cfg = PlantConfig {
        model,
        ..cfg.clone()
    };
    let init = Plant::equilibrium(&act, &cfg, -0.04, 0.0, 0.0);
    let mut plant = Plant::new(&act, &cfg, 2e-4, &init).unwrap();
    for _ in 0..(seconds / 2e-4) as usize {
        plant.step(i);
    }
    plant
}

/// §7.3: open-loop constant current behaves as a velocity source.
#[test]
fn open_loop_steady_velocity() {
    let act = ActuatorParams::default();
    let cfg = PlantConfig::default();
    let i = 0.1 * act.valve.i_r;
    let (v_ref, p_l_ref) = steady_velocity(&act, &Friction::new(&cfg.friction), i);
    // docs/physics.md quotes 0.087089 m/s from C_v rounded to 6.822e-6; the exact C_v of the rating
    // gives 0.087084 m/s.
    assert!((v_ref - 0.087089).abs() / 0.087089 < 1e-4, "{v_ref}");
    assert!((p_l_ref - 0.3965e6).abs() < 100.0, "{p_l_ref}");
    for model in [HydraulicModel::ThreeState, HydraulicModel::FourState] {
        let plant = run_open_loop(model, &cfg, i, 0.3);
        let s = plant.state();
        assert!(
            (s.v - v_ref).abs() / v_ref < 1e-6,
            "{model:?}: {} vs {v_ref}",
            s.v
        );
        assert!((plant.load_pressure() - p_l_ref).abs() / p_l_ref < 1e-5);
    }
    // Frictionless, no load: v = C_v i sqrt((p_s − p_R)/2)/A, linear in i. Leakage stays in: it
    // damps the ringing of the step and carries no flow once p_L settles at 0.
    let free = frictionless();
    let act0 = ActuatorParams {
        g: 0.0,
        c_l: 5e-12,
        ..act.clone()
    };
    for k in [0.1, 0.2] {
        let i = k * act.valve.i_r;
        let init = PlantState {
            x: -0.05,
            p_b: (act.p_s + act.p_r) / 2.0,
            p_t: (act.p_s + act.p_r) / 2.0,
            ..Default::default()
        };
        let mut plant = Plant::new(&act0, &free, 2e-4, &init).unwrap();
        for _ in 0..1_500 {
            plant.step(i);
        }
        let want = act.valve.c_v() * i * ((act.p_s - act.p_r) / 2.0).sqrt() / act.a_p;
        assert!(
            (plant.state().v - want).abs() / want < 1e-4,
            "{}",
            plant.state().v
        );
        if k == 0.1 {
            assert!((want - 0.0881).abs() < 1e-4);
        }
    }
}

/// §7.3: against a stall load the piston stops where p_L reaches p_s − p_R.
#[test]
fn stall_against_a_stiff_load() {
    let act = ActuatorParams {
        c_l: 0.0,
        ..Default::default()
    };
    let cfg = PlantConfig {
        load: LoadParams {
            stiffness: 1e6,
            damping: 2e4,
            ..Default::default()
        },
        substeps: 20,
        ..Default::default()
    };
    let init = Plant::equilibrium(&act, &cfg, 0.0, 0.0, 0.0);
    let mut plant = Plant::new(&act, &cfg, 2e-4, &init).unwrap();
    for _ in 0..10_000 {
        plant.step(act.valve.i_r);
    }
    let s = plant.state();
    assert!(s.v.abs() < 1e-5, "{}", s.v);
    let stall = act.p_s - act.p_r;
    assert!(
        (plant.load_pressure() - stall).abs() / stall < 2e-3,
        "{}",
        plant.load_pressure()
    );
}

/// End stops: driving into a stop at full current never gives a NaN or a negative volume.
#[test]
fn end_stop_contact_is_finite() {
    let act = ActuatorParams::default();
    for model in [HydraulicModel::ThreeState, HydraulicModel::FourState] {
        for i in [act.valve.i_r, -act.valve.i_r] {
            let cfg = PlantConfig {
                model,
                ..Default::default()
            };
            let init = Plant::equilibrium(&act, &cfg, 0.0, 0.0, 0.0);
            let mut plant = Plant::new(&act, &cfg, 2e-4, &init).unwrap();
            for _ in 0..5_000 {
                plant.step(i);
                let s = plant.state();
                let t = plant.truth();
                assert!(s.x.is_finite() && s.v.is_finite() && t.a.is_finite());
                assert!(s.x.abs() < act.x_max + 1e-3, "x = {}", s.x);
                let (vb, vt) = act.volumes(s.x);
                assert!(vb > 0.0 && vt > 0.0);
                assert!(s.p_b >= 0.0 && s.p_t >= 0.0);
            }
            assert!(plant.state().v.abs() < 1e-3);
        }
    }
}

#[test]
fn spool_dynamics_follow_the_command() {
    let act = ActuatorParams::default();
    for (kind, settle) in [
        (SpoolModel::FirstOrder, 0.01),
        (SpoolModel::SecondOrder, 0.02),
    ] {
        let cfg = PlantConfig {
            valve: ValveDynamics {
                kind,
                ..Default::default()
            },
            ..Default::default()
        };
        let init = Plant::equilibrium(&act, &cfg, -0.04, 0.0, 0.0);
        let mut plant = Plant::new(&act, &cfg, 2e-4, &init).unwrap();
        plant.step(0.01);
        let first = plant.truth().spool;
        assert!(first < 0.2, "{kind:?} spool moved instantly: {first}");
        for _ in 0..(settle / 2e-4) as usize {
            plant.step(0.01);
        }
        assert!((plant.truth().spool - 0.2).abs() < 2e-3, "{kind:?}");
        // Saturation at the rated current.
        plant.step(1.0);
        assert_eq!(plant.truth().i_applied, act.valve.i_r);
    }
    // First order: 63 % after τ = 1/(2π f_v), 1 ms.
    let cfg = PlantConfig {
        valve: ValveDynamics {
            kind: SpoolModel::FirstOrder,
            bandwidth: 1e3 / std::f64::consts::TAU,
            ..Default::default()
        },
        ..Default::default()
    };
    let init = Plant::equilibrium(&act, &cfg, -0.04, 0.0, 0.0);
    let mut plant = Plant::new(&act, &cfg, 2e-4, &init).unwrap();
    let i0 = plant.state().i_s;
    for _ in 0..5 {
        plant.step(0.02);
    }
    let frac = (plant.state().i_s - i0) / (0.02 - i0);
    assert!((frac - (1.0 - (-1.0f64).exp())).abs() < 1e-6, "{frac}");
}

#[test]
fn equilibrium_is_steady() {
    let act = ActuatorParams::default();
    for law in [FrictionLaw::Smooth, FrictionLaw::Lugre, FrictionLaw::Static] {
        for model in [HydraulicModel::ThreeState, HydraulicModel::FourState] {
            let cfg = PlantConfig {
                model,
                substeps: 40,
                friction: PlantFriction {
                    model: law,
                    ..Default::default()
                },
                ..Default::default()
            };
            let init = Plant::equilibrium(&act, &cfg, 0.0, 0.1, 0.0);
            let mut plant = Plant::new(&act, &cfg, 2e-4, &init).unwrap();
            assert!(
                plant.truth().a.abs() < 1e-6,
                "{law:?} {model:?} a = {}",
                plant.truth().a
            );
            let i = init.i_s;
            for _ in 0..100 {
                plant.step(i);
            }
            assert!((plant.state().v - 0.1).abs() < 1e-6, "{law:?} {model:?}");
        }
    }
}

#[test]
fn noise_free_measurement_is_truth_and_seeded_noise_reproduces() {
    let act = ActuatorParams::default();
    let mut cfg = PlantConfig::default();
    let init = Plant::equilibrium(&act, &cfg, 0.0, 0.0, 0.0);
    let mut plant = Plant::new(&act, &cfg, 2e-4, &init).unwrap();
    let t = plant.truth();
    let m = plant.measure(&t);
    assert_eq!((m.x, m.a, m.p_b, m.p_t), (t.x, t.a, t.p_b, t.p_t));
    cfg.sensors.x.noise = 1e-6;
    let run = |cfg: &PlantConfig| {
        let mut p = Plant::new(&act, cfg, 2e-4, &init).unwrap();
        (0..10)
            .map(|_| {
                let t = p.truth();
                p.step(0.001);
                p.measure(&t).x
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(run(&cfg), run(&cfg));
    cfg.seed = 2;
    let other = run(&cfg);
    cfg.seed = 1;
    assert_ne!(run(&cfg), other);
}

/// The 63/36 mm single-rod cylinder of launch/single-rod.toml.
fn single_rod() -> ActuatorParams {
    ActuatorParams {
        a_b: Some(3.117e-3),
        a_t: Some(2.099e-3),
        m_p: 15.0,
        v_b0: 1.783e-4,
        v_t0: 1.266e-4,
        ..Default::default()
    }
}

/// Horizontal, no friction or leakage: the piston driven at constant current `i` from the
/// centre for `seconds`.
fn single_rod_at(i: f64, seconds: f64) -> (ActuatorParams, Plant) {
    let act = ActuatorParams {
        g: 0.0,
        c_l: 0.0,
        ..single_rod()
    };
    let cfg = frictionless();
    let init = Plant::equilibrium(&act, &cfg, -0.045 * i.signum(), 0.0, 0.0);
    let mut plant = Plant::new(&act, &cfg, 2e-4, &init).unwrap();
    for _ in 0..(seconds / 2e-4) as usize {
        plant.step(i);
    }
    (act, plant)
}

/// docs/physics.md §8: each land passes its chamber's A·v (volume balance), the force balance
/// A_b p_b = A_t p_t holds, and the extend and retract velocities are the analytic ones, in
/// the analytic ratio √((α p_s − p_R)/(p_s − α p_R)).
#[test]
fn single_rod_steady_velocities_are_the_analytic_ones() {
    let i = 0.2 * ActuatorParams::default().valve.i_r;
    let mut v = [0.0; 2];
    for (k, i) in [i, -i].into_iter().enumerate() {
        // The start's ringing, damped by the orifices alone, is gone after 0.8 s.
        let (act, plant) = single_rod_at(i, 0.8);
        let s = plant.state();
        let supply = Supply {
            p_s: act.p_s,
            p_r: act.p_r,
            p_tr: 1e5,
        };
        let (q_b, q_t) = land_flows(act.valve.c_v(), i, s.p_b, s.p_t, &supply);
        assert!(
            (q_b / (act.a_b() * s.v) - 1.0).abs() < 1e-6,
            "{q_b} {}",
            s.v
        );
        assert!(
            (-q_t / (act.a_t() * s.v) - 1.0).abs() < 1e-6,
            "{q_t} {}",
            s.v
        );
        assert!(act.piston_force(s.p_b, s.p_t).abs() < 1e-3, "{s:?}");
        let (alpha, cube) = (act.area_ratio(), 1.0 + act.area_ratio().powi(3));
        let drop = if i > 0.0 {
            (act.p_s - alpha * act.p_r) / cube
        } else {
            (alpha * act.p_s - act.p_r) / cube
        };
        let want = act.valve.c_v() * i * drop.sqrt() / act.a_b();
        assert!((s.v / want - 1.0).abs() < 1e-6, "{} vs {want}", s.v);
        v[k] = s.v;
    }
    let act = single_rod();
    let alpha = act.area_ratio();
    assert!((alpha - 0.673).abs() < 1e-3, "{alpha}");
    let ratio = ((alpha * act.p_s - act.p_r) / (act.p_s - alpha * act.p_r)).sqrt();
    assert!((-v[1] / v[0] / ratio - 1.0).abs() < 1e-6, "{v:?}");
    assert!((ratio - 0.815).abs() < 1e-3, "{ratio}");
}

/// A cylinder whose areas differ by a part in 10⁹ takes the general form and moves as the
/// symmetric one does; with a_b = a_t = a_p given, it is the symmetric one bit for bit.
#[test]
fn the_symmetric_limit_of_the_single_rod_model_is_the_symmetric_model() {
    let cfg = PlantConfig::default();
    let run = |act: &ActuatorParams| {
        let init = Plant::equilibrium(act, &cfg, -0.02, 0.0, 0.0);
        let mut plant = Plant::new(act, &cfg, 2e-4, &init).unwrap();
        (0..2_000)
            .map(|k| {
                plant.step(0.01 * (k as f64 * 2e-3).sin());
                plant.state()
            })
            .collect::<Vec<_>>()
    };
    let sym = ActuatorParams::default();
    let reference = run(&sym);
    let explicit = run(&ActuatorParams {
        a_b: Some(sym.a_p),
        a_t: Some(sym.a_p),
        ..sym.clone()
    });
    assert_eq!(reference, explicit);
    let near = run(&ActuatorParams {
        a_b: Some(sym.a_p),
        a_t: Some(sym.a_p * (1.0 - 1e-9)),
        ..sym.clone()
    });
    let x_peak = reference.iter().map(|s| s.x.abs()).fold(0.0, f64::max);
    for (a, b) in reference.iter().zip(&near) {
        assert!((a.x - b.x).abs() < 1e-6 * x_peak, "{a:?} {b:?}");
        assert!((a.p_b - b.p_b).abs() < 1e-3 * sym.p_s, "{a:?} {b:?}");
    }
}

/// A stalled, end-stopped piston: full current against the stop for 10 s of simulated time
/// stays finite and at rest with the chamber at supply, because the orifice is laminar near
/// Δp = 0 (its turbulent root's infinite slope would make the RK4 step unstable there).
#[test]
fn a_stalled_end_stopped_piston_stays_stable() {
    for act in [ActuatorParams::default(), single_rod()] {
        let cfg = PlantConfig::default();
        let init = Plant::equilibrium(&act, &cfg, act.x_max - 1e-3, 0.0, 0.0);
        let mut plant = Plant::new(&act, &cfg, 2e-4, &init).unwrap();
        let mut worst_v: f64 = 0.0;
        for k in 0..50_000 {
            plant.step(act.valve.i_r);
            let s = plant.state();
            assert!(
                s.x.is_finite() && s.p_b.is_finite() && s.p_t.is_finite(),
                "{k}: {s:?}"
            );
            if k > 5_000 {
                worst_v = worst_v.max(s.v.abs());
            }
        }
        let s = plant.state();
        assert!(s.x > act.x_max && s.x < act.x_max + 1e-3, "{s:?}");
        assert!(worst_v < 1e-4, "{worst_v} m/s");
        assert!((s.p_b - act.p_s).abs() < 0.01 * act.p_s, "{s:?}");
        assert!((s.p_t - act.p_r).abs() < 0.01 * act.p_s, "{s:?}");
    }
}

/// A constant force and a force profile move the piston as the same force in the spring's
/// place would: the profile's force at each instant, linear between its rows, periodic with
/// `repeat`.
#[test]
fn a_load_profile_is_felt_at_its_time() {
    let samples = LoadSamples::parse("t,F\n0,0\n0.1,2000\n0.2,0\n").unwrap();
    assert_eq!(samples.at(0.05, false), 1000.0);
    assert_eq!(samples.at(0.3, false), 0.0);
    assert!((samples.at(0.25, true) - 1000.0).abs() < 1e-9);
    assert!(
        LoadSamples::parse("t,F\n0,1\n0,2\n")
            .unwrap_err()
            .contains("line 3")
    );
    assert!(
        LoadSamples::parse("0,1\nx,2\n")
            .unwrap_err()
            .contains("line 2")
    );

    let act = ActuatorParams::default();
    let run = |load: LoadParams| {
        let cfg = PlantConfig {
            load,
            ..Default::default()
        };
        let init = Plant::equilibrium(&act, &cfg, 0.0, 0.0, 0.0);
        let mut plant = Plant::new(&act, &cfg, 2e-4, &init).unwrap();
        (0..1_000)
            .map(|_| {
                plant.step(0.0);
                plant.truth().a
            })
            .collect::<Vec<_>>()
    };
    // Held under a closed valve, a constant 2 kN and a profile standing at 2 kN are one load.
    let constant = run(LoadParams {
        force: 2000.0,
        ..Default::default()
    });
    let profile = run(LoadParams {
        profile: Some("p.csv".into()),
        samples: LoadSamples::parse("0,2000\n1,2000\n").unwrap(),
        ..Default::default()
    });
    assert_eq!(constant, profile);
    let none = run(LoadParams::default());
    assert_ne!(constant, none);
}

/// The substep check names what RK4 needs, not an arbitrary count. A plant whose friction is
/// smoothed with γ = 5·10⁴ s/m (a slope of 1.3·10⁷ N·s/m within |v| ≲ 1/γ) is converged at the
/// count the check names (twice as many change the friction's total variation by less than
/// 1e-9); at a third of it the step is unstable inside that band, which the nonlinearity
/// bounds: not a divergence but a friction that chatters at the reversals, its total
/// variation more than 10 % above the converged one.
#[test]
fn the_substeps_the_check_names_are_what_rk4_needs() {
    let act = ActuatorParams::default();
    let mut cfg = PlantConfig::default();
    cfg.friction.gamma = 5e4;
    let ts = 2e-4;
    let needed = crate::stability::stiffest(&act, &cfg).substeps(ts);
    let variation = |substeps: u32| {
        let cfg = PlantConfig {
            substeps,
            ..cfg.clone()
        };
        let init = Plant::equilibrium(&act, &cfg, 0.0, 0.0, 0.0);
        let mut plant = Plant::unchecked(&act, &cfg, ts, &init);
        let (mut total, mut last) = (0.0, 0.0);
        for k in 0..2_000 {
            // Slow reversals through v = 0, where the friction is steepest.
            plant.step(0.1 * act.valve.i_r * (k as f64 * ts * 20.0).sin());
            let f = plant.truth().f_friction;
            total += (f - last).abs();
            last = f;
        }
        total
    };
    let short = PlantConfig {
        substeps: needed - 1,
        ..cfg.clone()
    };
    assert!(Plant::new(&act, &short, ts, &PlantState::default()).is_err());
    let converged = variation(2 * needed);
    assert!((variation(needed) / converged - 1.0).abs() < 1e-9);
    let chatter = variation(needed / 3);
    assert!(chatter > 1.1 * converged, "{chatter} against {converged} N");
}

/// The same for the chamber's pressure path, which decides the default rig's count (4): a
/// piston stalled on its end stop at full current comes to rest with the 4 substeps the check
/// names, and keeps oscillating numerically with 3 (the pressure clamps bound it, so it does
/// not diverge).
#[test]
fn a_stalled_piston_settles_only_with_the_substeps_the_check_names() {
    let act = ActuatorParams::default();
    let needed = crate::stability::stiffest(&act, &PlantConfig::default()).substeps(2e-4);
    assert_eq!(needed, 4);
    let residual_speed = |substeps: u32| {
        let cfg = PlantConfig {
            substeps,
            ..Default::default()
        };
        let init = Plant::equilibrium(&act, &cfg, act.x_max - 1e-3, 0.0, 0.0);
        let mut plant = Plant::unchecked(&act, &cfg, 2e-4, &init);
        let mut worst: f64 = 0.0;
        for k in 0..20_000 {
            plant.step(act.valve.i_r);
            if k > 5_000 {
                worst = worst.max(plant.state().v.abs());
            }
        }
        worst
    };
    assert!(residual_speed(needed) < 1e-9);
    assert!(residual_speed(needed - 1) > 1e-5);
}
