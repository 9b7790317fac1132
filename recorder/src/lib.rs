//! `eha-recorder`: subscribes to every topic of a rig (the per-tick ones as the blocks their
//! publishers keep for the log, [`eha_msg::Block`]), joins the samples of one tick into
//! one row by `seq`, and writes Parquet logs (one column per field, `topic.field`).
//!
//! It is a subscriber with bounded queues: it can fall behind or die without ever slowing the
//! loop. What it could not record is counted, not hidden: `seq_gaps` (ticks with no row) and,
//! per topic, rows that lack that topic's sample.

use std::ops::Range;
use std::path::PathBuf;

use eha_config::RigFile;
use std::time::Duration;

use eha_bus::shutdown::Shutdown;
use eha_bus::{Bus, BusError};
use eha_msg::{ChannelNames, ChannelSample, sensor_flags};
use eha_msg::{CommandSample, SensorSample, TelemetrySample, TruthSample};

use eha_bridge::source::{BusSource, Sample, Source};
use serde::{Deserialize, Serialize};

use eha_log::table::{self, Lanes, Logged, RowView};
use eha_log::{LogError, files as log};

/// Rows are written in `seq` order; a row waits at most this many ticks behind the newest
/// sensor sample for its other topics before it is written as it is.
const JOIN_WINDOW: u64 = 8192;
/// The join's slots: the rows waiting to join and a batch being gathered.
const RING: usize = 16_384;
const _: () = assert!(RING >= 2 * eha_config::MAX_BATCH_ROWS && RING as u64 > JOIN_WINDOW);

#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Log(#[from] LogError),
    #[error(transparent)]
    Source(#[from] eha_bridge::BridgeError),
}

/// What a recording holds; the stage writes it as `recorder.json`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct RecorderReport {
    pub rows: u64,
    pub first_seq: Option<u64>,
    pub last_seq: Option<u64>,
    /// Ticks between the first and the last row for which no row exists.
    pub seq_gaps: u64,
    /// Rows without a sample of that topic (a missed command, a dropped sample).
    pub missing_command: u64,
    pub missing_telemetry: u64,
    pub missing_truth: u64,
    /// The controller's own channels the log has as `telemetry.<name>` columns.
    #[serde(default)]
    pub channels: Vec<String>,
    pub files: Vec<String>,
    pub bytes: u64,
    /// Rows in which the station closed the loop (not in its safe state) and the controller's
    /// telemetry came: what the error statistics below are over (none: they are not known).
    #[serde(default)]
    pub closed_rows: u64,
    /// Running statistics of `telemetry.e` (m) and `command.i_v` (A) over the rows in which
    /// the station closed the loop.
    pub peak_error_m: f64,
    pub rms_error_m: f64,
    pub peak_current_a: f64,
    /// CPU time of the recorder process, s.
    pub cpu_s: f64,
    /// Why the log stopped being written (a full disk), if it did; rows after that are
    /// counted in `rows_not_written`, not in `rows`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fault: Option<String>,
    #[serde(default)]
    pub rows_not_written: u64,
    /// The file that was open at the fault: without its footer it was unreadable, and it was
    /// removed to free space for the run's reports.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub partial_file: Option<String>,
}

/// Joins samples of one tick in the slots of [`Lanes`]; hands rows on in `seq` order, and the
/// columns of each batch of them.
struct Joiner {
    lanes: Lanes,
    /// The lowest `seq` not yet emitted.
    next: Option<u64>,
    /// The first `seq` of the batch: the rows from here to `next` are emitted, not yet
    /// written, and hold their slots.
    first: u64,
    /// For each tick of the batch: whether it is a row of the log.
    keep: Vec<bool>,
    batch_rows: usize,
    /// The highest `seq` seen on any topic, and on `sensor`.
    newest: u64,
    newest_sensor: u64,
    /// The topics that come in blocks ([`BLOCK_TOPICS`]) this recorder has had.
    seen: u8,
    /// Whether the log has started ([`Joiner::starts_log`]).
    started: bool,
}

