//! Velocity from what a rig measures. The law never sees the emulator's true velocity.
//!
//! - `kalman` (default): a steady-state kinematic Kalman filter with state (x, v). The
//!   accelerometer drives the prediction, integrated with the trapezoid rule between the previous
//!   and the current sample (exact for an acceleration linear over the tick), and the LVDT
//!   corrects it. The gain comes from the discrete Riccati equation for white accelerometer noise
//!   σ_a and position noise σ_x, solved once at construction.
//! - `difference`: (x_n − x_{n−1})/Ts through a first-order low-pass at `cutoff_hz`; simple,
//!   but it lags by about 1/(2π f_c).

use eha_config::{VelocityConfig, VelocityEstimatorKind};

#[derive(Debug, Clone)]
pub struct VelocityEstimator {
    kind: VelocityEstimatorKind,
    ts: f64,
    /// Kalman gain on the position innovation, for x̂ and v̂.
    gain: (f64, f64),
    /// Low-pass smoothing factor of the difference estimator.
    alpha: f64,
    x: f64,
    v: f64,
    a_prev: f64,
    x_prev: f64,
    /// The tick of the last sample; `None` before the first.
    last_seq: Option<u64>,
}

impl VelocityEstimator {
    pub fn new(cfg: &VelocityConfig, ts: f64) -> Self {
        Self {
            kind: cfg.kind,
            ts,
            gain: steady_state_gain(ts, cfg.sigma_x, cfg.sigma_a),
            alpha: 1.0 - (-2.0 * std::f64::consts::PI * cfg.cutoff_hz * ts).exp(),
            x: 0.0,
            v: 0.0,
            a_prev: 0.0,
            x_prev: 0.0,
            last_seq: None,
        }
    }

    /// The Kalman gain (position, velocity) per metre of innovation.
    pub fn gain(&self) -> (f64, f64) {
        self.gain
    }

    /// The latest velocity estimate, once a sample has been fed.
    pub fn velocity(&self) -> Option<f64> {
        self.last_seq.map(|_| self.v)
    }

    /// Feeds the sample of tick `seq` (position x, acceleration a) and returns (x̂, v̂).
    /// `v_prior` is the velocity assumed at the first sample (the controller starts on its
    /// reference). Ticks the controller never saw (it was descheduled, samples were dropped)
    /// are predicted over: the filter steps by the time since the last sample, not by one tick.
    /// A tick at or before the last one is a new run and restarts the filter.
    pub fn update(&mut self, seq: u64, x: f64, a: f64, v_prior: f64) -> (f64, f64) {
        let gap = match self.last_seq {
            Some(last) if seq > last => seq - last,
            _ => 0,
        };
        self.last_seq = Some(seq);
        if gap == 0 {
            self.x = x;
            self.v = v_prior;
            self.a_prev = a;
            self.x_prev = x;
            return (self.x, self.v);
        }
        let ts = self.ts * gap as f64;
        if ts > RESTART_AFTER_S {
            // Extrapolating the old state over a long stall with a gain tuned for one tick
            // turns a millimetre of innovation into metres per second; the mean velocity over
            // the gap is the honest restart (zero when a tripped valve held the piston).
            self.v = (x - self.x_prev) / ts;
            self.x = x;
            self.a_prev = a;
            self.x_prev = x;
            return (self.x, self.v);
        }
        match self.kind {
            VelocityEstimatorKind::Kalman => {
                let x_pred = self.x + self.v * ts + (2.0 * self.a_prev + a) * ts * ts / 6.0;
                let v_pred = self.v + 0.5 * (self.a_prev + a) * ts;
                let innovation = x - x_pred;
                self.x = x_pred + self.gain.0 * innovation;
                self.v = v_pred + self.gain.1 * innovation;
            }
            VelocityEstimatorKind::Difference => {
                let raw = (x - self.x_prev) / ts;
                self.v += self.alpha * (raw - self.v);
                self.x = x;
            }
        }
        self.a_prev = a;
        self.x_prev = x;
        (self.x, self.v)
    }
}

/// A gap in the samples longer than this restarts the filter instead of predicting over it.
const RESTART_AFTER_S: f64 = 5e-3;

