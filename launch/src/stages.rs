//! The stages as subcommands of `eha` (`eha plant`, `eha io`, `eha controller`, `eha recorder`,
//! `eha viewer`). Each is a short main: read the rig file, open the bus, hand a task to a loop
//! of `eha-runtime`, write its report. `eha up` starts them as child processes; they can also
//! be started by hand.

use std::path::{Path, PathBuf};

use anyhow::Context;
use eha_bridge::source::{RemoteSource, Source};
use eha_bus::shutdown::Shutdown;
use eha_bus::{Bus, Role, RoleLock, hold};
use eha_config::{IoBackend, RigFile};
use eha_controller::RigController;
use eha_msg::{Backend, Stage};
use eha_plant::Emulator;
use eha_runtime::stage::{Failure, announce_ready, load_rig_file, positive};
use eha_runtime::station::{self, StationOptions};

use crate::cli::{RecorderArgs, RigArgs, StageArgs, ViewerArgs};

/// The rig file of a stage: `RIG` with `--set` overrides and `--rig-id`.
pub fn load_rig(args: &RigArgs) -> Result<RigFile, Failure> {
    let mut overrides = args.set.clone();
    if let Some(id) = &args.rig_id {
        overrides.push(format!("rig.id={id}"));
    }
    load_rig_file(&args.rig, &overrides)
}

/// The run length: `--duration` or the rig's, s.
pub fn run_duration(flag: Option<f64>, rig: &RigFile) -> Result<f64, Failure> {
    positive("--duration", flag.unwrap_or(rig.rig.duration), " s")
}

fn runtime(e: impl Into<anyhow::Error>) -> Failure {
    Failure::Runtime(e.into())
}

fn usage(e: impl ToString) -> Failure {
    Failure::Usage(e.to_string())
}

/// What every stage starts with: its rig file, with the stage's real-time settings applied to
/// this process, and the stop signals.
fn start(args: &RigArgs, stage: Stage) -> Result<(RigFile, Shutdown), Failure> {
    let rig = load_rig(args)?;
    eha_runtime::rt::apply(stage.name(), &rig.process(stage));
    Ok((rig, Shutdown::install().map_err(runtime)?))
}

fn open_bus(rig: &RigFile, stage: Stage) -> Result<Bus, Failure> {
    Bus::open(&rig.rig.id, stage.name()).map_err(runtime)
}

/// The rig's part `role`, held for the life of the stage; another holder fails the start.
fn hold_role(rig: &RigFile, role: Role) -> Result<RoleLock, Failure> {
    hold(&rig.rig.id, role).map_err(|e| Failure::Failed(e.to_string()))
}

fn write_json(dir: &Path, name: &str, value: &impl serde::Serialize) -> Result<(), Failure> {
    let write = || -> anyhow::Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("{}", dir.display()))?;
        let path = dir.join(name);
        let text = serde_json::to_string_pretty(value)?;
        std::fs::write(&path, text).with_context(|| format!("{}", path.display()))
    };
    write().map_err(Failure::Runtime)
}

fn out_dir(args: &StageArgs) -> PathBuf {
    args.out.clone().unwrap_or_else(|| PathBuf::from("."))
}

/// A stage that stopped in order because it could not go on (its report is written) still
/// failed.
fn stopped_itself(shutdown: &Shutdown) -> Result<(), Failure> {
    match shutdown.failure() {
        Some(why) => Err(Failure::Failed(why.into())),
        None => Ok(()),
    }
}

/// `eha plant`: the emulator station (or, with `--daq`, the emulator as a DAQ board).
pub fn plant(args: &StageArgs) -> Result<(), Failure> {
    let stage = if args.daq.is_some() {
        Stage::Daq
    } else {
        Stage::Plant
    };
    let (rig, shutdown) = start(&args.rig, stage)?;
    let ticks = rig.rig.ticks(run_duration(args.duration, &rig)?);
    let initial = eha_controller::initial_state(&rig);
    if let Some(url) = &args.daq {
        return daq_board(args, &rig, &initial, url, &shutdown);
    }
    let _station = hold_role(&rig, Role::Station)?;
    let mut emulator = Emulator::new(&rig, &initial).map_err(usage)?;
    run_station(args, &rig, Stage::Plant, &mut emulator, ticks, &shutdown)
}

/// `eha io`: the hardware station.
pub fn io(args: &StageArgs) -> Result<(), Failure> {
    let (rig, shutdown) = start(&args.rig, Stage::Io)?;
    let ticks = rig.rig.ticks(run_duration(args.duration, &rig)?);
    // Before the DAQ is opened: a second station must not touch the actuator.
    let _station = hold_role(&rig, Role::Station)?;
    match rig.station.io.backend {
        IoBackend::Udp => udp_station(args, &rig, ticks, &shutdown),
        IoBackend::Replay => {
            let mut replay = eha_io::replay::Replay::for_rig(&rig).map_err(Failure::Usage)?;
            let ticks = ticks.min(replay.len() as u64);
            run_station(args, &rig, Stage::Io, &mut replay, ticks, &shutdown)
        }
    }
}

