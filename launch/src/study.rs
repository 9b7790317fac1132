//! `eha study`: the paper's robustness study, every case through the real processes in
//! lockstep (or in process), with a progress bar, the table at the end and the wall time.

use std::io::Read;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use eha_bus::shutdown::Shutdown;
use eha_config::RigFile;
use eha_study::{InProcess, Runner, Trace, Window, report};

use crate::cli::StudyArgs;
use crate::stages::load_rig;
use eha_runtime::stage::Failure;

/// What a runner returns for a case that a stop request cut short.
const STOPPED: &str = "stopped by a signal";

/// Runs a case as `eha up --lockstep` and reads its log back. On a stop request the case's
/// `eha up` is stopped (SIGTERM: in order, station safe first, its log closed readable).
struct Lockstep {
    exe: PathBuf,
    dir: PathBuf,
    rig_id: String,
    duration: f64,
    shutdown: Shutdown,
}

impl Runner for Lockstep {
    fn run(&mut self, case: &str, rig: &RigFile, ticks: u64) -> Result<Trace, String> {
        let out = self.dir.join("cases").join(case);
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
        let rig_path = out.join("case.toml");
        std::fs::write(&rig_path, rig.to_toml())
            .map_err(|e| format!("{}: {e}", rig_path.display()))?;
        let mut cmd = Command::new(&self.exe);
        cmd.arg("up")
            .arg(&rig_path)
            .arg("--lockstep")
            .arg("--duration")
            .arg(self.duration.to_string())
            .arg("--rig-id")
            .arg(&self.rig_id)
            .arg("--out")
            .arg(&out)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let mut child = eha_runtime::child::tied_to_this_process(&mut cmd)
            .spawn()
            .map_err(|e| format!("case {case}: starting eha up: {e}"))?;
        let mut stderr = child.stderr.take();
        let said = std::thread::spawn(move || {
            let mut text = String::new();
            if let Some(e) = &mut stderr {
                let _ = e.read_to_string(&mut text);
            }
            text
        });
        let mut stopping = false;
        let status = loop {
            match child.try_wait() {
                Ok(Some(status)) => break status,
                Ok(None) => {}
                Err(e) => return Err(format!("case {case}: waiting for eha up: {e}")),
            }
            if self.shutdown.requested() && !stopping {
                // SAFETY: kill(2) on our own child, which is not reaped yet.
                unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
                stopping = true;
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        let said = said.join().unwrap_or_default();
        if stopping {
            return Err(STOPPED.into());
        }
        if !status.success() {
            return Err(format!("case {case}: eha up failed: {}", said.trim()));
        }
        let trace = Trace::from_log(&out).map_err(|e| format!("case {case}: {e}"))?;
        if trace.len() as u64 != ticks {
            return Err(format!(
                "case {case}: {} rows recorded, {ticks} ticks run",
                trace.len()
            ));
        }
        Ok(trace)
    }
}

/// Runs no further case once a stop is requested, and ends the one it cut short.
struct UntilStopped<'a> {
    runner: &'a mut dyn Runner,
    shutdown: &'a Shutdown,
    /// Cases run to their end.
    done: usize,
}

impl Runner for UntilStopped<'_> {
    fn run(&mut self, case: &str, rig: &RigFile, ticks: u64) -> Result<Trace, String> {
        if self.shutdown.requested() {
            return Err(STOPPED.into());
        }
        let trace = self.runner.run(case, rig, ticks)?;
        self.done += 1;
        if self.shutdown.requested() {
            return Err(STOPPED.into());
        }
        Ok(trace)
    }
}

