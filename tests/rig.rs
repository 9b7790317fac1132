//! End-to-end tests of the multi-process rig: the real `eha` binary, its stages as separate
//! processes, iceoryx2 shared memory between them.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use common::*;

use eha_config::RigFile;
use eha_log::{column_f64, column_u64, read_log};
use eha_msg::StationState;

/// A lockstep run far longer than any test: it ends when the test stops or kills a stage.
const UNTIL_STOPPED: &[&str] = &[
    "--lockstep",
    "--duration",
    "600",
    "--set",
    "viewer.mode=off",
];

/// `eha up` for 2 s in lockstep: every tick recorded, and the tracking error bit for bit the
/// in-process closed loop's.
#[test]
fn lockstep_run_equals_the_in_process_loop() {
    let _one = exclusive();
    let w = World::new("lockstep");
    let o = w.up("run", &["--lockstep", "--duration", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let dir = w.out("run");
    let s = summary(&dir);
    assert_eq!(s["ticks"], 10_000);
    assert_eq!(s["mode"], "lockstep");
    assert_eq!(s["recorded_rows"], 10_000);
    assert_eq!(s["seq_gaps"], 0);
    assert_eq!(s["deadline_misses"], 0);
    assert_eq!(s["trips"], 0);

    let log = read_log(&dir).unwrap();
    let seq = column_u64(&log, "sensor.seq", "log").unwrap();
    assert!(seq.iter().enumerate().all(|(i, s)| *s == Some(i as u64)));
    let rig = RigFile::load(&dir.join("rig.toml"), &[]).unwrap();
    let reference = eha_plant::run(&rig, 10_000).unwrap();
    for (name, want) in [
        (
            "telemetry.e",
            reference.iter().map(|r| r.telemetry.e).collect::<Vec<_>>(),
        ),
        (
            "command.i_v",
            reference.iter().map(|r| r.command.i_v).collect(),
        ),
        ("truth.x", reference.iter().map(|r| r.truth.x).collect()),
        (
            "sensor.p_b",
            reference.iter().map(|r| r.sensor.p_b).collect(),
        ),
    ] {
        let got = column_f64(&log, name, "log").unwrap();
        assert_eq!(got.len(), want.len(), "{name}");
        for (k, (g, w)) in got.iter().zip(&want).enumerate() {
            assert_eq!(
                g.to_bits(),
                w.to_bits(),
                "{name} differs at tick {k}: {g} vs {w}"
            );
        }
    }
    // The sidecar: the resolved rig, the versions that wrote the log, every layout, the start.
    let sidecar: toml::Table =
        toml::from_str(&std::fs::read_to_string(dir.join("run.toml")).unwrap()).unwrap();
    let run = sidecar["run"].as_table().unwrap();
    for crate_name in ["eha", "iceoryx2", "parquet"] {
        let version = run["versions"][crate_name].as_str().unwrap();
        assert!(version.contains('.'), "{crate_name} version {version:?}");
    }
    let sensor_layout = run["layouts"]["sensor"].as_str().unwrap();
    assert!(sensor_layout.contains("fingerprint"), "{sensor_layout}");
    assert!(run["start_unix_s"].as_float().unwrap() > 1.7e9);
    assert_eq!(
        sidecar["rig"]["reference"]["amplitude"].as_float(),
        Some(0.02)
    );
    assert!(w.shm_leftovers().is_empty(), "{:?}", w.shm_leftovers());
}

/// Every wait strategy answers: with `wait = "block"` the station's notification wakes the
/// controller, so each lockstep tick is answered well within a command timeout shorter than the
/// controller's idle wait (unwoken, it would miss about every other tick); `spin` never blocks.
#[test]
fn every_wait_strategy_is_answered() {
    let _one = exclusive();
    let w = World::new("wait");
    for wait in ["block", "spin"] {
        let o = w.up(
            wait,
            &[
                "--lockstep",
                "--duration",
                "0.2",
                "--set",
                &format!("process.controller.wait={wait}"),
                "--set",
                "station.lockstep_timeout=0.04",
                "--set",
                "viewer.mode=off",
            ],
        );
        let s = summary(&w.out(wait));
        assert_eq!(s["ticks"], 1000, "{wait}: {}", stderr(&o));
        // Only a machine stall over 40 ms makes a miss here.
        let misses = s["deadline_misses"].as_u64().unwrap();
        assert!(misses < 100, "{wait}: {misses} of 1000 ticks missed");
        assert_eq!(s["recorded_rows"], 1000, "{wait}");
    }
}

/// `eha up` for 2 s in real time starts, runs and stops cleanly, and counts its misses.
#[test]
fn realtime_run_starts_runs_and_stops() {
    let _one = exclusive();
    let w = World::new("realtime");
    let (o, dir) = untripped("realtime run", |k| {
        let run = format!("run{k}");
        (w.up(&run, &["--duration", "2"]), w.out(&run))
    });
    let s = summary(&dir);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(s["mode"], "realtime");
    assert_eq!(s["ticks"], 10_000);
    assert_eq!(s["recorded_rows"], 10_000);
    assert_eq!(s["seq_gaps"], 0);
    assert_eq!((&s["trips"], &s["warned"]), (&0.into(), &"none".into()));
    assert!(s["deadline_misses"].is_u64());
    assert!(s["rtt_ns"]["p50"].as_u64().unwrap() > 0);
    assert!(pids_with(&[&dir.display().to_string()]).is_empty());
    assert!(w.shm_leftovers().is_empty(), "{:?}", w.shm_leftovers());
}

/// The tick at which the station tripped and the last tick the controller answered.
fn trip_and_last_command(dir: &std::path::Path) -> (u64, u64) {
    let log = read_log(dir).unwrap();
    let seq = column_u64(&log, "sensor.seq", "log").unwrap();
    let cmd = column_u64(&log, "command.seq", "log").unwrap();
    let mut trip = None;
    for b in &log {
        let st = b
            .column_by_name("status.state")
            .unwrap()
            .as_any()
            .downcast_ref::<arrow::array::UInt32Array>()
            .unwrap()
            .clone();
        let sq = b
            .column_by_name("status.seq")
            .unwrap()
            .as_any()
            .downcast_ref::<arrow::array::UInt64Array>()
            .unwrap()
            .clone();
        for i in 0..st.len() {
            if arrow::array::Array::is_valid(&st, i)
                && st.value(i) == StationState::Tripped as u32
                && trip.is_none()
            {
                trip = Some(sq.value(i));
            }
        }
    }
    let last_cmd = seq
        .iter()
        .zip(&cmd)
        .filter(|(s, c)| s.is_some() && c.is_some())
        .map(|(s, _)| s.unwrap())
        .max()
        .unwrap();
    (trip.expect("the status shows a trip"), last_cmd)
}

/// kill -9 of the controller: the station trips within watchdog_misses + 1 ticks of the last
/// command (from the log's seq and status), and the default policy stops the rig.
#[test]
fn killed_controller_trips_the_station_and_stops_the_rig() {
    let _one = exclusive();
    let w = World::new("killctl");
    let o = w.up_killing(
        "run",
        &["--duration", "6"],
        "controller",
        after(Duration::from_millis(1500)),
    );
    let dir = w.out("run");
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("controller"), "{err}");
    let s = summary(&dir);
    assert_eq!(s["trips"], 1);
    assert!(
        s["ticks"].as_u64().unwrap() < 30_000,
        "the rig was stopped early"
    );
    let (trip, last) = trip_and_last_command(&dir);
    let watchdog = RigFile::load(&dir.join("rig.toml"), &[])
        .unwrap()
        .station
        .watchdog_misses as u64;
    assert!(
        trip > last && trip - last <= watchdog + 1,
        "trip at {trip}, last command {last}"
    );
    assert!(pids_with(&[&dir.display().to_string()]).is_empty());
}

/// kill -9 of the station: the rig stops and says why; the summary takes the run's length
/// from the log, and leaves what only the station knew (round trip, misses, trips) unknown
/// instead of reading its missing report as zeros.
#[test]
fn killed_station_stops_the_rig_and_its_numbers_are_unknown() {
    let _one = exclusive();
    let w = World::new("killst");
    let o = w.up_killing(
        "run",
        UNTIL_STOPPED,
        "plant",
        after(Duration::from_millis(300)),
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("the station stopped (killed by signal 9)"),
        "{err}"
    );
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("the station left no report"), "{out}");
    let s = summary(&w.out("run"));
    let ticks = s["ticks"].as_u64().unwrap();
    assert!(ticks > 0 && ticks < 3_000_000, "{s}");
    assert_eq!(s["recorded_rows"], ticks, "{s}");
    assert_eq!(s["seq_gaps"], 0, "{s}");
    for unknown in ["rtt_ns", "deadline_misses", "trips", "fault"] {
        assert!(s[unknown].is_null(), "{unknown}: {s}");
    }
}

