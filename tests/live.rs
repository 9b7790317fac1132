//! A running rig from outside: live tuning (`eha set`, `eha get`), `eha status`, real-time
//! settings, and the faults a lab must survive (a stage killed, a full disk, a second rig).

mod common;

use std::path::Path;
use std::time::Duration;

use common::*;
use eha_log::{column_f64, column_u64, read_log};

fn ok(o: &std::process::Output) -> String {
    assert!(o.status.success(), "{}", stderr(o));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// `eha get`, `eha set` and `eha status` on a running rig: a change is validated, applied at
/// a tick and acknowledged with it, recorded in the log; a bad one is refused with its reason
/// (exit 2) and changes nothing.
#[test]
fn a_running_rig_is_tuned_and_watched() {
    let _one = exclusive();
    let w = World::new("tune");
    // Pinned to the machine's last CPU: the controller validates its rig file again after
    // pinning itself (and at every `eha set`), and must still accept that CPU.
    let last_cpu = std::thread::available_parallelism().map_or(1, |n| n.get()) - 1;
    let cpus = format!("process.controller.cpus=[{last_cpu}]");
    let ((o, tick), dir) = untripped("tuned run", |k| {
        let run = format!("run{k}");
        let child = w.spawn_up(
            &run,
            &[
                "--duration",
                "4",
                "--set",
                "viewer.mode=off",
                "--set",
                "process.controller.prefault_stack_kib=256",
                "--set",
                &cpus,
            ],
        );
        let tick = tune_and_watch(&w);
        ((child.wait_with_output().unwrap(), tick), w.out(&run))
    });
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}{out}", stderr(&o));
    // The real-time settings were applied and said so.
    assert!(
        out.contains("controller: real-time setting applied: 256 KiB of stack prefaulted"),
        "{out}"
    );
    assert!(
        out.contains(&format!(
            "controller: real-time setting applied: CPUs [{last_cpu}]"
        )),
        "{out}"
    );
    let log = read_log(&dir).unwrap();
    let seq = column_u64(&log, "tuning.seq", "log").unwrap();
    let gamma = column_f64(&log, "tuning.gamma", "log").unwrap();
    let p_gain = column_f64(&log, "tuning.p_gain", "log").unwrap();
    let changes: Vec<(u64, f64, f64)> = seq
        .iter()
        .zip(&gamma)
        .zip(&p_gain)
        .filter_map(|((s, g), p)| Some(((*s)?, *g, *p)))
        .collect();
    assert_eq!(changes, vec![(0, 500.0, 2.0), (tick, 50.0, 3.0)]);
}

/// `eha get`, `eha set` (good and bad) and `eha status` against the running rig of `w`;
/// returns the tick the good change took effect at.
fn tune_and_watch(w: &World) -> u64 {
    w.wait_running(&w.rig_id());
    std::thread::sleep(Duration::from_millis(500));
    let live = |args: &[&str]| {
        w.command()
            .args(args)
            .args(["--rig-id", &w.rig_id()])
            .output()
            .unwrap()
    };
    let got = ok(&live(&["get"]));
    assert!(got.contains("controller.estimate.gamma = 500.0"), "{got}");

    let set = ok(&live(&[
        "set",
        "controller.estimate.gamma=50",
        "controller.p_gain=3",
    ]));
    let tick: u64 = set
        .split("applied from tick ")
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no tick in {set}"));
    assert!(set.contains("controller.estimate.gamma = 50.0"), "{set}");

    for (bad, why) in [
        ("controller.estimate.gamma=-5", "controller.estimate.gamma"),
        ("rig.ts=0.001", "cannot be changed on a running rig"),
        ("controller.estimate.mode=\"magic\"", "magic"),
    ] {
        let o = live(&["set", bad]);
        assert_eq!(o.status.code(), Some(2), "{bad}: {}", stderr(&o));
        assert!(stderr(&o).contains(why), "{bad}: {}", stderr(&o));
        assert!(stderr(&o).contains("nothing changed"), "{}", stderr(&o));
        assert!(!stderr(&o).contains("--set"), "{}", stderr(&o));
    }
    let got = ok(&live(&["get"]));
    assert!(got.contains("controller.estimate.gamma = 50.0"), "{got}");

    let status = ok(&live(&["status"]));
    for needle in [
        "controller",
        "station",
        "recorder",
        "running",
        "ticks/s",
        "p99",
    ] {
        assert!(status.contains(needle), "{needle}: {status}");
    }

    tick
}

