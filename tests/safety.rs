//! The station keeps the valve safe by itself: it sees a dead controller within two ticks,
//! whoever started it, and its limit and error detectors trip on what servo-hydraulic
//! controllers trip on. Every case is provoked; the shipped rigs' normal runs fire none.

mod common;

use std::time::Duration;

use common::*;
use eha_bus::{Bus, Role, hold};
use eha_log::{column_f64, column_u64, read_log};
use eha_msg::{CommandSample, SensorSample};

/// The last tick the controller answered and the first tick from which the log shows 0 A
/// applied to the end (the emulator's truth: the current over the tick before the sample).
fn last_answer_and_zero_from(dir: &std::path::Path) -> (u64, u64) {
    let log = read_log(dir).unwrap();
    let seq = column_u64(&log, "sensor.seq", "log").unwrap();
    let cmd = column_u64(&log, "command.seq", "log").unwrap();
    let applied = column_f64(&log, "truth.i_applied", "log").unwrap();
    let last = seq
        .iter()
        .zip(&cmd)
        .filter_map(|(s, c)| c.and(*s))
        .max()
        .expect("the controller answered");
    let zero_from = seq
        .iter()
        .zip(&applied)
        .rev()
        .take_while(|(_, i)| **i == 0.0)
        .last()
        .and_then(|(s, _)| *s)
        .expect("the valve ends at 0 A");
    (last, zero_from)
}

/// kill -9 of the controller of `eha up` in real time: 0 A from at most 2 ticks after its
/// last answer, held to the end, and the fault is `controller-died`. The watchdog (250 ticks
/// in the tests) and `eha up`'s own reaping (milliseconds) are far slower, so only the
/// station's own watch meets the two ticks.
#[test]
fn a_killed_controller_leaves_the_valve_at_0_a_within_two_ticks() {
    let _one = exclusive();
    let w = World::new("deadctl");
    let o = w.up_killing(
        "run",
        &["--duration", "4", "--set", "viewer.mode=off"],
        "controller",
        after(Duration::from_millis(1000)),
    );
    let dir = w.out("run");
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let station = report(&dir, "station.json");
    assert_eq!(station["fault"], "controller-died", "{station}");
    let (last, zero_from) = last_answer_and_zero_from(&dir);
    assert!(
        zero_from > last && zero_from <= last + 2,
        "last answer at {last}, 0 A from {zero_from}"
    );
    assert_eq!(
        station["trip_seq"].as_u64(),
        Some(zero_from - 1),
        "{station}"
    );
}

