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
    /// Serve rerun's web viewer on `bind`:`web_port`, for a browser.
    Web,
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
    /// `web`: the address the web viewer and its data are served on (127.0.0.1: this
    /// machine only; 0.0.0.0: every interface).
    pub bind: String,
    /// `web`: the port of the page, and of the gRPC server the page reads the data from.
    pub web_port: u16,
    pub grpc_port: u16,
}

impl Default for ViewerConfig {
    fn default() -> Self {
        Self {
            mode: ViewerMode::Off,
            rate: 500.0,
            url: "rerun+http://127.0.0.1:9876/proxy".into(),
            bind: "127.0.0.1".into(),
            web_port: 9090,
            grpc_port: 9877,
        }
    }
}
