//! A controller in Python (examples/python/p_controller.py on the `eha_rig` package and
//! iceoryx2's Python bindings) in the controller's place, supervised like the built-in one.
//! The Python environment is `target/eha-venv`, made here (pip from PyPI) when it is missing:
//! the tests fail, not skip, if it cannot be made.

mod common;

use std::path::PathBuf;
use std::process::Command;

use common::*;
use eha_log::{column_f64, column_u64, read_log};

/// The environment's Python, with `eha_rig` installed from python/ (editable).
fn venv_python() -> PathBuf {
    static MADE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one = MADE.lock().unwrap_or_else(|e| e.into_inner());
    let venv = repo().join("target/eha-venv");
    let python = venv.join("bin/python");
    let ready = |p: &PathBuf| {
        Command::new(p)
            .args(["-c", "import eha_rig, iceoryx2, numpy"])
            .current_dir(repo())
            .status()
            .is_ok_and(|s| s.success())
    };
    if !ready(&python) {
        let run = |cmd: &mut Command| {
            let o = cmd.current_dir(repo()).output().expect("python3 runs");
            assert!(
                o.status.success(),
                "{cmd:?}: {}",
                String::from_utf8_lossy(&o.stderr)
            );
        };
        run(Command::new("python3").arg("-m").arg("venv").arg(&venv));
        run(Command::new(&python).args(["-m", "pip", "install", "-q", "-e", "python/"]));
    }
    assert!(ready(&python), "{} cannot import eha_rig", python.display());
    python
}

fn external(python: &std::path::Path) -> Vec<String> {
    World::external(&[
        &python.display().to_string(),
        "examples/python/p_controller.py",
    ])
}

/// 2 s in lockstep: a row for every tick, no gap, and every logged command is the example's
/// P law recomputed here from the run's rig file and the logged position, bit for bit; so
/// are its telemetry (`telemetry.e`) and its own channel, `telemetry.peak_error`.
#[test]
fn the_python_example_is_the_rigs_controller_in_lockstep() {
    let python = venv_python();
    let w = World::new("pyctl");
    let mut a = external(&python);
    a.extend(["--lockstep".into(), "--duration".into(), "2".into()]);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let o = w.up("run", &a);
    assert!(o.status.success(), "{}", stderr(&o));
    let dir = w.out("run");
    let s = summary(&dir);
    assert_eq!(s["ticks"], 10_000, "{s}");
    assert_eq!(s["recorded_rows"], 10_000, "{s}");
    assert_eq!(s["seq_gaps"], 0, "{s}");
    let log = read_log(&dir).unwrap();
    let x = column_f64(&log, "sensor.x", "log").unwrap();
    let i_v = column_f64(&log, "command.i_v", "log").unwrap();
    let seq = column_u64(&log, "sensor.seq", "log").unwrap();
    let rig = eha_config::RigFile::load(&dir.join("rig.toml"), &[]).unwrap();
    let eha_config::ReferenceConfig::Sine {
        amplitude,
        frequency,
        ..
    } = rig.reference
    else {
        panic!("the default rig's reference is a sine");
    };
    let (ts, gain) = (rig.rig.ts, rig.controller.p_gain);
    let e = column_f64(&log, "telemetry.e", "log").unwrap();
    let peak = column_f64(&log, "telemetry.peak_error", "log").unwrap();
    assert_eq!(report(&dir, "recorder.json")["missing_telemetry"], 0);
    let mut ours_peak = 0.0f64;
    for k in 0..x.len() {
        let t = seq[k].unwrap() as f64;
        let x_d = amplitude * (2.0 * std::f64::consts::PI * frequency * t * ts).sin();
        let ours = gain * (x_d - x[k]);
        assert_eq!(
            ours.to_bits(),
            i_v[k].to_bits(),
            "tick {k}: {ours} against {}",
            i_v[k]
        );
        ours_peak = ours_peak.max((x[k] - x_d).abs());
        assert_eq!((x[k] - x_d).to_bits(), e[k].to_bits(), "tick {k}");
        assert_eq!(ours_peak.to_bits(), peak[k].to_bits(), "tick {k}");
    }
}

