//! What the study measures of one run: errors after the start-up transient over whole cycles,
//! near velocity reversals and elsewhere, currents, and the analytic bound of docs/physics.md §3.7.

use eha_config::RigFile;
use eha_config::{AccelSource, ReferenceConfig};

use crate::trace::Trace;

/// Samples within this fraction of the reference's period of a zero crossing of its velocity
/// are "near a reversal" (20 ms of the paper's 2 Hz sine).
pub const NEAR_REVERSAL: f64 = 0.04;

/// The measured window: whole cycles of the reference after the first cycle (and after any
/// ramp-in).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    pub start_s: f64,
    pub cycles: u32,
    pub period_s: f64,
}

impl Window {
    pub fn of(rig: &RigFile, duration: f64) -> Result<Self, String> {
        let (frequency, ramp) = match &rig.reference {
            ReferenceConfig::Sine {
                frequency, ramp, ..
            } => (*frequency, *ramp),
            _ => return Err("the study needs a sine reference (reference.kind = \"sine\")".into()),
        };
        let period = 1.0 / frequency;
        let start = ((ramp / period).ceil() + 1.0) * period;
        let cycles = ((duration - start) / period + 1e-9).floor();
        if cycles < 1.0 {
            return Err(format!(
                "--duration {duration} s leaves no whole cycle after the first {start} s"
            ));
        }
        Ok(Self {
            start_s: start,
            cycles: cycles as u32,
            period_s: period,
        })
    }

