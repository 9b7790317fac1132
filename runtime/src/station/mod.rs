//! The station loop (ARCHITECTURE.md, "Processes and data flow"): the clock master, and the
//! only stage that touches the actuator.
//!
//! At tick n it reads the actuator through its [`Backend`], publishes `sensor` n, waits for
//! `command` n until the deadline, and writes the command for [t_n, t_n+1). For the log's
//! readers it keeps blocks of what it sampled, the commands it took and an emulator's `truth`
//! (in lockstep while it waits for the command, in real time after the write). A missed deadline
//! holds the last command; `watchdog_misses` misses in a row, a fault reported by the backend,
//! a non-finite command or a safe request from the controller trip the station: the valve goes
//! to its safe state and stays there (the trip latches).
//!
//! A tick is a handful of phases of the private `Station`: pace, take the launcher's word, sample,
//! publish, await the command, judge (watchdog and detectors), trip, write, status.

use serde::{Deserialize, Serialize};

mod log;

use log::Ports;

use crate::clock::{PhaseGuard, now_ns, wait_until_ns};
use crate::detect::{self, Detectors};
use crate::liveness::ControllerWatch;
use crate::stats::{Quantiles, RunHistogram, Window};
use eha_bus::shutdown::Shutdown;
use eha_bus::{Bus, BusError, Delivery};
use eha_config::{RigFile, StationConfig};
use eha_msg::{
    Backend, CommandSample, SensorSample, StationState, StatusSample, TruthSample, command_flags,
    control_ops, fault, sensor_flags,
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
    let _shield = eha_bus::shutdown::shield().ok();
    let result = Station::open(bus, backend, opts, shutdown).and_then(|mut station| {
        if station.start(bus, on_ready)? {
            station.run()
        } else {
            Ok(station.report)
        }
    });
    backend.safe();
    result
}

/// The station's times, ns, from its options.
struct Timing {
    ts: u64,
    deadline: u64,
    lockstep_timeout: u64,
    spin: u64,
    /// How long the wait for a command busy-polls before it sleeps in steps.
    command_spin: u64,
    connect_timeout: u64,
    /// Status every this many ticks.
    status_every: u64,
}

impl Timing {
    fn new(opts: &StationOptions) -> Self {
        let cfg = &opts.cfg;
        let ts = opts.ts_ns;
        let secs = |s: f64| (s * 1e9) as u64;
        let lockstep_timeout = secs(cfg.lockstep_timeout);
        Self {
            ts,
            deadline: secs(cfg.deadline(ts as f64 * 1e-9)),
            lockstep_timeout,
            spin: secs(cfg.spin),
            // Lockstep has no deadline to keep a core free for: poll (yielding) until the answer.
            command_spin: if opts.lockstep {
                lockstep_timeout
            } else {
                secs(cfg.command_spin)
            },
            connect_timeout: secs(cfg.connect_timeout),
            status_every: ((cfg.status_period * 1e9) as u64 / ts).max(1),
        }
    }
}

/// Tick `seq`'s command, and its round trip from the sample's send, ns.
type Answer = Option<(CommandSample, u64)>;

/// The station between two ticks: its ports, its watch on the controller, its detectors, and
/// what the loop carries from one tick to the next.
struct Station<'a> {
    backend: &'a mut dyn Backend,
    opts: &'a StationOptions,
    shutdown: &'a Shutdown,
    ports: Ports,
    watch: ControllerWatch,
    detectors: Detectors,
    time: Timing,
    report: StationReport,
    status: StatusSample,
    hist: RunHistogram,
    window: Window,
    /// Moves the schedule; `t0` stays the start of tick 0 for the loop's wall time.
    guard: PhaseGuard,
    t0: u64,
    /// The command on the valve.
    i_hold: f64,
    answered_once: bool,
    /// Deadline misses in a row.
    consecutive: u32,
    /// The fault bits of the trip; 0 while running.
    tripped: u32,
}

