//! `eha-bench`: the benchmarks behind `eha bench`, which run the real rig and print their
//! numbers (BENCHMARKS.md says what each measures and what limits it).
//!
//! - `loop`: the station-to-controller round trip over iceoryx2 (the real rig, the default
//!   wait strategy) and, in the same invocation, the same message bytes over Unix domain
//!   sockets as a baseline; plus the lockstep real-time factor of the default rig;
//! - `viewer`: the loop with and without the viewer, and the viewer's memory;
//! - `udp`: the hardware path through the emulated DAQ board;
//! - `soak`: a long real-time run.

mod bridge;
mod controller;

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use anyhow::{Context, bail};
use eha_config::DEFAULT_RIG;
use eha_controller::Law;
use eha_msg::{CommandSample, SensorSample, Stage, TelemetrySample};
use eha_runtime::clock::{PhaseGuard, now_ns, sleep_until_ns, tight_timer_slack};
use eha_runtime::stats::{Quantiles, RunHistogram};
use serde::Serialize;

#[derive(Subcommand, Debug)]
pub enum BenchCmd {
    /// Station-to-controller round trip over iceoryx2 and over Unix sockets, and the lockstep
    /// real-time factor of the default rig; with `--controller`, the built-in law against
    /// controllers of your own instead.
    Loop(LoopArgs),
    /// The loop's round-trip p99 with and without the viewer attached (the same rig, one run
    /// each), and the viewer's resident memory over the run.
    Viewer(ViewerArgs),
    /// The hardware path at 5 kHz: DAQ input frame → io station → controller → output frame
    /// back at the DAQ (launch/hil-udp.toml, the emulator playing the board).
    Udp(UdpArgs),
    /// A long real-time run at 5 kHz: seq gaps, deadline misses, the round-trip histogram and
    /// each stage's resident memory from warm-up to the end.
    Soak(SoakArgs),
    /// The loop's round trip with and without the bridge (a remote recorder attached and
    /// stopped for 1 s), interleaved; the bridge's CPU per tick and the bus → remote latency.
    Bridge(bridge::BridgeArgs),
    /// The Unix-socket peer of `bench loop` (started by it).
    #[command(hide = true)]
    UdsPeer {
        ours: PathBuf,
        theirs: PathBuf,
        rig: PathBuf,
    },
}

#[derive(Args, Debug, Clone)]
pub struct ViewerArgs {
    /// Seconds per run.
    #[arg(allow_negative_numbers = true, long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Pairs of runs (without, then with the viewer), interleaved.
    #[arg(allow_negative_numbers = true, long, default_value_t = 3)]
    pub runs: u32,
    /// Also write the results as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Rig file.
    #[arg(long, default_value = DEFAULT_RIG)]
    pub rig: PathBuf,
}

#[derive(Args, Debug, Clone)]
pub struct UdpArgs {
    /// Seconds of the run.
    #[arg(allow_negative_numbers = true, long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Also write the results as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Rig file (a udp io station with the emulated DAQ board).
    #[arg(long, default_value = "launch/hil-udp.toml")]
    pub rig: PathBuf,
}

#[derive(Args, Debug, Clone)]
pub struct SoakArgs {
    /// Length of the run, minutes.
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
    pub minutes: f64,
    /// Also write the results as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Rig file (run in real time with the viewer off, as a lab's long test would).
    #[arg(long, default_value = DEFAULT_RIG)]
    pub rig: PathBuf,
}

#[derive(Args, Debug, Clone)]
pub struct LoopArgs {
    /// Seconds per measurement.
    #[arg(allow_negative_numbers = true, long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Tick rate, Hz.
    #[arg(allow_negative_numbers = true, long, default_value_t = 5000.0)]
    pub rate: f64,
    /// Also write the results as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Rig file for the lockstep run.
    #[arg(long, default_value = DEFAULT_RIG)]
    pub rig: PathBuf,
    /// A controller of your own to put in the built-in law's place (`law = "external"`), as a
    /// command line split at spaces, e.g. target/release/pid-controller or
    /// "target/eha-venv/bin/python examples/python/p_controller.py" (repeatable): the bench
    /// then compares the controllers, interleaved, instead of the transports.
    #[arg(long, value_name = "COMMAND")]
    pub controller: Vec<String>,
}

