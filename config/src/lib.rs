//! `eha-config`: the rig file, one TOML file that describes a whole rig (every key in
//! docs/rig-file.md), one module per section. Every table rejects
//! unknown keys, and every value is validated with a message that names its key.
//!
//! Physical sections reuse the model's types ([`ActuatorParams`], [`PlantConfig`]); the
//! controller's and the reference's types live here so that every stage reads the same file.

use std::collections::BTreeMap;
use std::path::Path;

use eha_model::{ActuatorParams, FrictionSets, LoadParams, ParamError, PlantConfig, StribeckSet};
pub use eha_msg::Stage;
use serde::{Deserialize, Serialize};

mod bridge;
mod controller;
mod detectors;
mod friction;
mod process;
mod recorder;
mod reference;
mod rig;
mod station;
#[cfg(test)]
mod tests;
mod viewer;

pub use bridge::*;
pub use controller::*;
pub use detectors::*;
pub use friction::*;
pub use process::*;
pub use recorder::*;
pub use reference::*;
pub use rig::*;
pub use station::*;
pub use viewer::*;

/// A rig file that cannot be used: a one-line reason that names the file, key or flag.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: {source}")]
    Invalid { path: String, source: ParamError },
    #[error("--set {arg}: {message}")]
    Override { arg: String, message: String },
}

/// The rig that commands run when none is named, relative to the repository root.
pub const DEFAULT_RIG: &str = "launch/emulator.toml";

/// What `eha set` may change on a running rig (the rest needs a restart).
pub const TUNABLE: &[&str] = &[
    "controller.poles",
    "controller.estimate.gamma",
    "controller.estimate.mode",
    "controller.p_gain",
    "reference.amplitude",
    "reference.frequency",
];

/// A whole rig.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RigFile {
    pub rig: RigSection,
    pub actuator: ActuatorParams,
    pub plant: PlantConfig,
    pub controller: ControllerConfig,
    pub reference: ReferenceConfig,
    pub station: StationConfig,
    pub recorder: RecorderConfig,
    pub viewer: ViewerConfig,
    pub bridge: BridgeConfig,
    pub process: BTreeMap<String, ProcessConfig>,
    /// Observers of the user's, by name.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub stage: BTreeMap<String, ObserverConfig>,
    /// Free-form notes (who, what specimen); carried into the run's sidecar.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub notes: BTreeMap<String, String>,
}