impl<'a> Station<'a> {
    fn open(
        bus: &Bus,
        backend: &'a mut dyn Backend,
        opts: &'a StationOptions,
        shutdown: &'a Shutdown,
    ) -> Result<Self, BusError> {
        let ports = Ports::open(
            bus,
            &Delivery::for_mode(opts.lockstep, shutdown),
            backend.has_truth(),
        )?;
        // Started before the station says it is ready, so that it has found the controller by
        // the first tick.
        let watch = ControllerWatch::start(bus.rig_id())?;
        let time = Timing::new(opts);
        let detectors = Detectors::new(&opts.cfg.detectors, time.ts as f64 * 1e-9, opts.i_max);
        let report = StationReport {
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
        let status = StatusSample {
            state: StationState::Starting as u32,
            ..Default::default()
        };
        Ok(Self {
            window: Window::new(time.status_every as usize),
            guard: PhaseGuard::new(time.ts),
            backend,
            opts,
            shutdown,
            ports,
            watch,
            detectors,
            time,
            report,
            status,
            hist: RunHistogram::default(),
            t0: 0,
            i_hold: 0.0,
            answered_once: false,
            consecutive: 0,
            tripped: 0,
        })
    }

    /// Says it is ready, then waits for a controller (a sample nobody answers is a miss for
    /// nothing) and starts the clock. `false`: stopped before a controller came.
    fn start(&mut self, bus: &Bus, on_ready: impl FnOnce()) -> Result<bool, BusError> {
        self.ports.status.send(&self.status)?;
        on_ready();
        let t_wait = now_ns();
        while self.ports.command.publishers() == 0 {
            if self.shutdown.requested() {
                self.report.stopped_by_signal = true;
                return Ok(false);
            }
            if now_ns() - t_wait > self.time.connect_timeout {
                return Err(BusError::Iox {
                    what: "station start".into(),
                    detail: format!(
                        "no controller publishes on {} after {} s",
                        bus.service_name("command"),
                        self.opts.cfg.connect_timeout
                    ),
                });
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        crate::clock::tight_timer_slack();
        self.t0 = now_ns()
            + if self.opts.lockstep {
                0
            } else {
                2 * self.time.ts
            };
        self.status.state = StationState::Running as u32;
        Ok(true)
    }

    /// Ticks until the run's end, then the report.
    fn run(mut self) -> Result<StationReport, BusError> {
        let mut seq: u64 = 0;
        while self.due(seq) {
            self.pace(seq);
            let mut fault = if self.watch.gone(0) {
                fault::CONTROLLER_DIED
            } else {
                0
            };
            if !self.take_control(seq, &mut fault)? {
                break;
            }
            let Some((reading, unseen)) = self.sample(&mut seq) else {
                break;
            };
            let t_pub = self.publish(&reading)?;
            fault |= reading.fault;
            let answer = self.await_command(seq, t_pub, &mut fault)?;
            self.judge(seq, &reading.sensor, answer, unseen, &mut fault);
            let just_tripped = self.trip(seq, fault);
            self.write(answer, reading.truth.as_ref())?;
            self.send_status(seq, just_tripped)?;
            if seq == 0 && !self.opts.lockstep {
                // A slow first answer moves the schedule instead of making the next ticks late.
                self.t0 = self.t0.max(now_ns().saturating_sub(self.time.ts / 2));
            }
            seq += 1;
        }
        self.finish(seq)
    }

    /// Whether tick `seq` is to run: the run has ticks left and nobody asked it to stop.
    fn due(&mut self, seq: u64) -> bool {
        if self.opts.ticks.is_some_and(|n| seq >= n) {
            return false;
        }
        if self.shutdown.requested() {
            self.report.stopped_by_signal = self.shutdown.failure().is_none();
            return false;
        }
        true
    }

    fn paced(&self) -> bool {
        !self.opts.lockstep && !self.backend.external_clock()
    }

    /// Real time on the station's own clock: sleeps until tick `seq`'s start.
    fn pace(&mut self, seq: u64) {
        if !self.paced() {
            return;
        }
        let t_tick = self.t0 + self.guard.offset_ns() + seq * self.time.ts;
        wait_until_ns(t_tick, self.time.spin);
        let late = now_ns().saturating_sub(t_tick);
        if late >= self.time.ts {
            self.report.late_ticks += 1;
        }
        self.report.max_lateness_ns = self.report.max_lateness_ns.max(late);
    }

    /// The word of the launcher and of `eha reset` on `control`. A pause holds the tick here
    /// until the word to resume. `false`: the run stops (a stop request during a pause).
    fn take_control(&mut self, seq: u64, fault: &mut u32) -> Result<bool, BusError> {
        let mut paused_at = None;
        loop {
            while let Some(c) = self.ports.control.try_recv()? {
                self.obey(seq, c.op, fault, &mut paused_at);
            }
            if paused_at.is_none() || self.shutdown.requested() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        if let Some(t) = paused_at {
            self.report.paused_s += held_s(t);
            self.report.stopped_by_signal = self.shutdown.failure().is_none();
            return Ok(false);
        }
        Ok(true)
    }

    fn obey(&mut self, seq: u64, op: u32, fault: &mut u32, paused_at: &mut Option<u64>) {
        // Only a clock the station keeps itself can stop.
        let can_pause = self.opts.lockstep && !self.backend.external_clock();
        match op {
            control_ops::CONTROLLER_DIED => *fault |= fault::CONTROLLER_DIED,
            // Without a controller the valve would go back to a command nobody sends, until
            // the watchdog trips again.
            control_ops::RESET if self.tripped != 0 && self.ports.command.publishers() == 0 => {
                tracing::warn!(seq, "station reset refused: no controller is connected");
            }
            control_ops::RESET if self.tripped != 0 => self.reset(seq),
            control_ops::PAUSE if can_pause && paused_at.is_none() => {
                tracing::info!(seq, "lockstep paused");
                *paused_at = Some(now_ns());
            }
            control_ops::RESUME => {
                if let Some(t) = paused_at.take() {
                    let s = held_s(t);
                    tracing::info!(seq, "lockstep resumed after {s:.3} s");
                    self.report.paused_s += s;
                }
            }
            _ => {}
        }
    }

    /// `eha reset`: leaves the safe state.
    fn reset(&mut self, seq: u64) {
        tracing::warn!(seq, fault = %fault::describe(self.tripped), "station reset: resuming");
        self.tripped = 0;
        self.consecutive = 0;
        // The command held before the trip is stale.
        self.i_hold = 0.0;
        self.status.state = StationState::Running as u32;
        // The report keeps the fault of the last trip: the run had one.
        self.status.fault = 0;
        self.detectors.clear();
        self.backend.resume();
    }

    /// Reads the actuator for tick `seq`; `None` ends the run. A backend with its own clock
    /// may be ahead: `seq` moves on to its tick, and the ticks it skipped are returned (they
    /// went by without a fresh command too: the watchdog counts ticks, not iterations).
    fn sample(&mut self, seq: &mut u64) -> Option<(eha_msg::Reading, u32)> {
        let mut reading = self.backend.read(*seq, *seq * self.time.ts);
        if reading.end {
            return None;
        }
        let mut unseen: u32 = 0;
        if reading.sensor.seq > *seq && self.backend.external_clock() {
            unseen = u32::try_from(reading.sensor.seq - *seq).unwrap_or(u32::MAX);
            *seq = reading.sensor.seq;
            if self.opts.ticks.is_some_and(|n| *seq >= n) {
                return None;
            }
        }
        reading.sensor.seq = *seq;
        if self.tripped != 0 {
            reading.sensor.flags |= sensor_flags::SAFE;
        }
        Some((reading, unseen))
    }

    /// Sends the sample to the controller and to the log; returns when the send began.
    fn publish(&mut self, reading: &eha_msg::Reading) -> Result<u64, BusError> {
        // The round trip counts from before the send, as the socket baseline's does: the
        // controller cannot answer before the send has delivered the sample.
        let t_pub = now_ns();
        self.ports.sensor.send(&reading.sensor)?;
        // A full block of samples goes out before the station sends the next sample, so before
        // the controller's telemetry of its ticks (which goes out with the next tick's), and
        // before the station's other blocks ([`log::StationLog`]): a log cut short has the sample
        // of every tick it holds anything of.
        self.ports.log.sensor(&reading.sensor)?;
        // A lockstep round trip counts this too when the answer comes sooner.
        if self.opts.lockstep {
            self.ports.off_path(reading.truth.as_ref())?;
        }
        Ok(t_pub)
    }

    /// Waits for command `seq` (older ones are late answers to past ticks). The deadline counts
    /// from the sample, so a tick that starts late (a slow wake-up) is jitter, not a miss.
    /// Until the controller has answered once (its first step pays for page faults and cold
    /// caches) the valve holds its initial state rather than being driven by a miss.
    fn await_command(&mut self, seq: u64, t_pub: u64, fault: &mut u32) -> Result<Answer, BusError> {
        if self.tripped != 0 {
            // Tripped, the answers are not used but still taken off the queue: in lockstep a
            // full queue makes the controller wait to send, and then the station wait for it.
            while let Some(c) = self.ports.command.try_recv()? {
                self.ports.log.command(&c)?;
            }
            return Ok(None);
        }
        let patience = if self.opts.lockstep || !self.answered_once {
            self.time.lockstep_timeout
        } else {
            self.time.deadline
        };
        self.watch.await_from(t_pub);
        Ok(match self.wait_for_command(seq, t_pub + patience)? {
            Awaited::Command(cmd, t_rx) => Some((cmd, t_rx.saturating_sub(t_pub))),
            Awaited::Missed => None,
            Awaited::ControllerGone => {
                *fault |= fault::CONTROLLER_DIED;
                None
            }
        })
    }

    /// The watchdog and the detectors on tick `seq`: an answer takes the command, a miss
    /// counts towards the watchdog; what trips goes into `fault`.
    fn judge(
        &mut self,
        seq: u64,
        sensor: &SensorSample,
        answer: Answer,
        unseen: u32,
        fault: &mut u32,
    ) {
        match answer {
            Some((cmd, rtt)) => self.take_answer(seq, &cmd, rtt, fault),
            None if self.tripped == 0 && *fault & fault::CONTROLLER_DIED == 0 => {
                self.report.deadline_misses += 1;
                self.consecutive = self.consecutive.saturating_add(1).saturating_add(unseen);
                if self.consecutive >= self.opts.cfg.watchdog_misses {
                    *fault |= fault::WATCHDOG;
                }
            }
            None => {}
        }
        if self.tripped == 0 {
            *fault |= self.detectors.check(
                seq,
                &detect::Tick {
                    sensor,
                    i_v: self.i_hold,
                    missed: answer.is_none(),
                    command_flags: answer.map_or(0, |(c, _)| c.flags),
                },
            );
            self.status.warnings = self.detectors.warned;
        }
    }

    fn take_answer(&mut self, seq: u64, cmd: &CommandSample, rtt: u64, fault: &mut u32) {
        self.answered_once = true;
        self.report.last_answered = Some(seq);
        self.hist.record(rtt);
        self.window.record(rtt);
        if self.paced() && self.guard.observe(rtt) {
            tracing::debug!(seq, "{}: schedule moved by half a tick", PhaseGuard::rule());
        }
        self.consecutive = 0;
        if !cmd.i_v.is_finite() {
            *fault |= fault::NON_FINITE_COMMAND;
        } else {
            self.i_hold = cmd.i_v;
        }
        if cmd.flags & command_flags::SAFE_REQUEST != 0 {
            *fault |= fault::SAFE_REQUEST;
        }
    }

    /// A first fault trips the station: the valve goes to its safe state now and stays there
    /// (the trip latches until `eha reset`). Whether this tick tripped.
    fn trip(&mut self, seq: u64, fault: u32) -> bool {
        if fault == 0 || self.tripped != 0 {
            return false;
        }
        self.tripped = fault;
        self.report.trips += 1;
        self.report.trip_seq = Some(seq);
        self.report.fault = fault::describe(fault);
        self.backend.safe();
        self.status.state = StationState::Tripped as u32;
        self.status.fault = fault;
        tracing::error!(
            seq,
            fault = %self.report.fault,
            "station tripped: valve in its safe state"
        );
        true
    }

    /// Writes the valve for the coming tick, then logs the command it took.
    fn write(&mut self, answer: Answer, truth: Option<&TruthSample>) -> Result<(), BusError> {
        self.backend
            .write(if self.tripped != 0 { 0.0 } else { self.i_hold });
        if let Some((cmd, _)) = &answer {
            self.ports.log.command(cmd)?;
        }
        if !self.opts.lockstep {
            self.ports.off_path(truth)?;
        }
        Ok(())
    }

    /// `status` every `status_period`, and at once on a trip (with the log up to it).
    fn send_status(&mut self, seq: u64, just_tripped: bool) -> Result<(), BusError> {
        let every = self.time.status_every;
        if seq % every == every - 1 || just_tripped {
            let (p50, p99, max) = self.window.quantiles();
            let s = &mut self.status;
            s.seq = seq;
            s.deadline_misses = self.report.deadline_misses;
            s.consecutive_misses = self.consecutive;
            s.trips = self.report.trips;
            s.rtt_p50_ns = p50;
            s.rtt_p99_ns = p99;
            s.rtt_max_ns = max;
            self.ports.status.send(&self.status)?;
        }
        if just_tripped {
            // The ticks up to a trip are what a lab looks at first: out now, not after up to
            // 63 more ticks, and kept if the station dies later.
            self.ports.log.flush()?;
        }
        Ok(())
    }

    /// The report of a run that ended after `seq` ticks, and the last status.
    fn finish(mut self, seq: u64) -> Result<StationReport, BusError> {
        let r = &mut self.report;
        r.ticks = seq;
        r.warned = fault::describe(self.detectors.warned);
        r.warnings = self.detectors.warnings;
        r.phase_moves = self.guard.moves();
        r.rtt_ns = self.hist.quantiles();
        r.rtt_histogram = self.hist.buckets();
        r.loop_wall_s = (now_ns().saturating_sub(self.t0)) as f64 * 1e-9;
        r.cpu_s = crate::clock::cpu_time_s();
        let s = &mut self.status;
        s.seq = seq.saturating_sub(1);
        if self.tripped == 0 {
            s.state = StationState::Safe as u32;
        }
        s.deadline_misses = r.deadline_misses;
        s.trips = r.trips;
        self.ports.log.flush()?;
        // The last tick's final state; a run without a tick has no tick to describe.
        if seq > 0 {
            self.ports.status.send(&self.status)?;
        }
        Ok(self.report)
    }

    /// Polls for command `seq` until `give_up` (ns): busy-polls for the command spin (a
    /// controller on another core answers within a few µs), then sleeps in short steps on the
    /// clock so that a controller on the same core can run. It gives up at once when the watch
    /// sees the controller process exit. (A blocking wait on the command's event would be woken
    /// by the answer, but its timeout has a granularity of milliseconds, too coarse for a
    /// deadline of 100 µs.)
    ///
    /// In real time the busy-poll never calls `sched_yield`: a yield hands the core to any other
    /// runnable process (the viewer or the recorder) for up to a scheduler slice, milliseconds.
    /// In lockstep it does, after 20 µs, so that a controller sharing the core runs.
    fn wait_for_command(&mut self, seq: u64, give_up: u64) -> Result<Awaited, BusError> {
        const STEP_NS: u64 = 20_000;
        let start = now_ns();
        loop {
            while let Some(cmd) = self.ports.command.try_recv()? {
                if cmd.seq == seq {
                    return Ok(Awaited::Command(cmd, now_ns()));
                }
                if cmd.seq < seq {
                    self.report.late_commands += 1;
                }
                self.ports.log.command(&cmd)?;
            }
            let now = now_ns();
            // After the queue: a controller that answered and then died has its answer taken.
            if self.watch.gone(now) {
                return Ok(Awaited::ControllerGone);
            }
            if now >= give_up {
                return Ok(Awaited::Missed);
            }
            if now - start < self.time.command_spin {
                if self.opts.lockstep {
                    crate::clock::poll_pause(now - start);
                } else {
                    std::hint::spin_loop();
                }
            } else {
                crate::clock::sleep_until_ns(give_up.min(now + STEP_NS));
            }
        }
    }
}

/// How the wait for a tick's command ended.
enum Awaited {
    /// The command, and when it was seen (ns).
    Command(CommandSample, u64),
    Missed,
    ControllerGone,
}

/// Seconds since `since_ns`.
fn held_s(since_ns: u64) -> f64 {
    now_ns().saturating_sub(since_ns) as f64 * 1e-9
}

#[cfg(test)]
mod tests;
