//! The actuator as a plant: hydraulics (Eqs 1-7, three- or four-state), servovalve, friction,
//! external load and end stops, integrated by RK4 over one control tick under a zero-order hold.

use serde::{Deserialize, Serialize};

use crate::friction::{Friction, PlantFriction};
use crate::integrate::rk4_step;
use crate::params::{ActuatorParams, Check, LoadParams, ParamError, join};
use crate::sensors::{Measurement, SensorConfig, Sensors};
use crate::valve::{SpoolModel, Supply, ValveDynamics, land_flows, load_flow, saturate};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HydraulicModel {
    /// The paper's model: states x, v, p_L (Eqs 1-7, Merritt's p_b + p_t = p_s + p_R).
    ThreeState,
    /// States x, v, p_b, p_t with a signed-root flow per land and laminar cross leakage.
    FourState,
}

/// Stiff contact at x = ±x_max.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EndStop {
    /// Contact stiffness, N/m.
    pub stiffness: f64,
    /// Contact damping, N·s/m.
    pub damping: f64,
}

impl Default for EndStop {
    fn default() -> Self {
        Self {
            stiffness: 1e8,
            damping: 4e4,
        }
    }
}

impl EndStop {
    /// Contact force, N: pushes back into the stroke, never pulls.
    fn force(&self, x: f64, v: f64, x_max: f64) -> f64 {
        if x > x_max {
            (-self.stiffness * (x - x_max) - self.damping * v).min(0.0)
        } else if x < -x_max {
            (-self.stiffness * (x + x_max) - self.damping * v).max(0.0)
        } else {
            0.0
        }
    }
}

/// The plant's own configuration (the rig file's `[plant]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    pub model: HydraulicModel,
    /// RK4 steps per control tick: 4 (50 µs) converges the default smooth-friction rig; LuGre
    /// and sharp friction need about 10 µs.
    pub substeps: u32,
    /// Seed of the sensor-noise generator.
    pub seed: u64,
    pub valve: ValveDynamics,
    pub friction: PlantFriction,
    pub load: LoadParams,
    pub end_stop: EndStop,
    pub sensors: SensorConfig,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            model: HydraulicModel::FourState,
            substeps: 4,
            seed: 1,
            valve: ValveDynamics::default(),
            friction: PlantFriction::default(),
            load: LoadParams::default(),
            end_stop: EndStop::default(),
            sensors: SensorConfig::default(),
        }
    }
}

impl PlantConfig {
    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        let c = Check::new(prefix);
        c.that(
            "substeps",
            self.substeps as f64,
            (1..=10_000).contains(&self.substeps),
            "in [1, 10000]",
        )?;
        c.non_negative("end_stop.stiffness", self.end_stop.stiffness, "N/m")?;
        c.non_negative("end_stop.damping", self.end_stop.damping, "N·s/m")?;
        self.valve.validate(&join(prefix, "valve"))?;
        self.friction.validate(&join(prefix, "friction"))?;
        self.load.validate(&join(prefix, "load"))?;
        self.sensors.validate(&join(prefix, "sensors"))
    }

    /// What this plant needs of the actuator and the tick `ts`: Merritt's three-state model a
    /// symmetric cylinder, and enough substeps for RK4 to be stable ([`crate::stability`]).
    pub fn validate_with(&self, act: &ActuatorParams, ts: f64) -> Result<(), ParamError> {
        Check::new("rig").positive("ts", ts, "s")?;
        let c = Check::new("plant");
        if self.model == HydraulicModel::ThreeState && !act.is_symmetric() {
            c.that(
                "model",
                f64::NAN,
                false,
                "\"four-state\" for a single-rod cylinder (a_b ≠ a_t: Merritt's p_b + p_t = p_s + p_R of the three-state model does not hold)",
            )?;
        }
        let stiffest = crate::stability::stiffest(act, self);
        let needed = stiffest.substeps(ts);
        c.that(
            "substeps",
            self.substeps as f64,
            self.substeps >= needed,
            format!(
                ">= {needed} for RK4 to be stable at ts = {ts} s; the stiffest path is {}",
                stiffest.what
            ),
        )
    }
}

/// A physical state of the actuator. For the three-state model p_b and p_t follow Merritt's
/// assumption from p_L.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantState {
    pub x: f64,
    pub v: f64,
    pub p_b: f64,
    pub p_t: f64,
    /// LuGre bristle deflection z, m.
    pub z: f64,
    /// Lagged velocity of the frictional memory v_L, m/s.
    pub v_l: f64,
    /// Spool position as an equivalent current, A, and its rate, A/s.
    pub i_s: f64,
    pub i_s_dot: f64,
}

