//! Helpers for the end-to-end tests: run the real `eha` binary with a private iceoryx2 prefix
//! and rig id, read what it wrote, find and kill its stages, and clean up shared memory.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Real-time runs share two cores: one rig at a time within a test binary.
static ONE_RIG_AT_A_TIME: Mutex<()> = Mutex::new(());

pub fn exclusive() -> MutexGuard<'static, ()> {
    ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

pub fn eha() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_eha"))
}

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Test binaries are unoptimized and share two cores with the build: they stall for tens of
/// milliseconds where a release rig stalls for a few. The command watchdog of the tests is
/// 50 ms so that a trip is the one a test provokes; tests of the watchdog read the value from
/// the run's rig.toml. For the same reason the deadline-miss rate may reach 75 % of a second:
/// the unoptimized hardware path (io station, DAQ board, controller, recorder on two cores)
/// misses a third of its deadlines. A test's own `--set` comes later and wins.
pub const SLACK: [&str; 4] = [
    "--set",
    "station.watchdog_misses=250",
    "--set",
    "station.detectors.miss_rate=0.75",
];

/// A test's private world: run folder, rig id and iceoryx2 prefix. Dropping it cleans it up
/// ([`World::clean`]) and, after a passed test, removes its folder.
pub struct World {
    pub name: String,
    pub dir: PathBuf,
    pub prefix: String,
}

impl World {
    pub fn new(name: &str) -> Self {
        // A failed test's folders (kept to look at) and those of worlds held in a static
        // (never dropped) go once their process is gone.
        let dir = eha_runtime::scratch::fresh("eha-test-", name).unwrap();
        Self {
            name: name.to_string(),
            prefix: format!("ehat{}{}_", std::process::id(), name.replace('-', "")),
            dir,
        }
    }

    pub fn rig_id(&self) -> String {
        format!("t{}-{}", std::process::id(), self.name)
    }

    pub fn out(&self, run: &str) -> PathBuf {
        self.dir.join(run)
    }

    pub fn command(&self) -> Command {
        self.beside(eha())
    }

    /// `program`, run from the repository root on this world's bus (a reader beside its rig).
    pub fn beside(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new(program);
        c.current_dir(repo())
            .env("EHA_IOX2_PREFIX", &self.prefix)
            .env_remove("RUST_LOG")
            .stdin(Stdio::null());
        c
    }

    /// `eha up RIG --out DIR --rig-id ID ARGS...`, to run.
    fn up_command(&self, run: &str, args: &[&str]) -> Command {
        let mut c = self.command();
        c.arg("up")
            .arg("launch/emulator.toml")
            .arg("--out")
            .arg(self.out(run))
            .arg("--rig-id")
            .arg(self.rig_id())
            .args(SLACK)
            .args(args);
        c
    }

    /// `eha up`, waited for.
    pub fn up(&self, run: &str, args: &[&str]) -> Output {
        self.up_command(run, args).output().expect("eha runs")
    }

