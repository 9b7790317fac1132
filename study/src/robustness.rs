//! Beyond the paper: the same question over the other model errors a real controller has
//! (`eha study --robustness`). The law's own model (`[controller.model]`) is set wrong by a
//! factor, or the plant is given what the law neglects (a slower spool, a lower supply), on
//! each rig given (the symmetric paper rig and a single-rod one); every case is measured like
//! the paper's, against its rig's nominal case.

use std::fmt::Write as _;

use eha_config::{Action, RigFile};
use eha_model::SpoolModel;

use crate::metrics::{self, Metrics, Window};
use crate::{Runner, Trace};

/// One model error: what is wrong, and how to make a rig have it.
pub struct ModelError {
    /// Short id: the `case` column, the case's log folder.
    pub id: &'static str,
    /// In words, for the table: what the law believes or the plant does.
    pub what: &'static str,
    apply: fn(&mut RigFile),
}

impl ModelError {
    /// `base` with this error. Its station's detectors warn instead of tripping: a model error
    /// that makes the law unstable is measured over the whole run (its valve current at the
    /// limit, its error what the limit leaves), as the in-process loop, which has no station,
    /// measures it.
    pub fn rig(&self, base: &RigFile) -> RigFile {
        let mut rig = base.clone();
        (self.apply)(&mut rig);
        let d = &mut rig.station.detectors;
        for action in [
            &mut d.tracking_error_action,
            &mut d.position_action,
            &mut d.velocity_action,
            &mut d.pressure_action,
            &mut d.saturation_action,
            &mut d.miss_rate_action,
        ] {
            *action = Action::Warn;
        }
        rig
    }
}

/// The id of the case every other is compared with, and of the paper's own question.
pub const NOMINAL: &str = "nominal";
pub const FRICTION: &str = "friction-x2";

/// A second-order spool of `hz` bandwidth in the plant (ζ = 0.7); the law assumes an instant
/// one.
fn spool(rig: &mut RigFile, hz: f64) {
    rig.plant.valve.kind = SpoolModel::SecondOrder;
    rig.plant.valve.bandwidth = hz;
    rig.plant.valve.zeta = 0.7;
}

/// Every model error, the nominal case first.
pub fn errors() -> Vec<ModelError> {
    vec![
        ModelError {
            id: NOMINAL,
            what: "the law knows the actuator",
            apply: |_| {},
        },
        ModelError {
            id: "beta-x0.5",
            what: "law's β_e ×0.5",
            apply: |r| r.controller.model.beta_e = Some(0.5 * r.actuator.beta_e),
        },
        ModelError {
            id: "beta-x2",
            what: "law's β_e ×2",
            apply: |r| r.controller.model.beta_e = Some(2.0 * r.actuator.beta_e),
        },
        ModelError {
            id: "mass-x0.5",
            what: "law's m_p ×0.5",
            apply: |r| r.controller.model.m_p = Some(0.5 * r.actuator.m_p),
        },
        ModelError {
            id: "mass-x1.5",
            what: "law's m_p ×1.5",
            apply: |r| r.controller.model.m_p = Some(1.5 * r.actuator.m_p),
        },
        ModelError {
            id: "cv-x0.8",
            what: "law's C_v ×0.8",
            apply: |r| r.controller.model.c_v = Some(0.8 * r.actuator.valve.c_v()),
        },
        ModelError {
            id: "cv-x1.2",
            what: "law's C_v ×1.2",
            apply: |r| r.controller.model.c_v = Some(1.2 * r.actuator.valve.c_v()),
        },
        ModelError {
            id: "leakage-x0",
            what: "law's C_L ×0",
            apply: |r| r.controller.model.c_l = Some(0.0),
        },
        ModelError {
            id: "leakage-x10",
            what: "law's C_L ×10",
            apply: |r| r.controller.model.c_l = Some(10.0 * r.actuator.c_l),
        },
        ModelError {
            id: "supply-x0.9",
            what: "plant's p_s ×0.9; law's nominal",
            apply: |r| {
                r.controller.model.p_s = Some(r.actuator.p_s);
                r.actuator.p_s *= 0.9;
            },
        },
        ModelError {
            id: "spool-200hz",
            what: "plant's spool 200 Hz; law's instant",
            apply: |r| spool(r, 200.0),
        },
        ModelError {
            id: "spool-100hz",
            what: "plant's spool 100 Hz; law's instant",
            apply: |r| spool(r, 100.0),
        },
        ModelError {
            id: "spool-50hz",
            what: "plant's spool 50 Hz; law's instant",
            apply: |r| spool(r, 50.0),
        },
        ModelError {
            id: FRICTION,
            what: "plant's friction ×2 (the paper's question)",
            apply: |r| r.plant.friction.scale *= 2.0,
        },
    ]
}

