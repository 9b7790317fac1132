//! `[viewer]`.

use serde::{Deserialize, Serialize};

/// How `eha up` shows a run in rerun.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ViewerMode {
    /// No viewer stage.
    Off,
    /// Spawn a viewer when a `rerun` binary of the SDK's version is on PATH, else save
    /// `DIR/run.rrd`.
    Auto,
    Spawn,
    Save,
    /// Stream to `url` over gRPC (a viewer on another machine).
    Connect,
}

/// The rig file's `[viewer]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ViewerConfig {
    pub mode: ViewerMode,
    /// Display rate of every series, Hz.
    pub rate: f64,
    /// gRPC address of a running viewer, for `connect`.
    pub url: String,
}

impl Default for ViewerConfig {
    fn default() -> Self {
        Self {
            mode: ViewerMode::Off,
            rate: 500.0,
            url: "rerun+http://127.0.0.1:9876/proxy".into(),
        }
    }
}
