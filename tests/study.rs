//! The robustness study end to end: `eha study` through the real processes and in process, and
//! the paper's claims checked on the table it produced (not on numbers typed in here).

mod common;

use std::collections::BTreeMap;

use common::*;
use eha_config::RigFile;
use eha_model::FrictionSets;

/// study.csv as rows of named columns.
fn table(dir: &std::path::Path) -> BTreeMap<String, BTreeMap<String, String>> {
    let text = std::fs::read_to_string(dir.join("study.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    lines
        .map(|l| {
            let row: BTreeMap<String, String> = header
                .iter()
                .cloned()
                .zip(l.split(',').map(String::from))
                .collect();
            (row["case"].clone(), row)
        })
        .collect()
}

fn num(t: &BTreeMap<String, BTreeMap<String, String>>, case: &str, col: &str) -> f64 {
    t[case][col]
        .parse()
        .unwrap_or_else(|_| panic!("{case}.{col}"))
}

/// max |F_plant(v) − F̂(v)| over the reference's velocity range, from the models (docs/physics.md
/// §3.7 uses the friction error over the operating range).
fn max_friction_error(rig: &RigFile, plant_scale: f64, estimate: &str) -> f64 {
    let gamma = rig.plant.friction.gamma;
    let plant = rig.plant.friction.sets().scaled(plant_scale);
    let est: FrictionSets = rig.controller.estimate.sets();
    let v_max = 0.02 * 2.0 * std::f64::consts::PI * 2.0;
    (0..=20_000)
        .map(|k| -v_max + 2.0 * v_max * k as f64 / 20_000.0)
        .map(|v| {
            let f_hat = match estimate {
                "nonlinear" => est.smooth(rig.controller.estimate.gamma, v).0,
                "viscous" => est.viscous(v).0,
                _ => 0.0,
            };
            (plant.smooth(gamma, v).0 - f_hat).abs()
        })
        .fold(0.0, f64::max)
}

#[test]
fn the_study_reproduces_the_papers_claims_and_the_model_errors_and_both_paths_agree() {
    let _one = exclusive();
    let w = World::new("study");
    let run = |name: &str, extra: &[&str]| {
        let o = w
            .command()
            .arg("study")
            .arg("launch/emulator.toml")
            .arg("--out")
            .arg(w.out(name))
            .arg("--robustness")
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let printed = run("lockstep", &[]);
    assert!(printed.contains("s wall"), "{printed}");
    run("inproc", &["--in-process"]);
    let dir = w.out("lockstep");

    // The lockstep multi-process rows equal the in-process rows.
    let a = std::fs::read_to_string(dir.join("study.csv")).unwrap();
    let b = std::fs::read_to_string(w.out("inproc").join("study.csv")).unwrap();
    assert_eq!(a, b);
    let a = std::fs::read_to_string(dir.join("robustness.csv")).unwrap();
    let b = std::fs::read_to_string(w.out("inproc").join("robustness.csv")).unwrap();
    assert_eq!(a, b);
    model_errors_are_what_the_table_says(&dir);
    for f in [
        "study.md",
        "fig3.png",
        "fig4.png",
        "fig5.png",
        "study.rrd",
        "robustness.png",
    ] {
        let len = std::fs::metadata(dir.join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 1000, "{f}: {len} bytes");
    }

    let t = table(&dir);
    assert_eq!(t.len(), 14);
    let rig = RigFile::load(&repo().join("launch/emulator.toml"), &[]).unwrap();
    let per_newton = 4.0 * (-2.0f64).exp() / (rig.actuator.m_p * 300.0 * 300.0);

    // Every mismatch case stays below the analytic bound of docs/physics.md §3.7.
    for (case, scale, estimate) in [
        ("friction-x2", 2.0, "nonlinear"),
        ("friction-x0.5", 0.5, "nonlinear"),
        ("friction-x0", 0.0, "nonlinear"),
        ("estimate-none", 1.0, "none"),
        ("estimate-viscous", 1.0, "viscous"),
    ] {
        assert_eq!(num(&t, case, "plant_friction_scale"), scale);
        assert_eq!(t[case]["estimate"], estimate);
        let bound = per_newton * max_friction_error(&rig, scale, estimate);
        let peak = num(&t, case, "peak_error_m");
        assert!(
            peak <= bound,
            "{case}: peak {peak:e} m above the bound {bound:e} m"
        );
        // Error peaks fall near velocity reversals.
        assert!(
            num(&t, case, "peak_error_near_reversal_m") >= num(&t, case, "peak_error_elsewhere_m"),
            "{case}"
        );
        assert_eq!(num(&t, case, "saturated_ticks"), 0.0);
    }
    // ±100 % friction: the bound is 0.34 mm (docs/physics.md §7.10).
    assert!(num(&t, "friction-x2", "peak_error_m") <= 0.34e-3);
    assert!(num(&t, "friction-x0", "peak_error_m") <= 0.34e-3);

    // More friction in the plant than estimated gives a larger peak error than less.
    assert!(num(&t, "friction-x2", "peak_error_m") > num(&t, "friction-x0.5", "peak_error_m"));
    // Viscous is not worse than none, nonlinear not worse than viscous.
    let peak = |c: &str| num(&t, c, "peak_error_m");
    assert!(peak("estimate-viscous") <= peak("estimate-none"));
    assert!(peak("nominal") <= peak("estimate-viscous"));
    // Peak currents within 2 % across the Fig. 4 cases.
    let i0 = num(&t, "nominal", "peak_current_a");
    for c in ["friction-x2", "friction-x0.5", "friction-x0"] {
        let i = num(&t, c, "peak_current_a");
        assert!((i - i0).abs() / i0 < 0.02, "{c}: {i} vs {i0}");
    }
    // The sweeps are there with the values they claim.
    assert_eq!(num(&t, "gamma-5", "gamma"), 5.0);
    assert_eq!(num(&t, "ts-1ms", "ts_s"), 1e-3);
    assert_eq!(t["sign-exact"]["sign_mode"], "exact");
    assert_eq!(t["accel-model"]["accel_source"], "model");
    // study.md says, claim by claim, whether this run supports the paper.
    let md = std::fs::read_to_string(dir.join("study.md")).unwrap();
    let claims = md.matches("**Supported.**").count() + md.matches("**Partly supported.**").count();
    assert!(claims >= 5, "{md}");
    // The two halves of "more friction, higher error; less friction, lower" are both tested:
    // the table's ×0 decides the second.
    let less_is_lower =
        peak("friction-x0") < peak("nominal") && peak("friction-x0.5") < peak("nominal");
    assert_eq!(
        md.contains("What fails: less friction is not lower throughout"),
        !less_is_lower,
        "{md}"
    );
    // What the sweeps beyond the paper say is labelled by the cases that ran.
    let gammas: Vec<String> = ["gamma-5", "gamma-50", "nominal", "gamma-5000"]
        .iter()
        .map(|c| num(&t, c, "gamma").to_string())
        .collect();
    assert!(
        md.contains(&format!("γ = {} s/m", gammas.join(" / "))),
        "{md}"
    );
}

/// One row of robustness.csv.
struct Row {
    rig: String,
    case: String,
    peak: f64,
    near: f64,
    elsewhere: f64,
    ratio: f64,
}

fn robustness_rows(dir: &std::path::Path) -> Vec<Row> {
    let text = std::fs::read_to_string(dir.join("robustness.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    lines
        .map(|l| {
            let cells: BTreeMap<&str, &str> = header.iter().copied().zip(l.split(',')).collect();
            let f = |c: &str| {
                cells[c]
                    .parse::<f64>()
                    .unwrap_or_else(|_| panic!("{l}: {c}"))
            };
            Row {
                rig: cells["rig"].into(),
                case: cells["case"].into(),
                peak: f("peak_error_m"),
                near: f("peak_error_near_reversal_m"),
                elsewhere: f("peak_error_elsewhere_m"),
                ratio: f("peak_error_ratio"),
            }
        })
        .collect()
}

/// Every sentence of study.md's model-error section, recomputed from robustness.csv: the
/// model error that matters most, how many are larger than the paper's friction question,
/// and where the worst one's error lies; and what the physics says of a few cases.
fn model_errors_are_what_the_table_says(dir: &std::path::Path) {
    let rows = robustness_rows(dir);
    let md = std::fs::read_to_string(dir.join("study.md")).unwrap();
    assert!(
        md.contains("## Beyond friction: the controller's model errors"),
        "{md}"
    );
    let rigs = ["default", "single-rod"];
    assert_eq!(rows.len(), 2 * 14);
    for rig in rigs {
        let of: Vec<&Row> = rows.iter().filter(|r| r.rig == rig).collect();
        assert_eq!(of.len(), 14, "{rig}");
        let nominal = of.iter().find(|r| r.case == "nominal").unwrap();
        for r in &of {
            assert!(
                (r.ratio - r.peak / nominal.peak).abs() < 1e-12,
                "{rig} {}",
                r.case
            );
        }
        let others: Vec<&&Row> = of.iter().filter(|r| r.case != "nominal").collect();
        let worst = others
            .iter()
            .max_by(|a, b| a.ratio.total_cmp(&b.ratio))
            .unwrap();
        assert!(
            md.contains(&format!(
                "On the {rig} rig the model error that matters most is {} (",
                worst.case
            )) && md.contains(&format!("{:.2}× the nominal", worst.ratio)),
            "{rig}: {}",
            worst.case
        );
        let friction = others.iter().find(|r| r.case == "friction-x2").unwrap();
        let larger = others
            .iter()
            .filter(|r| r.case != "friction-x2" && r.ratio > friction.ratio)
            .count();
        assert!(
            md.contains(&format!(
                "friction doubled ({:.2}× nominal), is smaller than {larger} of the 12 other",
                friction.ratio
            )),
            "{rig}: {larger}"
        );
        let place = if worst.near >= worst.elsewhere {
            "near"
        } else {
            "away from"
        };
        assert!(
            md.contains(&format!(
                "The error of {} concentrates {place} the velocity",
                worst.case
            )),
            "{rig}"
        );
        // A law that believes the oil twice as stiff puts in half the current its error
        // dynamics need: a larger error. A slower spool the law does not know costs more.
        let peak = |c: &str| of.iter().find(|r| r.case == c).unwrap().peak;
        assert!(peak("beta-x2") > nominal.peak, "{rig}");
        assert!(peak("spool-50hz") > peak("spool-100hz"), "{rig}");
        assert!(peak("spool-100hz") > peak("spool-200hz"), "{rig}");
        assert!(peak("spool-200hz") > nominal.peak, "{rig}");
    }
}

#[test]
fn a_stopped_study_stops_its_case_in_order_and_writes_no_table() {
    let _one = exclusive();
    let w = World::new("study-stop");
    let out = w.out("stopped");
    let study = w
        .command()
        .arg("study")
        .arg("--out")
        .arg(&out)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Mid-run of the second case: its station runs.
    let case = out.join("cases").join("friction-x2");
    stage_pid(&case, "plant");
    // The study alone, as `kill` would (a terminal's Ctrl-C reaches only it too: each case's
    // `eha up` has a process group of its own).
    kill(study.id() as i32, libc::SIGINT);
    let o = study.wait_with_output().unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("the study was stopped by a signal after 1 of 14 cases")
            || err.contains("the study was stopped by a signal after 2 of 14 cases"),
        "{err}"
    );
    assert!(!out.join("study.csv").exists());
    assert!(pids_with(&[&out.display().to_string()]).is_empty());
    // The case cut short stopped in order: its launcher wrote the summary, every tick a row.
    let s = summary(&case);
    assert_eq!(s["recorded_rows"], s["ticks"], "{s}");
    assert_eq!(s["seq_gaps"], 0, "{s}");
    assert!(!out.join("cases").join("friction-x0.5").exists());
    assert!(w.shm_leftovers().is_empty(), "{:?}", w.shm_leftovers());
}
