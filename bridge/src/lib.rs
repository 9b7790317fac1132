//! `eha-bridge`: a rig's topics, status and tuning over Zenoh, for other machines.
//!
//! The control loop stays on shared memory on one machine. The bridge is a reader of the
//! bus like the recorder ([`stage::run`]): it takes the log's blocks and the status off
//! iceoryx2 and puts them on Zenoh key expressions `eha/<rig-id>/<topic>` (the iceoryx2
//! service names), each payload in its fixed layout with the layout in the attachment
//! ([`wire`]); it serves `eha set`/`get`/`reset` as queryables. [`remote`] is the other side:
//! what `eha status`, `set`, `get`, `reset`, `recorder` and `viewer` use with `--remote`.
//! [`source`] is where a reader of the log's topics takes its samples from, either way.
//!
//! In real time the bridge never makes the loop wait: its readers are best effort, and what
//! the network does not take in time is dropped and counted ([`eha_msg::BridgeSample`]). In
//! lockstep it waits, so a remote subscriber loses nothing.

pub mod remote;
pub mod source;
pub mod stage;
pub mod wire;

use std::time::Duration;

pub use wire::LayoutMismatch;

#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// A setting of the wrong form (an endpoint, a key): the user's to fix.
    #[error("{0}")]
    Usage(String),
    /// Nothing answered within the patience.
    #[error("{0}")]
    Unreachable(String),
    #[error(transparent)]
    Layout(#[from] LayoutMismatch),
    #[error(transparent)]
    Bus(#[from] eha_bus::BusError),
    #[error("zenoh: {0}")]
    Zenoh(String),
}

fn zenoh_error(what: &str, e: impl std::fmt::Display) -> BridgeError {
    BridgeError::Zenoh(format!("{what}: {e}"))
}

/// The link protocols this build has (Zenoh's `transport_tcp` and `transport_tls`).
pub const PROTOCOLS: &[&str] = &["tcp", "tls"];

/// Checks that `endpoint` is a Zenoh endpoint this build can use: `tcp/HOST:PORT` or
/// `tls/HOST:PORT`.
pub fn check_endpoint(endpoint: &str) -> Result<(), BridgeError> {
    let bad = |why: &str| {
        BridgeError::Usage(format!(
            "endpoint {endpoint}: {why} (expected tcp/HOST:PORT or tls/HOST:PORT)"
        ))
    };
    let parsed: zenoh::config::EndPoint = endpoint.parse().map_err(|_| bad("not an endpoint"))?;
    let locator = parsed.to_locator();
    if !PROTOCOLS.contains(&locator.protocol().as_str()) {
        return Err(bad("a protocol this build does not have"));
    }
    let address = locator.address().as_str().to_string();
    match address.rsplit_once(':') {
        Some((host, port)) if !host.is_empty() && port.parse::<u16>().is_ok() => Ok(()),
        _ => Err(bad("no HOST:PORT")),
    }
}

/// Where a Zenoh session goes, and how.
#[derive(Debug, Clone, Default)]
pub struct Link {
    pub mode: Option<eha_config::BridgeMode>,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub tls: Option<eha_config::TlsConfig>,
    /// How long a client tries to reach its `connect` endpoints before it gives up (none: the
    /// peer's default, which never gives up).
    pub patience: Option<Duration>,
}

impl Link {
    /// The bridge's side, from the rig file's `[bridge]`.
    pub fn bridge(c: &eha_config::BridgeConfig) -> Self {
        Self {
            mode: Some(c.mode),
            listen: c.listen.clone(),
            connect: c.connect.clone(),
            tls: c.tls.clone(),
            patience: None,
        }
    }

    /// A remote tool's side: a client of the bridge at `endpoint`.
    pub fn client(endpoint: &str, tls: Option<eha_config::TlsConfig>, patience: Duration) -> Self {
        Self {
            mode: Some(eha_config::BridgeMode::Client),
            listen: Vec::new(),
            connect: vec![endpoint.to_string()],
            tls,
            patience: Some(patience),
        }
    }

    /// What can be told before a session opens: the endpoints' form, and for `tls/` ones the
    /// TLS files, there.
    pub fn check(&self) -> Result<(), BridgeError> {
        for e in self.listen.iter().chain(&self.connect) {
            check_endpoint(e)?;
            if e.starts_with("tls/") && self.tls.is_none() {
                return Err(BridgeError::Usage(format!(
                    "endpoint {e}: TLS needs the certificate authority ([bridge.tls], or --tls-ca FILE)"
                )));
            }
        }
        let Some(tls) = &self.tls else {
            return Ok(());
        };
        for (what, path) in [
            ("certificate authority", &tls.root_ca_certificate),
            ("certificate", &tls.certificate),
            ("private key", &tls.private_key),
        ] {
            if !path.is_empty() && !std::path::Path::new(path).is_file() {
                return Err(BridgeError::Usage(format!(
                    "TLS {what} {path}: no such file"
                )));
            }
        }
        Ok(())
    }

    fn config(&self) -> Result<zenoh::Config, BridgeError> {
        self.check()?;
        let mut c = zenoh::Config::default();
        let mut set = |key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(|e| BridgeError::Usage(format!("zenoh setting {key} = {value}: {e}")))
        };
        if let Some(mode) = self.mode {
            set("mode", json(&mode.name()))?;
        }
        // The endpoints are named: nothing is looked for on the network by itself.
        set("scouting/multicast/enabled", "false".into())?;
        set("listen/endpoints", json(&self.listen))?;
        set("connect/endpoints", json(&self.connect))?;
        if let Some(p) = self.patience {
            set("connect/timeout_ms", (p.as_millis() as u64).to_string())?;
            set("connect/exit_on_failure", "true".into())?;
        }
        if let Some(tls) = &self.tls {
            for (key, value) in tls_keys(tls) {
                set(&format!("transport/link/tls/{key}"), value)?;
            }
        }
        Ok(c)
    }

    /// Opens the session; a client that reaches none of its endpoints within its patience is
    /// [`BridgeError::Unreachable`].
    pub fn open(&self) -> Result<zenoh::Session, BridgeError> {
        use zenoh::Wait;
        let config = self.config()?;
        zenoh::open(config).wait().map_err(|e| match self.patience {
            Some(p) => {
                tracing::debug!("zenoh: {e}");
                let tls = if self.connect.iter().any(|c| c.starts_with("tls/")) {
                    " (over TLS: does --tls-ca name the authority of the bridge's certificate, and, for a bridge with mtls, --tls-cert and --tls-key one of yours?)"
                } else {
                    ""
                };
                BridgeError::Unreachable(format!(
                    "no bridge answered at {} within {:.0} s{tls}",
                    self.connect.join(", "),
                    p.as_secs_f64()
                ))
            }
            None => zenoh_error("opening the session", e),
        })
    }
}

