//! `eha`: one binary for the launcher, the stages and the tools.

mod cli;
mod friction;
mod live;
mod stages;
mod study;
mod summary;
mod up;

use clap::Parser;
use cli::{Cli, Cmd, FrictionCmd, LogCmd};
use eha_runtime::stage::Failure;

fn main() {
    // Die quietly when the reader of stdout goes away (`eha ... | head`), as Unix tools do.
    // SAFETY: resetting a signal disposition before any thread exists.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
                let _ = e.print();
                std::process::exit(0);
            }
            // One line that names the flag; `--help` has the rest.
            let text = e.render().to_string();
            let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty());
            let mut first = lines.next().unwrap_or("invalid arguments").to_string();
            // "the following required arguments were not provided:" names them on the next line.
            if first.ends_with(':')
                && let Some(next) = lines.next()
            {
                first = format!("{first} {next}");
            }
            eprintln!("eha: {}", first.trim_start_matches("error: "));
            std::process::exit(2);
        }
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                // The viewer saves .rrd files without rerun's footer on purpose (see
                // eha_viewer::live), and rerun warns about it on every run.
                .unwrap_or_else(|_| {
                    tracing_subscriber::EnvFilter::new(
                        // Zenoh warns of each endpoint it cannot reach; the tools say it once.
                        "warn,re_log_encoding::rrd::file_sink=error,zenoh=error",
                    )
                }),
        )
        .with_writer(std::io::stderr)
        .init();
    let result = match &cli.cmd {
        Cmd::Up(args) => up::up(args),
        Cmd::Check(args) => check(args),
        Cmd::Study(args) => study::study(args),
        Cmd::FrictionId {
            cmd: FrictionCmd::Fit(args),
        } => friction::fit(args),
        Cmd::Clean => clean(),
        Cmd::Log {
            cmd: LogCmd::Export { log, csv, mcap },
        } => export(log, csv.as_deref(), mcap.as_deref()),
        Cmd::Bench { cmd } => eha_bench::run(cmd),
        Cmd::Messages { python } => {
            if *python {
                print!("{}", eha_bus::python::module());
            } else {
                print!("{}", eha_bus::reference::markdown());
            }
            Ok(())
        }
        Cmd::Viewer(args) => stages::viewer(args),
        Cmd::Plant(args) => stages::plant(args),
        Cmd::Io(args) => stages::io(args),
        Cmd::Reset(args) => live::reset(args),
        Cmd::Set(args) => live::set(args),
        Cmd::Get(args) => live::get(args),
        Cmd::Status(args) => live::status(args),
        Cmd::Controller(args) => stages::controller(args),
        Cmd::Recorder(args) => stages::recorder(args),
        Cmd::Bridge(args) => stages::bridge(args),
    };
    if let Err(f) = result {
        std::process::exit(f.report());
    }
}

fn check(args: &cli::RigArgs) -> Result<(), Failure> {
    let rig = stages::load_rig(args)?;
    up::external_controller(&rig)?;
    up::observers(&rig)?;
    up::check_bridge(&rig)?;
    println!(
        "{}: ok (rig {}, Ts {} s, {} s, station {:?}, law {:?}, reference {})",
        args.rig.display(),
        rig.rig.id,
        rig.rig.ts,
        rig.rig.duration,
        rig.station.kind,
        rig.controller.law,
        rig.reference.kind(),
    );
    Ok(())
}

fn clean() -> Result<(), Failure> {
    let (cleaned, failed) = eha_bus::clean_dead_nodes().map_err(|e| Failure::Runtime(e.into()))?;
    println!("removed the resources of {cleaned} dead node(s); {failed} could not be removed");
    let locks = eha_bus::remove_free_locks().map_err(|e| Failure::Runtime(e.into()))?;
    println!("removed {locks} rig lock file(s) that no process holds");
    if failed > 0 {
        return Err(Failure::Failed(format!(
            "{failed} dead node(s) could not be cleaned (permissions?)"
        )));
    }
    Ok(())
}

/// `eha log export`: CSV and/or MCAP of one run.
fn export(
    log: &std::path::Path,
    csv: Option<&std::path::Path>,
    mcap: Option<&std::path::Path>,
) -> Result<(), Failure> {
    let usage = |e: eha_log::LogError| Failure::Usage(e.to_string());
    if let Some(csv) = csv {
        let rows = eha_log::export_csv(log, csv).map_err(usage)?;
        println!("wrote {rows} rows to {}", csv.display());
    }
    if let Some(mcap) = mcap {
        let r = eha_log::mcap::export_mcap(log, mcap).map_err(usage)?;
        let topics: Vec<String> = r.messages.iter().map(|(t, n)| format!("{t} {n}")).collect();
        println!(
            "wrote {} rows to {} as messages of {}",
            r.rows,
            mcap.display(),
            topics.join(", ")
        );
    }
    Ok(())
}