/// Wrong flags and missing rigs: one line, exit code 2 (usage) or 1 (nothing runs).
#[test]
fn live_tools_refuse_bad_input_in_one_line() {
    let w = World::new("livebad");
    for (args, code, needle) in [
        (vec!["set"], 2, "KEY=VALUE"),
        (
            vec!["set", "--rig-id", "x", "gamma"],
            2,
            "expected KEY=VALUE",
        ),
        (vec!["status", "--bogus"], 2, "--bogus"),
        (vec!["get", "--rig-id"], 2, "--rig-id"),
        (
            vec!["get", "--rig-id", "nobody-here"],
            1,
            "no controller runs",
        ),
        (vec!["status", "--rig-id", "nobody-here"], 1, "no rig runs"),
        (
            vec!["up", "--set", "process.controller.sched_fifo=120"],
            2,
            "process.controller.sched_fifo",
        ),
        (vec!["up", "--set", "process.viewer.cpus=[4096]"], 2, "cpus"),
        (vec!["bench", "soak", "--minutes", "-1"], 2, "minutes"),
    ] {
        let o = w.command().args(&args).output().unwrap();
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(code), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?} should name {needle}: {err}");
    }
}

/// `eha up` with `args`, a recorder restarted `on-failure` that closes a file every 2000 rows,
/// and no viewer; the recorder is killed once its first file is closed (the second exists:
/// files open at a batch), however far behind the loop a debug build's recorder runs.
fn kill_restarted_recorder(w: &World, args: &[&str]) -> std::process::Output {
    let ours = [
        "--set",
        "viewer.mode=off",
        "--set",
        "process.recorder.restart=on-failure",
        "--set",
        "recorder.batch_rows=1024",
        "--set",
        "recorder.max_file_seconds=0.4",
    ];
    w.up_killing("run", &[args, &ours[..]].concat(), "recorder", |dir| {
        wait_for_file(&dir.join("log-00001.parquet"))
    })
}

/// kill -9 of the recorder under `on-failure`: the restarted recorder continues in a new file,
/// and the rows of the files closed before stay readable (a file closes every
/// `max_file_seconds`; the one open at the kill is lost); the run goes on to its end.
#[test]
fn a_killed_recorder_restarts_into_a_new_file() {
    let _one = exclusive();
    let w = World::new("killrec");
    let o = kill_restarted_recorder(&w, &["--duration", "5"]);
    let dir = w.out("run");
    // A stage died: the run says so, but it ran to its end.
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("stage recorder died"), "{}", stderr(&o));
    let s = summary(&dir);
    assert_eq!(s["ticks"], 25_000);
    assert_eq!(s["restarts"]["recorder"], 1);
    let files = eha_log::log_files(&dir).unwrap();
    assert!(files.len() >= 3, "{files:?}");
    // The file open at the kill (if one was: files open lazily at a batch) has no footer: set
    // aside by the new recorder, so that the run folder reads back as a whole.
    let partial = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .ends_with(".parquet.partial")
        })
        .count();
    assert!(partial <= 1, "{partial}");
    // Every file reads back; the first holds rows from tick 0, the last the end of the run.
    let first = eha_log::read_file(&files[0]).unwrap();
    let last = eha_log::read_file(files.last().unwrap()).unwrap();
    let seq_first = column_u64(&first, "sensor.seq", "first").unwrap();
    let seq_last = column_u64(&last, "sensor.seq", "last").unwrap();
    assert_eq!(seq_first[0], Some(0), "{files:?}");
    assert!(seq_last.iter().flatten().any(|s| *s >= 24_000));
    // The new recorder joined a running loop: its first row is a tick it has whole (it
    // subscribes to `sensor` last and starts at its first sensor sample).
    let recorder: serde_json::Value = report(&dir, "recorder.json");
    let start = recorder["first_seq"].as_u64().unwrap();
    let log = read_log(&dir).unwrap();
    let seq = column_u64(&log, "sensor.seq", "log").unwrap();
    let row = seq.iter().position(|q| *q == Some(start)).unwrap();
    for name in ["command.seq", "telemetry.seq", "truth.seq"] {
        let got = column_u64(&log, name, "log").unwrap()[row];
        assert_eq!(
            got,
            Some(start),
            "{name} of the new recorder's first row {start}"
        );
    }
    // The summary counts the rows of every readable file, not only those of the last
    // recorder (whose own report starts at its first row).
    let readable: u64 = read_log(&dir)
        .unwrap()
        .iter()
        .map(|b| b.num_rows() as u64)
        .sum();
    assert_eq!(s["recorded_rows"], readable, "{s}");
    assert_eq!(s["seq_gaps"], 25_000 - readable, "{s}");
    let aside = s["logs_set_aside"].as_array().map_or(0, Vec::len);
    assert_eq!(aside, partial, "{s}");
    assert!(s["tracking_error_m"].is_null(), "{s}");
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("the recorder was restarted"), "{out}");
}

