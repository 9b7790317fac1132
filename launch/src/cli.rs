//! Command-line interface of `eha`.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    name = "eha",
    version,
    about = "Hardware-in-the-loop rig for nonlinear position control of an electrohydraulic actuator",
    long_about = "Runs the near input-output linearizing position controller against an emulated \
                  (or real) servovalve-driven cylinder. Every stage is its own process; stages talk \
                  over iceoryx2 shared memory. Start with `eha up` to run the default rig."
)]
pub struct Cli {
    #[command(subcommand)]
    pub cmd: Cmd,
}

#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Run a rig: start every stage, watch them, stop them in order, print a summary.
    Up(UpArgs),
    /// Validate a rig file and print what it describes.
    Check(RigArgs),
    /// Remove iceoryx2 resources left behind by processes that died, and unheld rig lock files.
    Clean,
    /// The paper's robustness study: every case, a table, the claims, the figures.
    Study(StudyArgs),
    /// Identify friction from logged experiments (paper §IV).
    FrictionId {
        #[command(subcommand)]
        cmd: FrictionCmd,
    },
    /// Work with recorded logs.
    Log {
        #[command(subcommand)]
        cmd: LogCmd,
    },
    /// Print the reference of every message (docs/messages.md): services, type names,
    /// fields with offsets, types and units.
    Messages {
        /// Print the Python module of the messages instead (python/eha_rig/messages.py).
        #[arg(long)]
        python: bool,
    },
    /// Benchmarks that print their numbers.
    Bench {
        #[command(subcommand)]
        cmd: eha_bench::BenchCmd,
    },
    /// Live view of a running rig in rerun (started by `eha up` when `[viewer]` asks for it).
    Viewer(ViewerArgs),
    /// Stage: the plant emulator as the rig's station, or with --daq as a DAQ board (started
    /// by `eha up`).
    Plant(StageArgs),
    /// Stage: the hardware station: a DAQ over UDP, or a replayed log (started by `eha up`).
    Io(StageArgs),
    /// Clear a latched trip of a running station.
    Reset(ResetArgs),
    /// Change the controller's settings on a running rig (poles, γ, estimate, P gain,
    /// reference amplitude and frequency), e.g. eha set controller.estimate.gamma=50.
    Set(SetArgs),
    /// Read the controller's current settings on a running rig.
    Get(LiveArgs),
    /// Each stage of a running rig: state, tick rate, misses, round trip, trips, restarts.
    Status(StatusArgs),
    /// Stage: the controller process (started by `eha up`).
    Controller(StageArgs),
    /// Stage: the Parquet recorder (started by `eha up`); with --remote, of a rig on another
    /// machine, through its bridge.
    Recorder(RecorderArgs),
    /// Stage: the rig's topics, status and tuning over Zenoh for other machines (started by
    /// `eha up` when `[bridge] enabled = true`).
    Bridge(StageArgs),
}

#[derive(Args, Debug, Clone)]
pub struct RigArgs {
    /// Rig file (TOML); see docs/rig-file.md.
    #[arg(default_value = DEFAULT_RIG)]
    pub rig: PathBuf,
    /// Override one key of the rig file, e.g. --set plant.friction.scale=2 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Rig id (service names are eha/<ID>/<topic>); overrides rig.id.
    #[arg(long, value_name = "ID", value_parser = eha_config::rig_id_arg)]
    pub rig_id: Option<String>,
}

/// The rig that every command runs when none is named.
pub use eha_config::DEFAULT_RIG;

