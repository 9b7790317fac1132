//! The control laws: one sensor sample in, one valve command and its telemetry out.
//!
//! [`Law::step`] is a pure function of the sample, the parameters and the controller's
//! own state (estimator, previous current); it allocates nothing and measures no time.

use eha_config::RigFile;
use eha_config::{AccelSource, EstimateMode, LawKind, SignMode};
use eha_model::{ActuatorParams, FrictionSets, LoadParams, ParamError};
use eha_msg::sensor_flags;
use eha_msg::{CommandSample, SensorSample, TelemetrySample};

use crate::estimator::VelocityEstimator;
use crate::gains::Gains;
use crate::reference::{RefPoint, Reference, Resume, Retarget};

/// The controller's friction estimate F̂_f(v) and dF̂/dv (docs/physics.md §3.3).
#[derive(Debug, Clone)]
pub struct FrictionEstimate {
    mode: EstimateMode,
    sets: FrictionSets,
    gamma: f64,
}

impl FrictionEstimate {
    pub fn new(mode: EstimateMode, sets: FrictionSets, gamma: f64) -> Self {
        Self { mode, sets, gamma }
    }

    /// (F̂, dF̂/dv) in N and N·s/m.
    pub fn at(&self, v: f64) -> (f64, f64) {
        match self.mode {
            EstimateMode::Nonlinear => self.sets.smooth(self.gamma, v),
            EstimateMode::Viscous => self.sets.viscous(v),
            EstimateMode::None => (0.0, 0.0),
        }
    }
}

/// What the near-IO law needs of the actuator model: `[controller.model]` over `[actuator]`.
#[derive(Debug, Clone)]
struct Model {
    act: ActuatorParams,
    c_v: f64,
    load: LoadParams,
    /// The law's own supply and return pressure, Pa, when `[controller.model] p_s` is given;
    /// else the transducers'.
    supply: Option<(f64, f64)>,
}

impl Model {
    fn new(rig: &RigFile) -> Self {
        let (act, c_v) = rig.controller.model.apply(&rig.actuator);
        let supply = rig.controller.model.p_s.map(|p_s| (p_s, act.p_r));
        Self {
            act,
            c_v,
            load: rig.controller.load.clone(),
            supply,
        }
    }

    /// f_F: the piston force's rate at zero current, N/s (docs/physics.md §3.2 and §8).
    fn f_big_f(&self, s: &SensorSample, v: f64) -> f64 {
        let a = &self.act;
        if a.is_symmetric() {
            // −β A c(x)(A v + C_L p_L)
            let (c, p_l) = (a.capacitance(s.x), s.p_b - s.p_t);
            return -a.beta_e * a.a_p * c * (a.a_p * v + a.c_l * p_l);
        }
        let (vb, vt) = a.volumes(s.x);
        let (a_b, a_t) = (a.a_b(), a.a_t());
        -a.beta_e * v * (a_b * a_b / vb + a_t * a_t / vt)
            - a.beta_e * a.c_l * (s.p_b - s.p_t) * (a_b / vb + a_t / vt)
    }

    /// g_F: the piston force's rate per ampere for a current of sign `sign`, N/(s·A), with
    /// every square-root argument floored at ε of the supply drop so that g_F stays finite and
    /// positive for any pressure reading. Symmetric: β A C_v sqrt(Δp/2) sqrt(max(1 − s p_L/Δp,
    /// ε)) c(x); single-rod: β C_v (A_b/V_b √Δp_b + A_t/V_t √Δp_t) over the open lands.
    fn g_big_f(&self, s: &SensorSample, sign: f64, (p_s, p_r): (f64, f64), eps: f64) -> f64 {
        let a = &self.act;
        let dp = p_s - p_r;
        if a.is_symmetric() {
            let (c, p_l) = (a.capacitance(s.x), s.p_b - s.p_t);
            return a.beta_e
                * a.a_p
                * self.c_v
                * (dp / 2.0).sqrt()
                * (1.0 - sign * p_l / dp).max(eps).sqrt()
                * c;
        }
        let (vb, vt) = a.volumes(s.x);
        let (drop_b, drop_t) = if sign > 0.0 {
            (p_s - s.p_b, s.p_t - p_r)
        } else {
            (s.p_b - p_r, p_s - s.p_t)
        };
        let root = |d: f64| d.max(eps * dp).sqrt();
        a.beta_e * self.c_v * (a.a_b() / vb * root(drop_b) + a.a_t() / vt * root(drop_t))
    }

