//! `eha-study`: the paper's robustness study (§V, Figs. 3-5) as data: run every case, measure
//! it, and write the table, the claims and the figures.
//!
//! [`robustness`] asks the same question of the law's other model errors, on more than one
//! rig.
//!
//! How a case is run is the caller's: [`InProcess`] steps the closed loop in this process;
//! `eha study` also runs every case through the real processes in lockstep and reads their
//! logs back, with the same numbers.

pub mod cases;
pub mod claims;
pub mod metrics;
pub mod plots;
pub mod report;
pub mod robustness;
pub mod trace;

use std::path::Path;

use eha_config::RigFile;

pub use cases::{Case, Group, cases};
pub use metrics::{Metrics, Window};
pub use trace::Trace;

/// Runs one case's rig for `ticks` ticks.
pub trait Runner {
    fn run(&mut self, case: &str, rig: &RigFile, ticks: u64) -> Result<Trace, String>;
}

/// The closed loop in this process.
pub struct InProcess;

impl Runner for InProcess {
    fn run(&mut self, _case: &str, rig: &RigFile, ticks: u64) -> Result<Trace, String> {
        let records = eha_plant::run(rig, ticks).map_err(|e| e.to_string())?;
        Ok(Trace::from_records(&records))
    }
}

/// One case, run and measured.
pub struct CaseResult {
    pub id: &'static str,
    pub groups: &'static [Group],
    pub rig: RigFile,
    pub trace: Trace,
    pub metrics: Metrics,
}

impl CaseResult {
    pub fn in_group(&self, g: Group) -> bool {
        self.groups.contains(&g)
    }
}

/// Runs every case on `base` for `duration` s and measures it. `progress` is told each case's
/// id before it runs.
pub fn run(
    base: &RigFile,
    duration: f64,
    runner: &mut dyn Runner,
    mut progress: impl FnMut(&str),
) -> Result<Vec<CaseResult>, String> {
    Window::of(base, duration)?;
    let mut out = Vec::new();
    for case in cases() {
        progress(case.id);
        let rig = case.rig(base);
        rig.validate()
            .map_err(|e| format!("case {}: {e}", case.id))?;
        let window = Window::of(&rig, duration)?;
        let trace = runner.run(case.id, &rig, rig.rig.ticks(duration))?;
        let metrics = metrics::measure(&trace, &rig, &window);
        out.push(CaseResult {
            id: case.id,
            groups: case.groups,
            rig,
            trace,
            metrics,
        });
    }
    Ok(out)
}

/// The γ values of Fig. 3 (s/m).
pub const FIG3_GAMMAS: [f64; 4] = [5.0, 50.0, 500.0, 5000.0];

/// Writes study.csv, study.md, fig3-5.png and study.rrd into `dir`.
pub fn write(
    dir: &Path,
    results: &[CaseResult],
    ctx: &report::Context,
) -> Result<Vec<claims::Claim>, String> {
    let io = |p: &Path| {
        let p = p.display().to_string();
        move |e: std::io::Error| format!("{p}: {e}")
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let claims = claims::judge(results);
    let csv = dir.join("study.csv");
    std::fs::write(&csv, report::csv(results)).map_err(io(&csv))?;
    let md = dir.join("study.md");
    std::fs::write(&md, report::markdown(results, &claims, ctx)).map_err(io(&md))?;
    let base = &results[0].rig;
    plots::fig3(
        &dir.join("fig3.png"),
        &base.controller.estimate.sets(),
        &FIG3_GAMMAS,
    )?;
    plots::fig4(&dir.join("fig4.png"), results, &ctx.window)?;
    plots::fig5(&dir.join("fig5.png"), results, &ctx.window)?;
    rrd(&dir.join("study.rrd"), results).map_err(|e| e.to_string())?;
    Ok(claims)
}

/// Writes robustness.csv and robustness.png into `dir`, and the section of `rows` at the end
/// of its study.md.
pub fn write_robustness(dir: &Path, rows: &[robustness::Row]) -> Result<(), String> {
    let csv = dir.join("robustness.csv");
    std::fs::write(&csv, robustness::csv(rows)).map_err(|e| format!("{}: {e}", csv.display()))?;
    plots::tornado(&dir.join("robustness.png"), rows)?;
    let md = dir.join("study.md");
    let mut text = std::fs::read_to_string(&md).unwrap_or_default();
    text.push_str(&robustness::markdown(rows));
    std::fs::write(&md, text).map_err(|e| format!("{}: {e}", md.display()))
}

/// All cases in one rerun recording, one entity tree per case.
fn rrd(path: &Path, results: &[CaseResult]) -> Result<(), eha_viewer::ViewerError> {
    let rec = eha_viewer::save("eha-study", path)?;
    for r in results {
        let ts = r.rig.rig.ts;
        let t: Vec<f64> = r.trace.seq.iter().map(|s| *s as f64 * ts).collect();
        let id = r.id;
        for (entity, name, values) in [
            ("tracking/error_m", "e", &r.trace.e),
            ("tracking/x_d_m", "x_d", &r.trace.x_d),
            ("actuator/current_a", "i_v", &r.trace.i_v),
            ("friction/true_n", "F_f (plant)", &r.trace.f_true),
            ("friction/estimate_n", "F̂_f (controller)", &r.trace.f_hat),
            ("friction/velocity_m_s", "v (plant)", &r.trace.v_true),
        ] {
            let path = format!("{id}/{entity}");
            eha_viewer::name_series(&rec, &path, &format!("{id} {name}"))?;
            eha_viewer::send_series(&rec, &path, &t, values)?;
        }
    }
    rec.flush_blocking()
        .map_err(|e| eha_viewer::ViewerError::Rerun(e.to_string()))?;
    Ok(())
}
