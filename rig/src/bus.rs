//! The shared-memory bus: one iceoryx2 node per process, one builder per service.
//!
//! Every process opens a topic through [`Bus::publisher`] or [`Bus::subscriber`] (a queue), or
//! through [`Bus::newest_writer`] or [`Bus::newest_reader`] (a blackboard that holds the newest
//! sample), which build the service with the same settings (iceoryx2 treats them as minimums
//! and refuses mismatches) and check the layout fingerprint of the message type before
//! connecting. Service names are `eha/<rig-id>/<topic>`; the event service that wakes blocked
//! readers is `eha/<rig-id>/<topic>/event`.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::port::backpressure_strategy::BackpressureStrategy;
use iceoryx2::port::listener::{Listener as IoxListener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier as IoxNotifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::reader::{BlackboardValue, EntryHandle, Reader as IoxReader};
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::port::writer::{EntryHandleMut, Writer as IoxWriter};
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::AttributeSpecifier;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::builder::blackboard::{BlackboardCreateError, BlackboardOpenError};
use iceoryx2::service::port_factory::blackboard::PortFactory as BoardFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSub;

use crate::msg::{Block, Message, Payload, TuneReply, TuneRequest};

pub type Ipc = ipc::Service;

/// Environment variable that sets the iceoryx2 prefix of this process's shared-memory files,
/// so that test runs (or rigs) cannot meet at the iceoryx2 level either.
pub const PREFIX_ENV: &str = "EHA_IOX2_PREFIX";

/// Readers a topic may have. Every reader's queue holds at most [`Payload::QUEUE`] payloads
/// (3.3 s at 5 kHz), which publishers preallocate for each: the memory price of never
/// blocking a publisher.
pub const MAX_SUBSCRIBERS: usize = 6;
pub const MAX_PUBLISHERS: usize = 2;
const MAX_NODES: usize = 16;
/// Publishers gone with samples still queued that a subscriber keeps reading from.
const EXPIRED_PUBLISHERS: usize = 2 * MAX_PUBLISHERS;
const LAYOUT_KEY: &str = "eha.layout";
/// The key of the one entry of a topic's blackboard ([`Bus::newest_writer`]).
const NEWEST: u64 = 0;
/// Attempts, 1 ms apart, to open or create a blackboard that another process is creating or
/// removing at the same moment.
const BOARD_TRIES: usize = 1000;

type Board = BoardFactory<Ipc, u64>;

#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("iceoryx2 {what}: {detail}")]
    Iox { what: String, detail: String },
    #[error(
        "layout mismatch on {service}: this build sends {ours}, the running rig uses {theirs}; rebuild both sides from the same source"
    )]
    Layout {
        service: String,
        ours: String,
        theirs: String,
    },
    // Not `source`: the message already says it, and the launcher prints a cause chain.
    #[error("rig lock {path}: {cause}")]
    Lock { path: String, cause: std::io::Error },
    #[error(
        "rig `{rig_id}` already has a {role} ({holder}): stop that one first, or give this one another --rig-id"
    )]
    Taken {
        rig_id: String,
        role: &'static str,
        holder: String,
    },
}

/// An iceoryx2 error as a [`BusError`], for ports built outside this module.
pub fn iox_error(what: impl Into<String>, e: impl std::fmt::Debug) -> BusError {
    iox(what, e)
}

fn iox(what: impl Into<String>, e: impl std::fmt::Debug) -> BusError {
    BusError::Iox {
        what: what.into(),
        detail: format!("{e:?}"),
    }
}

/// The iceoryx2 configuration of this process (its prefix from [`PREFIX_ENV`]).
pub fn iox_config() -> Result<Config, BusError> {
    let mut config = Config::global_config().clone();
    // A subscriber scans every slot of its connection table on each receive, the slots kept
    // for expired publishers included: with iceoryx2's default of 128, an empty poll (the
    // loop's waits are made of them) walked 130 slots. A rig's topics have at most two
    // publishers, so a restarted stage's leftover samples fit in a few.
    config
        .defaults
        .publish_subscribe
        .subscriber_expired_connection_buffer = EXPIRED_PUBLISHERS;
    if let Ok(prefix) = std::env::var(PREFIX_ENV) {
        config.global.prefix = FileName::new(prefix.as_bytes())
            .map_err(|e| iox(format!("prefix `{prefix}` from {PREFIX_ENV}"), e))?;
    }
    Ok(config)
}

/// What a publisher does when a subscriber's queue is full.
#[derive(Clone)]
pub enum Delivery {
    /// Drop the sample for that subscriber (real time: the loop never waits for a logger).
    Lossy,
    /// Wait until a [`Reader::Every`] subscriber makes room (lockstep: the recorder loses no
    /// sample). After [`LOSSLESS_PATIENCE`] without room the stage stops itself
    /// ([`Shutdown::fail`](crate::shutdown::Shutdown::fail)): a run that went on would either
    /// crawl (each send waiting that long) or lose rows; from then on samples are dropped for
    /// a full queue. A stop waits for room for up to [`STOP_PATIENCE`] more (the launcher
    /// continues a suspended recorder as it stops the rig, and the last rows of a run go out
    /// as the loop stops), then drops. [`Reader::BestEffort`] subscribers (the viewer) are
    /// never waited for.
    Lossless(crate::shutdown::Shutdown),
}

/// What a subscriber asks of the publishers when its queue is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reader {
    /// Every sample: lockstep publishers wait for room.
    Every,
    /// Best effort: a full queue drops samples, whatever the mode (the viewer, status tools).
    BestEffort,
}

impl Reader {
    /// The port name that tells publishers which kind of reader this is.
    fn port_name(self) -> &'static str {
        match self {
            Reader::Every => "every",
            Reader::BestEffort => "best-effort",
        }
    }
}

impl Delivery {
    pub fn for_mode(lockstep: bool, shutdown: &crate::shutdown::Shutdown) -> Self {
        if lockstep {
            Delivery::Lossless(shutdown.clone())
        } else {
            Delivery::Lossy
        }
    }
}