    /// The same, in the background.
    pub fn spawn_up(&self, run: &str, args: &[&str]) -> Child {
        self.up_command(run, args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("eha starts")
    }

    /// `eha up` with a kill -9 of `stage` once `until` returns (it is called with the run
    /// folder when both the stage and the station run), waited for.
    pub fn up_killing(
        &self,
        run: &str,
        args: &[&str],
        stage: &str,
        until: impl FnOnce(&Path),
    ) -> Output {
        let child = self.spawn_up(run, args);
        let victim = stage_pid(&self.out(run), stage);
        if let Err(e) = self.poll_status(&self.rig_id(), "station running", RUNNING_LIMIT) {
            // A graceful stop, so that its stderr says how far it got.
            kill(child.id() as i32, libc::SIGTERM);
            let o = child.wait_with_output().expect("eha ends");
            panic!("{e}\neha up ({}): {}", o.status, stderr(&o));
        }
        until(&self.out(run));
        kill(victim, libc::SIGKILL);
        child.wait_with_output().expect("eha ends")
    }

    /// `--set` flags that put `command` (a program and its arguments) in the controller's
    /// place, with the viewer off.
    pub fn external(command: &[&str]) -> Vec<String> {
        let quoted: Vec<String> = command.iter().map(|c| format!("\"{c}\"")).collect();
        [
            "--set".to_string(),
            "controller.law=\"external\"".into(),
            "--set".into(),
            format!("controller.command=[{}]", quoted.join(", ")),
            "--set".into(),
            "viewer.mode=\"off\"".into(),
        ]
        .into()
    }

    /// `eha up` in real time with a controller of one's own (`law = "external"`, in `args`)
    /// sent `signal` half a second into the loop: the process whose command line holds
    /// `program` followed by the run's rig file. Asserts the trip it must cause,
    /// `controller-died`, and exit code 1; returns the launcher's stderr.
    pub fn kill_external_controller(&self, args: &[&str], program: &str, signal: i32) -> String {
        let child = self.spawn_up("run", args);
        let dir = self.out("run");
        let own = format!("{program} {}", dir.join("rig.toml").display());
        let t0 = Instant::now();
        let victim = loop {
            if let Some(p) = pids_with(&[&own]).first() {
                break *p;
            }
            assert!(t0.elapsed() < Duration::from_secs(30), "no process {own}");
            std::thread::sleep(Duration::from_millis(10));
        };
        self.wait_running(&self.rig_id());
        std::thread::sleep(Duration::from_millis(500));
        kill(victim, signal);
        let o = child.wait_with_output().expect("eha ends");
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        let station = report(&dir, "station.json");
        assert_eq!(station["fault"], "controller-died", "{station}");
        stderr(&o)
    }

    /// Returns once the station of rig `rig_id` reports that it runs (its loop has started,
    /// however long a loaded machine took to start the stages).
    pub fn wait_running(&self, rig_id: &str) {
        self.wait_status(rig_id, "station running", RUNNING_LIMIT);
    }

    /// Polls `eha status` until it `shows` a text; fails after `limit`.
    pub fn wait_status(&self, rig_id: &str, shows: &str, limit: Duration) {
        if let Err(e) = self.poll_status(rig_id, shows, limit) {
            panic!("{e}");
        }
    }

    /// [`World::wait_status`] that says what the last `eha status` printed instead of failing.
    fn poll_status(&self, rig_id: &str, shows: &str, limit: Duration) -> Result<(), String> {
        let t0 = Instant::now();
        loop {
            let o = self
                .command()
                .args(["status", "--rig-id", rig_id])
                .output()
                .expect("eha status runs");
            let text = String::from_utf8_lossy(&o.stdout);
            if text.contains(shows) {
                return Ok(());
            }
            if t0.elapsed() >= limit {
                return Err(format!(
                    "{rig_id}: no `{shows}` in {limit:?}; the last `eha status` ({}) printed {text:?}, stderr {:?}",
                    o.status,
                    stderr(&o)
                ));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Files of this world's prefix left in /dev/shm, other than the one management file that
    /// every prefix keeps.
    pub fn shm_leftovers(&self) -> Vec<String> {
        std::fs::read_dir("/dev/shm")
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.starts_with(&self.prefix) && !n.ends_with(".global_mgmt"))
                    .collect()
            })
            .unwrap_or_default()
    }
}

impl World {
    /// `eha log export DIR --csv FILE`, which must succeed; the file's text.
    pub fn export_csv(&self, dir: &Path, csv: &Path) -> String {
        let o = self
            .command()
            .args(["log", "export"])
            .arg(dir)
            .arg("--csv")
            .arg(csv)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        std::fs::read_to_string(csv).unwrap()
    }

