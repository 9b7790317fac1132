//! `eha-viewer`: eha-rig data in rerun, live ([`live`]) or from a study.
//!
//! Time is always sample time (from `seq`·Ts), on the timeline [`TIMELINE`]; never wall time.

pub mod blueprint;
pub mod live;
pub mod web;

pub use rerun;

use rerun::{RecordingStream, Scalars, TimeColumn};

/// The timeline every series is logged on: sample time since the start of the run.
pub const TIMELINE: &str = "sample_time";

#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    #[error("rerun: {0}")]
    Rerun(String),
    /// Where the samples come from (the bus, a bridge) failed.
    #[error(transparent)]
    Source(#[from] eha_bridge::BridgeError),
    #[error("signal watcher: {0}")]
    Signals(std::io::Error),
}

pub(crate) fn rr<E: std::fmt::Display>(e: E) -> ViewerError {
    ViewerError::Rerun(e.to_string())
}

/// Sends one scalar series (values at sample times `t_s`, s) to `entity` in a single batch.
pub fn send_series(
    rec: &RecordingStream,
    entity: &str,
    t_s: &[f64],
    values: &[f64],
) -> Result<(), ViewerError> {
    let n = t_s.len().min(values.len());
    rec.send_columns(
        entity,
        [TimeColumn::new_duration_secs(
            TIMELINE,
            t_s[..n].iter().copied(),
        )],
        Scalars::update_fields()
            .with_scalars(values[..n].iter().copied())
            .columns_of_unit_batches()
            .map_err(rr)?,
    )
    .map_err(rr)
}

/// Names a series for the legend.
pub fn name_series(rec: &RecordingStream, entity: &str, name: &str) -> Result<(), ViewerError> {
    rec.log_static(entity, &rerun::SeriesLines::new().with_names([name]))
        .map_err(rr)
}

/// A recording that is written to `path` (`.rrd`).
pub fn save(
    application: &'static str,
    path: &std::path::Path,
) -> Result<RecordingStream, ViewerError> {
    rerun::RecordingStreamBuilder::new(application)
        .save(path)
        .map_err(rr)
}

/// The `rerun` viewer binary on PATH, if its version matches this SDK's major.minor (a
/// mismatched viewer cannot read the stream) and there is a display to open it on.
pub fn matching_viewer() -> Option<String> {
    let display = ["DISPLAY", "WAYLAND_DISPLAY"]
        .iter()
        .any(|v| std::env::var_os(v).is_some_and(|s| !s.is_empty()));
    if !display {
        return None;
    }
    let out = std::process::Command::new("rerun")
        .arg("--version")
        .stdin(std::process::Stdio::null())
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stdout);
    let sdk = rerun::build_info().version;
    let wanted = format!("{}.{}.", sdk.major, sdk.minor);
    text.split_whitespace()
        .find(|w| w.starts_with(&wanted))
        .map(|w| w.to_string())
}
