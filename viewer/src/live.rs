//! The viewer stage: subscribes to every topic as a best-effort reader (it can fall behind or
//! die without touching the loop), on this machine's bus or from a bridge, decimates each
//! series to a display rate, and sends it to rerun in batches on the sample-time timeline.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use eha_bridge::source::{self as input, BusSource, Sample};
use eha_bus::Bus;
use eha_bus::shutdown::Shutdown;
use eha_msg::{ChannelNames, ChannelSample, Payload, StationState, fault};
use eha_msg::{SensorSample, StatusSample, TelemetrySample, TruthSample};
use rerun::RecordingStream;
use serde::{Deserialize, Serialize};

use crate::{TIMELINE, ViewerError, blueprint, name_series, rr, send_series, web};

/// Where the recording goes.
#[derive(Debug, Clone, PartialEq)]
pub enum Sink {
    /// Start a local `rerun` viewer (the binary must be on PATH).
    Spawn,
    /// Stream to a viewer over gRPC (`rerun+http://HOST:9876/proxy`).
    Connect(String),
    /// Write an `.rrd` file.
    Save(PathBuf),
    /// Serve rerun's web viewer (its page on `web_port`, the data on `grpc_port`).
    Web {
        bind: String,
        web_port: u16,
        grpc_port: u16,
    },
}

pub struct Options {
    pub sink: Sink,
    /// Display rate of every series, Hz.
    pub rate_hz: f64,
    /// Control tick, s (sample time is `seq`·Ts).
    pub ts: f64,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ViewerReport {
    /// Samples read per topic.
    pub samples: u64,
    /// Samples the viewer missed (its queues overflowed), over all topics.
    pub dropped: u64,
    /// Points sent to rerun after decimation.
    pub points: u64,
    pub sink: String,
    /// CPU time of the viewer process, s.
    pub cpu_s: f64,
}

/// How a series reduces the samples of one display bin.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Reduce {
    /// The bin's minimum and maximum, at their own times (no peak disappears).
    Extremes,
    /// The bin's last sample.
    Last,
    /// The bin's largest value (flags, compute time).
    Max,
}

/// One displayed series: decimates by bins of `ticks` samples and buffers points for a batch.
struct Series {
    entity: String,
    reduce: Reduce,
    ticks: u64,
    /// The ticks of the open bin, if one is open.
    bin: Option<std::ops::Range<u64>>,
    lo: (u64, f64),
    hi: (u64, f64),
    last: (u64, f64),
    t: Vec<f64>,
    v: Vec<f64>,
}

impl Series {
    fn new(entity: &str, reduce: Reduce, ticks: u64) -> Self {
        Self {
            entity: entity.to_string(),
            reduce,
            ticks,
            bin: None,
            lo: (0, f64::INFINITY),
            hi: (0, f64::NEG_INFINITY),
            last: (0, 0.0),
            t: Vec::new(),
            v: Vec::new(),
        }
    }

    fn push(&mut self, seq: u64, value: f64, ts: f64) {
        if !value.is_finite() {
            return;
        }
        // A division only when a bin changes: this runs for every series on every tick.
        if !self.bin.as_ref().is_some_and(|b| b.contains(&seq)) {
            self.close_bin(ts);
            let start = seq - seq % self.ticks;
            self.bin = Some(start..start + self.ticks);
        }
        match self.reduce {
            Reduce::Last => self.last = (seq, value),
            Reduce::Max => {
                if value > self.hi.1 {
                    self.hi = (seq, value);
                }
            }
            Reduce::Extremes => {
                if value < self.lo.1 {
                    self.lo = (seq, value);
                }
                if value > self.hi.1 {
                    self.hi = (seq, value);
                }
            }
        }
    }

    fn close_bin(&mut self, ts: f64) {
        if self.bin.is_none() {
            return;
        }
        let mut put = |(seq, v): (u64, f64)| {
            self.t.push(seq as f64 * ts);
            self.v.push(v);
        };
        match self.reduce {
            Reduce::Extremes => {
                let (a, b) = if self.lo.0 <= self.hi.0 {
                    (self.lo, self.hi)
                } else {
                    (self.hi, self.lo)
                };
                put(a);
                if b.0 != a.0 {
                    put(b);
                }
            }
            Reduce::Last => put(self.last),
            Reduce::Max => put(self.hi),
        }
        self.bin = None;
        self.lo = (0, f64::INFINITY);
        self.hi = (0, f64::NEG_INFINITY);
    }