pub const LOSSLESS_PATIENCE: Duration = Duration::from_secs(5);
/// How long past a stop a lossless send still waits for room: well inside the 5 s the
/// launcher gives a loop stage to stop.
pub const STOP_PATIENCE: Duration = Duration::from_secs(1);

/// The controller loop loans its next samples ([`Publisher::prepare`]) this long after its
/// send, while it waits for the next sensor sample: by then the station has taken (and
/// released) the last one.
pub const PREPARE_AFTER_NS: u64 = 500;

/// One process's connection to the rig's bus.
pub struct Bus {
    node: Node<Ipc>,
    config: Config,
    rig_id: String,
}

impl Bus {
    /// Creates this process's node (`stage` names it). Signal handling is left to the process
    /// (signal-hook): iceoryx2's own handler would swallow SIGINT/SIGTERM. Creating the node also
    /// removes the resources of dead nodes.
    pub fn open(rig_id: &str, stage: &str) -> Result<Self, BusError> {
        iceoryx2::prelude::set_log_level(LogLevel::Error);
        let config = iox_config()?;
        let name = NodeName::new(&format!("eha-{rig_id}-{stage}"))
            .map_err(|e| iox(format!("node name for {stage}"), e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| iox("node creation", e))?;
        Ok(Self {
            node,
            config,
            rig_id: rig_id.to_string(),
        })
    }

    pub fn rig_id(&self) -> &str {
        &self.rig_id
    }

    pub fn service_name(&self, topic: &str) -> String {
        service_name(&self.rig_id, topic)
    }

    /// The attribute that names `M`'s layout, after checking that the service `name` of
    /// `pattern`, if it exists, was created with the same one.
    fn layout<M: Payload>(
        &self,
        sname: &ServiceName,
        pattern: MessagingPattern,
    ) -> Result<(AttributeKey, AttributeValue), BusError> {
        let ours = layout_value::<M>();
        if let Some(theirs) = self.existing_layout(sname, pattern)?
            && theirs != ours
        {
            return Err(BusError::Layout {
                service: sname.to_string(),
                ours,
                theirs,
            });
        }
        // A build from before `sensor` became a blackboard would never meet this one: the two
        // kinds of service live side by side under one name.
        let other = match pattern {
            MessagingPattern::Blackboard => MessagingPattern::PublishSubscribe,
            _ => MessagingPattern::Blackboard,
        };
        if let Some(theirs) = self.existing_layout(sname, other)? {
            return Err(BusError::Layout {
                service: sname.to_string(),
                ours: format!("{ours} as {}", kind_of_service(pattern)),
                theirs: format!("{theirs} as {}", kind_of_service(other)),
            });
        }
        let key: AttributeKey = LAYOUT_KEY.try_into().map_err(|e| iox("attribute key", e))?;
        let value: AttributeValue = ours
            .as_str()
            .try_into()
            .map_err(|e| iox("attribute value", e))?;
        Ok((key, value))
    }

    fn service_name_of(&self, topic: &str) -> Result<ServiceName, BusError> {
        let name = self.service_name(topic);
        ServiceName::new(&name).map_err(|e| iox(format!("service name {name}"), e))
    }

    /// The publish-subscribe service of `M`, opened or created with the rig's settings after a
    /// layout check.
    fn service<M: Payload>(&self) -> Result<PubSub<Ipc, M, ()>, BusError> {
        let sname = self.service_name_of(M::TOPIC)?;
        let (key, value) = self.layout::<M>(&sname, MessagingPattern::PublishSubscribe)?;
        let verifier = AttributeVerifier::new()
            .require(&key, &value)
            .map_err(|e| iox("attribute", e))?;
        self.node
            .service_builder(&sname)
            .publish_subscribe::<M>()
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .history_size(0)
            .subscriber_max_buffer_size(M::QUEUE)
            .subscriber_max_borrowed_samples(2)
            // A full queue is handled by each publisher's [`Delivery`], never by overwriting.
            .enable_safe_overflow(false)
            .open_or_create_with_attributes(&verifier)
            .map_err(|e| iox(format!("service {sname}"), e))
    }

    /// The blackboard of `M`: one entry, [`NEWEST`], that holds the newest sample. Opened, or
    /// created by whichever side comes first, after the same layout check as a topic's.
    fn board<M: Message>(&self) -> Result<Board, BusError> {
        let sname = self.service_name_of(M::TOPIC)?;
        let (key, value) = self.layout::<M>(&sname, MessagingPattern::Blackboard)?;
        let verifier = AttributeVerifier::new()
            .require(&key, &value)
            .map_err(|e| iox("attribute", e))?;
        let spec = AttributeSpecifier::new()
            .define(&key, &value)
            .map_err(|e| iox("attribute", e))?;
        let mut last = String::new();
        // The other side may be creating it, or a last user removing it, at the same moment.
        for _ in 0..BOARD_TRIES {
            match self
                .node
                .service_builder(&sname)
                .blackboard_opener::<u64>()
                .max_readers(MAX_SUBSCRIBERS)
                .max_nodes(MAX_NODES)
                .open_with_attributes(&verifier)
            {
                Ok(board) => return Ok(board),
                Err(
                    BlackboardOpenError::DoesNotExist | BlackboardOpenError::IsMarkedForDestruction,
                ) => {}
                Err(e) => return Err(iox(format!("service {sname}"), e)),
            }
            match self
                .node
                .service_builder(&sname)
                .blackboard_creator::<u64>()
                .max_readers(MAX_SUBSCRIBERS)
                .max_nodes(MAX_NODES)
                .add::<M>(NEWEST, M::default())
                .create_with_attributes(&spec)
            {
                Ok(board) => return Ok(board),
                Err(
                    e @ (BlackboardCreateError::AlreadyExists
                    | BlackboardCreateError::IsBeingCreatedByAnotherInstance),
                ) => last = format!("{e:?}"),
                Err(e) => return Err(iox(format!("service {sname}"), e)),
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        Err(BusError::Iox {
            what: format!("service {sname}"),
            detail: last,
        })
    }

    /// Publishers of `M` connected now, without a port of this process on the topic (a
    /// reader of `command` would sit in the loop's round trip).
    pub fn publishers_of<M: Payload>(&self) -> Result<usize, BusError> {
        Ok(self.service::<M>()?.dynamic_config().number_of_publishers())
    }

    /// The iceoryx2 version that created the service of `topic`, if it exists.
    pub fn iceoryx2_version(&self, topic: &str) -> Option<String> {
        let name = ServiceName::new(&self.service_name(topic)).ok()?;
        let details = <Ipc as iceoryx2::service::Service>::details(
            &name,
            &self.config,
            MessagingPattern::PublishSubscribe,
        )
        .ok()??;
        Some(details.static_details.iceoryx2_version().to_string())
    }

    fn existing_layout(
        &self,
        name: &ServiceName,
        pattern: MessagingPattern,
    ) -> Result<Option<String>, BusError> {
        let details = <Ipc as iceoryx2::service::Service>::details(name, &self.config, pattern)
            .map_err(|e| iox(format!("service details of {name}"), e))?;
        let Some(details) = details else {
            return Ok(None);
        };
        let key: AttributeKey = LAYOUT_KEY.try_into().map_err(|e| iox("attribute key", e))?;
        let value = details
            .static_details
            .attributes()
            .key_value(&key, 0)
            .map(|v| v.to_string())
            .unwrap_or_else(|| format!("an unknown layout (no {LAYOUT_KEY} attribute)"));
        Ok(Some(value))
    }

    fn event(
        &self,
        topic: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, BusError> {
        let name = format!("{}/event", self.service_name(topic));
        let sname = ServiceName::new(&name).map_err(|e| iox(format!("service name {name}"), e))?;
        self.node
            .service_builder(&sname)
            .event()
            .max_notifiers(MAX_PUBLISHERS + 2)
            .max_listeners(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| iox(format!("event service {name}"), e))
    }

    /// With `wake`, the notifier of `topic`'s event, with which a sender wakes blocked readers.
    fn notifier(&self, topic: &str, wake: bool) -> Result<Option<IoxNotifier<Ipc>>, BusError> {
        if !wake {
            return Ok(None);
        }
        let notifier = self.event(topic)?.notifier_builder().create();
        Ok(Some(
            notifier.map_err(|e| iox(format!("notifier on {topic}"), e))?,
        ))
    }

    /// With `wake`, a listener of `topic`'s event, on which a reader can block.
    fn listener(&self, topic: &str, wake: bool) -> Result<Option<IoxListener<Ipc>>, BusError> {
        if !wake {
            return Ok(None);
        }
        let listener = self.event(topic)?.listener_builder().create();
        Ok(Some(
            listener.map_err(|e| iox(format!("listener on {topic}"), e))?,
        ))
    }

    /// A publisher of `M`. With `wake`, every send also notifies the topic's event so that a
    /// blocked reader wakes up.
    pub fn publisher<M: Payload>(
        &self,
        wake: bool,
        delivery: &Delivery,
    ) -> Result<Publisher<M>, BusError> {
        let service = Arc::new(self.service::<M>()?);
        let builder = service.publisher_builder();
        let builder = match delivery {
            Delivery::Lossy => builder.backpressure_strategy(BackpressureStrategy::DiscardData),
            Delivery::Lossless(shutdown) => {
                let shutdown = shutdown.clone();
                let readers = Readers::new(service.clone());
                builder.set_backpressure_handler(move |info: &BackpressureInfo| {
                    // One patience for all the process's ports: a hung reader must not hold
                    // each of a station's five publishers for a second in turn.
                    let stop_overdue = shutdown.since_stop().is_some_and(|t| t > STOP_PATIENCE);
                    if shutdown.failure().is_some()
                        || stop_overdue
                        || readers.best_effort(info.receiver_port_id)
                    {
                        BackpressureAction::DiscardData
                    } else if shutdown.requested() {
                        std::thread::yield_now();
                        BackpressureAction::Retry
                    } else if info.elapsed_time > LOSSLESS_PATIENCE {
                        let reader = readers
                            .node_of(info.receiver_port_id)
                            .map_or("a reader".into(), |n| format!("node {n}"));
                        shutdown.fail(format!(
                            "{reader} made no room in its queue on `{}` for {LOSSLESS_PATIENCE:?} (stopped or hung?): lockstep loses no row, so the run stops",
                            M::TOPIC
                        ));
                        BackpressureAction::DiscardData
                    } else {
                        std::thread::yield_now();
                        BackpressureAction::Retry
                    }
                })
            }
        };
        let port = builder
            .create()
            .map_err(|e| iox(format!("publisher on {}", M::TOPIC), e))?;
        let notifier = self.notifier(M::TOPIC, wake)?;
        Ok(Publisher {
            ready: Default::default(),
            port,
            notifier,
            service,
        })
    }

    /// A subscriber of `M` with a queue of `buffer` samples (at most [`Payload::QUEUE`]). With
    /// `wake`, it can block until the publisher notifies.
    pub fn subscriber<M: Payload>(
        &self,
        buffer: usize,
        wake: bool,
        reader: Reader,
    ) -> Result<Subscriber<M>, BusError> {
        let service = self.service::<M>()?;
        let name: PortName = reader
            .port_name()
            .try_into()
            .map_err(|e| iox("port name", e))?;
        let port = service
            .subscriber_builder()
            .buffer_size(buffer.clamp(1, M::QUEUE))
            .name(&name)
            .create()
            .map_err(|e| iox(format!("subscriber on {}", M::TOPIC), e))?;
        let listener = self.listener(M::TOPIC, wake)?;
        Ok(Subscriber {
            port,
            listener,
            service,
        })
    }
}

impl Bus {
    /// The writer of a topic on which readers see only the newest sample (the station's
    /// `sensor`: a controller answers the newest tick, and every sample reaches the log in
    /// blocks). Half the cost of a publisher's send and a subscriber's receive: no queue, no
    /// loan to take back. With `wake`, every send notifies the topic's event.
    pub fn newest_writer<M: Message>(&self, wake: bool) -> Result<NewestWriter<M>, BusError> {
        let board = self.board::<M>()?;
        let writer = board
            .writer_builder()
            .create()
            .map_err(|e| iox(format!("writer on {}", M::TOPIC), e))?;
        let entry = writer
            .entry::<M>(&NEWEST)
            .map_err(|e| iox(format!("entry of {}", M::TOPIC), e))?;
        Ok(NewestWriter {
            entry,
            notifier: self.notifier(M::TOPIC, wake)?,
            _writer: writer,
            _board: board,
        })
    }

    /// A reader of a topic's newest sample. With `wake`, it can block until the writer notifies.
    pub fn newest_reader<M: Message>(&self, wake: bool) -> Result<NewestReader<M>, BusError> {
        let board = self.board::<M>()?;
        let reader = board
            .reader_builder()
            .create()
            .map_err(|e| iox(format!("reader on {}", M::TOPIC), e))?;
        let entry = reader
            .entry::<M>(&NEWEST)
            .map_err(|e| iox(format!("entry of {}", M::TOPIC), e))?;
        Ok(NewestReader {
            seen: entry.get(),
            entry,
            taken: None,
            listener: self.listener(M::TOPIC, wake)?,
            _reader: reader,
            _board: board,
        })
    }

    /// A reader of the log's blocks of `M` (the recorder's, the viewer's), with the longest
    /// queue the topic has.
    pub fn block_reader<M: Message>(
        &self,
        reader: Reader,
    ) -> Result<Subscriber<Block<M>>, BusError> {
        self.subscriber(Block::<M>::QUEUE, false, reader)
    }

    /// A writer of `M`'s blocks for the log's readers.
    pub fn block_writer<M: Message>(
        &self,
        delivery: &Delivery,
    ) -> Result<BlockWriter<M>, BusError> {
        Ok(BlockWriter {
            block: Box::default(),
            publisher: self.publisher(false, delivery)?,
        })
    }
}

/// Collects the samples of one topic and publishes them [`crate::msg::BLOCK`] at a time
/// ([`Block`]) for the log's readers. What it holds when it is dropped is sent then, so a
/// stage that ends, by a stop or by an error, leaves its last rows in the log.
pub struct BlockWriter<M: Message> {
    block: Box<Block<M>>,
    publisher: Publisher<Block<M>>,
}

impl<M: Message> BlockWriter<M> {
    /// Adds `row`; a full block goes out before the row that no longer fits, or at
    /// [`BlockWriter::flush`], so that its stage chooses the moment (the station's after the
    /// tick's valve write). Returns whether the block is full now.
    pub fn push(&mut self, row: &M) -> Result<bool, BusError> {
        if self.block.is_full() {
            self.flush()?;
        }
        self.block.push(*row);
        Ok(self.block.is_full())
    }

    /// Rows held.
    pub fn len(&self) -> usize {
        self.block.len as usize
    }

    pub fn is_full(&self) -> bool {
        self.block.is_full()
    }

    pub fn is_empty(&self) -> bool {
        self.block.len == 0
    }

    /// Sends the rows held, if any.
    pub fn flush(&mut self) -> Result<(), BusError> {
        if self.block.len > 0 {
            let sent = self.publisher.send(&self.block);
            self.block.len = 0;
            sent?;
        }
        Ok(())
    }
}

impl<M: Message> Drop for BlockWriter<M> {
    fn drop(&mut self) {
        let rows = self.block.len;
        if let Err(e) = self.flush() {
            tracing::warn!("the last {rows} rows of `{}` were not sent: {e}", M::TOPIC);
        }
    }
}

/// How a layout mismatch names a kind of service.
fn kind_of_service(pattern: MessagingPattern) -> &'static str {
    match pattern {
        MessagingPattern::Blackboard => "a blackboard (the newest sample)",
        _ => "a publish-subscribe queue",
    }
}

/// `eha/<rig-id>/<topic>`.
pub fn service_name(rig_id: &str, topic: &str) -> String {
    format!("eha/{rig_id}/{topic}")
}

fn layout_value<M: Payload>() -> String {
    format!(
        "{} size={} align={} fp={:016x}",
        M::TYPE_NAME,
        std::mem::size_of::<M>(),
        std::mem::align_of::<M>(),
        M::fingerprint()
    )
}

pub struct Publisher<M: Payload> {
    /// A sample loaned ahead by [`Publisher::prepare`] (dropped before the port).
    ready: std::cell::RefCell<Option<Loan<M>>>,
    port: IoxPublisher<Ipc, M, ()>,
    notifier: Option<IoxNotifier<Ipc>>,
    service: Arc<PubSub<Ipc, M, ()>>,
}

type Loan<M> = iceoryx2::sample_mut_uninit::SampleMutUninit<Ipc, std::mem::MaybeUninit<M>, ()>;

/// What a lossless publisher's backpressure handler asks of a topic's readers: which are
/// [`Reader::BestEffort`], and whose node a stalled one is. Looked up when a queue is first
/// found full, not on every send: counting the subscribers was a third of a lockstep
/// station's sensor send.
struct Readers<M: Payload> {
    service: Arc<PubSub<Ipc, M, ()>>,
    /// Receiver port id and whether it is best effort, for every port seen full so far.
    known: Mutex<Vec<(u128, bool)>>,
}

impl<M: Payload> Readers<M> {
    fn new(service: Arc<PubSub<Ipc, M, ()>>) -> Self {
        Self {
            service,
            known: Mutex::default(),
        }
    }

    /// The subscriber that is receiver `id`: whether it is best effort, and its node.
    fn find(&self, id: u128) -> Option<(bool, iceoryx2::identifiers::UniqueNodeId)> {
        let wanted = Reader::BestEffort.port_name();
        let mut found = None;
        self.service.dynamic_config().list_subscribers(|details| {
            if details.subscriber_id.value() == id {
                found = Some((details.subscriber_name.as_str() == wanted, details.node_id));
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        found
    }

    /// Whether the receiver `id` is best effort; a receiver that is no longer listed is
    /// waited for like any other until the patience runs out, and looked up again next time.
    fn best_effort(&self, id: u128) -> bool {
        let Ok(mut known) = self.known.lock() else {
            return true;
        };
        if let Some(&(_, best)) = known.iter().find(|(k, _)| *k == id) {
            return best;
        }
        match self.find(id) {
            Some((best, _)) => {
                known.push((id, best));
                best
            }
            None => false,
        }
    }

    /// The name of the node (`eha-<rig-id>-<stage>`) whose subscriber is receiver `id`.
    fn node_of(&self, id: u128) -> Option<String> {
        use iceoryx2::node::NodeView;
        let (_, node) = self.find(id)?;
        let mut name = None;
        let _ = Node::<Ipc>::list(&iox_config().ok()?, |state| {
            if let NodeState::Alive(view) = &state
                && *view.id() == node
            {
                name = view.details().as_ref().map(|d| d.name().to_string());
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        });
        name
    }
}

impl<M: Payload> Publisher<M> {
    /// Loans the next sample's memory now, for a process that is waiting anyway: a loan first
    /// takes back the samples that readers released, reading queues that another core wrote,
    /// which [`Publisher::send`] would otherwise do on the loop's critical path.
    pub fn prepare(&self) -> Result<(), BusError> {
        if self.ready.borrow().is_none() {
            let loan = self.loan()?;
            self.ready.replace(Some(loan));
        }
        Ok(())
    }

    fn loan(&self) -> Result<Loan<M>, BusError> {
        self.port
            .loan_uninit()
            .map_err(|e| iox(format!("loan on {}", M::TOPIC), e))
    }

    /// Copies `sample` into shared memory and delivers it to every subscriber.
    pub fn send(&self, sample: &M) -> Result<(), BusError> {
        let loan = match self.ready.take() {
            Some(loan) => loan,
            None => self.loan()?,
        };
        loan.write_payload(*sample)
            .send()
            .map_err(|e| iox(format!("send on {}", M::TOPIC), e))?;
        notify(&self.notifier, M::TOPIC)
    }
}

pub struct Subscriber<M: Payload> {
    port: IoxSubscriber<Ipc, M, ()>,
    listener: Option<IoxListener<Ipc>>,
    service: PubSub<Ipc, M, ()>,
}

impl<M: Payload> Subscriber<M> {
    /// The oldest queued sample, if any.
    pub fn try_recv(&self) -> Result<Option<M>, BusError> {
        self.recv_with(|m| *m)
    }

    /// `f` of the oldest queued sample, read where it lies in shared memory (a block is
    /// kilobytes, which [`Subscriber::try_recv`] would copy first).
    fn recv_with<R>(&self, f: impl FnOnce(&M) -> R) -> Result<Option<R>, BusError> {
        match self.port.receive() {
            Ok(Some(sample)) => Ok(Some(f(&sample))),
            Ok(None) => Ok(None),
            Err(e) => Err(iox(format!("receive on {}", M::TOPIC), e)),
        }
    }

    /// Blocks until the publisher notifies or `timeout` passes (sleeps `timeout` without a
    /// listener). Pending notifications are consumed.
    pub fn wait(&self, timeout: Duration) -> Result<(), BusError> {
        wait(&self.listener, M::TOPIC, timeout)
    }

    /// Number of publishers connected to the topic (0 when the peer is gone).
    pub fn publishers(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }
}

fn notify(notifier: &Option<IoxNotifier<Ipc>>, topic: &str) -> Result<(), BusError> {
    match notifier {
        Some(n) => n
            .notify()
            .map(|_| ())
            .map_err(|e| iox(format!("notify on {topic}"), e)),
        None => Ok(()),
    }
}

fn wait(
    listener: &Option<IoxListener<Ipc>>,
    topic: &str,
    timeout: Duration,
) -> Result<(), BusError> {
    match listener {
        Some(l) => match l.timed_wait(|_| {}, timeout) {
            // A signal ends the wait; the caller polls its shutdown flag next.
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
            Err(e) => Err(iox(format!("wait on {topic}"), e)),
        },
        None => {
            std::thread::sleep(timeout);
            Ok(())
        }
    }
}

/// The writer of a topic that carries only its newest sample ([`Bus::newest_writer`]).
pub struct NewestWriter<M: Message> {
    entry: EntryHandleMut<Ipc, u64, M>,
    notifier: Option<IoxNotifier<Ipc>>,
    _writer: IoxWriter<Ipc, u64>,
    _board: Board,
}

impl<M: Message> NewestWriter<M> {
    /// Makes `sample` the topic's newest; a reader that has not looked since the last one will
    /// not see that one.
    pub fn send(&self, sample: &M) -> Result<(), BusError> {
        self.entry.update_with_copy(*sample);
        notify(&self.notifier, M::TOPIC)
    }
}

/// A reader of a topic's newest sample ([`Bus::newest_reader`]).
pub struct NewestReader<M: Message> {
    entry: EntryHandle<Ipc, u64, M>,
    /// The last value looked at: the one there at connect counts, so that, as with a
    /// subscriber, a reader gets what is sent after it connected.
    seen: BlackboardValue<M>,
    /// The tick of the last sample handed out.
    taken: Option<u64>,
    listener: Option<IoxListener<Ipc>>,
    _reader: IoxReader<Ipc, u64>,
    _board: Board,
}

impl<M: Message> NewestReader<M> {
    /// The newest sample, if it came since the last call.
    pub fn try_recv(&mut self) -> Option<M> {
        if self.entry.is_up_to_date(&self.seen) {
            return None;
        }
        self.seen = self.entry.get();
        // A sample written between the read of its generation and its copy looks new once more.
        let seq = self.seen.seq();
        let fresh = self.taken != Some(seq);
        self.taken = Some(seq);
        fresh.then_some(*self.seen)
    }

    /// Blocks until the writer notifies or `timeout` passes, as [`Subscriber::wait`].
    pub fn wait(&self, timeout: Duration) -> Result<(), BusError> {
        wait(&self.listener, M::TOPIC, timeout)
    }
}

impl<M: Message> Subscriber<Block<M>> {
    /// Calls `f` on every row of every queued block, oldest first, where the rows lie in
    /// shared memory; returns how many rows there were. (A reader that gathered them first
    /// allocated a fresh buffer of up to megabytes per poll, and paid for its pages.)
    pub fn drain_rows(&self, mut f: impl FnMut(&M)) -> Result<usize, BusError> {
        let mut n = 0;
        while let Some(rows) = self.recv_with(|block| {
            block.rows().iter().for_each(&mut f);
            block.rows().len()
        })? {
            n += rows;
        }
        Ok(n)
    }
}

impl<M: Payload> Publisher<M> {
    /// Number of subscribers connected to the topic.
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }
}

/// Removes the resources of dead nodes (all rigs of this prefix). Returns how many were
/// cleaned and how many could not be.
pub fn clean_dead_nodes() -> Result<(usize, usize), BusError> {
    let config = iox_config()?;
    let mut cleaned = 0;
    let mut failed = 0;
    Node::<Ipc>::list(&config, |state| {
        if let NodeState::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(_) => cleaned += 1,
                Err(_) => failed += 1,
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| iox("node list", e))?;
    Ok((cleaned, failed))
}

/// A part of a rig that one process at a time may play for a rig id: two launchers, two
/// stations (two clock masters, each driving the actuator) or two controllers of one id would
/// publish into each other's topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Launcher,
    Station,
    Controller,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Launcher => "launcher",
            Role::Station => "station",
            Role::Controller => "controller",
        }
    }
}

/// A role of a rig id held for as long as this process lives: an exclusive `flock` on
/// `<iceoryx2 root>/<prefix>eha-<rig-id>.<role>.lock`. The kernel drops it when the process
/// ends, however it ends, so a killed stage leaves nothing held; the file keeps the holder's
/// pid for the one refused. `eha clean` removes the files nobody holds
/// ([`remove_free_locks`]); a claim counts only once its lock is on the file the path names.
pub struct RoleLock {
    _file: std::fs::File,
}

/// Who holds a role.
pub enum Claim {
    Ours(RoleLock),
    /// Another process; its pid, once it has written it.
    Theirs(Option<i32>),
}

pub(crate) fn lock_path(rig_id: &str, role: Role) -> Result<std::path::PathBuf, BusError> {
    let config = iox_config()?;
    let dir = std::path::PathBuf::from(config.global.root_path().to_string());
    // A rig id has no '.', so no id's lock can be another id's.
    Ok(dir.join(format!(
        "{}eha-{rig_id}.{}.lock",
        config.global.prefix,
        role.name()
    )))
}

/// Brief holds by others (a cleaner, a launcher's probe) are waited out this many times, 1 ms
/// apart, before a held role is reported as taken.
const CLAIM_TRIES: u32 = 5;

pub fn claim(rig_id: &str, role: Role) -> Result<Claim, BusError> {
    use std::io::{Read, Seek, Write};
    use std::os::unix::fs::DirBuilderExt;
    let path = lock_path(rig_id, role)?;
    let io = |cause| BusError::Lock {
        path: path.display().to_string(),
        cause,
    };
    if let Some(dir) = path.parent() {
        // The mode iceoryx2 gives the folders it makes there.
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o750)
            .create(dir)
            .map_err(io)?;
    }
    let mut tries = 0;
    loop {
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        let locked = try_lock(&file).map_err(io)?;
        // A cleaner may have removed the file between our open and our lock: then what we
        // hold (or were refused) is an orphan inode, and the path names another file or none.
        if !names(&path, &file) {
            continue;
        }
        if locked {
            file.set_len(0).map_err(io)?;
            file.rewind().map_err(io)?;
            write!(file, "{}", std::process::id()).map_err(io)?;
            return Ok(Claim::Ours(RoleLock { _file: file }));
        }
        tries += 1;
        if tries == CLAIM_TRIES {
            let mut text = String::new();
            let _ = file.read_to_string(&mut text);
            return Ok(Claim::Theirs(text.trim().parse().ok()));
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
}

/// An exclusive `flock` without waiting: `Ok(false)` if another holds it.
fn try_lock(file: &std::fs::File) -> std::io::Result<bool> {
    use std::os::fd::AsRawFd;
    // SAFETY: flock on a descriptor the caller owns.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
        return Ok(true);
    }
    let e = std::io::Error::last_os_error();
    if e.kind() == std::io::ErrorKind::WouldBlock {
        Ok(false)
    } else {
        Err(e)
    }
}

/// Whether `path` still names the open `file`.
fn names(path: &std::path::Path, file: &std::fs::File) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(path), file.metadata()) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// Removes the lock files of this prefix that no process holds (each under its own lock, so
/// that a holder is never unseated). Returns how many were removed.
pub fn remove_free_locks() -> Result<usize, BusError> {
    let config = iox_config()?;
    let dir = std::path::PathBuf::from(config.global.root_path().to_string());
    remove_free_locks_in(&dir, &format!("{}eha-", config.global.prefix))
}

/// [`remove_free_locks`] for the files in `dir` whose names start with `start`.
fn remove_free_locks_in(dir: &std::path::Path, start: &str) -> Result<usize, BusError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(cause) => {
            return Err(BusError::Lock {
                path: dir.display().to_string(),
                cause,
            });
        }
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with(start) && name.ends_with(".lock")) {
            continue;
        }
        let path = entry.path();
        let Ok(file) = std::fs::File::open(&path) else {
            continue;
        };
        if try_lock(&file).unwrap_or(false)
            && names(&path, &file)
            && std::fs::remove_file(&path).is_ok()
        {
            removed += 1;
        }
    }
    Ok(removed)
}

