//! Friction identification end to end: the experiments recorded by the real rig, the fits
//! against the emulator's truth (the rig file's `[plant.friction]`), the hand-over to the
//! controller, and every kind of bad input.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use common::*;
use eha_config::FrictionFile;
use eha_config::RigFile;

/// The two experiments, recorded once for all tests of this binary.
struct Experiments {
    world: World,
    steps: PathBuf,
    sine: PathBuf,
    dir: PathBuf,
}

fn experiments() -> &'static Experiments {
    static E: OnceLock<Experiments> = OnceLock::new();
    E.get_or_init(|| {
        let _one = exclusive();
        let w = World::new("friction");
        let record = |rig: &str, run: &str| {
            let o = w
                .command()
                .arg("up")
                .arg(rig)
                .arg("--lockstep")
                .arg("--rig-id")
                .arg(format!("{}-{run}", w.rig_id()))
                .arg("--out")
                .arg(w.out(run))
                .output()
                .unwrap();
            assert!(o.status.success(), "{rig}: {}", stderr(&o));
            w.out(run)
        };
        let steps = record("launch/friction-steps.toml", "steps");
        let sine = record("launch/friction-sine.toml", "sine");
        // A static is never dropped: what the rigs left of the world goes now.
        w.clean();
        Experiments {
            steps,
            sine,
            dir: w.dir.clone(),
            world: w,
        }
    })
}

fn fit(w: &World, args: &[&str]) -> Output {
    w.command()
        .args(["friction-id", "fit"])
        .args(args)
        .output()
        .unwrap()
}

