//! `eha up`: start the stages of a rig in order, supervise them, stop them in order.
//!
//! Order of start: recorder, controller, station (the station ticks only once a controller is
//! connected, and the recorder is already listening). Order of stop: the station first (its
//! valve goes to the safe state), then the controller, the recorder last (it drains its queues
//! and closes its files). Every child is reaped.

use std::io::{BufRead, BufReader};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::Context;
use eha_bus::shutdown::Shutdown;
use eha_bus::{Claim, Role, RoleLock, claim};
use eha_config::RigFile;
use eha_config::{RestartPolicy, StationKind, ViewerMode};
use eha_msg::{Stage, control_ops};

use crate::cli::UpArgs;
use crate::stages::{load_rig, run_duration};
use crate::summary;
use eha_runtime::stage::Failure;
use eha_runtime::stage::READY;

const READY_TIMEOUT: Duration = Duration::from_secs(20);
const POLL: Duration = Duration::from_millis(5);

/// What the launcher starts: a built-in stage, or an observer of `[stage.<name>]`.
#[derive(Debug, Clone, PartialEq)]
struct Part {
    stage: Stage,
    /// The built-in stage's name, or the observer's.
    name: String,
}

impl Part {
    fn builtin(stage: Stage) -> Self {
        Self {
            stage,
            name: stage.name().into(),
        }
    }
}

impl std::fmt::Display for Part {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name)
    }
}

/// A running stage.
struct Running {
    stage: Stage,
    name: String,
    child: Child,
    restarts: u32,
    ready: mpsc::Receiver<()>,
    /// Exited and judged (an optional stage the rig runs on without).
    gone: bool,
    /// Died and waits out its restart policy's backoff; the launcher keeps supervising (and
    /// answering a stop) meanwhile.
    restart: Option<Restart>,
}

#[derive(Clone, Copy)]
struct Restart {
    at: Instant,
    /// The station was told to hold lockstep until the successor reads.
    resume: bool,
}

/// What ended the run.
#[derive(Debug, PartialEq)]
enum End {
    /// The station ran its ticks and exited cleanly.
    Completed,
    /// SIGINT/SIGTERM to `eha up`.
    Signal,
    /// A stage failed and its policy did not (or could no longer) restart it.
    Failed(String),
}

struct Launcher {
    exe: PathBuf,
    rig_path: PathBuf,
    out: PathBuf,
    lockstep: bool,
    duration: f64,
    /// The viewer's sink flags (`--save FILE`, `--spawn`, `--connect URL`).
    viewer: Vec<String>,
    /// Where the io station listens, for the emulated DAQ board.
    io_bind: String,
    /// `law = "external"`: the controller's program (resolved) and its arguments.
    external: Option<(PathBuf, Vec<String>)>,
    /// The observers' programs (resolved) and arguments, by name.
    observers: std::collections::BTreeMap<String, (PathBuf, Vec<String>)>,
}

impl Launcher {
    /// Each stage's own flags besides the rig file and the run folder.
    fn stage_args(&self, stage: Stage) -> Vec<String> {
        let mut args = Vec::new();
        if stage.is_station() {
            args.extend(["--duration".to_string(), self.duration.to_string()]);
        }
        if self.lockstep
            && (stage.is_station()
                || matches!(stage, Stage::Daq | Stage::Controller | Stage::Bridge))
        {
            args.push("--lockstep".into());
        }
        match stage {
            Stage::Viewer => args.extend(self.viewer.iter().cloned()),
            Stage::Daq => args.extend(["--daq".to_string(), format!("udp://{}", self.io_bind)]),
            _ => {}
        }
        args
    }

    /// The program of `stage`: `eha` and its subcommand, or an external controller's program
    /// with its own arguments; the rig file and the flags follow either way.
    fn command(&self, part: &Part) -> Command {
        let stage = part.stage;
        let own = match stage {
            Stage::Controller => self.external.as_ref(),
            Stage::Observer => self.observers.get(&part.name),
            _ => None,
        };
        match own {
            Some((program, args)) => {
                let mut cmd = Command::new(program);
                cmd.args(args);
                cmd
            }
            _ => {
                let mut cmd = Command::new(&self.exe);
                // The emulated DAQ board is the plant emulator in another role.
                let subcommand = if stage == Stage::Daq {
                    Stage::Plant
                } else {
                    stage
                };
                cmd.arg(subcommand.name());
                cmd
            }
        }
    }

