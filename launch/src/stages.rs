//! The stages as subcommands of `eha` (`eha plant`, `eha controller`, `eha recorder`). Each is a
//! short main: read the rig file, open the bus, hand a task to an `eha-rig` loop, write its
//! report. `eha up` starts them as child processes; they can also be started by hand.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use eha_controller::Controller;
use eha_plant::Emulator;
use eha_rig::bus::Bus;
use eha_rig::shutdown::Shutdown;
use eha_rig::station::{self, StationOptions};
use eha_rig::{RigFile, reactor};

use crate::cli::{RigArgs, StageArgs};
use crate::exit::Failure;

/// The line a stage prints on stdout when its ports are up (the launcher waits for it).
pub const READY: &str = "eha-ready";

pub fn announce_ready(stage: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{READY} {stage}");
    let _ = out.flush();
}

/// The rig file of a stage: `RIG` with `--set` overrides and `--rig-id`.
pub fn load_rig(args: &RigArgs) -> Result<RigFile, Failure> {
    let mut overrides = args.set.clone();
    if let Some(id) = &args.rig_id {
        overrides.push(format!("rig.id={id}"));
    }
    RigFile::load(&args.rig, &overrides).map_err(|e| Failure::Usage(e.to_string()))
}

fn write_json(dir: &Path, name: &str, value: &impl serde::Serialize) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}", dir.display()))?;
    let path = dir.join(name);
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(&path, text).with_context(|| format!("{}", path.display()))
}

fn out_dir(args: &StageArgs) -> PathBuf {
    args.out.clone().unwrap_or_else(|| PathBuf::from("."))
}

/// `eha plant`: the emulator station.
pub fn plant(args: &StageArgs) -> Result<(), Failure> {
    let rig = load_rig(&args.rig)?;
    let shutdown = Shutdown::install().map_err(|e| Failure::Runtime(e.into()))?;
    let initial = eha_controller::closed_loop::initial_state(&rig);
    let mut emulator = Emulator::new(&rig, &initial).map_err(|e| Failure::Usage(e.to_string()))?;
    let bus = Bus::open(&rig.rig.id, "plant").map_err(|e| Failure::Runtime(e.into()))?;
    let opts = StationOptions {
        ts_ns: rig.rig.ts_ns(),
        ticks: Some(rig.rig.ticks(args.duration.unwrap_or(rig.rig.duration))),
        lockstep: args.lockstep,
        cfg: rig.station.clone(),
    };
    let report = station::run(&bus, &mut emulator, &opts, &shutdown, || {
        announce_ready("plant")
    })
    .map_err(|e| Failure::Runtime(e.into()))?;
    write_json(&out_dir(args), "station.json", &report).map_err(Failure::Runtime)?;
    tracing::info!(
        ticks = report.ticks,
        misses = report.deadline_misses,
        trips = report.trips,
        "station done"
    );
    Ok(())
}

/// `eha controller`: the control law of the rig file on the bus.
pub fn controller(args: &StageArgs) -> Result<(), Failure> {
    let rig = load_rig(&args.rig)?;
    let shutdown = Shutdown::install().map_err(|e| Failure::Runtime(e.into()))?;
    let mut law = Controller::new(&rig).map_err(|e| Failure::Usage(e.to_string()))?;
    let bus = Bus::open(&rig.rig.id, "controller").map_err(|e| Failure::Runtime(e.into()))?;
    let report = reactor::run(
        &bus,
        rig.rig.ts_ns(),
        rig.process("controller").wait,
        &eha_rig::bus::Delivery::for_mode(args.lockstep, &shutdown),
        &shutdown,
        || announce_ready("controller"),
        |s, tel| law.step(s, tel),
    )
    .map_err(|e| Failure::Runtime(e.into()))?;
    if let Some(dir) = &args.out {
        write_json(dir, "controller.json", &report).map_err(Failure::Runtime)?;
    }
    Ok(())
}

/// `eha recorder`: Parquet logs of everything on the bus.
pub fn recorder(args: &StageArgs) -> Result<(), Failure> {
    let rig = load_rig(&args.rig)?;
    let shutdown = Shutdown::install().map_err(|e| Failure::Runtime(e.into()))?;
    let bus = Bus::open(&rig.rig.id, "recorder").map_err(|e| Failure::Runtime(e.into()))?;
    let dir = out_dir(args);
    let opts = eha_recorder::RecorderOptions {
        out: dir.clone(),
        rig_toml: rig.to_toml(),
        max_file_bytes: rig.recorder.max_file_bytes,
        batch_rows: rig.recorder.batch_rows,
    };
    let report = eha_recorder::run(&bus, &opts, &shutdown, || announce_ready("recorder"))
        .map_err(|e| Failure::Runtime(e.into()))?;
    write_json(&dir, "recorder.json", &report).map_err(Failure::Runtime)?;
    tracing::info!(rows = report.rows, gaps = report.seq_gaps, "recorder done");
    Ok(())
}

/// `eha viewer`: the live view in rerun.
pub fn viewer(args: &crate::cli::ViewerArgs) -> Result<(), Failure> {
    use eha_rig::config::ViewerMode;
    use eha_viewer::live::{Options, Sink};
    let rig = load_rig(&args.rig)?;
    let dir = args.out.clone().unwrap_or_else(|| PathBuf::from("."));
    let save_default = || Sink::Save(dir.join("run.rrd"));
    let sink = if args.spawn {
        Sink::Spawn
    } else if let Some(url) = &args.connect {
        Sink::Connect(url.clone())
    } else if let Some(file) = &args.save {
        Sink::Save(file.clone())
    } else {
        match rig.viewer.mode {
            ViewerMode::Spawn => Sink::Spawn,
            ViewerMode::Connect => Sink::Connect(rig.viewer.url.clone()),
            ViewerMode::Auto if eha_viewer::matching_viewer().is_some() => Sink::Spawn,
            _ => save_default(),
        }
    };
    let rate = args.rate.unwrap_or(rig.viewer.rate);
    if !(rate.is_finite() && rate > 0.0) {
        return Err(Failure::Usage(format!("--rate {rate}: must be > 0 Hz")));
    }
    // The viewer must never take a core from the loop: it runs when nothing else wants one.
    if !eha_rig::clock::idle_priority() {
        tracing::warn!("viewer: SCHED_IDLE refused; it runs at normal priority");
    }
    let shutdown = Shutdown::install().map_err(|e| Failure::Runtime(e.into()))?;
    let bus = Bus::open(&rig.rig.id, "viewer").map_err(|e| Failure::Runtime(e.into()))?;
    let opts = Options {
        sink,
        rate_hz: rate,
        ts: rig.rig.ts,
    };
    let report = eha_viewer::live::run(&bus, &opts, &shutdown, || announce_ready("viewer"))
        .map_err(|e| Failure::Runtime(e.into()))?;
    if args.out.is_some() {
        write_json(&dir, "viewer.json", &report).map_err(Failure::Runtime)?;
    }
    Ok(())
}