/// Zenoh's TLS settings for both the side that listens and the side that connects.
fn tls_keys(tls: &eha_config::TlsConfig) -> Vec<(&'static str, String)> {
    let q = |s: &String| json(s);
    let mut keys = vec![("root_ca_certificate", q(&tls.root_ca_certificate))];
    if !tls.certificate.is_empty() {
        keys.push(("listen_certificate", q(&tls.certificate)));
        keys.push(("connect_certificate", q(&tls.certificate)));
    }
    if !tls.private_key.is_empty() {
        keys.push(("listen_private_key", q(&tls.private_key)));
        keys.push(("connect_private_key", q(&tls.private_key)));
    }
    keys.push(("enable_mtls", tls.mtls.to_string()));
    keys
}

/// A value as JSON text, the form of Zenoh's settings.
fn json(value: &impl serde::Serialize) -> String {
    serde_json::to_string(value).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_of_the_wrong_form_are_named() {
        check_endpoint("tcp/127.0.0.1:7447").unwrap();
        check_endpoint("tls/lab-pc.local:7447").unwrap();
        for bad in [
            "127.0.0.1:7447",
            "udp/127.0.0.1:7447",
            "tcp/127.0.0.1",
            "tcp/:99",
        ] {
            let e = check_endpoint(bad).unwrap_err().to_string();
            assert!(
                e.contains(bad) && e.contains("expected tcp/HOST:PORT"),
                "{e}"
            );
        }
    }

    #[test]
    fn tls_without_its_files_is_named_before_a_session_opens() {
        let mut link = Link {
            listen: vec!["tls/127.0.0.1:7447".into()],
            ..Default::default()
        };
        let e = link.check().unwrap_err().to_string();
        assert!(e.contains("needs the certificate authority"), "{e}");
        link.tls = Some(eha_config::TlsConfig {
            root_ca_certificate: "/no/such/ca.pem".into(),
            ..Default::default()
        });
        let e = link.check().unwrap_err().to_string();
        assert_eq!(e, "TLS certificate authority /no/such/ca.pem: no such file");
        link.tls = Some(eha_config::TlsConfig {
            root_ca_certificate: env!("CARGO_MANIFEST_PATH").into(),
            certificate: "/no/such/rig.pem".into(),
            ..Default::default()
        });
        let e = link.check().unwrap_err().to_string();
        assert!(e.contains("certificate /no/such/rig.pem"), "{e}");
    }
}