    /// Sends the buffered points in one batch.
    fn flush(&mut self, rec: &RecordingStream) -> Result<u64, ViewerError> {
        let n = self.t.len() as u64;
        if n > 0 {
            send_series(rec, &self.entity, &self.t, &self.v)?;
            self.t.clear();
            self.v.clear();
        }
        Ok(n)
    }
}

/// A series' value in a sample of topic `M` (SI: m, m/s, A, Pa, N, s).
type Value<M> = fn(&M) -> f64;

/// Where a series' values come from.
#[derive(Clone, Copy)]
enum Source {
    Sensor(Value<SensorSample>),
    Telemetry(Value<TelemetrySample>),
    Truth(Value<TruthSample>),
    Status(Value<StatusSample>),
    /// The samples this viewer missed so far, at each status.
    Dropped,
}

/// The displayed series: entity path, legend, how a bin is reduced, and where the values come
/// from.
const SERIES: &[(&str, &str, Reduce, Source)] = {
    use Reduce::{Extremes, Last, Max};
    use Source::{Dropped, Sensor, Status, Telemetry, Truth};
    &[
        ("tracking/x", "x, LVDT (m)", Last, Sensor(|s| s.x)),
        (
            "tracking/x_d",
            "x_d, reference (m)",
            Last,
            Telemetry(|t| t.x_d),
        ),
        (
            "tracking/e",
            "e = x − x_d (m), bin min/max",
            Extremes,
            Telemetry(|t| t.e),
        ),
        (
            "actuator/i_v",
            "i_v, valve current (A), bin min/max",
            Extremes,
            Telemetry(|t| t.i_v),
        ),
        (
            "actuator/saturated",
            "current saturated (1)",
            Max,
            Telemetry(|t| t.saturated as f64),
        ),
        (
            "actuator/p_b",
            "p_b, bottom chamber (Pa)",
            Last,
            Sensor(|s| s.p_b),
        ),
        (
            "actuator/p_t",
            "p_t, top chamber (Pa)",
            Last,
            Sensor(|s| s.p_t),
        ),
        (
            "actuator/p_l",
            "p_L = p_b − p_t (Pa)",
            Last,
            Sensor(|s| s.p_b - s.p_t),
        ),
        (
            "friction/f_hat",
            "F̂_f, controller estimate (N)",
            Last,
            Telemetry(|t| t.f_hat),
        ),
        (
            "friction/f_friction",
            "F_f, emulator truth (N)",
            Last,
            Truth(|t| t.f_friction),
        ),
        (
            "friction/v_hat",
            "v̂, estimated velocity (m/s)",
            Last,
            Telemetry(|t| t.v_hat),
        ),
        (
            "friction/v",
            "v, emulator truth (m/s)",
            Last,
            Truth(|t| t.v),
        ),
        (
            "timing/compute_s",
            "controller compute time (s), bin max",
            Max,
            Telemetry(|t| t.compute_ns as f64 * 1e-9),
        ),
        (
            "timing/rtt_p50_s",
            "loop round trip p50 (s)",
            Last,
            Status(|s| s.rtt_p50_ns as f64 * 1e-9),
        ),
        (
            "timing/rtt_p99_s",
            "loop round trip p99 (s)",
            Last,
            Status(|s| s.rtt_p99_ns as f64 * 1e-9),
        ),
        (
            "timing/rtt_max_s",
            "loop round trip max (s)",
            Last,
            Status(|s| s.rtt_max_ns as f64 * 1e-9),
        ),
        (
            "timing/deadline_misses",
            "deadline misses (count)",
            Last,
            Status(|s| s.deadline_misses as f64),
        ),
        (
            "timing/viewer_dropped",
            "samples the viewer missed (count)",
            Last,
            Dropped,
        ),
    ]
};