/// The io station on the UDP DAQ; `io.json` has what the link saw.
fn udp_station(
    args: &StageArgs,
    rig: &RigFile,
    ticks: u64,
    shutdown: &Shutdown,
) -> Result<(), Failure> {
    let io = &rig.station.io;
    let mut daq = eha_io::udp::UdpDaq::open(rig, args.lockstep, shutdown)
        .map_err(|e| Failure::Usage(format!("station.io.bind = {}: {e}", io.bind)))?;
    let result = run_station(args, rig, Stage::Io, &mut daq, ticks, shutdown);
    write_json(&out_dir(args), "io.json", &daq.stats)?;
    if daq.stats.frames == 0 && !shutdown.requested() {
        return Err(Failure::Failed(
            daq.stats.never_heard(io, rig.station.connect_timeout),
        ));
    }
    result
}

/// The station loop around `backend` for `ticks` ticks; `station.json` has its report.
fn run_station(
    args: &StageArgs,
    rig: &RigFile,
    stage: Stage,
    backend: &mut dyn Backend,
    ticks: u64,
    shutdown: &Shutdown,
) -> Result<(), Failure> {
    let bus = open_bus(rig, stage)?;
    let opts = StationOptions::new(rig, Some(ticks), args.lockstep);
    let report =
        station::run(&bus, backend, &opts, shutdown, || announce_ready(stage)).map_err(runtime)?;
    write_json(&out_dir(args), "station.json", &report)?;
    tracing::info!(
        ticks = report.ticks,
        misses = report.deadline_misses,
        trips = report.trips,
        "station done"
    );
    stopped_itself(shutdown)
}

/// `eha controller`: the law of the rig file's `[controller]`, through the SDK's path, as a
/// user's controller runs.
pub fn controller(args: &StageArgs) -> Result<(), Failure> {
    let args = eha_sdk::Args {
        rig: args.rig.rig.clone(),
        set: args.rig.set.clone(),
        rig_id: args.rig.rig_id.clone(),
        lockstep: args.lockstep,
        out: args.out.clone(),
    };
    eha_sdk::run(&args, |rig| {
        RigController::new(rig).map_err(|e| e.to_string())
    })
}

/// `eha recorder`: Parquet logs of everything on the bus, or with `--remote` of a rig on
/// another machine through its bridge.
pub fn recorder(args: &RecorderArgs) -> Result<(), Failure> {
    let stage = &args.stage;
    let (rig, shutdown) = start(&stage.rig, Stage::Recorder)?;
    let opts = eha_recorder::RecorderOptions::new(&rig, out_dir(stage));
    let ready = || announce_ready(Stage::Recorder);
    let report = match &args.remote.remote {
        Some(endpoint) => {
            let mut source = remote_source(&args.remote, endpoint, &rig)?;
            eha_recorder::record(&mut source, &opts, &shutdown, ready).map(|r| (r, source.fault()))
        }
        None => eha_recorder::run(&open_bus(&rig, Stage::Recorder)?, &opts, &shutdown, ready)
            .map(|r| (r, None)),
    };
    let (report, fault) = report.map_err(|e| match e {
        eha_recorder::RecorderError::Source(e) => crate::live::remote_failure(e),
        e => runtime(e),
    })?;
    write_json(&opts.out, "recorder.json", &report)?;
    tracing::info!(rows = report.rows, gaps = report.seq_gaps, "recorder done");
    fault.map_or(Ok(()), |f| Err(Failure::Failed(f)))
}

/// How long a remote recorder or viewer tries to reach the bridge: the rig may start after
/// it.
const REMOTE_PATIENCE: std::time::Duration = std::time::Duration::from_secs(20);

/// The topics of `rig` from its bridge at `endpoint`.
fn remote_source(
    remote: &crate::cli::RemoteArgs,
    endpoint: &str,
    rig: &RigFile,
) -> Result<RemoteSource, Failure> {
    let remote = crate::live::connect(remote, endpoint, &rig.rig.id, REMOTE_PATIENCE)?;
    RemoteSource::subscribe(&remote).map_err(crate::live::remote_failure)
}