#[derive(Args, Debug, Clone)]
pub struct LiveArgs {
    /// The running rig's id (rig.id of its rig file).
    #[arg(long, value_name = "ID", default_value = "default", value_parser = eha_config::rig_id_arg)]
    pub rig_id: String,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

/// A rig on another machine, through its bridge (`[bridge]` of its rig file).
#[derive(Args, Debug, Clone, Default)]
pub struct RemoteArgs {
    /// The rig's bridge, a Zenoh endpoint such as tcp/192.168.1.20:7447, instead of this
    /// machine's shared memory.
    #[arg(long, value_name = "ENDPOINT")]
    pub remote: Option<String>,
    /// For a tls/ endpoint: the certificate authority of the bridge's certificate (PEM).
    #[arg(long, value_name = "FILE", requires = "remote")]
    pub tls_ca: Option<String>,
    /// For a bridge with mutual TLS: this side's certificate and key (PEM).
    #[arg(long, value_name = "FILE", requires_all = ["tls_ca", "tls_key"])]
    pub tls_cert: Option<String>,
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    pub tls_key: Option<String>,
}

impl RemoteArgs {
    /// The TLS settings of the flags, if there are any.
    pub fn tls(&self) -> Option<eha_config::TlsConfig> {
        let ca = self.tls_ca.clone()?;
        Some(eha_config::TlsConfig {
            root_ca_certificate: ca,
            certificate: self.tls_cert.clone().unwrap_or_default(),
            private_key: self.tls_key.clone().unwrap_or_default(),
            mtls: self.tls_cert.is_some(),
        })
    }
}

#[derive(Args, Debug, Clone)]
pub struct ResetArgs {
    #[command(flatten)]
    pub rig: RigArgs,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

#[derive(Args, Debug, Clone)]
pub struct RecorderArgs {
    #[command(flatten)]
    pub stage: StageArgs,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

#[derive(Args, Debug, Clone)]
pub struct SetArgs {
    #[command(flatten)]
    pub live: LiveArgs,
    /// KEY=VALUE changes, applied together at one tick or not at all.
    #[arg(value_name = "KEY=VALUE", required = true)]
    pub changes: Vec<String>,
}

#[derive(Args, Debug, Clone)]
pub struct StatusArgs {
    #[command(flatten)]
    pub live: LiveArgs,
    /// Refresh every second until Ctrl-C.
    #[arg(long)]
    pub watch: bool,
}

#[derive(Args, Debug, Clone)]
pub struct UpArgs {
    #[command(flatten)]
    pub rig: RigArgs,
    /// Run length, s (default: rig.duration).
    #[arg(allow_negative_numbers = true, long, value_name = "S")]
    pub duration: Option<f64>,
    /// Advance the emulator as soon as each command arrives instead of in real time.
    #[arg(long)]
    pub lockstep: bool,
    /// Folder for logs and the summary (default: runs/<UTC time>-<rig id>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

#[derive(Args, Debug, Clone)]
pub struct StudyArgs {
    #[command(flatten)]
    pub rig: RigArgs,
    /// Folder for study.csv, study.md, the figures and study.rrd (default: runs/<UTC time>-study).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Run the cases in this process instead of through the real processes in lockstep.
    #[arg(long)]
    pub in_process: bool,
    /// Also run the law's other model errors (β_e, m_p, C_v, C_L, supply, spool bandwidth,
    /// friction ×2 beside them) on the rig and on `--single-rod`: robustness.csv,
    /// robustness.png and a section of study.md.
    #[arg(long)]
    pub robustness: bool,
    /// The second rig of `--robustness`, a single-rod cylinder.
    #[arg(long, value_name = "FILE", default_value = "launch/single-rod.toml")]
    pub single_rod: PathBuf,
    /// Length of each case, s (the first cycle is not measured).
    #[arg(
        allow_negative_numbers = true,
        long,
        value_name = "S",
        default_value_t = 2.5
    )]
    pub duration: f64,
}

#[derive(Args, Debug, Clone)]
pub struct StageArgs {
    #[command(flatten)]
    pub rig: RigArgs,
    /// Station: run length, s (default: rig.duration).
    #[arg(allow_negative_numbers = true, long, value_name = "S")]
    pub duration: Option<f64>,
    /// Station: lockstep instead of real time.
    #[arg(long)]
    pub lockstep: bool,
    /// Folder for this stage's files (logs, report).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Plant: play the DAQ board instead of the station, sending input frames to this io
    /// station, e.g. udp://127.0.0.1:7700.
    #[arg(long, value_name = "udp://ADDR:PORT")]
    pub daq: Option<String>,
}

#[derive(Args, Debug, Clone)]
pub struct ViewerArgs {
    /// The rig's file (its Ts turns ticks into sample time; `--rig-id` picks the rig).
    #[command(flatten)]
    pub rig: RigArgs,
    /// Start a local rerun viewer (needs `rerun` 0.36 on PATH).
    #[arg(long, conflicts_with_all = ["connect", "save", "web"])]
    pub spawn: bool,
    /// Serve rerun's web viewer for a browser: the page on --port (default viewer.web_port)
    /// of --bind (default viewer.bind, 127.0.0.1).
    #[arg(long, conflicts_with_all = ["connect", "save"])]
    pub web: bool,
    /// With --web: the address to serve on (0.0.0.0 for every interface).
    #[arg(long, value_name = "ADDR", requires = "web")]
    pub bind: Option<String>,
    /// With --web: the page's port.
    #[arg(long, value_name = "N", requires = "web")]
    pub port: Option<u16>,
    /// Stream to a rerun viewer over gRPC, e.g. rerun+http://HOST:9876/proxy.
    #[arg(long, value_name = "URL", conflicts_with = "save")]
    pub connect: Option<String>,
    /// Write the recording to a file (open it with `rerun FILE.rrd`).
    #[arg(long, value_name = "FILE.rrd")]
    pub save: Option<PathBuf>,
    /// Display rate of every series, Hz (default: the rig's viewer.rate).
    #[arg(allow_negative_numbers = true, long, value_name = "HZ")]
    pub rate: Option<f64>,
    /// Folder for viewer.json (and run.rrd when saving without --save).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

#[derive(Subcommand, Debug)]
pub enum FrictionCmd {
    /// Fit Eq 16 (static) or Eq 16 with frictional memory to logs, write a friction file.
    Fit(FrictionFitArgs),
}

#[derive(Args, Debug, Clone)]
pub struct FrictionFitArgs {
    /// Run folders or log files: the recorder's Parquet, or CSV (see --map).
    #[arg(required = true, value_name = "LOG")]
    pub logs: Vec<PathBuf>,
    /// Rig file with the actuator (default: the run.toml beside the first log).
    #[arg(long, value_name = "RIG")]
    pub rig: Option<PathBuf>,
    /// `static`: Eq 16; `memory`: Eq 16 whose Stribeck term sees a lagged velocity.
    #[arg(long, default_value = "static")]
    pub model: String,
    /// Map a field to a CSV column with a scale to SI: FIELD=COLUMN[*SCALE], e.g.
    /// sensor.x=pos_mm*1e-3. Fields: sensor.t_ns (ns), sensor.x (m), sensor.a (m/s²),
    /// sensor.p_t, sensor.p_b (Pa).
    #[arg(long = "map", value_name = "FIELD=COLUMN")]
    pub map: Vec<String>,
    /// Friction file to write.
    #[arg(long, value_name = "FILE", default_value = "friction.toml")]
    pub out: PathBuf,
    /// Write fig2.png and fig3.png into this folder.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    /// Leave out the first S seconds of each log (default: the rig's reference ramp-in).
    #[arg(allow_negative_numbers = true, long, value_name = "S")]
    pub skip: Option<f64>,
    /// Leave out samples slower than this, m/s.
    #[arg(allow_negative_numbers = true, long, value_name = "M/S", default_value_t = eha_friction_id::V_MIN)]
    pub v_min: f64,
    /// Leave out this much travel after each start or reversal (pre-sliding), m.
    #[arg(allow_negative_numbers = true, long, value_name = "M", default_value_t = eha_friction_id::SETTLE_M)]
    pub settle: f64,
    /// Savitzky-Golay window for the velocity, samples (odd).
    #[arg(allow_negative_numbers = true, long, default_value_t = eha_friction_id::sg::WINDOW)]
    pub sg_window: usize,
    /// Savitzky-Golay polynomial order.
    #[arg(allow_negative_numbers = true, long, default_value_t = eha_friction_id::sg::ORDER)]
    pub sg_order: usize,
    /// Stribeck exponent δ (held fixed).
    #[arg(allow_negative_numbers = true, long, default_value_t = 1.0)]
    pub delta: f64,
}

#[derive(Subcommand, Debug)]
pub enum LogCmd {
    /// Write a run's rows as CSV (header: the log's column names, `topic.field`) and/or as
    /// MCAP (one channel per topic, JSON messages with JSON Schemas, log times from
    /// sensor.t_ns, the sidecar as metadata: Foxglove opens it).
    #[command(group(clap::ArgGroup::new("format").required(true).multiple(true).args(["csv", "mcap"])))]
    Export {
        /// Run folder (or one log-*.parquet file).
        log: PathBuf,
        /// CSV file to write.
        #[arg(long, value_name = "FILE")]
        csv: Option<PathBuf>,
        /// MCAP file to write.
        #[arg(long, value_name = "FILE")]
        mcap: Option<PathBuf>,
    },
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;
    use std::any::TypeId;