impl RigFile {
    /// Reads, overrides (`KEY=VALUE`, dotted keys) and validates a rig file. A friction file
    /// it names is read relative to the rig file's folder.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        Self::parse_in(&text, &path.display().to_string(), overrides, dir)
    }

    /// Parses rig-file text; `origin` names it in messages, files it names are relative to the
    /// working directory.
    pub fn parse(text: &str, origin: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        Self::parse_in(text, origin, overrides, Path::new("."))
    }

    fn parse_in(
        text: &str,
        origin: &str,
        overrides: &[String],
        dir: &Path,
    ) -> Result<Self, ConfigError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.into(),
            message: one_line(&e.to_string()),
        })?;
        Self::from_table(table, origin, overrides, dir)
    }

    fn from_table(
        mut table: toml::Table,
        origin: &str,
        overrides: &[String],
        dir: &Path,
    ) -> Result<Self, ConfigError> {
        for arg in overrides {
            apply_override(&mut table, arg)?;
        }
        let mut rig: RigFile =
            table
                .try_into()
                .map_err(|e: toml::de::Error| ConfigError::Parse {
                    path: origin.into(),
                    message: one_line(&e.to_string()),
                })?;
        if let Some(file) = rig.controller.estimate.file.take() {
            let path = if file.is_absolute() {
                file
            } else {
                dir.join(file)
            };
            let friction = FrictionFile::read(&path).map_err(|e| ConfigError::Parse {
                path: origin.into(),
                message: format!("controller.estimate.file: {e}"),
            })?;
            rig.controller.estimate.up = friction.up.set();
            rig.controller.estimate.down = friction.down.set();
            rig.notes
                .insert("friction_file".into(), path.display().to_string());
        }
        if let Some(file) = rig.plant.load.profile.take() {
            let path = if file.is_absolute() {
                file
            } else {
                dir.join(file)
            };
            let fail = |message: String| ConfigError::Parse {
                path: origin.into(),
                message: format!("plant.load.profile: {}: {message}", path.display()),
            };
            let text = std::fs::read_to_string(&path).map_err(|e| fail(e.to_string()))?;
            rig.plant.load.samples = eha_model::LoadSamples::parse(&text).map_err(fail)?;
            rig.plant.load.profile = Some(std::path::absolute(&path).unwrap_or(path));
        }
        rig.validate().map_err(|source| ConfigError::Invalid {
            path: origin.into(),
            source,
        })?;
        Ok(rig)
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        self.rig.validate()?;
        self.actuator.validate("actuator")?;
        self.plant.validate("plant")?;
        self.controller.validate(self.actuator.valve.i_r)?;
        self.controller.model.validate(&self.actuator)?;
        self.reference.validate(self.actuator.x_max)?;
        self.station.validate(self.rig.ts)?;
        self.recorder.validate()?;
        self.bridge.validate()?;
        let rate = self.viewer.rate;
        if !(rate.is_finite() && rate > 0.0 && rate <= 1.0 / self.rig.ts) {
            return Err(ParamError {
                key: "viewer.rate".into(),
                value: rate,
                allowed: format!("in (0, {}] Hz (the tick rate)", 1.0 / self.rig.ts),
            });
        }
        for (name, p) in &self.process {
            let Some(stage) = Stage::from_name(name) else {
                return Err(ParamError {
                    key: format!("process.{name}"),
                    value: f64::NAN,
                    allowed: format!("a stage name, one of {}", Stage::names()),
                });
            };
            p.validate(stage)?;
        }
        for (name, o) in &self.stage {
            o.validate(name)?;
        }
        // After every key's own range, so that a bad key is named before what it makes.
        self.plant.validate_with(&self.actuator, self.rig.ts)
    }

    /// The `[process.<name>]` settings of a stage (defaults when absent).
    pub fn process(&self, stage: Stage) -> ProcessConfig {
        self.process.get(stage.name()).cloned().unwrap_or_default()
    }

    /// This rig with the `KEY=VALUE` changes of `eha set`, validated as a whole; only keys of
    /// [`TUNABLE`] are accepted.
    pub fn retuned(&self, changes: &[String]) -> Result<RigFile, ConfigError> {
        for arg in changes {
            let key = arg.split_once('=').map_or(arg.as_str(), |(k, _)| k).trim();
            if !TUNABLE.contains(&key) {
                return Err(ConfigError::Override {
                    arg: arg.clone(),
                    message: format!(
                        "`{key}` cannot be changed on a running rig; these can: {}",
                        TUNABLE.join(", ")
                    ),
                });
            }
        }
        let table = toml::Table::try_from(self).map_err(|e| ConfigError::Parse {
            path: "the running rig".into(),
            message: one_line(&e.to_string()),
        })?;
        Self::from_table(table, "the running rig", changes, Path::new("."))
    }

    /// The current value of each [`TUNABLE`] key, as TOML (`reference.amplitude = 0.02`);
    /// keys the rig does not have (a step reference has no frequency) are left out.
    pub fn tunables(&self) -> Vec<(String, String)> {
        let Ok(table) = toml::Table::try_from(self) else {
            return Vec::new();
        };
        TUNABLE
            .iter()
            .filter_map(|key| {
                let mut node = &toml::Value::Table(table.clone());
                for part in key.split('.') {
                    node = node.get(part)?;
                }
                Some((key.to_string(), node.to_string()))
            })
            .collect()
    }

    /// The resolved file as TOML text (what a run's sidecar records).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# not serializable: {e}\n"))
    }

    /// The current limit of the law, A.
    pub fn i_max(&self) -> f64 {
        self.controller.i_max.unwrap_or(self.actuator.valve.i_r)
    }
}

/// Sets `a.b.c = value` in a TOML table; the value is parsed as TOML, else taken as a string.
fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), ConfigError> {
    let fail = |message: String| ConfigError::Override {
        arg: arg.into(),
        message,
    };
    let (key, raw) = arg
        .split_once('=')
        .ok_or_else(|| fail("expected KEY=VALUE".into()))?;
    let key = key.trim();
    let raw = raw.trim();
    let value: toml::Value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(fail("empty key".into()));
    }
    let mut node = table;
    for part in &parts[..parts.len() - 1] {
        let entry = node
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = entry
            .as_table_mut()
            .ok_or_else(|| fail(format!("`{part}` is not a table")))?;
    }
    node.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}
