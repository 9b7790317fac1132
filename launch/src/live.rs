//! `eha set`, `eha get` and `eha status`: a running rig, from another terminal.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use eha_bus::{Bus, BusError, Reader, TuneError};
use eha_msg::tune_ops;
use eha_msg::{
    BridgeSample, Payload, Stage, StageSample, StationState, StatusSample, TuneReply, TuneRequest,
    fault, stage_states,
};

use eha_bridge::BridgeError;
use eha_bridge::remote::{Feed, Remote};

use crate::cli::{LiveArgs, RemoteArgs, ResetArgs, SetArgs, StatusArgs};
use crate::stages::load_rig;
use eha_runtime::stage::Failure;

/// How long a tool waits for a running rig to answer.
const PATIENCE: Duration = Duration::from_secs(3);

fn runtime(e: BusError) -> Failure {
    Failure::Runtime(e.into())
}

fn open(live: &LiveArgs, tool: &str) -> Result<Bus, Failure> {
    Bus::open(&live.rig_id, &format!("{tool}-{}", std::process::id())).map_err(runtime)
}

/// A remote tool's failure: a bad endpoint or a foreign layout is the user's to fix (exit 2),
/// a bridge that does not answer is exit 1.
pub fn remote_failure(e: BridgeError) -> Failure {
    match e {
        BridgeError::Usage(m) => Failure::Usage(m),
        BridgeError::Layout(m) => Failure::Usage(m.to_string()),
        BridgeError::Unreachable(m) => Failure::Failed(m),
        e => Failure::Runtime(e.into()),
    }
}

/// A client of the bridge of rig `rig_id` at `endpoint`.
pub fn connect(
    remote: &RemoteArgs,
    endpoint: &str,
    rig_id: &str,
    patience: Duration,
) -> Result<Remote, Failure> {
    Remote::connect(endpoint, rig_id, remote.tls(), patience).map_err(remote_failure)
}

/// Sends one request to the controller's tuning server and waits for its reply.
fn ask(live: &LiveArgs, op: u32, text: &str) -> Result<TuneReply, Failure> {
    if let Some(endpoint) = &live.remote.remote {
        let remote = connect(&live.remote, endpoint, &live.rig_id, PATIENCE)?;
        return remote
            .ask("tune", &TuneRequest::new(op, text), PATIENCE)
            .map_err(remote_failure);
    }
    let bus = open(live, "tune")?;
    bus.ask_controller(TuneRequest::new(op, text), PATIENCE)
        .map_err(|e| match e {
            TuneError::Bus(e) => runtime(e),
            e => Failure::Failed(e.to_string()),
        })
}

pub fn set(args: &SetArgs) -> Result<(), Failure> {
    for c in &args.changes {
        if !c.contains('=') {
            return Err(Failure::Usage(format!("`{c}`: expected KEY=VALUE")));
        }
    }
    let reply = ask(&args.live, tune_ops::SET, &args.changes.join("\n"))?;
    if reply.ok == 0 {
        return Err(Failure::Usage(format!(
            "refused, nothing changed: {}",
            reply.text()
        )));
    }
    println!("rig {}: applied from tick {}", args.live.rig_id, reply.tick);
    print!("{}", reply.text());
    Ok(())
}

pub fn get(args: &LiveArgs) -> Result<(), Failure> {
    let reply = ask(args, tune_ops::GET, "")?;
    println!("rig {} at tick {}", args.rig_id, reply.tick);
    print!("{}", reply.text());
    Ok(())
}

/// One look at the rig over `window`: the stages the launcher reports and the station's
/// status at the start and the end of the window.
struct Snapshot {
    /// By stage code, then name (the observers share a code).
    stages: BTreeMap<(u32, String), StageSample>,
    first: Option<(Instant, StatusSample)>,
    last: Option<(Instant, StatusSample)>,
    /// The bridge's newest report, if the rig has a bridge.
    bridge: Option<BridgeSample>,
    cpu: BTreeMap<u32, (f64, f64)>,
    window: Duration,
}

/// Where a status tool's samples come from: this machine's bus, or a bridge.
enum Watch {
    Local(Box<LocalWatch>),
    Remote(Feed),
}

