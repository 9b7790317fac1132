//! The log's table: one row per tick, one column per message field, named `topic.field`.
//! The columns come from the messages' own field lists ([`Message::FIELDS`]).

use std::ops::Range;
use std::sync::Arc;

use arrow::array::{ArrayRef, BooleanArray, Float64Array, UInt32Array, UInt64Array};
use arrow::buffer::NullBuffer;
use arrow::datatypes::{DataType, Field as ArrowField, Schema, SchemaRef};
use arrow::record_batch::RecordBatch;
use eha_rig::msg::{FieldKind, Message, column, gather};
use eha_rig::{
    CommandSample, SensorSample, StatusSample, TelemetrySample, TruthSample, TuningSample,
};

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

/// The log schema: sensor, command, telemetry, truth, status, tuning, in that order.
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

/// A topic of the log: its bit in [`Lanes::has`] and its lane.
pub trait Logged: Message {
    const BIT: u8;
    fn lane(lanes: &Lanes) -> &[Self];
    fn lane_mut(lanes: &mut Lanes) -> &mut [Self];
}

macro_rules! logged {
    ($($m:ty => $lane:ident, $bit:expr;)*) => {
        $(impl Logged for $m {
            const BIT: u8 = $bit;
            fn lane(lanes: &Lanes) -> &[Self] {
                &lanes.$lane
            }
            fn lane_mut(lanes: &mut Lanes) -> &mut [Self] {
                &mut lanes.$lane
            }
        })*
    };
}

logged! {
    SensorSample => sensor, 1;
    CommandSample => command, 2;
    TelemetrySample => telemetry, 4;
    TruthSample => truth, 8;
    StatusSample => status, 16;
    TuningSample => tuning, 32;
}

/// One tick's samples as they lie in [`Lanes`].
#[derive(Debug, Clone, Copy)]
pub struct RowView<'a> {
    pub seq: u64,
    /// The [`Logged::BIT`]s of the topics the row has.
    pub has: u8,
    pub sensor: Option<&'a SensorSample>,
    pub command: Option<&'a CommandSample>,
    pub telemetry: Option<&'a TelemetrySample>,
    pub truth: Option<&'a TruthSample>,
}

/// The join's ring: per slot (a tick), each topic's sample and which topics came. Rows are
/// written from here, a column gathered from a lane in one pass: a sample is copied once,
/// from its block into its lane, and no row is assembled (assembling rows and copying them
/// into a batch was a quarter of the recorder's time).
pub struct Lanes {
    schema: SchemaRef,
    sensor: Vec<SensorSample>,
    command: Vec<CommandSample>,
    telemetry: Vec<TelemetrySample>,
    truth: Vec<TruthSample>,
    status: Vec<StatusSample>,
    tuning: Vec<TuningSample>,
    has: Vec<u8>,
}

impl Lanes {
    pub fn new(slots: usize) -> Self {
        Self {
            schema: schema(),
            sensor: vec![Default::default(); slots],
            command: vec![Default::default(); slots],
            telemetry: vec![Default::default(); slots],
            truth: vec![Default::default(); slots],
            status: vec![Default::default(); slots],
            tuning: vec![Default::default(); slots],
            has: vec![0; slots],
        }
    }

    pub fn put<M: Logged>(&mut self, slot: usize, sample: M) {
        M::lane_mut(self)[slot] = sample;
        self.has[slot] |= M::BIT;
    }

    /// The topics slot `slot` has ([`Logged::BIT`]s; 0: none).
    pub fn has(&self, slot: usize) -> u8 {
        self.has[slot]
    }

    pub fn clear(&mut self, slots: Range<usize>) {
        self.has[slots].fill(0);
    }

    pub fn row(&self, slot: usize, seq: u64) -> RowView<'_> {
        let has = self.has[slot];
        fn get<M: Logged>(l: &Lanes, has: u8, slot: usize) -> Option<&M> {
            (has & M::BIT != 0).then(|| &M::lane(l)[slot])
        }
        RowView {
            seq,
            has,
            sensor: get(self, has, slot),
            command: get(self, has, slot),
            telemetry: get(self, has, slot),
            truth: get(self, has, slot),
        }
    }

    /// The rows of `slots` as one record batch in the column order of [`schema`], without the
    /// slots that `keep` leaves out (a tick no sample came for, or before the log's start).
    pub fn take(
        &self,
        slots: Range<usize>,
        keep: &[bool],
    ) -> Result<RecordBatch, arrow::error::ArrowError> {
        let mut arrays = Vec::with_capacity(self.schema.fields().len());
        self.columns::<SensorSample>(slots.clone(), &mut arrays);
        self.columns::<CommandSample>(slots.clone(), &mut arrays);
        self.columns::<TelemetrySample>(slots.clone(), &mut arrays);
        self.columns::<TruthSample>(slots.clone(), &mut arrays);
        self.columns::<StatusSample>(slots.clone(), &mut arrays);
        self.columns::<TuningSample>(slots, &mut arrays);
        let batch = RecordBatch::try_new(self.schema.clone(), arrays)?;
        if keep.iter().all(|k| *k) {
            Ok(batch)
        } else {
            arrow::compute::filter_record_batch(&batch, &BooleanArray::from(keep.to_vec()))
        }
    }

    /// Appends one array per field of `M` over `slots` (null where the slot lacks `M`).
    fn columns<M: Logged>(&self, slots: Range<usize>, arrays: &mut Vec<ArrayRef>) {
        let has = &self.has[slots.clone()];
        let nulls = (!has.iter().all(|h| h & M::BIT != 0))
            .then(|| NullBuffer::from_iter(has.iter().map(|h| h & M::BIT != 0)));
        let samples = &M::lane(self)[slots];
        for f in M::FIELDS {
            let array: ArrayRef = match f.kind {
                FieldKind::U64 => Arc::new(UInt64Array::new(
                    gather::<u64, M>(samples, f).into(),
                    nulls.clone(),
                )),
                FieldKind::U32 => Arc::new(UInt32Array::new(
                    gather::<u32, M>(samples, f).into(),
                    nulls.clone(),
                )),
                FieldKind::F64 => Arc::new(Float64Array::new(
                    gather::<f64, M>(samples, f).into(),
                    nulls.clone(),
                )),
            };
            arrays.push(array);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::Array;

    #[test]
    fn a_slot_fills_every_column_and_keep_leaves_slots_out() {
        let mut l = Lanes::new(4);
        l.put(
            0,
            SensorSample {
                seq: 0,
                x: 0.25,
                ..Default::default()
            },
        );
        l.put(0, CommandSample::default());
        l.put(
            2,
            SensorSample {
                seq: 2,
                x: 0.5,
                ..Default::default()
            },
        );
        let batch = l.take(0..3, &[true, false, true]).unwrap();
        assert_eq!(batch.num_rows(), 2);
        let x = batch.column_by_name("sensor.x").unwrap();
        let x = x.as_any().downcast_ref::<Float64Array>().unwrap();
        assert_eq!((x.value(0), x.value(1)), (0.25, 0.5));
        let i_v = batch.column_by_name("command.i_v").unwrap();
        assert!(i_v.is_valid(0) && i_v.is_null(1));
        assert!(batch.column_by_name("telemetry.e").unwrap().is_null(0));
        assert!(batch.column_by_name("status.rtt_p99_ns").is_some());
        let row = l.row(0, 0);
        assert!(row.sensor.is_some() && row.command.is_some() && row.telemetry.is_none());
        l.clear(0..3);
        assert_eq!(l.has(0) | l.has(2), 0);
    }
}