/// kill -9 of the recorder under `on-failure` in lockstep: the launcher holds the run until the
/// new recorder is subscribed, so the log lacks only the rows the killed one held (its queue,
/// its batch, its open file): one gap, and every row after it whole.
#[test]
fn a_killed_recorder_holds_lockstep_until_its_successor_reads() {
    let _one = exclusive();
    let w = World::new("killreclock");
    let ticks = 100_000u64;
    let o = kill_restarted_recorder(&w, &["--lockstep", "--duration", "20"]);
    let dir = w.out("run");
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let s = summary(&dir);
    assert_eq!(s["ticks"], ticks, "{s}");
    assert_eq!(s["restarts"]["recorder"], 1, "{s}");
    let station = report(&dir, "station.json");
    assert!(station["paused_s"].as_f64().unwrap() > 0.0, "{station}");
    assert_eq!(s["paused_s"], station["paused_s"], "{s}");
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("lockstep held for it"), "{out}");

    let log = read_log(&dir).unwrap();
    let col = |name: &str| column_u64(&log, name, "log").unwrap();
    let seq: Vec<u64> = col("sensor.seq").into_iter().map(Option::unwrap).collect();
    assert_eq!(seq[0], 0);
    assert_eq!(*seq.last().unwrap(), ticks - 1);
    let gaps: Vec<(u64, u64)> = seq
        .windows(2)
        .filter(|p| p[1] != p[0] + 1)
        .map(|p| (p[0], p[1]))
        .collect();
    assert!(gaps.len() <= 1, "{gaps:?}");
    assert_eq!(s["seq_gaps"], ticks - seq.len() as u64, "{s}");
    // From the successor's first row on, every topic of every tick is there.
    let first = gaps.first().map_or(0, |&(_, b)| b);
    let from = seq.iter().position(|&q| q == first).unwrap();
    for name in ["command.seq", "telemetry.seq", "truth.seq"] {
        let column = col(name);
        let whole = column[from..]
            .iter()
            .zip(&seq[from..])
            .all(|(c, q)| *c == Some(*q));
        assert!(whole, "{name}: rows from {first} lack it");
    }
    let recorder: serde_json::Value = report(&dir, "recorder.json");
    assert_eq!(recorder["first_seq"], first, "{recorder}");
}

