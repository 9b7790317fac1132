//! The run summary: `DIR/summary.json` and a few human lines, from the stages' own reports
//! (`station.json`, `recorder.json`).

use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use eha_config::RigFile;
use eha_log::LogExtent;
use eha_recorder::RecorderReport;
use eha_runtime::station::StationReport;
use eha_runtime::stats::Quantiles;
use serde::Serialize;

#[derive(Debug, Serialize)]
pub struct Rtt {
    pub p50: u64,
    pub p99: u64,
    pub p999: u64,
    pub max: u64,
}

impl From<Quantiles> for Rtt {
    fn from(q: Quantiles) -> Self {
        Self {
            p50: q.p50,
            p99: q.p99,
            p999: q.p999,
            max: q.max,
        }
    }
}

impl Rtt {
    /// The printed line, in µs.
    pub fn line(&self) -> String {
        Quantiles {
            p50: self.p50,
            p99: self.p99,
            p999: self.p999,
            max: self.max,
            count: 0,
        }
        .round_trip_line()
    }
}

#[derive(Debug, Serialize)]
pub struct Peak {
    pub peak: f64,
}

#[derive(Debug, Serialize)]
pub struct PeakRms {
    pub peak: f64,
    pub rms: f64,
}

#[derive(Debug, Serialize)]
pub struct Summary {
    pub rig_id: String,
    pub ticks: u64,
    pub duration_s: f64,
    pub mode: String,
    /// Ticks of the station with no row in the log.
    pub seq_gaps: u64,
    /// These four come from the station's report; `null` when the station left none (it was
    /// killed), and `ticks` is then the last logged tick + 1.
    pub deadline_misses: Option<u64>,
    /// Real time: ticks that started a whole tick or more behind the schedule, and the
    /// latest start (the station was held up); `null` without the station's report.
    pub late_ticks: Option<u64>,
    pub max_lateness_ns: Option<u64>,
    /// Real time: how often the station moved its schedule by half a tick
    /// ([`eha_runtime::clock::PhaseGuard`]); `null` without the station's report.
    pub phase_moves: Option<u64>,
    /// Lockstep: wall time the station was held while the recorder restarted, s; `null`
    /// without the station's report.
    pub paused_s: Option<f64>,
    pub trips: Option<u32>,
    pub fault: Option<String>,
    /// The detectors set to `warn` that fired (`none` if none did), and how often.
    pub warned: Option<String>,
    pub warnings: Option<u64>,
    pub rtt_ns: Option<Rtt>,
    /// Both over the ticks in which the loop was closed (not in the station's safe state):
    /// the valve commands the station applied, and the error while it did.
    pub tracking_error_m: Option<PeakRms>,
    pub current_a: Option<Peak>,
    pub recorded_rows: u64,
    /// The recorder left no report (it was killed): `recorded_rows` counts the rows of the
    /// log files it closed, and the tracking error is not known.
    #[serde(skip)]
    pub recorder_died: bool,
    /// The log file it was writing, unreadable without its footer, renamed
    /// `*.parquet.partial` so that the run folder reads back.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub logs_set_aside: Vec<String>,
    /// Why the recorder stopped writing (a full disk), if it did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recorder_fault: Option<String>,
    /// Restarts of each stage by its `on-failure` policy.
    pub restarts: std::collections::BTreeMap<String, u32>,
    pub wall_s: f64,
}

fn read<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<Option<T>> {
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    Ok(Some(
        serde_json::from_str(&text).with_context(|| path.display().to_string())?,
    ))
}

/// The recorder's report then has only the rows of the last recorder.
fn recorder_restarted(restarts: &std::collections::BTreeMap<String, u32>) -> bool {
    restarts
        .get(eha_msg::Stage::Recorder.name())
        .is_some_and(|&n| n > 0)
}

