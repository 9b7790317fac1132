//! `eha-bus`: the shared-memory bus, one iceoryx2 node per process, one builder chain per port
//! kind ([`Bus::publisher`], [`Bus::subscriber`], [`Bus::newest_writer`],
//! [`Bus::newest_reader`], [`Bus::block_writer`], [`Bus::block_reader`]), which build each
//! service with the same settings in every process (iceoryx2 treats them as minimums and
//! refuses mismatches) and check the layout fingerprint of the message type before connecting.
//! Service names are `eha/<rig-id>/<topic>`; the event service that wakes blocked readers is
//! `eha/<rig-id>/<topic>/event`. It knows nothing of hydraulics.
//!
//! How the rig's topics use the ports:
//! - `sensor` is a blackboard of one entry that holds the newest sample ([`NewestWriter`],
//!   [`NewestReader`]): a controller answers the newest tick and skips older ones it was too
//!   late for. It costs about half of a queue's send and receive (no loan to take back), and
//!   lockstep loses nothing by it, since the station sends sample n + 1 only after command n.
//! - `command` is a queue, so that a late answer still reaches the log.
//! - The log's readers take blocks of 64 rows (`<topic>/block`, [`BlockWriter`]): a receive
//!   costs a reader the same for a block as for a sample, and on two cores whatever a reader
//!   spends is taken from the loop. A block leaves when it is full and when its stage stops, so
//!   a killed stage's log lacks at most its last 64 rows. Readers take a block's rows where
//!   they lie in shared memory ([`Subscriber::drain_rows`]).
//! - In lockstep a publisher waits for room in a [`Reader::Every`] subscriber's queue
//!   ([`Delivery::Lossless`]); a [`Reader::BestEffort`] one (the viewer) is never waited for.
//!
//! [`hold`] keeps a part of a rig id for the life of a process; [`shutdown`] takes the
//! stop signals on a thread of its own, never in a loop's wait.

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

use eha_msg::{Block, Message, Newest, Payload, TuneReply, TuneRequest};

mod builders;
mod lock;
mod ports;
pub mod python;
pub mod reference;
pub mod shutdown;
#[cfg(test)]
mod tests;
mod tune;

pub use builders::*;
pub use lock::*;
pub use ports::*;
pub use tune::*;

pub type Ipc = ipc::Service;

/// Environment variable that sets the iceoryx2 prefix of this process's shared-memory files,
/// so that test runs (or rigs) cannot meet at the iceoryx2 level either.
pub const PREFIX_ENV: &str = "EHA_IOX2_PREFIX";

/// Readers a topic may have. Every reader's queue holds at most [`Payload::QUEUE`] payloads
/// (3.3 s at 5 kHz), which publishers preallocate for each: the memory price of never
/// blocking a publisher.
pub const MAX_SUBSCRIBERS: usize = 6;
pub const MAX_PUBLISHERS: usize = 2;
pub const MAX_NODES: usize = 16;
/// Publishers gone with samples still queued that a subscriber keeps reading from.
const EXPIRED_PUBLISHERS: usize = 2 * MAX_PUBLISHERS;
pub const LAYOUT_KEY: &str = "eha.layout";
/// The key of the one entry of a topic's blackboard ([`Bus::newest_writer`]).
pub const NEWEST: u64 = 0;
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
    fn board<M: Newest>(&self) -> Result<Board, BusError> {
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

/// The value of a service's `eha.layout` attribute for payload `M`.
pub fn layout_value<M: Payload>() -> String {
    format!(
        "{} size={} align={} fp={:016x}",
        M::TYPE_NAME,
        std::mem::size_of::<M>(),
        std::mem::align_of::<M>(),
        M::fingerprint()
    )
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
