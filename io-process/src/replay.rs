//! The replay backend: a recorded log's sensor columns, played tick by tick at the rig's Ts
//! (the station paces them), so a controller can be tried against recorded data. Commands go
//! nowhere; the run ends with the log.

use std::path::Path;

use eha_config::RigFile;
use eha_log::{LogError, column_f64, column_u32, column_u64, read_log};
use eha_msg::{Backend, Reading};
use eha_msg::{SensorSample, sensor_flags};

pub struct Replay {
    rows: Vec<SensorSample>,
    next: usize,
}

impl Replay {
    /// The replay of `rig`'s `station.io.replay_log`, refused (one line) if it was recorded at
    /// another Ts than the rig runs at.
    pub fn for_rig(rig: &RigFile) -> Result<Self, String> {
        let log = rig.station.io.replay_log.clone().unwrap_or_default();
        let replay = Self::open(&log).map_err(|e| e.to_string())?;
        match replay.recorded_ts() {
            Some(ts) if (ts - rig.rig.ts).abs() > 1e-3 * rig.rig.ts => Err(format!(
                "station.io.replay_log {}: recorded at Ts = {ts} s, the rig runs at rig.ts = {} s",
                log.display(),
                rig.rig.ts
            )),
            _ => Ok(replay),
        }
    }

    pub fn open(log: &Path) -> Result<Self, LogError> {
        let batches = read_log(log)?;
        let origin = log.display().to_string();
        let f = |name: &str| column_f64(&batches, name, &origin);
        let (x, a, p_t, p_b, p_s, p_r, i_meas) = (
            f("sensor.x")?,
            f("sensor.a")?,
            f("sensor.p_t")?,
            f("sensor.p_b")?,
            f("sensor.p_s")?,
            f("sensor.p_r")?,
            f("sensor.i_meas")?,
        );
        let t_ns = column_u64(&batches, "sensor.t_ns", &origin)?;
        let flags = column_u32(&batches, "sensor.flags", &origin)?;
        let rows = (0..x.len())
            .filter(|&k| t_ns[k].is_some())
            .map(|k| SensorSample {
                seq: 0,
                t_ns: t_ns[k].unwrap_or(0),
                x: x[k],
                a: a[k],
                p_t: p_t[k],
                p_b: p_b[k],
                p_s: p_s[k],
                p_r: p_r[k],
                i_meas: i_meas[k],
                // Channel validity only: whether that run's station was tripped is not a
                // property of the samples.
                flags: flags[k].unwrap_or(0) & sensor_flags::ALL,
            })
            .collect();
        Ok(Self { rows, next: 0 })
    }

    /// The recorded sample period, s (the median step of the log's sample times).
    pub fn recorded_ts(&self) -> Option<f64> {
        let mut steps: Vec<u64> = self
            .rows
            .windows(2)
            .map(|w| w[1].t_ns.saturating_sub(w[0].t_ns))
            .collect();
        steps.sort_unstable();
        steps.get(steps.len() / 2).map(|s| *s as f64 * 1e-9)
    }

    pub fn len(&self) -> usize {
        self.rows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
}

impl Backend for Replay {
    fn read(&mut self, seq: u64, t_ns: u64) -> Reading {
        let Some(row) = self.rows.get(self.next) else {
            return Reading {
                end: true,
                ..Default::default()
            };
        };
        self.next += 1;
        Reading {
            sensor: SensorSample { seq, t_ns, ..*row },
            truth: None,
            fault: 0,
            end: false,
        }
    }

    fn write(&mut self, _i_v: f64) {}

    fn safe(&mut self) {}

    fn has_truth(&self) -> bool {
        false
    }
}