struct LocalWatch {
    status: eha_bus::Subscriber<StatusSample>,
    stages: eha_bus::Subscriber<StageSample>,
    bridge: eha_bus::Subscriber<BridgeSample>,
}

fn best_effort<M: Payload>(bus: &Bus) -> Result<eha_bus::Subscriber<M>, Failure> {
    bus.subscriber()
        .buffer(256)
        .reader(Reader::BestEffort)
        .create()
        .map_err(runtime)
}

/// One sample a status tool reads.
enum Seen {
    Status(StatusSample),
    Stage(StageSample),
    Bridge(BridgeSample),
}

impl Watch {
    fn local(bus: &Bus) -> Result<Self, Failure> {
        Ok(Watch::Local(Box::new(LocalWatch {
            status: best_effort(bus)?,
            stages: best_effort(bus)?,
            bridge: best_effort(bus)?,
        })))
    }

    /// What has come since the last call.
    fn take(&self, seen: &mut Vec<Seen>) -> Result<(), Failure> {
        match self {
            Watch::Local(w) => {
                while let Some(s) = w.status.try_recv().map_err(runtime)? {
                    seen.push(Seen::Status(s));
                }
                while let Some(s) = w.stages.try_recv().map_err(runtime)? {
                    seen.push(Seen::Stage(s));
                }
                while let Some(s) = w.bridge.try_recv().map_err(runtime)? {
                    seen.push(Seen::Bridge(s));
                }
            }
            Watch::Remote(feed) => {
                let fail = |e| remote_failure(BridgeError::Layout(e));
                while let Some(i) = feed.try_recv().map_err(remote_failure)? {
                    match i.topic.as_str() {
                        StatusSample::TOPIC => seen.push(Seen::Status(i.decode().map_err(fail)?)),
                        StageSample::TOPIC => seen.push(Seen::Stage(i.decode().map_err(fail)?)),
                        BridgeSample::TOPIC => seen.push(Seen::Bridge(i.decode().map_err(fail)?)),
                        _ => {}
                    }
                }
            }
        }
        Ok(())
    }
}

