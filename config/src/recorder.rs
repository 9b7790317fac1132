//! `[recorder]`.

use serde::{Deserialize, Serialize};

use crate::*;

/// The largest `recorder.batch_rows`: the recorder writes a batch from its join ring.
pub const MAX_BATCH_ROWS: usize = 8192;

/// The rig file's `[recorder]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    pub enabled: bool,
    /// A log file is closed and the next one started past this size, bytes.
    pub max_file_bytes: u64,
    /// ... or past this much sample time, s: a Parquet file is readable only once closed (its
    /// footer), so this bounds what a recorder killed with SIGKILL or a power cut can lose.
    pub max_file_seconds: f64,
    /// Rows per Parquet row group (and per write). 2048 rows of samples and their columns
    /// stay in a core's L2 cache from the join to the write: 8192 cost the recorder ~10 %
    /// more CPU in a lockstep rig, and 1024 more again (measured in the recorder's writer
    /// bench). At most
    /// [`MAX_BATCH_ROWS`]: a batch is written from the recorder's join ring.
    pub batch_rows: usize,
    /// When the log cannot be written (the disk is full): `stop` the rig (the station goes
    /// safe first), or `continue` the run without a log. Either way the fault is reported and
    /// the files closed before it stay readable.
    pub on_error: RecorderOnError,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RecorderOnError {
    Stop,
    Continue,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_file_bytes: 256 << 20,
            max_file_seconds: 10.0,
            batch_rows: 2048,
            on_error: RecorderOnError::Stop,
        }
    }
}

impl RecorderConfig {
    pub fn validate(&self) -> Result<(), ParamError> {
        if !(self.max_file_seconds.is_finite() && self.max_file_seconds > 0.0) {
            return Err(ParamError {
                key: "recorder.max_file_seconds".into(),
                value: self.max_file_seconds,
                allowed: "> 0 s".into(),
            });
        }
        if self.max_file_bytes < 1 << 16 {
            return Err(ParamError {
                key: "recorder.max_file_bytes".into(),
                value: self.max_file_bytes as f64,
                allowed: ">= 65536 bytes".into(),
            });
        }
        if !(64..=MAX_BATCH_ROWS).contains(&self.batch_rows) {
            return Err(ParamError {
                key: "recorder.batch_rows".into(),
                value: self.batch_rows as f64,
                allowed: format!("in [64, {MAX_BATCH_ROWS}]"),
            });
        }
        Ok(())
    }
}
