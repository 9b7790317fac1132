//! The bridge stage (`eha bridge`): the bus's log topics onto Zenoh, and the remote
//! requests back to the rig.
//!
//! One thread reads the bus in passes and answers the queryables; a second puts the samples
//! on Zenoh. Between them a bounded queue: in real time a full one drops (and counts) what
//! the network did not take, so a stalled remote reader never reaches the bus; in lockstep
//! the reader waits on it, and the bus's lossless publishers wait on the reader.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::time::{Duration, Instant};

use eha_bus::shutdown::Shutdown;
use eha_bus::{Bus, Publisher, Reader, Subscriber};
use eha_msg::{
    BridgeSample, ChannelNames, ChannelSample, CommandSample, ControlSample, Message, Payload,
    SensorSample, StageSample, StationState, StatusSample, TelemetrySample, TruthSample, TuneReply,
    TuneRequest, TuningSample, control_ops, tune_ops,
};
use serde::{Deserialize, Serialize};
use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;

use crate::source::LogPorts;
use crate::wire::{self, attachment, to_bytes};
use crate::{BridgeError, Link, zenoh_error};

/// Samples between the bus reader and the Zenoh sender: 2048 blocks of 64 ticks, 26 s at
/// 5 kHz of one topic, or some 5 s of all of them.
const QUEUE: usize = 8192;
/// How often the bridge reports what it passed (`eha status`).
const REPORT_EVERY: Duration = Duration::from_millis(200);
/// How long a remote `eha set`/`get` waits for the controller.
const TUNE_PATIENCE: Duration = Duration::from_secs(3);

pub struct Options {
    pub config: eha_config::BridgeConfig,
    pub lockstep: bool,
}

/// What the bridge passed; the stage writes it as `bridge.json`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct BridgeReport {
    pub sent: u64,
    pub dropped: u64,
    pub requests: u32,
    pub refused: u32,
    /// Whether a remote subscriber was there when the first tick was let go (lockstep).
    pub subscriber_at_start: bool,
    pub cpu_s: f64,
}

/// A sample for the sender: which topic's publisher, its bytes and its attachment.
struct Outgoing {
    topic: usize,
    bytes: Vec<u8>,
    attachment: Vec<u8>,
}

/// The topics the bridge passes on, by index: the publishers are declared in this order.
const BLOCKS: [&str; 5] = [
    SensorSample::BLOCK_TOPIC,
    CommandSample::BLOCK_TOPIC,
    TelemetrySample::BLOCK_TOPIC,
    ChannelSample::BLOCK_TOPIC,
    TruthSample::BLOCK_TOPIC,
];
const OTHERS: [&str; 5] = [
    StatusSample::TOPIC,
    TuningSample::TOPIC,
    StageSample::TOPIC,
    ChannelNames::TOPIC,
    BridgeSample::TOPIC,
];

fn topics() -> impl Iterator<Item = &'static str> {
    BLOCKS.into_iter().chain(OTHERS)
}

fn topic_index(topic: &str) -> usize {
    topics().position(|t| t == topic).unwrap_or(0)
}

/// The bus side: the readers, and the ports the remote requests go to.
struct Ports {
    /// Every topic of the log, as the recorder reads them.
    log: LogPorts,
    stages: Subscriber<StageSample>,
    report: Publisher<BridgeSample>,
}

impl Ports {
    fn open(bus: &Bus, lockstep: bool) -> Result<Self, BridgeError> {
        let reader = if lockstep {
            Reader::Every
        } else {
            Reader::BestEffort
        };
        Ok(Self {
            stages: bus
                .subscriber()
                .buffer(64)
                .reader(Reader::BestEffort)
                .create()?,
            log: LogPorts::open(bus, reader, true)?,
            report: bus.publisher().create()?,
        })
    }
}

/// The reader's side of the queue to the sender.
struct Out {
    tx: SyncSender<Outgoing>,
    lockstep: bool,
    pass: u64,
    dropped: u64,
}

