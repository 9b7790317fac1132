//! The log's table: one row per tick, one column per message field, named `topic.field`.
//! The columns come from the messages' own field lists ([`Message::FIELDS`]).

use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Builder, UInt32Builder, UInt64Builder};
use arrow::datatypes::{DataType, Field as ArrowField, Schema, SchemaRef};
use arrow::record_batch::RecordBatch;
use eha_rig::msg::{FieldKind, Message, Value, column};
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

enum Builder {
    U64(UInt64Builder),
    U32(UInt32Builder),
    F64(Float64Builder),
}

impl Builder {
    fn new(kind: FieldKind, capacity: usize) -> Self {
        match kind {
            FieldKind::U64 => Builder::U64(UInt64Builder::with_capacity(capacity)),
            FieldKind::U32 => Builder::U32(UInt32Builder::with_capacity(capacity)),
            FieldKind::F64 => Builder::F64(Float64Builder::with_capacity(capacity)),
        }
    }

    fn push(&mut self, v: Value) {
        match (self, v) {
            (Builder::U64(b), Value::U64(x)) => b.append_value(x),
            (Builder::U32(b), Value::U32(x)) => b.append_value(x),
            (Builder::F64(b), Value::F64(x)) => b.append_value(x),
            // The field lists and values come from the same macro; kinds always agree.
            (b, _) => b.push_null(),
        }
    }

    fn push_null(&mut self) {
        match self {
            Builder::U64(b) => b.append_null(),
            Builder::U32(b) => b.append_null(),
            Builder::F64(b) => b.append_null(),
        }
    }

    fn finish(&mut self) -> ArrayRef {
        match self {
            Builder::U64(b) => Arc::new(b.finish()),
            Builder::U32(b) => Arc::new(b.finish()),
            Builder::F64(b) => Arc::new(b.finish()),
        }
    }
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

/// Column builders for a batch of rows.
pub struct Batch {
    schema: SchemaRef,
    columns: Vec<Builder>,
    rows: usize,
    capacity: usize,
}

impl Batch {
    pub fn new(capacity: usize) -> Self {
        let schema = schema();
        let mut columns = Vec::with_capacity(schema.fields().len());
        let mut add = |fields: &[eha_rig::msg::Field]| {
            for f in fields {
                columns.push(Builder::new(f.kind, capacity));
            }
        };
        add(SensorSample::FIELDS);
        add(CommandSample::FIELDS);
        add(TelemetrySample::FIELDS);
        add(TruthSample::FIELDS);
        add(StatusSample::FIELDS);
        add(TuningSample::FIELDS);
        Self {
            schema,
            columns,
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
        let mut k = 0;
        push_topic(&mut self.columns, &mut k, row.sensor.as_ref());
        push_topic(&mut self.columns, &mut k, row.command.as_ref());
        push_topic(&mut self.columns, &mut k, row.telemetry.as_ref());
        push_topic(&mut self.columns, &mut k, row.truth.as_ref());
        push_topic(&mut self.columns, &mut k, row.status.as_ref());
        push_topic(&mut self.columns, &mut k, row.tuning.as_ref());
        self.rows += 1;
    }

    /// The rows so far as one record batch; the builders start over.
    pub fn take(&mut self) -> Result<RecordBatch, arrow::error::ArrowError> {
        let arrays: Vec<ArrayRef> = self.columns.iter_mut().map(Builder::finish).collect();
        self.rows = 0;
        RecordBatch::try_new(self.schema.clone(), arrays)
    }
}

fn push_topic<M: Message>(columns: &mut [Builder], k: &mut usize, sample: Option<&M>) {
    match sample {
        Some(s) => {
            let mut i = *k;
            s.visit(&mut |v| {
                columns[i].push(v);
                i += 1;
            });
        }
        None => {
            for c in &mut columns[*k..*k + M::FIELDS.len()] {
                c.push_null();
            }
        }
    }
    *k += M::FIELDS.len();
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