pub fn build(
    out: &Path,
    rig: &RigFile,
    restarts: std::collections::BTreeMap<String, u32>,
    lockstep: bool,
    wall: Duration,
) -> anyhow::Result<Summary> {
    let station: Option<StationReport> = read(&out.join("station.json"))?;
    let recorder: Option<RecorderReport> = read(&out.join("recorder.json"))?;
    // A recorder that died left no report, and a restarted one reports only the rows it got
    // itself: then what the readable files hold is what was recorded.
    let restarted = recorder_restarted(&restarts);
    let whole = recorder.as_ref().filter(|_| !restarted);
    // No closed loop, no statistics (a run stopped before its first tick, or tripped at it):
    // not zeros.
    let closed = whole.filter(|r| r.closed_rows > 0);
    let mut set_aside = Vec::new();
    let logged = match (whole, rig.recorder.enabled) {
        (Some(r), _) => Some(LogExtent {
            rows: r.rows,
            last_seq: r.last_seq,
        }),
        (None, true) => {
            eha_log::set_aside_footerless(out)?;
            set_aside = eha_log::set_aside_files(out)?;
            Some(eha_log::extent(out)?)
        }
        (None, false) => None,
    };
    let ticks = match (&station, &logged) {
        (Some(st), _) => st.ticks,
        (None, Some(l)) => l.last_seq.map_or(0, |l| l + 1),
        (None, None) => 0,
    };
    let summary = Summary {
        rig_id: rig.rig.id.clone(),
        ticks,
        duration_s: ticks as f64 * rig.rig.ts,
        mode: if lockstep { "lockstep" } else { "realtime" }.into(),
        // Ticks with no row: the recorder's own count sees only the gaps between the rows it
        // got, not a head or tail it never received.
        seq_gaps: logged.as_ref().map_or(0, |l| {
            let between = recorder.as_ref().map_or(0, |r| r.seq_gaps);
            between.max(ticks.saturating_sub(l.rows))
        }),
        deadline_misses: station.as_ref().map(|st| st.deadline_misses),
        late_ticks: station.as_ref().map(|st| st.late_ticks),
        max_lateness_ns: station.as_ref().map(|st| st.max_lateness_ns),
        phase_moves: station.as_ref().map(|st| st.phase_moves),
        paused_s: station.as_ref().map(|st| st.paused_s),
        trips: station.as_ref().map(|st| st.trips),
        fault: station.as_ref().map(|st| st.fault.clone()),
        warned: station.as_ref().map(|st| st.warned.clone()),
        warnings: station.as_ref().map(|st| st.warnings),
        rtt_ns: station.as_ref().map(|st| st.rtt_ns.into()),
        tracking_error_m: closed.map(|r| PeakRms {
            peak: r.peak_error_m,
            rms: r.rms_error_m,
        }),
        current_a: closed.map(|r| Peak {
            peak: r.peak_current_a,
        }),
        recorded_rows: logged.as_ref().map_or(0, |l| l.rows),
        recorder_died: rig.recorder.enabled && recorder.is_none(),
        logs_set_aside: set_aside,
        recorder_fault: recorder.as_ref().and_then(|r| {
            r.fault.as_ref().map(|f| {
                format!(
                    "{f}; {} rows after it are not in the log{}",
                    r.rows_not_written,
                    r.partial_file.as_ref().map_or(String::new(), |p| format!(
                        " ({p}, unreadable without its footer, was removed)"
                    ))
                )
            })
        }),
        restarts,
        wall_s: wall.as_secs_f64(),
    };
    let path = out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| path.display().to_string())?;
    Ok(summary)
}