    fn spawn(&self, part: &Part, restarts: u32) -> anyhow::Result<Running> {
        let stage = part.stage;
        let mut cmd = self.command(part);
        cmd.arg(&self.rig_path)
            .arg("--out")
            .arg(&self.out)
            .args(self.stage_args(stage))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        eha_runtime::child::tied_to_this_process(&mut cmd);
        let mut child = cmd
            .spawn()
            .with_context(|| format!("starting stage {part}"))?;
        let stdout = child.stdout.take().context("stage stdout")?;
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if line.starts_with(READY) {
                    let _ = tx.send(());
                } else {
                    println!("{line}");
                }
            }
        });
        Ok(Running {
            stage,
            name: part.name.clone(),
            child,
            restarts,
            ready: rx,
            gone: false,
            restart: None,
        })
    }

    /// Starts a stage and waits for its ready line (or its early death); a stop request ends
    /// the wait, and the stage.
    /// An observer is not waited for: it reads the rig, nothing waits for it.
    fn start(&self, name: &Part, restarts: u32, shutdown: &Shutdown) -> anyhow::Result<Running> {
        let mut stage = self.spawn(name, restarts)?;
        let t0 = Instant::now();
        loop {
            if name.stage == Stage::Observer || stage.ready.try_recv().is_ok() {
                return Ok(stage);
            }
            if shutdown.requested() {
                terminate(&mut stage, Duration::from_secs(5));
                anyhow::bail!("stopped while stage {name} started");
            }
            if let Some(status) = stage.child.try_wait()? {
                anyhow::bail!(
                    "stage {name} exited before it was ready ({})",
                    describe(status)
                );
            }
            if t0.elapsed() > READY_TIMEOUT {
                terminate(&mut stage, Duration::from_secs(1));
                anyhow::bail!("stage {name} not ready after {} s", READY_TIMEOUT.as_secs());
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => "unknown status".into(),
    }
}

/// SIGTERM (and SIGCONT, so that a stage stopped by SIGSTOP or job control can act on it),
/// then SIGKILL after `grace`; always reaps.
fn terminate(stage: &mut Running, grace: Duration) -> Option<ExitStatus> {
    if let Ok(Some(status)) = stage.child.try_wait() {
        return Some(status);
    }
    // SAFETY: kill(2) on our own child's pid.
    unsafe {
        libc::kill(stage.child.id() as i32, libc::SIGTERM);
        libc::kill(stage.child.id() as i32, libc::SIGCONT);
    }
    let t0 = Instant::now();
    while t0.elapsed() < grace {
        if let Ok(Some(status)) = stage.child.try_wait() {
            return Some(status);
        }
        std::thread::sleep(POLL);
    }
    tracing::warn!(
        "stage {} did not stop within {grace:?}; killing it",
        stage.name
    );
    let _ = stage.child.kill();
    stage.child.wait().ok()
}

/// `law = "external"`: the controller's program, found as a shell would (a name with a `/`
/// from the working directory, a bare name on PATH) and checked to be an executable file,
/// with its arguments; before anything starts.
pub fn external_controller(rig: &RigFile) -> Result<Option<(PathBuf, Vec<String>)>, Failure> {
    if rig.controller.law != eha_config::LawKind::External {
        return Ok(None);
    }
    resolve("controller.command", &rig.controller.command).map(Some)
}

/// The bridge's endpoints, checked before anything starts.
pub fn check_bridge(rig: &RigFile) -> Result<(), Failure> {
    let b = &rig.bridge;
    if !b.enabled {
        return Ok(());
    }
    if b.listen.is_empty() && b.connect.is_empty() {
        return Err(Failure::Usage(
            "bridge: neither listen nor connect names an endpoint".into(),
        ));
    }
    eha_bridge::Link::bridge(b)
        .check()
        .map_err(|e| Failure::Usage(format!("bridge: {e}")))
}

/// The observers' programs, resolved like the external controller's, by name.
pub fn observers(
    rig: &RigFile,
) -> Result<std::collections::BTreeMap<String, (PathBuf, Vec<String>)>, Failure> {
    rig.stage
        .iter()
        .map(|(name, o)| {
            Ok((
                name.clone(),
                resolve(&format!("stage.{name}.command"), &o.command)?,
            ))
        })
        .collect()
}

/// `command` (under rig-file key `key`) as a program found as a shell would (a name with a `/`
/// from the working directory, a bare name on PATH) and checked to be an executable file,
/// with its arguments.
fn resolve(key: &str, command: &[String]) -> Result<(PathBuf, Vec<String>), Failure> {
    let Some((program, args)) = command.split_first() else {
        return Err(Failure::Usage(format!("{key}: empty")));
    };
    let path = find_program(program).ok_or_else(|| {
        Failure::Usage(format!(
            "{key}: {program}: not found (a path from the working directory, or a name on PATH)"
        ))
    })?;
    if !is_executable(&path) {
        return Err(Failure::Usage(format!(
            "{key}: {}: not an executable file",
            path.display()
        )));
    }
    Ok((path, args.to_vec()))
}

fn find_program(program: &str) -> Option<PathBuf> {
    if program.contains('/') {
        let path = PathBuf::from(program);
        return path
            .exists()
            .then(|| std::path::absolute(&path).unwrap_or(path));
    }
    let dirs = std::env::var_os("PATH")?;
    std::env::split_paths(&dirs)
        .map(|d| d.join(program))
        .find(|p| is_executable(p))
}

fn is_executable(path: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(path).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}

/// The stage that is the rig's station (its end is the run's end).
fn station_stage(rig: &RigFile) -> Stage {
    match rig.station.kind {
        StationKind::Emulator => Stage::Plant,
        StationKind::Io => Stage::Io,
    }
}

/// `text` as one word of a POSIX shell command line, to be pasted.
fn shell_word(text: &str) -> String {
    let plain = |c: char| c.is_ascii_alphanumeric() || "/._-+:@%,=".contains(c);
    if !text.is_empty() && text.chars().all(plain) {
        text.to_string()
    } else {
        format!("'{}'", text.replace('\'', "'\\''"))
    }
}

/// The viewer stage's sink for the rig's `[viewer]` mode, and what to tell the user at the end.
fn viewer_sink(rig: &RigFile, out: &Path) -> (Vec<String>, Option<String>) {
    let save = |why: &str| {
        let file = out.join("run.rrd");
        (
            vec!["--save".to_string(), file.display().to_string()],
            Some(format!(
                "{why}open the run with: rerun {}",
                shell_word(&file.display().to_string())
            )),
        )
    };
    match rig.viewer.mode {
        ViewerMode::Off => (Vec::new(), None),
        ViewerMode::Spawn => (vec!["--spawn".into()], None),
        ViewerMode::Connect => (vec!["--connect".into(), rig.viewer.url.clone()], None),
        // The viewer prints the page's address as it starts.
        ViewerMode::Web => (vec!["--web".into()], None),
        ViewerMode::Save => save(""),
        ViewerMode::Auto => match eha_viewer::matching_viewer() {
            Some(_) => (vec!["--spawn".into()], None),
            None => save(&format!(
                "no display or no rerun {} viewer on PATH (pip install rerun-sdk=={0}); ",
                eha_viewer::rerun::build_info().version
            )),
        },
    }
}

fn default_out(rig: &RigFile) -> PathBuf {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let stamp = eha_log::sidecar::utc_iso8601(now.as_secs()).replace([':', '-'], "");
    PathBuf::from("runs").join(format!("{stamp}-{}", rig.rig.id))
}

fn prepare_out(out: &Path) -> Result<(), Failure> {
    if out.exists() {
        let logs = eha_log::log_files(out).map_err(|e| Failure::Usage(e.to_string()))?;
        if !logs.is_empty() {
            return Err(Failure::Usage(format!(
                "{} already holds a run's logs; choose another --out",
                out.display()
            )));
        }
    }
    std::fs::create_dir_all(out).map_err(|e| Failure::Usage(format!("{}: {e}", out.display())))
}

/// A rig whose processes still run (or are still stopping) owns its id: a second one would
/// publish sensor samples and commands into the same topics, and its controller would drive
/// the first rig's valve.
///
/// The id is claimed by a lock that only a live launcher holds (so two `eha up` started in the
/// same instant cannot both pass); then the station's and controller's locks are tried, which
/// the stages of a killed launcher, or stages started by hand, hold. A viewer or recorder
/// started by hand only reads, and holds nothing.
fn claim_rig(rig_id: &str) -> Result<RoleLock, Failure> {
    let running = |role: Role, pid: Option<i32>| {
        let stage = role.name();
        let (who, how) = match pid {
            Some(p) => (
                format!("its {stage} is pid {p}"),
                format!(", or kill -INT {p}"),
            ),
            None => (format!("its {stage} is starting"), String::new()),
        };
        Failure::Failed(format!(
            "rig `{rig_id}` is already running ({who}): stop it first (Ctrl-C on its eha up{how}), or give this one another --rig-id"
        ))
    };
    let runtime = |e: eha_bus::BusError| Failure::Runtime(e.into());
    let lock = match claim(rig_id, Role::Launcher).map_err(runtime)? {
        Claim::Ours(lock) => lock,
        Claim::Theirs(pid) => return Err(running(Role::Launcher, pid)),
    };
    for role in [Role::Station, Role::Controller] {
        // A free role is let go at once, for this rig's own stage to take.
        if let Claim::Theirs(pid) = claim(rig_id, role).map_err(runtime)? {
            return Err(running(role, pid));
        }
    }
    Ok(lock)
}

pub fn up(args: &UpArgs) -> Result<(), Failure> {
    let rig = load_rig(&args.rig)?;
    let duration = run_duration(args.duration, &rig)?;
    let external = external_controller(&rig)?;
    let observers = observers(&rig)?;
    check_bridge(&rig)?;
    let _id = claim_rig(&rig.rig.id)?;
    let out = args.out.clone().unwrap_or_else(|| default_out(&rig));
    prepare_out(&out)?;
    let rig_path = out.join("rig.toml");
    std::fs::write(&rig_path, rig.to_toml())
        .map_err(|e| Failure::Usage(format!("{}: {e}", rig_path.display())))?;
    let shutdown = Shutdown::install().map_err(|e| Failure::Runtime(e.into()))?;
    let _ = eha_bus::clean_dead_nodes();

    let (viewer, open_hint) = viewer_sink(&rig, &out);
    let launcher = Launcher {
        exe: std::env::current_exe().map_err(|e| Failure::Runtime(e.into()))?,
        rig_path,
        out: out.clone(),
        lockstep: args.lockstep,
        duration,
        viewer,
        io_bind: rig.station.io.bind.clone(),
        external,
        observers,
    };
    let wall = Instant::now();
    let (end, failures, restarts) = run(&launcher, &rig, &shutdown);
    let summary = summary::build(&out, &rig, restarts, args.lockstep, wall.elapsed())
        .map_err(Failure::Runtime)?;
    summary::print(&summary, &out);
    // A viewer stopped before it opened its file left none to open.
    if let Some(hint) = open_hint.filter(|_| out.join("run.rrd").exists()) {
        println!("  {hint}");
    }
    let mut problems = failures;
    if let (Some(1..), Some(fault)) = (summary.trips, &summary.fault) {
        problems.push(format!("the station tripped ({fault})"));
    }
    if let Some(f) = &summary.recorder_fault {
        problems.push(format!("the log is incomplete: {f}"));
    }
    match end {
        End::Failed(why) => problems.insert(0, why),
        End::Completed | End::Signal => {}
    }
    if problems.is_empty() {
        Ok(())
    } else {
        Err(Failure::Failed(problems.join("; ")))
    }
}

type Restarts = std::collections::BTreeMap<String, u32>;

/// Starts, supervises and stops the stages; returns how the run ended, what failed and how
/// often each stage was restarted.
fn run(l: &Launcher, rig: &RigFile, shutdown: &Shutdown) -> (End, Vec<String>, Restarts) {
    let mut failures = Vec::new();
    let mut stages: Vec<Running> = Vec::new();
    if let Err(end) = start_all(l, rig, shutdown, &mut stages) {
        stop_all(&mut stages, &mut failures);
        return (end, failures, Restarts::new());
    }
    let end = supervise(l, rig, shutdown, &mut stages, &mut failures);
    stop_all(&mut stages, &mut failures);
    let restarts = stages
        .iter()
        .map(|s| (s.name.clone(), s.restarts))
        .collect();
    (end, failures, restarts)
}

/// The stages in the order they start: the readers first (they lose nothing), then the
/// controller, then the station, whose first tick waits for the controller.
/// The observers follow the station: they watch a rig that runs.
fn start_order(rig: &RigFile) -> Vec<Part> {
    let mut order: Vec<Stage> = Vec::new();
    if rig.recorder.enabled {
        order.push(Stage::Recorder);
    }
    if rig.viewer.mode != ViewerMode::Off {
        order.push(Stage::Viewer);
    }
    if rig.bridge.enabled {
        order.push(Stage::Bridge);
    }
    order.push(Stage::Controller);
    order.push(station_stage(rig));
    // The DAQ is the clock: it starts last, once the io station listens.
    if rig.station.kind == StationKind::Io && rig.station.io.emulated_daq {
        order.push(Stage::Daq);
    }
    let observers = rig.stage.keys().map(|name| Part {
        stage: Stage::Observer,
        name: name.clone(),
    });
    order
        .into_iter()
        .map(Part::builtin)
        .chain(observers)
        .collect()
}

fn start_all(
    l: &Launcher,
    rig: &RigFile,
    shutdown: &Shutdown,
    stages: &mut Vec<Running>,
) -> Result<(), End> {
    for part in start_order(rig) {
        match l.start(&part, 0, shutdown) {
            Ok(s) => stages.push(s),
            Err(_) if shutdown.requested() => return Err(End::Signal),
            Err(e) => return Err(End::Failed(format!("{e:#}"))),
        }
    }
    Ok(())
}

/// Watches the stages until the run ends: the station's exit, a stop request, or a stage that
/// died beyond its restart policy.
fn supervise(
    l: &Launcher,
    rig: &RigFile,
    shutdown: &Shutdown,
    stages: &mut [Running],
    failures: &mut Vec<String>,
) -> End {
    // What `eha status` shows of the stages; a rig runs without it if it cannot be opened.
    let report = StageReport::open(rig);
    let tell = |op| report.as_ref().is_some_and(|r| r.tell(op));
    let mut last_report = Instant::now();
    loop {
        if shutdown.requested() {
            return End::Signal;
        }
        if last_report.elapsed() >= STAGE_REPORT_EVERY {
            last_report = Instant::now();
            if let Some(r) = &report {
                r.publish(stages);
            }
        }
        for stage in stages.iter_mut().filter(|s| !s.gone) {
            let end = if let Some(restart) = stage.restart {
                restart_when_due(l, stage, restart, shutdown, &tell)
            } else if let Ok(Some(status)) = stage.child.try_wait() {
                on_exit(l, rig, stage, status, failures, &tell)
            } else {
                None
            };
            if let Some(end) = end {
                return end;
            }
        }
        std::thread::sleep(POLL);
    }
}

/// A stage waiting out its backoff is started again once it is due.
fn restart_when_due(
    l: &Launcher,
    stage: &mut Running,
    restart: Restart,
    shutdown: &Shutdown,
    tell: &dyn Fn(u32) -> bool,
) -> Option<End> {
    if Instant::now() < restart.at {
        return None;
    }
    let name = Part {
        stage: stage.stage,
        name: stage.name.clone(),
    };
    match l.start(&name, stage.restarts + 1, shutdown) {
        Ok(s) => *stage = s,
        Err(_) if shutdown.requested() => return Some(End::Signal),
        Err(e) => return Some(End::Failed(format!("restart of {name} failed: {e:#}"))),
    }
    if restart.resume && !tell(control_ops::RESUME) {
        return Some(End::Failed(
            "the station could not be told to resume lockstep".into(),
        ));
    }
    None
}

/// A stage exited: the station's exit ends the run; another stage is restarted by its policy,
/// or left out (the viewer), or ends the run.
fn on_exit(
    l: &Launcher,
    rig: &RigFile,
    stage: &mut Running,
    status: ExitStatus,
    failures: &mut Vec<String>,
    tell: &dyn Fn(u32) -> bool,
) -> Option<End> {
    let (kind, name) = (stage.stage, stage.name.clone());
    if kind == station_stage(rig) {
        return Some(if status.success() {
            End::Completed
        } else {
            End::Failed(format!("the station stopped ({})", describe(status)))
        });
    }
    // A dead controller's last command must not stay on the valve while the launcher restarts
    // it or stops the rig: the station trips at its next tick (and latches, so a restarted
    // controller takes over only after `eha reset`).
    let told = kind == Stage::Controller && tell(control_ops::CONTROLLER_DIED);
    let policy = restart_policy(rig, stage);
    let restarts = stage.restarts;
    if policy.restart == RestartPolicy::OnFailure && restarts < policy.max_restarts {
        // Lockstep waits for the new recorder: the ticks the dead one left in its queue are
        // lost, none after them.
        let resume = kind == Stage::Recorder && l.lockstep && tell(control_ops::PAUSE);
        // Its ports go now, not when its successor's node is created: a lockstep publisher
        // waiting for room in its queue goes on to the pause.
        let _ = eha_bus::clean_dead_nodes();
        let backoff = policy.backoff * 2f64.powi(restarts as i32);
        tracing::warn!(
            "stage {name} died ({}); restarting in {backoff:.2} s ({}/{})",
            describe(status),
            restarts + 1,
            policy.max_restarts
        );
        failures.push(format!("stage {name} died ({})", describe(status)));
        stage.restart = Some(Restart {
            at: Instant::now() + Duration::from_secs_f64(backoff),
            resume,
        });
        return None;
    }
    if matches!(kind, Stage::Viewer | Stage::Observer | Stage::Bridge) {
        // Nothing depends on the viewer, an observer or the bridge: the rig runs on without it.
        tracing::warn!("stage {name} died ({}); the rig runs on", describe(status));
        failures.push(format!("stage {name} died ({})", describe(status)));
        stage.gone = true;
        return None;
    }
    // The station trips on a dead controller when told (or on its watchdog), and on a dead
    // DAQ by its silence; give it that time before stopping it, so the log shows the trip
    // rather than a stop.
    let ticks = match kind {
        Stage::Controller if told => Some(0),
        Stage::Controller => Some(rig.station.watchdog_misses),
        Stage::Daq => Some(rig.station.io.silence_ticks),
        _ => None,
    };
    if let Some(ticks) = ticks {
        let ticks = ticks as f64 + 5.0;
        std::thread::sleep(Duration::from_secs_f64(ticks * rig.rig.ts + 0.05));
    }
    Some(End::Failed(format!(
        "stage {name} died ({})",
        describe(status)
    )))
}

/// A stage's restart policy: its `[process.<stage>]`, or an observer's own.
fn restart_policy(rig: &RigFile, stage: &Running) -> eha_config::ProcessConfig {
    match rig.stage.get(&stage.name) {
        Some(o) if stage.stage == Stage::Observer => eha_config::ProcessConfig {
            restart: o.restart,
            max_restarts: o.max_restarts,
            backoff: o.backoff,
            ..Default::default()
        },
        _ => rig.process(stage.stage),
    }
}

const STAGE_REPORT_EVERY: Duration = Duration::from_millis(200);

/// The launcher's `stages` topic, and its word to the station on `control`.
struct StageReport {
    _bus: eha_bus::Bus,
    publisher: eha_bus::Publisher<eha_msg::StageSample>,
    control: eha_bus::Publisher<eha_msg::ControlSample>,
    seq: std::cell::Cell<u64>,
}

impl StageReport {
    fn open(rig: &RigFile) -> Option<Self> {
        let opened = eha_bus::Bus::open(&rig.rig.id, "launcher").and_then(|bus| {
            let publisher = bus.publisher().create()?;
            let control = bus.publisher().create()?;
            Ok(Self {
                _bus: bus,
                publisher,
                control,
                seq: Default::default(),
            })
        });
        match opened {
            Ok(r) => Some(r),
            Err(e) => {
                tracing::warn!("no stage report for eha status: {e}");
                None
            }
        }
    }

    /// Gives the station `op` ([`eha_msg::control_ops`]); whether the word went out.
    fn tell(&self, op: u32) -> bool {
        let sample = eha_msg::ControlSample { seq: 0, op };
        self.control.subscribers() > 0 && self.control.send(&sample).is_ok()
    }

    fn publish(&self, stages: &mut [Running]) {
        use eha_msg::stage_states;
        let seq = self.seq.get() + 1;
        self.seq.set(seq);
        for s in stages.iter_mut() {
            let state = match s.child.try_wait() {
                _ if s.restart.is_some() => stage_states::RESTARTING,
                Ok(None)
                    if eha_runtime::child::proc_stat(s.child.id())
                        .is_some_and(|p| matches!(p.state, 'T' | 't')) =>
                {
                    stage_states::STOPPED
                }
                Ok(None) => stage_states::RUNNING,
                Ok(Some(status)) if status.success() => stage_states::EXITED,
                _ => stage_states::FAILED,
            };
            let _ = self.publisher.send(
                &eha_msg::StageSample {
                    seq,
                    stage: s.stage.code(),
                    pid: s.child.id(),
                    state,
                    restarts: s.restarts,
                    ..Default::default()
                }
                .with_name(&s.name),
            );
        }
    }
}

/// Station first, recorder last; every child reaped.
fn stop_all(stages: &mut [Running], failures: &mut Vec<String>) {
    // A suspended recorder (SIGSTOP, job control) drains while the loop stages stop: their last
    // sends wait a moment for room in its queues (`eha_bus::STOP_PATIENCE`).
    for s in stages.iter_mut() {
        if matches!(s.child.try_wait(), Ok(None)) {
            // SAFETY: kill(2) on our own child's pid, not yet reaped.
            unsafe { libc::kill(s.child.id() as i32, libc::SIGCONT) };
        }
    }
    for (name, grace) in [
        (Stage::Plant, Duration::from_secs(5)),
        (Stage::Io, Duration::from_secs(5)),
        (Stage::Daq, Duration::from_secs(5)),
        (Stage::Controller, Duration::from_secs(5)),
        (Stage::Observer, Duration::from_secs(5)),
        (Stage::Viewer, Duration::from_secs(10)),
        (Stage::Bridge, Duration::from_secs(10)),
        (Stage::Recorder, Duration::from_secs(60)),
    ] {
        for s in stages.iter_mut().filter(|s| s.stage == name) {
            // A stage that had already exited was judged by the supervisor.
            if !matches!(s.child.try_wait(), Ok(None)) {
                continue;
            }
            match terminate(s, grace) {
                Some(status) if status.success() => {}
                Some(status) if status.signal() == Some(libc::SIGKILL) => failures.push(format!(
                    "stage {name} did not stop within {grace:?} and was killed"
                )),
                Some(status) => failures.push(format!(
                    "stage {name} failed as it stopped ({}; its reason is above)",
                    describe(status)
                )),
                None => {}
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::shell_word;

    #[test]
    fn a_path_to_paste_is_one_shell_word() {
        assert_eq!(
            shell_word("runs/2026-default/run.rrd"),
            "runs/2026-default/run.rrd"
        );
        assert_eq!(shell_word("/tmp/my run/run.rrd"), "'/tmp/my run/run.rrd'");
        assert_eq!(shell_word("/tmp/it's/x"), r"'/tmp/it'\''s/x'");
        assert_eq!(shell_word("/tmp/ä"), "'/tmp/ä'");
        assert_eq!(shell_word(""), "''");
    }
}
