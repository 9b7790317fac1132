//! `eha-log`: the run log's format, apart from the recorder that writes it, so that what reads
//! logs (friction identification, the study, replay, export) depends on this alone.
//!
//! - [`table`]: one row per tick, one column per message field (`topic.field`), gathered from
//!   per-topic lanes into Parquet row groups;
//! - [`files`]: `log-NNNNN.parquet` files, rotated by size, read back whole or by column, and
//!   exported as CSV;
//! - [`mcap`]: the run as MCAP (JSON messages with JSON Schemas, for Foxglove);
//! - [`sidecar`]: `run.toml` beside the logs (the rig file, versions, layouts, start time).

pub mod files;
pub mod mcap;
pub mod sidecar;
pub mod table;

pub use files::*;