/// kill -9 of the Python controller in real time trips the station with `controller-died`:
/// `eha_rig.run` holds the rig's controller part as the Rust side does.
#[test]
fn a_killed_python_controller_trips_the_station() {
    let python = venv_python();
    let _one = exclusive();
    let w = World::new("pykill");
    let mut a = external(&python);
    a.extend(["--duration".into(), "4".into()]);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    w.kill_external_controller(&a, "p_controller.py", libc::SIGKILL);
}

/// The example refuses what it cannot follow, and a rig file it cannot read, with one line
/// and exit code 2 before it touches the bus.
#[test]
fn the_python_example_refuses_bad_input_in_one_line() {
    let python = venv_python();
    let w = World::new("pybad");
    let strokes = w.dir.join("strokes.toml");
    std::fs::write(
        &strokes,
        "[rig]\nts = 0.0002\n[controller]\np_gain = 2.0\n[reference]\nkind = \"strokes\"\n",
    )
    .unwrap();
    let missing = w.dir.join("missing.toml");
    for (rig, says) in [(&strokes, "plain sine"), (&missing, "No such file")] {
        let o = std::process::Command::new(&python)
            .arg("examples/python/p_controller.py")
            .arg(rig)
            .current_dir(repo())
            .output()
            .unwrap();
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{e}");
        assert!(e.contains(says), "{e}");
        assert_eq!(e.trim().lines().count(), 1, "{e}");
    }
}

/// A Python controller whose script ends of itself (exit code 0) in real time trips the
/// station with `controller-died`, as a killed one does: the rig is not left holding the last
/// command.
#[test]
fn a_python_controller_that_exits_early_trips_the_station() {
    let python = venv_python();
    let _one = exclusive();
    let w = World::new("pyquit");
    let script = w.dir.join("quitter.py");
    std::fs::write(
        &script,
        format!(
            "import sys\nsys.path.insert(0, {examples:?})\nimport eha_rig, p_controller\n\n\
             class Quitter(p_controller.P):\n    def step(self, s):\n        \
             if s.seq >= 2000:\n            sys.exit(0)\n        return super().step(s)\n\n\
             eha_rig.main(Quitter)\n",
            examples = repo().join("examples/python").display().to_string()
        ),
    )
    .unwrap();
    let mut a = World::external(&[&python.display().to_string(), &script.display().to_string()]);
    // The interpreter's teardown after sys.exit takes tens of milliseconds on a loaded
    // machine, during which the process still lives and answers nothing: a watchdog of 0.2 s
    // leaves the trip to the exit, which is what this test is about.
    a.extend(["--duration".into(), "3".into()]);
    a.extend(["--set".into(), "station.watchdog_misses=1000".into()]);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let o = w.up("run", &a);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let station = report(&w.out("run"), "station.json");
    assert_eq!(station["fault"], "controller-died", "{station}");
    let tripped_at = station["trip_seq"].as_u64();
    assert!(tripped_at.is_some_and(|t| t >= 2000), "{station}");
}

/// A Python controller whose messages have another layout than the running rig's (a module
/// generated from another build) is refused, and the refusal names both layouts.
#[test]
fn a_python_controller_with_another_layout_is_refused_naming_both() {
    let python = venv_python();
    let w = World::new("pylayout");
    let script = w.dir.join("other_layout.py");
    std::fs::write(
        &script,
        format!(
            "import ctypes, sys\nsys.path.insert(0, {examples:?})\n\
             import eha_rig, p_controller\nfrom eha_rig import controller, layout, messages\n\n\
             class CommandSample(messages.CommandSample):\n    \
             _fields_ = [(\"extra\", ctypes.c_double)]\n    \
             KINDS = {{**messages.CommandSample.KINDS, \"extra\": \"f64\"}}\n\n\
             CommandSample.LAYOUT = layout.layout(CommandSample)\n\
             controller.CommandSample = CommandSample\n\
             print(CommandSample.LAYOUT, file=sys.stderr)\n\
             eha_rig.main(p_controller.P)\n",
            examples = repo().join("examples/python").display().to_string()
        ),
    )
    .unwrap();
    let mut a = World::external(&[&python.display().to_string(), &script.display().to_string()]);
    a.extend(["--lockstep".into(), "--duration".into(), "1".into()]);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let o = w.up("run", &a);
    let e = stderr(&o);
    assert!(!o.status.success(), "{e}");
    let ours = e.lines().next().unwrap_or_default().trim().to_string();
    assert!(ours.starts_with("eha::CommandSample/1 size=32 "), "{e}");
    let rust = eha_bus::layout_value::<eha_msg::CommandSample>();
    let refusal = e
        .lines()
        .find(|l| l.contains("layout mismatch"))
        .unwrap_or_default();
    assert!(refusal.contains(&ours) && refusal.contains(&rust), "{e}");
}

