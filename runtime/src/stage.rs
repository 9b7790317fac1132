//! What every stage's main shares: how it ends (a user error exits 2 with one line, a
//! failure of the rig exits 1), the line that says its ports are up, and its rig file.

use std::io::Write;
use std::path::Path;

use eha_config::{ConfigError, RigFile};
use eha_msg::Stage;

pub enum Failure {
    /// Bad flags, a missing or malformed rig file, a value out of range.
    Usage(String),
    /// Something broke while running.
    Runtime(anyhow::Error),
    /// The run completed but something in it failed (a stage died, the station tripped).
    Failed(String),
}

impl Failure {
    /// Prints the one-line reason and returns the exit code.
    pub fn report(&self) -> i32 {
        match self {
            Failure::Usage(m) => {
                eprintln!("eha: {m}");
                2
            }
            Failure::Runtime(e) => {
                eprintln!("eha: {e:#}");
                1
            }
            Failure::Failed(m) => {
                eprintln!("eha: {m}");
                1
            }
        }
    }
}

/// The line a stage prints on stdout when its ports are up (the launcher waits for it).
pub const READY: &str = "eha-ready";

pub fn announce_ready(stage: Stage) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{READY} {stage}");
    let _ = out.flush();
}

/// A rig file with overrides, or the usage error that names what is wrong; a missing default
/// rig says where it is looked for (an installed `eha` run outside the repository).
pub fn load_rig_file(path: &Path, overrides: &[String]) -> Result<RigFile, Failure> {
    RigFile::load(path, overrides).map_err(|e| {
        let missing = matches!(&e, ConfigError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound);
        if missing && path == Path::new(eha_config::DEFAULT_RIG) {
            Failure::Usage(format!(
                "{e} (the default rig, relative to the repository root: run there or name a rig file)"
            ))
        } else {
            Failure::Usage(e.to_string())
        }
    })
}

/// The value of a numeric flag that must be finite and above 0 (`unit` ends the message: ` s`).
pub fn positive(flag: &str, value: f64, unit: &str) -> Result<f64, Failure> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(Failure::Usage(format!("{flag} {value}: must be > 0{unit}")))
    }
}
