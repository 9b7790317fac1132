//! `eha bench loop`: the station-to-controller round trip over iceoryx2 (the real rig, the
//! default wait strategy) and, in the same invocation, the same message bytes over Unix domain
//! sockets as a baseline; plus the lockstep real-time factor of the default rig.

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use anyhow::{Context, bail};
use eha_controller::Controller;
use eha_rig::RigFile;
use eha_rig::clock::{now_ns, sleep_until_ns, tight_timer_slack};
use eha_rig::msg::{CommandSample, SensorSample, TelemetrySample};
use eha_rig::stats::{Quantiles, RunHistogram};
use serde::Serialize;

use crate::cli::BenchLoopArgs;
use crate::exit::Failure;

#[derive(Debug, Serialize)]
struct Latency {
    p50_ns: u64,
    p99_ns: u64,
    p999_ns: u64,
    max_ns: u64,
    samples: u64,
}

impl From<Quantiles> for Latency {
    fn from(q: Quantiles) -> Self {
        Self {
            p50_ns: q.p50,
            p99_ns: q.p99,
            p999_ns: q.p999,
            max_ns: q.max,
            samples: q.count,
        }
    }
}

#[derive(Debug, Serialize)]
struct Report {
    machine: String,
    rate_hz: f64,
    seconds: f64,
    iceoryx2: Latency,
    iceoryx2_deadline_misses: u64,
    uds: Latency,
    ratio_p99: f64,
    lockstep_realtime_factor: f64,
    lockstep_realtime_factor_without_recorder: f64,
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!("{cpu}, {cores} cores")
}

fn exe() -> anyhow::Result<PathBuf> {
    std::env::current_exe().context("locating the eha binary")
}

/// Runs `eha up` with `args` into a fresh folder and returns its station report.
fn run_rig(rig: &Path, dir: &Path, args: &[&str]) -> anyhow::Result<serde_json::Value> {
    let _ = std::fs::remove_dir_all(dir);
    let status = Command::new(exe()?)
        .arg("up")
        .arg(rig)
        .arg("--out")
        .arg(dir)
        .args(args)
        .stdout(Stdio::null())
        .status()
        .context("running eha up")?;
    let station = dir.join("station.json");
    if !station.exists() {
        bail!("eha up {args:?} wrote no station report ({status})");
    }
    Ok(serde_json::from_str(&std::fs::read_to_string(station)?)?)
}

fn quantiles_of(v: &serde_json::Value) -> Quantiles {
    serde_json::from_value(v["rtt_ns"].clone()).unwrap_or_default()
}