/// `eha_rig.live` beside a running rig (the Rust PID example as its controller, for its own
/// channels): the blocks it reads as numpy arrays hold what the log holds, value for value,
/// the controller's channels under their declared names; and examples/python/live_reader.py
/// runs against the same rig. The rig runs until the reader has what it checks: a SCHED_IDLE
/// reader on a loaded 2-core machine gets a core only now and then, so a reader on a clock
/// would test the machine's load.
#[test]
fn the_live_reader_reads_what_the_log_holds() {
    let python = venv_python();
    let _one = exclusive();
    let w = World::new("pylive");
    let pid = eha().with_file_name("pid-controller").display().to_string();
    let mut a = World::external(&[&pid]);
    a.extend(["--duration".into(), "120".into()]);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let script = "import json, sys, time\nfrom eha_rig.live import Live\n\
        got, end = {}, time.monotonic() + 60\n\
        enough = lambda: all(len(got.get(t, [])) >= 2000 for t in ('sensor', 'telemetry', 'channels'))\n\
        with Live(rig_id=sys.argv[1], topics=('sensor', 'telemetry', 'channels')) as live:\n    \
            for topic, rows in live.blocks(stop=lambda: enough() or time.monotonic() > end):\n        \
                field = {'sensor': 'x', 'telemetry': 'e', 'channels': 'pid_p'}[topic]\n        \
                got.setdefault(topic, []).extend(zip(rows['seq'].tolist(), rows[field].view('<u8').tolist()))\n    \
            got['missed'] = live.missed\n\
        json.dump(got, open(sys.argv[2], 'w'))\n";
    // Two Python processes start beside a real-time rig: on a loaded machine that can trip
    // the deadline-miss detector, which is not what this test is about.
    let ((o, example, (status, err), out), dir) = untripped("live reader", |k| {
        let run = format!("run{k}");
        let mut up = Launched(w.spawn_up(&run, &a));
        w.wait_running(&w.rig_id());
        let example = w
            .beside(&python)
            .args([
                "examples/python/live_reader.py",
                "--rig-id",
                &w.rig_id(),
                "--seconds",
                "2",
            ])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let out = w.dir.join(format!("live{k}.json"));
        let o = w
            .beside(&python)
            .args(["-c", script, &w.rig_id(), &out.display().to_string()])
            .output()
            .unwrap();
        let example = example.wait_with_output().unwrap();
        ((o, example, up.stop(), out), w.out(&run))
    });
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(status.success(), "{err}");
    let printed = String::from_utf8_lossy(&example.stdout);
    assert!(
        example.status.success() && printed.contains("telemetry rows"),
        "{printed}{}",
        stderr(&example)
    );
    let got: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let log = read_log(&dir).unwrap();
    let seq = column_u64(&log, "sensor.seq", "log").unwrap();
    let row_of: std::collections::HashMap<u64, usize> = seq
        .iter()
        .enumerate()
        .map(|(k, s)| (s.unwrap(), k))
        .collect();
    for (topic, column) in [
        ("sensor", "sensor.x"),
        ("telemetry", "telemetry.e"),
        ("channels", "telemetry.pid_p"),
    ] {
        let logged = column_f64(&log, column, "log").unwrap();
        let rows = got[topic].as_array().unwrap();
        assert!(
            rows.len() >= 2000,
            "{topic}: {} rows, missed {}",
            rows.len(),
            got["missed"]
        );
        for r in rows {
            let (s, v) = (r[0].as_u64().unwrap(), r[1].as_u64().unwrap());
            assert_eq!(v, logged[row_of[&s]].to_bits(), "{topic} at tick {s}");
        }
    }
}