/// Runs benchmark `cmd`.
pub fn run(cmd: &BenchCmd) -> Result<(), Failure> {
    match cmd {
        BenchCmd::Loop(args) => bench_loop(args),
        BenchCmd::Viewer(args) => bench_viewer(args),
        BenchCmd::Udp(args) => bench_udp(args),
        BenchCmd::Soak(args) => bench_soak(args),
        BenchCmd::Bridge(args) => bridge::bench_bridge(args),
        BenchCmd::UdsPeer { ours, theirs, rig } => uds_peer(ours, theirs, rig),
    }
}

use clap::{Args, Subcommand};
use eha_runtime::stage::{Failure, load_rig_file, positive};

#[derive(Debug, Serialize)]
struct Latency {
    p50_ns: u64,
    p99_ns: u64,
    p999_ns: u64,
    max_ns: u64,
    samples: u64,
}

/// A table of round trips under `title`, one row per `(name, latency)`, in µs.
fn print_latencies(title: &str, rows: &[(String, &Latency)]) {
    let us = |ns: u64| ns as f64 / 1e3;
    let w = rows
        .iter()
        .map(|(n, _)| n.chars().count())
        .max()
        .unwrap_or(0);
    println!("{title}");
    println!(
        "  {:<w$} {:>8} {:>8} {:>10} {:>8}",
        "µs", "p50", "p99", "p99.9", "max"
    );
    for (name, l) in rows {
        println!(
            "  {name:<w$} {:>8.1} {:>8.1} {:>10.1} {:>8.1}",
            us(l.p50_ns),
            us(l.p99_ns),
            us(l.p999_ns),
            us(l.max_ns)
        );
    }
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
    /// A trip ends the round-trip measurement: the quantiles then cover the ticks before it.
    iceoryx2_trips: u64,
    uds: Latency,
    /// How often each pacing moved its schedule by half a tick ([`eha_runtime::clock::PhaseGuard`]).
    iceoryx2_phase_moves: u64,
    uds_phase_moves: u64,
    ratio_p99: f64,
    lockstep_realtime_factor: f64,
    lockstep_realtime_factor_without_recorder: f64,
    /// Neither the recorder nor the viewer: the loop's two processes alone.
    lockstep_realtime_factor_without_readers: f64,
    /// CPU time per tick of the readers in the lockstep default rig, µs: on a machine with
    /// fewer free cores than busy processes, what the loop waits for on top of its own tick.
    /// `null` for a reader the rig file does not run.
    lockstep_recorder_cpu_us_per_tick: Option<f64>,
    lockstep_viewer_cpu_us_per_tick: Option<f64>,
    /// Each lockstep run's factor; the factors above are their medians.
    lockstep_runs: LockstepRuns,
    /// The same rig's plant and law stepped in one process, without a bus: the ceiling of any
    /// lockstep run on this machine.
    in_process_realtime_factor: f64,
}

/// Lockstep runs of each kind, interleaved: a run of 20 s simulated is half a second of wall
/// time, which a VM that holds a process up for milliseconds can cut by half.
pub(crate) const LOCKSTEP_ROUNDS: usize = 3;

/// The lockstep factors of each run, by which readers ran.
#[derive(Debug, Default, Serialize)]
struct LockstepRuns {
    default: Vec<f64>,
    without_recorder: Vec<f64>,
    without_readers: Vec<f64>,
}

/// The middle value (the upper one of an even count); the default of none.
pub(crate) fn median<T: Copy + PartialOrd + Default>(values: &[T]) -> T {
    let mut v = values.to_vec();
    v.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    v.get(v.len() / 2).copied().unwrap_or_default()
}

/// `min-max`, for a line of the report.
fn range(values: &[f64]) -> String {
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    format!("{lo:.0}-{hi:.0}x")
}

