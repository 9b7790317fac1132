//! The in-process closed loop: plant and controller stepped at the tick, in one thread, in the
//! same order as the multi-process rig (sample → command → hold over the tick), so the two give
//! the same numbers.

use eha_model::{ParamError, Plant, PlantState};
use eha_rig::{CommandSample, RigFile, SensorSample, TelemetrySample, TruthSample};

use crate::law::Controller;
use crate::reference::Reference;

/// Everything that happened at one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickRecord {
    pub sensor: SensorSample,
    pub command: CommandSample,
    pub telemetry: TelemetrySample,
    pub truth: TruthSample,
}

/// The plant's state on the reference at t = 0: x = x_d(0), v = ẋ_d(0) and the load pressure
/// that gives ẍ_d(0) against the plant's true friction (physics.md §3.6).
pub fn initial_state(rig: &RigFile) -> PlantState {
    let r = Reference::new(&rig.reference).at(0.0);
    Plant::equilibrium(&rig.actuator, &rig.plant, r.x, r.v, r.a)
}

/// Simulated seconds per wall second of `rig`'s closed loop in this thread, the best of `runs`
/// runs of `seconds` simulated: the ceiling of any multi-process run of the rig on this machine.
pub fn realtime_factor(rig: &RigFile, seconds: f64, runs: usize) -> Result<f64, ParamError> {
    let ticks = rig.rig.ticks(seconds);
    let mut best = f64::INFINITY;
    for _ in 0..runs.max(1) {
        let mut cl = ClosedLoop::new(rig)?;
        let t0 = std::time::Instant::now();
        for _ in 0..ticks {
            std::hint::black_box(cl.tick());
        }
        best = best.min(t0.elapsed().as_secs_f64());
    }
    Ok(ticks as f64 * rig.rig.ts / best)
}

pub struct ClosedLoop {
    plant: Plant,
    controller: Controller,
    seq: u64,
    ts_ns: u64,
}

impl ClosedLoop {
    pub fn new(rig: &RigFile) -> Result<Self, ParamError> {
        Ok(Self {
            plant: Plant::new(&rig.actuator, &rig.plant, rig.rig.ts, &initial_state(rig))?,
            controller: Controller::new(rig)?,
            seq: 0,
            ts_ns: rig.rig.ts_ns(),
        })
    }

    pub fn tick(&mut self) -> TickRecord {
        let seq = self.seq;
        let truth = self.plant.truth();
        let measurement = self.plant.measure(&truth);
        let sensor = SensorSample::from_measurement(seq, seq * self.ts_ns, &measurement);
        let mut telemetry = TelemetrySample::default();
        let command = self.controller.step(&sensor, &mut telemetry);
        self.plant.step(command.i_v);
        self.seq += 1;
        TickRecord {
            sensor,
            command,
            telemetry,
            truth: TruthSample::from_truth(seq, &truth),
        }
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }
}

/// Runs `ticks` ticks of the rig in process.
pub fn run(rig: &RigFile, ticks: u64) -> Result<Vec<TickRecord>, ParamError> {
    let mut cl = ClosedLoop::new(rig)?;
    Ok((0..ticks).map(|_| cl.tick()).collect())
}