/// The emulator's truth at one instant (what no real rig can measure: v, friction, z, spool).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrueState {
    pub x: f64,
    pub v: f64,
    pub a: f64,
    pub p_t: f64,
    pub p_b: f64,
    pub p_s: f64,
    pub p_r: f64,
    pub f_friction: f64,
    pub z: f64,
    /// Spool position, fraction of rated opening (−1..1).
    pub spool: f64,
    /// Saturated coil current applied over the current tick, A.
    pub i_applied: f64,
}

const X: usize = 0;
const V: usize = 1;
const P1: usize = 2; // p_b, or p_L for the three-state model
const P2: usize = 3; // p_t, unused by the three-state model
const Z: usize = 4;
const VL: usize = 5;
const IS: usize = 6;
const ISD: usize = 7;
const N: usize = 8;

/// Everything the right-hand side needs; no mutable state.
#[derive(Debug, Clone)]
struct Rhs {
    act: ActuatorParams,
    /// A_b, A_t and whether they are equal, taken out of `act` once: the right-hand side is
    /// evaluated 16 times a tick.
    a_b: f64,
    a_t: f64,
    symmetric: bool,
    /// A load profile is given (else its force is 0 and never looked up).
    profile: bool,
    c_v: f64,
    supply: Supply,
    model: HydraulicModel,
    valve: ValveDynamics,
    friction: Friction,
    load: LoadParams,
    end_stop: EndStop,
}

struct Derivative {
    dy: [f64; N],
    a: f64,
    f_friction: f64,
}

impl Rhs {
    fn p_l(&self, y: &[f64; N]) -> f64 {
        match self.model {
            HydraulicModel::ThreeState => y[P1],
            HydraulicModel::FourState => y[P1] - y[P2],
        }
    }

    /// `f_p` is the load profile's force over this substep, N.
    fn eval(&self, y: &[f64; N], u: f64, f_p: f64) -> Derivative {
        let a = &self.act;
        let (x, v) = (y[X], y[V]);
        let i = match self.valve.kind {
            SpoolModel::Ideal => u,
            // The spool has mechanical stops at full opening.
            _ => y[IS].clamp(-a.valve.i_r, a.valve.i_r),
        };
        // ActuatorParams::volumes, with the areas at hand.
        let xc = x.clamp(-a.x_max, a.x_max);
        let (vol_b, vol_t) = (a.v_b0 + self.a_b * xc, a.v_t0 - self.a_t * xc);
        let mut dy = [0.0; N];
        let f_piston = match self.model {
            HydraulicModel::ThreeState => {
                // Eqs (1), (3), (4): ṗ_L = β c(x) (q_L − A v − C_L p_L).
                let p_l = y[P1];
                let q_l = load_flow(self.c_v, i, p_l, &self.supply);
                dy[P1] = a.beta_e * (1.0 / vol_b + 1.0 / vol_t) * (q_l - a.a_p * v - a.c_l * p_l);
                a.a_p * p_l
            }
            HydraulicModel::FourState => {
                // docs/physics.md §8: each chamber's own area; q_t flows into the top chamber.
                let (p_b, p_t) = (y[P1], y[P2]);
                let (q_b, q_t) = land_flows(self.c_v, i, p_b, p_t, &self.supply);
                let q_leak = a.c_l * (p_b - p_t);
                dy[P1] = a.beta_e / vol_b * (q_b - self.a_b * v - q_leak);
                dy[P2] = a.beta_e / vol_t * (q_t + self.a_t * v + q_leak);
                // ActuatorParams::piston_force.
                if self.symmetric {
                    self.a_b * (p_b - p_t)
                } else {
                    self.a_b * p_b - self.a_t * p_t
                }
            }
        };
        let fr = self.friction.evaluate(v, y[Z], y[VL]);
        let f_load = self.load.force(x, v) + f_p;
        let f_stop = self.end_stop.force(x, v, a.x_max);
        // Eq (7) with the end-stop contact; a multiply by 1/m, which does not wait for the
        // friction, instead of a division at the end of the path.
        let acc = (f_piston - f_load - fr.force - a.m_p * a.g + f_stop) * (1.0 / a.m_p);
        dy[X] = v;
        dy[V] = acc;
        dy[Z] = fr.z_dot;
        dy[VL] = fr.v_l_dot;
        let (dis, disd) = self.valve.rates(u, y[IS], y[ISD]);
        dy[IS] = dis;
        dy[ISD] = disd;
        Derivative {
            dy,
            a: acc,
            f_friction: fr.force,
        }
    }
}

/// The actuator stepped at the control tick.
#[derive(Debug, Clone)]
pub struct Plant {
    rhs: Rhs,
    y: [f64; N],
    u: f64,
    dt: f64,
    substeps: u32,
    sensors: Sensors,
    p_max: f64,
    /// Ticks stepped, for the load profile's time.
    ticks: u64,
    /// The load profile's force now, N.
    f_p: f64,
}