/// Steady-state gain of the (x, v) filter with F = [[1, T], [0, 1]], process noise from a white
/// acceleration error σ_a through G = [T²/2, T], and H = [1, 0], R = σ_x².
fn steady_state_gain(ts: f64, sigma_x: f64, sigma_a: f64) -> (f64, f64) {
    let q = sigma_a * sigma_a;
    let g = [ts * ts / 2.0, ts];
    let r = sigma_x * sigma_x;
    // P symmetric: [p00, p01; p01, p11], start from a diffuse prior.
    let (mut p00, mut p01, mut p11) = (r * 1e6, 0.0, (r / (ts * ts)) * 1e6);
    let mut k = (0.0, 0.0);
    for _ in 0..200_000 {
        // Predict: P = F P Fᵀ + G Gᵀ q.
        let a00 = p00 + 2.0 * ts * p01 + ts * ts * p11 + g[0] * g[0] * q;
        let a01 = p01 + ts * p11 + g[0] * g[1] * q;
        let a11 = p11 + g[1] * g[1] * q;
        // Update with H = [1, 0].
        let s = a00 + r;
        let k_new = (a00 / s, a01 / s);
        p00 = (1.0 - k_new.0) * a00;
        p01 = (1.0 - k_new.0) * a01;
        p11 = a11 - k_new.1 * a01;
        let converged = (k_new.0 - k.0).abs() <= 1e-13 * k_new.0.abs()
            && (k_new.1 - k.1).abs() <= 1e-13 * k_new.1.abs();
        k = k_new;
        if converged {
            break;
        }
    }
    k
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track(cfg: &VelocityConfig, ts: f64, seconds: f64) -> f64 {
        track_seen(cfg, ts, seconds, |_| true)
    }

    /// The worst velocity error over the samples `seen` lets through.
    fn track_seen(
        cfg: &VelocityConfig,
        ts: f64,
        seconds: f64,
        seen: impl Fn(usize) -> bool,
    ) -> f64 {
        let mut est = VelocityEstimator::new(cfg, ts);
        let w = 4.0 * std::f64::consts::PI;
        let mut worst: f64 = 0.0;
        for k in (0..(seconds / ts) as usize).filter(|k| seen(*k)) {
            let t = k as f64 * ts;
            let (x, v, a) = (
                0.02 * (w * t).sin(),
                0.02 * w * (w * t).cos(),
                -0.02 * w * w * (w * t).sin(),
            );
            let (_, v_hat) = est.update(k as u64, x, a, 0.02 * w);
            if t > 0.1 {
                worst = worst.max((v_hat - v).abs());
            }
        }
        worst
    }

    #[test]
    fn kalman_tracks_an_exact_sine_closely() {
        let err = track(&VelocityConfig::default(), 2e-4, 1.0);
        assert!(err < 1e-5, "{err}");
    }

    /// A controller descheduled for 12 ticks of every 30 (a loaded 2-core machine) still knows
    /// the velocity: the filter predicts over the gap.
    #[test]
    fn missed_samples_are_predicted_over() {
        let err = track_seen(&VelocityConfig::default(), 2e-4, 1.0, |k| k % 30 < 18);
        assert!(err < 1e-4, "{err}");
    }

    /// A controller stopped for 200 ms while the tripped valve held the piston: the filter
    /// restarts at rest instead of extrapolating the motion before the stall.
    #[test]
    fn a_long_stall_restarts_the_filter() {
        let ts = 2e-4;
        let mut est = VelocityEstimator::new(&VelocityConfig::default(), ts);
        let w = 4.0 * std::f64::consts::PI;
        let mut k = 0;
        while k < 2000 {
            let t = k as f64 * ts;
            est.update(
                k,
                0.02 * (w * t).sin(),
                -0.02 * w * w * (w * t).sin(),
                0.02 * w,
            );
            k += 1;
        }
        let held = 0.02 * (w * 1999.0 * ts).sin();
        let (_, v) = est.update(3000, held, 0.0, 0.0);
        assert!(v.abs() < 1e-4, "{v}");
        let (_, v) = est.update(3001, held, 0.0, 0.0);
        assert!(v.abs() < 1e-4, "{v}");
    }

    #[test]
    fn difference_lags_but_follows() {
        let cfg = VelocityConfig {
            kind: VelocityEstimatorKind::Difference,
            ..Default::default()
        };
        let err = track(&cfg, 2e-4, 1.0);
        // A 500 Hz first-order filter lags 2 Hz by about 0.4 %, plus half a tick of difference.
        assert!(err < 0.01 * 0.2513, "{err}");
    }

    #[test]
    fn gain_is_between_zero_and_one_and_trusts_a_quiet_lvdt_more() {
        let quiet = steady_state_gain(2e-4, 1e-7, 0.05);
        let noisy = steady_state_gain(2e-4, 1e-5, 0.05);
        assert!(quiet.0 > noisy.0 && quiet.0 < 1.0 && noisy.0 > 0.0);
        assert!(quiet.1 > noisy.1 && noisy.1 > 0.0);
    }
}