/// The series of one topic: their indices in [`SERIES`] and their values.
struct Fields<M>(Vec<(usize, Value<M>)>);

impl<M> Fields<M> {
    fn of(pick: impl Fn(Source) -> Option<Value<M>>) -> Self {
        Self(
            SERIES
                .iter()
                .enumerate()
                .filter_map(|(i, s)| pick(s.3).map(|f| (i, f)))
                .collect(),
        )
    }

    fn push(&self, series: &mut [Series], seq: u64, m: &M, ts: f64) {
        for (i, f) in &self.0 {
            series[*i].push(seq, f(m), ts);
        }
    }
}

/// The controller's own channels, as series `telemetry/<name>` made when their first values
/// come (the controller declares them before its first command).
struct ChannelSeries {
    series: Option<Vec<Series>>,
    gaps: Gaps,
    ticks: u64,
}

impl ChannelSeries {
    /// Takes one row of values into its series, made from `declared` at the first.
    fn push(
        &mut self,
        rec: &RecordingStream,
        c: &ChannelSample,
        declared: &ChannelNames,
        ts: f64,
    ) -> Result<(), ViewerError> {
        if self.series.is_none() {
            let declared = declared.channels().unwrap_or_else(|e| {
                tracing::warn!("viewer: {e}; the controller's own channels are not shown");
                Vec::new()
            });
            let mut series = Vec::new();
            for (name, unit) in declared {
                let entity = format!("{}/{name}", TelemetrySample::TOPIC);
                name_series(rec, &entity, &format!("{name} ({unit}), bin min/max"))?;
                series.push(Series::new(&entity, Reduce::Extremes, self.ticks));
            }
            self.series = Some(series);
        }
        self.gaps.see(c.seq);
        for (s, v) in self.all().iter_mut().zip(c.values()) {
            s.push(c.seq, *v, ts);
        }
        Ok(())
    }

    fn all(&mut self) -> &mut [Series] {
        self.series.as_deref_mut().unwrap_or_default()
    }
}

/// The entity paths this stage logs (for tests and tools).
pub fn entity_paths() -> Vec<&'static str> {
    SERIES.iter().map(|s| s.0).chain(["station/log"]).collect()
}

/// Counts the samples a topic lost between two reads.
#[derive(Default)]
struct Gaps {
    last: Option<u64>,
    missed: u64,
}

impl Gaps {
    fn see(&mut self, seq: u64) {
        if let Some(l) = self.last
            && seq > l + 1
        {
            self.missed += seq - l - 1;
        }
        self.last = Some(self.last.map_or(seq, |l| l.max(seq)));
    }
}

/// A viewer on screen gets each series four times a second. A file gets it every 10 s: the
/// file's index holds an entry per chunk until it closes, and 20 series sent 4 times a second
/// made it grow by 25 KiB/s (15 MB over 10 minutes); in chunks of 10 s it stays under 1 KiB/s.
/// A killed viewer's file lacks up to that much at its end (and its footer).
const SHOW_EVERY: Duration = Duration::from_millis(250);
const SAVE_EVERY: Duration = Duration::from_secs(10);

/// The recording, and the web viewer's page server while it is served.
fn open(sink: &Sink) -> Result<(RecordingStream, Option<web::Page>), ViewerError> {
    let builder = rerun::RecordingStreamBuilder::new("eha-rig").with_blueprint(blueprint::live());
    let rec = match sink {
        // With its footer, the index of every chunk that `rerun rrd verify` and a fast open
        // need. The index grows with the chunks the file holds (about 320 B each), which is
        // why a saved series goes out in chunks of `SAVE_EVERY`.
        Sink::Save(path) => builder.save(path).map_err(rr),
        Sink::Spawn => builder.spawn().map_err(rr),
        Sink::Connect(url) => builder.connect_grpc_opts(url.clone()).map_err(rr),
        Sink::Web {
            bind,
            web_port,
            grpc_port,
        } => {
            return web::serve(builder, bind, *web_port, *grpc_port).map(|(r, p)| (r, Some(p)));
        }
    }?;
    Ok((rec, None))
}