    /// The rig lock files of this world's prefix in iceoryx2's root folder.
    pub fn locks(&self) -> Vec<String> {
        std::fs::read_dir("/tmp/iceoryx2")
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.starts_with(&self.prefix) && n.ends_with(".lock"))
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Removes the shared-memory files of this world's prefix, and the rig's lock files beside
    /// iceoryx2's own files.
    pub fn clean(&self) {
        for dir in ["/dev/shm", "/tmp/iceoryx2"] {
            if let Ok(d) = std::fs::read_dir(dir) {
                for e in d.filter_map(|e| e.ok()) {
                    if e.file_name().to_string_lossy().starts_with(&self.prefix) {
                        let _ = std::fs::remove_file(e.path());
                    }
                }
            }
        }
    }
}

impl Drop for World {
    /// A passed test leaves nothing; a failed one keeps its run folders to look at (until the
    /// next test run).
    fn drop(&mut self) {
        self.clean();
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// How long a loaded machine may take to start a rig's stages.
const RUNNING_LIMIT: Duration = Duration::from_secs(30);

pub fn summary(dir: &Path) -> serde_json::Value {
    report(dir, "summary.json")
}

/// A run folder's JSON report `name` (`station.json`, `recorder.json`, ...).
pub fn report(dir: &Path, name: &str) -> serde_json::Value {
    let path = dir.join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// For [`World::up_killing`]: a fixed time into the run.
pub fn after(d: Duration) -> impl FnOnce(&Path) {
    move |_| std::thread::sleep(d)
}

/// Pids of the processes whose command line has every one of `needles`.
pub fn pids_with(needles: &[&str]) -> Vec<i32> {
    let mut out = Vec::new();
    let Ok(d) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in d.filter_map(|e| e.ok()) {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
        if needles.iter().all(|n| cmd.contains(n)) {
            out.push(pid);
        }
    }
    out
}

/// The pid of stage `stage` of the run in `dir`, once it exists.
pub fn stage_pid(dir: &Path, stage: &str) -> i32 {
    let dir = dir.display().to_string();
    let t0 = Instant::now();
    loop {
        let pids = pids_with(&[&format!(" {stage} "), &dir]);
        if let Some(p) = pids.first() {
            return *p;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no {stage} process for {dir}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// A launcher killed (and reaped) if it still runs when dropped, as when its test fails.
pub struct Launched(pub Child);

impl Launched {
    /// SIGTERM, then its exit status and stderr once it has stopped; fails the test if that
    /// takes over 2 minutes (a stop takes seconds).
    pub fn stop(&mut self) -> (std::process::ExitStatus, String) {
        kill(self.0.id() as i32, libc::SIGTERM);
        let t0 = Instant::now();
        let status = loop {
            if let Some(status) = self.0.try_wait().unwrap() {
                break status;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(120),
                "eha up did not stop within 2 minutes of SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        let mut err = String::new();
        if let Some(mut pipe) = self.0.stderr.take() {
            std::io::Read::read_to_string(&mut pipe, &mut err).unwrap();
        }
        (status, err)
    }
}

impl Drop for Launched {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

pub fn kill(pid: i32, signal: i32) {
    // SAFETY: kill(2) with a pid we found.
    unsafe { libc::kill(pid, signal) };
}

/// Waits until a file exists (a stage has written its first output).
pub fn wait_for_file(path: &Path) {
    let t0 = Instant::now();
    while !path.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "{} never appeared",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// A real-time case that is not about trips, run until one run of it does not trip, three
/// times at most: this VM's host holds a process for 100 ms now and then after minutes of load
/// (the test build), and a command held that long drives the actuator 5-7 mm off its
/// reference (measured: a 500-tick hold, 7.0 mm), so that a detector trips, as it should. A
/// regression that trips every run fails; each tripped attempt is printed with what held the
/// loop. `run` gets the attempt's number and
/// returns what the test goes on with and the run folder; so does this, of the untripped run.
pub fn untripped<T>(what: &str, mut run: impl FnMut(u32) -> (T, PathBuf)) -> (T, PathBuf) {
    for attempt in 1..=3 {
        let (out, dir) = run(attempt);
        let s = summary(&dir);
        if s["trips"] == 0 {
            return (out, dir);
        }
        eprintln!(
            "{what}: attempt {attempt} tripped ({}; {} deadline misses, {} late ticks, the latest {} ns late)",
            s["fault"], s["deadline_misses"], s["late_ticks"], s["max_lateness_ns"]
        );
    }
    panic!("{what}: tripped in all three attempts");
}

/// A Zenoh endpoint on loopback, on a port nothing listens on now.
pub fn free_endpoint() -> String {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    format!("tcp/127.0.0.1:{}", l.local_addr().unwrap().port())
}
