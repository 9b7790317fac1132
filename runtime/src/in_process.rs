//! A backend and a controller controller stepped at the tick in one thread, in the same order as the
//! multi-process rig (sample → command → hold over the tick), so that the two give the same
//! numbers bit for bit: lockstep runs are checked against this loop.

use eha_msg::{Backend, CommandSample, Controller, SensorSample, TelemetrySample, TruthSample};

/// Everything that happened at one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickRecord {
    pub sensor: SensorSample,
    pub command: CommandSample,
    pub telemetry: TelemetrySample,
    pub truth: TruthSample,
}

/// The loop of one backend and one controller.
pub struct InProcess<B: Backend, T: Controller> {
    pub backend: B,
    pub controller: T,
    seq: u64,
    ts_ns: u64,
}

impl<B: Backend, T: Controller> InProcess<B, T> {
    pub fn new(backend: B, controller: T, ts_ns: u64) -> Self {
        Self {
            backend,
            controller,
            seq: 0,
            ts_ns,
        }
    }

    pub fn tick(&mut self) -> TickRecord {
        let seq = self.seq;
        let reading = self.backend.read(seq, seq * self.ts_ns);
        let mut telemetry = TelemetrySample::default();
        let command = self.controller.step(&reading.sensor, &mut telemetry);
        // As the controller loop does: the tick is the loop's, whatever the controller wrote.
        telemetry.seq = seq;
        self.backend.write(command.i_v);
        self.seq += 1;
        TickRecord {
            sensor: reading.sensor,
            command,
            telemetry,
            truth: reading.truth.unwrap_or_default(),
        }
    }
}