    pub fn end_s(&self) -> f64 {
        self.start_s + self.cycles as f64 * self.period_s
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Metrics {
    pub peak_error_m: f64,
    pub rms_error_m: f64,
    pub peak_error_near_reversal_m: f64,
    pub peak_error_elsewhere_m: f64,
    /// Time of the peak error and its distance to the nearest reversal, s.
    pub peak_time_s: f64,
    pub peak_from_reversal_s: f64,
    pub peak_current_a: f64,
    pub saturated_ticks: u64,
    /// max |F_f,true − F̂_f| over the window, N.
    pub max_friction_error_n: f64,
    /// The analytic bound on the friction-induced error, m.
    pub bound_m: f64,
    /// "Near a reversal" for this reference: within this of a zero crossing, s.
    pub near_reversal_s: f64,
}

/// ‖h‖₁ of h(t), the impulse response of (s + b₀)/(s³ + k₃s² + k₂s + k₁): the error per unit
/// of friction error, e = −(1/m)·h * ΔF (docs/physics.md §3.7). With the accelerometer b₀ = 0 and a
/// triple pole at −p it is 4e⁻²/p²; with the model-based acceleration b₀ = k₃ and it is 3/p².
pub fn error_gain_l1(k1: f64, k2: f64, k3: f64, b0: f64) -> f64 {
    // y''' + k3 y'' + k2 y' + k1 y = δ(t), h = y' + b0 y. Integrate from y''(0+) = 1.
    let slowest = k1 / k2.max(1e-12);
    let dt = 1e-3 / k3.max(1.0);
    let t_end = 40.0 / slowest.min(k3).max(1e-6);
    let (mut y, mut yd, mut ydd) = (0.0f64, 0.0f64, 1.0f64);
    let mut sum = 0.0;
    let steps = (t_end / dt) as usize;
    for _ in 0..steps {
        let f = |y: f64, yd: f64, ydd: f64| (yd, ydd, -k3 * ydd - k2 * yd - k1 * y);
        let (a1, b1, c1) = f(y, yd, ydd);
        let (a2, b2, c2) = f(y + 0.5 * dt * a1, yd + 0.5 * dt * b1, ydd + 0.5 * dt * c1);
        let (a3, b3, c3) = f(y + 0.5 * dt * a2, yd + 0.5 * dt * b2, ydd + 0.5 * dt * c2);
        let (a4, b4, c4) = f(y + dt * a3, yd + dt * b3, ydd + dt * c3);
        let h_old = yd + b0 * y;
        y += dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
        yd += dt / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4);
        ydd += dt / 6.0 * (c1 + 2.0 * c2 + 2.0 * c3 + c4);
        sum += 0.5 * (h_old.abs() + (yd + b0 * y).abs()) * dt;
    }
    sum
}

/// The bound on the friction-induced error per newton of friction error, m/N. With the
/// model-based acceleration the error equation is e⃛ + k₃ë + k₂ė + k₁e = −(ΔḞ + k₃ΔF)/m
/// (docs/physics.md §3.4), hence b₀ = k₃.
pub fn bound_per_newton(rig: &RigFile) -> f64 {
    let g = eha_controller::gains::Gains::from_poles(&rig.controller.poles);
    let b0 = match rig.controller.accel_source {
        AccelSource::Accelerometer => 0.0,
        AccelSource::Model => g.k3,
    };
    error_gain_l1(g.k1, g.k2, g.k3, b0) / rig.actuator.m_p
}

pub fn measure(trace: &Trace, rig: &RigFile, window: &Window) -> Metrics {
    let ts = rig.rig.ts;
    let first = (window.start_s / ts).round() as usize;
    let last = ((window.end_s() / ts).round() as usize).min(trace.len());
    // Zero crossings of the reference velocity, interpolated.
    let mut crossings = Vec::new();
    for k in 1..trace.len() {
        let (a, b) = (trace.v_d[k - 1], trace.v_d[k]);
        if (a > 0.0) != (b > 0.0) && a != b {
            crossings.push(ts * ((k - 1) as f64 + a / (a - b)));
        }
    }
    let distance = |t: f64| {
        crossings
            .iter()
            .map(|c| (t - c).abs())
            .fold(f64::INFINITY, f64::min)
    };
    let mut m = Metrics {
        near_reversal_s: NEAR_REVERSAL * window.period_s,
        ..Default::default()
    };
    let mut sum2 = 0.0;
    for k in first..last {
        let t = k as f64 * ts;
        let e = trace.e[k].abs();
        sum2 += trace.e[k] * trace.e[k];
        if e > m.peak_error_m {
            m.peak_error_m = e;
            m.peak_time_s = t;
        }
        if distance(t) <= m.near_reversal_s {
            m.peak_error_near_reversal_m = m.peak_error_near_reversal_m.max(e);
        } else {
            m.peak_error_elsewhere_m = m.peak_error_elsewhere_m.max(e);
        }
        m.peak_current_a = m.peak_current_a.max(trace.i_v[k].abs());
        m.saturated_ticks += trace.saturated[k] as u64;
        m.max_friction_error_n = m
            .max_friction_error_n
            .max((trace.f_true[k] - trace.f_hat[k]).abs());
    }
    m.rms_error_m = (sum2 / (last - first).max(1) as f64).sqrt();
    m.peak_from_reversal_s = distance(m.peak_time_s);
    m.bound_m = bound_per_newton(rig) * m.max_friction_error_n;
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn l1_norm_of_the_triple_pole_response() {
        let p: f64 = 300.0;
        let got = error_gain_l1(p * p * p, 3.0 * p * p, 3.0 * p, 0.0);
        let want = 4.0 * (-2.0f64).exp() / (p * p);
        assert!((got - want).abs() / want < 1e-3, "{got} vs {want}");
        // docs/physics.md §3.7: 5.47e-7 m/N for 11 kg; 3.03e-6 m/N with the model-based ẍ.
        assert!((want / 11.0 - 5.47e-7).abs() < 0.01e-7);
        let model = error_gain_l1(p * p * p, 3.0 * p * p, 3.0 * p, 3.0 * p) / 11.0;
        assert!((model - 3.03e-6).abs() < 0.01e-6, "{model}");
    }

    #[test]
    fn the_window_is_whole_cycles_after_the_first() {
        let rig = RigFile::default();
        let w = Window::of(&rig, 2.5).unwrap();
        assert_eq!((w.start_s, w.cycles), (0.5, 4));
        assert!(Window::of(&rig, 0.9).is_err());
    }
}
