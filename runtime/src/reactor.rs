//! The reactive loop of a controller: one command for every sensor sample, with the wait
//! strategy of docs/design.md §4. The task owns its law; this loop owns waiting, timing and publishing.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::clock::now_ns;
use crate::stats::{Quantiles, RunHistogram, Window};
use eha_bus::shutdown::Shutdown;
use eha_bus::{Bus, BusError, Delivery, PREPARE_AFTER_NS, Publisher, TuneServer, iox_error};
use eha_config::WaitStrategy;
use eha_msg::{
    CommandSample, SensorSample, Task, TelemetrySample, TuneReply, TuningSample, command_flags,
    sensor_flags, tune_ops,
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

/// Answers every sensor sample with `task.step` until shutdown; between two steps, answers
/// `eha set` / `eha get` (a change takes effect at the next tick, and the new settings are
/// published on `tuning` with that tick). In `lockstep` no sample is lost and none is waited
/// for on the clock. Whatever the task, a command whose tick has a tracking error
/// |x − x_d| over `tracking_error` (m) carries [`command_flags::TRACKING_ERROR`], on which the
/// station's detector acts.
#[allow(clippy::too_many_arguments)]
pub fn run(
    bus: &Bus,
    ts_ns: u64,
    wait: WaitStrategy,
    lockstep: bool,
    tracking_error: f64,
    shutdown: &Shutdown,
    on_ready: impl FnOnce(),
    task: &mut impl Task,
) -> Result<ReactorReport, BusError> {
    let _shield = eha_bus::shutdown::shield().ok();
    let delivery = &Delivery::for_mode(lockstep, shutdown);
    let mut sensor = bus.newest_reader::<SensorSample>().wake().create()?;
    let command = bus
        .publisher::<CommandSample>()
        .delivery(delivery)
        .create()?;
    // The controller's inside view is for the log's readers only: it goes out in blocks.
    let mut telemetry = bus
        .block_writer::<TelemetrySample>()
        .delivery(delivery)
        .create()?;
    let tuning = bus
        .publisher::<TuningSample>()
        .delivery(delivery)
        .create()?;
    let server = bus.tune_server()?;
    let (_, mut settings) = task.settings();
    settings.seq = 0;
    tuning.send(&settings)?;
    on_ready();

    let mut report = ReactorReport::default();
    let mut compute = RunHistogram::default();
    let mut telem = TelemetrySample::default();
    let mut last_arrival: Option<u64> = None;
    // Consecutive samples that came faster than Ts/2: a sustained run of them is lockstep (a
    // burst after a late tick is not), for a controller that was not told.
    let mut fast_streak = 0u32;
    let mut last_seq: Option<u64> = None;
    let started = now_ns();
    crate::clock::tight_timer_slack();
    let mut guard = GUARD_START_NS;
    let mut overshoot = Window::new(GUARD_WINDOW);
    let mut sleeps = 0usize;
    let mut prepared = false;
    let mut sent_at = 0;
    while !shutdown.requested() {
        if let Some(s) = sensor.try_recv() {
            let t0 = now_ns();
            let mut cmd = task.step(&s, &mut telem);
            let dt = now_ns() - t0;
            cmd.flags |= tracking_flag(&s, &telem, tracking_error);
            telem.compute_ns = dt;
            command.send(&cmd)?;
            telemetry.push(&telem)?;
            sent_at = now_ns();
            prepared = false;
            compute.record(dt);
            report.samples += 1;
            if let Some(prev) = last_seq
                && s.seq > prev + 1
            {
                report.skipped += s.seq - prev - 1;
            }
            last_seq = Some(s.seq);
            if let Some(prev) = last_arrival {
                if t0 - prev < ts_ns / 2 {
                    fast_streak = fast_streak.saturating_add(1);
                } else {
                    fast_streak = 0;
                }
            }
            last_arrival = Some(t0);
            // A person's request waits at most a few ms; the loop pays for the poll rarely.
            if s.seq.is_multiple_of(TUNE_POLL_TICKS) {
                answer_tuning(&server, &tuning, task, s.seq + 1)?;
            }
            continue;
        }
        if last_seq.is_none() {
            answer_tuning(&server, &tuning, task, 0)?;
        }
        // The station takes the command within a µs; loaning after that takes it back here.
        if !prepared && now_ns() >= sent_at + PREPARE_AFTER_NS {
            command.prepare()?;
            prepared = true;
        }
        match wait {
            WaitStrategy::Spin => std::hint::spin_loop(),
            WaitStrategy::Block => sensor.wait(IDLE)?,
            WaitStrategy::SpinThenBlock => {
                let now = now_ns();
                match last_arrival {
                    None if now - started < START_SPIN_NS => std::hint::spin_loop(),
                    // Samples come faster than Ts (lockstep): keep polling, and after a few µs
                    // let another process on this core run between polls. Told, from the first
                    // sample: until a streak of fast ones, a controller sleeps on the clock for
                    // most of Ts after each (the first 1000 ticks of a lockstep run took 15 ms
                    // where 3 ms would do).
                    Some(t)
                        if (lockstep || fast_streak >= LOCKSTEP_STREAK)
                            && now < t + LATE_TICKS * ts_ns =>
                    {
                        crate::clock::poll_pause(now - t)
                    }
                    // Real time: sleep through most of the gap on the clock (a sample never
                    // comes much before its tick), then poll around the expected arrival.
                    Some(t) if t + ts_ns > now + guard => {
                        let wake = t + ts_ns - guard;
                        crate::clock::sleep_until_ns(wake);
                        overshoot.record(now_ns().saturating_sub(wake));
                        sleeps += 1;
                        if sleeps.is_multiple_of(GUARD_WINDOW) {
                            let (_, _, max) = overshoot.quantiles();
                            guard = (max + GUARD_MARGIN_NS).min(GUARD_MAX_NS);
                        }
                    }
                    Some(t) if now < t + (1 + LATE_TICKS) * ts_ns => std::hint::spin_loop(),
                    _ => sensor.wait(IDLE)?,
                }
            }
        }
    }
    telemetry.flush()?;
    report.compute_ns = compute.quantiles();
    report.cpu_s = crate::clock::cpu_time_s();
    report.guard_ns = guard;
    Ok(report)
}

/// [`command_flags::TRACKING_ERROR`] when the tick's tracking error is over `limit`. Not while
/// the station is tripped (the controller follows the actuator then), nor for a task that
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
    task: &mut impl Task,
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
            match task.tune(&changes, next) {
                Ok(()) => {
                    let (text, mut sample) = task.settings();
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
        _ => TuneReply::new(true, next, &task.settings().0),
    };
    request
        .send_copy(reply)
        .map_err(|e| iox_error("tune reply", e))?;
    Ok(())
}
