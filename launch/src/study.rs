//! `eha study`: the paper's robustness study, every case through the real processes in
//! lockstep (or in process), with a progress bar, the table at the end and the wall time.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Instant;

use eha_rig::RigFile;
use eha_study::{InProcess, Runner, Trace, Window, report};

use crate::cli::StudyArgs;
use crate::exit::Failure;
use crate::stages::load_rig;

/// Runs a case as `eha up --lockstep` and reads its log back.
struct Lockstep {
    exe: PathBuf,
    dir: PathBuf,
    rig_id: String,
    duration: f64,
}

impl Runner for Lockstep {
    fn run(&mut self, case: &str, rig: &RigFile, ticks: u64) -> Result<Trace, String> {
        let out = self.dir.join("cases").join(case);
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
        let rig_path = out.join("case.toml");
        std::fs::write(&rig_path, rig.to_toml())
            .map_err(|e| format!("{}: {e}", rig_path.display()))?;
        let o = Command::new(&self.exe)
            .arg("up")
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
            .stderr(Stdio::piped())
            .output()
            .map_err(|e| format!("case {case}: starting eha up: {e}"))?;
        if !o.status.success() {
            let err = String::from_utf8_lossy(&o.stderr);
            return Err(format!("case {case}: eha up failed: {}", err.trim()));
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

pub fn study(args: &StudyArgs) -> Result<(), Failure> {
    let rig = load_rig(&args.rig)?;
    let duration = args.duration;
    let window = Window::of(&rig, duration).map_err(Failure::Usage)?;
    let out = args.out.clone().unwrap_or_else(|| {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        let stamp = eha_rig::clock::utc_iso8601(now.as_secs()).replace([':', '-'], "");
        PathBuf::from("runs").join(format!("{stamp}-study"))
    });
    std::fs::create_dir_all(&out).map_err(|e| Failure::Usage(format!("{}: {e}", out.display())))?;
    let mode = if args.in_process {
        "in process"
    } else {
        "through the real processes in lockstep"
    };
    let t0 = Instant::now();
    let n = eha_study::cases().len() as u64;
    let bar = indicatif::ProgressBar::new(n).with_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut in_process = InProcess;
    let mut lockstep = Lockstep {
        exe: std::env::current_exe().map_err(|e| Failure::Runtime(e.into()))?,
        dir: out.clone(),
        rig_id: format!("study-{}", std::process::id()),
        duration,
    };
    let runner: &mut dyn Runner = if args.in_process {
        &mut in_process
    } else {
        &mut lockstep
    };
    let results = eha_study::run(&rig, duration, runner, |id| {
        bar.set_message(id.to_string());
        bar.inc(1);
    })
    .map_err(Failure::Failed)?;
    bar.finish_and_clear();
    let ctx = report::Context {
        rig_path: &args.rig.rig,
        mode,
        duration_s: duration,
        window,
        wall_s: t0.elapsed().as_secs_f64(),
    };
    let claims = eha_study::write(&out, &results, &ctx).map_err(Failure::Failed)?;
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
            "{} {}",
            if c.supported {
                "supported:    "
            } else {
                "not supported:"
            },
            c.claim.split_whitespace().collect::<Vec<_>>().join(" ")
        );
    }
    println!(
        "\n{} cases {mode} in {wall:.1} s wall; study.csv, study.md, fig3-5.png, study.rrd in {}",
        results.len(),
        out.display()
    );
    Ok(())
}
