//! `eha-plant`: the actuator model ([`eha_model::Plant`]) behind the station's
//! [`Backend`] slot, so that the station loop, the controller and the recorder cannot tell it
//! from hardware. The plant is sampled here and nowhere else: the emulator station, the
//! emulated DAQ board (`eha-io`) and the in-process rig ([`in_process`]) all step this one.

use eha_config::RigFile;
use eha_controller::RigController;
use eha_model::{Measurement, ParamError, Plant, PlantState, TrueState};
use eha_msg::{Backend, Reading, SensorSample, TruthSample, sensor_flags};
use eha_runtime::in_process::{InProcess, TickRecord};

/// The emulated actuator: samples through the sensor models, holds each command over a tick.
pub struct Emulator {
    plant: Plant,
    safe: bool,
}

impl Emulator {
    /// `initial` is the plant's state at tick 0 (the launcher starts it on the reference).
    pub fn new(rig: &RigFile, initial: &PlantState) -> Result<Self, ParamError> {
        Ok(Self {
            plant: Plant::new(&rig.actuator, &rig.plant, rig.rig.ts, initial)?,
            safe: false,
        })
    }

    /// The emulator of `rig` started on its reference ([`eha_controller::initial_state`]).
    pub fn on_reference(rig: &RigFile) -> Result<Self, ParamError> {
        Self::new(rig, &eha_controller::initial_state(rig))
    }
}

impl Backend for Emulator {
    fn read(&mut self, seq: u64, t_ns: u64) -> Reading {
        let truth = self.plant.truth();
        let measurement = self.plant.measure(&truth);
        Reading {
            sensor: sensor_sample(seq, t_ns, &measurement),
            truth: Some(truth_sample(seq, &truth)),
            fault: 0,
            end: false,
        }
    }

    fn write(&mut self, i_v: f64) {
        self.plant.step(if self.safe { 0.0 } else { i_v });
    }

    fn safe(&mut self) {
        self.safe = true;
    }

    fn has_truth(&self) -> bool {
        true
    }

    fn resume(&mut self) {
        self.safe = false;
    }
}

/// The rig of `rig` in one thread: the emulator on the reference and the controller's task.
pub type InProcessRig = InProcess<Emulator, RigController>;

pub fn in_process(rig: &RigFile) -> Result<InProcessRig, ParamError> {
    Ok(InProcess::new(
        Emulator::on_reference(rig)?,
        RigController::new(rig)?,
        rig.rig.ts_ns(),
    ))
}

/// Runs `ticks` ticks of the rig in process.
pub fn run(rig: &RigFile, ticks: u64) -> Result<Vec<TickRecord>, ParamError> {
    let mut rig = in_process(rig)?;
    Ok((0..ticks).map(|_| rig.tick()).collect())
}

/// Simulated seconds per wall second of `rig`'s closed loop in this thread, the best of `runs`
/// runs of `seconds` simulated: the ceiling of any multi-process run of the rig on this machine.
pub fn realtime_factor(rig: &RigFile, seconds: f64, runs: usize) -> Result<f64, ParamError> {
    let ticks = rig.rig.ticks(seconds);
    let mut best = f64::INFINITY;
    for _ in 0..runs.max(1) {
        let mut cl = in_process(rig)?;
        let t0 = std::time::Instant::now();
        for _ in 0..ticks {
            std::hint::black_box(cl.tick());
        }
        best = best.min(t0.elapsed().as_secs_f64());
    }
    Ok(ticks as f64 * rig.rig.ts / best)
}

/// The sample of a (valid) measurement taken at tick `seq`.
pub fn sensor_sample(seq: u64, t_ns: u64, m: &Measurement) -> SensorSample {
    SensorSample {
        seq,
        t_ns,
        x: m.x,
        a: m.a,
        p_t: m.p_t,
        p_b: m.p_b,
        p_s: m.p_s,
        p_r: m.p_r,
        i_meas: m.i_meas,
        flags: sensor_flags::ALL,
    }
}

/// The plant's true state at tick `seq`, for the log.
pub fn truth_sample(seq: u64, t: &TrueState) -> TruthSample {
    TruthSample {
        seq,
        x: t.x,
        v: t.v,
        a: t.a,
        p_t: t.p_t,
        p_b: t.p_b,
        p_s: t.p_s,
        f_friction: t.f_friction,
        z: t.z,
        spool: t.spool,
        i_applied: t.i_applied,
    }
}
