//! `eha bench loop --controller PROGRAM [--controller PROGRAM]...`: the built-in law against
//! controllers of your own (`law = "external"`, a Rust one through the SDK, a Python one),
//! interleaved in one invocation: the real-time round trip (station and controller alone, at
//! `--rate`) and the lockstep factor (no recorder, no viewer) of each.

use std::path::{Path, PathBuf};

use eha_runtime::stage::{Failure, load_rig_file};
use serde::Serialize;

use crate::{
    LOCKSTEP_ROUNDS, LoopArgs, Scratch, bench_watchdog, machine, median, quantiles_of, run_rig,
    write_json,
};

/// One controller's runs.
#[derive(Debug, Default, Serialize)]
struct Runs {
    p50_ns: Vec<u64>,
    p99_ns: Vec<u64>,
    lockstep: Vec<f64>,
}

/// An external controller's runs.
#[derive(Debug, Serialize)]
struct External {
    command: String,
    runs: Runs,
    /// Its p50 over the built-in law's, medians.
    p50_ratio: f64,
}

/// `lockstep` is simulated seconds per wall second.
#[derive(Debug, Serialize)]
struct Report {
    machine: String,
    builtin: Runs,
    external: Vec<External>,
}

pub fn bench_controllers(args: &LoopArgs) -> Result<(), Failure> {
    let rig = load_rig_file(&args.rig, &[])?;
    let externals = args
        .controller
        .iter()
        .map(|c| external_flags(c))
        .collect::<Result<Vec<_>, _>>()?;
    let run = || -> anyhow::Result<Report> {
        let tmp = Scratch::new("controller")?;
        let mut builtin = Runs::default();
        let mut runs: Vec<Runs> = externals.iter().map(|_| Runs::default()).collect();
        for round in 0..LOCKSTEP_ROUNDS {
            let legs = std::iter::once((&[][..], &mut builtin))
                .chain(externals.iter().map(|e| &e[..]).zip(runs.iter_mut()));
            for (k, (extra, runs)) in legs.enumerate() {
                eprintln!("round {}: controller {k} ...", round + 1);
                let dir = tmp.join(&format!("{k}-{round}"));
                measure(&args.rig, &dir, args, extra, rig.rig.ts, runs)?;
            }
        }
        let base = median(&builtin.p50_ns).max(1) as f64;
        let external = args
            .controller
            .iter()
            .zip(runs)
            .map(|(command, runs)| External {
                command: command.clone(),
                p50_ratio: median(&runs.p50_ns) as f64 / base,
                runs,
            })
            .collect();
        Ok(Report {
            machine: machine(),
            builtin,
            external,
        })
    };
    let report = run().map_err(Failure::Runtime)?;
    print(&report);
    write_json(args.json.as_deref(), &report)
}

/// The `--set` flags that put `command` (a command line split at spaces) in the controller's
/// place; a usage error if its program is not there.
fn external_flags(command: &str) -> Result<Vec<String>, Failure> {
    let words: Vec<&str> = command.split_whitespace().collect();
    let program = words.first().map(PathBuf::from).unwrap_or_default();
    let program = std::path::absolute(&program)
        .ok()
        .filter(|p| p.is_file())
        .ok_or_else(|| Failure::Usage(format!("--controller {command}: program not found")))?;
    let rest = words[1..].iter().map(|w| format!(", \"{w}\""));
    let list = format!("[\"{}\"{}]", program.display(), rest.collect::<String>());
    Ok(vec![
        "--set".into(),
        "controller.law=\"external\"".into(),
        "--set".into(),
        format!("controller.command={list}"),
    ])
}

/// A real-time run and a lockstep run of the rig with `extra` flags.
fn measure(
    rig: &Path,
    dir: &Path,
    args: &LoopArgs,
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
    let rate = format!("rig.ts={}", 1.0 / args.rate);
    let watchdog = bench_watchdog();
    let mut rt: Vec<&str> = vec!["--duration", &secs, "--set", &watchdog, "--set", &rate];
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
    let line = |name: &str, runs: &Runs| {
        println!(
            "  {name}\n      round trip p50 {}, p99 {}; lockstep {}",
            us(&runs.p50_ns),
            us(&runs.p99_ns),
            factor(&runs.lockstep)
        )
    };
    println!("machine: {}", r.machine);
    println!("controllers, interleaved, median (range):");
    line("built-in law", &r.builtin);
    for e in &r.external {
        line(&e.command, &e.runs);
        println!("      p50 / built-in: {:.2}", e.p50_ratio);
    }
}
