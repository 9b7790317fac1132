//! `[bridge]`: the rig's topics, status and tuning over Zenoh, for other machines.

use serde::{Deserialize, Serialize};

use crate::*;

/// Zenoh's two roles for the bridge: a peer (listens and connects as the rig file says) or a
/// client of a Zenoh router.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BridgeMode {
    Peer,
    Client,
}

impl BridgeMode {
    pub fn name(self) -> &'static str {
        match self {
            BridgeMode::Peer => "peer",
            BridgeMode::Client => "client",
        }
    }
}

/// The rig file's `[bridge]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    pub enabled: bool,
    pub mode: BridgeMode,
    /// Zenoh endpoints the bridge listens on (`tcp/127.0.0.1:7447`, `tls/0.0.0.0:7447`).
    pub listen: Vec<String>,
    /// Zenoh endpoints (a router, another machine) the bridge connects to.
    pub connect: Vec<String>,
    /// Whether `eha set --remote` may change the controller's settings; `eha get` is always
    /// served.
    pub remote_tuning: bool,
    /// In lockstep: how long the bridge waits for a remote subscriber (`eha recorder
    /// --remote`) before the station's first tick, s; 0 starts at once. A lockstep run is
    /// lossless towards the subscribers that are there when it starts.
    pub wait_for_subscriber: f64,
    /// Zenoh's TLS for `tls/` endpoints: the files of a certificate authority, and of this
    /// side's certificate and key.
    pub tls: Option<TlsConfig>,
}

/// TLS for the bridge's `tls/` endpoints (PEM files).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TlsConfig {
    /// The certificate authority that signed the other side's certificate.
    pub root_ca_certificate: String,
    /// This side's certificate and private key.
    pub certificate: String,
    pub private_key: String,
    /// Whether the other side must show a certificate of `root_ca_certificate` too (mutual
    /// TLS: only holders of a certificate of the lab's authority connect).
    pub mtls: bool,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            mode: BridgeMode::Peer,
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: Vec::new(),
            remote_tuning: false,
            wait_for_subscriber: 0.0,
            tls: None,
        }
    }
}

impl BridgeConfig {
    pub fn validate(&self) -> Result<(), ParamError> {
        let w = self.wait_for_subscriber;
        if !(w.is_finite() && (0.0..=60.0).contains(&w)) {
            return Err(ParamError {
                key: "bridge.wait_for_subscriber".into(),
                value: w,
                allowed: "in [0, 60] s".into(),
            });
        }
        Ok(())
    }
}
