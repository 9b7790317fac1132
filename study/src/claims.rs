//! The paper's claims (§V), each judged on the study's numbers.

use crate::{CaseResult, Group};

pub struct Claim {
    /// The paper's words (or the analytic result) being checked.
    pub claim: &'static str,
    pub verdict: Verdict,
    /// The numbers that decide it.
    pub evidence: String,
}

/// What the numbers say of a claim. A claim of two halves is tested on both.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    Supported,
    /// One half holds; which one fails, and the physical reason, in one line.
    Partly(String),
    NotSupported,
}

impl Verdict {
    /// The verdict of a claim whose halves are `(holds, what fails and why)`.
    fn of(halves: &[(bool, String)]) -> Self {
        let failing: Vec<&String> = halves
            .iter()
            .filter(|(ok, _)| !ok)
            .map(|(_, w)| w)
            .collect();
        if failing.is_empty() {
            Verdict::Supported
        } else if failing.len() == halves.len() {
            Verdict::NotSupported
        } else {
            Verdict::Partly(
                failing
                    .iter()
                    .map(|w| w.as_str())
                    .collect::<Vec<_>>()
                    .join("; "),
            )
        }
    }

    pub fn label(&self) -> &'static str {
        match self {
            Verdict::Supported => "Supported.",
            Verdict::Partly(_) => "Partly supported.",
            Verdict::NotSupported => "Not supported.",
        }
    }
}

fn find<'a>(results: &'a [CaseResult], id: &str) -> Option<&'a CaseResult> {
    results.iter().find(|r| r.id == id)
}

fn um(m: f64) -> String {
    format!("{:.1} µm", m * 1e6)
}

