//! A run as MCAP (`eha log export --mcap`): one channel per topic of the log, JSON messages
//! described by a JSON Schema (which Foxglove decodes without a plugin), each row's message
//! logged at the row's `sensor.t_ns`, and the run's sidecar (`run.toml`: rig file, versions,
//! layouts) as MCAP metadata.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use arrow::array::{Array, ArrayRef, AsArray, RecordBatch};
use arrow::datatypes::{
    DataType, Float32Type, Float64Type, Int32Type, Int64Type, UInt8Type, UInt16Type, UInt32Type,
    UInt64Type,
};

use crate::{LogError, read_log};

/// What an export wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct McapReport {
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    pub rows: u64,
}

/// The column that gives each row's log time, ns.
pub const LOG_TIME: &str = "sensor.t_ns";

/// One topic's columns: its name and, per field, (field name, column index).
struct Topic {
    name: String,
    fields: Vec<(String, usize)>,
    channel: u16,
}

fn mcap_error(out: &Path) -> impl Fn(mcap::McapError) -> LogError + '_ {
    move |e| LogError::Io {
        path: out.display().to_string(),
        source: std::io::Error::other(e.to_string()),
    }
}

/// Writes the run in `log` (a run folder or one log file) to `out` as MCAP.
pub fn export_mcap(log: &Path, out: &Path) -> Result<McapReport, LogError> {
    let batches = read_log(log)?;
    let Some(first) = batches.first() else {
        return Err(LogError::Empty(log.display().to_string()));
    };
    let schema = first.schema();
    let time = schema
        .index_of(LOG_TIME)
        .map_err(|_| LogError::MissingColumn {
            path: log.display().to_string(),
            column: LOG_TIME.into(),
        })?;
    let file = File::create(out).map_err(|source| LogError::Io {
        path: out.display().to_string(),
        source,
    })?;
    let fail = mcap_error(out);
    let mut w = mcap::WriteOptions::new()
        .profile("")
        .library(concat!("eha-rig ", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::new(file))
        .map_err(&fail)?;
    let topics = declare(&mut w, first, &fail)?;
    for (name, meta) in sidecar_metadata(log) {
        w.write_metadata(&mcap::records::Metadata {
            name,
            metadata: meta,
        })
        .map_err(&fail)?;
    }
    let mut report = McapReport {
        messages: BTreeMap::new(),
        rows: 0,
    };
    let mut text = String::new();
    for b in &batches {
        let t_ns = b.column(time).as_primitive::<UInt64Type>();
        for row in 0..b.num_rows() {
            let log_time = t_ns.value(row);
            for t in &topics {
                text.clear();
                if !message(&mut text, b, &t.fields, row) {
                    continue;
                }
                let count = report.messages.entry(t.name.clone()).or_insert(0);
                let header = mcap::records::MessageHeader {
                    channel_id: t.channel,
                    sequence: *count as u32,
                    log_time,
                    publish_time: log_time,
                };
                w.write_to_known_channel(&header, text.as_bytes())
                    .map_err(&fail)?;
                *count += 1;
            }
        }
        report.rows += b.num_rows() as u64;
    }
    w.finish().map_err(&fail)?;
    Ok(report)
}

type Out = mcap::Writer<BufWriter<File>>;

/// A schema and a channel of each topic of the log.
fn declare(
    w: &mut Out,
    first: &RecordBatch,
    fail: &impl Fn(mcap::McapError) -> LogError,
) -> Result<Vec<Topic>, LogError> {
    let mut topics = topics(first);
    for t in &mut topics {
        let json_schema = json_schema(&t.name, &t.fields, first);
        let id = w
            .add_schema(
                &format!("eha.{}", t.name),
                "jsonschema",
                json_schema.as_bytes(),
            )
            .map_err(fail)?;
        t.channel = w
            .add_channel(id, &t.name, "json", &BTreeMap::new())
            .map_err(fail)?;
    }
    Ok(topics)
}

/// The log's columns grouped by topic (`topic.field`), in the order of the log.
fn topics(b: &RecordBatch) -> Vec<Topic> {
    let mut out: Vec<Topic> = Vec::new();
    for (k, f) in b.schema().fields().iter().enumerate() {
        let Some((topic, field)) = f.name().split_once('.') else {
            continue;
        };
        match out.iter_mut().find(|t| t.name == topic) {
            Some(t) => t.fields.push((field.to_string(), k)),
            None => out.push(Topic {
                name: topic.to_string(),
                fields: vec![(field.to_string(), k)],
                channel: 0,
            }),
        }
    }
    out
}

fn json_type(t: &DataType) -> &'static str {
    match t {
        DataType::Float32 | DataType::Float64 => "number",
        DataType::Boolean => "boolean",
        _ => "integer",
    }
}