/// One case of one rig, run and measured.
pub struct Row {
    /// The rig's id (`rig.id`).
    pub rig: String,
    pub case: &'static str,
    pub what: &'static str,
    pub metrics: Metrics,
    /// Peak error over the rig's nominal case's.
    pub ratio: f64,
}

/// Runs every model error on each of `rigs` for `duration` s. `progress` is told each case
/// before it runs.
pub fn run(
    rigs: &[RigFile],
    duration: f64,
    runner: &mut dyn Runner,
    mut progress: impl FnMut(&str),
) -> Result<Vec<Row>, String> {
    let mut rows = Vec::new();
    for base in rigs {
        let first = rows.len();
        for e in errors() {
            let name = format!("{}-{}", base.rig.id, e.id);
            progress(&name);
            let rig = e.rig(base);
            rig.validate()
                .map_err(|err| format!("case {name}: {err}"))?;
            let window = Window::of(&rig, duration)?;
            let trace: Trace = runner.run(&name, &rig, rig.rig.ticks(duration))?;
            rows.push(Row {
                rig: base.rig.id.clone(),
                case: e.id,
                what: e.what,
                metrics: metrics::measure(&trace, &rig, &window),
                ratio: f64::NAN,
            });
        }
        let nominal = rows[first].metrics.peak_error_m;
        for r in &mut rows[first..] {
            r.ratio = r.metrics.peak_error_m / nominal;
        }
    }
    Ok(rows)
}

pub const CSV_HEADER: &str = "rig,case,model_error,peak_error_m,rms_error_m,\
peak_error_near_reversal_m,peak_error_elsewhere_m,peak_current_a,saturated_ticks,peak_error_ratio";

/// robustness.csv: one row per case and rig.
pub fn csv(rows: &[Row]) -> String {
    let mut s = String::from(CSV_HEADER);
    s.push('\n');
    for r in rows {
        let m = &r.metrics;
        // `{:?}` prints the shortest text that reads back as the same f64.
        let _ = writeln!(
            s,
            "{},{},{},{:?},{:?},{:?},{:?},{:?},{},{:?}",
            r.rig,
            r.case,
            r.what,
            m.peak_error_m,
            m.rms_error_m,
            m.peak_error_near_reversal_m,
            m.peak_error_elsewhere_m,
            m.peak_current_a,
            m.saturated_ticks,
            r.ratio
        );
    }
    s
}

fn um(m: f64) -> String {
    format!("{:.1} µm", m * 1e6)
}

/// The rows of one rig, in the order of [`errors`].
fn of_rig<'a>(rows: &'a [Row], rig: &str) -> Vec<&'a Row> {
    rows.iter().filter(|r| r.rig == rig).collect()
}