/// kill -9 of the recorder: the rig stops and says why; the summary's recorded rows are those
/// of the log files the recorder closed, and the ticks after them are gaps; the file it was
/// writing is set aside, and the folder reads back and exports.
#[test]
fn killed_recorder_leaves_its_closed_files_counted() {
    let _one = exclusive();
    let w = World::new("killrec");
    let more = [
        "--set",
        "recorder.max_file_seconds=1",
        "--set",
        "recorder.batch_rows=100",
    ];
    let args = [UNTIL_STOPPED, &more[..]].concat();
    // Killed once it closed its first file and is writing the second (5000 rows each).
    let o = w.up_killing("run", &args, "recorder", |dir| {
        wait_for_file(&dir.join("log-00001.parquet"))
    });
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("stage recorder died (killed by signal 9)"),
        "{err}"
    );
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("the recorder left no report"), "{out}");
    let dir = w.out("run");
    // The file it was writing has no footer: set aside, so that the folder reads back whole.
    let s = summary(&dir);
    let aside = s["logs_set_aside"].as_array().cloned().unwrap_or_default();
    assert!(!aside.is_empty(), "{s}");
    for name in &aside {
        let name = name.as_str().unwrap();
        assert!(name.ends_with(".parquet.partial"), "{s}");
        assert!(dir.join(name).exists(), "{s}");
        assert!(out.contains(name), "{out}");
    }
    let readable: u64 = read_log(&dir)
        .unwrap()
        .iter()
        .map(|b| b.num_rows() as u64)
        .sum();
    let ticks = s["ticks"].as_u64().unwrap();
    assert!(readable > 0, "{s}");
    assert_eq!(s["recorded_rows"], readable, "{s}");
    assert_eq!(s["seq_gaps"], ticks - readable, "{s}");
    assert!(s["tracking_error_m"].is_null(), "{s}");
    let csv = w.export_csv(&dir, &dir.join("rows.csv"));
    assert_eq!(csv.lines().count() as u64, readable + 1);
}

