//! `eha bench controller --command PROGRAM`: the built-in law against a controller of your own
//! (`law = "external"`), interleaved in one invocation: the real-time round trip (station and
//! controller alone, 5 kHz) and the lockstep factor (no recorder, no viewer) of each.

use std::path::{Path, PathBuf};

use clap::Args;
use eha_runtime::stage::{Failure, load_rig_file, positive};
use serde::Serialize;

use crate::{Scratch, bench_watchdog, machine, median, quantiles_of, run_rig, write_json};

#[derive(Args, Debug, Clone)]
pub struct ControllerArgs {
    /// The controller to compare, e.g. target/release/pid-controller.
    #[arg(long, value_name = "PROGRAM")]
    pub command: PathBuf,
    /// Seconds of each real-time run.
    #[arg(allow_negative_numbers = true, long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Rounds of the two controllers, interleaved.
    #[arg(allow_negative_numbers = true, long, default_value_t = 3)]
    pub rounds: u32,
    /// Also write the results as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Rig file.
    #[arg(long, default_value = eha_config::DEFAULT_RIG)]
    pub rig: PathBuf,
}

/// One controller's runs.
#[derive(Debug, Default, Serialize)]
struct Runs {
    p50_ns: Vec<u64>,
    p99_ns: Vec<u64>,
    lockstep: Vec<f64>,
}

#[derive(Debug, Serialize)]
struct Report {
    machine: String,
    command: String,
    builtin: Runs,
    external: Runs,
    /// External p50 over built-in p50, medians. `lockstep` is simulated seconds per wall
    /// second.
    p50_ratio: f64,
}

pub fn bench_controller(args: &ControllerArgs) -> Result<(), Failure> {
    positive("--seconds", args.seconds, " s")?;
    if args.rounds == 0 {
        return Err(Failure::Usage("--rounds 0: must be >= 1".into()));
    }
    let rig = load_rig_file(&args.rig, &[])?;
    let command = std::path::absolute(&args.command)
        .ok()
        .filter(|p| p.exists())
        .ok_or_else(|| {
            Failure::Usage(format!("--command {}: not found", args.command.display()))
        })?;
    let external = [
        "--set".to_string(),
        "controller.law=\"external\"".to_string(),
        "--set".to_string(),
        format!("controller.command=[\"{}\"]", command.display()),
    ];
    let run = || -> anyhow::Result<Report> {
        let tmp = Scratch::new("controller")?;
        let (mut builtin, mut ext) = (Runs::default(), Runs::default());
        for round in 0..args.rounds {
            for (name, extra, runs) in [
                ("builtin", &[][..], &mut builtin),
                ("external", &external[..], &mut ext),
            ] {
                eprintln!("round {}: {name} ...", round + 1);
                measure(
                    &args.rig,
                    &tmp.join(&format!("{name}-{round}")),
                    args,
                    extra,
                    rig.rig.ts,
                    runs,
                )?;
            }
        }
        let ratio = median(&ext.p50_ns) as f64 / median(&builtin.p50_ns).max(1) as f64;
        Ok(Report {
            machine: machine(),
            command: command.display().to_string(),
            builtin,
            external: ext,
            p50_ratio: ratio,
        })
    };
    let report = run().map_err(Failure::Runtime)?;
    print(&report);
    write_json(args.json.as_deref(), &report)
}

/// A real-time run and a lockstep run of the rig with `extra` flags.
fn measure(
    rig: &Path,
    dir: &Path,
    args: &ControllerArgs,
    extra: &[String],
    ts: f64,
    runs: &mut Runs,
) -> anyhow::Result<()> {
    let secs = args.seconds.to_string();
    let alone = [
        "--set",
        "recorder.enabled=false",
        "--set",
        "viewer.mode=off",
    ];
    let mut rt: Vec<&str> = vec!["--duration", &secs, "--set"];
    let watchdog = bench_watchdog();
    rt.push(&watchdog);
    rt.extend_from_slice(&alone);
    rt.extend(extra.iter().map(String::as_str));
    let q = quantiles_of(&run_rig(rig, &dir.join("realtime"), &rt)?);
    runs.p50_ns.push(q.p50);
    runs.p99_ns.push(q.p99);
    let mut ls: Vec<&str> = vec!["--lockstep", "--duration", "20"];
    ls.extend_from_slice(&alone);
    ls.extend(extra.iter().map(String::as_str));
    let station = run_rig(rig, &dir.join("lockstep"), &ls)?;
    let ticks = station["ticks"].as_f64().unwrap_or(0.0);
    let wall = station["loop_wall_s"].as_f64().unwrap_or(f64::INFINITY);
    runs.lockstep.push(ticks * ts / wall);
    Ok(())
}

fn print(r: &Report) {
    let us = |v: &[u64]| {
        let lo = v.iter().min().copied().unwrap_or(0) as f64 / 1e3;
        let hi = v.iter().max().copied().unwrap_or(0) as f64 / 1e3;
        format!("{:.1} µs ({lo:.1}-{hi:.1})", median(v) as f64 / 1e3)
    };
    let factor = |f: &[f64]| {
        let lo = f.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = f.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        format!("{:.0}x ({lo:.0}-{hi:.0}x)", median(f))
    };
    println!("machine: {}", r.machine);
    println!(
        "controller: built-in law against {}, interleaved, median (range)",
        r.command
    );
    for (name, runs) in [("built-in", &r.builtin), ("external", &r.external)] {
        println!(
            "  {name:<9} round trip p50 {}, p99 {}; lockstep {}",
            us(&runs.p50_ns),
            us(&runs.p99_ns),
            factor(&runs.lockstep)
        );
    }
    println!("  p50 external / built-in: {:.2}", r.p50_ratio);
}