fn snapshot(watch: &Watch, window: Duration) -> Result<Snapshot, Failure> {
    let mut snap = Snapshot {
        stages: BTreeMap::new(),
        first: None,
        last: None,
        bridge: None,
        cpu: BTreeMap::new(),
        window,
    };
    // The stages' processes are this machine's only when the bus is.
    let local = matches!(watch, Watch::Local(_));
    let t0 = Instant::now();
    let mut cpu0: BTreeMap<u32, f64> = BTreeMap::new();
    let mut seen = Vec::new();
    while t0.elapsed() < window {
        watch.take(&mut seen)?;
        for s in seen.drain(..) {
            match s {
                Seen::Status(s) => {
                    let now = Instant::now();
                    snap.first.get_or_insert((now, s));
                    snap.last = Some((now, s));
                }
                Seen::Stage(s) => {
                    if let Some(p) = eha_runtime::child::proc_stat(s.pid).filter(|_| local) {
                        cpu0.entry(s.pid).or_insert(p.cpu_s);
                    }
                    snap.stages.insert((s.stage, s.name()), s);
                }
                Seen::Bridge(b) => snap.bridge = Some(b),
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    for s in snap.stages.values() {
        if let (Some(start), Some(p)) = (cpu0.get(&s.pid), eha_runtime::child::proc_stat(s.pid)) {
            let share = (p.cpu_s - start) / window.as_secs_f64();
            snap.cpu.insert(
                s.pid,
                (share * 100.0, p.rss_bytes as f64 / (1 << 20) as f64),
            );
        }
    }
    Ok(snap)
}

fn render(rig_id: &str, snap: &Snapshot) -> String {
    let mut out = format!("rig {rig_id}\n");
    out += &format!(
        "  {:<11} {:>8}  {:<10} {:>8} {:>6} {:>9}\n",
        "stage", "pid", "state", "restarts", "cpu %", "rss MiB"
    );
    for s in snap.stages.values() {
        let (cpu, rss) = snap
            .cpu
            .get(&s.pid)
            .map_or(("-".to_string(), "-".to_string()), |(c, r)| {
                (format!("{c:.0}"), format!("{r:.1}"))
            });
        out += &format!(
            "  {:<11} {:>8}  {:<10} {:>8} {:>6} {:>9}\n",
            stage_name(s),
            s.pid,
            stage_states::name(s.state),
            s.restarts,
            cpu,
            rss
        );
    }
    match (&snap.first, &snap.last) {
        (Some((t1, a)), Some((t2, b))) => {
            let dt = t2.duration_since(*t1).as_secs_f64();
            let rate = if dt > 0.0 {
                format!("{:.0} ticks/s", (b.seq - a.seq) as f64 / dt)
            } else {
                "-".into()
            };
            let state = StationState::from_u32(b.state).map_or("?", |s| s.name());
            out += &format!(
                "  loop: station {state} (fault {}, warnings {}), tick {}, {rate}, deadline misses {} ({} in a row), trips {}\n",
                fault::describe(b.fault),
                fault::describe(b.warnings),
                b.seq,
                b.deadline_misses,
                b.consecutive_misses,
                b.trips
            );
            out += &format!(
                "  round trip (last 10 ms): p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs\n",
                b.rtt_p50_ns as f64 * 1e-3,
                b.rtt_p99_ns as f64 * 1e-3,
                b.rtt_max_ns as f64 * 1e-3
            );
        }
        _ => {
            // A lockstep station sends nothing while the launcher holds it for a new recorder.
            let held = snap.stages.values().any(|s| {
                s.state == stage_states::RESTARTING
                    && Stage::from_code(s.stage) == Some(Stage::Recorder)
            });
            out += &format!(
                "  loop: no status from the station in {:.1} s{}\n",
                snap.window.as_secs_f64(),
                if held {
                    " (a lockstep run is held while its recorder restarts)"
                } else {
                    ""
                }
            )
        }
    }
    if let Some(b) = &snap.bridge {
        out += &format!(
            "  bridge: sent {}, dropped {} (the network did not take them in time), remote subscribers {}, remote requests {} ({} refused)\n",
            b.sent,
            b.dropped,
            if b.subscribers > 0 { "yes" } else { "none" },
            b.requests,
            b.refused
        );
    }
    out
}

pub fn status(args: &StatusArgs) -> Result<(), Failure> {
    let live = &args.live;
    let (watch, _remote, at) = match &live.remote.remote {
        Some(endpoint) => {
            let remote = connect(&live.remote, endpoint, &live.rig_id, PATIENCE)?;
            let feed = remote.subscribe(1024).map_err(remote_failure)?;
            (Watch::Remote(feed), Some(remote), format!(" at {endpoint}"))
        }
        None => (Watch::local(&open(live, "status")?)?, None, String::new()),
    };
    let shutdown =
        eha_bus::shutdown::Shutdown::install().map_err(|e| Failure::Runtime(e.into()))?;
    loop {
        let snap = snapshot(
            &watch,
            Duration::from_millis(if args.watch { 1000 } else { 600 }),
        )?;
        if snap.stages.is_empty() && snap.last.is_none() {
            return Err(Failure::Failed(format!(
                "no rig runs with id {}{at} (no stage report, no station status)",
                live.rig_id
            )));
        }
        let text = render(&args.live.rig_id, &snap);
        if args.watch {
            // Clear the screen and home the cursor, as `watch` does.
            print!("\x1b[2J\x1b[H{text}");
        } else {
            print!("{text}");
        }
        if !args.watch || shutdown.requested() {
            return Ok(());
        }
    }
}

/// `eha reset`: clears a latched trip of the running station.
pub fn reset(args: &ResetArgs) -> Result<(), Failure> {
    use eha_msg::{ControlSample, control_ops};
    let rig = load_rig(&args.rig)?;
    if let Some(endpoint) = &args.remote.remote {
        return remote_reset(&args.remote, endpoint, &rig.rig.id);
    }
    let runtime = |e: eha_bus::BusError| Failure::Runtime(e.into());
    let bus = Bus::open(&rig.rig.id, &format!("reset-{}", std::process::id())).map_err(runtime)?;
    let status = bus
        .subscriber::<StatusSample>()
        .buffer(64)
        .reader(eha_bus::Reader::BestEffort)
        .create()
        .map_err(runtime)?;
    if status.publishers() == 0 {
        return Err(Failure::Failed(format!(
            "no station runs on {}",
            bus.service_name("status")
        )));
    }
    let control = bus.publisher::<ControlSample>().create().map_err(runtime)?;
    // The station refuses a reset without a controller; say why here. A controller killed
    // outside a launcher stays registered until its node is cleaned.
    let _ = eha_bus::clean_dead_nodes();
    let controllers = bus
        .publishers_of::<eha_msg::CommandSample>()
        .map_err(runtime)?;
    // The station publishes its status at about 100 Hz: 3 s without the answer is a station
    // that is not there or a fault that is still present (it trips again at once).
    let t0 = Instant::now();
    let mut sent = false;
    while t0.elapsed() < Duration::from_secs(3) {
        while let Some(s) = status.try_recv().map_err(runtime)? {
            match (StationState::from_u32(s.state), sent) {
                (Some(StationState::Running), false) => {
                    println!("the station of rig {} is not tripped", rig.rig.id);
                    return Ok(());
                }
                (Some(StationState::Tripped), false) if controllers == 0 => {
                    return Err(Failure::Failed(format!(
                        "no controller is connected to rig {}: the station stays in its safe state (reset once one runs)",
                        rig.rig.id
                    )));
                }
                (Some(StationState::Tripped), false) if control.subscribers() > 0 => {
                    control
                        .send(&ControlSample {
                            seq: s.seq,
                            op: control_ops::RESET,
                        })
                        .map_err(runtime)?;
                    sent = true;
                }
                (Some(StationState::Running), true) => {
                    println!(
                        "station of rig {} running again at tick {}",
                        rig.rig.id, s.seq
                    );
                    return Ok(());
                }
                _ => {}
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Err(Failure::Failed(if sent {
        format!(
            "the station of rig {} did not resume within 3 s (is the fault still there?)",
            rig.rig.id
        )
    } else {
        format!(
            "no status from the station of rig {} within 3 s",
            rig.rig.id
        )
    }))
}

/// A stage's name as the launcher reported it (an observer's own), or its kind's.
fn stage_name(s: &StageSample) -> String {
    match s.name() {
        n if !n.is_empty() => n,
        _ => Stage::from_code(s.stage).map_or("?", Stage::name).into(),
    }
}

/// `eha reset --remote`: the bridge clears the trip as `eha reset` does; its status says when
/// the station runs again.
fn remote_reset(remote: &RemoteArgs, endpoint: &str, rig_id: &str) -> Result<(), Failure> {
    let remote = connect(remote, endpoint, rig_id, PATIENCE)?;
    let feed = remote.subscribe(1024).map_err(remote_failure)?;
    let reply = remote
        .ask("reset", &TuneRequest::new(0, ""), PATIENCE)
        .map_err(remote_failure)?;
    if reply.ok == 0 {
        return Err(Failure::Usage(format!("refused: {}", reply.text())));
    }
    if reply.text() == "not tripped" {
        println!("the station of rig {rig_id} is not tripped");
        return Ok(());
    }
    let t0 = Instant::now();
    while t0.elapsed() < PATIENCE {
        if let Some(i) = feed
            .recv_timeout(Duration::from_millis(50))
            .map_err(remote_failure)?
            .filter(|i| i.topic == StatusSample::TOPIC)
        {
            let s: StatusSample = i
                .decode()
                .map_err(|e| remote_failure(BridgeError::Layout(e)))?;
            if s.seq > reply.tick && StationState::from_u32(s.state) == Some(StationState::Running)
            {
                println!("station of rig {rig_id} running again at tick {}", s.seq);
                return Ok(());
            }
        }
    }
    Err(Failure::Failed(format!(
        "the station of rig {rig_id} did not resume within {} s (is the fault still there?)",
        PATIENCE.as_secs()
    )))
}