/// Where the joiner's rows go.
trait Out {
    /// A row of the log, in `seq` order.
    fn row(&mut self, row: &RowView);
    /// The rows `keep` selects from `slots` of `lanes`, as one batch.
    fn batch(&mut self, lanes: &Lanes, slots: Range<usize>, keep: &[bool]);
}

/// The topics that come in blocks, by [`Logged::BIT`].
const BLOCK_TOPICS: u8 = SensorSample::BIT
    | CommandSample::BIT
    | TelemetrySample::BIT
    | ChannelSample::BIT
    | TruthSample::BIT;
/// What a row needs to be complete (and of [`SOME_RIGS`], those this recorder has had).
const WHOLE: u8 = SensorSample::BIT | CommandSample::BIT | TelemetrySample::BIT;
/// The topics that only some rigs have: the emulator's truth, a controller's own channels.
const SOME_RIGS: u8 = TruthSample::BIT | ChannelSample::BIT;

impl Joiner {
    fn new(batch_rows: usize) -> Self {
        Self {
            lanes: Lanes::new(RING),
            next: None,
            first: 0,
            keep: Vec::with_capacity(batch_rows),
            batch_rows: batch_rows.max(1),
            newest: 0,
            newest_sensor: 0,
            seen: 0,
            started: false,
        }
    }

    fn slot_of(seq: u64) -> usize {
        (seq % RING as u64) as usize
    }

    /// The slot for `seq`, unless its row was emitted already (a sample too late to join).
    fn slot(&mut self, seq: u64, out: &mut dyn Out) -> Option<usize> {
        let next = *self.next.get_or_insert_with(|| {
            self.first = seq;
            seq
        });
        if seq < next {
            return None;
        }
        self.newest = self.newest.max(seq);
        // The ring holds [first, first + RING): emit and write the oldest rows to make room.
        while seq >= self.next.unwrap_or(0) + RING as u64 {
            self.emit_next(out);
        }
        if seq >= self.first + RING as u64 {
            self.write(out);
        }
        Some(Self::slot_of(seq))
    }

    /// Puts sample `s` into its tick's slot.
    fn put<M: Logged>(&mut self, s: M, out: &mut dyn Out) {
        let seq = s.seq();
        if M::BIT == SensorSample::BIT {
            self.newest_sensor = self.newest_sensor.max(seq);
        }
        if let Some(i) = self.slot(seq, out) {
            self.lanes.put(i, s);
        }
    }

    /// [`Joiner::put`] for a topic that comes in blocks, noting that this recorder has had
    /// it ([`Joiner::starts_log`]).
    fn take_row<M: Logged>(&mut self, s: M, out: &mut dyn Out) {
        self.seen |= M::BIT & BLOCK_TOPICS;
        self.put(s, out);
    }

    /// A sample of any topic into its slot.
    fn take(&mut self, s: Sample, out: &mut dyn Out) {
        match s {
            Sample::Sensor(s) => self.take_row(s, out),
            Sample::Command(s) => self.take_row(s, out),
            Sample::Telemetry(s) => self.take_row(s, out),
            Sample::Channels(s) => self.take_row(s, out),
            Sample::Truth(s) => self.take_row(s, out),
            Sample::Status(s) => self.put(s, out),
            Sample::Tuning(s) => self.put(s, out),
        }
    }

    fn emit_next(&mut self, out: &mut dyn Out) {
        let Some(next) = self.next else { return };
        let i = Self::slot_of(next);
        let has = self.lanes.has(i);
        self.started = self.started || self.starts_log(has);
        let row = has != 0 && self.started;
        if row {
            out.row(&self.lanes.row(i, next));
        }
        self.keep.push(row);
        self.next = Some(next + 1);
        // A batch ends at a slot that is a multiple of `batch_rows` (so a restarted
        // recorder's row groups are whole after its first) and at the ring's end (so its
        // slots are one range).
        if Self::slot_of(next + 1).is_multiple_of(self.batch_rows) {
            self.write(out);
        }
    }

