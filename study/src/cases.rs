//! The cases of the robustness study (paper §V, Figs. 4 and 5) and the sweeps beyond it.

use eha_config::RigFile;
use eha_config::{AccelSource, EstimateMode, SignMode};

/// Which comparison a case belongs to (a case can serve several).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Group {
    /// Fig. 4: the plant's friction ×1, ×2, ×0.5, ×0 with the nominal nonlinear estimate.
    Fig4,
    /// Fig. 5: the estimate `none`, `viscous`, `nonlinear` with the nominal plant friction.
    Fig5,
    Gamma,
    Ts,
    Sign,
    Accel,
}

/// One run of the study: the user's rig with one thing changed.
pub struct Case {
    /// Short id, also the entity path in study.rrd and the `case` column.
    pub id: &'static str,
    pub groups: &'static [Group],
    apply: fn(&mut RigFile),
}

impl Case {
    pub fn rig(&self, base: &RigFile) -> RigFile {
        let mut rig = base.clone();
        (self.apply)(&mut rig);
        rig
    }

    pub fn in_group(&self, g: Group) -> bool {
        self.groups.contains(&g)
    }
}

/// Changes the tick and keeps the plant's integration step (a longer tick with the same
/// number of substeps would integrate the stiff friction with too long a step).
fn set_ts(rig: &mut RigFile, ts: f64) {
    let dt = rig.rig.ts / rig.plant.substeps as f64;
    rig.rig.ts = ts;
    rig.plant.substeps = ((ts / dt).round() as u32).max(1);
}

/// Every case, the nominal one first.
pub fn cases() -> Vec<Case> {
    use Group::*;
    vec![
        Case {
            id: "nominal",
            groups: &[Fig4, Fig5, Gamma, Ts, Sign, Accel],
            apply: |_| {},
        },
        Case {
            id: "friction-x2",
            groups: &[Fig4],
            apply: |r| r.plant.friction.scale *= 2.0,
        },
        Case {
            id: "friction-x0.5",
            groups: &[Fig4],
            apply: |r| r.plant.friction.scale *= 0.5,
        },
        Case {
            id: "friction-x0",
            groups: &[Fig4],
            apply: |r| r.plant.friction.scale = 0.0,
        },
        Case {
            id: "estimate-none",
            groups: &[Fig5],
            apply: |r| r.controller.estimate.mode = EstimateMode::None,
        },
        Case {
            id: "estimate-viscous",
            groups: &[Fig5],
            apply: |r| r.controller.estimate.mode = EstimateMode::Viscous,
        },
        Case {
            id: "gamma-5",
            groups: &[Gamma],
            apply: |r| r.controller.estimate.gamma = 5.0,
        },
        Case {
            id: "gamma-50",
            groups: &[Gamma],
            apply: |r| r.controller.estimate.gamma = 50.0,
        },
        Case {
            id: "gamma-5000",
            groups: &[Gamma],
            apply: |r| r.controller.estimate.gamma = 5000.0,
        },
        Case {
            id: "ts-1ms",
            groups: &[Ts],
            apply: |r| set_ts(r, 1e-3),
        },
        Case {
            id: "ts-0.5ms",
            groups: &[Ts],
            apply: |r| set_ts(r, 5e-4),
        },
        Case {
            id: "ts-0.1ms",
            groups: &[Ts],
            apply: |r| set_ts(r, 1e-4),
        },
        Case {
            id: "sign-exact",
            groups: &[Sign],
            apply: |r| r.controller.sign_mode = SignMode::Exact,
        },
        Case {
            id: "accel-model",
            groups: &[Accel],
            apply: |r| r.controller.accel_source = AccelSource::Model,
        },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ts_cases_keep_the_integration_step() {
        let base = RigFile::default();
        let dt = base.rig.ts / base.plant.substeps as f64;
        for c in cases().iter().filter(|c| c.in_group(Group::Ts)) {
            let r = c.rig(&base);
            let got = r.rig.ts / r.plant.substeps as f64;
            assert!((got - dt).abs() < 1e-12, "{}: {got}", c.id);
            r.validate().unwrap();
        }
    }

    #[test]
    fn ids_are_unique_and_every_figure_has_the_nominal_case() {
        let all = cases();
        for (i, a) in all.iter().enumerate() {
            for b in &all[..i] {
                assert_ne!(a.id, b.id);
            }
        }
        assert_eq!(all.iter().filter(|c| c.in_group(Group::Fig4)).count(), 4);
        assert_eq!(all.iter().filter(|c| c.in_group(Group::Fig5)).count(), 3);
    }
}
