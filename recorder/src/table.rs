//! The log's table: one row per tick, one column per message field, named `topic.field`.
//! The columns come from the messages' own field lists ([`Message::FIELDS`]).

use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, UInt32Array, UInt64Array};
use arrow::buffer::NullBuffer;
use arrow::datatypes::{DataType, Field as ArrowField, Schema, SchemaRef};
use arrow::record_batch::RecordBatch;
use eha_rig::msg::{FieldKind, Message, column, gather};
use eha_rig::{
    CommandSample, SensorSample, StatusSample, TelemetrySample, TruthSample, TuningSample,
};

/// Everything recorded for one tick; `None` where a topic had no sample for it.
#[derive(Debug, Clone, Copy, Default)]
pub struct Row {
    pub seq: u64,
    pub sensor: Option<SensorSample>,
    pub command: Option<CommandSample>,
    pub telemetry: Option<TelemetrySample>,
    pub truth: Option<TruthSample>,
    pub status: Option<StatusSample>,
    pub tuning: Option<TuningSample>,
}

fn arrow_type(kind: FieldKind) -> DataType {
    match kind {
        FieldKind::U64 => DataType::UInt64,
        FieldKind::U32 => DataType::UInt32,
        FieldKind::F64 => DataType::Float64,
    }
}

fn fields_of<M: Message>(out: &mut Vec<ArrowField>) {
    for f in M::FIELDS {
        out.push(ArrowField::new(column::<M>(f), arrow_type(f.kind), true));
    }
}

/// The log schema: sensor, command, telemetry, truth, status, in that order.
pub fn schema() -> SchemaRef {
    let mut fields = Vec::new();
    fields_of::<SensorSample>(&mut fields);
    fields_of::<CommandSample>(&mut fields);
    fields_of::<TelemetrySample>(&mut fields);
    fields_of::<TruthSample>(&mut fields);
    fields_of::<StatusSample>(&mut fields);
    fields_of::<TuningSample>(&mut fields);
    Arc::new(Schema::new(fields))
}

/// The samples of one topic in a batch, and which rows have one.
struct Topic<M> {
    samples: Vec<M>,
    present: Vec<bool>,
}

impl<M: Message> Topic<M> {
    fn new(capacity: usize) -> Self {
        Self {
            samples: Vec::with_capacity(capacity),
            present: Vec::with_capacity(capacity),
        }
    }

    fn push(&mut self, sample: Option<&M>) {
        self.samples.push(sample.copied().unwrap_or_default());
        self.present.push(sample.is_some());
    }

    /// Appends one array per field (rows without a sample are null) and starts over.
    fn take_into(&mut self, arrays: &mut Vec<ArrayRef>) {
        let nulls = (!self.present.iter().all(|p| *p)).then(|| NullBuffer::from(&self.present[..]));
        for f in M::FIELDS {
            let array: ArrayRef = match f.kind {
                FieldKind::U64 => Arc::new(UInt64Array::new(
                    gather::<u64, M>(&self.samples, f).into(),
                    nulls.clone(),
                )),
                FieldKind::U32 => Arc::new(UInt32Array::new(
                    gather::<u32, M>(&self.samples, f).into(),
                    nulls.clone(),
                )),
                FieldKind::F64 => Arc::new(Float64Array::new(
                    gather::<f64, M>(&self.samples, f).into(),
                    nulls.clone(),
                )),
            };
            arrays.push(array);
        }
        self.samples.clear();
        self.present.clear();
    }
}

/// A batch of rows, kept as samples per topic and turned into columns when taken: a row costs
/// six copies, not a builder call per field (that was a third of the recorder's time).
pub struct Batch {
    schema: SchemaRef,
    sensor: Topic<SensorSample>,
    command: Topic<CommandSample>,
    telemetry: Topic<TelemetrySample>,
    truth: Topic<TruthSample>,
    status: Topic<StatusSample>,
    tuning: Topic<TuningSample>,
    rows: usize,
    capacity: usize,
}

impl Batch {
    pub fn new(capacity: usize) -> Self {
        Self {
            schema: schema(),
            sensor: Topic::new(capacity),
            command: Topic::new(capacity),
            telemetry: Topic::new(capacity),
            truth: Topic::new(capacity),
            status: Topic::new(capacity),
            tuning: Topic::new(capacity),
            rows: 0,
            capacity,
        }
    }

    pub fn schema(&self) -> SchemaRef {
        self.schema.clone()
    }

    pub fn len(&self) -> usize {
        self.rows
    }

    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    pub fn is_full(&self) -> bool {
        self.rows >= self.capacity
    }

    pub fn push(&mut self, row: &Row) {
        self.sensor.push(row.sensor.as_ref());
        self.command.push(row.command.as_ref());
        self.telemetry.push(row.telemetry.as_ref());
        self.truth.push(row.truth.as_ref());
        self.status.push(row.status.as_ref());
        self.tuning.push(row.tuning.as_ref());
        self.rows += 1;
    }

    /// The rows so far as one record batch, in the column order of [`schema`]; the batch starts
    /// over.
    pub fn take(&mut self) -> Result<RecordBatch, arrow::error::ArrowError> {
        let mut arrays = Vec::with_capacity(self.schema.fields().len());
        self.sensor.take_into(&mut arrays);
        self.command.take_into(&mut arrays);
        self.telemetry.take_into(&mut arrays);
        self.truth.take_into(&mut arrays);
        self.status.take_into(&mut arrays);
        self.tuning.take_into(&mut arrays);
        self.rows = 0;
        RecordBatch::try_new(self.schema.clone(), arrays)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::Array;

    #[test]
    fn a_row_fills_every_column() {
        let mut b = Batch::new(4);
        b.push(&Row {
            seq: 0,
            sensor: Some(SensorSample {
                seq: 0,
                x: 0.25,
                ..Default::default()
            }),
            command: Some(CommandSample::default()),
            ..Default::default()
        });
        b.push(&Row::default());
        let batch = b.take().unwrap();
        assert_eq!(batch.num_rows(), 2);
        let x = batch.column_by_name("sensor.x").unwrap();
        let x = x
            .as_any()
            .downcast_ref::<arrow::array::Float64Array>()
            .unwrap();
        assert_eq!(x.value(0), 0.25);
        assert!(x.is_null(1));
        assert!(batch.column_by_name("telemetry.e").unwrap().is_null(0));
        assert!(batch.column_by_name("status.rtt_p99_ns").is_some());
    }
}
