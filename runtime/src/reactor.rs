//! The reactive loop of a controller: one command for every sensor sample, with the wait
//! strategy of docs/design.md §4. The controller owns its law; this loop owns waiting, timing and publishing.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::clock::now_ns;
use crate::stats::{Quantiles, RunHistogram, Window};
use eha_bus::NewestWriter;
use eha_bus::shutdown::Shutdown;
use eha_bus::{
    BlockWriter, Bus, BusError, Delivery, NewestReader, PREPARE_AFTER_NS, Publisher, TuneServer,
    iox_error,
};
use eha_config::{RigFile, WaitStrategy};
use eha_msg::{
    ChannelNames, ChannelSample, CommandSample, Controller, SensorSample, Stage, TelemetrySample,
    TuneReply, TuningSample, command_flags, sensor_flags, tune_ops,
};

/// How long to block between shutdown checks when no sample comes.
const IDLE: Duration = Duration::from_millis(50);
/// Spin-then-block wakes `guard` before the expected sample and busy-polls from there. The
/// guard adapts to this machine: the largest overshoot of the last sleeps plus a margin. On a
/// VM a clock sleep overshoots by ~30 µs at p50 and ~150 µs at p99, so at 5 kHz the controller
/// ends up polling most of the tick; on a real-time kernel it overshoots by a few µs and the
/// controller sleeps through most of the tick.
const GUARD_START_NS: u64 = 150_000;
const GUARD_MARGIN_NS: u64 = 30_000;
const GUARD_MAX_NS: u64 = 1_000_000;
const GUARD_WINDOW: usize = 256;
/// ... and keeps busy-polling this many ticks past the expected time before it blocks (a
/// station that paces on a DAQ's clock, or a late tick, must not send the controller to sleep).
const LATE_TICKS: u64 = 20;
/// This many samples in a row faster than Ts/2 mean lockstep.
const LOCKSTEP_STREAK: u32 = 16;
/// `eha set` / `eha get` are answered between the steps of every this many ticks.
const TUNE_POLL_TICKS: u64 = 32;
/// Before the first sample, busy-poll this long (the station starts ticking right after the
/// controller connects, and a blocked first wake-up would miss the first deadline).
const START_SPIN_NS: u64 = 5_000_000_000;

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ReactorReport {
    pub samples: u64,
    /// Sensor ticks the controller never answered: a newer sample was there when it looked.
    pub skipped: u64,
    pub compute_ns: Quantiles,
    pub cpu_s: f64,
    /// The spin-then-block guard at the end of the run, ns.
    pub guard_ns: u64,
}

/// How a controller runs: its tick, its wait strategy, lockstep or not, and the tracking
/// error (m) over which its commands carry [`command_flags::TRACKING_ERROR`].
#[derive(Debug, Clone)]
pub struct ReactorOptions {
    pub ts_ns: u64,
    pub wait: WaitStrategy,
    pub lockstep: bool,
    pub tracking_error: f64,
}

impl ReactorOptions {
    /// The controller of `rig`.
    pub fn new(rig: &RigFile, lockstep: bool) -> Self {
        Self {
            ts_ns: rig.rig.ts_ns(),
            wait: rig.process(Stage::Controller).wait,
            lockstep,
            tracking_error: rig.station.detectors.tracking_error,
        }
    }
}

/// Answers every sensor sample with `controller.step` until shutdown; between two steps, answers
/// `eha set` / `eha get` (a change takes effect at the next tick, and the new settings are
/// published on `tuning` with that tick). In lockstep no sample is lost and none is waited
/// for on the clock. Whatever the controller, a command whose tick has a tracking error
/// |x − x_d| over `opts.tracking_error` carries [`command_flags::TRACKING_ERROR`], on which
/// the station's detector acts.
pub fn run(
    bus: &Bus,
    opts: &ReactorOptions,
    shutdown: &Shutdown,
    on_ready: impl FnOnce(),
    controller: &mut impl Controller,
    channels: &ChannelNames,
) -> Result<ReactorReport, BusError> {
    let _shield = eha_bus::shutdown::shield().ok();
    let mut reactor = Reactor::open(bus, opts, shutdown, controller, channels)?;
    on_ready();
    crate::clock::tight_timer_slack();
    while !shutdown.requested() {
        if let Some(s) = reactor.sensor.try_recv() {
            reactor.answer(&s, controller)?;
            continue;
        }
        if reactor.last_seq.is_none() {
            answer_tuning(&reactor.server, &reactor.tuning, controller, 0)?;
        }
        reactor.idle()?;
    }
    reactor.finish()
}

