//! One builder chain per port kind, with named options:
//!
//! ```ignore
//! let sensor = bus.newest_writer::<SensorSample>().wake().create()?;
//! let command = bus.subscriber::<CommandSample>().buffer(64).create()?;
//! let status = bus.publisher::<StatusSample>().delivery(&delivery).create()?;
//! let log = bus.block_reader::<SensorSample>().reader(Reader::BestEffort).create()?;
//! ```
//!
//! Unset options are the quiet ones: no wake-up event, [`Delivery::Lossy`], [`Reader::Every`],
//! the longest queue the topic has.

use std::marker::PhantomData;

use super::*;

/// [`Bus::publisher`]: a queue's sending end.
#[must_use = "a builder opens nothing until `create`"]
pub struct PublisherBuilder<'b, M: Payload> {
    bus: &'b Bus,
    wake: bool,
    delivery: Delivery,
    _m: PhantomData<M>,
}

/// [`Bus::subscriber`] and [`Bus::block_reader`]: a queue's receiving end.
#[must_use = "a builder opens nothing until `create`"]
pub struct SubscriberBuilder<'b, M: Payload> {
    bus: &'b Bus,
    buffer: usize,
    wake: bool,
    reader: Reader,
    _m: PhantomData<M>,
}

/// [`Bus::newest_writer`] and [`Bus::newest_reader`]: the two ends of a topic that holds only
/// its newest sample.
#[must_use = "a builder opens nothing until `create`"]
pub struct NewestBuilder<'b, M: Newest, Port> {
    bus: &'b Bus,
    wake: bool,
    _m: PhantomData<(M, Port)>,
}

/// [`Bus::block_writer`]: the log's blocks of a topic.
#[must_use = "a builder opens nothing until `create`"]
pub struct BlockWriterBuilder<'b, M: Message> {
    bus: &'b Bus,
    delivery: Delivery,
    _m: PhantomData<M>,
}

impl Bus {
    /// A publisher of `M`.
    pub fn publisher<M: Payload>(&self) -> PublisherBuilder<'_, M> {
        PublisherBuilder {
            bus: self,
            wake: false,
            delivery: Delivery::Lossy,
            _m: PhantomData,
        }
    }

    /// A subscriber of `M`.
    pub fn subscriber<M: Payload>(&self) -> SubscriberBuilder<'_, M> {
        SubscriberBuilder {
            bus: self,
            buffer: M::QUEUE,
            wake: false,
            reader: Reader::Every,
            _m: PhantomData,
        }
    }

    /// A reader of the log's blocks of `M` (the recorder's, the viewer's).
    pub fn block_reader<M: Message>(&self) -> SubscriberBuilder<'_, Block<M>> {
        self.subscriber()
    }

    /// A writer of `M`'s blocks for the log's readers.
    pub fn block_writer<M: Message>(&self) -> BlockWriterBuilder<'_, M> {
        BlockWriterBuilder {
            bus: self,
            delivery: Delivery::Lossy,
            _m: PhantomData,
        }
    }

    /// The writer of a topic on which readers see only the newest sample.
    pub fn newest_writer<M: Newest>(&self) -> NewestBuilder<'_, M, NewestWriter<M>> {
        NewestBuilder {
            bus: self,
            wake: false,
            _m: PhantomData,
        }
    }

    /// A reader of a topic's newest sample.
    pub fn newest_reader<M: Newest>(&self) -> NewestBuilder<'_, M, NewestReader<M>> {
        NewestBuilder {
            bus: self,
            wake: false,
            _m: PhantomData,
        }
    }
}

impl<M: Payload> PublisherBuilder<'_, M> {
    /// Every send also notifies the topic's event, so that a blocked reader wakes up.
    pub fn wake(mut self) -> Self {
        self.wake = true;
        self
    }

    /// What a send does when a reader's queue is full.
    pub fn delivery(mut self, delivery: &Delivery) -> Self {
        self.delivery = delivery.clone();
        self
    }

    pub fn create(self) -> Result<Publisher<M>, BusError> {
        self.bus.open_publisher(self.wake, &self.delivery)
    }
}

impl<M: Payload> SubscriberBuilder<'_, M> {
    /// Room for `samples` in the queue (at most [`Payload::QUEUE`]).
    pub fn buffer(mut self, samples: usize) -> Self {
        self.buffer = samples;
        self
    }

    /// The reader can block until a publisher notifies.
    pub fn wake(mut self) -> Self {
        self.wake = true;
        self
    }

    /// What this reader asks of the publishers when its queue is full.
    pub fn reader(mut self, reader: Reader) -> Self {
        self.reader = reader;
        self
    }

    pub fn create(self) -> Result<Subscriber<M>, BusError> {
        self.bus
            .open_subscriber(self.buffer, self.wake, self.reader)
    }
}

impl<M: Newest, Port> NewestBuilder<'_, M, Port> {
    /// Every send notifies the topic's event (writer), or the reader can block on it (reader).
    pub fn wake(mut self) -> Self {
        self.wake = true;
        self
    }
}

impl<M: Newest> NewestBuilder<'_, M, NewestWriter<M>> {
    pub fn create(self) -> Result<NewestWriter<M>, BusError> {
        self.bus.open_newest_writer(self.wake)
    }
}

impl<M: Newest> NewestBuilder<'_, M, NewestReader<M>> {
    pub fn create(self) -> Result<NewestReader<M>, BusError> {
        self.bus.open_newest_reader(self.wake)
    }
}

impl<M: Message> BlockWriterBuilder<'_, M> {
    /// What a send does when a reader's queue is full.
    pub fn delivery(mut self, delivery: &Delivery) -> Self {
        self.delivery = delivery.clone();
        self
    }

    pub fn create(self) -> Result<BlockWriter<M>, BusError> {
        Ok(BlockWriter {
            block: Box::default(),
            publisher: self.bus.open_publisher(false, &self.delivery)?,
        })
    }
}
