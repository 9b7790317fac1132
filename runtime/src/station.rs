//! The station loop (ARCHITECTURE.md, "Processes and data flow"): the clock master, and the only stage that touches the
//! actuator.
//!
//! At tick n it reads the actuator through its [`Backend`], publishes `sensor` n, waits for
//! `command` n until the deadline, and writes the command for [t_n, t_n+1). For the log's
//! readers it keeps blocks of what it sampled, the commands it took and an emulator's `truth`
//! (in lockstep while it waits for the command, in real time after the write). A missed deadline
//! holds the last command; `watchdog_misses` misses in a row, a fault reported by the backend,
//! a non-finite command or a safe request from the controller trip the station: the valve goes
//! to its safe state and stays there (the trip latches).

use serde::{Deserialize, Serialize};

use crate::clock::{PhaseGuard, now_ns, wait_until_ns};
use crate::detect::{self, Detectors};
use crate::liveness::ControllerWatch;
use crate::stats::{Quantiles, RunHistogram, Window};
use eha_bus::shutdown::Shutdown;
use eha_bus::{BlockWriter, Bus, BusError, Delivery, NewestWriter, Publisher, Reader, Subscriber};
use eha_config::{RigFile, StationConfig};
use eha_msg::{
    Backend, CommandSample, ControlSample, SensorSample, StationState, StatusSample, TruthSample,
    command_flags, control_ops, fault, sensor_flags,
};

pub struct StationOptions {
    pub ts_ns: u64,
    /// Stop after this many ticks (`None`: until a shutdown request).
    pub ticks: Option<u64>,
    pub lockstep: bool,
    pub cfg: StationConfig,
    /// The law's current limit, A: a command held there is saturated.
    pub i_max: f64,
}

impl StationOptions {
    /// The station of `rig` for `ticks` ticks.
    pub fn new(rig: &RigFile, ticks: Option<u64>, lockstep: bool) -> Self {
        Self {
            ts_ns: rig.rig.ts_ns(),
            ticks,
            lockstep,
            cfg: rig.station.clone(),
            i_max: rig.i_max(),
        }
    }
}

/// What a station run did, written by the stage as `station.json` for the run summary.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct StationReport {
    pub ticks: u64,
    pub mode: String,
    pub deadline_misses: u64,
    pub late_commands: u64,
    pub trips: u32,
    /// The fault bits of the trip, described (`watchdog`), or `none`.
    pub fault: String,
    /// Tick at which the station tripped, if it did.
    pub trip_seq: Option<u64>,
    /// The last tick whose command came before its deadline.
    #[serde(default)]
    pub last_answered: Option<u64>,
    /// The detectors set to `warn` that fired (`tracking-error|valve-saturated`), or `none`.
    #[serde(default)]
    pub warned: String,
    /// How often a warning fired (each episode once).
    #[serde(default)]
    pub warnings: u64,
    /// Real time on the station's own clock: ticks that started a whole tick or more behind
    /// their schedule. A station that was held up (a stall, a suspension) then runs the ticks
    /// it owes back to back; their deadlines count from each sample, so they are rarely
    /// misses.
    #[serde(default)]
    pub late_ticks: u64,
    /// The latest start of a tick behind its schedule, ns.
    #[serde(default)]
    pub max_lateness_ns: u64,
    /// Real time on the station's own clock: how often [`crate::clock::PhaseGuard`] moved the
    /// schedule by half a tick.
    #[serde(default)]
    pub phase_moves: u64,
    /// Round trips, ns: from the start of the sensor send to the command's arrival.
    pub rtt_ns: Quantiles,
    /// The round trips per power-of-two bucket: (upper bound ns, count).
    #[serde(default)]
    pub rtt_histogram: Vec<(u64, u64)>,
    pub stopped_by_signal: bool,
    /// Wall time from tick 0 to the end of the last tick, s.
    pub loop_wall_s: f64,
    /// Lockstep: wall time the run was held by the launcher ([`control_ops::PAUSE`]) while it
    /// restarted the recorder, s; part of `loop_wall_s`.
    #[serde(default)]
    pub paused_s: f64,
    /// CPU time of the station process, s.
    pub cpu_s: f64,
}

struct Ports {
    sensor: NewestWriter<SensorSample>,
    status: Publisher<StatusSample>,
    command: Subscriber<CommandSample>,
    control: Subscriber<ControlSample>,
    log: StationLog,
}

