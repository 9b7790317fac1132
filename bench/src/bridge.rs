//! `eha bench bridge`: the loop's round trip with and without the bridge, interleaved in one
//! invocation. With the bridge a remote recorder (`eha recorder --remote`, on loopback) is
//! attached and stopped with SIGSTOP for 1 s mid-run, and this process subscribes too: it
//! takes each sensor block both off the bus and from Zenoh, so the difference is the time
//! the bridge path adds from the bus to a remote subscriber.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use eha_msg::{Block, Message, SensorSample};
use eha_runtime::stage::{Failure, load_rig_file, positive};
use serde::Serialize;

use crate::{Scratch, exe, machine, median, quantiles_of, up_command, write_json};

#[derive(Args, Debug, Clone)]
pub struct BridgeArgs {
    /// Seconds of each real-time run.
    #[arg(allow_negative_numbers = true, long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Pairs of runs (without, then with the bridge), interleaved.
    #[arg(allow_negative_numbers = true, long, default_value_t = 3)]
    pub pairs: u32,
    /// Also write the results as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Rig file.
    #[arg(long, default_value = eha_config::DEFAULT_RIG)]
    pub rig: PathBuf,
}

#[derive(Debug, Default, Serialize)]
struct Pair {
    p99_without_ns: u64,
    p99_with_ns: u64,
    p50_without_ns: u64,
    p50_with_ns: u64,
    misses_without: u64,
    misses_with: u64,
    /// The bridge process's CPU over the run's ticks, ns per tick.
    bridge_cpu_ns_per_tick: f64,
    bridge_dropped: u64,
    /// The stopped remote recorder's rows and the ticks its log lacks.
    remote_rows: u64,
    remote_gaps: u64,
    /// Bus → remote subscriber, per sensor block, µs.
    latency_p50_us: f64,
    latency_p99_us: f64,
}

#[derive(Debug, Serialize)]
struct Report {
    machine: String,
    seconds: f64,
    pairs: Vec<Pair>,
    /// Median over pairs of p99 with / p99 without.
    p99_ratio: f64,
}

pub fn bench_bridge(args: &BridgeArgs) -> Result<(), Failure> {
    positive("--seconds", args.seconds, " s")?;
    if args.seconds < 4.0 || args.pairs == 0 {
        return Err(Failure::Usage(
            "--seconds must be >= 4 and --pairs >= 1".into(),
        ));
    }
    load_rig_file(&args.rig, &[])?;
    let r = run(args).map_err(Failure::Runtime)?;
    print(&r);
    write_json(args.json.as_deref(), &r)
}

fn run(args: &BridgeArgs) -> anyhow::Result<Report> {
    let tmp = Scratch::new("bridge")?;
    let secs = args.seconds.to_string();
    let mut pairs = Vec::new();
    for k in 0..args.pairs {
        eprintln!(
            "pair {}/{}: {secs} s without the bridge, then {secs} s with it ...",
            k + 1,
            args.pairs
        );
        let bare = crate::run_rig(
            &args.rig,
            &tmp.join("bare"),
            &["--duration", &secs, "--set", "viewer.mode=off"],
        )?;
        let mut pair = Pair {
            p99_without_ns: quantiles_of(&bare).p99,
            p50_without_ns: quantiles_of(&bare).p50,
            misses_without: bare["deadline_misses"].as_u64().unwrap_or(0),
            ..Default::default()
        };
        with_bridge(args, &tmp.join("bridged"), &tmp.join("remote"), &mut pair)?;
        pairs.push(pair);
    }
    let ratios: Vec<f64> = pairs
        .iter()
        .map(|p| p.p99_with_ns as f64 / p.p99_without_ns.max(1) as f64)
        .collect();
    Ok(Report {
        machine: machine(),
        seconds: args.seconds,
        p99_ratio: median(&ratios),
        pairs,
    })
}

/// One run with the bridge, a remote recorder stopped for 1 s, and this process measuring.
fn with_bridge(
    args: &BridgeArgs,
    dir: &Path,
    remote_dir: &Path,
    pair: &mut Pair,
) -> anyhow::Result<()> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let rig_id = format!("bench-{}", std::process::id());
    let secs = args.seconds.to_string();
    let listen = format!("bridge.listen=[\"{endpoint}\"]");
    let mut up = up_command(
        &args.rig,
        dir,
        &[
            "--duration",
            &secs,
            "--set",
            "viewer.mode=off",
            "--set",
            "bridge.enabled=true",
            "--set",
            &listen,
        ],
    )?
    .spawn()?;
    let _ = std::fs::remove_dir_all(remote_dir);
    let recorder = Command::new(exe()?)
        .arg("recorder")
        .arg(&args.rig)
        .args(["--rig-id", &rig_id, "--remote", &endpoint, "--out"])
        .arg(remote_dir)
        .stdout(Stdio::null())
        .spawn()?;
    let latencies = probe(&rig_id, &endpoint, args.seconds, &recorder)?;
    let status = up.wait()?;
    let recorder_status = wait_for(recorder, Duration::from_secs(30))?;
    anyhow::ensure!(status.success(), "eha up with the bridge: {status}");
    anyhow::ensure!(
        recorder_status.success(),
        "the remote recorder: {recorder_status}"
    );
    let station = json(&dir.join("station.json"))?;
    let bridge = json(&dir.join("bridge.json"))?;
    let remote = json(&remote_dir.join("recorder.json"))?;
    let ticks = station["ticks"].as_u64().unwrap_or(1).max(1);
    pair.p99_with_ns = quantiles_of(&station).p99;
    pair.p50_with_ns = quantiles_of(&station).p50;
    pair.misses_with = station["deadline_misses"].as_u64().unwrap_or(0);
    pair.bridge_cpu_ns_per_tick = bridge["cpu_s"].as_f64().unwrap_or(0.0) * 1e9 / ticks as f64;
    pair.bridge_dropped = bridge["dropped"].as_u64().unwrap_or(0);
    pair.remote_rows = remote["rows"].as_u64().unwrap_or(0);
    pair.remote_gaps = remote["seq_gaps"].as_u64().unwrap_or(0);
    let q = |p: f64| {
        let mut v = latencies.clone();
        v.sort_by(f64::total_cmp);
        v.get(((v.len() as f64 - 1.0) * p).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    (pair.latency_p50_us, pair.latency_p99_us) = (q(0.5), q(0.99));
    Ok(())
}

fn json(path: &Path) -> anyhow::Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    Ok(serde_json::from_str(&text)?)
}

