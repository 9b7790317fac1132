//! The station's ports, and its blocks for the log's readers.

use eha_bus::{BlockWriter, Bus, BusError, Delivery, NewestWriter, Publisher, Reader, Subscriber};
use eha_msg::{CommandSample, ControlSample, SensorSample, StatusSample, TruthSample};

pub(super) struct Ports {
    pub(super) sensor: NewestWriter<SensorSample>,
    pub(super) status: Publisher<StatusSample>,
    pub(super) command: Subscriber<CommandSample>,
    pub(super) control: Subscriber<ControlSample>,
    pub(super) log: StationLog,
}

/// The log's blocks of the station: every sample it sent, every command it took (late ones
/// too) and an emulator's truth. The three go out together, samples first, then truth, then
/// commands: a log cut short (a killed station) has the sample of every command in it, and a
/// recorder that subscribed to them in the opposite order has the truth and the commands of
/// every sample it gets. They go out off the loop's path ([`Ports::off_path`]): a block of 64
/// samples takes a few µs to send, which the tick that fills it would otherwise add between
/// its sample and its valve write.
pub(super) struct StationLog {
    pub(super) sensor: BlockWriter<SensorSample>,
    pub(super) command: BlockWriter<CommandSample>,
    pub(super) truth: Option<BlockWriter<TruthSample>>,
    /// The sensor block is full; it and the others are to go out.
    pub(super) due: bool,
}

impl StationLog {
    pub(super) fn sensor(&mut self, s: &SensorSample) -> Result<(), BusError> {
        self.due |= self.sensor.push(s)?;
        Ok(())
    }

    pub(super) fn command(&mut self, c: &CommandSample) -> Result<(), BusError> {
        // Late answers filled this block before the samples' one: those go first.
        if self.command.is_full() {
            self.sensor.flush()?;
            self.flush_truth()?;
        }
        self.command.push(c)?;
        Ok(())
    }

    pub(super) fn flush_truth(&mut self) -> Result<(), BusError> {
        self.truth.as_mut().map_or(Ok(()), BlockWriter::flush)
    }

    pub(super) fn truth(&mut self, t: &TruthSample) -> Result<(), BusError> {
        if let Some(log) = &mut self.truth {
            log.push(t)?;
        }
        Ok(())
    }

    /// Sends a full sensor block out, and what followed it.
    pub(super) fn catch_up(&mut self) -> Result<(), BusError> {
        if std::mem::take(&mut self.due) {
            self.sensor.flush()?;
            self.flush_truth()?;
            self.command.flush()?;
        }
        Ok(())
    }

    pub(super) fn flush(&mut self) -> Result<(), BusError> {
        self.due = true;
        self.catch_up()
    }
}

impl Ports {
    /// The station's ports, in the order the readers expect them; the log's truth only for a
    /// backend that has one.
    pub(super) fn open(bus: &Bus, delivery: &Delivery, truth: bool) -> Result<Self, BusError> {
        Ok(Ports {
            sensor: bus.newest_writer().wake().create()?,
            status: bus.publisher().delivery(delivery).create()?,
            command: bus.subscriber().buffer(64).create()?,
            control: bus
                .subscriber()
                .buffer(16)
                .reader(Reader::BestEffort)
                .create()?,
            log: StationLog {
                sensor: bus.block_writer().delivery(delivery).create()?,
                command: bus.block_writer().delivery(delivery).create()?,
                truth: if truth {
                    Some(bus.block_writer().delivery(delivery).create()?)
                } else {
                    None
                },
                due: false,
            },
        })
    }

    /// The tick's work that the controller does not wait for: the log's truth and the blocks
    /// that follow a block of samples. Lockstep does it while the controller computes, since
    /// the next tick follows the answer at once; real time after the answer, which would
    /// otherwise wait for it.
    pub(super) fn off_path(&mut self, truth: Option<&TruthSample>) -> Result<(), BusError> {
        if let Some(truth) = truth {
            self.log.truth(truth)?;
        }
        self.log.catch_up()
    }
}