/// A recorder waiting out a long restart backoff in lockstep: `eha status` shows it restarting
/// and the run held, and a stop then ends the run in order (the launcher used to sleep
/// through the backoff, deaf to the stop, and `eha status` found no rig).
#[test]
fn a_stop_during_a_restart_backoff_ends_the_run() {
    let _one = exclusive();
    let w = World::new("backoff");
    // A failed test must not leave this rig waiting out its hour.
    let mut up = Launched(w.spawn_up(
        "run",
        &[
            "--lockstep",
            "--duration",
            "100000",
            "--set",
            "viewer.mode=off",
            "--set",
            "process.recorder.restart=on-failure",
            "--set",
            "process.recorder.backoff=3600",
        ],
    ));
    let dir = w.out("run");
    let recorder = stage_pid(&dir, "recorder");
    w.wait_running(&w.rig_id());
    kill(recorder, libc::SIGKILL);
    w.wait_status(
        &w.rig_id(),
        "held while its recorder restarts",
        Duration::from_secs(60),
    );
    // Not the hour of the backoff: a stop takes seconds.
    let (status, err) = up.stop();
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(err.contains("stage recorder died"), "{err}");
    let s = summary(&dir);
    assert_eq!(s["restarts"]["recorder"], 0, "{s}");
    let station = report(&dir, "station.json");
    assert_eq!(station["stopped_by_signal"], true, "{station}");
    // The hold until the stop counts.
    assert!(station["paused_s"].as_f64().unwrap() > 0.0, "{station}");
}

/// `eha reset` while the controller is down (waiting out its restart): refused in one line
/// that says why, exit 1, and the station stays in its safe state.
#[test]
fn a_reset_without_a_controller_is_refused_with_the_reason() {
    let _one = exclusive();
    let w = World::new("resetalone");
    let mut up = Launched(w.spawn_up(
        "run",
        &[
            "--duration",
            "600",
            "--set",
            "viewer.mode=off",
            "--set",
            "process.controller.restart=on-failure",
            "--set",
            "process.controller.backoff=3600",
        ],
    ));
    let dir = w.out("run");
    let controller = stage_pid(&dir, "controller");
    w.wait_running(&w.rig_id());
    kill(controller, libc::SIGKILL);
    w.wait_status(&w.rig_id(), "station tripped", Duration::from_secs(60));
    let o = w
        .command()
        .args(["reset", "--rig-id", &w.rig_id()])
        .output()
        .unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("no controller is connected"), "{err}");
    w.wait_status(&w.rig_id(), "station tripped", Duration::from_secs(60));
    let (status, err) = up.stop();
    assert_eq!(status.code(), Some(1), "{err}");
    let s = summary(&dir);
    assert_eq!(s["trips"], 1, "{s}");
}

/// kill -9 of the viewer: the loop runs on to its end with every tick recorded. (Trips are not
/// checked: on a shared VM a stall of the test build past the 50 ms watchdog is not the
/// viewer's doing.)
#[test]
fn a_killed_viewer_does_not_disturb_the_loop() {
    let _one = exclusive();
    let w = World::new("killview");
    let o = w.up_killing(
        "run",
        &["--duration", "3", "--set", "viewer.mode=save"],
        "viewer",
        after(Duration::from_secs(1)),
    );
    let dir = w.out("run");
    assert!(stderr(&o).contains("stage viewer died"), "{}", stderr(&o));
    let s = summary(&dir);
    assert_eq!(s["ticks"], 15_000);
    assert_eq!(s["seq_gaps"], 0);
    assert_eq!(s["recorded_rows"], 15_000);
}

/// kill -9 of the station: the controller gets no more samples and sends no more commands,
/// and the launcher stops the rig.
#[test]
fn a_killed_station_stops_the_rig() {
    let _one = exclusive();
    let w = World::new("killstation");
    let o = w.up_killing(
        "run",
        &["--duration", "10", "--set", "viewer.mode=off"],
        "plant",
        after(Duration::from_secs(1)),
    );
    let dir = w.out("run");
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("the station stopped"), "{}", stderr(&o));
    assert!(pids_with(&[&dir.display().to_string()]).is_empty());
    // The last command answers a sample the station published before it died.
    let log = read_log(&dir).unwrap();
    let sensor = column_u64(&log, "sensor.seq", "log").unwrap();
    let command = column_u64(&log, "command.seq", "log").unwrap();
    let last_sensor = sensor.iter().flatten().max().copied().unwrap();
    let last_command = command.iter().flatten().max().copied().unwrap();
    assert!(last_command <= last_sensor);
    assert!(last_sensor < 50_000);
}