fn fit_file(logs: &Path, model: &str, out: &Path, extra: &[&str]) -> (FrictionFile, String) {
    let o = experiments()
        .world
        .command()
        .args(["friction-id", "fit"])
        .arg(logs)
        .args(["--model", model, "--out"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    (
        toml::from_str(&std::fs::read_to_string(out).unwrap()).unwrap(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
    )
}

fn within(name: &str, got: f64, want: f64, tol: f64) {
    let rel = (got - want).abs() / want;
    assert!(
        rel <= tol,
        "{name}: {got} vs truth {want} ({:.1} % > {:.0} %)",
        rel * 100.0,
        tol * 100.0
    );
}

fn truth(rig_path: &str) -> RigFile {
    RigFile::load(&repo().join(rig_path), &[]).unwrap()
}

#[test]
fn steps_static_fit_recovers_the_static_map() {
    let e = experiments();
    let out = e.dir.join("steps-static.toml");
    let plots = e.dir.join("steps-plots");
    let (f, printed) = fit_file(
        &e.steps,
        "static",
        &out,
        &["--plot", plots.to_str().unwrap()],
    );
    // Strokes at steady speeds: what the static map is for, nothing to warn of.
    assert!(
        !printed.contains("hysteresis:") && !printed.contains("not identified"),
        "{printed}"
    );
    let t = truth("launch/friction-steps.toml").plant.friction;
    for (dir, got, want) in [("up", &f.up, &t.up), ("down", &f.down, &t.down)] {
        within(&format!("{dir} f_c"), got.f_c, want.f_c, 0.10);
        within(&format!("{dir} f_v"), got.f_v, want.f_v, 0.10);
        within(&format!("{dir} f_s"), got.f_s, want.f_s, 0.15);
        within(&format!("{dir} c_s"), got.c_s, want.c_s, 0.25);
        assert!(got.tau_s.is_none());
    }
    let fit = f.fit.unwrap();
    assert_eq!(fit.model, "static");
    for q in [&fit.up, &fit.down] {
        assert!(q.samples > 1000 && q.r2 > 0.9 && q.rmse_n > 0.0 && q.nrmse < 0.1);
        assert!(q.f_v_se > 0.0 && q.f_c_se > 0.0 && q.f_s_se > 0.0 && q.c_s_se > 0.0);
    }
    assert!(
        printed.contains("R²") && printed.contains("loop area"),
        "{printed}"
    );
    for p in ["fig2.png", "fig3.png"] {
        assert!(
            std::fs::metadata(plots.join(p)).unwrap().len() > 10_000,
            "{p}"
        );
    }
    // One log file of a run folder, without --rig: its folder's sidecar gives the actuator.
    let one = e.dir.join("steps-one-file.toml");
    let (f, _) = fit_file(&e.steps.join("log-00000.parquet"), "static", &one, &[]);
    assert!(f.up.f_c > 0.0 && f.down.f_c > 0.0);
}

#[test]
fn sine_memory_fit_recovers_the_lag_and_beats_the_static_fit() {
    let e = experiments();
    let (m, _) = fit_file(&e.sine, "memory", &e.dir.join("sine-memory.toml"), &[]);
    let (s, report) = fit_file(&e.sine, "static", &e.dir.join("sine-static.toml"), &[]);
    // A coefficient these data do not identify is said so, never printed as ± NaN.
    assert!(!report.contains("NaN"), "{report}");
    if report.contains("no standard error") {
        assert!(report.contains("not identified by these data"), "{report}");
    }
    // The upward loop (τ = 20 ms) is hysteresis a static map cannot represent, and is said so.
    assert!(report.contains("  up: hysteresis: "), "{report}");
    let t = truth("launch/friction-sine.toml").plant.friction;
    for (dir, got, want, tau) in [
        ("up", &m.up, &t.up, t.lugre.tau_up),
        ("down", &m.down, &t.down, t.lugre.tau_down),
    ] {
        within(&format!("{dir} f_c"), got.f_c, want.f_c, 0.10);
        within(&format!("{dir} f_v"), got.f_v, want.f_v, 0.10);
        within(&format!("{dir} f_s"), got.f_s, want.f_s, 0.20);
        within(&format!("{dir} tau"), got.tau_s.unwrap(), tau, 0.25);
    }
    let (mf, sf) = (m.fit.unwrap(), s.fit.unwrap());
    assert!(
        sf.up.rmse_n > mf.up.rmse_n,
        "{} vs {}",
        sf.up.rmse_n,
        mf.up.rmse_n
    );
    assert!(sf.down.rmse_n > mf.down.rmse_n);
    // The hysteresis is strong upward (τ+ = 20 ms) and slight downward (5 ms), as in Fig. 2.
    assert!(mf.up.loop_area_w > 2.0 * mf.down.loop_area_w.abs());
}

/// The default rig with the identified friction file tracks within 10 % of the run with the
/// true parameters.
#[test]
fn the_identified_file_feeds_the_controller() {
    let e = experiments();
    let file = e.dir.join("handover.toml");
    fit_file(&e.sine, "memory", &file, &[]);
    let _one = exclusive();
    let w = World::new("handover");
    let file_key = format!("controller.estimate.file={}", file.display());
    let run = |name: &str, extra: &[&str]| {
        let o = w.up(name, &[&["--lockstep", "--duration", "2"], extra].concat());
        assert!(o.status.success(), "{}", stderr(&o));
        summary(&w.out(name))["tracking_error_m"]["peak"]
            .as_f64()
            .unwrap()
    };
    let with_truth = run("truth", &[]);
    let with_file = run("identified", &["--set", &file_key]);
    assert!(
        (with_file - with_truth).abs() <= 0.10 * with_truth,
        "peak error {with_file} m with the identified friction vs {with_truth} m with the truth"
    );
    let resolved = RigFile::load(&w.out("identified").join("rig.toml"), &[]).unwrap();
    let identified: FrictionFile =
        toml::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    assert_eq!(resolved.controller.estimate.up.f_s, identified.up.f_s);
}

/// A CSV of a run with the log's column names, via `eha log export`.
fn export(w: &World, run: &Path, name: &str) -> PathBuf {
    let csv = w.dir.join(name);
    let o = w
        .command()
        .args(["log", "export"])
        .arg(run)
        .arg("--csv")
        .arg(&csv)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    csv
}

/// Rewrites a CSV: keeps the five fields, optionally renamed and scaled, and lets `edit`
/// change data rows.
fn rewrite(
    src: &Path,
    dst: &Path,
    header: [&str; 5],
    scale: [f64; 5],
    mut edit: impl FnMut(usize, &mut Vec<String>),
) {
    let text = std::fs::read_to_string(src).unwrap();
    let mut lines = text.lines();
    let names: Vec<&str> = lines.next().unwrap().split(',').collect();
    let idx: Vec<usize> = [
        "sensor.t_ns",
        "sensor.x",
        "sensor.a",
        "sensor.p_t",
        "sensor.p_b",
    ]
    .iter()
    .map(|f| names.iter().position(|n| n == f).unwrap())
    .collect();
    let mut out = header.join(",") + "\n";
    for (row, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        let mut fields: Vec<String> = idx
            .iter()
            .zip(scale)
            .map(|(i, s)| {
                let v: f64 = cells[*i].parse().unwrap();
                if s == 1.0 {
                    cells[*i].to_string()
                } else {
                    format!("{:?}", v * s)
                }
            })
            .collect();
        edit(row, &mut fields);
        out += &(fields.join(",") + "\n");
    }
    std::fs::write(dst, out).unwrap();
}

const LOG_NAMES: [&str; 5] = [
    "sensor.t_ns",
    "sensor.x",
    "sensor.a",
    "sensor.p_t",
    "sensor.p_b",
];

#[test]
fn csv_logs_are_read_as_is_or_through_map() {
    let e = experiments();
    let w = World::new("csvmap");
    let rig = repo().join("launch/friction-sine.toml");
    let rig = rig.to_str().unwrap();
    let csv = export(&w, &e.sine, "sine.csv");
    let fit_static = |log: &Path, out: &Path| {
        let (log, out) = (log.to_str().unwrap(), out.to_str().unwrap());
        fit(&w, &[log, "--rig", rig, "--model", "static", "--out", out])
    };
    let as_is = w.dir.join("as-is.toml");
    let o = fit_static(&csv, &as_is);
    assert!(o.status.success(), "{}", stderr(&o));
    // Other names and units: s, mm, bar.
    let other = w.dir.join("other.csv");
    rewrite(
        &csv,
        &other,
        ["time_s", "pos_mm", "acc", "pt_bar", "pb_bar"],
        [1e-9, 1e3, 1.0, 1e-5, 1e-5],
        |_, _| {},
    );
    let o = fit(
        &w,
        &[other.to_str().unwrap(), "--rig", rig, "--model", "static"],
    );
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains("--map") && err.contains("sensor.t_ns"),
        "{err}"
    );
    let mapped = w.dir.join("mapped.toml");
    let o = fit(
        &w,
        &[
            other.to_str().unwrap(),
            "--rig",
            rig,
            "--model",
            "static",
            "--out",
            mapped.to_str().unwrap(),
            "--map",
            "sensor.t_ns=time_s*1e9",
            "--map",
            "sensor.x=pos_mm*1e-3",
            "--map",
            "sensor.a=acc",
            "--map",
            "sensor.p_t=pt_bar*1e5",
            "--map",
            "sensor.p_b=pb_bar*1e5",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let a: FrictionFile = toml::from_str(&std::fs::read_to_string(&as_is).unwrap()).unwrap();
    let b: FrictionFile = toml::from_str(&std::fs::read_to_string(&mapped).unwrap()).unwrap();
    // The same numbers: the scales are powers of ten, so only the last bits may differ.
    for (x, y) in [
        (a.up.f_v, b.up.f_v),
        (a.up.f_c, b.up.f_c),
        (a.up.f_s, b.up.f_s),
        (a.down.f_c, b.down.f_c),
        (a.down.f_s, b.down.f_s),
        (a.down.c_s, b.down.c_s),
    ] {
        assert!(
            (x - y).abs() <= 1e-6 * x.abs().max(y.abs()) + 1e-9,
            "{x} vs {y}"
        );
    }
    // Rows with NaN are skipped and counted.
    let holes = w.dir.join("holes.csv");
    rewrite(&csv, &holes, LOG_NAMES, [1.0; 5], |row, f| {
        if row % 1000 == 7 {
            f[4] = "NaN".into();
        }
    });
    let o = fit_static(&holes, &w.dir.join("h.toml"));
    assert!(o.status.success(), "{}", stderr(&o));
    let printed = String::from_utf8_lossy(&o.stdout);
    assert!(printed.contains("30 rows with NaN skipped"), "{printed}");
    // A fit over an existing file replaces it and keeps the old one beside it.
    let before = std::fs::read_to_string(&as_is).unwrap();
    let o = fit_static(&holes, &as_is);
    assert!(o.status.success(), "{}", stderr(&o));
    let kept = w.dir.join("as-is.previous.toml");
    let printed = String::from_utf8_lossy(&o.stdout);
    assert!(
        printed.contains(&format!("kept as {}", kept.display())),
        "{printed}"
    );
    assert_eq!(std::fs::read_to_string(&kept).unwrap(), before);
    assert_eq!(
        std::fs::read_to_string(&as_is).unwrap(),
        std::fs::read_to_string(w.dir.join("h.toml")).unwrap()
    );
    assert!(!w.dir.join("as-is.partial.toml").exists());
}

#[test]
fn bad_input_exits_2_with_one_line() {
    let e = experiments();
    let w = World::new("fitbad");
    let rig = repo().join("launch/friction-sine.toml");
    let rig = rig.to_str().unwrap();
    let csv = export(&w, &e.sine, "good.csv");
    let file = |name: &str| w.dir.join(name).to_str().unwrap().to_string();

    rewrite(
        &csv,
        &w.dir.join("missing.csv"),
        ["sensor.t_ns", "sensor.x", "sensor.a", "sensor.p_t", "p_b"],
        [1.0; 5],
        |_, _| {},
    );
    rewrite(
        &csv,
        &w.dir.join("inf.csv"),
        LOG_NAMES,
        [1.0; 5],
        |row, f| {
            if row == 5000 {
                f[2] = "inf".into();
            }
        },
    );
    rewrite(
        &csv,
        &w.dir.join("backwards.csv"),
        LOG_NAMES,
        [1.0; 5],
        |row, f| {
            if row == 4000 {
                f[0] = "1000".into();
            }
        },
    );
    let parquet = eha_log::log_files(&e.sine).unwrap()[0].clone();
    let bytes = std::fs::read(&parquet).unwrap();
    std::fs::write(w.dir.join("truncated.parquet"), &bytes[..bytes.len() / 2]).unwrap();
    std::fs::write(w.dir.join("text.parquet"), "this is not parquet\n").unwrap();

    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec![file("missing.csv")], "sensor.p_b"),
        (
            vec![file("inf.csv")],
            "infinite value in `sensor.a` at row 5000",
        ),
        (
            vec![file("backwards.csv")],
            "time goes backwards at row 4000",
        ),
        (
            vec![file("truncated.parquet")],
            "not a readable Parquet log",
        ),
        (vec![file("text.parquet")], "not a readable Parquet log"),
        (vec![file("nothing.parquet")], "nothing.parquet"),
        (
            vec![csv.display().to_string(), "--skip".into(), "100".into()],
            "usable samples moving up",
        ),
        (
            vec![
                csv.display().to_string(),
                "--v-min".into(),
                "0.3".into(),
                "--settle".into(),
                "0.05".into(),
            ],
            "a fit needs at least",
        ),
        (
            vec![
                csv.display().to_string(),
                "--map".into(),
                "sensor.q=x".into(),
            ],
            "--map sensor.q=x",
        ),
        (
            vec![csv.display().to_string(), "--model".into(), "lugre".into()],
            "--model lugre",
        ),
        (
            vec![csv.display().to_string(), "--sg-window".into(), "30".into()],
            "window 30",
        ),
    ];
    for (args, needle) in cases {
        let mut all = args.clone();
        all.extend([
            "--rig".into(),
            rig.into(),
            "--out".into(),
            file("never.toml"),
        ]);
        let all: Vec<&str> = all.iter().map(String::as_str).collect();
        let o = fit(&w, &all);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?} should say {needle}: {err}");
        assert!(!err.contains("panicked"));
    }
    // A CSV without --rig: the area and mass are unknown.
    let o = fit(&w, &[csv.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--rig"), "{}", stderr(&o));
    // A log that is not there is named as missing, not as lacking a sidecar.
    let o = fit(&w, &[&file("nowhere")]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("nowhere: no such file or folder"),
        "{}",
        stderr(&o)
    );
    assert!(!w.dir.join("never.toml").exists());
}