impl Out {
    fn send<M: Payload>(&mut self, sample: &M) -> Result<(), BridgeError> {
        let out = Outgoing {
            topic: topic_index(M::TOPIC),
            bytes: to_bytes(sample),
            attachment: attachment::<M>(self.pass),
        };
        if self.lockstep {
            return self
                .tx
                .send(out)
                .map_err(|_| BridgeError::Zenoh("the sender stopped".into()));
        }
        match self.tx.try_send(out) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(_)) => {
                self.dropped += 1;
                Ok(())
            }
            Err(TrySendError::Disconnected(_)) => {
                Err(BridgeError::Zenoh("the sender stopped".into()))
            }
        }
    }

    /// Every queued sample of `sub`; how many.
    fn forward<M: Payload>(&mut self, sub: &Subscriber<M>) -> Result<usize, BridgeError> {
        let mut n = 0;
        while let Some(s) = sub.try_recv()? {
            self.send(&s)?;
            n += 1;
        }
        Ok(n)
    }
}

/// Puts what comes on the queue on Zenoh until the queue closes.
fn sender(
    session: zenoh::Session,
    rig_id: String,
    rx: Receiver<Outgoing>,
    sent: Arc<AtomicU64>,
) -> Result<(), BridgeError> {
    let publishers = topics()
        .map(|t| {
            session
                .declare_publisher(wire::key(&rig_id, t))
                // The queue in front decides what is dropped; here the sender waits for the
                // link, so what it was handed goes out in order.
                .congestion_control(CongestionControl::Block)
                .wait()
                .map_err(|e| zenoh_error("declaring a publisher", e))
        })
        .collect::<Result<Vec<_>, _>>()?;
    for out in rx {
        publishers[out.topic]
            .put(out.bytes)
            .attachment(out.attachment)
            .wait()
            .map_err(|e| zenoh_error("put", e))?;
        sent.fetch_add(1, Ordering::Relaxed);
    }
    Ok(())
}

/// The bridge's state between passes.
struct Bridge<'a> {
    bus: &'a Bus,
    opts: &'a Options,
    ports: Ports,
    out: Out,
    tune: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<Query>>,
    reset: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<Query>>,
    names_seen: u64,
    last_status: Option<StatusSample>,
    control: Option<Publisher<ControlSample>>,
    report: BridgeReport,
    sent: Arc<AtomicU64>,
    probe: Probe,
}

/// Runs the bridge until `shutdown`; `on_ready` once its ports are open (and, in lockstep
/// with `wait_for_subscriber`, a remote subscriber is there or the wait is over).
pub fn run(
    bus: &Bus,
    opts: &Options,
    shutdown: &Shutdown,
    on_ready: impl FnOnce(),
) -> Result<BridgeReport, BridgeError> {
    let session = Link::bridge(&opts.config).open()?;
    let rig_id = bus.rig_id().to_string();
    let ports = Ports::open(bus, opts.lockstep)?;
    let queryable = |topic: &str| {
        session
            .declare_queryable(wire::key(&rig_id, topic))
            .wait()
            .map_err(|e| zenoh_error("declaring a queryable", e))
    };
    let (tx, rx) = sync_channel(QUEUE);
    let sent = Arc::new(AtomicU64::new(0));
    let mut bridge = Bridge {
        bus,
        opts,
        ports,
        out: Out {
            tx,
            lockstep: opts.lockstep,
            pass: 0,
            dropped: 0,
        },
        tune: queryable("tune")?,
        reset: queryable("reset")?,
        names_seen: 0,
        last_status: None,
        control: None,
        report: BridgeReport::default(),
        sent: sent.clone(),
        probe: Probe::declare(&session, &rig_id)?,
    };
    let thread = {
        let (session, rig_id, sent) = (session.clone(), rig_id.clone(), sent.clone());
        std::thread::Builder::new()
            .name("bridge-sender".into())
            .spawn(move || sender(session, rig_id, rx, sent))
            .map_err(|e| zenoh_error("starting the sender", e))?
    };
    bridge.report.subscriber_at_start = bridge.probe.wait(opts, shutdown);
    on_ready();
    let result = bridge.run(shutdown);
    let Bridge {
        out, mut report, ..
    } = bridge;
    drop(out);
    let sender = thread
        .join()
        .unwrap_or_else(|_| Err(BridgeError::Zenoh("the sender panicked".into())));
    result.and(sender)?;
    // What the sender handed to Zenoh goes out before the session closes.
    session
        .close()
        .wait()
        .map_err(|e| zenoh_error("closing the session", e))?;
    report.sent = sent.load(Ordering::Relaxed);
    report.cpu_s = eha_runtime::clock::cpu_time_s();
    Ok(report)
}