/// A JSON Schema of one topic's message: each field with its JSON type and, from the log's
/// column metadata, its unit.
fn json_schema(topic: &str, fields: &[(String, usize)], b: &RecordBatch) -> String {
    let schema = b.schema();
    let mut props = String::new();
    for (k, (name, col)) in fields.iter().enumerate() {
        let f = schema.field(*col);
        let unit = f.metadata().get("unit").map(String::as_str).unwrap_or("");
        let _ = write!(
            props,
            "{}\"{name}\":{{\"type\":[\"{}\",\"null\"],\"description\":\"{}\"}}",
            if k > 0 { "," } else { "" },
            json_type(f.data_type()),
            json_escape(&format!(
                "{topic}.{name}{}",
                if unit.is_empty() {
                    String::new()
                } else {
                    format!(", {unit}")
                }
            ))
        );
    }
    format!(
        "{{\"$schema\":\"https://json-schema.org/draft/2020-12/schema\",\"title\":\"eha.{topic}\",\"type\":\"object\",\"properties\":{{{props}}}}}"
    )
}

fn json_escape(s: &str) -> String {
    s.replace('\\', "\\\\").replace('"', "\\\"")
}

/// Writes row `row` of the fields as a JSON object into `out`; false when every field of it
/// is null (the topic has no sample at this tick).
fn message(out: &mut String, b: &RecordBatch, fields: &[(String, usize)], row: usize) -> bool {
    let mut any = false;
    out.push('{');
    for (k, (name, col)) in fields.iter().enumerate() {
        let column = b.column(*col);
        if k > 0 {
            out.push(',');
        }
        let _ = write!(out, "\"{name}\":");
        if column.is_null(row) {
            out.push_str("null");
        } else {
            any = true;
            value(out, column, row);
        }
    }
    out.push('}');
    any
}

/// One value as JSON: a float with the shortest digits that read back the same (`null` for
/// a non-finite one, which JSON cannot hold).
fn value(out: &mut String, c: &ArrayRef, row: usize) {
    let float = |out: &mut String, v: f64| {
        if v.is_finite() {
            let _ = write!(out, "{v:?}");
        } else {
            out.push_str("null");
        }
    };
    let _ = match c.data_type() {
        DataType::Float64 => {
            float(out, c.as_primitive::<Float64Type>().value(row));
            Ok(())
        }
        DataType::Float32 => {
            float(out, c.as_primitive::<Float32Type>().value(row) as f64);
            Ok(())
        }
        DataType::UInt64 => write!(out, "{}", c.as_primitive::<UInt64Type>().value(row)),
        DataType::UInt32 => write!(out, "{}", c.as_primitive::<UInt32Type>().value(row)),
        DataType::UInt16 => write!(out, "{}", c.as_primitive::<UInt16Type>().value(row)),
        DataType::UInt8 => write!(out, "{}", c.as_primitive::<UInt8Type>().value(row)),
        DataType::Int64 => write!(out, "{}", c.as_primitive::<Int64Type>().value(row)),
        DataType::Int32 => write!(out, "{}", c.as_primitive::<Int32Type>().value(row)),
        DataType::Boolean => write!(out, "{}", c.as_boolean().value(row)),
        _ => {
            out.push_str("null");
            Ok(())
        }
    };
}

/// The sidecar beside `log` (run.toml) as MCAP metadata: `run` (start time, versions, layouts,
/// one key per leaf) and `rig` (the resolved rig file's TOML). None without a sidecar.
fn sidecar_metadata(log: &Path) -> Vec<(String, BTreeMap<String, String>)> {
    let dir = if log.is_dir() {
        log
    } else {
        log.parent().unwrap_or(Path::new("."))
    };
    let Ok(text) = std::fs::read_to_string(dir.join("run.toml")) else {
        return Vec::new();
    };
    let Ok(doc) = toml::from_str::<toml::Table>(&text) else {
        return Vec::new();
    };
    let mut run = BTreeMap::new();
    if let Some(toml::Value::Table(t)) = doc.get("run") {
        leaves("", t, &mut run);
    }
    let mut rig = BTreeMap::new();
    if let Some(toml::Value::Table(t)) = doc.get("rig") {
        rig.insert("toml".to_string(), toml::to_string(t).unwrap_or_default());
    }
    vec![("run".into(), run), ("rig".into(), rig)]
}

fn leaves(prefix: &str, t: &toml::Table, out: &mut BTreeMap<String, String>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(t) => leaves(&key, t, out),
            toml::Value::String(s) => {
                out.insert(key, s.clone());
            }
            v => {
                out.insert(key, v.to_string());
            }
        }
    }
}
