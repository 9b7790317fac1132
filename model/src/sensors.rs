//! Sensor models: what a rig measures (LVDT, accelerometer, four pressure transducers, the valve
//! current monitor), each with offset, Gaussian noise from a seeded generator and quantization.
//! Every channel is exact by default.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::params::{Check, ParamError, join};

/// One channel: y = q(y_true + offset + σ·n), n ~ N(0, 1), q rounds to a multiple of `quantum`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Channel {
    /// Additive bias, in the channel's unit.
    pub offset: f64,
    /// Standard deviation of white Gaussian noise, in the channel's unit.
    pub noise: f64,
    /// Resolution; 0 for none.
    pub quantum: f64,
}

impl Channel {
    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        let c = Check::new(prefix);
        c.that("offset", self.offset, true, "finite")?;
        c.non_negative("noise", self.noise, "")?;
        c.non_negative("quantum", self.quantum, "")
    }

    fn apply(&self, y: f64, rng: &mut ChaCha8Rng) -> f64 {
        let mut y = y + self.offset;
        // Draw only for noisy channels: a noise-free channel is then exactly the truth and the
        // other channels' noise does not depend on which channels are noisy.
        if self.noise > 0.0 {
            let n: f64 = StandardNormal.sample(rng);
            y += self.noise * n;
        }
        if self.quantum > 0.0 {
            y = (y / self.quantum).round() * self.quantum;
        }
        y
    }
}

/// Units: x m, a m/s², pressures Pa, i_meas A.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    pub x: Channel,
    pub a: Channel,
    pub p_t: Channel,
    pub p_b: Channel,
    pub p_s: Channel,
    pub p_r: Channel,
    pub i_meas: Channel,
}

impl SensorConfig {
    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        self.x.validate(&join(prefix, "x"))?;
        self.a.validate(&join(prefix, "a"))?;
        self.p_t.validate(&join(prefix, "p_t"))?;
        self.p_b.validate(&join(prefix, "p_b"))?;
        self.p_s.validate(&join(prefix, "p_s"))?;
        self.p_r.validate(&join(prefix, "p_r"))?;
        self.i_meas.validate(&join(prefix, "i_meas"))
    }
}

/// The physical quantities a rig measures at one sample instant (true values in, readings out).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    /// Piston position, m (up positive).
    pub x: f64,
    /// Piston acceleration, m/s².
    pub a: f64,
    /// Top and bottom chamber pressures, Pa.
    pub p_t: f64,
    pub p_b: f64,
    /// Supply and return pressures, Pa.
    pub p_s: f64,
    pub p_r: f64,
    /// Valve coil current, A.
    pub i_meas: f64,
}

/// The sensors of one rig with their own reproducible noise stream.
#[derive(Debug, Clone)]
pub struct Sensors {
    cfg: SensorConfig,
    rng: ChaCha8Rng,
}

impl Sensors {
    pub fn new(cfg: SensorConfig, seed: u64) -> Self {
        Self {
            cfg,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    pub fn read(&mut self, truth: &Measurement) -> Measurement {
        let c = &self.cfg;
        let r = &mut self.rng;
        Measurement {
            x: c.x.apply(truth.x, r),
            a: c.a.apply(truth.a, r),
            p_t: c.p_t.apply(truth.p_t, r),
            p_b: c.p_b.apply(truth.p_b, r),
            p_s: c.p_s.apply(truth.p_s, r),
            p_r: c.p_r.apply(truth.p_r, r),
            i_meas: c.i_meas.apply(truth.i_meas, r),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth() -> Measurement {
        Measurement {
            x: 0.01,
            a: 1.0,
            p_t: 10e6,
            p_b: 11e6,
            p_s: 20.7e6,
            p_r: 0.345e6,
            i_meas: 0.01,
        }
    }

    #[test]
    fn default_is_exact() {
        let mut s = Sensors::new(SensorConfig::default(), 1);
        assert_eq!(s.read(&truth()), truth());
    }

    #[test]
    fn noise_is_reproducible_and_has_the_configured_spread() {
        let cfg = SensorConfig {
            x: Channel {
                noise: 1e-6,
                ..Default::default()
            },
            ..Default::default()
        };
        let mut a = Sensors::new(cfg, 7);
        let mut b = Sensors::new(cfg, 7);
        let n = 20_000;
        let mut sum2 = 0.0;
        for _ in 0..n {
            let ya = a.read(&truth());
            assert_eq!(ya, b.read(&truth()));
            sum2 += (ya.x - 0.01).powi(2);
            assert_eq!(ya.a, 1.0);
        }
        let sd = (sum2 / n as f64).sqrt();
        assert!((sd - 1e-6).abs() < 0.03e-6, "{sd}");
    }

    #[test]
    fn offset_and_quantization() {
        let cfg = SensorConfig {
            p_b: Channel {
                offset: 1234.0,
                quantum: 1000.0,
                noise: 0.0,
            },
            ..Default::default()
        };
        let mut s = Sensors::new(cfg, 1);
        assert_eq!(s.read(&truth()).p_b, 11_001_000.0);
    }
}
