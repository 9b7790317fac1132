//! Reference trajectories x_d(t) with analytic first three derivatives (ν of Eq 13 needs the
//! jerk x⃛_d).

use eha_config::{ReferenceConfig, SineComponent};

/// x_d and its derivatives at one instant: m, m/s, m/s², m/s³.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RefPoint {
    pub x: f64,
    pub v: f64,
    pub a: f64,
    pub j: f64,
}

/// The septic smooth step S(τ) = 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷ on [0, 1] and its first three
/// derivatives in τ. S', S'' and S''' vanish at both ends, so a ramp or step built from it keeps
/// the reference's jerk continuous.
fn smooth_step(tau: f64) -> [f64; 4] {
    if tau <= 0.0 {
        return [0.0; 4];
    }
    if tau >= 1.0 {
        return [1.0, 0.0, 0.0, 0.0];
    }
    let t = tau;
    let t2 = t * t;
    let t3 = t2 * t;
    let t4 = t3 * t;
    [
        t4 * (35.0 - 84.0 * t + 70.0 * t2 - 20.0 * t3),
        t3 * (140.0 - 420.0 * t + 420.0 * t2 - 140.0 * t3),
        t2 * (420.0 - 1680.0 * t + 2100.0 * t2 - 840.0 * t3),
        t * (840.0 - 5040.0 * t + 8400.0 * t2 - 4200.0 * t3),
    ]
}

/// S(t/T) and its derivatives in t.
fn scaled_step(t: f64, duration: f64) -> [f64; 4] {
    let s = smooth_step(t / duration);
    [
        s[0],
        s[1] / duration,
        s[2] / (duration * duration),
        s[3] / (duration * duration * duration),
    ]
}

/// ∫₀^τ S, the position of a smooth velocity blend: 7τ⁵ − 14τ⁶ + 10τ⁷ − 2.5τ⁸ (1/2 at τ = 1).
fn smooth_step_integral(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    let t5 = t.powi(5);
    t5 * (7.0 - 14.0 * t + 10.0 * t * t - 2.5 * t * t * t)
}

/// A piece of a velocity profile: from `t0` for `duration`, the velocity goes from `v0` by
/// `dv` along the smooth step (`dv` = 0: constant velocity).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Segment {
    t0: f64,
    duration: f64,
    x0: f64,
    v0: f64,
    dv: f64,
}

impl Segment {
    fn at(&self, t: f64) -> RefPoint {
        let dt = (t - self.t0).clamp(0.0, self.duration);
        let tau = dt / self.duration;
        let s = smooth_step(tau);
        let d = self.duration;
        RefPoint {
            x: self.x0 + self.v0 * dt + self.dv * d * smooth_step_integral(tau),
            v: self.v0 + self.dv * s[0],
            a: self.dv * s[1] / d,
            j: self.dv * s[2] / (d * d),
        }
    }

    fn end(&self) -> (f64, f64, f64) {
        let p = self.at(self.t0 + self.duration);
        (self.t0 + self.duration, p.x, p.v)
    }
}

/// The velocity profile of a `strokes` reference, built once.
fn strokes(
    v_min: f64,
    v_max: f64,
    levels: u32,
    travel: f64,
    hold: f64,
    accel: f64,
    dwell: f64,
) -> Vec<Segment> {
    let mut segs = Vec::new();
    let (mut t, mut x) = (0.0, -travel / 2.0);
    let push =
        |segs: &mut Vec<Segment>, duration: f64, v0: f64, dv: f64, t: &mut f64, x: &mut f64| {
            if duration <= 0.0 {
                return;
            }
            let s = Segment {
                t0: *t,
                duration,
                x0: *x,
                v0,
                dv,
            };
            let (t1, x1, _) = s.end();
            segs.push(s);
            *t = t1;
            *x = x1;
        };
    for k in 0..levels {
        let v = if levels == 1 {
            v_min
        } else {
            v_min * (v_max / v_min).powf(k as f64 / (levels - 1) as f64)
        };
        // The smooth step's peak slope is 35/16: a blend of v takes 35 v / (16 a).
        let blend = 35.0 / 16.0 * v / accel;
        let cruise = hold.min(((travel - v * blend) / v).max(0.0));
        for dir in [1.0, -1.0] {
            push(&mut segs, dwell, 0.0, 0.0, &mut t, &mut x);
            push(&mut segs, blend, 0.0, dir * v, &mut t, &mut x);
            push(&mut segs, cruise, dir * v, 0.0, &mut t, &mut x);
            push(&mut segs, blend, dir * v, -dir * v, &mut t, &mut x);
        }
    }
    push(&mut segs, dwell, 0.0, 0.0, &mut t, &mut x);
    segs
}

