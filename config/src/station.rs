//! `[station]`.

use serde::{Deserialize, Serialize};

use crate::*;

/// Which station is the clock master.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StationKind {
    /// The plant emulator (`eha plant`).
    Emulator,
    /// The hardware station (`eha io`): a DAQ behind a backend, and its calibration.
    Io,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum IoBackend {
    /// A microcontroller or FPGA DAQ over UDP (docs/daq-protocol.md).
    Udp,
    /// A recorded log's sensor columns, played at the recorded rate.
    Replay,
}

/// counts → SI: value = offset + gain·counts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelCalibration {
    /// SI units per count.
    pub gain: f64,
    /// SI units at zero counts.
    #[serde(default)]
    pub offset: f64,
}

/// Calibration of every DAQ channel. The defaults are 16-bit converters (±32767 counts)
/// spanning: LVDT ±50.8 mm, accelerometer ±50 g, pressures 0-34.5 MPa (5000 psi), valve
/// current monitor and DAC ±60 mA.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Calibration {
    pub x: ChannelCalibration,
    pub a: ChannelCalibration,
    pub p_t: ChannelCalibration,
    pub p_b: ChannelCalibration,
    pub p_s: ChannelCalibration,
    pub p_r: ChannelCalibration,
    pub i_meas: ChannelCalibration,
    /// The valve current output: DAC counts = (i_v − offset)/gain.
    pub i_v: ChannelCalibration,
}

impl Default for Calibration {
    fn default() -> Self {
        let full = 32_767.0;
        let pressure = ChannelCalibration {
            gain: 34.5e6 / 65_535.0,
            offset: 34.5e6 / 2.0,
        };
        let current = ChannelCalibration {
            gain: 0.060 / full,
            offset: 0.0,
        };
        Self {
            x: ChannelCalibration {
                gain: 0.0508 / full,
                offset: 0.0,
            },
            a: ChannelCalibration {
                gain: 50.0 * 9.806_65 / full,
                offset: 0.0,
            },
            p_t: pressure,
            p_b: pressure,
            p_s: pressure,
            p_r: pressure,
            i_meas: current,
            i_v: current,
        }
    }
}

impl Calibration {
    /// The channels in the wire order of an input frame.
    pub fn inputs(&self) -> [ChannelCalibration; 7] {
        [
            self.x,
            self.a,
            self.p_t,
            self.p_b,
            self.p_s,
            self.p_r,
            self.i_meas,
        ]
    }
}

/// The rig file's `[station.io]`: the hardware station's backend.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IoConfig {
    pub backend: IoBackend,
    /// UDP: the address the io station receives input frames on.
    pub bind: String,
    /// UDP: the DAQ's address, where output frames go.
    pub device: String,
    /// UDP: no input frame for this many ticks trips the station (DAQ silence).
    pub silence_ticks: u32,
    /// UDP: `eha up` also starts the emulator playing the DAQ board (`eha plant --daq`).
    pub emulated_daq: bool,
    /// Replay: the run folder (or log file) whose sensor columns are played.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub replay_log: Option<std::path::PathBuf>,
    pub calibration: Calibration,
}

impl Default for IoConfig {
    fn default() -> Self {
        Self {
            backend: IoBackend::Udp,
            bind: "127.0.0.1:7700".into(),
            device: "127.0.0.1:7701".into(),
            silence_ticks: 5,
            emulated_daq: false,
            replay_log: None,
            calibration: Calibration::default(),
        }
    }
}

