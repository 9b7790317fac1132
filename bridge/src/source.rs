//! Where a reader of the log's topics (the recorder, the viewer) takes its samples from: the
//! rig's bus on this machine, or its bridge on another ([`crate::remote`]).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::BridgeError;
use crate::remote::{Feed, Incoming, Remote};
use eha_bus::{Bus, NewestReader, Reader, Subscriber};
use eha_msg::{
    Block, BridgeSample, ChannelNames, ChannelSample, CommandSample, Message, Payload,
    SensorSample, StatusSample, TelemetrySample, TruthSample, TuningSample,
};

/// A sample of one of the log's topics.
#[derive(Debug, Clone, Copy)]
pub enum Sample {
    Sensor(SensorSample),
    Command(CommandSample),
    Telemetry(TelemetrySample),
    Channels(ChannelSample),
    Truth(TruthSample),
    Status(StatusSample),
    Tuning(TuningSample),
}

/// What the recorder reads.
pub trait Source {
    /// Hands every sample that has come to `take`, in an order the join can use: a sensor
    /// sample is handed on only with everything its station had sent before it. With `all`,
    /// everything there is. Returns how many samples there were.
    fn drain(&mut self, all: bool, take: &mut dyn FnMut(Sample)) -> Result<usize, BridgeError>;
    /// The controller's newest channel declaration (the default: none).
    fn channel_names(&mut self) -> ChannelNames;
    /// The iceoryx2 version the run's sidecar names.
    fn iceoryx2_version(&self) -> String;
    /// Whether nothing more comes (the rig's bridge said it stopped, or went silent).
    fn ended(&self) -> bool {
        false
    }
    /// Why the source ended without the rig's last word, if it did.
    fn fault(&self) -> Option<String> {
        None
    }
}

/// The log's topics on the bus: what the recorder, the viewer and the bridge read.
pub(crate) struct LogPorts {
    pub sensor: Subscriber<Block<SensorSample>>,
    /// None for a view (the telemetry has the current).
    pub command: Option<Subscriber<Block<CommandSample>>>,
    pub telemetry: Subscriber<Block<TelemetrySample>>,
    pub channels: Subscriber<Block<ChannelSample>>,
    pub truth: Subscriber<Block<TruthSample>>,
    pub status: Subscriber<StatusSample>,
    /// None for a view.
    pub tuning: Option<Subscriber<TuningSample>>,
    pub names: NewestReader<ChannelNames>,
}

impl LogPorts {
    /// Every topic (`all`), or those a view needs, as `reader`.
    pub(crate) fn open(bus: &Bus, reader: Reader, all: bool) -> Result<Self, BridgeError> {
        // `sensor` last, and the station sends a block of samples before the truth and the
        // commands of its ticks: a reader that joins a running loop (restarted) then has
        // those of every sample it gets. The controller's telemetry blocks have boundaries of
        // their own, and the controller may have skipped the first ticks it gets, so the log
        // starts at the first tick it has whole (the recorder's join).
        let tuning = match all {
            true => Some(bus.subscriber().buffer(64).reader(reader).create()?),
            false => None,
        };
        let status = bus
            .subscriber()
            .buffer(StatusSample::QUEUE)
            .reader(reader)
            .create()?;
        let truth = bus.block_reader().reader(reader).create()?;
        let channels = bus.block_reader().reader(reader).create()?;
        let telemetry = bus.block_reader().reader(reader).create()?;
        let command = match all {
            true => Some(bus.block_reader().reader(reader).create()?),
            false => None,
        };
        let sensor = bus.block_reader().reader(reader).create()?;
        Ok(Self {
            sensor,
            command,
            telemetry,
            channels,
            truth,
            status,
            tuning,
            names: bus.newest_reader().create()?,
        })
    }
}

/// The rig's topics on this machine's bus.
pub struct BusSource {
    ports: LogPorts,
    version: String,
}

impl BusSource {
    /// Every topic of the log, as a reader that gets every sample (the recorder).
    pub fn open(bus: &Bus) -> Result<Self, BridgeError> {
        Self::open_as(bus, Reader::Every, true)
    }

    /// The topics a view needs (no command, no tuning: the telemetry has the current), as a
    /// best-effort reader (the viewer).
    pub fn for_view(bus: &Bus) -> Result<Self, BridgeError> {
        Self::open_as(bus, Reader::BestEffort, false)
    }

    fn open_as(bus: &Bus, reader: Reader, all: bool) -> Result<Self, BridgeError> {
        Ok(Self {
            ports: LogPorts::open(bus, reader, all)?,
            // Of a service this recorder has opened: it starts before the station creates
            // the per-tick services.
            version: bus
                .iceoryx2_version(Block::<SensorSample>::TOPIC)
                .unwrap_or_default(),
        })
    }
}

fn rows<M: Message>(
    sub: &Subscriber<Block<M>>,
    take: &mut dyn FnMut(Sample),
    wrap: fn(M) -> Sample,
) -> Result<usize, BridgeError> {
    Ok(sub.drain_rows(|s| take(wrap(*s)))?)
}

fn each<M: Payload>(
    sub: &Subscriber<M>,
    take: &mut dyn FnMut(Sample),
    wrap: fn(M) -> Sample,
) -> Result<usize, BridgeError> {
    let mut n = 0;
    while let Some(s) = sub.try_recv()? {
        take(wrap(s));
        n += 1;
    }
    Ok(n)
}