pub fn print(s: &Summary, out: &Path) {
    println!(
        "rig {}: {} ticks, {:.3} s {} in {:.2} s wall",
        s.rig_id, s.ticks, s.duration_s, s.mode, s.wall_s
    );
    if s.ticks == 0 && s.rtt_ns.is_some() {
        println!("  no tick ran: the station ended or was stopped before its first");
        println!("  logs and summary.json in {}", out.display());
        return;
    }
    if let (Some(e), Some(i)) = (&s.tracking_error_m, &s.current_a) {
        println!(
            "  tracking error: peak {:.1} µm, rms {:.1} µm; valve current peak {:.2} mA",
            e.peak * 1e6,
            e.rms * 1e6,
            i.peak * 1e3
        );
    }
    match (&s.rtt_ns, s.deadline_misses, s.trips) {
        (Some(q), Some(misses), Some(trips)) => {
            println!("  {}", q.line());
            let fault = match (&s.fault, trips) {
                (Some(f), 1..) => format!(" ({f})"),
                _ => String::new(),
            };
            println!(
                "  deadline misses {misses}, trips {trips}{fault}, recorded rows {}, seq gaps {}",
                s.recorded_rows, s.seq_gaps
            );
            if let (Some(n @ 1..), Some(names)) = (s.warnings, &s.warned) {
                println!("  detector warnings {n} ({names})");
            }
            if let (Some(n @ 1..), Some(worst)) = (s.late_ticks, s.max_lateness_ns) {
                println!(
                    "  {n} ticks started a tick or more late (the latest {:.1} ms): the station was held up",
                    worst as f64 / 1e6
                );
            }
            if let Some(n @ 1..) = s.phase_moves {
                let times = if n == 1 {
                    "once".into()
                } else {
                    format!("{n} times")
                };
                println!(
                    "  the schedule moved by half a tick {times}: {} (a stall of the machine at one phase, or load)",
                    eha_runtime::clock::PhaseGuard::rule()
                );
            }
        }
        _ => println!(
            "  the station left no report: ticks up to the last logged one; round trip, deadline misses and trips not known; recorded rows {}, seq gaps {}",
            s.recorded_rows, s.seq_gaps
        ),
    }
    let aside = |lead: &str| {
        if s.logs_set_aside.is_empty() {
            String::new()
        } else {
            format!(" ({lead}: {})", s.logs_set_aside.join(", "))
        }
    };
    if s.recorder_died {
        println!(
            "  the recorder left no report: recorded rows are those of the log files it closed{}",
            aside("the one it was writing has no footer and is set aside")
        );
    } else if recorder_restarted(&s.restarts) {
        println!(
            "  the recorder was restarted{}: recorded rows are those of the readable log files{}; tracking error and current over the whole run not known",
            match s.paused_s {
                Some(p) if p > 0.0 => format!(" (lockstep held for it {p:.2} s)"),
                _ => String::new(),
            },
            aside("set aside without a footer")
        );
    }
    if let Some(f) = &s.recorder_fault {
        println!("  recorder fault: {f}");
    }
    println!("  logs and summary.json in {}", out.display());
}

#[cfg(test)]
mod tests {
    use super::*;

    fn build_from(station: Option<&StationReport>, recorder: &RecorderReport) -> Summary {
        // One folder per call: the tests run in parallel.
        static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("eha-summary-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        if let Some(station) = station {
            std::fs::write(
                dir.join("station.json"),
                serde_json::to_string(station).unwrap(),
            )
            .unwrap();
        }
        std::fs::write(
            dir.join("recorder.json"),
            serde_json::to_string(recorder).unwrap(),
        )
        .unwrap();
        let s = build(
            &dir,
            &RigFile::default(),
            Default::default(),
            true,
            Duration::ZERO,
        )
        .unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        s
    }

    /// A tail the recorder never received is missing from the log as much as a gap between
    /// two rows; both count.
    #[test]
    fn ticks_without_a_row_are_gaps_wherever_they_are() {
        let station = StationReport {
            ticks: 100,
            ..Default::default()
        };
        let all = RecorderReport {
            rows: 100,
            ..Default::default()
        };
        assert_eq!(build_from(Some(&station), &all).seq_gaps, 0);
        let tail_lost = RecorderReport {
            rows: 90,
            last_seq: Some(89),
            ..Default::default()
        };
        assert_eq!(build_from(Some(&station), &tail_lost).seq_gaps, 10);
        let gap_inside = RecorderReport {
            rows: 97,
            seq_gaps: 3,
            ..Default::default()
        };
        assert_eq!(build_from(Some(&station), &gap_inside).seq_gaps, 3);
    }

    /// A killed station writes no report: its numbers are unknown, not zero, and the log
    /// still says how far the run got.
    #[test]
    fn a_station_without_a_report_is_not_read_as_zeros() {
        let log = RecorderReport {
            rows: 7110,
            first_seq: Some(0),
            last_seq: Some(7112),
            seq_gaps: 3,
            ..Default::default()
        };
        let s = build_from(None, &log);
        assert_eq!((s.ticks, s.seq_gaps, s.recorded_rows), (7113, 3, 7110));
        assert_eq!((s.deadline_misses, s.trips), (None, None));
        assert!(s.rtt_ns.is_none() && s.fault.is_none());
        let json = serde_json::to_value(&s).unwrap();
        assert!(
            json["trips"].is_null() && json["rtt_ns"].is_null(),
            "{json}"
        );
    }
}
