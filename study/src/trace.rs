//! The per-tick series of one run that the study needs, from the in-process loop or from the
//! recorder's log of a multi-process run; both give the same numbers.

use std::path::Path;

use eha_log::{LogError, column_f64, column_u32, column_u64, read_log};
use eha_runtime::in_process::TickRecord;

/// Columns of one run, one entry per tick. Units: s, m, m/s, A, N.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trace {
    pub seq: Vec<u64>,
    pub x_d: Vec<f64>,
    pub v_d: Vec<f64>,
    pub e: Vec<f64>,
    pub i_v: Vec<f64>,
    pub saturated: Vec<bool>,
    pub f_true: Vec<f64>,
    pub f_hat: Vec<f64>,
    pub v_true: Vec<f64>,
}

impl Trace {
    pub fn len(&self) -> usize {
        self.seq.len()
    }

    pub fn is_empty(&self) -> bool {
        self.seq.is_empty()
    }

    pub fn from_records(records: &[TickRecord]) -> Self {
        let mut t = Trace::default();
        for r in records {
            t.seq.push(r.sensor.seq);
            t.x_d.push(r.telemetry.x_d);
            t.v_d.push(r.telemetry.v_d);
            t.e.push(r.telemetry.e);
            t.i_v.push(r.command.i_v);
            t.saturated.push(r.telemetry.saturated != 0);
            t.f_true.push(r.truth.f_friction);
            t.f_hat.push(r.telemetry.f_hat);
            t.v_true.push(r.truth.v);
        }
        t
    }

    /// Reads a run folder written by the recorder.
    pub fn from_log(dir: &Path) -> Result<Self, LogError> {
        let log = read_log(dir)?;
        let origin = dir.display().to_string();
        let f = |name: &str| column_f64(&log, name, &origin);
        let seq = column_u64(&log, "sensor.seq", &origin)?
            .into_iter()
            .map(|s| s.unwrap_or(u64::MAX))
            .collect();
        let saturated = column_u32(&log, "telemetry.saturated", &origin)?
            .into_iter()
            .map(|s| s.unwrap_or(0) != 0)
            .collect();
        Ok(Trace {
            seq,
            x_d: f("telemetry.x_d")?,
            v_d: f("telemetry.v_d")?,
            e: f("telemetry.e")?,
            i_v: f("command.i_v")?,
            saturated,
            f_true: f("truth.f_friction")?,
            f_hat: f("telemetry.f_hat")?,
            v_true: f("truth.v")?,
        })
    }
}