#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    cfg: ReferenceConfig,
    segments: Vec<Segment>,
}

impl Reference {
    pub fn new(cfg: &ReferenceConfig) -> Self {
        let segments = match cfg {
            ReferenceConfig::Strokes {
                v_min,
                v_max,
                levels,
                travel,
                hold,
                accel,
                dwell,
            } => strokes(*v_min, *v_max, *levels, *travel, *hold, *accel, *dwell),
            _ => Vec::new(),
        };
        Self {
            cfg: cfg.clone(),
            segments,
        }
    }

    /// How long the reference lasts, s (`None`: it goes on forever).
    pub fn duration(&self) -> Option<f64> {
        self.segments.last().map(|s| s.t0 + s.duration)
    }

    pub fn at(&self, t: f64) -> RefPoint {
        match &self.cfg {
            ReferenceConfig::Strokes { .. } => {
                let i = self
                    .segments
                    .partition_point(|s| s.t0 <= t)
                    .saturating_sub(1);
                match self.segments.get(i) {
                    Some(seg) => seg.at(t),
                    None => RefPoint::default(),
                }
            }
            ReferenceConfig::Sine {
                amplitude,
                frequency,
                offset,
                phase,
                ramp,
            } => {
                let y = sine(
                    &SineComponent {
                        amplitude: *amplitude,
                        frequency: *frequency,
                        phase: *phase,
                    },
                    t,
                );
                ramped(*offset, y, t, *ramp)
            }
            ReferenceConfig::MultiSine {
                components,
                offset,
                ramp,
            } => {
                let mut y = [0.0; 4];
                for c in components {
                    let s = sine(c, t);
                    for k in 0..4 {
                        y[k] += s[k];
                    }
                }
                ramped(*offset, y, t, *ramp)
            }
            ReferenceConfig::Step {
                from,
                to,
                start,
                rise,
            } => {
                let s = scaled_step(t - start, *rise);
                let h = to - from;
                RefPoint {
                    x: from + h * s[0],
                    v: h * s[1],
                    a: h * s[2],
                    j: h * s[3],
                }
            }
            ReferenceConfig::Constant { position } => RefPoint {
                x: *position,
                ..Default::default()
            },
        }
    }
}

fn sine(c: &SineComponent, t: f64) -> [f64; 4] {
    let w = 2.0 * std::f64::consts::PI * c.frequency;
    let (s, co) = (w * t + c.phase).sin_cos();
    let x = c.amplitude;
    [x * s, x * w * co, -x * w * w * s, -x * w * w * w * co]
}

/// offset + r(t)·y(t) with the amplitude ramp r, derivatives by Leibniz's rule.
fn ramped(offset: f64, y: [f64; 4], t: f64, ramp: f64) -> RefPoint {
    let r = if ramp > 0.0 {
        scaled_step(t, ramp)
    } else {
        [1.0, 0.0, 0.0, 0.0]
    };
    RefPoint {
        x: offset + r[0] * y[0],
        v: r[1] * y[0] + r[0] * y[1],
        a: r[2] * y[0] + 2.0 * r[1] * y[1] + r[0] * y[2],
        j: r[3] * y[0] + 3.0 * r[2] * y[1] + 3.0 * r[1] * y[2] + r[0] * y[3],
    }
}

/// The way back onto the reference after the station held the valve safe (a trip, then
/// `eha reset`): hold the position `x0` where the actuator stopped, then move onto the
/// reference along the smooth step, x_d = x0 + S(τ)(r(t) − x0) with τ = (t − t0)/duration.
/// At t0 the trajectory is at rest at x0 (where a tripped actuator is), at the end it is the
/// reference, and its jerk is continuous, so the law does not slam the actuator after a reset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Resume {
    t0: f64,
    duration: f64,
    x0: f64,
}

impl Resume {
    pub fn new(t0: f64, duration: f64, x0: f64) -> Self {
        Self { t0, duration, x0 }
    }

    /// The blended reference at `t` given the programmed one `r`, or `None` once it is over.
    pub fn apply(&self, t: f64, r: &RefPoint) -> Option<RefPoint> {
        if t < self.t0 || t >= self.t0 + self.duration {
            return None;
        }
        let [s, s1, s2, s3] = scaled_step(t - self.t0, self.duration);
        let d = r.x - self.x0;
        Some(RefPoint {
            x: self.x0 + s * d,
            v: s1 * d + s * r.v,
            a: s2 * d + 2.0 * s1 * r.v + s * r.a,
            j: s3 * d + 3.0 * s2 * r.v + 3.0 * s1 * r.a + s * r.j,
        })
    }
}