    /// clap reads `--seconds -1` as the value `-1` only with `allow_negative_numbers` on that
    /// flag (clap 4 deprecates the command-wide setting); without it the user is told of an
    /// unknown flag `-1` instead of a bad value of `--seconds`.
    #[test]
    fn every_numeric_flag_reads_a_negative_number_as_its_value() {
        fn walk(cmd: &clap::Command, path: &str, found: &mut Vec<String>, bare: &mut Vec<String>) {
            let numeric = [
                TypeId::of::<f64>(),
                TypeId::of::<u32>(),
                TypeId::of::<u64>(),
                TypeId::of::<usize>(),
            ];
            for arg in cmd.get_arguments() {
                if numeric
                    .iter()
                    .any(|t| arg.get_value_parser().type_id() == *t)
                {
                    let name = format!("{path} --{}", arg.get_id());
                    if !arg.is_allow_negative_numbers_set() {
                        bare.push(name.clone());
                    }
                    found.push(name);
                }
            }
            for sub in cmd.get_subcommands() {
                walk(sub, &format!("{path} {}", sub.get_name()), found, bare);
            }
        }
        let (mut found, mut bare) = (Vec::new(), Vec::new());
        walk(&Cli::command(), "eha", &mut found, &mut bare);
        assert!(
            found.contains(&"eha up --duration".to_string()),
            "{found:?}"
        );
        assert!(
            bare.is_empty(),
            "numeric flags without allow_negative_numbers: {bare:?}"
        );
    }
}