pub fn study(args: &StudyArgs) -> Result<(), Failure> {
    let rig = load_rig(&args.rig)?;
    let duration = args.duration;
    let window = Window::of(&rig, duration).map_err(Failure::Usage)?;
    let out = args.out.clone().unwrap_or_else(|| {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        let stamp = eha_log::sidecar::utc_iso8601(now.as_secs()).replace([':', '-'], "");
        PathBuf::from("runs").join(format!("{stamp}-study"))
    });
    std::fs::create_dir_all(&out).map_err(|e| Failure::Usage(format!("{}: {e}", out.display())))?;
    let mode = if args.in_process {
        "in process"
    } else {
        "through the real processes in lockstep"
    };
    let rigs = if args.robustness {
        let single = RigFile::load(&args.single_rod, &args.rig.set)
            .map_err(|e| Failure::Usage(e.to_string()))?;
        Window::of(&single, duration)
            .map_err(|e| Failure::Usage(format!("{}: {e}", args.single_rod.display())))?;
        if single.rig.id == rig.rig.id {
            return Err(Failure::Usage(format!(
                "--single-rod {}: its rig.id `{}` is the rig's own; the tables tell the rigs apart by it",
                args.single_rod.display(),
                single.rig.id
            )));
        }
        vec![rig.clone(), single]
    } else {
        Vec::new()
    };
    let t0 = Instant::now();
    let n = (eha_study::cases().len() + rigs.len() * eha_study::robustness::errors().len()) as u64;
    let bar = indicatif::ProgressBar::new(n).with_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let shutdown = Shutdown::install().map_err(|e| Failure::Runtime(e.into()))?;
    let mut in_process = InProcess;
    let mut lockstep = Lockstep {
        exe: std::env::current_exe().map_err(|e| Failure::Runtime(e.into()))?,
        dir: out.clone(),
        rig_id: format!("study-{}", std::process::id()),
        duration,
        shutdown: shutdown.clone(),
    };
    let mut runner = UntilStopped {
        runner: if args.in_process {
            &mut in_process
        } else {
            &mut lockstep
        },
        shutdown: &shutdown,
        done: 0,
    };
    let mut progress = |id: &str| {
        bar.set_message(id.to_string());
        bar.inc(1);
    };
    let results = eha_study::run(&rig, duration, &mut runner, &mut progress).and_then(|r| {
        let rows = eha_study::robustness::run(&rigs, duration, &mut runner, &mut progress)?;
        Ok((r, rows))
    });
    let (results, robustness) = match results {
        Ok(results) => results,
        Err(_) if shutdown.requested() => {
            bar.abandon();
            let logs = if args.in_process {
                String::new()
            } else {
                format!(" (their logs are in {})", out.join("cases").display())
            };
            return Err(Failure::Failed(format!(
                "the study was stopped by a signal after {} of {n} cases{logs}: no table or figures written",
                runner.done
            )));
        }
        Err(e) => return Err(Failure::Failed(e)),
    };
    bar.finish_and_clear();
    let ctx = report::Context {
        rig_path: &args.rig.rig,
        mode,
        duration_s: duration,
        window,
        wall_s: t0.elapsed().as_secs_f64(),
    };
    let claims = eha_study::write(&out, &results, &ctx).map_err(Failure::Failed)?;
    if args.robustness {
        eha_study::write_robustness(&out, &robustness).map_err(Failure::Failed)?;
    }
    let wall = t0.elapsed().as_secs_f64();

    println!(
        "{:<18} {:>9} {:>9} {:>12} {:>12} {:>11} {:>9}",
        "case", "peak µm", "rms µm", "near rev. µm", "elsewhere µm", "current mA", "bound µm"
    );
    for r in &results {
        let m = &r.metrics;
        println!(
            "{:<18} {:>9.1} {:>9.1} {:>12.1} {:>12.1} {:>11.3} {:>9.1}",
            r.id,
            m.peak_error_m * 1e6,
            m.rms_error_m * 1e6,
            m.peak_error_near_reversal_m * 1e6,
            m.peak_error_elsewhere_m * 1e6,
            m.peak_current_a * 1e3,
            m.bound_m * 1e6
        );
    }
    println!();
    for c in &claims {
        println!(
            "{:<18} {}",
            c.verdict.label(),
            c.claim.split_whitespace().collect::<Vec<_>>().join(" ")
        );
        if let eha_study::claims::Verdict::Partly(why) = &c.verdict {
            println!("{:<18} what fails: {why}", "");
        }
    }
    print_robustness(&robustness);
    let also = if args.robustness {
        ", robustness.csv, robustness.png"
    } else {
        ""
    };
    println!(
        "\n{} cases {mode} in {wall:.1} s wall; study.csv, study.md, fig3-5.png, study.rrd{also} in {}",
        results.len() + robustness.len(),
        out.display()
    );
    Ok(())
}

fn print_robustness(rows: &[eha_study::robustness::Row]) {
    if rows.is_empty() {
        return;
    }
    println!(
        "\n{:<12} {:<14} {:>9} {:>12} {:>12} {:>7}",
        "rig", "model error", "peak µm", "near rev. µm", "elsewhere µm", "ratio"
    );
    for r in rows {
        let m = &r.metrics;
        println!(
            "{:<12} {:<14} {:>9.1} {:>12.1} {:>12.1} {:>7.2}",
            r.rig,
            r.case,
            m.peak_error_m * 1e6,
            m.peak_error_near_reversal_m * 1e6,
            m.peak_error_elsewhere_m * 1e6,
            r.ratio
        );
    }
    let mut rigs: Vec<&str> = rows.iter().map(|r| r.rig.as_str()).collect();
    rigs.dedup();
    for rig in rigs {
        for f in eha_study::robustness::findings(rows, rig) {
            println!("{f}");
        }
    }
}