/// The controller's ports and what its loop carries from one sample to the next.
struct Reactor<'a> {
    opts: &'a ReactorOptions,
    sensor: NewestReader<SensorSample>,
    command: Publisher<CommandSample>,
    telemetry: BlockWriter<TelemetrySample>,
    channels: Option<Channels>,
    tuning: Publisher<TuningSample>,
    server: TuneServer,
    report: ReactorReport,
    compute: RunHistogram,
    telem: TelemetrySample,
    last_arrival: Option<u64>,
    /// Consecutive samples that came faster than Ts/2: a sustained run of them is lockstep (a
    /// burst after a late tick is not), for a controller that was not told.
    fast_streak: u32,
    last_seq: Option<u64>,
    started: u64,
    /// Spin-then-block wakes this long before the expected sample.
    guard: u64,
    overshoot: Window,
    sleeps: usize,
    /// The next command's loan is taken.
    prepared: bool,
    sent_at: u64,
}

/// The controller's own channels: their declaration, kept on its board while the controller
/// runs, and their values, in blocks like the telemetry.
struct Channels {
    _names: NewestWriter<ChannelNames>,
    values: BlockWriter<ChannelSample>,
    sample: ChannelSample,
    count: usize,
}

impl Channels {
    /// The ports of `names`, declared before the first command; none for a controller
    /// without channels of its own.
    fn open(
        bus: &Bus,
        delivery: &Delivery,
        names: &ChannelNames,
    ) -> Result<Option<Self>, BusError> {
        if names.count == 0 {
            return Ok(None);
        }
        let board = bus.newest_writer().create()?;
        board.send(names)?;
        Ok(Some(Self {
            _names: board,
            values: bus.block_writer().delivery(delivery).create()?,
            sample: ChannelSample::default(),
            count: names.count as usize,
        }))
    }

    fn push(&mut self, seq: u64, controller: &impl Controller) -> Result<(), BusError> {
        self.sample.seq = seq;
        controller.channel_values(&mut self.sample.values_mut()[..self.count]);
        self.values.push(&self.sample)?;
        Ok(())
    }
}

impl<'a> Reactor<'a> {
    fn open(
        bus: &Bus,
        opts: &'a ReactorOptions,
        shutdown: &Shutdown,
        controller: &mut impl Controller,
        channels: &ChannelNames,
    ) -> Result<Self, BusError> {
        let delivery = &Delivery::for_mode(opts.lockstep, shutdown);
        let sensor = bus.newest_reader().wake().create()?;
        let command = bus.publisher().delivery(delivery).create()?;
        // The controller's inside view is for the log's readers only: it goes out in blocks.
        let telemetry = bus.block_writer().delivery(delivery).create()?;
        let channels = Channels::open(bus, delivery, channels)?;
        let tuning = bus.publisher().delivery(delivery).create()?;
        let server = bus.tune_server()?;
        let (_, mut settings) = controller.settings();
        settings.seq = 0;
        tuning.send(&settings)?;
        Ok(Self {
            opts,
            sensor,
            command,
            telemetry,
            channels,
            tuning,
            server,
            report: ReactorReport::default(),
            compute: RunHistogram::default(),
            telem: TelemetrySample::default(),
            last_arrival: None,
            fast_streak: 0,
            last_seq: None,
            started: now_ns(),
            guard: GUARD_START_NS,
            overshoot: Window::new(GUARD_WINDOW),
            sleeps: 0,
            prepared: false,
            sent_at: 0,
        })
    }

    /// One step: the command of sample `s`, its telemetry, and between steps a tuning request.
    fn answer(
        &mut self,
        s: &SensorSample,
        controller: &mut impl Controller,
    ) -> Result<(), BusError> {
        let t0 = now_ns();
        let mut cmd = controller.step(s, &mut self.telem);
        let dt = now_ns() - t0;
        cmd.flags |= tracking_flag(s, &self.telem, self.opts.tracking_error);
        // The loop owns the tick and the timing, whatever the controller wrote there.
        self.telem.seq = s.seq;
        self.telem.compute_ns = dt;
        self.command.send(&cmd)?;
        self.telemetry.push(&self.telem)?;
        if let Some(ch) = &mut self.channels {
            ch.push(s.seq, controller)?;
        }
        self.sent_at = now_ns();
        self.prepared = false;
        self.compute.record(dt);
        self.report.samples += 1;
        if let Some(prev) = self.last_seq
            && s.seq > prev + 1
        {
            self.report.skipped += s.seq - prev - 1;
        }
        self.last_seq = Some(s.seq);
        if let Some(prev) = self.last_arrival {
            if t0 - prev < self.opts.ts_ns / 2 {
                self.fast_streak = self.fast_streak.saturating_add(1);
            } else {
                self.fast_streak = 0;
            }
        }
        self.last_arrival = Some(t0);
        // A person's request waits at most a few ms; the loop pays for the poll rarely.
        if s.seq.is_multiple_of(TUNE_POLL_TICKS) {
            answer_tuning(&self.server, &self.tuning, controller, s.seq + 1)?;
        }
        Ok(())
    }