/// The log's blocks of the station: every sample it sent, every command it took (late ones
/// too) and an emulator's truth. The three go out together, samples first, then truth, then
/// commands: a log cut short (a killed station) has the sample of every command in it, and a
/// recorder that subscribed to them in the opposite order has the truth and the commands of
/// every sample it gets. They go out off the loop's path ([`Ports::off_path`]): a block of 64
/// samples takes a few µs to send, which the tick that fills it would otherwise add between
/// its sample and its valve write.
struct StationLog {
    sensor: BlockWriter<SensorSample>,
    command: BlockWriter<CommandSample>,
    truth: Option<BlockWriter<TruthSample>>,
    /// The sensor block is full; it and the others are to go out.
    due: bool,
}

impl StationLog {
    fn sensor(&mut self, s: &SensorSample) -> Result<(), BusError> {
        self.due |= self.sensor.push(s)?;
        Ok(())
    }

    fn command(&mut self, c: &CommandSample) -> Result<(), BusError> {
        // Late answers filled this block before the samples' one: those go first.
        if self.command.is_full() {
            self.sensor.flush()?;
            self.flush_truth()?;
        }
        self.command.push(c)?;
        Ok(())
    }

    fn flush_truth(&mut self) -> Result<(), BusError> {
        self.truth.as_mut().map_or(Ok(()), BlockWriter::flush)
    }

    fn truth(&mut self, t: &TruthSample) -> Result<(), BusError> {
        if let Some(log) = &mut self.truth {
            log.push(t)?;
        }
        Ok(())
    }

