//! The reactive loop of a controller: one command for every sensor sample, with the wait
//! strategy of DESIGN §4. The law is a closure; this loop owns waiting, timing and publishing.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::bus::{Bus, BusError, Delivery, Reader};
use crate::clock::now_ns;
use crate::config::WaitStrategy;
use crate::msg::{CommandSample, SensorSample, TelemetrySample};
use crate::shutdown::Shutdown;
use crate::stats::{Quantiles, RunHistogram, Window};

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
/// ... and keeps busy-polling this long past the expected time before it blocks.
const LATE_NS: u64 = 400_000;
/// Before the first sample, busy-poll this long (the station starts ticking right after the
/// controller connects, and a blocked first wake-up would miss the first deadline).
const START_SPIN_NS: u64 = 5_000_000_000;

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ReactorReport {
    pub samples: u64,
    /// Sensor ticks that never reached the controller (queue overflow, station restarts).
    pub skipped: u64,
    pub compute_ns: Quantiles,
    pub cpu_s: f64,
    /// The spin-then-block guard at the end of the run, ns.
    pub guard_ns: u64,
}

/// Answers every sensor sample with `step(sample, telemetry) -> command` until shutdown.
pub fn run(
    bus: &Bus,
    ts_ns: u64,
    wait: WaitStrategy,
    delivery: &Delivery,
    shutdown: &Shutdown,
    on_ready: impl FnOnce(),
    mut step: impl FnMut(&SensorSample, &mut TelemetrySample) -> CommandSample,
) -> Result<ReactorReport, BusError> {
    let sensor = bus.subscriber::<SensorSample>(4, true, Reader::Every)?;
    let command = bus.publisher::<CommandSample>(false, delivery)?;
    let telemetry = bus.publisher::<TelemetrySample>(false, delivery)?;
    on_ready();

    let mut report = ReactorReport::default();
    let mut compute = RunHistogram::default();
    let mut telem = TelemetrySample::default();
    let mut last_arrival: Option<u64> = None;
    let mut last_gap = u64::MAX;
    let mut last_seq: Option<u64> = None;
    let started = now_ns();
    crate::clock::tight_timer_slack();
    let mut guard = GUARD_START_NS;
    let mut overshoot = Window::new(GUARD_WINDOW);
    let mut sleeps = 0usize;
    while !shutdown.requested() {
        if let Some(s) = sensor.try_recv()? {
            let t0 = now_ns();
            let cmd = step(&s, &mut telem);
            let dt = now_ns() - t0;
            telem.compute_ns = dt;
            command.send(&cmd)?;
            telemetry.send(&telem)?;
            compute.record(dt);
            report.samples += 1;
            if let Some(prev) = last_seq
                && s.seq > prev + 1
            {
                report.skipped += s.seq - prev - 1;
            }
            last_seq = Some(s.seq);
            if let Some(prev) = last_arrival {
                last_gap = t0 - prev;
            }
            last_arrival = Some(t0);
            continue;
        }
        match wait {
            WaitStrategy::Spin => std::hint::spin_loop(),
            WaitStrategy::Block => sensor.wait(IDLE)?,
            WaitStrategy::SpinThenBlock => {
                let now = now_ns();
                match last_arrival {
                    None if now - started < START_SPIN_NS => std::hint::spin_loop(),
                    // Samples come faster than Ts (lockstep): keep polling, and after a few µs
                    // let another process on this core run between polls.
                    Some(t) if last_gap < ts_ns / 2 && now < t + LATE_NS => {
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
                    Some(t) if now < t + ts_ns + LATE_NS => std::hint::spin_loop(),
                    _ => sensor.wait(IDLE)?,
                }
            }
        }
    }
    report.compute_ns = compute.quantiles();
    report.cpu_s = crate::clock::cpu_time_s();
    report.guard_ns = guard;
    Ok(report)
}
