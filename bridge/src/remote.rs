//! The other machine's side of the bridge: a Zenoh client that reads a rig's topics and
//! sends it requests (`eha status`, `set`, `get`, `reset` and `recorder` with `--remote`).

use std::time::Duration;

use eha_msg::{Payload, TuneReply, TuneRequest};
use zenoh::Wait;
use zenoh::handlers::FifoChannel;

use crate::wire::{self, LayoutMismatch};
use crate::{BridgeError, Link, zenoh_error};

/// A client of a rig's bridge.
pub struct Remote {
    session: zenoh::Session,
    rig_id: String,
    endpoint: String,
}

/// One sample as it came from the bridge.
pub struct Incoming {
    /// The topic (`sensor/block`, `status`, ...).
    pub topic: String,
    /// The bridge's pass it was sent in ([`wire`]).
    pub pass: u64,
    key: String,
    layout: Vec<u8>,
    bytes: Vec<u8>,
}

impl Incoming {
    /// The sample as `M`, if the bridge's layout of it is this build's.
    pub fn decode<M: Payload>(&self) -> Result<M, LayoutMismatch> {
        wire::decode(&self.key, &self.layout, &self.bytes)
    }
}

/// Every topic of a rig, in the order the bridge sent them (one subscription, one queue).
pub struct Feed {
    sub: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    prefix: usize,
    /// The session stays open while the feed reads, whatever becomes of the [`Remote`].
    _session: zenoh::Session,
}

impl Feed {
    fn incoming(&self, s: zenoh::sample::Sample) -> Option<Incoming> {
        let key = s.key_expr().as_str().to_string();
        let attached = s.attachment()?.to_bytes();
        let (pass, layout) = wire::read_attachment(&attached)?;
        Some(Incoming {
            topic: key.get(self.prefix..)?.to_string(),
            pass,
            layout: layout.to_vec(),
            bytes: s.payload().to_bytes().into_owned(),
            key,
        })
    }

    /// The next sample that has come, if any (one without the bridge's attachment is not
    /// the bridge's, and is skipped).
    pub fn try_recv(&self) -> Result<Option<Incoming>, BridgeError> {
        loop {
            match self.sub.try_recv().map_err(|e| zenoh_error("receive", e))? {
                None => return Ok(None),
                Some(s) => {
                    if let Some(i) = self.incoming(s) {
                        return Ok(Some(i));
                    }
                }
            }
        }
    }

    /// The next sample, waiting up to `timeout` for it.
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Option<Incoming>, BridgeError> {
        match self
            .sub
            .recv_timeout(timeout)
            .map_err(|e| zenoh_error("receive", e))?
        {
            Some(s) => Ok(self.incoming(s)),
            None => Ok(None),
        }
    }
}

impl Remote {
    /// Connects to the bridge of rig `rig_id` at `endpoint` within `patience`.
    pub fn connect(
        endpoint: &str,
        rig_id: &str,
        tls: Option<eha_config::TlsConfig>,
        patience: Duration,
    ) -> Result<Self, BridgeError> {
        crate::check_endpoint(endpoint)?;
        let session = Link::client(endpoint, tls, patience).open()?;
        Ok(Self {
            session,
            rig_id: rig_id.to_string(),
            endpoint: endpoint.to_string(),
        })
    }

    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    /// Subscribes to every topic of the rig, with room for `capacity` samples: a full queue
    /// makes the bridge wait in lockstep, and drop in real time.
    pub fn subscribe(&self, capacity: usize) -> Result<Feed, BridgeError> {
        let prefix = wire::key(&self.rig_id, "");
        let sub = self
            .session
            .declare_subscriber(format!("{prefix}**"))
            .with(FifoChannel::new(capacity))
            .wait()
            .map_err(|e| zenoh_error("subscribe", e))?;
        Ok(Feed {
            sub,
            prefix: prefix.len(),
            _session: self.session.clone(),
        })
    }

    /// Sends `request` to the bridge's `topic` queryable (`tune`, `reset`) and waits up to
    /// `patience` for its reply.
    pub fn ask(
        &self,
        topic: &str,
        request: &TuneRequest,
        patience: Duration,
    ) -> Result<TuneReply, BridgeError> {
        let key = wire::key(&self.rig_id, topic);
        let replies = self
            .session
            .get(&key)
            .payload(wire::to_bytes(request))
            .attachment(wire::attachment::<TuneRequest>(0))
            .timeout(patience)
            .wait()
            .map_err(|e| zenoh_error("request", e))?;
        match replies.recv_timeout(patience + Duration::from_millis(500)) {
            Ok(Some(reply)) => match reply.result() {
                Ok(sample) => {
                    let attached = sample
                        .attachment()
                        .map(|a| a.to_bytes().into_owned())
                        .unwrap_or_default();
                    let layout = wire::read_attachment(&attached).map_or(&[][..], |(_, l)| l);
                    Ok(wire::decode(&key, layout, &sample.payload().to_bytes())?)
                }
                Err(e) => Err(BridgeError::Usage(format!(
                    "{key}: {}",
                    e.payload().try_to_string().unwrap_or_default()
                ))),
            },
            _ => Err(BridgeError::Unreachable(format!(
                "no bridge of rig {} answered on {key} at {} within {:.0} s",
                self.rig_id,
                self.endpoint,
                patience.as_secs_f64()
            ))),
        }
    }
}