impl IoConfig {
    pub fn validate(&self) -> Result<(), ParamError> {
        let bad = |key: &str, value: f64, allowed: &str| ParamError {
            key: format!("station.io.{key}"),
            value,
            allowed: allowed.into(),
        };
        for (key, addr) in [("bind", &self.bind), ("device", &self.device)] {
            if addr.parse::<std::net::SocketAddr>().is_err() {
                return Err(bad(key, f64::NAN, "an IP:PORT address like 127.0.0.1:7700"));
            }
        }
        if !(1..=10_000).contains(&self.silence_ticks) {
            return Err(bad(
                "silence_ticks",
                self.silence_ticks as f64,
                "in [1, 10000]",
            ));
        }
        if self.backend == IoBackend::Replay && self.replay_log.is_none() {
            return Err(bad("replay_log", f64::NAN, "set for the replay backend"));
        }
        let cal = &self.calibration;
        for (name, c) in [
            ("x", cal.x),
            ("a", cal.a),
            ("p_t", cal.p_t),
            ("p_b", cal.p_b),
            ("p_s", cal.p_s),
            ("p_r", cal.p_r),
            ("i_meas", cal.i_meas),
            ("i_v", cal.i_v),
        ] {
            if !(c.gain.is_finite() && c.gain != 0.0) {
                return Err(bad(
                    &format!("calibration.{name}.gain"),
                    c.gain,
                    "finite and non-zero",
                ));
            }
            if !c.offset.is_finite() {
                return Err(bad(
                    &format!("calibration.{name}.offset"),
                    c.offset,
                    "finite",
                ));
            }
        }
        Ok(())
    }
}

/// The rig file's `[station]`: timing, watchdog and status of the clock master (docs/design.md §4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StationConfig {
    pub kind: StationKind,
    /// The hardware station's backend (for `kind = "io"`).
    pub io: IoConfig,
    /// Command deadline after the sample, s; Ts/2 when absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub deadline: Option<f64>,
    /// Consecutive missed deadlines that trip the station to its safe state.
    pub watchdog_misses: u32,
    /// Lockstep: how long to wait for a command before counting a miss, s.
    pub lockstep_timeout: f64,
    /// Period of the `status` topic, s.
    pub status_period: f64,
    /// Real time: busy-wait this long before each tick instead of sleeping, s (0: sleep; the
    /// wake-up latency then shows as tick jitter, not as missed deadlines).
    pub spin: f64,
    /// Busy-wait this long for the command before blocking on its event, s.
    pub command_spin: f64,
    /// How long to wait at start for a controller to connect, s.
    pub connect_timeout: f64,
    pub detectors: Detectors,
}

impl Default for StationConfig {
    fn default() -> Self {
        Self {
            kind: StationKind::Emulator,
            io: IoConfig::default(),
            deadline: None,
            watchdog_misses: 2,
            lockstep_timeout: 1.0,
            status_period: 0.01,
            spin: 0.0,
            command_spin: 2e-5,
            connect_timeout: 10.0,
            detectors: Detectors::default(),
        }
    }
}

impl StationConfig {
    /// The command deadline after the sample, s.
    pub fn deadline(&self, ts: f64) -> f64 {
        self.deadline.unwrap_or(ts / 2.0)
    }

    pub fn validate(&self, ts: f64) -> Result<(), ParamError> {
        let err = |key: &str, value: f64, allowed: String| {
            Err(ParamError {
                key: format!("station.{key}"),
                value,
                allowed,
            })
        };
        let d = self.deadline(ts);
        if !(d.is_finite() && d > 0.0 && d < ts) {
            return err("deadline", d, format!("in (0, {ts}) s (inside the tick)"));
        }
        if !(1..=1000).contains(&self.watchdog_misses) {
            return err(
                "watchdog_misses",
                self.watchdog_misses as f64,
                "in [1, 1000]".into(),
            );
        }
        for (key, v) in [
            ("lockstep_timeout", self.lockstep_timeout),
            ("status_period", self.status_period),
            ("connect_timeout", self.connect_timeout),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return err(key, v, "> 0 s".into());
            }
        }
        if !(self.spin.is_finite() && self.spin >= 0.0 && self.spin < ts) {
            return err("spin", self.spin, format!("in [0, {ts}) s"));
        }
        if !(self.command_spin.is_finite() && self.command_spin >= 0.0) {
            return err("command_spin", self.command_spin, ">= 0 s".into());
        }
        self.detectors.validate(ts)?;
        if self.kind == StationKind::Io {
            self.io.validate()?;
        }
        Ok(())
    }
}