/// The series of the log's topics, and what the view has seen of them.
struct View {
    rec: RecordingStream,
    series: Vec<Series>,
    channels: ChannelSeries,
    /// Of sensor, telemetry and truth.
    gaps: [Gaps; 3],
    last_state: Option<(u32, u32)>,
    fields: ViewFields,
    dropped_series: Option<usize>,
    ts: f64,
}

struct ViewFields {
    sensor: Fields<SensorSample>,
    telemetry: Fields<TelemetrySample>,
    truth: Fields<TruthSample>,
    status: Fields<StatusSample>,
}

impl View {
    /// One sample into its series.
    fn take(&mut self, s: Sample, declared: &ChannelNames) -> Result<(), ViewerError> {
        let (f, ts) = (&self.fields, self.ts);
        match s {
            Sample::Sensor(m) => {
                self.gaps[0].see(m.seq);
                f.sensor.push(&mut self.series, m.seq, &m, ts);
            }
            Sample::Telemetry(m) => {
                self.gaps[1].see(m.seq);
                f.telemetry.push(&mut self.series, m.seq, &m, ts);
            }
            Sample::Truth(m) => {
                self.gaps[2].see(m.seq);
                f.truth.push(&mut self.series, m.seq, &m, ts);
            }
            Sample::Channels(c) => self.channels.push(&self.rec, &c, declared, ts)?,
            Sample::Status(s) => {
                f.status.push(&mut self.series, s.seq, &s, ts);
                if let Some(i) = self.dropped_series {
                    let dropped: u64 = self.gaps.iter().map(|g| g.missed).sum();
                    self.series[i].push(s.seq, dropped as f64, ts);
                }
                if self.last_state != Some((s.state, s.fault)) {
                    self.last_state = Some((s.state, s.fault));
                    log_state(&self.rec, &s, ts)?;
                }
            }
            Sample::Command(_) | Sample::Tuning(_) => {}
        }
        Ok(())
    }

    /// Sends what the series hold; at the end, their last bins too.
    fn flush(&mut self, finishing: bool) -> Result<u64, ViewerError> {
        let mut points = 0;
        for s in self.series.iter_mut().chain(self.channels.all()) {
            if finishing {
                s.close_bin(self.ts);
            }
            points += s.flush(&self.rec)?;
        }
        Ok(points)
    }
}

/// Runs on the bus's topics until `shutdown`, then sends what it holds and closes the
/// recording.
pub fn run(
    bus: &Bus,
    opts: &Options,
    shutdown: &Shutdown,
    on_ready: impl FnOnce(),
) -> Result<ViewerReport, ViewerError> {
    let mut source = BusSource::for_view(bus)?;
    view(&mut source, opts, shutdown, on_ready)
}