    /// Sends a full sensor block out, and what followed it.
    fn catch_up(&mut self) -> Result<(), BusError> {
        if std::mem::take(&mut self.due) {
            self.sensor.flush()?;
            self.flush_truth()?;
            self.command.flush()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<(), BusError> {
        self.due = true;
        self.catch_up()
    }
}

impl Ports {
    /// The tick's work that the controller does not wait for: the log's truth and the blocks
    /// that follow a block of samples. Lockstep does it while the controller computes, since
    /// the next tick follows the answer at once; real time after the answer, which would
    /// otherwise wait for it.
    fn off_path(&mut self, truth: Option<&TruthSample>) -> Result<(), BusError> {
        if let Some(truth) = truth {
            self.log.truth(truth)?;
        }
        self.log.catch_up()
    }
}

/// Runs the station until `opts.ticks` ticks are done or `shutdown` is requested. The backend
/// is in its safe state when this returns, whatever the outcome. The caller holds the rig's
/// station part ([`eha_bus::hold`]) from before it opens its hardware, so that a second
/// station of the id never touches the actuator.
pub fn run(
    bus: &Bus,
    backend: &mut dyn Backend,
    opts: &StationOptions,
    shutdown: &Shutdown,
    on_ready: impl FnOnce(),
) -> Result<StationReport, BusError> {
    let result = run_inner(bus, backend, opts, shutdown, on_ready);
    backend.safe();
    result
}

fn run_inner(
    bus: &Bus,
    backend: &mut dyn Backend,
    opts: &StationOptions,
    shutdown: &Shutdown,
    on_ready: impl FnOnce(),
) -> Result<StationReport, BusError> {
    let _shield = eha_bus::shutdown::shield().ok();
    let delivery = Delivery::for_mode(opts.lockstep, shutdown);
    let mut ports = Ports {
        sensor: bus.newest_writer::<SensorSample>().wake().create()?,
        status: bus
            .publisher::<StatusSample>()
            .delivery(&delivery)
            .create()?,
        command: bus.subscriber::<CommandSample>().buffer(64).create()?,
        control: bus
            .subscriber::<ControlSample>()
            .buffer(16)
            .reader(Reader::BestEffort)
            .create()?,
        log: StationLog {
            sensor: bus.block_writer().delivery(&delivery).create()?,
            command: bus.block_writer().delivery(&delivery).create()?,
            truth: if backend.has_truth() {
                Some(bus.block_writer().delivery(&delivery).create()?)
            } else {
                None
            },
            due: false,
        },
    };
    // Started before the station says it is ready, so that it has found the controller by
    // the first tick.
    let mut watch = ControllerWatch::start(bus.rig_id())?;
    let cfg = &opts.cfg;
    let ts = opts.ts_ns;
    let mut detectors = Detectors::new(&cfg.detectors, ts as f64 * 1e-9, opts.i_max);
    let secs = |s: f64| (s * 1e9) as u64;
    let deadline_ns = secs(cfg.deadline(ts as f64 * 1e-9));
    let lockstep_timeout_ns = secs(cfg.lockstep_timeout);
    let spin_ns = secs(cfg.spin);
    // Lockstep has no deadline to keep a core free for: poll (yielding) until the answer.
    let command_spin_ns = if opts.lockstep {
        lockstep_timeout_ns
    } else {
        secs(cfg.command_spin)
    };
    let status_every = ((cfg.status_period * 1e9) as u64 / ts).max(1);

    let mut report = StationReport {
        mode: if opts.lockstep {
            "lockstep"
        } else {
            "realtime"
        }
        .into(),
        fault: fault::describe(0),
        warned: fault::describe(0),
        ..Default::default()
    };
    let mut status = StatusSample {
        state: StationState::Starting as u32,
        ..Default::default()
    };
    ports.status.send(&status)?;
    on_ready();

    // The first tick waits for a controller: a sample nobody answers is a miss for nothing.
    let t_wait = now_ns();
    while ports.command.publishers() == 0 {
        if shutdown.requested() {
            report.stopped_by_signal = true;
            return Ok(report);
        }
        if now_ns() - t_wait > secs(cfg.connect_timeout) {
            return Err(BusError::Iox {
                what: "station start".into(),
                detail: format!(
                    "no controller publishes on {} after {} s",
                    bus.service_name("command"),
                    cfg.connect_timeout
                ),
            });
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }

    crate::clock::tight_timer_slack();
    let mut hist = RunHistogram::default();
    let mut window = Window::new(status_every as usize);
    let mut i_hold = 0.0;
    let mut answered_once = false;
    let mut consecutive: u32 = 0;
    let mut tripped: u32 = 0;
    let mut t0 = now_ns() + if opts.lockstep { 0 } else { 2 * ts };
    let paced = !opts.lockstep && !backend.external_clock();
    // Only a clock the station keeps itself can stop ([`control_ops::PAUSE`]).
    let can_pause = opts.lockstep && !backend.external_clock();
    let held_s = |since_ns: u64| now_ns().saturating_sub(since_ns) as f64 * 1e-9;
    // Moves the schedule; t0 stays the start of tick 0 for the loop's wall time.
    let mut guard = PhaseGuard::new(ts);
    status.state = StationState::Running as u32;

    let mut seq: u64 = 0;
    loop {
        if opts.ticks.is_some_and(|n| seq >= n) {
            break;
        }
        if shutdown.requested() {
            report.stopped_by_signal = shutdown.failure().is_none();
            break;
        }
        let t_tick = t0 + guard.offset_ns() + seq * ts;
        if paced {
            wait_until_ns(t_tick, spin_ns);
            let late = now_ns().saturating_sub(t_tick);
            if late >= ts {
                report.late_ticks += 1;
            }
            report.max_lateness_ns = report.max_lateness_ns.max(late);
        }
        let mut told: u32 = 0;
        if watch.gone(0) {
            told |= fault::CONTROLLER_DIED;
        }
        let mut paused_at = None;
        loop {
            while let Some(c) = ports.control.try_recv()? {
                match c.op {
                    control_ops::CONTROLLER_DIED => told |= fault::CONTROLLER_DIED,
                    // Without a controller the valve would go back to a command nobody
                    // sends, until the watchdog trips again.
                    control_ops::RESET if tripped != 0 && ports.command.publishers() == 0 => {
                        tracing::warn!(seq, "station reset refused: no controller is connected");
                    }
                    control_ops::RESET if tripped != 0 => {
                        tracing::warn!(seq, fault = %fault::describe(tripped), "station reset: resuming");
                        tripped = 0;
                        consecutive = 0;
                        // The command held before the trip is stale.
                        i_hold = 0.0;
                        status.state = StationState::Running as u32;
                        // The report keeps the fault of the last trip: the run had one.
                        status.fault = 0;
                        detectors.clear();
                        backend.resume();
                    }
                    control_ops::PAUSE if can_pause && paused_at.is_none() => {
                        tracing::info!(seq, "lockstep paused");
                        paused_at = Some(now_ns());
                    }
                    control_ops::RESUME => {
                        if let Some(t) = paused_at.take() {
                            let s = held_s(t);
                            tracing::info!(seq, "lockstep resumed after {s:.3} s");
                            report.paused_s += s;
                        }
                    }
                    _ => {}
                }
            }
            if paused_at.is_none() || shutdown.requested() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        if let Some(t) = paused_at {
            report.paused_s += held_s(t);
            report.stopped_by_signal = shutdown.failure().is_none();
            break;
        }
        let mut reading = backend.read(seq, seq * ts);
        if reading.end {
            break;
        }
        // Ticks of an external clock that this loop did not see (lost or overtaken frames)
        // went by without a fresh command too: the watchdog counts ticks, not iterations.
        let mut unseen: u32 = 0;
        if reading.sensor.seq > seq && backend.external_clock() {
            unseen = u32::try_from(reading.sensor.seq - seq).unwrap_or(u32::MAX);
            seq = reading.sensor.seq;
            if opts.ticks.is_some_and(|n| seq >= n) {
                break;
            }
        }
        reading.sensor.seq = seq;
        if tripped != 0 {
            reading.sensor.flags |= sensor_flags::SAFE;
        }
        // The round trip counts from before the send, as the socket baseline's does: the
        // controller cannot answer before the send has delivered the sample.
        let t_pub = now_ns();
        ports.sensor.send(&reading.sensor)?;
        // A full block of samples goes out before the station sends the next sample, so before
        // the controller's telemetry of its ticks (which goes out with the next tick's), and
        // before the station's other blocks ([`StationLog`]): a log cut short has the sample
        // of every tick it holds anything of.
        ports.log.sensor(&reading.sensor)?;
        // A lockstep round trip counts this too when the answer comes sooner.
        if opts.lockstep {
            ports.off_path(reading.truth.as_ref())?;
        }
        let mut new_fault = reading.fault | told;

        // Wait for command `seq`; older ones are late answers to past ticks.
        // The deadline counts from the sample, so a tick that starts late (a slow wake-up) is
        // jitter, not a miss.
        // Until the controller has answered once (its first step pays for page faults and cold
        // caches) the valve holds its initial state rather than being driven by a miss.
        let give_up = if opts.lockstep || !answered_once {
            t_pub + lockstep_timeout_ns
        } else {
            t_pub + deadline_ns
        };
        let mut answer = None;
        if tripped == 0 {
            watch.await_from(t_pub);
            match wait_for_command(
                &ports.command,
                &mut ports.log,
                seq,
                give_up,
                &mut report.late_commands,
                command_spin_ns,
                opts.lockstep,
                &mut watch,
            )? {
                Awaited::Command(cmd, t_rx) => answer = Some((cmd, t_rx)),
                Awaited::Missed => {}
                Awaited::ControllerGone => new_fault |= fault::CONTROLLER_DIED,
            }
        } else {
            // Tripped, the answers are not used but still taken off the queue: in lockstep a
            // full queue makes the controller wait to send, and then the station wait for it.
            while let Some(c) = ports.command.try_recv()? {
                ports.log.command(&c)?;
            }
        }
        match answer {
            Some((cmd, t_rx)) => {
                answered_once = true;
                report.last_answered = Some(seq);
                let rtt = t_rx.saturating_sub(t_pub);
                hist.record(rtt);
                window.record(rtt);
                if paced && guard.observe(rtt) {
                    tracing::debug!(seq, "{}: schedule moved by half a tick", PhaseGuard::rule());
                }
                consecutive = 0;
                if !cmd.i_v.is_finite() {
                    new_fault |= fault::NON_FINITE_COMMAND;
                } else {
                    i_hold = cmd.i_v;
                }
                if cmd.flags & command_flags::SAFE_REQUEST != 0 {
                    new_fault |= fault::SAFE_REQUEST;
                }
            }
            None if tripped == 0 && new_fault & fault::CONTROLLER_DIED == 0 => {
                report.deadline_misses += 1;
                consecutive = consecutive.saturating_add(1).saturating_add(unseen);
                if consecutive >= cfg.watchdog_misses {
                    new_fault |= fault::WATCHDOG;
                }
            }
            None => {}
        }
        if tripped == 0 {
            new_fault |= detectors.check(
                seq,
                &detect::Tick {
                    sensor: &reading.sensor,
                    i_v: i_hold,
                    missed: answer.is_none(),
                    command_flags: answer.map_or(0, |(c, _)| c.flags),
                },
            );
            status.warnings = detectors.warned;
        }
        let just_tripped = new_fault != 0 && tripped == 0;
        if just_tripped {
            tripped = new_fault;
            report.trips += 1;
            report.trip_seq = Some(seq);
            report.fault = fault::describe(new_fault);
            backend.safe();
            status.state = StationState::Tripped as u32;
            status.fault = new_fault;
            tracing::error!(
                seq,
                fault = %report.fault,
                "station tripped: valve in its safe state"
            );
        }
        backend.write(if tripped != 0 { 0.0 } else { i_hold });
        if let Some((cmd, _)) = &answer {
            ports.log.command(cmd)?;
        }
        if !opts.lockstep {
            ports.off_path(reading.truth.as_ref())?;
        }

        if seq % status_every == status_every - 1 || just_tripped {
            let (p50, p99, max) = window.quantiles();
            status.seq = seq;
            status.deadline_misses = report.deadline_misses;
            status.consecutive_misses = consecutive;
            status.trips = report.trips;
            status.rtt_p50_ns = p50;
            status.rtt_p99_ns = p99;
            status.rtt_max_ns = max;
            ports.status.send(&status)?;
        }
        if just_tripped {
            // The ticks up to a trip are what a lab looks at first: out now, not after up to
            // 63 more ticks, and kept if the station dies later.
            ports.log.flush()?;
        }
        if seq == 0 && !opts.lockstep {
            // A slow first answer moves the schedule instead of making the next ticks late.
            t0 = t0.max(now_ns().saturating_sub(ts / 2));
        }
        seq += 1;
    }

    report.ticks = seq;
    report.warned = fault::describe(detectors.warned);
    report.warnings = detectors.warnings;
    report.phase_moves = guard.moves();
    report.rtt_ns = hist.quantiles();
    report.rtt_histogram = hist.buckets();
    report.loop_wall_s = (now_ns().saturating_sub(t0)) as f64 * 1e-9;
    report.cpu_s = crate::clock::cpu_time_s();
    status.seq = seq.saturating_sub(1);
    if tripped == 0 {
        status.state = StationState::Safe as u32;
    }
    status.deadline_misses = report.deadline_misses;
    status.trips = report.trips;
    ports.log.flush()?;
    // The last tick's final state; a run without a tick has no tick to describe.
    if seq > 0 {
        ports.status.send(&status)?;
    }
    Ok(report)
}

/// How the wait for a tick's command ended.
enum Awaited {
    /// The command, and when it was seen (ns).
    Command(CommandSample, u64),
    Missed,
    ControllerGone,
}

/// Polls for command `seq` until `give_up` (ns): busy-polls for `spin_ns` (a controller on
/// another core answers within a few µs), then sleeps in short steps on the clock so that a
/// controller on the same core can run. It gives up at once when `watch` sees the controller
/// process exit. (A blocking wait on the command's event would be woken by the answer, but its
/// timeout has a granularity of milliseconds, too coarse for a deadline of 100 µs.)
///
/// In real time the busy-poll never calls `sched_yield`: a yield hands the core to any other
/// runnable process (the viewer or the recorder) for up to a scheduler slice, milliseconds.
/// In lockstep (`yielding`) it does, after 20 µs, so that a controller sharing the core runs.
fn wait_for_command(
    sub: &Subscriber<CommandSample>,
    log: &mut StationLog,
    seq: u64,
    give_up: u64,
    late: &mut u64,
    spin_ns: u64,
    yielding: bool,
    watch: &mut ControllerWatch,
) -> Result<Awaited, BusError> {
    const STEP_NS: u64 = 20_000;
    let start = now_ns();
    loop {
        while let Some(cmd) = sub.try_recv()? {
            if cmd.seq == seq {
                return Ok(Awaited::Command(cmd, now_ns()));
            }
            if cmd.seq < seq {
                *late += 1;
            }
            log.command(&cmd)?;
        }
        let now = now_ns();
        // After the queue: a controller that answered and then died has its answer taken.
        if watch.gone(now) {
            return Ok(Awaited::ControllerGone);
        }
        if now >= give_up {
            return Ok(Awaited::Missed);
        }
        if now - start < spin_ns {
            if yielding {
                crate::clock::poll_pause(now - start);
            } else {
                std::hint::spin_loop();
            }
        } else {
            crate::clock::sleep_until_ns(give_up.min(now + STEP_NS));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eha_msg::Reading;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    /// A run of `ticks` at 5 kHz whose watchdog trips after `watchdog_misses`.
    fn at_5_khz(ticks: u64, lockstep: bool, watchdog_misses: u32) -> StationOptions {
        StationOptions {
            ts_ns: 200_000,
            ticks: Some(ticks),
            lockstep,
            cfg: StationConfig {
                watchdog_misses,
                // The tests' loops run unoptimized on a shared machine and miss deadlines;
                // the miss-rate detector has tests of its own (`crate::detect`).
                detectors: eha_config::Detectors {
                    miss_rate: 0.9,
                    miss_window: 1.0,
                    ..Default::default()
                },
                ..Default::default()
            },
            i_max: 0.05,
        }
    }

    /// A DAQ with its own clock whose frames reach the station only every `stride` ticks (the
    /// others were lost or overtaken).
    struct SparseDaq {
        stride: u64,
    }

    impl Backend for SparseDaq {
        fn read(&mut self, seq: u64, _t_ns: u64) -> Reading {
            let tick = if seq == 0 { 0 } else { seq + self.stride - 1 };
            Reading {
                sensor: SensorSample {
                    seq: tick,
                    ..Default::default()
                },
                ..Default::default()
            }
        }
        fn write(&mut self, _i_v: f64) {}
        fn safe(&mut self) {}
        fn has_truth(&self) -> bool {
            false
        }
        fn external_clock(&self) -> bool {
            true
        }
    }

    /// An emulator-like backend on the station's clock that does one thing at tick `at`:
    /// reports `fault` (a DAQ fault), takes `stall` to read (a held-up station), or sends the
    /// launcher's word `op` on `tell` (the controller died, a pause).
    #[derive(Default)]
    struct AtTick {
        at: u64,
        fault: u32,
        stall: std::time::Duration,
        tell: Option<(eha_bus::Publisher<ControlSample>, u32)>,
    }

    impl AtTick {
        /// Sends the launcher's word `op` from `launcher` at tick `at`.
        fn telling(launcher: &Bus, at: u64, op: u32) -> Self {
            Self {
                at,
                tell: Some((launcher.publisher().create().unwrap(), op)),
                ..Default::default()
            }
        }
    }

    impl Backend for AtTick {
        fn read(&mut self, seq: u64, _t_ns: u64) -> Reading {
            let now = seq == self.at;
            if now {
                std::thread::sleep(self.stall);
                if let Some((control, op)) = &self.tell {
                    control.send(&ControlSample { seq, op: *op }).unwrap();
                }
            }
            Reading {
                sensor: SensorSample {
                    seq,
                    ..Default::default()
                },
                fault: if now { self.fault } else { 0 },
                ..Default::default()
            }
        }
        fn write(&mut self, _i_v: f64) {}
        fn safe(&mut self) {}
        fn has_truth(&self) -> bool {
            false
        }
    }

    /// A block of commands never goes out before the block of the samples they answer: when
    /// late answers fill one early, the samples held so far go out first.
    #[test]
    fn the_log_sends_samples_before_the_commands_that_answer_them() {
        let id = format!("log-{}", std::process::id());
        let bus = Bus::open(&id, "station").unwrap();
        let sensors = bus.block_reader::<SensorSample>().create().unwrap();
        let commands = bus.block_reader::<CommandSample>().create().unwrap();
        let mut log = StationLog {
            sensor: bus.block_writer().create().unwrap(),
            command: bus.block_writer().create().unwrap(),
            truth: None,
            due: false,
        };
        for seq in 0..10 {
            log.sensor(&SensorSample {
                seq,
                ..Default::default()
            })
            .unwrap();
        }
        // Every answer twice (the second one late): the command block fills at tick 31, and
        // goes out with the next answer.
        for seq in 0..=eha_msg::BLOCK as u64 {
            log.command(&CommandSample {
                seq: seq / 2,
                ..Default::default()
            })
            .unwrap();
            if seq < eha_msg::BLOCK as u64 {
                assert!(commands.try_recv().unwrap().is_none());
            }
        }
        let c = commands.try_recv().unwrap().expect("a full command block");
        let s = sensors.try_recv().unwrap().expect("the samples before it");
        assert_eq!(c.rows().len(), eha_msg::BLOCK);
        assert_eq!(
            s.rows().iter().map(|r| r.seq).collect::<Vec<_>>(),
            (0..10).collect::<Vec<_>>()
        );
    }

    /// The log's blocks go out at a trip, not a block later.
    #[test]
    fn a_trip_sends_the_log_at_once() {
        struct Watch {
            log: eha_bus::Subscriber<eha_msg::Block<SensorSample>>,
            seen_at_20: Option<u64>,
        }
        impl Backend for Watch {
            fn read(&mut self, seq: u64, _t_ns: u64) -> Reading {
                if seq == 20 {
                    let mut newest = None;
                    while let Some(b) = self.log.try_recv().unwrap() {
                        newest = b.rows().last().map(|r| r.seq).max(newest);
                    }
                    self.seen_at_20 = newest;
                }
                Reading {
                    sensor: SensorSample {
                        seq,
                        ..Default::default()
                    },
                    fault: if seq == 10 { fault::BAD_READING } else { 0 },
                    ..Default::default()
                }
            }
            fn write(&mut self, _i_v: f64) {}
            fn safe(&mut self) {}
            fn has_truth(&self) -> bool {
                false
            }
        }
        let id = format!("tripflush-{}", std::process::id());
        let bus = Bus::open(&id, "station").unwrap();
        let done = Arc::new(AtomicBool::new(false));
        let controller = controller(id.clone(), Delivery::Lossy, usize::MAX, done.clone());
        let mut backend = Watch {
            log: bus.block_reader().create().unwrap(),
            seen_at_20: None,
        };
        let report = run(
            &bus,
            &mut backend,
            &at_5_khz(30, true, 1_000),
            &Shutdown::never(),
            || {},
        )
        .unwrap();
        done.store(true, Ordering::Relaxed);
        controller.join().unwrap();
        assert_eq!(report.trip_seq, Some(10));
        assert_eq!(backend.seen_at_20, Some(10));
    }

    /// A station held up for 5 ms in real time reports the ticks it then started late and how
    /// late the latest was.
    #[test]
    fn a_held_up_station_counts_its_late_ticks() {
        let id = format!("late-{}", std::process::id());
        let bus = Bus::open(&id, "station").unwrap();
        let done = Arc::new(AtomicBool::new(false));
        let controller = controller(id.clone(), Delivery::Lossy, usize::MAX, done.clone());
        let opts = at_5_khz(500, false, 1_000);
        let mut backend = AtTick {
            at: 100,
            stall: std::time::Duration::from_millis(5),
            ..Default::default()
        };
        let report = run(&bus, &mut backend, &opts, &Shutdown::never(), || {}).unwrap();
        done.store(true, Ordering::Relaxed);
        controller.join().unwrap();
        assert_eq!(report.ticks, 500);
        // Tick 101 starts at least 4.8 ms behind; the ticks after it catch up.
        assert!(report.late_ticks >= 1, "{report:?}");
        assert!(report.max_lateness_ns >= 4_800_000, "{report:?}");
    }

    /// A controller thread that answers the first `answers` sensor samples until `done` (the
    /// controller stage answers every one, a tripped station's too: it follows the actuator).
    fn controller(
        id: String,
        delivery: Delivery,
        answers: usize,
        done: Arc<AtomicBool>,
    ) -> std::thread::JoinHandle<()> {
        std::thread::spawn(move || {
            let bus = Bus::open(&id, "controller").unwrap();
            // Subscribed before the station can start (it waits for the command publisher),
            // so sample 0 is not missed.
            let mut sensor = bus.newest_reader::<SensorSample>().create().unwrap();
            let command = bus
                .publisher::<CommandSample>()
                .delivery(&delivery)
                .create()
                .unwrap();
            let mut answered = 0;
            while !done.load(Ordering::Relaxed) {
                match sensor.try_recv() {
                    Some(s) if answered < answers => {
                        command
                            .send(&CommandSample {
                                seq: s.seq,
                                ..Default::default()
                            })
                            .unwrap();
                        answered += 1;
                    }
                    _ => std::hint::spin_loop(),
                }
            }
        })
    }

    /// In lockstep every sample waits for room in its readers' queues. A tripped station that
    /// stopped reading commands filled its command queue, the controller then waited to send,
    /// stopped reading samples, and the station waited for it: the run stalled for good.
    #[test]
    fn a_tripped_lockstep_station_runs_to_its_end() {
        let id = format!("tripped-lockstep-{}", std::process::id());
        let bus = Bus::open(&id, "station").unwrap();
        let done = Arc::new(AtomicBool::new(false));
        let stop = Shutdown::never();
        let controller = controller(
            id.clone(),
            Delivery::Lossless(stop.clone()),
            usize::MAX,
            done.clone(),
        );
        // Stalled, the run never ends (each send gives up only after LOSSLESS_PATIENCE, and the
        // next waits again); a healthy one takes well under a second, a loaded debug build's a
        // few. The guard ends a stalled run, which the assertions below then fail.
        let guard = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                std::thread::sleep(std::time::Duration::from_secs(30));
                stop.request();
            })
        };
        let opts = at_5_khz(2_000, true, StationConfig::default().watchdog_misses);
        let mut backend = AtTick {
            at: 10,
            fault: fault::DAQ_SILENCE,
            ..Default::default()
        };
        let report = run(&bus, &mut backend, &opts, &stop, || {}).unwrap();
        done.store(true, Ordering::Relaxed);
        controller.join().unwrap();
        drop(guard);
        assert!(!report.stopped_by_signal, "the run stalled after the trip");
        assert_eq!(report.ticks, 2_000);
        assert_eq!((report.trips, report.trip_seq), (1, Some(10)));
    }

    /// Told that the controller died, the station trips at the next tick, however long its
    /// watchdog, with the cause named; the answers that still come do not undo the latch.
    #[test]
    fn the_launchers_word_trips_the_station_at_once() {
        let id = format!("told-{}", std::process::id());
        let bus = Bus::open(&id, "station").unwrap();
        let launcher = Bus::open(&id, "launcher").unwrap();
        let done = Arc::new(AtomicBool::new(false));
        let stop = Shutdown::never();
        let controller = controller(
            id.clone(),
            Delivery::Lossless(stop.clone()),
            usize::MAX,
            done.clone(),
        );
        let opts = at_5_khz(100, true, 1000);
        let mut backend = AtTick::telling(&launcher, 10, control_ops::CONTROLLER_DIED);
        let report = run(&bus, &mut backend, &opts, &stop, || {}).unwrap();
        done.store(true, Ordering::Relaxed);
        controller.join().unwrap();
        assert_eq!(report.ticks, 100);
        assert_eq!((report.trips, report.trip_seq), (1, Some(11)));
        assert_eq!(report.fault, "controller-died");
    }

    /// The launcher's pause holds a lockstep station until it says resume, and the run then
    /// goes on to its end; a station in real time cannot wait and runs through it.
    #[test]
    fn lockstep_pauses_until_resumed_and_real_time_does_not() {
        for lockstep in [true, false] {
            let id = format!("pause-{lockstep}-{}", std::process::id());
            let bus = Bus::open(&id, "station").unwrap();
            let launcher = Bus::open(&id, "launcher").unwrap();
            let done = Arc::new(AtomicBool::new(false));
            let stop = Shutdown::never();
            let delivery = Delivery::for_mode(lockstep, &stop);
            let controller = controller(id.clone(), delivery, usize::MAX, done.clone());
            let opts = at_5_khz(1000, lockstep, 1000);
            let mut backend = AtTick::telling(&launcher, 10, control_ops::PAUSE);
            // A resume every 20 ms until the run ends (one before the pause changes nothing).
            let resume_id = id.clone();
            let run_done = done.clone();
            let resume = std::thread::spawn(move || {
                let bus = Bus::open(&resume_id, "resumer").unwrap();
                let control = bus.publisher().create().unwrap();
                while !run_done.load(Ordering::Relaxed) {
                    std::thread::sleep(std::time::Duration::from_millis(20));
                    let word = ControlSample {
                        seq: 0,
                        op: control_ops::RESUME,
                    };
                    control.send(&word).unwrap();
                }
            });
            let report = run(&bus, &mut backend, &opts, &stop, || {}).unwrap();
            done.store(true, Ordering::Relaxed);
            controller.join().unwrap();
            resume.join().unwrap();
            assert_eq!(report.ticks, 1000, "{report:?}");
            assert_eq!(report.trips, 0, "{report:?}");
            if lockstep {
                assert!(report.paused_s > 0.0, "{report:?}");
            } else {
                assert_eq!(report.paused_s, 0.0, "{report:?}");
            }
        }
    }

    /// A reset while no controller is connected is refused: the station stays tripped instead
    /// of resuming to a command nobody sends (and tripping again on its watchdog).
    #[test]
    fn a_reset_without_a_controller_is_refused() {
        let id = format!("reset-alone-{}", std::process::id());
        let bus = Bus::open(&id, "station").unwrap();
        let launcher = Bus::open(&id, "launcher").unwrap();
        // Answers 20 ticks, then leaves (its publisher goes with it).
        let controller_id = id.clone();
        let controller = std::thread::spawn(move || {
            let bus = Bus::open(&controller_id, "controller").unwrap();
            let mut sensor = bus.newest_reader::<SensorSample>().create().unwrap();
            let command = bus.publisher::<CommandSample>().create().unwrap();
            let mut answered = 0;
            while answered < 20 {
                if let Some(s) = sensor.try_recv() {
                    let answer = CommandSample {
                        seq: s.seq,
                        ..Default::default()
                    };
                    command.send(&answer).unwrap();
                    answered += 1;
                }
            }
        });
        let opts = at_5_khz(1000, false, 10);
        let mut backend = AtTick::telling(&launcher, 500, control_ops::RESET);
        let report = run(&bus, &mut backend, &opts, &Shutdown::never(), || {}).unwrap();
        controller.join().unwrap();
        assert_eq!(report.ticks, 1000);
        assert_eq!(
            (report.trips, report.fault.as_str()),
            (1, "watchdog"),
            "{report:?}"
        );
    }

    /// The watchdog counts ticks of the station's clock, not loop iterations: with a controller
    /// that went silent after its first answer, the station trips `watchdog_misses` ticks
    /// later even when it sees only every fourth tick of its DAQ.
    #[test]
    fn the_watchdog_counts_ticks_the_station_did_not_see() {
        let id = format!("watchdog-{}", std::process::id());
        let bus = Bus::open(&id, "station").unwrap();
        let done = Arc::new(AtomicBool::new(false));
        let controller = controller(id.clone(), Delivery::Lossy, 1, done.clone());
        let opts = at_5_khz(10_000, false, 40);
        let report = run(
            &bus,
            &mut SparseDaq { stride: 4 },
            &opts,
            &Shutdown::never(),
            || {},
        )
        .unwrap();
        done.store(true, Ordering::Relaxed);
        controller.join().unwrap();
        assert_eq!(report.trips, 1);
        assert_eq!(report.fault, "watchdog");
        // Tick 0 was answered; ticks 1..=40 were not (seen or not): the trip is at the first
        // seen tick at or after 40, not at the 40th seen tick (160).
        let trip = report.trip_seq.unwrap();
        assert!((40..44).contains(&trip), "tripped at tick {trip}");
        assert_eq!(report.deadline_misses, 10);
    }
}