/// Whether a remote subscriber of the sensor blocks is there (Zenoh's matching status of a
/// publisher on their key): what `eha status` shows and what a lockstep run waits for.
struct Probe(zenoh::pubsub::Publisher<'static>);

impl Probe {
    fn declare(session: &zenoh::Session, rig_id: &str) -> Result<Self, BridgeError> {
        session
            .declare_publisher(wire::key(rig_id, SensorSample::BLOCK_TOPIC))
            .wait()
            .map(Probe)
            .map_err(|e| zenoh_error("declaring a publisher", e))
    }

    fn matching(&self) -> bool {
        self.0.matching_status().wait().is_ok_and(|m| m.matching())
    }

    /// In lockstep with `wait_for_subscriber`: waits until a remote subscriber is there (or
    /// the wait is over); whether one is.
    fn wait(&self, opts: &Options, shutdown: &Shutdown) -> bool {
        if !opts.lockstep || opts.config.wait_for_subscriber <= 0.0 {
            return self.matching();
        }
        let t0 = Instant::now();
        let wait = Duration::from_secs_f64(opts.config.wait_for_subscriber);
        while t0.elapsed() < wait && !shutdown.requested() {
            if self.matching() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        tracing::warn!(
            "bridge: no remote subscriber within bridge.wait_for_subscriber = {} s; the run starts without one",
            opts.config.wait_for_subscriber
        );
        false
    }
}

impl Bridge<'_> {
    fn run(&mut self, shutdown: &Shutdown) -> Result<(), BridgeError> {
        let mut last_report = Instant::now();
        loop {
            // After a stop request, one more pass takes what is still queued.
            let finishing = shutdown.requested();
            let got = self.pass()?;
            self.answer()?;
            if last_report.elapsed() >= REPORT_EVERY || finishing {
                last_report = Instant::now();
                self.publish_report(finishing)?;
            }
            if finishing {
                return Ok(());
            }
            if got == 0 {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    }

    /// One pass over the bus: every topic's queue in turn; how many samples it took.
    fn pass(&mut self) -> Result<usize, BridgeError> {
        self.out.pass += 1;
        let (p, out) = (&mut self.ports, &mut self.out);
        let log = &p.log;
        let mut got = out.forward(&log.sensor)?;
        if let Some(command) = &log.command {
            got += out.forward(command)?;
        }
        got += out.forward(&log.telemetry)?;
        got += out.forward(&log.channels)?;
        got += out.forward(&log.truth)?;
        while let Some(s) = log.status.try_recv()? {
            self.last_status = Some(s);
            out.send(&s)?;
            got += 1;
        }
        if let Some(tuning) = &log.tuning {
            got += out.forward(tuning)?;
        }
        got += out.forward(&p.stages)?;
        let names = log.names.latest();
        if names.seq != self.names_seen {
            self.names_seen = names.seq;
            out.send(&names)?;
        }
        Ok(got)
    }

    fn publish_report(&mut self, stopped: bool) -> Result<(), BridgeError> {
        let r = &mut self.report;
        r.dropped = self.out.dropped;
        let sample = BridgeSample {
            seq: self.out.pass,
            sent: self.sent.load(Ordering::Relaxed),
            dropped: r.dropped,
            subscribers: self.probe.matching() as u32,
            requests: r.requests,
            refused: r.refused,
            stopped: stopped as u32,
        };
        self.ports.report.send(&sample)?;
        self.out.send(&sample)
    }

    /// Answers the remote requests that came.
    fn answer(&mut self) -> Result<(), BridgeError> {
        while let Ok(Some(q)) = self.tune.try_recv() {
            self.report.requests += 1;
            let reply = self.tune_request(&q);
            self.reply(&q, reply);
        }
        while let Ok(Some(q)) = self.reset.try_recv() {
            self.report.requests += 1;
            let reply = self.reset_request();
            self.reply(&q, reply);
        }
        Ok(())
    }

    fn reply(&mut self, q: &Query, reply: Result<TuneReply, String>) {
        let result = match reply {
            Ok(r) => {
                if r.ok == 0 {
                    self.report.refused += 1;
                }
                q.reply(q.key_expr().clone(), to_bytes(&r))
                    .attachment(attachment::<TuneReply>(0))
                    .wait()
            }
            Err(text) => {
                self.report.refused += 1;
                q.reply_err(text).wait()
            }
        };
        if let Err(e) = result {
            tracing::warn!("bridge: reply to {}: {e}", q.key_expr());
        }
    }

    /// A remote `eha set` or `eha get`, forwarded to the controller's tuning server.
    fn tune_request(&self, q: &Query) -> Result<TuneReply, String> {
        let key = q.key_expr().to_string();
        let payload = q.payload().map(|p| p.to_bytes().into_owned());
        let attached = q.attachment().map(|a| a.to_bytes().into_owned());
        let (Some(bytes), Some(attached)) = (payload, attached) else {
            return Err(format!(
                "{key}: a request carries a TuneRequest and its layout"
            ));
        };
        let layout = wire::read_attachment(&attached).map_or(&[][..], |(_, l)| l);
        let request: TuneRequest = wire::decode(&key, layout, &bytes).map_err(|e| e.to_string())?;
        if request.op == tune_ops::SET && !self.opts.config.remote_tuning {
            let why = format!(
                "remote tuning is off on rig {} (bridge.remote_tuning = false); nothing changed",
                self.bus.rig_id()
            );
            tracing::warn!(
                "tuning refused: {why}: {}",
                request.text().lines().collect::<Vec<_>>().join(", ")
            );
            return Ok(TuneReply::new(false, 0, &why));
        }
        self.bus
            .ask_controller(request, TUNE_PATIENCE)
            .map_err(|e| e.to_string())
    }

    /// A remote `eha reset`: a latched trip is cleared as `eha reset` does; the remote
    /// tool watches the status for the station to run again.
    fn reset_request(&mut self) -> Result<TuneReply, String> {
        let rig = self.bus.rig_id().to_string();
        if !self.opts.config.remote_tuning {
            let why = format!(
                "remote reset is off on rig {rig} (bridge.remote_tuning = false); the station stays as it is"
            );
            tracing::warn!("reset refused: {why}");
            return Ok(TuneReply::new(false, 0, &why));
        }
        let Some(status) = self.last_status else {
            return Err(format!("no status from the station of rig {rig}"));
        };
        if StationState::from_u32(status.state) != Some(StationState::Tripped) {
            return Ok(TuneReply::new(true, status.seq, "not tripped"));
        }
        if self.control.is_none() {
            self.control = Some(self.bus.publisher().create().map_err(|e| e.to_string())?);
        }
        let control = self.control.as_ref().ok_or("no control port")?;
        control
            .send(&ControlSample {
                seq: status.seq,
                op: control_ops::RESET,
            })
            .map_err(|e| e.to_string())?;
        Ok(TuneReply::new(true, status.seq, "reset sent"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn out(lockstep: bool, room: usize) -> (Out, Receiver<Outgoing>) {
        let (tx, rx) = sync_channel(room);
        let out = Out {
            tx,
            lockstep,
            pass: 7,
            dropped: 0,
        };
        (out, rx)
    }

    /// In real time what the sender has no room for is dropped and counted, never waited
    /// for; what was queued goes out in order, with its pass and layout attached.
    #[test]
    fn a_full_queue_drops_and_counts_in_real_time() {
        let (mut out, rx) = out(false, 2);
        for seq in 0..5 {
            let s = StatusSample {
                seq,
                ..Default::default()
            };
            out.send(&s).unwrap();
        }
        assert_eq!(out.dropped, 3);
        let got: Vec<Outgoing> = rx.try_iter().collect();
        assert_eq!(got.len(), 2);
        for (k, o) in got.iter().enumerate() {
            assert_eq!(o.topic, topic_index(StatusSample::TOPIC));
            assert_eq!(o.bytes[..8], (k as u64).to_le_bytes());
            assert_eq!(o.attachment, attachment::<StatusSample>(7));
        }
    }

    /// In lockstep the reader waits for room instead: nothing is dropped.
    #[test]
    fn a_full_queue_waits_in_lockstep() {
        let (mut out, rx) = out(true, 1);
        let reader = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(50));
            rx.iter().count()
        });
        for _ in 0..20 {
            out.send(&StatusSample::default()).unwrap();
        }
        drop(out);
        assert_eq!(reader.join().unwrap(), 20);
    }

    /// A sender that stopped is an error, not a drop.
    #[test]
    fn a_stopped_sender_is_an_error() {
        for lockstep in [false, true] {
            let (mut out, rx) = out(lockstep, 4);
            drop(rx);
            assert!(out.send(&StatusSample::default()).is_err());
            assert_eq!(out.dropped, 0);
        }
    }
}