    /// Hands on the batch (if it has a row) and frees its slots.
    fn write(&mut self, out: &mut dyn Out) {
        if self.keep.is_empty() {
            return;
        }
        let start = Self::slot_of(self.first);
        let slots = start..start + self.keep.len();
        if self.keep.iter().any(|k| *k) {
            out.batch(&self.lanes, slots.clone(), &self.keep);
        }
        self.lanes.clear(slots);
        self.first += self.keep.len() as u64;
        self.keep.clear();
    }

    fn complete(&self, has: u8) -> bool {
        let needed = WHOLE | (SOME_RIGS & self.seen);
        has & needed == needed
    }

    /// Whether a row that has topics `has` can be the log's first: a recorder that joins a
    /// running loop (restarted) subscribes while each topic's blocks are part way through,
    /// each at a boundary of its own (the controller's telemetry, a command block that late
    /// answers filled early), so its first rows lack the topics whose first block it got
    /// begins later. The log starts at the first tick it has whole: a sensor sample and every
    /// topic it has had. (A row is emitted when it is complete or too old to wait for, so by
    /// then the topics that exist have come.)
    fn starts_log(&self, has: u8) -> bool {
        has & SensorSample::BIT != 0 && self.seen & !has == 0
    }

    /// Emits, in order, every row that is complete or has waited `JOIN_WINDOW` ticks; with
    /// `all`, every row there is, and writes the last batch.
    ///
    /// A complete row also waits for the next tick's sensor sample: the station sends the
    /// status of tick n (a trip, say) before the block that holds sensor n + 1, and status is
    /// drained after sensor in a pass, so once sensor n + 1 is seen it is not in flight.
    fn drain(&mut self, out: &mut dyn Out, all: bool) {
        while let Some(next) = self.next {
            if next > self.newest {
                break;
            }
            let stale = self.newest_sensor >= next + JOIN_WINDOW;
            let ready = all
                || stale
                || (self.newest_sensor > next
                    && self.complete(self.lanes.has(Self::slot_of(next))));
            if !ready {
                break;
            }
            self.emit_next(out);
        }
        if all {
            self.write(out);
        }
    }
}

/// Where rows go: the files, and the running statistics.
struct Sink {
    writer: log::RotatingWriter,
    /// The controller's newest channel declaration as of the rows being joined, which the
    /// first batch takes (the controller declares before its first command, and a batch
    /// holds rows that have commands or waited long).
    names: ChannelNames,
    /// The declaration the log's columns are of, once the first batch is written.
    declared: Option<ChannelNames>,
    columns: table::ColumnBuffers,
    report: RecorderReport,
    /// Σe² over the report's `closed_rows`.
    sum_e2: f64,
    failure: Option<RecorderError>,
}

impl Out for Sink {
    fn row(&mut self, row: &RowView) {
        let r = &mut self.report;
        if self.failure.is_some() {
            r.rows_not_written += 1;
            return;
        }
        if let Some(last) = r.last_seq
            && row.seq > last + 1
        {
            r.seq_gaps += row.seq - last - 1;
        }
        r.first_seq.get_or_insert(row.seq);
        r.last_seq = Some(row.seq);
        r.rows += 1;
        r.missing_command += row.command.is_none() as u64;
        r.missing_telemetry += row.telemetry.is_none() as u64;
        r.missing_truth += row.truth.is_none() as u64;
        // In its safe state the station closes no loop: the valve gets none of the commands
        // (a restarted controller's first answers, say) and the controller only follows the
        // actuator, so neither counts for the run's error and current.
        let closed = row
            .sensor
            .is_some_and(|s| s.flags & sensor_flags::SAFE == 0);
        if let Some(t) = row.telemetry.filter(|_| closed) {
            r.peak_error_m = r.peak_error_m.max(t.e.abs());
            self.sum_e2 += t.e * t.e;
            r.closed_rows += 1;
        }
        if let Some(c) = row.command.filter(|_| closed) {
            r.peak_current_a = r.peak_current_a.max(c.i_v.abs());
        }
    }