/// [`claim`] for a stage: another holder is an error that names it.
pub fn hold(rig_id: &str, role: Role) -> Result<RoleLock, BusError> {
    match claim(rig_id, role)? {
        Claim::Ours(lock) => Ok(lock),
        Claim::Theirs(pid) => Err(BusError::Taken {
            rig_id: rig_id.into(),
            role: role.name(),
            holder: pid.map_or("it is starting".into(), |p| format!("pid {p}")),
        }),
    }
}

/// The controller's side of `tune` (iceoryx2 request-response): `eha set` and `eha get`.
pub type TuneServer = iceoryx2::port::server::Server<Ipc, TuneRequest, (), TuneReply, ()>;
pub type TuneClient = iceoryx2::port::client::Client<Ipc, TuneRequest, (), TuneReply, ()>;

impl Bus {
    fn tune_service(
        &self,
        create: bool,
    ) -> Result<
        iceoryx2::service::port_factory::request_response::PortFactory<
            Ipc,
            TuneRequest,
            (),
            TuneReply,
            (),
        >,
        BusError,
    > {
        let name = self.service_name("tune");
        let sname = ServiceName::new(&name).map_err(|e| iox(format!("service name {name}"), e))?;
        // iceoryx2 checks the payload types by name ("eha::TuneRequest/1") and size.
        let builder = self
            .node
            .service_builder(&sname)
            .request_response::<TuneRequest, TuneReply>()
            .max_servers(1)
            .max_clients(4)
            .max_nodes(MAX_NODES)
            .max_active_requests_per_client(1)
            .max_response_buffer_size(1);
        if create {
            builder
                .open_or_create()
                .map_err(|e| iox(format!("service {name}"), e))
        } else {
            builder.open().map_err(|e| {
                iox(
                    format!("service {name}"),
                    format!("{e:?}: is a controller running on rig {}?", self.rig_id),
                )
            })
        }
    }