pub(crate) fn machine() -> String {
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

/// A bench's scratch folder `eha-bench-PID-KIND` in the temp dir: removed when the bench
/// returns, however it returns; those that interrupted benches left go when the next bench
/// starts.
pub(crate) struct Scratch(PathBuf);

impl Scratch {
    fn new(kind: &str) -> std::io::Result<Self> {
        eha_runtime::scratch::fresh("eha-bench-", kind).map(Self)
    }

    fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// `eha up RIG --out DIR ARGS` for a measurement: a rig id of this bench's own (a rig of
/// the same file may be running), and tied to this process (an interrupted bench leaves no
/// rig running).
fn up_command(rig: &Path, dir: &Path, args: &[&str]) -> anyhow::Result<Command> {
    let _ = std::fs::remove_dir_all(dir);
    let mut cmd = Command::new(exe()?);
    cmd.arg("up")
        .arg(rig)
        .arg("--out")
        .arg(dir)
        .arg("--rig-id")
        .arg(format!("bench-{}", std::process::id()))
        .args(args)
        .stdout(Stdio::null());
    eha_runtime::child::tied_to_this_process(&mut cmd);
    Ok(cmd)
}

/// Runs `eha up` with `args` into a fresh folder and returns its station report.
pub(crate) fn run_rig(rig: &Path, dir: &Path, args: &[&str]) -> anyhow::Result<serde_json::Value> {
    let status = up_command(rig, dir, args)?
        .status()
        .context("running eha up")?;
    let station = dir.join("station.json");
    if !station.exists() {
        bail!("eha up {args:?} wrote no station report ({status})");
    }
    Ok(serde_json::from_str(&std::fs::read_to_string(station)?)?)
}

pub(crate) fn quantiles_of(v: &serde_json::Value) -> Quantiles {
    serde_json::from_value(v["rtt_ns"].clone()).unwrap_or_default()
}

/// The Unix-socket round trip: this process plays the station (paced at `rate`, sends the
/// sensor bytes, blocks for the command bytes); a child `eha bench uds-peer` plays the
/// controller with the same law.
/// Returns the round trips and how often the pacing moved.
fn uds_round_trip(rig_path: &Path, rate: f64, seconds: f64) -> anyhow::Result<(Quantiles, u64)> {
    let dir = Scratch::new("uds")?;
    let ours = dir.join("station.sock");
    let theirs = dir.join("controller.sock");
    let sock = UnixDatagram::bind(&ours)?;
    let mut peer = Command::new(exe()?);
    peer.args(["bench", "uds-peer"])
        .arg(&theirs)
        .arg(&ours)
        .arg(rig_path)
        .stdout(Stdio::piped());
    let mut peer = eha_runtime::child::tied_to_this_process(&mut peer)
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
    // Paced as the station paces itself, so that the two transports meet the same stalls.
    let mut guard = PhaseGuard::new(ts);
    for seq in 0..ticks {
        sleep_until_ns(t0 + guard.offset_ns() + seq * ts);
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
                        let rtt = now_ns() - t_pub;
                        hist.record(rtt);
                        guard.observe(rtt);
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
    Ok((hist.quantiles(), guard.moves()))
}

/// `eha bench uds-peer OURS THEIRS RIG`: answers each sensor datagram with the rig's law.
pub fn uds_peer(ours: &Path, theirs: &Path, rig: &Path) -> Result<(), Failure> {
    let rig = load_rig_file(rig, &[])?;
    let mut law = Law::new(&rig).map_err(|e| Failure::Usage(e.to_string()))?;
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

/// The real-time benches' watchdog, whatever the rig file says: a latched trip at a VM stall
/// would end the measurement (a tripped station measures no round trip), so the benches ride
/// through 1000 ticks (200 ms at 5 kHz); misses and trips are counted and reported.
const BENCH_WATCHDOG_TICKS: u32 = 1000;

pub(crate) fn bench_watchdog() -> String {
    format!("station.watchdog_misses={BENCH_WATCHDOG_TICKS}")
}

pub fn bench_loop(args: &LoopArgs) -> Result<(), Failure> {
    if !(args.rate.is_finite() && args.rate >= 10.0 && args.rate <= 50_000.0) {
        return Err(Failure::Usage(format!(
            "--rate {}: must be in [10, 50000] Hz",
            args.rate
        )));
    }
    positive("--seconds", args.seconds, " s")?;
    if !args.controller.is_empty() {
        return controller::bench_controllers(args);
    }
    let rig = load_rig_file(&args.rig, &[])?;
    let rig_name = if args.rig == Path::new(DEFAULT_RIG) {
        "the default rig".to_string()
    } else {
        format!("rig {}", args.rig.display())
    };
    let run = || -> anyhow::Result<Report> {
        let tmp = Scratch::new("loop")?;
        let ts = format!("rig.ts={}", 1.0 / args.rate);
        let secs = args.seconds.to_string();
        eprintln!(
            "iceoryx2 round trip: {secs} s at {} Hz (real rig, no recorder, no viewer) ...",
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
                // Station and controller alone, as the socket baseline is two processes; what
                // a viewer adds to the round trip is `eha bench viewer`'s measurement.
                "--set",
                "viewer.mode=off",
                "--set",
                &bench_watchdog(),
            ],
        )?;
        eprintln!("Unix-socket round trip: {secs} s at {} Hz ...", args.rate);
        let (uds, uds_phase_moves) = uds_round_trip(&args.rig, args.rate, args.seconds)?;
        eprintln!(
            "lockstep real-time factor: 20 s of {rig_name}, with and without recorder and viewer, and in one process ..."
        );
        let factor = |v: &serde_json::Value| {
            let ticks = v["ticks"].as_f64().unwrap_or(0.0);
            ticks * rig.rig.ts / v["loop_wall_s"].as_f64().unwrap_or(f64::INFINITY)
        };
        // CPU time of a reader over the run (its start, some 20 ms, included), per tick; none
        // for a reader the rig file does not run.
        let cpu_per_tick = |dir: &Path,
                            stage: Stage,
                            runs: bool,
                            station: &serde_json::Value|
         -> anyhow::Result<Option<f64>> {
            if !runs {
                return Ok(None);
            }
            let path = dir.join(format!("{stage}.json"));
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("the lockstep run's {stage} wrote no report"))?;
            let report: serde_json::Value =
                serde_json::from_str(&text).with_context(|| path.display().to_string())?;
            let cpu = report["cpu_s"]
                .as_f64()
                .with_context(|| format!("{}: no cpu_s", path.display()))?;
            let ticks = station["ticks"].as_f64().unwrap_or(0.0).max(1.0);
            Ok(Some(cpu / ticks * 1e6))
        };
        let records = rig.recorder.enabled;
        let views = rig.viewer.mode != eha_config::ViewerMode::Off;
        let mut lockstep = LockstepRuns::default();
        let (mut recorder_cpu, mut viewer_cpu) = (Vec::new(), Vec::new());
        for round in 0..LOCKSTEP_ROUNDS {
            for (name, extra, runs) in [
                ("default", &[][..], &mut lockstep.default),
                (
                    "without-recorder",
                    &["--set", "recorder.enabled=false"][..],
                    &mut lockstep.without_recorder,
                ),
                (
                    "without-readers",
                    &[
                        "--set",
                        "recorder.enabled=false",
                        "--set",
                        "viewer.mode=off",
                    ][..],
                    &mut lockstep.without_readers,
                ),
            ] {
                let dir = tmp.join(&format!("lockstep-{name}-{round}"));
                let mut up = vec!["--lockstep", "--duration", "20"];
                up.extend_from_slice(extra);
                let station = run_rig(&args.rig, &dir, &up)?;
                runs.push(factor(&station));
                if name == "default" {
                    recorder_cpu.extend(cpu_per_tick(&dir, Stage::Recorder, records, &station)?);
                    viewer_cpu.extend(cpu_per_tick(&dir, Stage::Viewer, views, &station)?);
                }
            }
        }
        let in_process = eha_plant::realtime_factor(&rig, 20.0, 3)?;
        let iox = quantiles_of(&rt);
        Ok(Report {
            machine: machine(),
            rate_hz: args.rate,
            seconds: args.seconds,
            iceoryx2_deadline_misses: rt["deadline_misses"].as_u64().unwrap_or(0),
            iceoryx2_trips: rt["trips"].as_u64().unwrap_or(0),
            iceoryx2_phase_moves: rt["phase_moves"].as_u64().unwrap_or(0),
            uds_phase_moves,
            ratio_p99: uds.p99 as f64 / iox.p99.max(1) as f64,
            iceoryx2: iox.into(),
            uds: uds.into(),
            lockstep_realtime_factor: median(&lockstep.default),
            lockstep_realtime_factor_without_recorder: median(&lockstep.without_recorder),
            lockstep_realtime_factor_without_readers: median(&lockstep.without_readers),
            lockstep_recorder_cpu_us_per_tick: (!recorder_cpu.is_empty())
                .then(|| median(&recorder_cpu)),
            lockstep_viewer_cpu_us_per_tick: (!viewer_cpu.is_empty()).then(|| median(&viewer_cpu)),
            lockstep_runs: lockstep,
            in_process_realtime_factor: in_process,
        })
    };
    let report = run().map_err(Failure::Runtime)?;
    println!("machine: {}", report.machine);
    print_latencies(
        &format!(
            "round trip at {} Hz over {} s",
            report.rate_hz, report.seconds
        ),
        &[
            ("iceoryx2".into(), &report.iceoryx2),
            ("unix socket".into(), &report.uds),
        ],
    );
    println!(
        "  p99 ratio (unix socket / iceoryx2): {:.1}x; iceoryx2 deadline misses: {}",
        report.ratio_p99, report.iceoryx2_deadline_misses
    );
    println!(
        "  schedule moved by half a tick ({}): iceoryx2 {}, unix socket {}",
        PhaseGuard::rule(),
        report.iceoryx2_phase_moves,
        report.uds_phase_moves
    );
    if report.iceoryx2_trips > 0 {
        println!(
            "  the iceoryx2 run's station tripped: its numbers cover only the {} round trips before the trip (this machine stalled for over {BENCH_WATCHDOG_TICKS} ticks); run it again",
            report.iceoryx2.samples
        );
    }
    let runs = &report.lockstep_runs;
    println!(
        "lockstep, {rig_name}, median of {LOCKSTEP_ROUNDS} runs each: {:.0}x real time ({}); without the recorder {:.0}x ({}); without recorder and viewer {:.0}x ({}); in one process, no bus, {:.0}x",
        report.lockstep_realtime_factor,
        range(&runs.default),
        report.lockstep_realtime_factor_without_recorder,
        range(&runs.without_recorder),
        report.lockstep_realtime_factor_without_readers,
        range(&runs.without_readers),
        report.in_process_realtime_factor
    );
    let us = |v: Option<f64>| v.map_or("not run".into(), |v| format!("{v:.2} µs"));
    println!(
        "  the readers' CPU per tick in {rig_name}, start-up included: recorder {}, viewer {} (with two cores and two polling loop processes, the loop waits about that long on top of its own tick)",
        us(report.lockstep_recorder_cpu_us_per_tick),
        us(report.lockstep_viewer_cpu_us_per_tick)
    );
    write_json(args.json.as_deref(), &report)
}

/// Resident memory of a process, bytes.
fn rss_bytes(pid: i32) -> Option<u64> {
    eha_runtime::child::proc_stat(u32::try_from(pid).ok()?).map(|p| p.rss_bytes)
}

/// The pid of the stage `stage` of the run in `dir`.
fn stage_pid(dir: &Path, stage: Stage) -> Option<i32> {
    let needle = dir.display().to_string();
    for e in std::fs::read_dir("/proc").ok()?.filter_map(|e| e.ok()) {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
        if cmd.contains(&format!(" {stage} ")) && cmd.contains(&needle) {
            return Some(pid);
        }
    }
    None
}

#[derive(Debug, Serialize)]
struct ViewerBench {
    machine: String,
    seconds: f64,
    /// One entry per pair of runs (without, then with the viewer).
    without_viewer: Vec<Latency>,
    with_viewer: Vec<Latency>,
    /// Median p99 with / median p99 without.
    ratio_p99: f64,
    /// (s since start, bytes) of the viewer of the last run.
    viewer_rss_bytes: Vec<(f64, u64)>,
    viewer_dropped: u64,
}

pub fn bench_viewer(args: &ViewerArgs) -> Result<(), Failure> {
    if !(args.seconds.is_finite() && args.seconds >= 2.0) {
        return Err(Failure::Usage(format!(
            "--seconds {}: must be >= 2",
            args.seconds
        )));
    }
    if args.runs == 0 {
        return Err(Failure::Usage("--runs 0: must be >= 1".into()));
    }
    load_rig_file(&args.rig, &[])?;
    let run = || -> anyhow::Result<ViewerBench> {
        let tmp = Scratch::new("viewer")?;
        let secs = args.seconds.to_string();
        let mut bench = ViewerBench {
            machine: machine(),
            seconds: args.seconds,
            without_viewer: Vec::new(),
            with_viewer: Vec::new(),
            ratio_p99: 0.0,
            viewer_rss_bytes: Vec::new(),
            viewer_dropped: 0,
        };
        // Interleaved pairs, so that slow drifts of the machine hit both alike.
        for k in 0..args.runs {
            eprintln!(
                "pair {}/{}: {secs} s without the viewer, then {secs} s with it ...",
                k + 1,
                args.runs
            );
            let bare = run_rig(
                &args.rig,
                &tmp.join("bare"),
                &["--duration", &secs, "--set", "viewer.mode=off"],
            )?;
            bench.without_viewer.push(quantiles_of(&bare).into());
            let dir = tmp.join("viewer");
            let mut child = up_command(
                &args.rig,
                &dir,
                &["--duration", &secs, "--set", "viewer.mode=save"],
            )?
            .spawn()?;
            let t0 = std::time::Instant::now();
            let mut rss = Vec::new();
            let mut pid = None;
            while child.try_wait()?.is_none() {
                if pid.is_none() {
                    pid = stage_pid(&dir, Stage::Viewer);
                }
                if let Some(bytes) = pid.and_then(rss_bytes) {
                    let t = t0.elapsed().as_secs_f64();
                    let every = (args.seconds / 10.0).max(1.0);
                    if rss
                        .last()
                        .is_none_or(|(last, _): &(f64, u64)| t - last >= every)
                    {
                        rss.push((t, bytes));
                    }
                }
                std::thread::sleep(Duration::from_millis(100));
            }
            let with: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(dir.join("station.json"))?)?;
            let viewer: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(dir.join("viewer.json"))?)?;
            bench.with_viewer.push(quantiles_of(&with).into());
            bench.viewer_rss_bytes = rss;
            bench.viewer_dropped = viewer["dropped"].as_u64().unwrap_or(0);
        }
        let p99 = |runs: &[Latency]| median(&runs.iter().map(|l| l.p99_ns).collect::<Vec<_>>());
        let (a, b) = (p99(&bench.without_viewer), p99(&bench.with_viewer));
        bench.ratio_p99 = b as f64 / a.max(1) as f64;
        Ok(bench)
    };
    let r = run().map_err(Failure::Runtime)?;
    println!("machine: {}", r.machine);
    let rows: Vec<(String, &Latency)> = r
        .without_viewer
        .iter()
        .zip(&r.with_viewer)
        .enumerate()
        .flat_map(|(k, (a, b))| {
            [
                (format!("{} without viewer", k + 1), a),
                (format!("{} with viewer", k + 1), b),
            ]
        })
        .collect();
    print_latencies(
        &format!(
            "round trip, {} pair(s) of {} s real-time runs",
            r.without_viewer.len(),
            r.seconds
        ),
        &rows,
    );
    println!("  median p99 ratio (with / without): {:.2}", r.ratio_p99);
    println!(
        "viewer resident memory (last run): {}; samples it missed: {}",
        r.viewer_rss_bytes
            .iter()
            .map(|(t, b)| format!("{:.0} s {:.1} MiB", t, *b as f64 / (1 << 20) as f64))
            .collect::<Vec<_>>()
            .join(", "),
        r.viewer_dropped
    );
    write_json(args.json.as_deref(), &r)
}