    fn batch(&mut self, lanes: &Lanes, slots: Range<usize>, keep: &[bool]) {
        if self.failure.is_some() {
            return;
        }
        let channels = self.channels();
        let columns = &mut self.columns;
        let result = self
            .writer
            .write_group(|group| lanes.write_columns(slots, keep, channels, columns, group));
        if let Err(e) = result.map_err(RecorderError::from) {
            tracing::error!("recorder: {e}; no further rows are written");
            // The rows of the batch that failed are not in the log.
            let rows = keep.iter().filter(|k| **k).count() as u64;
            self.report.rows_not_written += rows;
            self.report.rows -= rows;
            self.report.partial_file = self
                .writer
                .abandon()
                .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()));
            self.report.fault = Some(e.to_string());
            self.failure = Some(e);
        }
    }
}

impl Sink {
    /// The channels the log has columns for: at the first batch, those declared then (and the
    /// files' schema with them); a later declaration that differs is warned of, not logged.
    fn channels(&mut self) -> usize {
        let now = self.names;
        match &self.declared {
            None => {
                let channels = now.channels().unwrap_or_else(|e| {
                    tracing::warn!("recorder: {e}; the controller's own channels are not logged");
                    Vec::new()
                });
                let schema = table::schema(&channels);
                if let Err(e) = self.writer.set_schema(schema) {
                    tracing::error!("recorder: {e}; the channels are not logged");
                    self.declared = Some(ChannelNames::default());
                    return 0;
                }
                self.report.channels = channels.into_iter().map(|(n, _)| n).collect();
                self.declared = Some(now);
            }
            Some(first) if now.seq != first.seq && now.text != first.text => {
                tracing::warn!(
                    "recorder: the controller declared other channels after the log started ({:?}); the log keeps the columns of the first, {:?}",
                    now.channels().unwrap_or_default(),
                    self.report.channels
                );
                self.declared = Some(ChannelNames {
                    seq: now.seq,
                    ..*first
                });
            }
            Some(_) => {}
        }
        self.report.channels.len()
    }
}

pub struct RecorderOptions {
    pub out: PathBuf,
    pub rig_toml: String,
    pub max_file_bytes: u64,
    /// ... or past this many rows.
    pub max_file_rows: u64,
    pub batch_rows: usize,
    /// After a failed write: stop (an error, the rig stops) or go on without a log.
    pub stop_on_error: bool,
}

impl RecorderOptions {
    /// The recorder of `rig`, writing into `out`.
    pub fn new(rig: &RigFile, out: PathBuf) -> Self {
        let r = &rig.recorder;
        Self {
            out,
            rig_toml: rig.to_toml(),
            max_file_bytes: r.max_file_bytes,
            max_file_rows: (r.max_file_seconds / rig.rig.ts).ceil().max(1.0) as u64,
            batch_rows: r.batch_rows,
            stop_on_error: r.on_error == eha_config::RecorderOnError::Stop,
        }
    }
}

/// Records the rig on `bus` until `shutdown`, then drains the queues and closes the files
/// cleanly.
pub fn run(
    bus: &Bus,
    opts: &RecorderOptions,
    shutdown: &Shutdown,
    on_ready: impl FnOnce(),
) -> Result<RecorderReport, RecorderError> {
    let mut source = BusSource::open(bus)?;
    record(&mut source, opts, shutdown, on_ready)
}