    /// The no-load current that moves the piston at velocity v (docs/physics.md §8: the
    /// steady extend and retract velocities; (p_s − p_R)/2 for a symmetric cylinder).
    fn no_load_current(&self, v: f64, (p_s, p_r): (f64, f64)) -> f64 {
        let a = &self.act;
        if a.is_symmetric() {
            return v * a.a_p / (self.c_v * ((p_s - p_r) / 2.0).sqrt());
        }
        let alpha = a.area_ratio();
        let cube = 1.0 + alpha * alpha * alpha;
        let drop = if v >= 0.0 {
            (p_s - alpha * p_r) / cube
        } else {
            (alpha * p_s - p_r) / cube
        };
        v * a.a_b() / (self.c_v * drop.max(f64::MIN_POSITIVE).sqrt())
    }
}

#[derive(Debug, Clone)]
enum Form {
    NearIo {
        gains: Gains,
        sign_mode: SignMode,
        accel: AccelSource,
        eps: f64,
        estimate: FrictionEstimate,
    },
    P {
        gain: f64,
        feedforward: bool,
    },
}

/// A configured controller with its state.
#[derive(Debug, Clone)]
pub struct Law {
    law: Form,
    model: Model,
    reference: Reference,
    velocity: VelocityEstimator,
    ts: f64,
    i_max: f64,
    i_prev: f64,
    resume_time: f64,
    resume: Option<Resume>,
    retarget: Option<Retarget>,
}

impl Law {
    pub fn new(rig: &RigFile) -> Result<Self, ParamError> {
        rig.validate()?;
        let c = &rig.controller;
        let law = match c.law {
            LawKind::NearIo => Form::NearIo {
                gains: Gains::from_poles(&c.poles),
                sign_mode: c.sign_mode,
                accel: c.accel_source,
                eps: c.sqrt_floor,
                estimate: FrictionEstimate::new(
                    c.estimate.mode,
                    c.estimate.sets(),
                    c.estimate.gamma,
                ),
            },
            LawKind::P => Form::P {
                gain: c.p_gain,
                feedforward: c.feedforward,
            },
            LawKind::External => {
                return Err(ParamError {
                    key: "controller.law".into(),
                    value: f64::NAN,
                    allowed: "a built-in law (near-io, p) for eha controller; law = \"external\" runs controller.command".into(),
                });
            }
        };
        Ok(Self {
            law,
            model: Model::new(rig),
            reference: Reference::new(&rig.reference),
            velocity: VelocityEstimator::new(&c.velocity, rig.rig.ts),
            ts: rig.rig.ts,
            i_max: rig.i_max(),
            i_prev: 0.0,
            resume_time: c.resume_time,
            resume: None,
            retarget: None,
        })
    }

    /// Takes the settings of `rig` from tick `tick` on, keeping the state (velocity estimate,
    /// previous current, a resume in progress): new gains, friction estimate or P gain act at
    /// once; a new reference is blended in over `resume_time` ([`Retarget`]).
    /// A reference change while the previous one still blends in is refused (the blend would
    /// start from a trajectory the actuator is not on).
    pub fn retune(&mut self, rig: &RigFile, tick: u64) -> Result<(), String> {
        let new = Law::new(rig).map_err(|e| e.to_string())?;
        let t = tick as f64 * self.ts;
        let new_reference = new.reference != self.reference;
        if new_reference && let Some(end) = self.retarget.as_ref().and_then(|r| r.end(t)) {
            return Err(format!(
                "the last reference change blends in until t = {end:.3} s; change it again after"
            ));
        }
        self.law = new.law;
        self.resume_time = new.resume_time;
        if new_reference {
            let from = std::mem::replace(&mut self.reference, new.reference);
            self.retarget = Some(Retarget::new(t, self.resume_time, from));
        }
        Ok(())
    }

    pub fn reference(&self) -> &Reference {
        &self.reference
    }

    /// Answers sensor sample `s` with a command for the same tick, and fills `tel`.
    pub fn step(&mut self, s: &SensorSample, tel: &mut TelemetrySample) -> CommandSample {
        let t = s.seq as f64 * self.ts;
        let mut r = self.reference.at(t);
        if let Some(rt) = &self.retarget {
            match rt.apply(t, &r) {
                Some(blended) => r = blended,
                None => self.retarget = None,
            }
        }
        if s.flags & sensor_flags::SAFE != 0 {
            // The valve is not ours: the way back starts wherever the actuator is now.
            self.resume = Some(Resume::new(t, self.resume_time, s.x));
        }
        match self.resume.and_then(|b| b.apply(t, &r)) {
            Some(blended) => r = blended,
            None => self.resume = None,
        }
        let i = match &self.law {
            Form::NearIo { .. } => self.near_io(s, &r, tel),
            Form::P { gain, feedforward } => {
                let (gain, feedforward) = (*gain, *feedforward);
                self.p_law(s, &r, gain, feedforward, tel)
            }
        };
        let i_v = i.clamp(-self.i_max, self.i_max);
        tel.seq = s.seq;
        tel.x_d = r.x;
        tel.v_d = r.v;
        tel.a_d = r.a;
        tel.j_d = r.j;
        tel.e = s.x - r.x;
        tel.i_v = i_v;
        tel.saturated = (i_v != i) as u32;
        tel.compute_ns = 0;
        self.i_prev = i_v;
        CommandSample {
            seq: s.seq,
            i_v,
            flags: 0,
        }
    }