/// Two rigs with different ids on one machine, at the same time, in lockstep: each gives the
/// numbers it gives alone.
#[test]
fn two_rigs_run_side_by_side() {
    let _one = exclusive();
    let w = World::new("twins");
    let up = |run: &str, id: &str, gamma: &str| {
        w.command()
            .args([
                "up",
                "launch/emulator.toml",
                "--lockstep",
                "--duration",
                "1",
            ])
            .args(["--set", "viewer.mode=off", "--set", gamma])
            .arg("--out")
            .arg(w.out(run))
            .args(["--rig-id", id])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (format!("{}-a", w.rig_id()), format!("{}-b", w.rig_id()));
    let alone = up("alone", &a, "controller.estimate.gamma=50")
        .wait_with_output()
        .unwrap();
    ok(&alone);
    let first = up("first", &a, "controller.estimate.gamma=50");
    let second = up("second", &b, "controller.estimate.gamma=5000");
    ok(&first.wait_with_output().unwrap());
    ok(&second.wait_with_output().unwrap());
    let peak = |run: &str| {
        summary(&w.out(run))["tracking_error_m"]["peak"]
            .as_f64()
            .unwrap()
    };
    assert_eq!(peak("first"), peak("alone"));
    assert_ne!(
        peak("second"),
        peak("first"),
        "the rigs kept their own settings"
    );
    for run in ["first", "second"] {
        assert_eq!(summary(&w.out(run))["recorded_rows"], 5_000);
    }
}

/// A small tmpfs as the run folder, so that the disk really fills; `None` where this user
/// may not mount one (the recorder's unit test fills a simulated disk without root).
struct SmallDisk(std::path::PathBuf);

impl SmallDisk {
    fn mount(dir: &Path, kib: u32) -> Option<Self> {
        std::fs::create_dir_all(dir).unwrap();
        let o = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
            .arg(dir)
            .output()
            .ok()?;
        if !o.status.success() {
            eprintln!(
                "not run: mounting a {kib} KiB tmpfs needs root here ({})",
                String::from_utf8_lossy(&o.stderr).trim()
            );
            return None;
        }
        Some(Self(dir.to_path_buf()))
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).output();
    }
}

/// The disk fills while the rig records: with `on_error = "continue"` the rig runs to its end
/// and says the log is incomplete; with `stop` the rig stops (station safe first). Either way
/// the files closed before the fault read back (the one that was open, without its footer, is
/// removed).
#[test]
fn a_full_disk_is_reported_and_the_closed_files_stay_readable() {
    let _one = exclusive();
    let w = World::new("diskfull");
    for (policy, seconds) in [("continue", "4"), ("stop", "8")] {
        let Some(disk) = SmallDisk::mount(&w.out(policy), 640) else {
            return;
        };
        let dir = disk.0.join("run");
        let o = w
            .command()
            .args(["up", "launch/emulator.toml", "--duration", seconds])
            .args(["--set", "viewer.mode=off"])
            .args(["--set", "recorder.max_file_bytes=65536"])
            .args(["--set", "recorder.batch_rows=1024"])
            .args(["--set", &format!("recorder.on_error={policy}")])
            .arg("--out")
            .arg(&dir)
            .args(["--rig-id", &format!("{}-{policy}", w.rig_id())])
            .args(SLACK)
            .output()
            .unwrap();
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{policy}: {err}");
        let files = eha_log::log_files(&dir).unwrap();
        assert!(files.len() >= 2, "{policy}: {files:?}");
        for f in &files {
            eha_log::read_file(f).unwrap_or_else(|e| panic!("{policy}: {e}"));
        }
        if policy == "continue" {
            assert!(err.contains("the log is incomplete"), "{err}");
            let s = summary(&dir);
            assert_eq!(s["ticks"], 20_000);
            let fault = s["recorder_fault"].as_str().unwrap();
            assert!(fault.contains("No space"), "{s}");
            assert!(fault.contains("was removed"), "{s}");
        } else {
            assert!(err.contains("stage recorder died"), "{err}");
            if let Ok(text) = std::fs::read_to_string(dir.join("summary.json")) {
                let s: serde_json::Value = serde_json::from_str(&text).unwrap();
                assert!(s["ticks"].as_u64().unwrap() < 40_000, "the rig was stopped");
            }
        }
        drop(disk);
    }
}