/// With `on-failure`, the launcher restarts the controller and the run goes on to its end;
/// the station stays in its safe state (a trip latches). It trips on the launcher's word, not
/// by holding the dead controller's last command through the restart's backoff until its
/// watchdog runs out (here 200 ms, as long as the backoff).
#[test]
fn killed_controller_is_restarted_by_policy() {
    let _one = exclusive();
    let w = World::new("restart");
    let o = w.up_killing(
        "run",
        &[
            "--duration",
            "3",
            "--set",
            "process.controller.restart=on-failure",
            "--set",
            "station.watchdog_misses=1000",
        ],
        "controller",
        after(Duration::from_secs(1)),
    );
    let dir = w.out("run");
    let s = summary(&dir);
    assert_eq!(
        s["ticks"],
        15_000,
        "the run went on to its end: {}",
        stderr(&o)
    );
    assert_eq!(s["restarts"]["controller"], 1);
    assert_eq!(s["trips"], 1);
    assert_eq!(s["fault"], "controller-died", "{s}");
    assert_eq!(o.status.code(), Some(1));
    // The restarted controller answers again, so the last command is after the trip.
    let (trip, _) = trip_and_last_command(&dir);
    assert!(trip > 0);
}

/// After a kill -9 of every stage, `eha clean` removes what they left (and the rig's lock
/// files, which no one holds any more), and the next `eha up` starts cleanly.
#[test]
fn a_new_run_starts_after_every_stage_was_killed() {
    let _one = exclusive();
    let w = World::new("killall");
    let child = w.spawn_up("first", &["--duration", "6"]);
    let dir = w.out("first");
    let pids: Vec<i32> = ["recorder", "controller", "plant"]
        .iter()
        .map(|s| stage_pid(&dir, s))
        .collect();
    std::thread::sleep(Duration::from_millis(500));
    for p in pids {
        kill(p, libc::SIGKILL);
    }
    let o = child.wait_with_output().unwrap();
    assert_ne!(o.status.code(), Some(0));
    assert_eq!(w.locks().len(), 3, "{:?}", w.locks());
    let o = w.command().arg("clean").output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("removed 3 rig lock file(s)"), "{out}");
    assert!(w.locks().is_empty(), "{:?}", w.locks());
    let o = w.up("second", &["--lockstep", "--duration", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = summary(&w.out("second"));
    assert_eq!(s["recorded_rows"], 5_000);
    assert!(w.shm_leftovers().is_empty(), "{:?}", w.shm_leftovers());
}

/// kill -9 of the launcher: its stages are told by the kernel and stop gracefully, each with
/// its report, and the log closes readable. (The kernel may signal a stage more than once
/// while the launcher's threads die; a second SIGTERM would have ended the station and the
/// recorder on the spot.)
#[test]
fn a_killed_launchers_stages_stop_gracefully() {
    let _one = exclusive();
    let w = World::new("killlaunch");
    let child = w.spawn_up("run", &["--duration", "30"]);
    let dir = w.out("run");
    w.wait_running(&w.rig_id());
    std::thread::sleep(Duration::from_millis(500));
    kill(child.id() as i32, libc::SIGKILL);
    let _ = child.wait_with_output();
    let t0 = std::time::Instant::now();
    while !pids_with(&[&dir.display().to_string()]).is_empty() {
        assert!(t0.elapsed() < Duration::from_secs(20), "stages still run");
        std::thread::sleep(Duration::from_millis(50));
    }
    for report in ["station.json", "controller.json", "recorder.json"] {
        assert!(dir.join(report).exists(), "no {report}");
    }
    let recorder: serde_json::Value = report(&dir, "recorder.json");
    let rows: u64 = read_log(&dir)
        .unwrap()
        .iter()
        .map(|b| b.num_rows() as u64)
        .sum();
    assert!(rows > 0);
    assert_eq!(recorder["rows"], rows);
}

/// Bad rig files and flags: exit code 2, one line naming the key or flag, nothing started.
#[test]
fn bad_input_exits_2_with_one_line() {
    let w = World::new("badinput");
    let write = |name: &str, text: &str| {
        let p = w.dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    let unknown = write("unknown.toml", "[actuator]\nbore = 0.05\n");
    let wrong_type = write("type.toml", "[actuator]\na_p = \"large\"\n");
    let negative = write("negative.toml", "[actuator]\na_p = -1.235e-3\n");
    let missing = w.dir.join("missing.toml").display().to_string();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["up".into(), unknown.clone()], "bore"),
        (vec!["up".into(), wrong_type], "a_p"),
        (vec!["up".into(), negative.clone()], "actuator.a_p"),
        (vec!["up".into(), missing], "missing.toml"),
        (vec!["check".into(), unknown], "bore"),
        (vec!["up".into(), "--bogus".into()], "--bogus"),
        (
            vec!["up".into(), "--duration".into(), "soon".into()],
            "--duration",
        ),
        (
            vec![
                "up".into(),
                "--set".into(),
                "plant.friction.scale=-3".into(),
            ],
            "plant.friction.scale",
        ),
        (
            vec!["up".into(), "--set".into(), "controller.wobble=1".into()],
            "wobble",
        ),
        (vec!["up".into(), "--duration=-1".into()], "duration"),
        (
            vec!["up".into(), "--duration".into(), "-1".into()],
            "--duration -1: must be > 0 s",
        ),
        (
            vec!["plant".into(), "--duration".into(), "-1".into()],
            "--duration -1: must be > 0 s",
        ),
        (vec!["plant".into(), negative], "actuator.a_p"),
        (
            vec![
                "up".into(),
                "--set".into(),
                "controller.poles=[-300, -300]".into(),
            ],
            "expected three real poles [p1, p2, p3] or { real = p, pair_re = a, pair_im = b } (1/s) in `controller.poles`",
        ),
        (
            vec![
                "up".into(),
                "--set".into(),
                "controller.estimate.file=no-such-friction.toml".into(),
            ],
            "controller.estimate.file: ",
        ),
        (
            vec![
                "up".into(),
                "--set".into(),
                "process.plant.restart=on-failure".into(),
            ],
            "process.plant.restart",
        ),
        (
            vec!["up".into(), "--rig-id".into(), "lab/2".into()],
            "'lab/2' for '--rig-id <ID>': must be 1-64 characters of [A-Za-z0-9_-]",
        ),
        (
            vec!["status".into(), "--rig-id".into(), "../x".into()],
            "'../x' for '--rig-id <ID>'",
        ),
    ];
    for (args, needle) in cases {
        let mut cmd = w.command();
        cmd.args(&args);
        if !matches!(args[0].as_str(), "check" | "status") {
            cmd.arg("--out").arg(w.out("never"));
        }
        let o = cmd.output().unwrap();
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?} should name {needle}: {err}");
    }
    // Outside the repository the default rig is not there, and the line says where it is
    // looked for.
    let o = w.command().current_dir(&w.dir).arg("up").output().unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains("launch/emulator.toml") && err.contains("relative to the repository root"),
        "{err}"
    );
    assert!(!w.out("never").join("summary.json").exists());
    assert!(w.shm_leftovers().is_empty(), "{:?}", w.shm_leftovers());
}