#[derive(Debug, Serialize)]
struct UdpReport {
    machine: String,
    rate_hz: f64,
    seconds: f64,
    /// At the DAQ board: input frame sent → the output frame answering it received.
    daq_round_trip: Latency,
    /// At the io station: sensor sample published → command received (the iceoryx2 leg).
    station_round_trip: Latency,
    /// Ticks whose answer reached the board after 90 % of the tick.
    daq_late: u64,
    deadline_misses: u64,
    frames_lost: u64,
}

/// `eha bench udp`: one real-time run of the hardware path, without recorder or viewer.
pub fn bench_udp(args: &UdpArgs) -> Result<(), Failure> {
    positive("--seconds", args.seconds, " s")?;
    let rig = load_rig_file(&args.rig, &[])?;
    if !rig.station.io.emulated_daq {
        return Err(Failure::Usage(format!(
            "{}: the bench needs station.io.emulated_daq = true (the board reports the round trip)",
            args.rig.display()
        )));
    }
    let run = || -> anyhow::Result<UdpReport> {
        let tmp = Scratch::new("udp")?;
        let dir = tmp.join("run");
        let secs = args.seconds.to_string();
        eprintln!(
            "hardware path over UDP: {secs} s at {} Hz ...",
            1.0 / rig.rig.ts
        );
        let station = run_rig(
            &args.rig,
            &dir,
            &[
                "--duration",
                &secs,
                "--set",
                "recorder.enabled=false",
                "--set",
                "viewer.mode=off",
            ],
        )?;
        let read = |name: &str| -> anyhow::Result<serde_json::Value> {
            let path = dir.join(name);
            let text =
                std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?;
            Ok(serde_json::from_str(&text)?)
        };
        let (daq, io) = (read("daq.json")?, read("io.json")?);
        Ok(UdpReport {
            machine: machine(),
            rate_hz: 1.0 / rig.rig.ts,
            seconds: args.seconds,
            daq_round_trip: quantiles_of(&daq).into(),
            station_round_trip: quantiles_of(&station).into(),
            daq_late: daq["late"].as_u64().unwrap_or(0),
            deadline_misses: station["deadline_misses"].as_u64().unwrap_or(0),
            frames_lost: io["lost"].as_u64().unwrap_or(0),
        })
    };
    let report = run().map_err(Failure::Runtime)?;
    println!("machine: {}", report.machine);
    print_latencies(
        &format!(
            "round trip at {} Hz over {} s",
            report.rate_hz, report.seconds
        ),
        &[
            (
                "input frame → output frame, at the DAQ".into(),
                &report.daq_round_trip,
            ),
            (
                "sample → command, at the io station".into(),
                &report.station_round_trip,
            ),
        ],
    );
    println!(
        "  answers after 90 % of the tick: {}; deadline misses: {}; frames lost: {}",
        report.daq_late, report.deadline_misses, report.frames_lost
    );
    write_json(args.json.as_deref(), &report)
}