/// A change of the programmed reference on a running rig (`eha set reference.amplitude=...`):
/// from `t0` the trajectory moves from the old reference onto the new one along the smooth
/// step, x_d = r_old + S(τ)(r_new − r_old), so that a new amplitude or frequency never steps
/// the position, velocity, acceleration or jerk the law is asked to follow.
#[derive(Debug, Clone, PartialEq)]
pub struct Retarget {
    t0: f64,
    duration: f64,
    from: Reference,
}

impl Retarget {
    pub fn new(t0: f64, duration: f64, from: Reference) -> Self {
        Self { t0, duration, from }
    }

    /// When the blend ends, if it has not at `t`, s.
    pub fn end(&self, t: f64) -> Option<f64> {
        let end = self.t0 + self.duration;
        (t < end).then_some(end)
    }

    /// The blended reference at `t` given the new one `r`, or `None` once it is over.
    pub fn apply(&self, t: f64, r: &RefPoint) -> Option<RefPoint> {
        if t < self.t0 || t >= self.t0 + self.duration {
            return None;
        }
        let [s, s1, s2, s3] = scaled_step(t - self.t0, self.duration);
        let o = self.from.at(t);
        let d = [r.x - o.x, r.v - o.v, r.a - o.a, r.j - o.j];
        Some(RefPoint {
            x: o.x + s * d[0],
            v: o.v + s1 * d[0] + s * d[1],
            a: o.a + s2 * d[0] + 2.0 * s1 * d[1] + s * d[2],
            j: o.j + s3 * d[0] + 3.0 * s2 * d[1] + 3.0 * s1 * d[2] + s * d[3],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Reference {
        Reference::new(&ReferenceConfig::default())
    }

    /// docs/physics.md §7.14.
    #[test]
    fn paper_sine_peaks() {
        let r = paper();
        let (mut px, mut pv, mut pa, mut pj) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for k in 0..100_000 {
            let p = r.at(k as f64 * 5e-6);
            px = px.max(p.x.abs());
            pv = pv.max(p.v.abs());
            pa = pa.max(p.a.abs());
            pj = pj.max(p.j.abs());
        }
        assert!((px - 0.02).abs() < 1e-6);
        assert!((pv - 0.2513).abs() < 1e-4, "{pv}");
        assert!((pa - 3.158).abs() < 1e-3, "{pa}");
        assert!((pj - 39.69).abs() < 1e-2, "{pj}");
    }

    /// Every derivative is the time derivative of the one before (central differences).
    fn check_derivatives(r: &Reference, times: &[f64]) {
        let h = 1e-6;
        for &t in times {
            let (m, p, c) = (r.at(t - h), r.at(t + h), r.at(t));
            let tol = |x: f64| 1e-5 * x.abs().max(1.0);
            assert!(((p.x - m.x) / (2.0 * h) - c.v).abs() < tol(c.v), "v at {t}");
            assert!(((p.v - m.v) / (2.0 * h) - c.a).abs() < tol(c.a), "a at {t}");
            assert!(((p.a - m.a) / (2.0 * h) - c.j).abs() < tol(c.j), "j at {t}");
        }
    }

    #[test]
    fn analytic_derivatives_of_every_kind() {
        let times = [0.013, 0.1, 0.37, 0.5, 0.77, 1.3];
        check_derivatives(&paper(), &times);
        check_derivatives(
            &Reference::new(&ReferenceConfig::Sine {
                amplitude: 0.035,
                frequency: 2.0,
                offset: 0.001,
                phase: 0.3,
                ramp: 1.0,
            }),
            &times,
        );
        check_derivatives(
            &Reference::new(&ReferenceConfig::Step {
                from: -0.01,
                to: 0.02,
                start: 0.05,
                rise: 0.8,
            }),
            &times,
        );
        check_derivatives(
            &Reference::new(&ReferenceConfig::MultiSine {
                components: vec![
                    SineComponent {
                        amplitude: 0.01,
                        frequency: 1.0,
                        phase: 0.0,
                    },
                    SineComponent {
                        amplitude: 0.002,
                        frequency: 7.0,
                        phase: 1.0,
                    },
                ],
                offset: 0.0,
                ramp: 0.5,
            }),
            &times,
        );
    }

    fn strokes_cfg() -> ReferenceConfig {
        ReferenceConfig::Strokes {
            v_min: 0.002,
            v_max: 0.4,
            levels: 12,
            travel: 0.09,
            hold: 0.5,
            accel: 10.0,
            dwell: 0.1,
        }
    }

    #[test]
    fn strokes_hold_each_level_up_and_down_and_stay_in_the_travel() {
        let r = Reference::new(&strokes_cfg());
        let end = r.duration().unwrap();
        assert!(end > 10.0 && end < 40.0, "{end}");
        check_derivatives(&r, &[0.05, 0.3, 1.23, 4.56, 7.77, end - 0.3]);
        let dt = 1e-3;
        let mut levels_up = Vec::new();
        let mut levels_down = Vec::new();
        let mut run = (0.0, 0.0);
        for k in 0..(end / dt) as usize {
            let p = r.at(k as f64 * dt);
            assert!(
                p.x.abs() <= 0.045 + 1e-12,
                "x = {} at {}",
                p.x,
                k as f64 * dt
            );
            assert!(p.a.abs() <= 10.0 + 1e-9);
            // A run of constant velocity that lasts at least 0.1 s is a level.
            if (p.v - run.0).abs() < 1e-12 && p.v != 0.0 {
                run.1 += dt;
            } else {
                if run.1 >= 0.1 {
                    if run.0 > 0.0 {
                        levels_up.push(run.0);
                    } else {
                        levels_down.push(-run.0);
                    }
                }
                run = (p.v, 0.0);
            }
        }
        assert_eq!(levels_up.len(), 12, "{levels_up:?}");
        assert_eq!(levels_up, levels_down);
        assert!((levels_up[0] - 0.002).abs() < 1e-12 && (levels_up[11] - 0.4).abs() < 1e-9);
        let ratio = levels_up[1] / levels_up[0];
        for w in levels_up.windows(2) {
            assert!((w[1] / w[0] - ratio).abs() < 1e-9, "logarithmic spacing");
        }
        assert_eq!(r.at(end + 1.0).v, 0.0);
    }

    #[test]
    fn ramp_starts_at_rest_and_reaches_full_amplitude() {
        let r = Reference::new(&ReferenceConfig::Sine {
            amplitude: 0.035,
            frequency: 2.0,
            offset: 0.0,
            phase: 0.0,
            ramp: 1.0,
        });
        assert_eq!(r.at(0.0), RefPoint::default());
        let full = paper_like(0.035).at(1.3);
        let got = r.at(1.3);
        assert!((got.x - full.x).abs() < 1e-15 && (got.j - full.j).abs() < 1e-9);
        let s = Reference::new(&ReferenceConfig::Step {
            from: 0.0,
            to: 0.01,
            start: 0.1,
            rise: 0.2,
        });
        assert_eq!(s.at(0.05).x, 0.0);
        assert_eq!(s.at(0.35).x, 0.01);
        assert!((s.at(0.2).x - 0.005).abs() < 1e-15);
    }

    fn paper_like(amplitude: f64) -> Reference {
        Reference::new(&ReferenceConfig::Sine {
            amplitude,
            frequency: 2.0,
            offset: 0.0,
            phase: 0.0,
            ramp: 0.0,
        })
    }

    #[test]
    fn a_resume_starts_at_rest_on_the_actuator_and_ends_on_the_reference() {
        let reference = Reference::new(&ReferenceConfig::default());
        let resume = Resume::new(0.9, 1.0, 0.019);
        let at = |t: f64| resume.apply(t, &reference.at(t));
        let start = at(0.9).unwrap();
        assert_eq!(
            start,
            RefPoint {
                x: 0.019,
                v: 0.0,
                a: 0.0,
                j: 0.0
            }
        );
        let end = at(1.9 - 1e-9).unwrap();
        let r = reference.at(1.9 - 1e-9);
        assert!((end.x - r.x).abs() < 1e-12 && (end.v - r.v).abs() < 1e-9);
        assert!((end.a - r.a).abs() < 1e-6 && (end.j - r.j).abs() < 1e-3);
        assert_eq!(at(1.9), None);
        assert_eq!(at(0.8), None);
        // The derivatives are those of the position (central differences), and the way back
        // stays inside the reference's own envelope.
        let h = 1e-6;
        for k in 1..100 {
            let t = 0.9 + k as f64 * 0.01;
            let (m, p, c) = (at(t - h).unwrap(), at(t + h).unwrap(), at(t).unwrap());
            assert!(((p.x - m.x) / (2.0 * h) - c.v).abs() < 1e-6, "v at {t}");
            assert!(((p.v - m.v) / (2.0 * h) - c.a).abs() < 1e-4, "a at {t}");
            assert!(((p.a - m.a) / (2.0 * h) - c.j).abs() < 1e-2, "j at {t}");
            assert!(c.x.abs() <= 0.02 + 1e-12 && c.a.abs() < 6.0, "{c:?} at {t}");
        }
    }
}
