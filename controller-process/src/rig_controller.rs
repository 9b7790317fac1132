//! The controller stage's task: the law of the rig file behind the controller loop's
//! [`Controller`] slot, with `eha set`/`eha get` on the rig file's tunable keys.

use eha_config::{ConfigError, EstimateMode, Poles, ReferenceConfig, RigFile};
use eha_model::ParamError;
use eha_msg::{CommandSample, Controller, SensorSample, TelemetrySample, TuningSample};

use crate::law::Law;

/// The controller stage's task: the law, and the rig file its settings come from (a change by
/// `eha set` is a new rig file, validated whole, then handed to the law).
pub struct RigController {
    law: Law,
    rig: RigFile,
}

impl RigController {
    pub fn new(rig: &RigFile) -> Result<Self, ParamError> {
        Ok(Self {
            law: Law::new(rig)?,
            rig: rig.clone(),
        })
    }
}

impl Controller for RigController {
    fn step(&mut self, s: &SensorSample, tel: &mut TelemetrySample) -> CommandSample {
        self.law.step(s, tel)
    }

    fn tune(&mut self, changes: &[String], tick: u64) -> Result<(), String> {
        // An `eha set` change is not a `--set` flag: name the change alone.
        let rig = self.rig.retuned(changes).map_err(|e| match e {
            ConfigError::Override { arg, message } => format!("{arg}: {message}"),
            e => e.to_string(),
        })?;
        self.law.retune(&rig, tick)?;
        self.rig = rig;
        Ok(())
    }

    fn settings(&self) -> (String, TuningSample) {
        let text = self
            .rig
            .tunables()
            .iter()
            .map(|(k, v)| format!("{k} = {v}\n"))
            .collect();
        let c = &self.rig.controller;
        let (pole_1, pole_2, pole_3, pole_im) = match c.poles {
            Poles::Real([a, b, c]) => (a, b, c, 0.0),
            Poles::RealAndPair {
                real,
                pair_re,
                pair_im,
            } => (real, pair_re, pair_re, pair_im),
        };
        let (amplitude, frequency) = match self.rig.reference {
            ReferenceConfig::Sine {
                amplitude,
                frequency,
                ..
            } => (amplitude, frequency),
            _ => (f64::NAN, f64::NAN),
        };
        let sample = TuningSample {
            seq: 0,
            pole_1,
            pole_2,
            pole_3,
            pole_im,
            gamma: c.estimate.gamma,
            estimate: match c.estimate.mode {
                EstimateMode::None => 0,
                EstimateMode::Viscous => 1,
                EstimateMode::Nonlinear => 2,
            },
            p_gain: c.p_gain,
            amplitude,
            frequency,
        };
        (text, sample)
    }
}