/// Runs on what `source` hands on until `shutdown` (or the source's end).
pub fn view(
    source: &mut dyn input::Source,
    opts: &Options,
    shutdown: &Shutdown,
    on_ready: impl FnOnce(),
) -> Result<ViewerReport, ViewerError> {
    // A stop comes once the loop has stopped (the launcher stops the station and the
    // controller first): from then on, what is queued and the file must not wait for a core
    // that nothing else wants, wherever the viewer's threads are.
    Shutdown::on_signal(|| {
        if !eha_runtime::clock::normal_priority() {
            tracing::warn!("viewer: not allowed to leave SCHED_IDLE; finishing at idle priority");
        }
    })
    .map_err(ViewerError::Signals)?;
    // While the loop runs the viewer must never take a core from it: it (and the threads
    // rerun starts for it below) run only when nothing else wants a core.
    if !eha_runtime::clock::idle_priority() {
        tracing::warn!("viewer: SCHED_IDLE refused; it runs at normal priority");
    }
    let (rec, _page) = open(&opts.sink)?;
    let ticks = ((1.0 / (opts.rate_hz * opts.ts)).round() as u64).max(1);
    for (entity, legend, _, _) in SERIES {
        name_series(&rec, entity, legend)?;
    }
    let mut view = View {
        rec,
        series: SERIES
            .iter()
            .map(|(entity, _, reduce, _)| Series::new(entity, *reduce, ticks))
            .collect(),
        channels: ChannelSeries {
            series: None,
            gaps: Gaps::default(),
            ticks,
        },
        gaps: Default::default(),
        last_state: None,
        fields: ViewFields {
            sensor: Fields::of(|s| match s {
                Source::Sensor(f) => Some(f),
                _ => None,
            }),
            telemetry: Fields::of(|s| match s {
                Source::Telemetry(f) => Some(f),
                _ => None,
            }),
            truth: Fields::of(|s| match s {
                Source::Truth(f) => Some(f),
                _ => None,
            }),
            status: Fields::of(|s| match s {
                Source::Status(f) => Some(f),
                _ => None,
            }),
        },
        dropped_series: SERIES.iter().position(|s| matches!(s.3, Source::Dropped)),
        ts: opts.ts,
    };
    let mut report = ViewerReport {
        sink: format!("{:?}", opts.sink),
        ..Default::default()
    };
    let mut last_flush = Instant::now();
    let flush_every = match opts.sink {
        Sink::Save(_) => SAVE_EVERY,
        Sink::Spawn | Sink::Connect(_) | Sink::Web { .. } => SHOW_EVERY,
    };
    on_ready();
    loop {
        let finishing = shutdown.requested() || source.ended();
        let declared = source.channel_names();
        let mut failed = None;
        let got = source.drain(finishing, &mut |s| {
            if let Err(e) = view.take(s, &declared) {
                failed.get_or_insert(e);
            }
        })?;
        if let Some(e) = failed {
            return Err(e);
        }
        report.samples += got as u64;
        if finishing || last_flush.elapsed() > flush_every {
            report.points += view.flush(finishing)?;
            last_flush = Instant::now();
        }
        if finishing {
            break;
        }
        if got == 0 {
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    report.dropped = view.gaps.iter().map(|g| g.missed).sum::<u64>() + view.channels.gaps.missed;
    view.rec.flush_blocking().map_err(rr)?;
    report.cpu_s = eha_runtime::clock::cpu_time_s();
    Ok(report)
}

fn log_state(rec: &RecordingStream, s: &StatusSample, ts: f64) -> Result<(), ViewerError> {
    let state = StationState::from_u32(s.state).map_or("unknown", |st| st.name());
    let level = match StationState::from_u32(s.state) {
        Some(StationState::Tripped) => rerun::TextLogLevel::ERROR,
        Some(StationState::Running) => rerun::TextLogLevel::INFO,
        _ => rerun::TextLogLevel::WARN,
    };
    rec.set_duration_secs(TIMELINE, s.seq as f64 * ts);
    rec.log(
        "station/log",
        &rerun::TextLog::new(format!(
            "tick {}: station {state}, fault {}, {} deadline misses",
            s.seq,
            fault::describe(s.fault),
            s.deadline_misses
        ))
        .with_level(level),
    )
    .map_err(rr)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extremes_keep_every_peak_and_last_keeps_one_per_bin() {
        let mut e = Series::new("e", Reduce::Extremes, 10);
        let mut x = Series::new("x", Reduce::Last, 10);
        for seq in 0..100u64 {
            let v = if seq == 37 {
                5.0
            } else {
                (seq as f64 * 0.1).sin()
            };
            e.push(seq, v, 1e-3);
            x.push(seq, v, 1e-3);
        }
        e.close_bin(1e-3);
        x.close_bin(1e-3);
        assert_eq!(x.t.len(), 10);
        assert_eq!(e.t.len(), 20);
        assert_eq!(e.v.iter().copied().fold(f64::MIN, f64::max), 5.0);
        assert!((e.t[e.v.iter().position(|v| *v == 5.0).unwrap()] - 0.037).abs() < 1e-12);
        assert!(e.t.windows(2).all(|w| w[0] < w[1]), "points in time order");
    }

    #[test]
    fn gaps_count_missed_samples() {
        let mut g = Gaps::default();
        for s in [0, 1, 2, 5, 6, 10] {
            g.see(s);
        }
        assert_eq!(g.missed, 5);
    }
}
