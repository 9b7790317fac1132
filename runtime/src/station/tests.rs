use super::log::StationLog;
use super::*;
use eha_msg::{ControlSample, Reading};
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
