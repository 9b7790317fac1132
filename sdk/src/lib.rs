//! `eha-sdk`: your own controller on the rig, in a crate of your own.
//!
//! A controller is a plain struct with one [`Controller::step`] per sensor sample; the SDK's
//! [`main`] runs it as the rig's controller process, exactly as `eha controller` runs the
//! built-in laws (which implement the same trait): it takes the same arguments (rig file,
//! `--rig-id`, `--set`, `--out`, `--lockstep`), holds the rig's controller part (so that the
//! station sees the process exit and trips at once), answers every sample on the bus with the
//! same wait strategy, answers `eha set`/`eha get` through [`Controller::tune`] and
//! [`Controller::settings`], stops in order on SIGINT/SIGTERM and writes the same
//! `controller.json`.
//!
//! ```no_run
//! use eha_sdk::{CommandSample, Controller, RigFile, SensorSample, TelemetrySample};
//!
//! /// Position control with a proportional gain, A/m.
//! struct P {
//!     gain: f64,
//!     target: f64,
//! }
//!
//! impl Controller for P {
//!     fn step(&mut self, s: &SensorSample, tel: &mut TelemetrySample) -> CommandSample {
//!         tel.x_d = self.target;
//!         tel.e = s.x - self.target;
//!         CommandSample { seq: s.seq, i_v: -self.gain * tel.e, flags: 0 }
//!     }
//! }
//!
//! fn main() -> std::process::ExitCode {
//!     eha_sdk::main(|rig: &RigFile| Ok(P { gain: rig.controller.p_gain, target: 0.0 }))
//! }
//! ```
//!
//! Run it in the controller's place with `[controller] law = "external"` and
//! `command = ["path/to/binary"]` in the rig file (`eha up` then starts and supervises it like
//! the built-in controller), or by hand beside `eha plant RIG`.
//!
//! The samples are SI: `s.x` in m, pressures in Pa, the command's `i_v` in A (the station
//! clamps nothing: a law keeps its current within the valve's rating, `RigFile::i_max`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use eha_bus::shutdown::Shutdown;
use eha_bus::{Bus, Role, hold};
use eha_runtime::reactor::{self, ReactorOptions};
use eha_runtime::stage::{Failure, announce_ready, load_rig_file};

pub use eha_config::RigFile;
pub use eha_msg::{
    CHANNELS, Channel, ChannelNames, CommandSample, Controller, SensorSample, Stage,
    TelemetrySample, TuningSample, command_flags, sensor_flags,
};
pub use eha_runtime::reactor::ReactorReport;

/// The arguments of a controller process, the same as `eha controller`'s.
#[derive(Parser, Debug, Clone)]
#[command(about = "A controller of the eha rig")]
pub struct Args {
    /// Rig file (TOML); see docs/rig-file.md.
    #[arg(default_value = eha_config::DEFAULT_RIG)]
    pub rig: PathBuf,
    /// Override one key of the rig file, e.g. --set controller.p_gain=2 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Rig id (service names are eha/ID/topic); overrides rig.id.
    #[arg(long, value_name = "ID", value_parser = eha_config::rig_id_arg)]
    pub rig_id: Option<String>,
    /// Lockstep: answer every sample as it comes, no clock.
    #[arg(long)]
    pub lockstep: bool,
    /// Folder for controller.json.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

impl Args {
    /// The rig file with `--set` overrides and `--rig-id`.
    pub fn load_rig(&self) -> Result<RigFile, Failure> {
        let mut overrides = self.set.clone();
        if let Some(id) = &self.rig_id {
            overrides.push(format!("rig.id={id}"));
        }
        load_rig_file(&self.rig, &overrides)
    }
}

/// The whole main of a controller binary: parses [`Args`], builds the controller from the rig
/// file with `make` (its error is a usage error: exit 2 with that line), runs it until the
/// rig stops or a signal comes, and returns the exit code (0, 1 for a failure of the rig, 2
/// for bad input).
pub fn main<C: Controller>(make: impl FnOnce(&RigFile) -> Result<C, String>) -> ExitCode {
    init_logging();
    let args = Args::parse();
    match run(&args, make) {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => ExitCode::from(f.report() as u8),
    }
}

/// `RUST_LOG`-filtered logs on stderr, warnings by default.
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// Runs the controller `make` builds as the rig's controller process (what [`main`] does
/// after parsing).
pub fn run<C: Controller>(
    args: &Args,
    make: impl FnOnce(&RigFile) -> Result<C, String>,
) -> Result<(), Failure> {
    let rig = args.load_rig()?;
    eha_runtime::rt::apply(Stage::Controller.name(), &rig.process(Stage::Controller));
    let shutdown = Shutdown::install().map_err(|e| Failure::Runtime(e.into()))?;
    let mut controller = make(&rig).map_err(Failure::Usage)?;
    let channels = ChannelNames::declare(controller.channels(), declaration_stamp())
        .map_err(|e| Failure::Usage(format!("the controller's channels: {e}")))?;
    let _part = hold(&rig.rig.id, Role::Controller).map_err(|e| Failure::Failed(e.to_string()))?;
    let bus =
        Bus::open(&rig.rig.id, Stage::Controller.name()).map_err(|e| Failure::Runtime(e.into()))?;
    let opts = ReactorOptions::new(&rig, args.lockstep);
    let ready = || announce_ready(Stage::Controller);
    let report = reactor::run(&bus, &opts, &shutdown, ready, &mut controller, &channels)
        .map_err(|e| Failure::Runtime(e.into()))?;
    if let Some(dir) = &args.out {
        write_report(dir, &report)?;
    }
    match shutdown.failure() {
        Some(why) => Err(Failure::Failed(why.into())),
        None => Ok(()),
    }
}

/// A number that tells this declaration from a restarted controller's: the wall clock, ns.
fn declaration_stamp() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| d.as_nanos() as u64)
}

fn write_report(dir: &std::path::Path, report: &ReactorReport) -> Result<(), Failure> {
    let path = dir.join("controller.json");
    std::fs::create_dir_all(dir)
        .and_then(|()| {
            let text = serde_json::to_string_pretty(report).map_err(std::io::Error::other)?;
            std::fs::write(&path, text)
        })
        .map_err(|e| {
            Failure::Runtime(std::io::Error::other(format!("{}: {e}", path.display())).into())
        })
}
