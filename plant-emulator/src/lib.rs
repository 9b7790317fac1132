//! `eha-plant`: the actuator model ([`eha_model::Plant`]) behind the station's [`Backend`]
//! trait, so that the station loop, the controller and the recorder cannot tell it from
//! hardware.

use eha_model::{ParamError, Plant, PlantState};
use eha_rig::station::{Backend, Reading};
use eha_rig::{RigFile, SensorSample, TruthSample};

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
}

impl Backend for Emulator {
    fn read(&mut self, seq: u64, t_ns: u64) -> Reading {
        let truth = self.plant.truth();
        let measurement = self.plant.measure(&truth);
        Reading {
            sensor: SensorSample::from_measurement(seq, t_ns, &measurement),
            truth: Some(TruthSample::from_truth(seq, &truth)),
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