impl Plant {
    /// `ts` is the control tick, s; the plant is integrated with `cfg.substeps` RK4 steps per
    /// tick.
    pub fn new(
        act: &ActuatorParams,
        cfg: &PlantConfig,
        ts: f64,
        initial: &PlantState,
    ) -> Result<Self, ParamError> {
        act.validate("actuator")?;
        cfg.validate("plant")?;
        cfg.validate_with(act, ts)?;
        Ok(Self::unchecked(act, cfg, ts, initial))
    }

    /// [`Plant::new`] without the checks (the tests integrate what the checks refuse).
    fn unchecked(act: &ActuatorParams, cfg: &PlantConfig, ts: f64, initial: &PlantState) -> Self {
        let model = cfg.model;
        let mut y = [0.0; N];
        y[X] = initial.x;
        y[V] = initial.v;
        match model {
            HydraulicModel::ThreeState => y[P1] = initial.p_b - initial.p_t,
            HydraulicModel::FourState => {
                y[P1] = initial.p_b;
                y[P2] = initial.p_t;
            }
        }
        y[Z] = initial.z;
        y[VL] = initial.v_l;
        y[IS] = initial.i_s;
        y[ISD] = initial.i_s_dot;
        Self {
            rhs: Rhs {
                act: act.clone(),
                a_b: act.a_b(),
                a_t: act.a_t(),
                symmetric: act.is_symmetric(),
                profile: !cfg.load.samples.t.is_empty(),
                c_v: act.valve.c_v(),
                supply: Supply {
                    p_s: act.p_s,
                    p_r: act.p_r,
                    p_tr: cfg.valve.p_laminar,
                },
                model,
                valve: cfg.valve,
                friction: Friction::new(&cfg.friction),
                load: cfg.load.clone(),
                end_stop: cfg.end_stop,
            },
            y,
            u: saturate(initial.i_s, act.valve.i_r),
            dt: ts / cfg.substeps as f64,
            substeps: cfg.substeps,
            sensors: Sensors::new(cfg.sensors, cfg.seed),
            p_max: match model {
                // p_b = (p_s + p_R + p_L)/2 and p_t = (p_s + p_R − p_L)/2 stay above vacuum.
                HydraulicModel::ThreeState => act.p_s + act.p_r,
                HydraulicModel::FourState => 2.0 * act.p_s,
            },
            ticks: 0,
            f_p: cfg.load.samples.at(0.0, cfg.load.repeat),
        }
    }

    /// The steady state that moves at velocity v with acceleration a through position x
    /// (docs/physics.md §3.6: start on the reference so the controller does not saturate at t = 0).
    pub fn equilibrium(
        act: &ActuatorParams,
        cfg: &PlantConfig,
        x: f64,
        v: f64,
        a: f64,
    ) -> PlantState {
        let friction = Friction::new(&cfg.friction);
        let f_f = friction.steady(v);
        let force = act.m_p * (a + act.g) + f_f + cfg.load.force_at(0.0, x, v);
        let (z, v_l) = friction.steady_states(v);
        let (p_b, p_t, i_s) = if act.is_symmetric() {
            symmetric_equilibrium(act, force, v)
        } else {
            single_rod_equilibrium(act, force, v)
        };
        PlantState {
            x,
            v,
            p_b,
            p_t,
            z,
            v_l,
            i_s,
            i_s_dot: 0.0,
        }
    }

    pub fn actuator(&self) -> &ActuatorParams {
        &self.rhs.act
    }

    pub fn friction(&self) -> &Friction {
        &self.rhs.friction
    }

    /// The physical state now.
    pub fn state(&self) -> PlantState {
        let (p_b, p_t) = self.chamber_pressures();
        PlantState {
            x: self.y[X],
            v: self.y[V],
            p_b,
            p_t,
            z: self.y[Z],
            v_l: self.y[VL],
            i_s: self.spool_current(),
            i_s_dot: self.y[ISD],
        }
    }

    fn spool_current(&self) -> f64 {
        match self.rhs.valve.kind {
            SpoolModel::Ideal => self.u,
            _ => self.y[IS],
        }
    }

    fn chamber_pressures(&self) -> (f64, f64) {
        let a = &self.rhs.act;
        match self.rhs.model {
            HydraulicModel::ThreeState => {
                let p_l = self.y[P1];
                ((a.p_s + a.p_r + p_l) / 2.0, (a.p_s + a.p_r - p_l) / 2.0)
            }
            HydraulicModel::FourState => (self.y[P1], self.y[P2]),
        }
    }

