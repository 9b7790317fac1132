//! The log's table: one row per tick, one column per message field, named `topic.field`, and
//! one per channel of the controller's own, `telemetry.<name>`. The columns come from the
//! messages' own field lists ([`Message::FIELDS`]) and the controller's declaration.

use std::io::Write;
use std::ops::Range;
use std::sync::Arc;

use arrow::datatypes::{DataType, Field as ArrowField, Schema, SchemaRef};
use eha_msg::{
    ChannelSample, CommandSample, SensorSample, StatusSample, TelemetrySample, TruthSample,
    TuningSample,
};
use eha_msg::{Field, FieldKind, Message, Payload, Scalar, column, gather};
use parquet::data_type::{DataType as ParquetType, DoubleType, Int32Type, Int64Type};
use parquet::errors::{ParquetError, Result as ParquetResult};
use parquet::file::writer::SerializedRowGroupWriter;

fn arrow_type(kind: FieldKind) -> DataType {
    match kind {
        FieldKind::U64 => DataType::UInt64,
        FieldKind::U32 => DataType::UInt32,
        FieldKind::F64 => DataType::Float64,
    }
}

/// What is done topic by topic, in the log's column order ([`for_each_topic`]).
trait EachTopic {
    type Error;
    fn topic<M: Logged>(&mut self) -> Result<(), Self::Error>;
}

/// The controller's own channels, `(name, unit)` in their declared order
/// ([`eha_msg::ChannelNames`]); none for a controller without.
pub type Channels = [(String, String)];

/// The fields of `M` that are columns of the log: all, or of the channels the first `count`
/// values (their `seq` is the row's).
fn logged_fields<M: Logged>(count: usize) -> &'static [Field] {
    if M::BIT == ChannelSample::BIT {
        &M::FIELDS[1..1 + count.min(eha_msg::CHANNELS)]
    } else {
        M::FIELDS
    }
}

/// The log schema: sensor, command, telemetry, the controller's own channels, truth, status,
/// tuning, in that order. A column's unit is in its metadata (`unit`).
pub fn schema(channels: &Channels) -> SchemaRef {
    struct Fields<'c>(Vec<ArrowField>, &'c Channels);
    impl EachTopic for Fields<'_> {
        type Error = std::convert::Infallible;
        fn topic<M: Logged>(&mut self) -> Result<(), Self::Error> {
            for (k, f) in logged_fields::<M>(self.1.len()).iter().enumerate() {
                let (name, unit) = if M::BIT == ChannelSample::BIT {
                    let (n, u) = &self.1[k];
                    (format!("{}.{n}", TelemetrySample::TOPIC), u.as_str())
                } else {
                    (column::<M>(f), f.unit)
                };
                let field = ArrowField::new(name, arrow_type(f.kind), true);
                self.0.push(if unit.is_empty() {
                    field
                } else {
                    field.with_metadata([("unit".to_string(), unit.to_string())].into())
                });
            }
            Ok(())
        }
    }
    let mut fields = Fields(Vec::new(), channels);
    let Ok(()) = for_each_topic(&mut fields);
    Arc::new(Schema::new(fields.0))
}

/// A topic of the log: its bit in [`Lanes::has`] and its lane.
pub trait Logged: Message {
    const BIT: u8;
    fn lane(lanes: &Lanes) -> &[Self];
    fn lane_mut(lanes: &mut Lanes) -> &mut [Self];
}

/// The topics in the log's column order, each with its lane and bit; the schema and the
/// writing of a row group both follow this one list.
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

        fn for_each_topic<V: EachTopic>(v: &mut V) -> Result<(), V::Error> {
            $(v.topic::<$m>()?;)*
            Ok(())
        }
    };
}

logged! {
    SensorSample => sensor, 1;
    CommandSample => command, 2;
    TelemetrySample => telemetry, 4;
    ChannelSample => channels, 64;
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
    sensor: Vec<SensorSample>,
    command: Vec<CommandSample>,
    telemetry: Vec<TelemetrySample>,
    channels: Vec<ChannelSample>,
    truth: Vec<TruthSample>,
    status: Vec<StatusSample>,
    tuning: Vec<TuningSample>,
    has: Vec<u8>,
}