pub fn judge(results: &[CaseResult]) -> Vec<Claim> {
    let mut out = Vec::new();
    let peak = |id: &str| find(results, id).map(|r| r.metrics.peak_error_m);
    let current = |id: &str| find(results, id).map(|r| r.metrics.peak_current_a);

    // §3.7: the friction-induced error is bounded.
    let nominal = peak("nominal").unwrap_or(f64::NAN);
    let mismatch: Vec<&CaseResult> = results
        .iter()
        .filter(|r| (r.in_group(Group::Fig4) || r.in_group(Group::Fig5)) && r.id != "nominal")
        .collect();
    let within = mismatch
        .iter()
        .all(|r| r.metrics.peak_error_m - nominal <= r.metrics.bound_m);
    out.push(Claim {
        claim: "Friction uncertainty changes the tracking error by no more than the analytic bound \
                ‖h‖₁/m · max|F_f − F̂_f| (docs/physics.md §3.7), on top of the perfect-knowledge error.",
        verdict: Verdict::of(&[(within, String::new())]),
        evidence: mismatch
            .iter()
            .map(|r| {
                format!(
                    "{}: {:+.1} µm vs bound {}",
                    r.id,
                    (r.metrics.peak_error_m - nominal) * 1e6,
                    um(r.metrics.bound_m)
                )
            })
            .collect::<Vec<_>>()
            .join("; "),
    });

    if let (Some(x2), Some(x05), Some(x0), Some(x1)) = (
        peak("friction-x2"),
        peak("friction-x0.5"),
        peak("friction-x0"),
        Some(nominal),
    ) {
        out.push(Claim {
            claim: "\"When there is more friction in the actuator than estimated by the controller ... \
                    the peak tracking error is also correspondingly higher. When there is less \
                    friction ... the peak tracking error is lower.\"",
            verdict: Verdict::of(&[
                (
                    x2 > x1,
                    format!("more friction (×2, {}) does not raise the peak above ×1 ({})", um(x2), um(x1)),
                ),
                (
                    x05 < x1 && x0 < x1,
                    format!(
                        "less friction is not lower throughout (×0.5 {}, ×0 {} against ×1 {}): the \
                         error grows with the size of the mismatch |F_f − F̂_f| whatever its sign, \
                         and ×0 leaves the whole estimate unmatched, a mismatch as large as ×2's",
                        um(x05),
                        um(x0),
                        um(x1)
                    ),
                ),
            ]),
            evidence: format!(
                "peak error ×2 {}, ×1 {}, ×0.5 {}, ×0 {}",
                um(x2),
                um(x1),
                um(x05),
                um(x0)
            ),
        });
    }

    let fig4: Vec<&CaseResult> = results.iter().filter(|r| r.in_group(Group::Fig4)).collect();
    if let (Some(i2), Some(i1)) = (current("friction-x2"), current("nominal")) {
        let worst = fig4
            .iter()
            .map(|r| (r.metrics.peak_current_a - i1).abs() / i1)
            .fold(0.0, f64::max);
        out.push(Claim {
            claim: "\"When there is more friction in the actuator than estimated ..., slightly higher \
                    control current is required\" (every Fig. 4 case within 2 % of the nominal \
                    peak current, docs/physics.md §7.11).",
            verdict: Verdict::of(&[
                (
                    i2 > i1,
                    format!(
                        "×2 needs no more current than ×1 ({:.3} against {:.3} mA): the current \
                         follows the pressure the load needs, and friction is a small part of it",
                        i2 * 1e3,
                        i1 * 1e3
                    ),
                ),
                (
                    worst < 0.02,
                    format!(
                        "not slightly: a Fig. 4 case departs {:.2} % from the nominal peak current",
                        worst * 100.0
                    ),
                ),
            ]),
            evidence: format!(
                "peak current ×2 {:.3} mA vs ×1 {:.3} mA; largest departure over Fig. 4 {:.2} %",
                i2 * 1e3,
                i1 * 1e3,
                worst * 100.0
            ),
        });
    }

    let figures: Vec<&CaseResult> = results
        .iter()
        .filter(|r| r.in_group(Group::Fig4) || r.in_group(Group::Fig5))
        .collect();
    let near = figures
        .iter()
        .all(|r| r.metrics.peak_from_reversal_s <= r.metrics.near_reversal_s);
    out.push(Claim {
        claim: "\"Any significant deterioration in tracking performance appears mainly near zero \
                velocity, when the piston is coming to rest and changing direction.\"",
        verdict: Verdict::of(&[(near, String::new())]),
        evidence: figures
            .iter()
            .map(|r| {
                format!(
                    "{}: peak {} ms from a reversal (near {}, elsewhere {})",
                    r.id,
                    (r.metrics.peak_from_reversal_s * 1e3).round(),
                    um(r.metrics.peak_error_near_reversal_m),
                    um(r.metrics.peak_error_elsewhere_m)
                )
            })
            .collect::<Vec<_>>()
            .join("; "),
    });

    if let (Some(none), Some(visc)) = (peak("estimate-none"), peak("estimate-viscous")) {
        out.push(Claim {
            claim: "\"It is slightly better to have an estimate of friction in the controller, even if \
                    only viscous, than to ignore it altogether\", and the nonlinear estimate is best.",
            verdict: Verdict::of(&[
                (
                    visc <= none,
                    format!(
                        "the viscous estimate ({}) is no better than none ({}): at the speeds \
                         where the error peaks (reversals) the viscous term is near zero too",
                        um(visc),
                        um(none)
                    ),
                ),
                (
                    nominal <= visc,
                    format!(
                        "the nonlinear estimate ({}) is not the best (viscous {}): its Stribeck \
                         term, smoothed with its own γ, mismatches the plant near zero velocity",
                        um(nominal),
                        um(visc)
                    ),
                ),
            ]),
            evidence: format!(
                "peak error none {}, viscous {}, nonlinear {}",
                um(none),
                um(visc),
                um(nominal)
            ),
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_claim_of_two_halves_is_judged_on_both() {
        let half = |ok: bool, why: &str| (ok, why.to_string());
        assert_eq!(
            Verdict::of(&[half(true, "a"), half(true, "b")]),
            Verdict::Supported
        );
        assert_eq!(
            Verdict::of(&[half(true, "a"), half(false, "b fails")]),
            Verdict::Partly("b fails".into())
        );
        assert_eq!(
            Verdict::of(&[half(false, "a"), half(false, "b")]),
            Verdict::NotSupported
        );
        assert_eq!(Verdict::of(&[half(false, "")]), Verdict::NotSupported);
    }
}