/// The Unix-socket round trip: this process plays the station (paced at `rate`, sends the
/// sensor bytes, blocks for the command bytes); a child `eha bench uds-peer` plays the
/// controller with the same law.
fn uds_round_trip(rig_path: &Path, rate: f64, seconds: f64) -> anyhow::Result<Quantiles> {
    let dir = std::env::temp_dir().join(format!("eha-bench-uds-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let ours = dir.join("station.sock");
    let theirs = dir.join("controller.sock");
    let sock = UnixDatagram::bind(&ours)?;
    let mut peer = Command::new(exe()?)
        .args(["bench", "uds-peer"])
        .arg(&theirs)
        .arg(&ours)
        .arg(rig_path)
        .stdout(Stdio::piped())
        .spawn()
        .context("starting the socket peer")?;
    // The peer prints a line once its socket is bound.
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(peer.stdout.take().context("peer stdout")?),
        &mut line,
    )?;
    sock.connect(&theirs)?;
    sock.set_read_timeout(Some(Duration::from_millis(100)))?;
    tight_timer_slack();
    let ts = (1e9 / rate) as u64;
    let ticks = (seconds * rate) as u64;
    let mut hist = RunHistogram::default();
    let mut buf = [0u8; 256];
    let t0 = now_ns() + ts;
    for seq in 0..ticks {
        sleep_until_ns(t0 + seq * ts);
        let s = SensorSample {
            seq,
            t_ns: seq * ts,
            p_s: 20.7e6,
            p_r: 0.345e6,
            p_b: 10.6e6,
            p_t: 10.4e6,
            ..Default::default()
        };
        let t_pub = now_ns();
        sock.send(as_bytes(&s))?;
        loop {
            match sock.recv(&mut buf) {
                Ok(n) if n == std::mem::size_of::<CommandSample>() => {
                    let c: CommandSample = from_bytes(&buf[..n]);
                    if c.seq == seq {
                        hist.record(now_ns() - t_pub);
                        break;
                    }
                }
                Ok(_) => {}
                Err(_) => break,
            }
        }
    }
    let _ = sock.send(&[]);
    let _ = peer.kill();
    let _ = peer.wait();
    let _ = std::fs::remove_dir_all(&dir);
    Ok(hist.quantiles())
}

/// `eha bench uds-peer OURS THEIRS RIG`: answers each sensor datagram with the rig's law.
pub fn uds_peer(ours: &Path, theirs: &Path, rig: &Path) -> Result<(), Failure> {
    let rig = RigFile::load(rig, &[]).map_err(|e| Failure::Usage(e.to_string()))?;
    let mut law = Controller::new(&rig).map_err(|e| Failure::Usage(e.to_string()))?;
    let mut run = || -> anyhow::Result<()> {
        let sock = UnixDatagram::bind(ours)?;
        sock.connect(theirs)?;
        println!("ready");
        let mut buf = [0u8; 256];
        let mut tel = TelemetrySample::default();
        loop {
            let n = sock.recv(&mut buf)?;
            if n != std::mem::size_of::<SensorSample>() {
                return Ok(());
            }
            let s: SensorSample = from_bytes(&buf[..n]);
            let c = law.step(&s, &mut tel);
            sock.send(as_bytes(&c))?;
        }
    };
    run().map_err(Failure::Runtime)
}

fn as_bytes<T: Copy>(v: &T) -> &[u8] {
    // SAFETY: the message types are #[repr(C)] plain numbers; their bytes are what iceoryx2
    // copies into shared memory too.
    unsafe { std::slice::from_raw_parts(v as *const T as *const u8, std::mem::size_of::<T>()) }
}

fn from_bytes<T: Copy + Default>(b: &[u8]) -> T {
    let mut v = T::default();
    let n = b.len().min(std::mem::size_of::<T>());
    // SAFETY: T is a #[repr(C)] struct of plain numbers, valid for any bit pattern.
    unsafe { std::ptr::copy_nonoverlapping(b.as_ptr(), &mut v as *mut T as *mut u8, n) };
    v
}

pub fn bench_loop(args: &BenchLoopArgs) -> Result<(), Failure> {
    if !(args.rate.is_finite() && args.rate >= 10.0 && args.rate <= 50_000.0) {
        return Err(Failure::Usage(format!(
            "--rate {}: must be in [10, 50000] Hz",
            args.rate
        )));
    }
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        return Err(Failure::Usage(format!(
            "--seconds {}: must be > 0",
            args.seconds
        )));
    }
    RigFile::load(&args.rig, &[]).map_err(|e| Failure::Usage(e.to_string()))?;
    let run = || -> anyhow::Result<Report> {
        let tmp = std::env::temp_dir().join(format!("eha-bench-{}", std::process::id()));
        let ts = format!("rig.ts={}", 1.0 / args.rate);
        let secs = args.seconds.to_string();
        eprintln!(
            "iceoryx2 round trip: {secs} s at {} Hz (real rig, no recorder) ...",
            args.rate
        );
        let rt = run_rig(
            &args.rig,
            &tmp.join("iceoryx2"),
            &[
                "--duration",
                &secs,
                "--set",
                &ts,
                "--set",
                "recorder.enabled=false",
            ],
        )?;
        eprintln!("Unix-socket round trip: {secs} s at {} Hz ...", args.rate);
        let uds = uds_round_trip(&args.rig, args.rate, args.seconds)?;
        eprintln!(
            "lockstep real-time factor: 20 s of the default rig, with and without recorder ..."
        );
        let lock = run_rig(
            &args.rig,
            &tmp.join("lockstep"),
            &["--lockstep", "--duration", "20"],
        )?;
        let lock_bare = run_rig(
            &args.rig,
            &tmp.join("lockstep-bare"),
            &[
                "--lockstep",
                "--duration",
                "20",
                "--set",
                "recorder.enabled=false",
            ],
        )?;
        let factor = |v: &serde_json::Value| {
            let ticks = v["ticks"].as_f64().unwrap_or(0.0);
            let ts = RigFile::load(&args.rig, &[])
                .map(|r| r.rig.ts)
                .unwrap_or(2e-4);
            ticks * ts / v["loop_wall_s"].as_f64().unwrap_or(f64::INFINITY)
        };
        let _ = std::fs::remove_dir_all(&tmp);
        let iox = quantiles_of(&rt);
        Ok(Report {
            machine: machine(),
            rate_hz: args.rate,
            seconds: args.seconds,
            iceoryx2_deadline_misses: rt["deadline_misses"].as_u64().unwrap_or(0),
            ratio_p99: uds.p99 as f64 / iox.p99.max(1) as f64,
            iceoryx2: iox.into(),
            uds: uds.into(),
            lockstep_realtime_factor: factor(&lock),
            lockstep_realtime_factor_without_recorder: factor(&lock_bare),
        })
    };
    let report = run().map_err(Failure::Runtime)?;
    let us = |ns: u64| ns as f64 / 1e3;
    println!("machine: {}", report.machine);
    println!(
        "round trip at {} Hz over {} s   p50 µs   p99 µs   p99.9 µs   max µs",
        report.rate_hz, report.seconds
    );
    for (name, l) in [("iceoryx2", &report.iceoryx2), ("unix socket", &report.uds)] {
        println!(
            "  {name:<12} {:>28.1} {:>8.1} {:>10.1} {:>8.1}",
            us(l.p50_ns),
            us(l.p99_ns),
            us(l.p999_ns),
            us(l.max_ns)
        );
    }
    println!(
        "  p99 ratio (unix socket / iceoryx2): {:.1}x; iceoryx2 deadline misses: {}",
        report.ratio_p99, report.iceoryx2_deadline_misses
    );
    println!(
        "lockstep default rig: {:.0}x real time ({:.0}x without the recorder)",
        report.lockstep_realtime_factor, report.lockstep_realtime_factor_without_recorder
    );
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report).map_err(|e| Failure::Runtime(e.into()))?;
        std::fs::write(path, text)
            .map_err(|e| Failure::Usage(format!("{}: {e}", path.display())))?;
    }
    Ok(())
}
