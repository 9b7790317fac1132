//! A backend and a controller task stepped at the tick in one thread, in the same order as the
//! multi-process rig (sample → command → hold over the tick), so that the two give the same
//! numbers bit for bit: lockstep runs are checked against this loop.

use eha_msg::{Backend, CommandSample, SensorSample, Task, TelemetrySample, TruthSample};

/// Everything that happened at one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickRecord {
    pub sensor: SensorSample,
    pub command: CommandSample,
    pub telemetry: TelemetrySample,
    pub truth: TruthSample,
}

/// The loop of one backend and one task.
pub struct InProcess<B: Backend, T: Task> {
    pub backend: B,
    pub task: T,
    seq: u64,
    ts_ns: u64,
}

impl<B: Backend, T: Task> InProcess<B, T> {
    pub fn new(backend: B, task: T, ts_ns: u64) -> Self {
        Self {
            backend,
            task,
            seq: 0,
            ts_ns,
        }
    }

    pub fn tick(&mut self) -> TickRecord {
        let seq = self.seq;
        let reading = self.backend.read(seq, seq * self.ts_ns);
        let mut telemetry = TelemetrySample::default();
        let command = self.task.step(&reading.sensor, &mut telemetry);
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