/// Ctrl-C on `eha up`: the station goes to its safe state first, the recorder drains and
/// closes its files last, every tick is in a readable log, and nothing failed. While it runs,
/// a second `eha up` of the same rig id is refused before it starts anything (its stages
/// would have joined the running rig's topics), and so are a station and a controller of the
/// id started by hand (a second clock master, a second law answering the same ticks).
#[test]
fn sigint_is_a_graceful_stop() {
    let _one = exclusive();
    let w = World::new("sigint");
    // Lockstep: the stop is what this test is about, and a lockstep run has no stall to trip on.
    let child = w.spawn_up("run", UNTIL_STOPPED);
    let dir = w.out("run");
    w.wait_running(&w.rig_id());
    let second = w.up("second", &["--duration", "1"]);
    assert_eq!(second.status.code(), Some(1), "{}", stderr(&second));
    let why = stderr(&second);
    assert!(
        why.contains(&format!("rig `{}` is already running", w.rig_id()))
            && why.contains(&format!("pid {}", child.id())),
        "{why}"
    );
    assert!(!w.out("second").exists());
    for (stage, role) in [("plant", "station"), ("controller", "controller")] {
        let out = w.out(stage);
        let o = w
            .command()
            .args([stage, "--rig-id", &w.rig_id(), "--duration", "1", "--out"])
            .arg(&out)
            .output()
            .unwrap();
        let why = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{stage}: {why}");
        assert!(
            why.contains(&format!("rig `{}` already has a {role} (pid ", w.rig_id())),
            "{stage}: {why}"
        );
        assert!(!out.exists(), "{stage} wrote its report");
    }
    std::thread::sleep(Duration::from_millis(1000));
    kill(child.id() as i32, libc::SIGINT);
    let o = child.wait_with_output().unwrap();
    let s = summary(&dir);
    let ticks = s["ticks"].as_u64().unwrap();
    assert!(ticks > 0 && ticks < 3_000_000, "{ticks}");
    assert_eq!(s["recorded_rows"], ticks);
    assert_eq!(s["seq_gaps"], 0);
    assert_eq!(s["trips"], 0);
    assert!(o.status.success(), "{}", stderr(&o));
    let log = read_log(&dir).unwrap();
    let states = column_u64(&log, "status.seq", "log").unwrap();
    assert!(
        states.iter().flatten().any(|&s| s + 1 == ticks),
        "a final status"
    );
    assert!(pids_with(&[&dir.display().to_string()]).is_empty());
}

