//! A PID position controller with velocity feedforward, as a lab would write its own: a plain
//! struct with one step per sample, run by `eha-sdk` (see `main.rs`, four lines).
//!
//! i_v = i_ff(ẋ_d) + k_p e + k_i ∫e dt + k_d ė, with e = x_d − x and the feedforward the
//! no-load valve current for the reference velocity, A ẋ_d / (C_v √((p_s − p_R)/2)). The
//! integrator stops while the current is at its limit (anti-windup) and while the station is
//! tripped, so that the controller takes over again without a jump after `eha reset`. Its
//! four terms are channels of its own: the log's `telemetry.pid_ff`, `telemetry.pid_p`, ...

use eha_controller::reference::Reference;
use eha_sdk::{
    Channel, CommandSample, Controller, RigFile, SensorSample, TelemetrySample, sensor_flags,
};

pub struct Pid {
    reference: Reference,
    ts: f64,
    /// Gains, A/m, A/(m·s), A·s/m.
    kp: f64,
    ki: f64,
    kd: f64,
    /// No-load valve current per m/s of piston speed, A·s/m.
    ff: f64,
    i_max: f64,
    integral: f64,
    last_e: Option<f64>,
    /// This tick's feedforward, P, I and D currents, A ([`CHANNELS`]).
    terms: [f64; 4],
}

/// The terms of the command, as channels of the log and the viewer.
pub const CHANNELS: [Channel<'static>; 4] = [
    ("pid_ff", "A"),
    ("pid_p", "A"),
    ("pid_i", "A"),
    ("pid_d", "A"),
];

impl Pid {
    /// The PID of `rig`: k_p from `controller.p_gain`, k_i and k_d for a loop about 10× slower
    /// than the hydraulics; the rig's reference, Ts and valve.
    pub fn new(rig: &RigFile) -> Self {
        let a = &rig.actuator;
        let kp = rig.controller.p_gain;
        Self {
            reference: Reference::new(&rig.reference),
            ts: rig.rig.ts,
            kp,
            ki: kp * 5.0,
            kd: kp * 0.002,
            // The symmetric no-load current per m/s (for a single-rod cylinder the cap side's).
            ff: a.a_b() / (a.valve.c_v() * ((a.p_s - a.p_r) / 2.0).sqrt()),
            i_max: rig.i_max(),
            integral: 0.0,
            last_e: None,
            terms: [0.0; 4],
        }
    }
}

impl Controller for Pid {
    fn step(&mut self, s: &SensorSample, tel: &mut TelemetrySample) -> CommandSample {
        let r = self.reference.at(s.seq as f64 * self.ts);
        let e = r.x - s.x;
        let de = self.last_e.map_or(0.0, |last| (e - last) / self.ts);
        self.last_e = Some(e);
        self.terms = [
            self.ff * r.v,
            self.kp * e,
            self.ki * self.integral,
            self.kd * de,
        ];
        let unclamped = self.terms.iter().sum::<f64>();
        let i_v = unclamped.clamp(-self.i_max, self.i_max);
        let tripped = s.flags & sensor_flags::SAFE != 0;
        if tripped {
            self.integral = 0.0;
        } else if i_v == unclamped {
            self.integral += e * self.ts;
        }
        (tel.x_d, tel.v_d, tel.a_d, tel.j_d) = (r.x, r.v, r.a, r.j);
        tel.e = s.x - r.x;
        tel.i_v = i_v;
        tel.saturated = (i_v != unclamped) as u32;
        CommandSample {
            seq: s.seq,
            i_v,
            flags: 0,
        }
    }

    fn channels(&self) -> &[Channel<'_>] {
        &CHANNELS
    }

    fn channel_values(&self, values: &mut [f64]) {
        values.copy_from_slice(&self.terms);
    }
}