    /// Between samples: the next command's loan, then the wait strategy.
    fn idle(&mut self) -> Result<(), BusError> {
        // The station takes the command within a µs; loaning after that takes it back here.
        if !self.prepared && now_ns() >= self.sent_at + PREPARE_AFTER_NS {
            self.command.prepare()?;
            self.prepared = true;
        }
        match self.opts.wait {
            WaitStrategy::Spin => std::hint::spin_loop(),
            WaitStrategy::Block => self.sensor.wait(IDLE)?,
            WaitStrategy::SpinThenBlock => self.spin_then_block()?,
        }
        Ok(())
    }

    fn spin_then_block(&mut self) -> Result<(), BusError> {
        let ts_ns = self.opts.ts_ns;
        let now = now_ns();
        match self.last_arrival {
            None if now - self.started < START_SPIN_NS => std::hint::spin_loop(),
            // Samples come faster than Ts (lockstep): keep polling, and after a few µs let
            // another process on this core run between polls. Told, from the first sample:
            // until a streak of fast ones, a controller sleeps on the clock for most of Ts
            // after each (the first 1000 ticks of a lockstep run took 15 ms where 3 ms would
            // do).
            Some(t)
                if (self.opts.lockstep || self.fast_streak >= LOCKSTEP_STREAK)
                    && now < t + LATE_TICKS * ts_ns =>
            {
                crate::clock::poll_pause(now - t)
            }
            // Real time: sleep through most of the gap on the clock (a sample never comes much
            // before its tick), then poll around the expected arrival.
            Some(t) if t + ts_ns > now + self.guard => {
                let wake = t + ts_ns - self.guard;
                crate::clock::sleep_until_ns(wake);
                self.overshoot.record(now_ns().saturating_sub(wake));
                self.sleeps += 1;
                if self.sleeps.is_multiple_of(GUARD_WINDOW) {
                    let (_, _, max) = self.overshoot.quantiles();
                    self.guard = (max + GUARD_MARGIN_NS).min(GUARD_MAX_NS);
                }
            }
            Some(t) if now < t + (1 + LATE_TICKS) * ts_ns => std::hint::spin_loop(),
            _ => self.sensor.wait(IDLE)?,
        }
        Ok(())
    }

    fn finish(mut self) -> Result<ReactorReport, BusError> {
        self.telemetry.flush()?;
        if let Some(ch) = &mut self.channels {
            ch.values.flush()?;
        }
        self.report.compute_ns = self.compute.quantiles();
        self.report.cpu_s = crate::clock::cpu_time_s();
        self.report.guard_ns = self.guard;
        Ok(self.report)
    }
}

/// [`command_flags::TRACKING_ERROR`] when the tick's tracking error is over `limit`. Not while
/// the station is tripped (the controller follows the actuator then), nor for a controller that
/// gives no finite reference.
fn tracking_flag(s: &SensorSample, tel: &TelemetrySample, limit: f64) -> u32 {
    let live = s.flags & sensor_flags::SAFE == 0 && s.flags & sensor_flags::X != 0;
    if live && (s.x - tel.x_d).abs() > limit {
        command_flags::TRACKING_ERROR
    } else {
        0
    }
}

/// Answers the pending `eha set` / `eha get`, if any; a change applies from tick `next`.
fn answer_tuning(
    server: &TuneServer,
    tuning: &Publisher<TuningSample>,
    controller: &mut impl Controller,
    next: u64,
) -> Result<(), BusError> {
    let Some(request) = server.receive().map_err(|e| iox_error("tune receive", e))? else {
        return Ok(());
    };
    let reply = match request.op {
        tune_ops::SET => {
            let changes: Vec<String> = request
                .text()
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .map(String::from)
                .collect();
            match controller.tune(&changes, next) {
                Ok(()) => {
                    let (text, mut sample) = controller.settings();
                    sample.seq = next;
                    tuning.send(&sample)?;
                    tracing::info!(tick = next, "tuned: {}", changes.join(", "));
                    TuneReply::new(true, next, &text)
                }
                Err(reason) => {
                    tracing::warn!("tuning refused: {reason}");
                    TuneReply::new(false, next, &reason)
                }
            }
        }
        _ => TuneReply::new(true, next, &controller.settings().0),
    };
    request
        .send_copy(reply)
        .map_err(|e| iox_error("tune reply", e))?;
    Ok(())
}
