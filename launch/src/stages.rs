//! The stages as subcommands of `eha` (`eha plant`, `eha controller`, `eha recorder`). Each is a
//! short main: read the rig file, open the bus, hand a task to an `eha-rig` loop, write its
//! report. `eha up` starts them as child processes; they can also be started by hand.

use std::path::{Path, PathBuf};

use anyhow::Context;
use eha_bus::shutdown::Shutdown;
use eha_bus::{Bus, Role, hold};
use eha_config::RigFile;
use eha_controller::ControlTask;
use eha_msg::Stage;
use eha_plant::Emulator;
use eha_runtime::reactor;
use eha_runtime::stage::{announce_ready, load_rig_file, positive};
use eha_runtime::station::{self, StationOptions};

use crate::cli::{RigArgs, StageArgs};
use eha_runtime::stage::Failure;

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

/// The rig file of stage `stage`, with the stage's real-time settings applied to this process.
fn start_stage(args: &RigArgs, stage: Stage) -> Result<RigFile, Failure> {
    let rig = load_rig(args)?;
    eha_runtime::rt::apply(stage.name(), &rig.process(stage));
    Ok(rig)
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

/// `eha plant`: the emulator station (or, with `--daq`, the emulator as a DAQ board).
pub fn plant(args: &StageArgs) -> Result<(), Failure> {
    let rig = start_stage(
        &args.rig,
        if args.daq.is_some() {
            Stage::Daq
        } else {
            Stage::Plant
        },
    )?;
    let duration = run_duration(args.duration, &rig)?;
    let shutdown = Shutdown::install().map_err(|e| Failure::Runtime(e.into()))?;
    let initial = eha_controller::initial_state(&rig);
    if let Some(url) = &args.daq {
        return daq_board(args, &rig, &initial, url, &shutdown);
    }
    let _station = hold(&rig.rig.id, Role::Station).map_err(|e| Failure::Failed(e.to_string()))?;
    let mut emulator = Emulator::new(&rig, &initial).map_err(|e| Failure::Usage(e.to_string()))?;
    let bus =
        Bus::open(&rig.rig.id, Stage::Plant.name()).map_err(|e| Failure::Runtime(e.into()))?;
    let ticks = rig.rig.ticks(duration);
    let opts = StationOptions::new(&rig, Some(ticks), args.lockstep);
    let report = station::run(&bus, &mut emulator, &opts, &shutdown, || {
        announce_ready(Stage::Plant)
    })
    .map_err(|e| Failure::Runtime(e.into()))?;
    write_json(&out_dir(args), "station.json", &report).map_err(Failure::Runtime)?;
    stopped_itself(&shutdown)?;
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
    let rig = start_stage(&args.rig, Stage::Controller)?;
    let shutdown = Shutdown::install().map_err(|e| Failure::Runtime(e.into()))?;
    let mut task = ControlTask::new(&rig).map_err(|e| Failure::Usage(e.to_string()))?;
    let _controller =
        hold(&rig.rig.id, Role::Controller).map_err(|e| Failure::Failed(e.to_string()))?;
    let bus =
        Bus::open(&rig.rig.id, Stage::Controller.name()).map_err(|e| Failure::Runtime(e.into()))?;
    let report = reactor::run(
        &bus,
        rig.rig.ts_ns(),
        rig.process(Stage::Controller).wait,
        args.lockstep,
        rig.station.detectors.tracking_error,
        &shutdown,
        || announce_ready(Stage::Controller),
        &mut task,
    )
    .map_err(|e| Failure::Runtime(e.into()))?;
    if let Some(dir) = &args.out {
        write_json(dir, "controller.json", &report).map_err(Failure::Runtime)?;
    }
    stopped_itself(&shutdown)
}

/// A stage that stopped in order because it could not go on (its report is written) still
/// failed.
fn stopped_itself(shutdown: &Shutdown) -> Result<(), Failure> {
    match shutdown.failure() {
        Some(why) => Err(Failure::Failed(why.into())),
        None => Ok(()),
    }
}

/// `eha recorder`: Parquet logs of everything on the bus.
pub fn recorder(args: &StageArgs) -> Result<(), Failure> {
    let rig = start_stage(&args.rig, Stage::Recorder)?;
    let shutdown = Shutdown::install().map_err(|e| Failure::Runtime(e.into()))?;
    let bus =
        Bus::open(&rig.rig.id, Stage::Recorder.name()).map_err(|e| Failure::Runtime(e.into()))?;
    let dir = out_dir(args);
    let opts = eha_recorder::RecorderOptions {
        out: dir.clone(),
        rig_toml: rig.to_toml(),
        max_file_bytes: rig.recorder.max_file_bytes,
        max_file_rows: (rig.recorder.max_file_seconds / rig.rig.ts).ceil().max(1.0) as u64,
        batch_rows: rig.recorder.batch_rows,
        stop_on_error: rig.recorder.on_error == eha_config::RecorderOnError::Stop,
    };
    let report = eha_recorder::run(&bus, &opts, &shutdown, || announce_ready(Stage::Recorder))
        .map_err(|e| Failure::Runtime(e.into()))?;
    write_json(&dir, "recorder.json", &report).map_err(Failure::Runtime)?;
    tracing::info!(rows = report.rows, gaps = report.seq_gaps, "recorder done");
    Ok(())
}

/// `eha viewer`: the live view in rerun.
pub fn viewer(args: &crate::cli::ViewerArgs) -> Result<(), Failure> {
    use eha_config::ViewerMode;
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
    let rate = positive("--rate", args.rate.unwrap_or(rig.viewer.rate), " Hz")?;
    let shutdown = Shutdown::install().map_err(|e| Failure::Runtime(e.into()))?;
    let bus =
        Bus::open(&rig.rig.id, Stage::Viewer.name()).map_err(|e| Failure::Runtime(e.into()))?;
    let opts = Options {
        sink,
        rate_hz: rate,
        ts: rig.rig.ts,
    };
    let report = eha_viewer::live::run(&bus, &opts, &shutdown, || announce_ready(Stage::Viewer))
        .map_err(|e| Failure::Runtime(e.into()))?;
    if args.out.is_some() {
        write_json(&dir, "viewer.json", &report).map_err(Failure::Runtime)?;
    }
    Ok(())
}

/// `eha plant --daq udp://ADDR:PORT`: the emulator playing the DAQ board.
fn daq_board(
    args: &StageArgs,
    rig: &RigFile,
    initial: &eha_model::PlantState,
    url: &str,
    shutdown: &Shutdown,
) -> Result<(), Failure> {
    let station = url
        .strip_prefix("udp://")
        .and_then(|a| a.parse().ok())
        .ok_or_else(|| Failure::Usage(format!("--daq {url}: expected udp://IP:PORT")))?;
    let bind = rig.station.io.device.parse().map_err(|_| {
        Failure::Usage(format!(
            "station.io.device = {}: not an IP:PORT",
            rig.station.io.device
        ))
    })?;
    let opts = eha_io::emulated_daq::Options {
        station,
        bind,
        lockstep: args.lockstep,
    };
    let report =
        eha_io::emulated_daq::run(rig, initial, &opts, shutdown, || announce_ready(Stage::Daq))
            .map_err(|e| {
                Failure::Runtime(anyhow::anyhow!(
                    "DAQ board on {}: {e}",
                    rig.station.io.device
                ))
            })?;
    write_json(&out_dir(args), "daq.json", &report).map_err(Failure::Runtime)
}

/// `eha io`: the hardware station.
pub fn io(args: &StageArgs) -> Result<(), Failure> {
    use eha_config::IoBackend;
    let rig = start_stage(&args.rig, Stage::Io)?;
    let duration = run_duration(args.duration, &rig)?;
    let shutdown = Shutdown::install().map_err(|e| Failure::Runtime(e.into()))?;
    // Before the DAQ is opened: a second station must not touch the actuator.
    let _station = hold(&rig.rig.id, Role::Station).map_err(|e| Failure::Failed(e.to_string()))?;
    let mut ticks = rig.rig.ticks(duration);
    let dir = out_dir(args);
    let run = |backend: &mut dyn eha_msg::Backend, ticks: u64| {
        let bus =
            Bus::open(&rig.rig.id, Stage::Io.name()).map_err(|e| Failure::Runtime(e.into()))?;
        let opts = StationOptions::new(&rig, Some(ticks), args.lockstep);
        let report = station::run(&bus, backend, &opts, &shutdown, || {
            announce_ready(Stage::Io)
        })
        .map_err(|e| Failure::Runtime(e.into()))?;
        write_json(&dir, "station.json", &report).map_err(Failure::Runtime)?;
        stopped_itself(&shutdown)
    };
    match rig.station.io.backend {
        IoBackend::Udp => {
            let mut daq =
                eha_io::udp::UdpDaq::open(&rig, args.lockstep, &shutdown).map_err(|e| {
                    Failure::Usage(format!("station.io.bind = {}: {e}", rig.station.io.bind))
                })?;
            let result = run(&mut daq, ticks);
            write_json(&dir, "io.json", &daq.stats).map_err(Failure::Runtime)?;
            if daq.stats.frames == 0 && !shutdown.requested() {
                return Err(Failure::Failed(
                    daq.stats
                        .never_heard(&rig.station.io, rig.station.connect_timeout),
                ));
            }
            result
        }
        IoBackend::Replay => {
            let log = rig.station.io.replay_log.clone().unwrap_or_default();
            let mut replay =
                eha_io::replay::Replay::open(&log).map_err(|e| Failure::Usage(e.to_string()))?;
            if let Some(ts) = replay.recorded_ts()
                && (ts - rig.rig.ts).abs() > 1e-3 * rig.rig.ts
            {
                return Err(Failure::Usage(format!(
                    "station.io.replay_log {}: recorded at Ts = {ts} s, the rig runs at rig.ts = {} s",
                    log.display(),
                    rig.rig.ts
                )));
            }
            ticks = ticks.min(replay.len() as u64);
            run(&mut replay, ticks)
        }
    }
}

/// `eha reset`: clears a latched trip of the running station.
pub fn reset(args: &RigArgs) -> Result<(), Failure> {
    use eha_msg::{ControlSample, StationState, StatusSample, control_ops};
    use std::time::{Duration, Instant};
    let rig = load_rig(args)?;
    let runtime = |e: eha_bus::BusError| Failure::Runtime(e.into());
    let bus = Bus::open(&rig.rig.id, &format!("reset-{}", std::process::id())).map_err(runtime)?;
    let status = bus
        .subscriber::<StatusSample>()
        .buffer(64)
        .reader(eha_bus::Reader::BestEffort)
        .create()
        .map_err(runtime)?;
    if status.publishers() == 0 {
        return Err(Failure::Failed(format!(
            "no station runs on {}",
            bus.service_name("status")
        )));
    }
    let control = bus.publisher::<ControlSample>().create().map_err(runtime)?;
    // The station refuses a reset without a controller; say why here. A controller killed
    // outside a launcher stays registered until its node is cleaned.
    let _ = eha_bus::clean_dead_nodes();
    let controllers = bus
        .publishers_of::<eha_msg::CommandSample>()
        .map_err(runtime)?;
    // The station publishes its status at about 100 Hz: 3 s without the answer is a station
    // that is not there or a fault that is still present (it trips again at once).
    let t0 = Instant::now();
    let mut sent = false;
    while t0.elapsed() < Duration::from_secs(3) {
        while let Some(s) = status.try_recv().map_err(runtime)? {
            match (StationState::from_u32(s.state), sent) {
                (Some(StationState::Running), false) => {
                    println!("the station of rig {} is not tripped", rig.rig.id);
                    return Ok(());
                }
                (Some(StationState::Tripped), false) if controllers == 0 => {
                    return Err(Failure::Failed(format!(
                        "no controller is connected to rig {}: the station stays in its safe state (reset once one runs)",
                        rig.rig.id
                    )));
                }
                (Some(StationState::Tripped), false) if control.subscribers() > 0 => {
                    control
                        .send(&ControlSample {
                            seq: s.seq,
                            op: control_ops::RESET,
                        })
                        .map_err(runtime)?;
                    sent = true;
                }
                (Some(StationState::Running), true) => {
                    println!(
                        "station of rig {} running again at tick {}",
                        rig.rig.id, s.seq
                    );
                    return Ok(());
                }
                _ => {}
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Err(Failure::Failed(if sent {
        format!(
            "the station of rig {} did not resume within 3 s (is the fault still there?)",
            rig.rig.id
        )
    } else {
        format!(
            "no status from the station of rig {} within 3 s",
            rig.rig.id
        )
    }))
}
