//! Your own controller through the SDK: the example PID (examples/pid-controller) runs in the
//! controller's place with `[controller] law = "external"`, supervised like the built-in one.

mod common;

use std::path::PathBuf;
use std::time::Duration;

use common::*;
use eha_config::RigFile;
use eha_log::{column_f64, column_u32, column_u64, read_log};
use eha_sdk::{Controller, SensorSample, TelemetrySample};

/// The example's binary, built beside `eha` by `cargo test --workspace` (its package has an
/// integration test of its own, so cargo builds it).
fn pid_controller() -> PathBuf {
    let path = eha().with_file_name("pid-controller");
    assert!(
        path.exists(),
        "{} is missing: run the tests with cargo test --workspace",
        path.display()
    );
    path
}

/// The flags that put the example in the controller's place.
fn external() -> Vec<String> {
    World::external(&[&pid_controller().display().to_string()])
}

fn args(extra: &[&str]) -> Vec<String> {
    let mut a = external();
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

/// 2 s in lockstep: a row for every tick, no gap, and every logged command is the example's
/// law recomputed here from the logged sensor columns, bit for bit; so are its own channels,
/// the `telemetry.pid_*` columns.
#[test]
fn the_rust_example_is_the_rigs_controller_in_lockstep() {
    let w = World::new("sdkpid");
    let a = args(&["--lockstep", "--duration", "2"]);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let o = w.up("run", &a);
    assert!(o.status.success(), "{}", stderr(&o));
    let dir = w.out("run");
    let s = summary(&dir);
    assert_eq!(s["ticks"], 10_000, "{s}");
    assert_eq!(s["recorded_rows"], 10_000, "{s}");
    assert_eq!(s["seq_gaps"], 0, "{s}");
    let log = read_log(&dir).unwrap();
    let f = |c: &str| column_f64(&log, c, "log").unwrap();
    let (x, i_v) = (f("sensor.x"), f("command.i_v"));
    let seq = column_u64(&log, "sensor.seq", "log").unwrap();
    let flags = column_u32(&log, "sensor.flags", "log").unwrap();
    let rig = RigFile::load(&dir.join("rig.toml"), &[]).unwrap();
    let mut law = eha_example_pid::Pid::new(&rig);
    let mut tel = TelemetrySample::default();
    let channels: Vec<Vec<f64>> = eha_example_pid::CHANNELS
        .iter()
        .map(|(name, _)| f(&format!("telemetry.{name}")))
        .collect();
    let recorder: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("recorder.json")).unwrap()).unwrap();
    let names: Vec<&str> = eha_example_pid::CHANNELS.iter().map(|c| c.0).collect();
    assert_eq!(recorder["channels"], serde_json::json!(names), "{recorder}");
    let mut values = [0.0; 4];
    for k in 0..x.len() {
        let s = SensorSample {
            seq: seq[k].unwrap(),
            x: x[k],
            flags: flags[k].unwrap(),
            ..Default::default()
        };
        let ours = law.step(&s, &mut tel).i_v;
        assert_eq!(
            ours.to_bits(),
            i_v[k].to_bits(),
            "tick {k}: {ours} against {}",
            i_v[k]
        );
        law.channel_values(&mut values);
        for (c, v) in channels.iter().zip(values) {
            assert_eq!(c[k].to_bits(), v.to_bits(), "tick {k}: channels {values:?}");
        }
    }
    assert!(f("telemetry.e").iter().all(|e| e.abs() < 1e-3));
}

/// kill -9 of the external controller in real time trips the station with `controller-died`,
/// as for the built-in one: the SDK holds the rig's controller part.
#[test]
fn a_killed_external_controller_trips_the_station() {
    let _one = exclusive();
    let w = World::new("sdkkill");
    let a = args(&["--duration", "4"]);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    w.kill_external_controller(&a, &pid_controller().display().to_string(), libc::SIGKILL);
}

/// An external controller that ends while the rig runs (here SIGTERM to it alone: the SDK's
/// main stops in order and exits 0) trips the station with `controller-died`, as a killed one
/// does: the rig is not left holding the last command.
#[test]
fn an_external_controller_that_exits_early_trips_the_station() {
    let _one = exclusive();
    let w = World::new("sdkquit");
    let a = args(&["--duration", "4"]);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let err =
        w.kill_external_controller(&a, &pid_controller().display().to_string(), libc::SIGTERM);
    assert!(err.contains("exit code 0"), "{err}");
}

/// A command that cannot run is refused before anything starts: exit 2, one line naming it.
#[test]
fn a_bad_external_command_is_refused_in_one_line() {
    let w = World::new("sdkbad");
    let not_exec = repo().join("Cargo.toml").display().to_string();
    let cases: [(&str, &str); 4] = [
        (
            "controller.command=[\"/nonexistent/controller\"]",
            "not found",
        ),
        (
            "controller.command=[\"no-such-controller-on-path\"]",
            "not found",
        ),
        (
            &format!("controller.command=[\"{not_exec}\"]"),
            "not an executable file",
        ),
        ("controller.command=[]", "controller.command"),
    ];
    for (k, (set, says)) in cases.iter().enumerate() {
        let run = format!("bad{k}");
        let o = w.up(
            &run,
            &["--set", "controller.law=\"external\"", "--set", set],
        );
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{set}: {e}");
        assert!(e.contains(says), "{set}: {e}");
        assert_eq!(e.trim().lines().count(), 1, "{set}: {e}");
        assert!(
            !w.out(&run).join("rig.toml").exists(),
            "{set}: a run started"
        );
    }
}

/// An observer that dies with `restart = "on-failure"` is started again after its backoff, each
/// time shown in `eha status` with its restarts; past them the rig runs on without it and
/// stops in order at its end.
#[test]
fn an_observer_that_dies_is_restarted_and_shown_in_status() {
    let _one = exclusive();
    let w = World::new("sdkobs");
    let child = w.spawn_up(
        "run",
        &[
            "--duration",
            "4",
            "--set",
            "viewer.mode=\"off\"",
            "--set",
            "stage.monitor.command=[\"sh\", \"-c\", \"sleep 0.5; exit 3\"]",
            "--set",
            "stage.monitor.restart=\"on-failure\"",
            "--set",
            "stage.monitor.max_restarts=2",
            "--set",
            "stage.monitor.backoff=0.1",
        ],
    );
    let mut launched = Launched(child);
    w.wait_running(&w.rig_id());
    // Its row, with the restart count in the fourth column, once it has been restarted.
    let t0 = std::time::Instant::now();
    let row = loop {
        let o = w
            .command()
            .args(["status", "--rig-id", &w.rig_id()])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&o.stdout).into_owned();
        let restarted = text.lines().find(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            f.first() == Some(&"monitor") && f.get(3).is_some_and(|r| *r != "0")
        });
        if let Some(r) = restarted {
            break r.to_string();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no restarted monitor in:\n{text}"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(
        row.contains("running") || row.contains("restarting") || row.contains("failed"),
        "{row}"
    );
    let mut o = String::new();
    std::io::Read::read_to_string(&mut launched.0.stderr.take().unwrap(), &mut o).unwrap();
    launched.0.wait().unwrap();
    let dir = w.out("run");
    let s = summary(&dir);
    assert_eq!(s["restarts"]["monitor"], 2, "{s}");
    assert_eq!(s["ticks"], 20_000, "{s}");
    assert!(o.contains("stage monitor died"), "{o}");
}