/// A recorder stopped by SIGSTOP in lockstep: the loop waits for it (no row is dropped).
/// Ctrl-C then still stops the rig in order and loses no row: the launcher wakes the recorder
/// as it stops the rig, the station's and the controller's last blocks wait for its room, and
/// the recorder drains and closes its log. Left stopped past the lossless patience, the run
/// stops by itself and names the stall; the blocks the station was sending then are lost,
/// and counted.
/// (A signal on a loop that waited ended iceoryx2's wait with an error, killing the stage; a
/// stopped recorder never saw the launcher's SIGTERM; and each send waited 5 s again.)
#[test]
fn a_stopped_recorder_pauses_lockstep_and_loses_no_row() {
    let _one = exclusive();
    let w = World::new("sigstop");
    for (run, stop_with_sigint) in [("sigint", true), ("stall", false)] {
        let child = w.spawn_up(run, UNTIL_STOPPED);
        let dir = w.out(run);
        let recorder = stage_pid(&dir, "recorder");
        w.wait_running(&w.rig_id());
        kill(recorder, libc::SIGSTOP);
        if stop_with_sigint {
            // `eha status` tells a suspended stage from a running one.
            let row = format!("recorder {recorder} stopped");
            let t0 = std::time::Instant::now();
            loop {
                let o = w
                    .command()
                    .args(["status", "--rig-id", &w.rig_id()])
                    .output()
                    .unwrap();
                let text = String::from_utf8_lossy(&o.stdout).into_owned();
                let rows: Vec<String> = text
                    .lines()
                    .map(|l| l.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
                    .collect();
                if rows.contains(&row) {
                    break;
                }
                assert!(
                    t0.elapsed() < Duration::from_secs(10),
                    "{text}{}",
                    stderr(&o)
                );
                std::thread::sleep(Duration::from_millis(20));
            }
            // Long enough for iceoryx2's wait for room to reach its sleeping phase.
            std::thread::sleep(Duration::from_millis(1500));
            kill(child.id() as i32, libc::SIGINT);
        }
        let o = child.wait_with_output().unwrap();
        let err = stderr(&o);
        if stop_with_sigint {
            assert!(o.status.success(), "{err}");
        } else {
            assert_eq!(o.status.code(), Some(1), "{err}");
            let stall = format!("node eha-{}-recorder made no room in its queue", w.rig_id());
            assert!(err.contains(&stall), "{err}");
        }
        for report in ["station.json", "controller.json", "recorder.json"] {
            assert!(dir.join(report).exists(), "{run}: no {report}: {err}");
        }
        let s = summary(&dir);
        let ticks = s["ticks"].as_u64().unwrap();
        assert!(ticks > 0, "{s}");
        if stop_with_sigint {
            assert_eq!(s["recorded_rows"], ticks, "{run}: {s}");
            assert_eq!(s["seq_gaps"], 0, "{run}: {s}");
        } else {
            // The block in flight at the stall and those the station still held.
            let rows = s["recorded_rows"].as_u64().unwrap();
            assert_eq!(rows + s["seq_gaps"].as_u64().unwrap(), ticks, "{run}: {s}");
            assert!(ticks - rows <= 2 * eha_msg::BLOCK as u64, "{run}: {s}");
        }
    }
}

/// Two `eha up` of one rig id started in the same instant: one runs the rig (every tick
/// recorded, nothing of the other in its log) and the other is refused before it creates
/// anything. Both find the id's station and controller free at that instant; only the
/// launcher's lock tells them apart.
#[test]
fn two_rigs_of_one_id_started_at_once_run_one() {
    let _one = exclusive();
    let w = World::new("twin");
    for round in 0..3 {
        let (a, b) = (format!("a{round}"), format!("b{round}"));
        let args = ["--lockstep", "--duration", "1", "--set", "viewer.mode=off"];
        let first = w.spawn_up(&a, &args);
        let second = w.spawn_up(&b, &args);
        let outs = [
            (&a, first.wait_with_output().unwrap()),
            (&b, second.wait_with_output().unwrap()),
        ];
        let codes: Vec<_> = outs.iter().map(|(_, o)| o.status.code()).collect();
        let Some(ran) = outs.iter().position(|(_, o)| o.status.success()) else {
            panic!(
                "round {round}: neither ran: {codes:?}: {}",
                stderr(&outs[0].1)
            );
        };
        let (refused, o) = &outs[1 - ran];
        let why = stderr(o);
        assert_eq!(o.status.code(), Some(1), "round {round}: {codes:?}: {why}");
        assert!(
            why.contains(&format!("rig `{}` is already running", w.rig_id())),
            "{why}"
        );
        assert!(
            !w.out(refused).exists(),
            "round {round}: the refused run made its folder"
        );
        let s = summary(&w.out(outs[ran].0));
        assert_eq!(s["ticks"], 5000, "{s}");
        assert_eq!(s["recorded_rows"], 5000, "{s}");
        assert_eq!(s["seq_gaps"], 0, "{s}");
    }
    assert!(w.shm_leftovers().is_empty(), "{:?}", w.shm_leftovers());
}

/// Rotation by size and CSV export: the same rows, the log's column names, exact numbers.
#[test]
fn logs_rotate_and_export_to_csv_and_mcap() {
    let _one = exclusive();
    let w = World::new("rotate");
    let o = w.up(
        "run",
        &[
            "--lockstep",
            "--duration",
            "2",
            "--set",
            "recorder.max_file_bytes=400000",
            "--set",
            "recorder.batch_rows=1000",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let dir = w.out("run");
    let files = eha_log::log_files(&dir).unwrap();
    assert!(files.len() > 2, "{files:?}");
    let log = read_log(&dir).unwrap();
    let x = column_f64(&log, "sensor.x", "log").unwrap();
    assert_eq!(x.len(), 10_000);
    let text = w.export_csv(&dir, &w.dir.join("run.csv"));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[0], "sensor.seq");
    let col = header.iter().position(|h| *h == "sensor.x").unwrap();
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 10_000);
    for (k, row) in rows.iter().enumerate().step_by(997) {
        let v: f64 = row.split(',').nth(col).unwrap().parse().unwrap();
        assert_eq!(v.to_bits(), x[k].to_bits(), "row {k}");
    }
    assert!(header.contains(&"telemetry.e") && header.contains(&"truth.f_friction"));
    mcap_reads_back_as_the_log(&w, &dir, &log);
}

/// The run as MCAP, read back with the mcap crate: a channel per topic with a JSON Schema,
/// every row's message of the per-tick topics, log times in order and equal to sensor.t_ns,
/// a few columns equal to the Parquet log's bit for bit, and the sidecar as metadata.
fn mcap_reads_back_as_the_log(w: &World, dir: &Path, log: &[arrow::array::RecordBatch]) {
    let file = w.dir.join("run.mcap");
    let o = w
        .command()
        .args(["log", "export"])
        .arg(dir)
        .arg("--mcap")
        .arg(&file)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let bytes = std::fs::read(&file).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let mut topics: Vec<String> = summary.channels.values().map(|c| c.topic.clone()).collect();
    topics.sort();
    assert_eq!(
        topics,
        [
            "command",
            "sensor",
            "status",
            "telemetry",
            "truth",
            "tuning"
        ]
    );
    for c in summary.channels.values() {
        let schema = c.schema.as_ref().expect("a schema");
        assert_eq!(
            (schema.encoding.as_str(), c.message_encoding.as_str()),
            ("jsonschema", "json")
        );
        let s: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        assert_eq!(s["type"], "object", "{}", c.topic);
    }
    let t_ns = column_u64(log, "sensor.t_ns", "log").unwrap();
    let columns = [("sensor", "x"), ("command", "i_v"), ("telemetry", "e")];
    let logged: Vec<Vec<f64>> = columns
        .iter()
        .map(|(t, f)| column_f64(log, &format!("{t}.{f}"), "log").unwrap())
        .collect();
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut last = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let k = seen.entry(m.channel.topic.clone()).or_insert(0);
        assert!(
            m.log_time >= last,
            "log times out of order at {}",
            m.log_time
        );
        last = m.log_time;
        let body: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        if let Some(c) = columns.iter().position(|(t, _)| *t == m.channel.topic) {
            assert_eq!(
                Some(m.log_time),
                t_ns[*k],
                "{} message {k}",
                m.channel.topic
            );
            let v = body[columns[c].1].as_f64().unwrap();
            assert_eq!(
                v.to_bits(),
                logged[c][*k].to_bits(),
                "{} row {k}",
                m.channel.topic
            );
        }
        *k += 1;
    }
    for topic in ["sensor", "command", "telemetry", "truth"] {
        assert_eq!(seen[topic], 10_000, "{topic}");
    }
    let meta: Vec<_> = summary
        .metadata_indexes
        .iter()
        .map(|i| mcap::read::metadata(&bytes, i).unwrap())
        .collect();
    let run = meta
        .iter()
        .find(|m| m.name == "run")
        .expect("the run's metadata");
    assert!(
        run.metadata.contains_key("versions.eha") && run.metadata.contains_key("layouts.sensor")
    );
    let rig = meta.iter().find(|m| m.name == "rig").expect("the rig file");
    assert!(
        rig.metadata["toml"].contains("[actuator]"),
        "{:?}",
        rig.metadata
    );
}

