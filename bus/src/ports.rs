//! The ports: queues (publisher, subscriber), newest-sample boards, and the log's blocks.

use super::*;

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

impl Bus {
    /// A publisher of `M`. With `wake`, every send also notifies the topic's event so that a
    /// blocked reader wakes up.
    pub(crate) fn open_publisher<M: Payload>(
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
    pub(crate) fn open_subscriber<M: Payload>(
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
    pub(crate) fn open_newest_writer<M: Newest>(
        &self,
        wake: bool,
    ) -> Result<NewestWriter<M>, BusError> {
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
    pub(crate) fn open_newest_reader<M: Newest>(
        &self,
        wake: bool,
    ) -> Result<NewestReader<M>, BusError> {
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
}

/// Collects the samples of one topic and publishes them [`eha_msg::BLOCK`] at a time
/// ([`Block`]) for the log's readers. What it holds when it is dropped is sent then, so a
/// stage that ends, by a stop or by an error, leaves its last rows in the log.
pub struct BlockWriter<M: Message> {
    pub(crate) block: Box<Block<M>>,
    pub(crate) publisher: Publisher<Block<M>>,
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
pub(crate) struct Readers<M: Payload> {
    service: Arc<PubSub<Ipc, M, ()>>,
    /// Receiver port id and whether it is best effort, for every port seen full so far.
    known: Mutex<Vec<(u128, bool)>>,
}

impl<M: Payload> Readers<M> {
    pub(crate) fn new(service: Arc<PubSub<Ipc, M, ()>>) -> Self {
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
    pub(crate) fn best_effort(&self, id: u128) -> bool {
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
    pub(crate) fn node_of(&self, id: u128) -> Option<String> {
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
    pub(crate) port: IoxSubscriber<Ipc, M, ()>,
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
pub struct NewestWriter<M: Newest> {
    entry: EntryHandleMut<Ipc, u64, M>,
    notifier: Option<IoxNotifier<Ipc>>,
    _writer: IoxWriter<Ipc, u64>,
    _board: Board,
}

impl<M: Newest> NewestWriter<M> {
    /// Makes `sample` the topic's newest; a reader that has not looked since the last one will
    /// not see that one.
    pub fn send(&self, sample: &M) -> Result<(), BusError> {
        self.entry.update_with_copy(*sample);
        notify(&self.notifier, M::TOPIC)
    }
}

/// A reader of a topic's newest sample ([`Bus::newest_reader`]).
pub struct NewestReader<M: Newest> {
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

impl<M: Newest> NewestReader<M> {
    /// The newest sample, if it came since the last call.
    pub fn try_recv(&mut self) -> Option<M> {
        if self.entry.is_up_to_date(&self.seen) {
            return None;
        }
        self.seen = self.entry.get();
        // A sample written between the read of its generation and its copy looks new once more.
        let seq = self.seen.generation();
        let fresh = self.taken != Some(seq);
        self.taken = Some(seq);
        fresh.then_some(*self.seen)
    }

    /// Blocks until the writer notifies or `timeout` passes, as [`Subscriber::wait`].
    pub fn wait(&self, timeout: Duration) -> Result<(), BusError> {
        wait(&self.listener, M::TOPIC, timeout)
    }

    /// What the board holds now, seen before or not (a declaration, read when it is needed).
    pub fn latest(&self) -> M {
        *self.entry.get()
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
