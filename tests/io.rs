//! The hardware station end to end: controller ↔ iceoryx2 ↔ io ↔ UDP ↔ the emulator playing
//! the DAQ board (launch/hil-udp.toml), DAQ silence, hostile datagrams, replay and reset.

mod common;

use std::net::UdpSocket;
use std::time::Duration;

use common::*;
use eha_io::protocol::{InputFrame, OutputFrame};
use eha_log::{column_u32, column_u64, read_log};
use eha_msg::{StationState, fault, sensor_flags};

/// Private UDP ports for a test: (io station, DAQ board).
fn ports(k: u16) -> (String, String) {
    let base = 20_000 + (std::process::id() % 10_000) as u16 * 4 + k * 2;
    (
        format!("127.0.0.1:{base}"),
        format!("127.0.0.1:{}", base + 1),
    )
}

fn hil(w: &World, run: &str, k: u16, args: &[&str]) -> std::process::Child {
    let (bind, device) = ports(k);
    w.command()
        .arg("up")
        .arg("launch/hil-udp.toml")
        .arg("--out")
        .arg(w.out(run))
        .arg("--rig-id")
        .arg(format!("{}-{run}", w.rig_id()))
        .args(["--set", &format!("station.io.bind={bind}")])
        .args(["--set", &format!("station.io.device={device}")])
        .args(["--set", "viewer.mode=off"])
        .args(SLACK)
        .args(["--set", "station.io.silence_ticks=250"])
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

/// Over UDP with 16-bit counts the rig tracks like the direct emulator rig (lockstep, so the
/// comparison is not at the mercy of the scheduler).
#[test]
fn hil_udp_tracks_like_the_direct_rig() {
    let _one = exclusive();
    let w = World::new("hil");
    let o = hil(&w, "udp", 0, &["--lockstep", "--duration", "2"])
        .wait_with_output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let o = w.up(
        "direct",
        &["--lockstep", "--duration", "2", "--set", "viewer.mode=off"],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let (udp, direct) = (summary(&w.out("udp")), summary(&w.out("direct")));
    assert_eq!(udp["ticks"], 10_000);
    assert_eq!(udp["recorded_rows"], 10_000);
    let (a, b) = (
        udp["tracking_error_m"]["peak"].as_f64().unwrap(),
        direct["tracking_error_m"]["peak"].as_f64().unwrap(),
    );
    assert!(
        (a - b).abs() <= 0.05 * b,
        "peak error {a} m over UDP vs {b} m direct"
    );
    let io: serde_json::Value = report(&w.out("udp"), "io.json");
    assert_eq!(io["frames"], 10_000);
    assert_eq!(io["lost"], 0);
}

/// Killing the DAQ board: the io station trips on DAQ silence within `silence_ticks` of the
/// last frame, and the rig stops.
#[test]
fn daq_silence_trips_the_station() {
    let _one = exclusive();
    let w = World::new("silence");
    // Only the board's death may trip here: a scheduler stall of the controller on two shared
    // cores must not win the race, so the command watchdog is widened to 100 ms, and the
    // stroke is 2 mm: after a stall of tens of ms the full stroke's catch-up saturates the
    // valve and rails the ±50 g accelerometer (a bad-reading trip, seen in a loaded suite).
    let child = hil(
        &w,
        "run",
        1,
        // Long enough for any start-up: the trip stops the run.
        &[
            "--duration",
            "30",
            "--set",
            "station.watchdog_misses=500",
            "--set",
            "reference.amplitude=0.002",
        ],
    );
    let dir = w.out("run");
    let daq = {
        let t0 = std::time::Instant::now();
        loop {
            if let Some(p) = pids_with(&["--daq", &dir.display().to_string()]).first() {
                break *p;
            }
            assert!(t0.elapsed() < Duration::from_secs(20), "no DAQ board");
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    w.wait_running(&format!("{}-run", w.rig_id()));
    std::thread::sleep(Duration::from_millis(300));
    kill(daq, libc::SIGKILL);
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let s = summary(&dir);
    assert_eq!(s["trips"], 1);
    assert!(
        s["fault"].as_str().unwrap().contains("daq-silence"),
        "{}",
        s["fault"]
    );
    let log = read_log(&dir).unwrap();
    let seq = column_u64(&log, "sensor.seq", "log").unwrap();
    let flags = column_u32(&log, "sensor.flags", "log").unwrap();
    let state = column_u32(&log, "status.state", "log").unwrap();
    let status_seq = column_u64(&log, "status.seq", "log").unwrap();
    let fault_bits = column_u32(&log, "status.fault", "log").unwrap();
    let last_frame = seq
        .iter()
        .zip(&flags)
        .filter(|(_, f)| **f == Some(sensor_flags::ALL))
        .filter_map(|(s, _)| *s)
        .max()
        .unwrap();
    let trip = state
        .iter()
        .zip(&status_seq)
        .zip(&fault_bits)
        .find(|((st, _), _)| **st == Some(StationState::Tripped as u32))
        .map(|((_, s), f)| (s.unwrap(), f.unwrap()))
        .expect("a tripped status");
    assert!(trip.1 & fault::DAQ_SILENCE != 0);
    let silence_ticks = eha_config::RigFile::load(&dir.join("rig.toml"), &[])
        .unwrap()
        .station
        .io
        .silence_ticks as u64;
    assert!(
        trip.0 > last_frame && trip.0 - last_frame <= silence_ticks,
        "trip at {}, last frame {last_frame}",
        trip.0
    );
}

/// A DAQ that never sends a frame the station takes (here: one that sends from another port
/// than `station.io.device`, and in another protocol version) ends the run at once after
/// `station.connect_timeout`, with one line that says what arrived instead; no tick ran.
#[test]
fn a_daq_never_heard_ends_the_run_and_says_what_came_instead() {
    let _one = exclusive();
    let w = World::new("unheard");
    let (bind, _) = ports(3);
    let child = hil(
        &w,
        "run",
        3,
        &[
            "--set",
            "station.io.emulated_daq=false",
            "--set",
            "station.connect_timeout=1",
        ],
    );
    let board = UdpSocket::bind("127.0.0.1:0").unwrap();
    let good = InputFrame::default().encode();
    let mut version = good;
    version[4] = 9;
    let dir = w.out("run");
    while !dir.join("summary.json").exists() {
        let _ = board.send_to(&good, &bind);
        let _ = board.send_to(&version, &bind);
        std::thread::sleep(Duration::from_millis(5));
    }
    let o = child.wait_with_output().unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("no input frame from the DAQ in 1 s (datagrams rejected: "),
        "{err}"
    );
    assert!(
        err.contains("from an address other than station.io.device")
            && err.contains("of another protocol version"),
        "{err}"
    );
    assert!(err.contains(&format!("listens on {bind}")), "{err}");
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("no tick ran"), "{out}");
    assert_eq!(summary(&dir)["ticks"], 0);
    let io: serde_json::Value = report(&dir, "io.json");
    assert_eq!(io["frames"], 0, "{io}");
    // The one output frame is the safe state the station leaves the valve in at its end.
    assert_eq!(io["outputs"], 1, "{io}");

    // A stop while the station still waits for the first frame ends the wait: the station
    // stops in order with its reports, not killed at the end of its grace.
    let child = hil(
        &w,
        "stopped",
        3,
        &[
            "--set",
            "station.io.emulated_daq=false",
            "--set",
            "station.connect_timeout=600",
        ],
    );
    let dir = w.out("stopped");
    stage_pid(&dir, "io");
    // The launcher lists its stages once every one is up: the station then waits for the DAQ.
    w.wait_status(
        &format!("{}-stopped", w.rig_id()),
        "\n  io ",
        Duration::from_secs(30),
    );
    kill(child.id() as i32, libc::SIGINT);
    let o = child.wait_with_output().unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(!err.contains("did not stop"), "{err}");
    assert!(dir.join("io.json").exists() && dir.join("station.json").exists());
    assert_eq!(summary(&dir)["ticks"], 0);
}

/// Garbage, corrupted frames and frames from a stranger, sent while the rig runs in real time,
/// are counted and dropped; the rig runs to its end.
#[test]
fn hostile_datagrams_are_counted_and_dropped() {
    let _one = exclusive();
    let w = World::new("hostile");
    let (bind, _) = ports(2);
    let (o, dir) = untripped("hostile datagrams", |k| {
        let run = format!("run{k}");
        let child = hil(&w, &run, 2, &["--duration", "5"]);
        w.wait_running(&format!("{}-{run}", w.rig_id()));
        attack(&bind);
        (child.wait_with_output().unwrap(), w.out(&run))
    });
    let s = summary(&dir);
    // The datagrams never stop the rig, and no stranger's frame is taken for a sample.
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(s["ticks"], 25_000);
    // A tick the station skipped (a frame overtaken while it was late) is a gap, not a row.
    assert_eq!(
        s["recorded_rows"].as_u64().unwrap() + s["seq_gaps"].as_u64().unwrap(),
        25_000
    );
    let io: serde_json::Value = report(&dir, "io.json");
    for (_, counter) in &hostile() {
        assert!(io[counter].as_u64().unwrap() >= 1, "{counter}: {io}");
    }
    assert_eq!(io["rejected_crc"], 20);
    assert_eq!(io["rejected_version"], 20);
    assert_eq!(io["rejected_kind"], 20);
    assert_eq!(io["rejected_sender"], 20);
    assert_eq!(io["frames"], 25_000);
}

/// The datagrams of [`hostile_datagrams_are_counted_and_dropped`], each with the counter of
/// `io.json` it lands in.
fn hostile() -> Vec<(Vec<u8>, &'static str)> {
    let good = InputFrame::default().encode();
    let mut crc = good;
    crc[25] ^= 0xff;
    let mut version = good;
    version[4] = 9;
    let mut kind = good;
    kind[6] = 2;
    // Noise of a frame's length: no magic.
    let noise: Vec<u8> = (0..good.len() as u32)
        .map(|k| (k.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    vec![
        (b"hello".to_vec(), "rejected_short"),
        (noise, "rejected_magic"),
        (vec![0u8; 300], "rejected_long"),
        (crc.to_vec(), "rejected_crc"),
        (version.to_vec(), "rejected_version"),
        (kind.to_vec(), "rejected_kind"),
        (OutputFrame::default().encode().to_vec(), "rejected_short"),
        (good.to_vec(), "rejected_sender"),
    ]
}

/// Sends each of [`hostile`] 20 times to the io station at `bind`, from a stranger's port.
fn attack(bind: &str) {
    let attacker = UdpSocket::bind("127.0.0.1:0").unwrap();
    let sent = hostile();
    for _ in 0..20 {
        for (bytes, _) in &sent {
            let _ = attacker.send_to(bytes, bind);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The replay backend plays a recorded log's sensor columns to the controller.
#[test]
fn a_recorded_log_replays() {
    let _one = exclusive();
    let w = World::new("replay");
    let o = w.up(
        "recorded",
        &["--lockstep", "--duration", "1", "--set", "viewer.mode=off"],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let log = w.out("recorded");
    let o = w.up(
        "replayed",
        &[
            "--lockstep",
            "--duration",
            "2",
            "--set",
            "viewer.mode=off",
            "--set",
            "station.kind=io",
            "--set",
            "station.io.backend=replay",
            "--set",
            &format!("station.io.replay_log={}", log.display()),
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let s = summary(&w.out("replayed"));
    assert_eq!(s["ticks"], 5_000, "the run ends with the log");
    let a = read_log(&log).unwrap();
    let b = read_log(&w.out("replayed")).unwrap();
    let xa = eha_log::column_f64(&a, "sensor.x", "a").unwrap();
    let xb = eha_log::column_f64(&b, "sensor.x", "b").unwrap();
    assert_eq!(xa, xb);
    // The controller answered the recorded samples as it did live.
    let ea = eha_log::column_f64(&a, "command.i_v", "a").unwrap();
    let eb = eha_log::column_f64(&b, "command.i_v", "b").unwrap();
    assert_eq!(ea, eb);
}

/// A trip latches: a controller that stalls (SIGSTOP) trips the io station on its watchdog, and
/// when it runs again the valve stays safe until `eha reset`; then the rig drives again.
#[test]
fn a_trip_latches_until_eha_reset() {
    let _one = exclusive();
    let w = World::new("reset");
    // The controller stays stopped until the station reports the trip (SLACK's 250 ticks,
    // 125 ms, ride through ordinary stalls). At 2 kHz the unoptimized test build keeps its
    // deadlines after the reset (at 5 kHz on two shared cores it misses a tenth of them, and
    // the loop it closes degrades). The plant keeps its 50 µs step, which RK4 needs.
    let child = hil(
        &w,
        "run",
        3,
        &[
            "--duration",
            "6",
            "--set",
            "rig.ts=0.0005",
            "--set",
            "plant.substeps=10",
        ],
    );
    let dir = w.out("run");
    let rig_id = format!("{}-run", w.rig_id());
    let ctl = stage_pid(&dir, "controller");
    w.wait_running(&rig_id);
    std::thread::sleep(Duration::from_millis(700));
    kill(ctl, libc::SIGSTOP);
    w.wait_status(&rig_id, "station tripped", Duration::from_secs(3));
    kill(ctl, libc::SIGCONT);
    // Latched: the answers are back, the valve is not.
    std::thread::sleep(Duration::from_millis(500));
    let o = w
        .command()
        .args(["reset", "launch/hil-udp.toml", "--rig-id", &rig_id])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("running again"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let o = child.wait_with_output().unwrap();
    let s = summary(&dir);
    assert_eq!(s["trips"], 1, "{}", stderr(&o));
    assert!(
        s["fault"].as_str().unwrap().contains("watchdog"),
        "{}",
        s["fault"]
    );
    assert_eq!(s["ticks"], 12_000);

    let log = read_log(&dir).unwrap();
    let state = column_u32(&log, "status.state", "log").unwrap();
    let status_seq = column_u64(&log, "status.seq", "log").unwrap();
    let seq = column_u64(&log, "sensor.seq", "log").unwrap();
    let i_meas = eha_log::column_f64(&log, "sensor.i_meas", "log").unwrap();
    let statuses: Vec<(u64, u32)> = status_seq
        .iter()
        .zip(&state)
        .filter_map(|(s, st)| Some(((*s)?, (*st)?)))
        .collect();
    let tripped = StationState::Tripped as u32;
    let running = StationState::Running as u32;
    let trip = statuses.iter().find(|s| s.1 == tripped).expect("a trip").0;
    let resumed = statuses
        .iter()
        .find(|s| s.0 > trip && s.1 == running)
        .expect("running after the trip")
        .0;
    // Latched for 0.5 s after the trip was seen: at least 1000 ticks.
    assert!(
        resumed - trip >= 1_000,
        "trip at {trip}, running again at {resumed}"
    );
    let current = |from: u64, to: u64| {
        seq.iter()
            .zip(&i_meas)
            .filter(|(s, _)| s.is_some_and(|s| s > from && s < to))
            .map(|(_, i)| i.abs())
            .fold(0.0, f64::max)
    };
    assert_eq!(
        current(trip + 2, resumed - 100),
        0.0,
        "the valve is at 0 A while tripped"
    );
    assert!(
        current(resumed + 100, 12_000) > 1e-4,
        "the valve is driven after the reset"
    );
}