    /// The controller's tuning server.
    pub fn tune_server(&self) -> Result<TuneServer, BusError> {
        self.tune_service(true)?
            .server_builder()
            .create()
            .map_err(|e| iox("tune server", e))
    }

    /// A client of a running controller's tuning server; fails if no controller runs.
    pub fn tune_client(&self) -> Result<TuneClient, BusError> {
        self.tune_service(false)?
            .client_builder()
            .create()
            .map_err(|e| iox("tune client", e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::StatusSample;
    use crate::shutdown::Shutdown;

    fn status(seq: u64) -> StatusSample {
        StatusSample {
            seq,
            ..Default::default()
        }
    }

    /// A bus of its own for one test.
    fn test_bus(name: &str) -> Bus {
        Bus::open(&format!("{name}-{}", std::process::id()), "test").unwrap()
    }

    /// The seqs of every queued sample, oldest first.
    fn seqs(reader: &Subscriber<StatusSample>) -> Vec<u64> {
        std::iter::from_fn(|| reader.try_recv().unwrap().map(|m| m.seq)).collect()
    }

    /// A role of a rig id has one holder at a time, who is named to the others, and it is
    /// free again when the holder lets go; the roles of one id are held apart.
    #[test]
    fn a_role_is_claimed_once_until_its_holder_lets_go() {
        let id = format!("claim-{}", std::process::id());
        let Claim::Ours(first) = claim(&id, Role::Station).unwrap() else {
            panic!("a fresh role is free");
        };
        let Claim::Theirs(holder) = claim(&id, Role::Station).unwrap() else {
            panic!("a held role is refused");
        };
        assert_eq!(holder, Some(std::process::id() as i32));
        let taken = hold(&id, Role::Station).err().unwrap().to_string();
        assert!(
            taken.starts_with(&format!(
                "rig `{id}` already has a station (pid {})",
                std::process::id()
            )),
            "{taken}"
        );
        let launcher = hold(&id, Role::Launcher).unwrap();
        drop(first);
        assert!(matches!(claim(&id, Role::Station).unwrap(), Claim::Ours(_)));
        drop(launcher);
        for role in [Role::Station, Role::Launcher] {
            let _ = std::fs::remove_file(lock_path(&id, role).unwrap());
        }
    }

    /// The cleaner removes the lock files nobody holds and leaves a holder's; a role whose
    /// file was removed under a claimant's open descriptor is claimed on a new file, so that
    /// two holders never hold two inodes of one path.
    #[test]
    fn free_locks_are_removed_and_held_ones_kept() {
        let id = format!("clean-{}", std::process::id());
        let held = hold(&id, Role::Station).unwrap();
        let free = hold(&id, Role::Controller).unwrap();
        drop(free);
        let (station, controller) = (
            lock_path(&id, Role::Station).unwrap(),
            lock_path(&id, Role::Controller).unwrap(),
        );
        // A claimant that opened the free file before the cleaner removed it.
        let stale = std::fs::File::open(&controller).unwrap();
        let dir = station.parent().unwrap();
        let this_id = format!("{}eha-{id}.", iox_config().unwrap().global.prefix);
        assert_eq!(remove_free_locks_in(dir, &this_id).unwrap(), 1);
        assert!(station.exists(), "a held lock's file stays");
        assert!(!controller.exists(), "a free lock's file goes");
        assert!(matches!(
            claim(&id, Role::Station).unwrap(),
            Claim::Theirs(_)
        ));
        // The stale descriptor can lock its orphan inode, but that is not the role.
        assert!(try_lock(&stale).unwrap());
        assert!(!names(&controller, &stale));
        let now = hold(&id, Role::Controller).unwrap();
        assert!(matches!(
            claim(&id, Role::Controller).unwrap(),
            Claim::Theirs(Some(_))
        ));
        drop((held, now, stale));
        for role in [Role::Station, Role::Controller] {
            let _ = std::fs::remove_file(lock_path(&id, role).unwrap());
        }
    }

    /// A lossless publisher's backpressure handler tells the viewer's queue (dropped when full)
    /// from the recorder's (waited for), by the port name each reader subscribed with, and
    /// names a reader by its node.
    #[test]
    fn lossless_readers_are_told_apart_by_their_port_name() {
        let bus = test_bus("readers");
        let viewer = bus
            .subscriber::<StatusSample>(1, false, Reader::BestEffort)
            .unwrap();
        let recorder = bus
            .subscriber::<StatusSample>(1, false, Reader::Every)
            .unwrap();
        let readers = Readers::new(Arc::new(bus.service::<StatusSample>().unwrap()));
        let (v, r) = (viewer.port.id().value(), recorder.port.id().value());
        assert!(readers.best_effort(v));
        assert!(!readers.best_effort(r));
        // Asked again, from what it learned.
        assert!(readers.best_effort(v));
        assert!(!readers.best_effort(r));
        // A reader that is gone (or never was) is not dropped for.
        assert!(!readers.best_effort(v ^ r ^ 1));
        // A stalled reader is named by its node.
        let node = format!("eha-{}-test", bus.rig_id());
        assert_eq!(readers.node_of(r), Some(node));
        assert_eq!(readers.node_of(v ^ r ^ 1), None);
    }

    /// A sample loaned ahead is the one the next send fills and delivers; preparing twice
    /// holds one loan; a publisher that goes away with a loan held leaves what it sent
    /// readable (a station's last ticks, for the recorder).
    #[test]
    fn a_prepared_sample_is_sent_by_the_next_send() {
        let bus = test_bus("prepare");
        let reader = bus
            .subscriber::<StatusSample>(8, false, Reader::Every)
            .unwrap();
        let publisher = bus
            .publisher::<StatusSample>(false, &Delivery::Lossy)
            .unwrap();
        publisher.prepare().unwrap();
        publisher.send(&status(1)).unwrap();
        assert_eq!(seqs(&reader), [1]);
        publisher.prepare().unwrap();
        publisher.prepare().unwrap();
        publisher.send(&status(2)).unwrap();
        publisher.send(&status(3)).unwrap();
        publisher.prepare().unwrap();
        drop(publisher);
        assert_eq!(seqs(&reader), [2, 3]);
    }

    /// A newest-sample reader gets each sample written after it connected once, and of two
    /// written before it looked only the second; a sample of tick 0 counts like any other. A
    /// writer that comes back (a restarted station) reaches the readers that stayed.
    #[test]
    fn a_newest_reader_gets_the_newest_sample_once() {
        use crate::msg::SensorSample;
        let sample = |seq| SensorSample {
            seq,
            ..Default::default()
        };
        let bus = test_bus("newest");
        let mut early = bus.newest_reader::<SensorSample>(false).unwrap();
        assert_eq!(early.try_recv().map(|s| s.seq), None);
        let writer = bus.newest_writer::<SensorSample>(false).unwrap();
        writer.send(&sample(0)).unwrap();
        assert_eq!(early.try_recv().map(|s| s.seq), Some(0));
        assert_eq!(early.try_recv().map(|s| s.seq), None);
        writer.send(&sample(1)).unwrap();
        writer.send(&sample(2)).unwrap();
        let mut late = bus.newest_reader::<SensorSample>(false).unwrap();
        assert_eq!(early.try_recv().map(|s| s.seq), Some(2));
        assert_eq!(early.try_recv().map(|s| s.seq), None);
        assert_eq!(late.try_recv().map(|s| s.seq), None);
        drop(writer);
        let writer = bus.newest_writer::<SensorSample>(false).unwrap();
        writer.send(&sample(3)).unwrap();
        assert_eq!(early.try_recv().map(|s| s.seq), Some(3));
        assert_eq!(late.try_recv().map(|s| s.seq), Some(3));
    }

    /// A block writer sends a full block with the next row or when flushed, and what it still
    /// holds when it goes away; a reader gets every row once, in order.
    #[test]
    fn a_block_writer_sends_full_blocks_and_what_is_left() {
        use crate::msg::BLOCK;
        let bus = test_bus("blocks");
        let reader = bus.block_reader::<StatusSample>(Reader::Every).unwrap();
        let mut writer = bus.block_writer::<StatusSample>(&Delivery::Lossy).unwrap();
        let rows = |reader: &Subscriber<Block<StatusSample>>| {
            let mut blocks = Vec::new();
            while let Some(b) = reader.try_recv().unwrap() {
                blocks.push(b.rows().iter().map(|r| r.seq).collect::<Vec<_>>());
            }
            blocks
        };
        let drained = |reader: &Subscriber<Block<StatusSample>>| {
            let mut seqs = Vec::new();
            let n = reader.drain_rows(|r| seqs.push(r.seq)).unwrap();
            assert_eq!(n, seqs.len());
            seqs
        };
        let full: Vec<bool> = (0..BLOCK as u64)
            .map(|seq| writer.push(&status(seq)).unwrap())
            .collect();
        assert_eq!(full.iter().filter(|s| **s).count(), 1);
        assert!(full[BLOCK - 1] && writer.is_full());
        // A full block waits for its writer's flush or for the row that does not fit.
        assert_eq!(rows(&reader), Vec::<Vec<u64>>::new());
        for seq in BLOCK as u64..BLOCK as u64 + 3 {
            assert!(!writer.push(&status(seq)).unwrap());
        }
        assert_eq!(rows(&reader), [(0..BLOCK as u64).collect::<Vec<_>>()]);
        assert_eq!(writer.len(), 3);
        writer.flush().unwrap();
        writer.flush().unwrap();
        let end = BLOCK as u64;
        assert_eq!(rows(&reader), [vec![end, end + 1, end + 2]]);
        writer.push(&status(end + 3)).unwrap();
        drop(writer);
        assert_eq!(rows(&reader), [vec![end + 3]]);
        // Two blocks drained at once, in order, as rows.
        let mut writer = bus.block_writer::<StatusSample>(&Delivery::Lossy).unwrap();
        let next = end + 4;
        for seq in next..next + BLOCK as u64 + 2 {
            writer.push(&status(seq)).unwrap();
        }
        writer.flush().unwrap();
        assert_eq!(
            drained(&reader),
            (next..next + BLOCK as u64 + 2).collect::<Vec<_>>()
        );
        assert_eq!(drained(&reader), Vec::<u64>::new());
    }

    /// The viewer's full queue does not hold up a lossless send; the recorder still gets every
    /// sample and the viewer keeps what it had.
    #[test]
    fn a_full_best_effort_queue_drops_only_for_that_reader() {
        let bus = test_bus("best-effort");
        let publisher = bus
            .publisher::<StatusSample>(false, &Delivery::Lossless(Shutdown::never()))
            .unwrap();
        let viewer = bus
            .subscriber::<StatusSample>(1, false, Reader::BestEffort)
            .unwrap();
        let recorder = bus
            .subscriber::<StatusSample>(8, false, Reader::Every)
            .unwrap();
        for seq in 0..4 {
            publisher.send(&status(seq)).unwrap();
        }
        assert_eq!(seqs(&recorder), [0, 1, 2, 3]);
        assert_eq!(seqs(&viewer), [0]);
    }
}