fn wait_for(mut child: Child, limit: Duration) -> anyhow::Result<std::process::ExitStatus> {
    let t0 = Instant::now();
    loop {
        if let Some(s) = child.try_wait()? {
            return Ok(s);
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            anyhow::bail!("did not stop within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Takes the sensor blocks off the bus and from Zenoh until the run ends, stopping the remote
/// recorder for 1 s half-way; the bus → Zenoh delay of each block, µs (polled every 100 µs).
fn probe(rig_id: &str, endpoint: &str, seconds: f64, recorder: &Child) -> anyhow::Result<Vec<f64>> {
    let remote =
        eha_bridge::remote::Remote::connect(endpoint, rig_id, None, Duration::from_secs(20))?;
    let feed = remote.subscribe(4096)?;
    let bus = eha_bus::Bus::open(rig_id, &format!("bench-probe-{}", std::process::id()))?;
    let local = bus
        .block_reader::<SensorSample>()
        .reader(eha_bus::Reader::BestEffort)
        .create()?;
    let mut seen: std::collections::HashMap<u64, Instant> = Default::default();
    let mut latencies = Vec::new();
    let t0 = Instant::now();
    let mut stopped = false;
    let pid = recorder.id() as i32;
    while t0.elapsed().as_secs_f64() < seconds + 2.0 {
        let half = t0.elapsed().as_secs_f64() > seconds / 2.0;
        if half && !stopped {
            // SAFETY: kill(2) on the pid of a child this process spawned and has not reaped.
            unsafe { libc::kill(pid, libc::SIGSTOP) };
            stopped = true;
        }
        if stopped && t0.elapsed().as_secs_f64() > seconds / 2.0 + 1.0 {
            // SAFETY: as above.
            unsafe { libc::kill(pid, libc::SIGCONT) };
        }
        while let Some(b) = local.try_recv()? {
            if let Some(first) = b.rows().first() {
                seen.insert(first.seq, Instant::now());
            }
        }
        while let Some(i) = feed.try_recv()? {
            if i.topic != SensorSample::BLOCK_TOPIC {
                continue;
            }
            let b: Block<SensorSample> = i.decode()?;
            if let Some(at) = b.rows().first().and_then(|r| seen.remove(&r.seq)) {
                latencies.push(at.elapsed().as_secs_f64() * 1e6);
            }
        }
        std::thread::sleep(Duration::from_micros(100));
    }
    Ok(latencies)
}

fn print(r: &Report) {
    let us = |ns: u64| ns as f64 / 1e3;
    println!("machine: {}", r.machine);
    println!(
        "loop round trip, {} pair(s) of {} s real-time runs (µs):",
        r.pairs.len(),
        r.seconds
    );
    println!(
        "  {:>4} {:>9} {:>9} {:>9} {:>9} {:>7} {:>7} {:>10} {:>8} {:>9} {:>9} {:>9}",
        "pair",
        "p50 bare",
        "p50 brdg",
        "p99 bare",
        "p99 brdg",
        "miss b",
        "miss br",
        "bridge ns",
        "dropped",
        "remote gaps",
        "e2e p50",
        "e2e p99"
    );
    for (k, p) in r.pairs.iter().enumerate() {
        println!(
            "  {:>4} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>7} {:>7} {:>10.0} {:>8} {:>11} {:>9.0} {:>9.0}",
            k + 1,
            us(p.p50_without_ns),
            us(p.p50_with_ns),
            us(p.p99_without_ns),
            us(p.p99_with_ns),
            p.misses_without,
            p.misses_with,
            p.bridge_cpu_ns_per_tick,
            p.bridge_dropped,
            p.remote_gaps,
            p.latency_p50_us,
            p.latency_p99_us
        );
    }
    println!(
        "  median over pairs of p99 with / without the bridge: {:.2} (target <= 1.10)",
        r.p99_ratio
    );
    println!(
        "  (bridge ns: the bridge's CPU per tick; e2e: bus -> remote subscriber on loopback per sensor block, polled every 100 µs; the remote recorder was stopped for 1 s mid-run)"
    );
}