/// Records what `source` hands on until `shutdown`.
pub fn record(
    source: &mut dyn Source,
    opts: &RecorderOptions,
    shutdown: &Shutdown,
    on_ready: impl FnOnce(),
) -> Result<RecorderReport, RecorderError> {
    eha_log::sidecar::write(&opts.out, &opts.rig_toml, &source.iceoryx2_version())?;
    let mut sink = Sink {
        writer: log::RotatingWriter::new(
            &opts.out,
            table::schema(&[]),
            opts.max_file_bytes,
            opts.max_file_rows,
        )?,
        names: ChannelNames::default(),
        declared: None,
        columns: Default::default(),
        report: RecorderReport::default(),
        sum_e2: 0.0,
        failure: None,
    };
    let mut joiner = Joiner::new(opts.batch_rows);
    // A pass's samples, joined once the declaration of the channels they carry is known: a
    // batch may be written in the middle of them.
    let mut pass = Vec::with_capacity(4096);
    on_ready();

    loop {
        // After a shutdown request, one more pass takes what is still queued.
        let finishing = shutdown.requested() || source.ended();
        let got = source.drain(finishing, &mut |s| pass.push(s))?;
        sink.names = source.channel_names();
        for s in pass.drain(..) {
            joiner.take(s, &mut sink);
        }
        joiner.drain(&mut sink, finishing);
        if finishing {
            break;
        }
        if opts.stop_on_error
            && let Some(e) = sink.failure.take()
        {
            return Err(e);
        }
        // At 5 kHz a topic's block comes every 12.8 ms: waking every 2 ms to find nothing cost
        // 4 µs of CPU a row in real time (a third of it now); the queues hold 3.3 s, and
        // ~50 ms in the fastest lockstep run.
        if got == 0 {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    let Sink {
        writer,
        mut report,
        sum_e2,
        failure,
        ..
    } = sink;
    let writer = writer.close()?;
    if let (Some(e), true) = (failure, opts.stop_on_error) {
        return Err(e);
    }
    report.files = writer
        .files
        .iter()
        .map(|p| {
            p.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        })
        .collect();
    report.bytes = writer.bytes;
    if report.closed_rows > 0 {
        report.rms_error_m = (sum_e2 / report.closed_rows as f64).sqrt();
    }
    report.cpu_s = eha_runtime::clock::cpu_time_s();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use eha_msg::StatusSample;

    /// The rows a joiner hands on (seq and topics), and the batches' row counts.
    #[derive(Default)]
    struct Rows {
        rows: Vec<(u64, u8)>,
        batches: Vec<usize>,
    }

    impl Out for Rows {
        fn row(&mut self, row: &RowView) {
            self.rows.push((row.seq, row.has));
        }
        fn batch(&mut self, _: &Lanes, slots: Range<usize>, keep: &[bool]) {
            assert_eq!(slots.len(), keep.len());
            self.batches.push(keep.iter().filter(|k| **k).count());
        }
    }

    fn sensor(seq: u64) -> SensorSample {
        SensorSample {
            seq,
            ..Default::default()
        }
    }

    /// The run's error and current count the rows in which the station closed the loop: in
    /// its safe state the valve gets no command and the controller only follows (e = 0).
    #[test]
    fn the_error_and_current_leave_out_the_safe_state() {
        let dir = std::env::temp_dir().join(format!("eha-sink-{}", std::process::id()));
        let mut sink = Sink {
            writer: log::RotatingWriter::new(&dir, table::schema(&[]), 1 << 20, 1 << 20).unwrap(),
            names: ChannelNames::default(),
            declared: None,
            columns: Default::default(),
            report: RecorderReport::default(),
            sum_e2: 0.0,
            failure: None,
        };
        let rows = [
            (0, 0, 1e-5, 0.010),
            (1, sensor_flags::SAFE, 0.0, 0.030),
            (2, 0, -3e-5, -0.012),
        ];
        for (seq, flags, e, i_v) in rows {
            sink.row(&RowView {
                seq,
                has: WHOLE,
                sensor: Some(&SensorSample {
                    seq,
                    flags,
                    ..Default::default()
                }),
                command: Some(&CommandSample {
                    seq,
                    i_v,
                    ..Default::default()
                }),
                telemetry: Some(&TelemetrySample {
                    seq,
                    e,
                    ..Default::default()
                }),
                truth: None,
            });
        }
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(sink.report.rows, 3);
        assert_eq!(sink.report.peak_current_a, 0.012);
        assert_eq!(sink.report.peak_error_m, 3e-5);
        assert_eq!((sink.sum_e2, sink.report.closed_rows), (1e-10 + 9e-10, 2));
    }

    /// A recorder that joins a running loop gets each topic from a block boundary of its
    /// own: the log starts at the first tick it has from every topic, and a sample lost after
    /// that leaves its row in the log, without it.
    #[test]
    fn a_joining_recorder_starts_at_its_first_whole_tick() {
        let mut j = Joiner::new(8);
        let mut out = Rows::default();
        let command = |seq| CommandSample {
            seq,
            ..Default::default()
        };
        let telemetry = |seq| TelemetrySample {
            seq,
            ..Default::default()
        };
        for s in (10..40).map(sensor) {
            j.take_row(s, &mut out);
        }
        // The first command block holds a late answer to tick 5; the controller skipped
        // tick 12, whose sample came while it was held up.
        let commands = [5, 10, 11].into_iter().chain(13..40);
        for c in commands.map(command) {
            j.take_row(c, &mut out);
        }
        // The first telemetry block starts at 11; tick 30's was lost.
        let tel = (11..40).filter(|s| *s != 12 && *s != 30).map(telemetry);
        for t in tel {
            j.take_row(t, &mut out);
        }
        j.drain(&mut out, true);
        let seqs: Vec<u64> = out.rows.iter().map(|r| r.0).collect();
        assert_eq!(seqs, (11..40).collect::<Vec<_>>());
        // After the start, a row that lacks a topic is still a row of the log.
        let has = |i: usize, m: u8| out.rows[i].1 & m != 0;
        assert!(!has(1, CommandSample::BIT) && has(2, CommandSample::BIT));
        assert!(!has(19, TelemetrySample::BIT) && has(20, TelemetrySample::BIT));
        // Batches end at multiples of 8 ticks and hold every row once, tick 10 (before the
        // start) left out.
        assert_eq!(out.batches, [5, 8, 8, 8]);
    }

    /// The trip status of tick n comes after command and telemetry n: the row waits for it.
    #[test]
    fn a_status_after_a_complete_row_still_joins_it() {
        let mut j = Joiner::new(8);
        let mut out = Rows::default();
        j.put(sensor(0), &mut out);
        j.put(CommandSample::default(), &mut out);
        j.put(TelemetrySample::default(), &mut out);
        j.drain(&mut out, false);
        assert!(out.rows.is_empty(), "row 0 waits for sensor 1");
        j.put(StatusSample::default(), &mut out);
        j.put(sensor(1), &mut out);
        j.drain(&mut out, false);
        assert_eq!(out.rows.len(), 1);
        assert!(out.rows[0].1 & StatusSample::BIT != 0);
        j.drain(&mut out, true);
        assert_eq!(out.rows.len(), 2);
        assert_eq!(out.batches, [2]);
    }

    /// Ticks no sample came for are no rows; a sample far ahead writes the rows it pushes
    /// out of the ring, and no batch crosses the ring's end.
    #[test]
    fn gaps_leave_no_rows_and_batches_stay_inside_the_ring() {
        let mut j = Joiner::new(4096);
        let mut out = Rows::default();
        for seq in (0..5).chain(8..10) {
            j.put(sensor(seq), &mut out);
        }
        let far = RING as u64 + 3;
        j.put(sensor(far), &mut out);
        // Its slot is tick 3's: ticks 0-3 are written to make room.
        assert_eq!(out.rows.len(), 4);
        assert_eq!(out.batches, [4]);
        j.drain(&mut out, true);
        let seqs: Vec<u64> = out.rows.iter().map(|r| r.0).collect();
        assert_eq!(seqs, [0, 1, 2, 3, 4, 8, 9, far]);
        // The batch from tick 4 ends at the ring's end; `far` is in the next.
        assert_eq!(out.batches, [4, 3, 1]);
    }
}