    /// The truth at the current instant.
    pub fn truth(&self) -> TrueState {
        let d = self.rhs.eval(&self.y, self.u, self.f_p);
        let (p_b, p_t) = self.chamber_pressures();
        let a = &self.rhs.act;
        TrueState {
            x: self.y[X],
            v: self.y[V],
            a: d.a,
            p_t,
            p_b,
            p_s: a.p_s,
            p_r: a.p_r,
            f_friction: d.f_friction,
            z: self.y[Z],
            spool: self.spool_current() / a.valve.i_r,
            i_applied: self.u,
        }
    }

    /// Samples every sensor at the current instant (draws the channels' noise).
    pub fn measure(&mut self, truth: &TrueState) -> Measurement {
        self.sensors.read(&Measurement {
            x: truth.x,
            a: truth.a,
            p_t: truth.p_t,
            p_b: truth.p_b,
            p_s: truth.p_s,
            p_r: truth.p_r,
            i_meas: truth.i_applied,
        })
    }

    /// Holds the coil current `i_cmd` (saturated at the rated current) over one tick. The
    /// load profile's force is held over each substep at its value at the substep's start.
    pub fn step(&mut self, i_cmd: f64) {
        let u = saturate(i_cmd, self.rhs.act.valve.i_r);
        self.u = u;
        let rhs = &self.rhs;
        let load = &rhs.load;
        let p_max = self.p_max;
        let t0 = self.ticks as f64 * self.dt * self.substeps as f64;
        for k in 0..self.substeps {
            let f_p = if rhs.profile {
                load.samples.at(t0 + k as f64 * self.dt, load.repeat)
            } else {
                0.0
            };
            rk4_step(&mut self.y, self.dt, |y| rhs.eval(y, u, f_p).dy);
            // Chamber pressures cannot fall below vacuum (cavitation) or rise without bound.
            match rhs.model {
                HydraulicModel::ThreeState => self.y[P1] = self.y[P1].clamp(-p_max, p_max),
                HydraulicModel::FourState => {
                    self.y[P1] = self.y[P1].clamp(0.0, p_max);
                    self.y[P2] = self.y[P2].clamp(0.0, p_max);
                }
            }
        }
        self.ticks += 1;
        self.f_p = load.samples.at(
            self.ticks as f64 * self.dt * self.substeps as f64,
            load.repeat,
        );
    }

    /// Load pressure p_L = p_b − p_t, Pa.
    pub fn load_pressure(&self) -> f64 {
        self.rhs.p_l(&self.y)
    }
}

/// Chamber pressures and spool current of a symmetric cylinder pushing `force` at velocity
/// v, under Merritt's p_b + p_t = p_s + p_R.
fn symmetric_equilibrium(act: &ActuatorParams, force: f64, v: f64) -> (f64, f64, f64) {
    let p_l = force / act.a_p;
    // The spool opening that delivers q_L = A v + C_L p_L at this load pressure.
    let q = act.a_p * v + act.c_l * p_l;
    let sign = if q >= 0.0 { 1.0 } else { -1.0 };
    let drop = ((act.p_s - act.p_r - sign * p_l) / 2.0).max(1.0);
    let i_s = saturate(q / (act.valve.c_v() * drop.sqrt()), act.valve.i_r);
    (
        (act.p_s + act.p_r + p_l) / 2.0,
        (act.p_s + act.p_r - p_l) / 2.0,
        i_s,
    )
}

/// The same for a single-rod cylinder (docs/physics.md §8): the two lands pass A_b v and A_t v
/// (leakage left out of the split), so their drops stand in the ratio α² and, with
/// A_b p_b − A_t p_t = force, fix both pressures.
fn single_rod_equilibrium(act: &ActuatorParams, force: f64, v: f64) -> (f64, f64, f64) {
    let (a_b, a_t, alpha) = (act.a_b(), act.a_t(), act.area_ratio());
    let k = a_b / (alpha * alpha) + a_t;
    let (p_b, p_t, land_drop) = if v >= 0.0 {
        // Extending: p_s − p_b = (p_t − p_R)/α².
        let p_t = (a_b * act.p_s + a_b * act.p_r / (alpha * alpha) - force) / k;
        let p_b = act.p_s - (p_t - act.p_r) / (alpha * alpha);
        (p_b, p_t, act.p_s - p_b)
    } else {
        // Retracting: p_b − p_R = (p_s − p_t)/α².
        let p_t = (a_b * act.p_r + a_b * act.p_s / (alpha * alpha) - force) / k;
        let p_b = act.p_r + (act.p_s - p_t) / (alpha * alpha);
        (p_b, p_t, p_b - act.p_r)
    };
    let q_b = a_b * v + act.c_l * (p_b - p_t);
    let i_s = saturate(
        q_b / (act.valve.c_v() * land_drop.max(1.0).sqrt()),
        act.valve.i_r,
    );
    (p_b, p_t, i_s)
}

#[cfg(test)]
mod tests;