/// Every subcommand, given a wrong flag, a file that is not there (those that read one) and a
/// value out of range, ends with one line that names what is wrong, exit 2, and starts
/// nothing.
#[test]
fn every_subcommand_refuses_bad_input_in_one_line() {
    let w = World::new("badtable");
    let missing = w.dir.join("no-such.toml").display().to_string();
    let no_run = w.dir.join("no-such-run").display().to_string();
    let out = w.out("never").display().to_string();
    type Case<'a> = (&'a str, Option<Vec<&'a str>>, Vec<&'a str>, &'a str);
    // (subcommand, with a missing input, with a value out of range, what that value names)
    let subcommands: Vec<Case> = vec![
        (
            "up",
            Some(vec!["up", &missing]),
            vec!["up", "--duration", "-1"],
            "--duration -1",
        ),
        (
            "check",
            Some(vec!["check", &missing]),
            vec!["check", "--set", "rig.ts=-1"],
            "rig.ts",
        ),
        (
            "study",
            Some(vec!["study", &missing]),
            vec!["study", "--duration", "-1", "--out", &out],
            "--duration -1",
        ),
        (
            "friction-id fit",
            Some(vec!["friction-id", "fit", &no_run]),
            vec![
                "friction-id",
                "fit",
                "launch/emulator.toml",
                "--v-min",
                "-1",
            ],
            "--v-min -1",
        ),
        (
            "log export",
            Some(vec!["log", "export", &no_run, "--csv", &out]),
            vec!["log", "export", &no_run],
            "--csv",
        ),
        (
            "viewer",
            Some(vec!["viewer", &missing]),
            vec!["viewer", "--rate", "-5", "--out", &out],
            "--rate -5",
        ),
        (
            "plant",
            Some(vec!["plant", &missing]),
            vec!["plant", "--duration", "-1", "--out", &out],
            "--duration -1",
        ),
        (
            "io",
            Some(vec!["io", &missing]),
            vec!["io", "--duration", "-1", "--out", &out],
            "--duration -1",
        ),
        (
            "controller",
            Some(vec!["controller", &missing]),
            vec!["controller", "--set", "controller.estimate.gamma=-5"],
            "controller.estimate.gamma",
        ),
        (
            "recorder",
            Some(vec!["recorder", &missing]),
            vec!["recorder", "--set", "recorder.batch_rows=1", "--out", &out],
            "recorder.batch_rows",
        ),
        (
            "reset",
            Some(vec!["reset", &missing]),
            vec!["reset", "--set", "station.watchdog_misses=0"],
            "station.watchdog_misses",
        ),
        ("set", None, vec!["set", "--rig-id", "../x", "a=1"], "../x"),
        ("get", None, vec!["get", "--rig-id", "../x"], "../x"),
        ("status", None, vec!["status", "--rig-id", "../x"], "../x"),
        ("clean", None, vec!["clean", &missing], "no-such.toml"),
        (
            "bench loop",
            Some(vec!["bench", "loop", "--controller", &missing]),
            vec!["bench", "loop", "--rate", "0"],
            "--rate 0",
        ),
        (
            "bench viewer",
            Some(vec!["bench", "viewer", "--rig", &missing]),
            vec!["bench", "viewer", "--runs", "0"],
            "--runs 0",
        ),
        (
            "bench udp",
            None,
            vec!["bench", "udp", "--seconds", "0"],
            "--seconds 0",
        ),
        (
            "bench soak",
            None,
            vec!["bench", "soak", "--minutes", "-1"],
            "--minutes -1",
        ),
    ];
    for (name, with_missing, out_of_range, names) in &subcommands {
        let mut wrong_flag: Vec<&str> = name.split(' ').collect();
        wrong_flag.push("--bogus");
        let mut cases = vec![(wrong_flag, "--bogus"), (out_of_range.clone(), *names)];
        if let Some(args) = with_missing {
            let file = if args.contains(&missing.as_str()) {
                "no-such.toml"
            } else {
                "no-such-run"
            };
            cases.push((args.clone(), file));
        }
        for (args, needle) in cases {
            let o = w.command().args(&args).output().unwrap();
            let err = stderr(&o);
            assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
            assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
            assert!(err.contains(needle), "{args:?} should name {needle}: {err}");
        }
    }
    assert!(!w.out("never").exists());
    assert!(w.shm_leftovers().is_empty(), "{:?}", w.shm_leftovers());
}