/// `eha bridge`: the rig's topics, status and tuning over Zenoh.
pub fn bridge(args: &StageArgs) -> Result<(), Failure> {
    let (rig, shutdown) = start(&args.rig, Stage::Bridge)?;
    let bus = open_bus(&rig, Stage::Bridge)?;
    let opts = eha_bridge::stage::Options {
        config: rig.bridge.clone(),
        lockstep: args.lockstep,
    };
    let ready = || announce_ready(Stage::Bridge);
    let report = eha_bridge::stage::run(&bus, &opts, &shutdown, ready)
        .map_err(crate::live::remote_failure)?;
    write_json(&out_dir(args), "bridge.json", &report)?;
    tracing::info!(sent = report.sent, dropped = report.dropped, "bridge done");
    Ok(())
}

/// `eha viewer`: the live view in rerun.
pub fn viewer(args: &ViewerArgs) -> Result<(), Failure> {
    let rig = load_rig(&args.rig)?;
    let dir = args.out.clone().unwrap_or_else(|| PathBuf::from("."));
    let opts = eha_viewer::live::Options {
        sink: viewer_sink(args, &rig, &dir),
        rate_hz: positive("--rate", args.rate.unwrap_or(rig.viewer.rate), " Hz")?,
        ts: rig.rig.ts,
    };
    if let eha_viewer::live::Sink::Save(file) = &opts.sink
        && let Some(parent) = file.parent().filter(|p| !p.as_os_str().is_empty())
    {
        std::fs::create_dir_all(parent)
            .map_err(|e| Failure::Usage(format!("--save {}: {e}", file.display())))?;
    }
    let shutdown = Shutdown::install().map_err(runtime)?;
    let ready = || announce_ready(Stage::Viewer);
    let report = match &args.remote.remote {
        Some(endpoint) => {
            let mut source = remote_source(&args.remote, endpoint, &rig)?;
            eha_viewer::live::view(&mut source, &opts, &shutdown, ready)
                .map(|r| (r, source.fault()))
        }
        None => eha_viewer::live::run(&open_bus(&rig, Stage::Viewer)?, &opts, &shutdown, ready)
            .map(|r| (r, None)),
    };
    let (report, fault) = report.map_err(|e| match e {
        eha_viewer::ViewerError::Source(e) => crate::live::remote_failure(e),
        e => runtime(e),
    })?;
    if args.out.is_some() {
        write_json(&dir, "viewer.json", &report)?;
    }
    fault.map_or(Ok(()), |f| Err(Failure::Failed(f)))
}

/// Where the view goes: a flag, else the rig file's `[viewer] mode` (`auto`: a viewer of the
/// SDK's version if one is installed, else `DIR/run.rrd`).
fn viewer_sink(args: &ViewerArgs, rig: &RigFile, dir: &Path) -> eha_viewer::live::Sink {
    use eha_config::ViewerMode;
    use eha_viewer::live::Sink;
    let web = || Sink::Web {
        bind: args.bind.clone().unwrap_or_else(|| rig.viewer.bind.clone()),
        web_port: args.port.unwrap_or(rig.viewer.web_port),
        grpc_port: rig.viewer.grpc_port,
    };
    if args.spawn {
        Sink::Spawn
    } else if args.web {
        web()
    } else if let Some(url) = &args.connect {
        Sink::Connect(url.clone())
    } else if let Some(file) = &args.save {
        Sink::Save(file.clone())
    } else {
        match rig.viewer.mode {
            ViewerMode::Spawn => Sink::Spawn,
            ViewerMode::Connect => Sink::Connect(rig.viewer.url.clone()),
            ViewerMode::Web => web(),
            ViewerMode::Auto if eha_viewer::matching_viewer().is_some() => Sink::Spawn,
            _ => Sink::Save(dir.join("run.rrd")),
        }
    }
}

/// `eha plant --daq udp://ADDR:PORT`: the emulator playing the DAQ board.
fn daq_board(
    args: &StageArgs,
    rig: &RigFile,
    initial: &eha_model::PlantState,
    url: &str,
    shutdown: &Shutdown,
) -> Result<(), Failure> {
    let device = &rig.station.io.device;
    let opts = eha_io::emulated_daq::Options {
        station: url
            .strip_prefix("udp://")
            .and_then(|a| a.parse().ok())
            .ok_or_else(|| Failure::Usage(format!("--daq {url}: expected udp://IP:PORT")))?,
        bind: device
            .parse()
            .map_err(|_| Failure::Usage(format!("station.io.device = {device}: not an IP:PORT")))?,
        lockstep: args.lockstep,
    };
    let ready = || announce_ready(Stage::Daq);
    let report = eha_io::emulated_daq::run(rig, initial, &opts, shutdown, ready)
        .map_err(|e| runtime(anyhow::anyhow!("DAQ board on {device}: {e}")))?;
    write_json(&out_dir(args), "daq.json", &report)
}