/// The buffers a row group's columns pass through, kept from one row group to the next.
#[derive(Default)]
pub struct ColumnBuffers {
    kept: Vec<usize>,
    present: Vec<usize>,
    def_levels: Vec<i16>,
    u64s: Vec<u64>,
    u32s: Vec<u32>,
    i64s: Vec<i64>,
    i32s: Vec<i32>,
    f64s: Vec<f64>,
}

impl Lanes {
    pub fn new(slots: usize) -> Self {
        Self {
            sensor: vec![Default::default(); slots],
            command: vec![Default::default(); slots],
            telemetry: vec![Default::default(); slots],
            channels: vec![Default::default(); slots],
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

    /// Writes the rows of `slots` into `group`, one column chunk per field in the column order
    /// of [`schema`] with `channels` channels, without the slots that `keep` leaves out (a tick no sample came for, or
    /// before the log's start); returns the rows written. The columns go from the lanes
    /// straight into Parquet's column writers: no Arrow arrays, null masks or filtered copies
    /// are built on the way (they were a tenth of the writer's CPU).
    pub fn write_columns<W: Write + Send>(
        &self,
        slots: Range<usize>,
        keep: &[bool],
        channels: usize,
        bufs: &mut ColumnBuffers,
        group: &mut SerializedRowGroupWriter<'_, W>,
    ) -> ParquetResult<usize> {
        bufs.kept.clear();
        bufs.kept
            .extend(slots.zip(keep).filter(|(_, k)| **k).map(|(slot, _)| slot));
        let rows = bufs.kept.len();
        for_each_topic(&mut Columns {
            lanes: self,
            channels,
            bufs,
            group,
        })?;
        Ok(rows)
    }
}

/// A row group's columns being written from the lanes, topic by topic.
struct Columns<'a, 'g, W: Write + Send> {
    lanes: &'a Lanes,
    channels: usize,
    bufs: &'a mut ColumnBuffers,
    group: &'a mut SerializedRowGroupWriter<'g, W>,
}

impl<W: Write + Send> EachTopic for Columns<'_, '_, W> {
    type Error = ParquetError;

    /// One column chunk per field of `M` over the kept slots: a definition level per row (1:
    /// the slot has `M`, 0: null) and the values of the slots that have it.
    fn topic<M: Logged>(&mut self) -> ParquetResult<()> {
        let Self {
            lanes,
            channels,
            bufs,
            group,
        } = self;
        bufs.def_levels.clear();
        bufs.present.clear();
        for &slot in &bufs.kept {
            let has = lanes.has[slot] & M::BIT != 0;
            bufs.def_levels.push(has as i16);
            if has {
                bufs.present.push(slot);
            }
        }
        let lane = M::lane(lanes);
        for f in logged_fields::<M>(*channels) {
            let present = bufs.present.iter().map(|&slot| &lane[slot]);
            let def = bufs.def_levels.as_slice();
            match f.kind {
                FieldKind::U64 => {
                    // Parquet stores an unsigned 64-bit column as INT64 bits.
                    let values =
                        gather_as(present, f, &mut bufs.u64s, &mut bufs.i64s, |v| v as i64);
                    write_column::<Int64Type, W>(group, values, def)?
                }
                FieldKind::U32 => {
                    let values =
                        gather_as(present, f, &mut bufs.u32s, &mut bufs.i32s, |v| v as i32);
                    write_column::<Int32Type, W>(group, values, def)?
                }
                FieldKind::F64 => {
                    bufs.f64s.clear();
                    gather(present, f, &mut bufs.f64s);
                    write_column::<DoubleType, W>(group, &bufs.f64s, def)?
                }
            }
        }
        Ok(())
    }
}

/// Field `f` of the samples, as the physical type Parquet stores it.
fn gather_as<'a, 'b, M: Message + 'a, T: Scalar, P>(
    samples: impl Iterator<Item = &'a M>,
    f: &Field,
    natural: &mut Vec<T>,
    stored: &'b mut Vec<P>,
    to: impl Fn(T) -> P,
) -> &'b [P] {
    natural.clear();
    gather(samples, f, natural);
    stored.clear();
    stored.extend(natural.iter().map(|v| to(*v)));
    stored
}