impl Source for BusSource {
    /// The topics in turn, `sensor` first: a station sends status n before the block that
    /// holds sensor n + 1, so a status is never drained after a later sensor sample.
    fn drain(&mut self, _: bool, take: &mut dyn FnMut(Sample)) -> Result<usize, BridgeError> {
        let p = &self.ports;
        let mut got = rows(&p.sensor, take, Sample::Sensor)?;
        if let Some(command) = &p.command {
            got += rows(command, take, Sample::Command)?;
        }
        got += rows(&p.telemetry, take, Sample::Telemetry)?;
        got += rows(&p.channels, take, Sample::Channels)?;
        got += rows(&p.truth, take, Sample::Truth)?;
        got += each(&p.status, take, Sample::Status)?;
        if let Some(tuning) = &p.tuning {
            got += each(tuning, take, Sample::Tuning)?;
        }
        Ok(got)
    }

    fn channel_names(&mut self) -> ChannelNames {
        self.ports.names.latest()
    }

    fn iceoryx2_version(&self) -> String {
        self.version.clone()
    }
}

/// Room in a remote reader's queue, samples (blocks of 64 rows or single ones).
pub const REMOTE_QUEUE: usize = 4096;

/// The rig's topics from its bridge on another machine.
pub struct RemoteSource {
    feed: Feed,
    /// What came, decoded, by the bridge's pass: the newest pass is handed on once the next
    /// begins, when the whole of it is here ([`crate::wire`]).
    held: VecDeque<(u64, Held)>,
    names: ChannelNames,
    ended: bool,
    endpoint: String,
    /// When the bridge was last heard from (it reports every 200 ms, running or held).
    heard: Option<Instant>,
    fault: Option<String>,
}

/// One sample from the bridge, as the log has it.
enum Held {
    /// A block's rows, or one sample.
    Rows(Vec<Sample>),
    /// A new declaration of the controller's channels, in effect from here on.
    Names(Box<ChannelNames>),
}

/// A bridge that was heard from and then sends nothing for this long is gone (killed, its
/// machine off, the network down): the reader ends with what came.
pub const SILENCE: Duration = Duration::from_secs(5);

impl RemoteSource {
    pub fn subscribe(remote: &Remote) -> Result<Self, BridgeError> {
        Ok(Self {
            feed: remote.subscribe(REMOTE_QUEUE)?,
            held: VecDeque::new(),
            names: ChannelNames::default(),
            ended: false,
            endpoint: remote.endpoint().to_string(),
            heard: None,
            fault: None,
        })
    }
}

/// A sample as the log's, or none for a topic the log does not have; a layout other than
/// this build's is an error as soon as it comes.
fn decode(i: &Incoming) -> Result<Option<Held>, BridgeError> {
    fn block<M: Message>(i: &Incoming, wrap: fn(M) -> Sample) -> Result<Held, BridgeError> {
        let b: Block<M> = i.decode()?;
        Ok(Held::Rows(b.rows().iter().map(|r| wrap(*r)).collect()))
    }
    fn one<M: Payload>(i: &Incoming, wrap: fn(M) -> Sample) -> Result<Held, BridgeError> {
        Ok(Held::Rows(vec![wrap(i.decode()?)]))
    }
    Ok(Some(match i.topic.as_str() {
        SensorSample::BLOCK_TOPIC => block(i, Sample::Sensor)?,
        CommandSample::BLOCK_TOPIC => block(i, Sample::Command)?,
        TelemetrySample::BLOCK_TOPIC => block(i, Sample::Telemetry)?,
        ChannelSample::BLOCK_TOPIC => block(i, Sample::Channels)?,
        TruthSample::BLOCK_TOPIC => block(i, Sample::Truth)?,
        StatusSample::TOPIC => one(i, Sample::Status)?,
        TuningSample::TOPIC => one(i, Sample::Tuning)?,
        ChannelNames::TOPIC => Held::Names(Box::new(i.decode()?)),
        _ => return Ok(None),
    }))
}

impl Source for RemoteSource {
    fn drain(&mut self, all: bool, take: &mut dyn FnMut(Sample)) -> Result<usize, BridgeError> {
        while let Some(i) = self.feed.try_recv()? {
            self.heard = Some(Instant::now());
            if i.topic == BridgeSample::TOPIC {
                // The bridge's last report comes after everything it sent.
                let b: BridgeSample = i.decode()?;
                self.ended |= b.stopped != 0;
            }
            if let Some(held) = decode(&i)? {
                self.held.push_back((i.pass, held));
            }
        }
        if !self.ended && self.heard.is_some_and(|t| t.elapsed() > SILENCE) && self.fault.is_none()
        {
            self.fault = Some(format!(
                "the bridge at {} sent nothing for {} s (stopped without its last report, or the network is down); the log holds what came until then",
                self.endpoint,
                SILENCE.as_secs()
            ));
        }
        let newest = self.held.back().map_or(0, |(pass, _)| *pass);
        let mut got = 0;
        while let Some((pass, _)) = self.held.front() {
            if *pass >= newest && !all {
                break;
            }
            match self.held.pop_front().expect("a held sample").1 {
                Held::Rows(rows) => {
                    got += rows.len();
                    rows.into_iter().for_each(&mut *take);
                }
                Held::Names(names) => self.names = *names,
            }
        }
        Ok(got)
    }

    fn channel_names(&mut self) -> ChannelNames {
        self.names
    }

    fn iceoryx2_version(&self) -> String {
        // Of the rig's machine; this side has no service of it.
        String::new()
    }

    fn ended(&self) -> bool {
        self.ended || self.fault.is_some()
    }

    fn fault(&self) -> Option<String> {
        self.fault.clone()
    }
}