/// The same for a station and a controller started by hand, without `eha up` to reap the
/// controller: the station's own watch is the only messenger.
#[test]
fn a_killed_controller_started_by_hand_trips_its_station_within_two_ticks() {
    let _one = exclusive();
    let w = World::new("handctl");
    let id = w.rig_id();
    let stage = |name: &str, extra: &[&str]| {
        w.command()
            .args([name, "launch/emulator.toml", "--rig-id", &id, "--out"])
            .arg(w.out(name))
            .args(SLACK)
            .args(extra)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let mut controller = stage("controller", &[]);
    let plant = stage("plant", &["--duration", "3"]);
    w.wait_running(&id);
    std::thread::sleep(Duration::from_millis(500));
    controller.kill().unwrap();
    let _ = controller.wait();
    let o = plant.wait_with_output().unwrap();
    let station = report(&w.out("plant"), "station.json");
    assert_eq!(
        station["fault"],
        "controller-died",
        "{station} {}",
        stderr(&o)
    );
    let (trip, last) = (
        station["trip_seq"].as_u64().unwrap(),
        station["last_answered"].as_u64().unwrap(),
    );
    assert!(
        trip > last && trip <= last + 2,
        "trip at {trip}, last answer {last}"
    );
    assert_eq!(station["trips"], 1);
    // The station ran to its end in its safe state.
    assert_eq!(station["ticks"], 15_000);
}

/// The paper's rig asked for a 20 Hz sine in lockstep (2.5 m/s of a valve good for about
/// 0.9 m/s): the actuator overspeeds at once; with the speed detector only warning, the
/// tracking error trips; with both warning, nothing trips and the error grows to 15 mm.
#[test]
fn a_reference_the_valve_cannot_follow_trips_a_detector() {
    let _one = exclusive();
    let w = World::new("fast");
    let cases: [(&str, &[&str], &str); 3] = [
        ("speed", &[], "velocity-limit"),
        (
            "error",
            &["--set", "station.detectors.velocity_action=warn"],
            "tracking-error",
        ),
        (
            "none",
            &[
                "--set",
                "station.detectors.velocity_action=warn",
                "--set",
                "station.detectors.tracking_error_action=warn",
            ],
            "none",
        ),
    ];
    for (run, extra, fault) in cases {
        let mut args = vec![
            "--lockstep",
            "--duration",
            "2",
            "--set",
            "reference.frequency=20",
            "--set",
            "viewer.mode=off",
        ];
        args.extend_from_slice(extra);
        let o = w.up(run, &args);
        let dir = w.out(run);
        let s = summary(&dir);
        assert_eq!(s["fault"], fault, "{run}: {}", stderr(&o));
        if fault == "none" {
            assert_eq!(s["trips"], 0, "{run}");
            assert_eq!(s["warned"], "tracking-error|velocity-limit", "{run}");
            let peak = s["tracking_error_m"]["peak"].as_f64().unwrap();
            assert!(peak > 0.01, "{run}: peak error {peak}");
            continue;
        }
        assert_eq!(o.status.code(), Some(1), "{run}: {}", stderr(&o));
        assert!(stderr(&o).contains(fault), "{run}: {}", stderr(&o));
        // Tripped within the first 20 ms, the valve stays at 0 A to the end of the run.
        let (_, zero_from) = last_answer_and_zero_from(&dir);
        assert!(zero_from < 100, "{run}: 0 A from {zero_from}");
        assert_eq!(
            report(&dir, "station.json")["trip_seq"].as_u64(),
            Some(zero_from - 1),
            "{run}"
        );
    }
}

/// A controller of the test's own (on the bus, holding the controller part as any controller
/// must) that answers only every fourth tick, with 0 A: against a lockstep station whose
/// misses come after 2 ms, the deadline-miss rate trips it at the 51st miss of its 500-tick
/// window (the tracking error warns only, so that the rate is what trips).
#[test]
fn a_controller_answering_one_tick_in_four_trips_the_miss_rate() {
    let _one = exclusive();
    let w = World::new("sparse");
    let id = w.rig_id();
    let mut plant = w
        .command()
        .args([
            "plant",
            "launch/emulator.toml",
            "--lockstep",
            "--duration",
            "1",
        ])
        .args(["--rig-id", &id, "--out"])
        .arg(w.out("plant"))
        .args(["--set", "station.lockstep_timeout=0.002"])
        .args(["--set", "station.detectors.miss_rate=0.1"])
        .args(["--set", "station.detectors.miss_window=0.1"])
        .args(["--set", "station.detectors.tracking_error_action=warn"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // SAFETY of the test: the iceoryx2 prefix of this world, as the stages have it.
    unsafe { std::env::set_var("EHA_IOX2_PREFIX", &w.prefix) };
    let _lock = hold(&id, Role::Controller).unwrap();
    let bus = Bus::open(&id, "sparse-controller").unwrap();
    let mut sensor = bus.newest_reader::<SensorSample>().wake().create().unwrap();
    let command = bus.publisher::<CommandSample>().create().unwrap();
    let start = std::time::Instant::now();
    while plant.try_wait().unwrap().is_none() && start.elapsed() < Duration::from_secs(60) {
        match sensor.try_recv() {
            Some(s) if s.seq % 4 == 0 => command
                .send(&CommandSample {
                    seq: s.seq,
                    ..Default::default()
                })
                .unwrap(),
            Some(_) => {}
            None => std::thread::sleep(Duration::from_micros(20)),
        }
    }
    let o = plant.wait_with_output().unwrap();
    let station = report(&w.out("plant"), "station.json");
    assert_eq!(
        station["fault"],
        "deadline-miss-rate",
        "{station} {}",
        stderr(&o)
    );
    // Misses at ticks 1, 2, 3, 5, 6, 7, ...: the 51st is tick 67.
    assert_eq!(station["trip_seq"], 67, "{station}");
    assert_eq!(station["trips"], 1);
}

/// Normal runs of every shipped rig fire no detector (lockstep: the numbers are the rig's,
/// not the machine's).
#[test]
fn the_shipped_rigs_fire_no_detector() {
    let _one = exclusive();
    let w = World::new("quiet");
    for rig in [
        "launch/emulator.toml",
        "launch/friction-sine.toml",
        "launch/friction-steps.toml",
    ] {
        let run = rig.trim_start_matches("launch/").trim_end_matches(".toml");
        let o = w
            .command()
            .args(["up", rig, "--lockstep", "--set", "viewer.mode=off", "--out"])
            .arg(w.out(run))
            .args(["--rig-id", &format!("{}-{run}", w.rig_id())])
            .output()
            .unwrap();
        assert!(o.status.success(), "{rig}: {}", stderr(&o));
        let s = summary(&w.out(run));
        assert_eq!(
            (&s["trips"], &s["warned"]),
            (&0.into(), &"none".into()),
            "{rig}"
        );
    }
}