#[derive(Debug, Serialize)]
struct SoakBench {
    machine: String,
    minutes: f64,
    ticks: u64,
    seq_gaps: u64,
    deadline_misses: u64,
    trips: u64,
    rtt_ns: Quantiles,
    /// The station's round-trip histogram: (upper bound ns, count) per power-of-two bucket.
    rtt_histogram: Vec<(u64, u64)>,
    /// Per stage: resident memory after warm-up and at the end, bytes.
    rss_bytes: std::collections::BTreeMap<String, (u64, u64)>,
}

/// After this long the stages have touched their buffers: memory measured from here on.
const SOAK_WARM_UP: Duration = Duration::from_secs(10);

pub fn bench_soak(args: &SoakArgs) -> Result<(), Failure> {
    positive("--minutes", args.minutes, " min")?;
    let rig = load_rig_file(&args.rig, &[])?;
    let run = || -> anyhow::Result<SoakBench> {
        let tmp = Scratch::new("soak")?;
        let dir = tmp.join("run");
        let seconds = args.minutes * 60.0;
        eprintln!(
            "soak: {:.1} min in real time at {:.0} Hz ...",
            args.minutes,
            1.0 / rig.rig.ts
        );
        let mut child = up_command(
            &args.rig,
            &dir,
            &[
                "--duration",
                &seconds.to_string(),
                "--set",
                "viewer.mode=off",
                "--set",
                &bench_watchdog(),
            ],
        )?
        .spawn()?;
        let t0 = std::time::Instant::now();
        let stages = [Stage::Recorder, Stage::Controller, Stage::Plant];
        let mut pids: std::collections::BTreeMap<Stage, i32> = Default::default();
        let mut rss: std::collections::BTreeMap<String, (u64, u64)> = Default::default();
        let mut warm = false;
        while child.try_wait()?.is_none() {
            for s in stages {
                if !pids.contains_key(&s)
                    && let Some(p) = stage_pid(&dir, s)
                {
                    pids.insert(s, p);
                }
            }
            let after_warm_up = t0.elapsed() >= SOAK_WARM_UP;
            for (s, pid) in &pids {
                if let Some(bytes) = rss_bytes(*pid) {
                    let e = rss.entry(s.name().to_string()).or_insert((bytes, bytes));
                    if after_warm_up && !warm {
                        e.0 = bytes;
                    }
                    e.1 = bytes;
                }
            }
            warm |= after_warm_up;
            std::thread::sleep(Duration::from_millis(500));
        }
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json"))?)?;
        let station: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("station.json"))?)?;
        let histogram = station["rtt_histogram"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|b| Some((b[0].as_u64()?, b[1].as_u64()?)))
                    .collect()
            })
            .unwrap_or_default();
        Ok(SoakBench {
            machine: machine(),
            minutes: args.minutes,
            ticks: summary["ticks"].as_u64().unwrap_or(0),
            seq_gaps: summary["seq_gaps"].as_u64().unwrap_or(0),
            deadline_misses: summary["deadline_misses"].as_u64().unwrap_or(0),
            trips: summary["trips"].as_u64().unwrap_or(0),
            rtt_ns: quantiles_of(&station),
            rtt_histogram: histogram,
            rss_bytes: rss,
        })
    };
    let report = run().map_err(Failure::Runtime)?;
    println!("soak on {}", report.machine);
    println!(
        "  {:.1} min, {} ticks: seq gaps {}, deadline misses {}, trips {}",
        report.minutes, report.ticks, report.seq_gaps, report.deadline_misses, report.trips
    );
    println!("  {}", report.rtt_ns.round_trip_line());
    for (bound, count) in &report.rtt_histogram {
        println!("    < {:>9.1} µs: {count}", *bound as f64 / 1e3);
    }
    for (stage, (start, end)) in &report.rss_bytes {
        println!(
            "  {stage:<10} resident memory after warm-up {:.1} MiB, at the end {:.1} MiB ({:+.1} MiB)",
            *start as f64 / 1048576.0,
            *end as f64 / 1048576.0,
            (*end as f64 - *start as f64) / 1048576.0
        );
    }
    write_json(args.json.as_deref(), &report)
}

/// Writes a benchmark's report as JSON to `--json FILE`, if given.
pub(crate) fn write_json(path: Option<&Path>, report: &impl Serialize) -> Result<(), Failure> {
    let Some(path) = path else { return Ok(()) };
    let text = serde_json::to_string_pretty(report).map_err(|e| Failure::Runtime(e.into()))?;
    std::fs::write(path, text).map_err(|e| Failure::Usage(format!("{}: {e}", path.display())))
}