    /// Supply and return pressure, Pa: the law's own model's when it gives p_s, else the
    /// transducers', or the nominal values when their reading is not usable (a real rig may
    /// lack a return transducer).
    fn supply(&self, s: &SensorSample) -> (f64, f64) {
        if let Some(own) = self.model.supply {
            return own;
        }
        let dp = s.p_s - s.p_r;
        if dp.is_finite() && dp > 0.0 {
            (s.p_s, s.p_r)
        } else {
            (self.model.act.p_s, self.model.act.p_r)
        }
    }

    /// Eq 15 with the corrections of docs/physics.md §2-3 (pseudo-code of §3.8).
    fn near_io(&mut self, s: &SensorSample, r: &RefPoint, tel: &mut TelemetrySample) -> f64 {
        let Form::NearIo {
            gains,
            sign_mode,
            accel,
            eps,
            estimate,
        } = &self.law
        else {
            unreachable!("near_io is called for the near-IO law only");
        };
        let m = &self.model;
        let act = &m.act;
        let f_piston = act.piston_force(s.p_b, s.p_t);
        let supply = self.supply(s);

        // Velocity from position and an acceleration: the accelerometer, or the model's
        // â = (A p_L − F̂_f(v̂) − F_L)/m − g with the previous velocity estimate.
        let (x_hat, v_hat, a_used, f_hat, df_dv) = match accel {
            AccelSource::Accelerometer => {
                let (x_hat, v_hat) = self.velocity.update(s.seq, s.x, s.a, r.v);
                let (f, df) = estimate.at(v_hat);
                (x_hat, v_hat, s.a, f, df)
            }
            AccelSource::Model => {
                let model_accel = |v: f64| {
                    let (f, _) = estimate.at(v);
                    (f_piston - f - m.load.force(s.x, v)) / act.m_p - act.g
                };
                let a_in = model_accel(self.velocity.velocity().unwrap_or(r.v));
                let (x_hat, v_hat) = self.velocity.update(s.seq, s.x, a_in, r.v);
                let (f, df) = estimate.at(v_hat);
                (x_hat, v_hat, model_accel(v_hat), f, df)
            }
        };

        let f_big_f = m.f_big_f(s, v_hat);
        let f_hat_dot = df_dv * a_used;
        let f_load_dot = m.load.force_rate(v_hat, a_used);
        // Eq 13: ν = x⃛_d − k₃(ẍ − ẍ_d) − k₂(ẋ − ẋ_d) − k₁(x − x_d).
        let nu =
            r.j - gains.k3 * (a_used - r.a) - gains.k2 * (v_hat - r.v) - gains.k1 * (s.x - r.x);
        // m x⃛ = f_F + g_F i − Ḟ_f − Ḟ_L, so i = N/g_F with N = m ν − f_F + Ḟ̂_f + Ḟ_L.
        let n = act.m_p * nu - f_big_f + f_hat_dot + f_load_dot;
        let sign_of = |y: f64| if y < 0.0 { -1.0 } else { 1.0 };
        let sign = match sign_mode {
            SignMode::Previous if self.i_prev != 0.0 => sign_of(self.i_prev),
            _ => sign_of(n),
        };
        let g_big_f = m.g_big_f(s, sign, supply, *eps);

        tel.x_hat = x_hat;
        tel.v_hat = v_hat;
        tel.a_hat = a_used;
        tel.nu = nu;
        tel.f_hat = f_hat;
        tel.f_hat_dot = f_hat_dot;
        tel.f_big_f = f_big_f;
        tel.g_big_f = g_big_f;
        tel.sign_used = sign;
        n / g_big_f
    }

    /// i = k_p (x_d − x) [+ the no-load current for ẋ_d].
    fn p_law(
        &mut self,
        s: &SensorSample,
        r: &RefPoint,
        gain: f64,
        feedforward: bool,
        tel: &mut TelemetrySample,
    ) -> f64 {
        let (x_hat, v_hat) = self.velocity.update(s.seq, s.x, s.a, r.v);
        let ff = if feedforward {
            self.model.no_load_current(r.v, self.supply(s))
        } else {
            0.0
        };
        let i = gain * (r.x - s.x) + ff;
        tel.x_hat = x_hat;
        tel.v_hat = v_hat;
        tel.a_hat = s.a;
        tel.nu = 0.0;
        tel.f_hat = 0.0;
        tel.f_hat_dot = 0.0;
        tel.f_big_f = 0.0;
        tel.g_big_f = 0.0;
        tel.sign_used = if i < 0.0 { -1.0 } else { 1.0 };
        i
    }
}