fn write_column<P: ParquetType, W: Write + Send>(
    group: &mut SerializedRowGroupWriter<'_, W>,
    values: &[P::T],
    def_levels: &[i16],
) -> ParquetResult<()> {
    let mut column = group
        .next_column()?
        .ok_or_else(|| ParquetError::General("the log's schema has fewer columns".into()))?;
    column
        .typed::<P>()
        .write_batch(values, Some(def_levels), None)?;
    column.close()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::files::{RotatingWriter, column_f64, column_u32, column_u64, read_log};

    /// The lanes read back from their file as the Arrow schema says: a kept slot's topics in
    /// their columns, nulls where a topic did not come, the slots `keep` leaves out absent.
    #[test]
    fn a_slot_fills_every_column_and_keep_leaves_slots_out() {
        let dir = std::env::temp_dir().join(format!("eha-table-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut l = Lanes::new(4);
        let sensor = |seq, x| SensorSample {
            seq,
            x,
            flags: 3,
            ..Default::default()
        };
        l.put(0, sensor(0, 0.25));
        l.put(
            0,
            CommandSample {
                seq: 0,
                i_v: -0.01,
                ..Default::default()
            },
        );
        l.put(1, sensor(1, 9.0));
        l.put(2, sensor(u64::MAX, 0.5));
        l.put(
            2,
            StatusSample {
                rtt_p99_ns: 7,
                ..Default::default()
            },
        );
        let mut c = ChannelSample {
            seq: 0,
            ..Default::default()
        };
        c.values_mut()[..3].copy_from_slice(&[1.5, -2.0, 99.0]);
        l.put(0, c);
        let channels = [
            ("u_ff".to_string(), "A".to_string()),
            ("k".into(), "".into()),
        ];
        let schema = schema(&channels);
        let mut w = RotatingWriter::new(&dir, schema.clone(), 1 << 30, 1 << 30).unwrap();
        let mut bufs = ColumnBuffers::default();
        w.write_group(|g| {
            l.write_columns(0..3, &[true, false, true], channels.len(), &mut bufs, g)
        })
        .unwrap();
        w.close().unwrap();
        let batches = read_log(&dir).unwrap();
        let at = "test";
        assert_eq!(batches[0].schema(), schema);
        // The channels declared are columns after the telemetry, with their units; the
        // third value has no column.
        assert_eq!(column_f64(&batches, "telemetry.u_ff", at).unwrap()[0], 1.5);
        let k = column_f64(&batches, "telemetry.k", at).unwrap();
        assert!(k[0] == -2.0 && k[1].is_nan());
        let unit = schema
            .field_with_name("telemetry.u_ff")
            .unwrap()
            .metadata()
            .get("unit");
        assert_eq!(unit.map(String::as_str), Some("A"));
        let names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
        let at_k = names.iter().position(|n| *n == "telemetry.k").unwrap();
        assert_eq!(
            names[at_k - 2..at_k + 2],
            [
                "telemetry.compute_ns",
                "telemetry.u_ff",
                "telemetry.k",
                "truth.seq"
            ]
        );
        assert_eq!(column_f64(&batches, "sensor.x", at).unwrap(), [0.25, 0.5]);
        assert_eq!(
            column_u64(&batches, "sensor.seq", at).unwrap(),
            [Some(0), Some(u64::MAX)]
        );
        assert_eq!(
            column_u32(&batches, "sensor.flags", at).unwrap(),
            [Some(3), Some(3)]
        );
        let i_v = column_f64(&batches, "command.i_v", at).unwrap();
        assert!(i_v[0] == -0.01 && i_v[1].is_nan());
        assert!(column_f64(&batches, "telemetry.e", at).unwrap()[0].is_nan());
        assert_eq!(
            column_u64(&batches, "status.rtt_p99_ns", at).unwrap(),
            [None, Some(7)]
        );
        let row = l.row(0, 0);
        assert!(row.sensor.is_some() && row.command.is_some() && row.telemetry.is_none());
        l.clear(0..3);
        assert_eq!(l.has(0) | l.has(2), 0);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