/// What the table says of one rig, sentence by sentence: the model error that matters most,
/// the paper's friction question against the others, and where the worst error concentrates.
pub fn findings(rows: &[Row], rig: &str) -> Vec<String> {
    let rows = of_rig(rows, rig);
    let Some(nominal) = rows.iter().find(|r| r.case == NOMINAL) else {
        return Vec::new();
    };
    let others: Vec<&&Row> = rows.iter().filter(|r| r.case != NOMINAL).collect();
    let Some(worst) = others.iter().max_by(|a, b| a.ratio.total_cmp(&b.ratio)) else {
        return Vec::new();
    };
    let saturated = match worst.metrics.saturated_ticks {
        0 => String::new(),
        n => format!(", with the valve current at the law's limit for {n} ticks"),
    };
    let mut out = vec![format!(
        "On the {rig} rig the model error that matters most is {} ({}): a peak error of {}, {:.2}× the nominal {}{saturated}.",
        worst.case,
        worst.what,
        um(worst.metrics.peak_error_m),
        worst.ratio,
        um(nominal.metrics.peak_error_m)
    )];
    if let Some(friction) = others.iter().find(|r| r.case == FRICTION) {
        let larger: Vec<&str> = others
            .iter()
            .filter(|r| r.case != FRICTION && r.ratio > friction.ratio)
            .map(|r| r.case)
            .collect();
        out.push(format!(
            "The paper's question, the plant's friction doubled ({:.2}× nominal), is smaller than {} of the {} other model errors{}",
            friction.ratio,
            larger.len(),
            others.len() - 1,
            if larger.is_empty() { ".".to_string() } else { format!(": {}.", larger.join(", ")) }
        ));
    }
    let m = &worst.metrics;
    let place = if m.peak_error_near_reversal_m >= m.peak_error_elsewhere_m {
        "near the velocity reversals"
    } else {
        "away from the velocity reversals"
    };
    out.push(format!(
        "The error of {} concentrates {place}: {} within {:.0} ms of a reversal against {} elsewhere.",
        worst.case,
        um(m.peak_error_near_reversal_m),
        m.near_reversal_s * 1e3,
        um(m.peak_error_elsewhere_m)
    ));
    out
}

/// The section of study.md: the table of each rig and its findings.
pub fn markdown(rows: &[Row]) -> String {
    let mut s = String::from(
        "\n## Beyond friction: the controller's model errors\n\n\
         The same measurement over the errors of the law's own model (`[controller.model]`: β_e, \
         m_p, C_v, C_L) and over what it neglects in the plant (a lower supply it does not \
         read, a spool that is not instant), with the paper's friction question beside them. \
         Each case changes one thing of its rig; the ratio is its peak error over the rig's \
         nominal case's (robustness.csv, robustness.png).\n",
    );
    let mut rigs: Vec<&str> = rows.iter().map(|r| r.rig.as_str()).collect();
    rigs.dedup();
    for rig in rigs {
        let _ = writeln!(s, "\n### Rig `{rig}`\n");
        s.push_str("| case | model error | peak µm | rms µm | near reversal µm | elsewhere µm | current mA | saturated ticks | ratio |\n");
        s.push_str("| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
        for r in of_rig(rows, rig) {
            let m = &r.metrics;
            let _ = writeln!(
                s,
                "| {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2} | {} | {:.2} |",
                r.case,
                r.what,
                m.peak_error_m * 1e6,
                m.rms_error_m * 1e6,
                m.peak_error_near_reversal_m * 1e6,
                m.peak_error_elsewhere_m * 1e6,
                m.peak_current_a * 1e3,
                m.saturated_ticks,
                r.ratio
            );
        }
        s.push('\n');
        for f in findings(rows, rig) {
            let _ = writeln!(s, "- {f}");
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_case_is_a_valid_rig_of_both_cylinders() {
        let single = RigFile::load(
            std::path::Path::new(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../launch/single-rod.toml"
            )),
            &[],
        )
        .unwrap();
        for base in [RigFile::default(), single] {
            for e in errors() {
                e.rig(&base)
                    .validate()
                    .unwrap_or_else(|err| panic!("{}: {err}", e.id));
            }
        }
        // robustness.csv has no quoting.
        assert!(
            errors()
                .iter()
                .all(|e| !e.what.contains(',') && !e.id.contains(','))
        );
        let ids: Vec<&str> = errors().iter().map(|e| e.id).collect();
        assert_eq!(ids[0], NOMINAL);
        assert!(ids.contains(&FRICTION));
    }

    #[test]
    fn a_model_error_reaches_the_law_and_a_plant_error_the_plant() {
        let base = RigFile::default();
        let find = |id: &str| {
            errors()
                .into_iter()
                .find(|e| e.id == id)
                .unwrap()
                .rig(&base)
        };
        assert_eq!(find("beta-x2").actuator, base.actuator);
        assert_eq!(
            find("beta-x2").controller.model.beta_e,
            Some(2.0 * base.actuator.beta_e)
        );
        let supply = find("supply-x0.9");
        assert_eq!(supply.actuator.p_s, 0.9 * base.actuator.p_s);
        assert_eq!(supply.controller.model.p_s, Some(base.actuator.p_s));
        assert_eq!(find("spool-50hz").controller, base.controller);
    }
}
