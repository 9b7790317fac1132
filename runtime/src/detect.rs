//! The station's limit and error detectors (`[station.detectors]`), the same on every station:
//! position, speed and chamber pressures outside their limits, the valve current held at the
//! law's limit, a sustained rate of missed command deadlines, and the tracking error that the
//! controller runtime flags on its command. A detector set to `trip` puts its fault bit in the
//! tick's trip; one set to `warn` is named the first time it fires, counted each time, and
//! kept in [`Detectors::warned`] for `status`, the log and the summary.
//!
//! Everything is sized at start; a tick's check allocates nothing.

use eha_config::{Action, Detectors as Config};
use eha_msg::{SensorSample, command_flags, fault, sensor_flags};

/// The speed is taken from the position over this long, s: long enough that an LVDT's noise
/// (µm) makes mm/s, short enough to see a runaway within a few ms.
const SPEED_SPAN_S: f64 = 1e-3;

/// What one tick showed the detectors.
#[derive(Debug, Clone, Copy)]
pub struct Tick<'a> {
    pub sensor: &'a SensorSample,
    /// The current applied over the tick, A.
    pub i_v: f64,
    /// The command of this tick missed its deadline.
    pub missed: bool,
    /// The flags of this tick's command (0 without one).
    pub command_flags: u32,
}

pub struct Detectors {
    cfg: Config,
    ts: f64,
    i_max: f64,
    /// Positions of the last ticks, a ring; the speed is the difference across it.
    x_ring: Vec<f64>,
    x_seen: usize,
    saturated_ticks: u64,
    saturation_ticks: u64,
    /// Missed deadlines of the last `miss_window` s, a ring.
    misses: Vec<bool>,
    miss_at: usize,
    miss_count: usize,
    miss_limit: usize,
    /// Detectors firing at the last tick, so that a warning is named once per episode.
    firing: u32,
    /// Detectors set to `warn` that fired in this run.
    pub warned: u32,
    /// How many episodes of warnings, all detectors together.
    pub warnings: u64,
}

impl Detectors {
    /// The detectors of a station ticking every `ts` s whose law clips the current at
    /// `i_max` A.
    pub fn new(cfg: &Config, ts: f64, i_max: f64) -> Self {
        let ticks = |s: f64| (s / ts).round().max(1.0) as usize;
        let window = ticks(cfg.miss_window);
        Self {
            cfg: *cfg,
            ts,
            i_max,
            x_ring: vec![0.0; ticks(SPEED_SPAN_S)],
            x_seen: 0,
            saturated_ticks: 0,
            saturation_ticks: ticks(cfg.saturation) as u64,
            misses: vec![false; window],
            miss_at: 0,
            miss_count: 0,
            miss_limit: (cfg.miss_rate * window as f64).floor() as usize,
            firing: 0,
            warned: 0,
            warnings: 0,
        }
    }

    /// Forgets the history (after `eha reset`: what came before the trip is not held against
    /// the resumed loop).
    pub fn clear(&mut self) {
        self.x_seen = 0;
        self.saturated_ticks = 0;
        self.misses.fill(false);
        self.miss_count = 0;
        self.firing = 0;
    }

    /// Checks one tick; returns the fault bits of the detectors set to `trip` that fired.
    pub fn check(&mut self, seq: u64, t: &Tick) -> u32 {
        let fired = self.measure(t);
        let mut trip = 0;
        for (bit, action) in self.actions() {
            if fired & bit == 0 {
                continue;
            }
            match action {
                Action::Trip => trip |= bit,
                Action::Warn => {
                    if self.firing & bit == 0 {
                        self.warnings += 1;
                        if self.warned & bit == 0 {
                            tracing::warn!(
                                seq,
                                detector = %fault::describe(bit),
                                "detector fired (counted from now on, not named again)"
                            );
                        }
                    }
                    self.warned |= bit;
                }
            }
        }
        self.firing = fired;
        trip
    }

    fn actions(&self) -> [(u32, Action); 6] {
        let c = &self.cfg;
        [
            (fault::TRACKING_ERROR, c.tracking_error_action),
            (fault::POSITION_LIMIT, c.position_action),
            (fault::VELOCITY_LIMIT, c.velocity_action),
            (fault::PRESSURE_LIMIT, c.pressure_action),
            (fault::VALVE_SATURATED, c.saturation_action),
            (fault::DEADLINE_MISS_RATE, c.miss_rate_action),
        ]
    }

    /// The bits of every detector that fires at this tick, whatever its action.
    fn measure(&mut self, t: &Tick) -> u32 {
        let c = self.cfg;
        let s = t.sensor;
        let mut fired = 0;
        if t.command_flags & command_flags::TRACKING_ERROR != 0 {
            fired |= fault::TRACKING_ERROR;
        }
        if s.flags & sensor_flags::X != 0 {
            if !(c.x_min..=c.x_max).contains(&s.x) {
                fired |= fault::POSITION_LIMIT;
            }
            if self.speed(s.x).is_some_and(|v| v.abs() > c.velocity) {
                fired |= fault::VELOCITY_LIMIT;
            }
        }
        for (bit, p) in [(sensor_flags::P_T, s.p_t), (sensor_flags::P_B, s.p_b)] {
            if s.flags & bit != 0 && !(c.p_min..=c.p_max).contains(&p) {
                fired |= fault::PRESSURE_LIMIT;
            }
        }
        // The law clips at i_max exactly; the margin covers an external law's rounding.
        if t.i_v.abs() >= self.i_max * (1.0 - 1e-6) {
            self.saturated_ticks += 1;
        } else {
            self.saturated_ticks = 0;
        }
        if self.saturated_ticks > self.saturation_ticks {
            fired |= fault::VALVE_SATURATED;
        }
        if self.miss(t.missed) > self.miss_limit {
            fired |= fault::DEADLINE_MISS_RATE;
        }
        fired
    }

    /// Puts `x` in the ring; once it is full, the speed from the position the ring's length
    /// of ticks ago, m/s.
    fn speed(&mut self, x: f64) -> Option<f64> {
        let n = self.x_ring.len();
        let at = self.x_seen % n;
        let oldest = self.x_ring[at];
        self.x_ring[at] = x;
        self.x_seen += 1;
        (self.x_seen > n).then(|| (x - oldest) / (n as f64 * self.ts))
    }

    /// Puts a tick's miss in the window; the misses in it now.
    fn miss(&mut self, missed: bool) -> usize {
        let old = std::mem::replace(&mut self.misses[self.miss_at], missed);
        self.miss_count = self.miss_count + missed as usize - old as usize;
        self.miss_at = (self.miss_at + 1) % self.misses.len();
        self.miss_count
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: f64 = 2e-4;

    fn sensor(x: f64) -> SensorSample {
        SensorSample {
            x,
            p_t: 10e6,
            p_b: 10e6,
            flags: sensor_flags::ALL,
            ..Default::default()
        }
    }

    /// Runs `ticks` ticks of `tick(k)` and returns the first tick that tripped, and its bits.
    fn first_trip(
        d: &mut Detectors,
        ticks: u64,
        mut tick: impl FnMut(u64) -> (SensorSample, f64, bool, u32),
    ) -> Option<(u64, u32)> {
        (0..ticks).find_map(|k| {
            let (s, i_v, missed, flags) = tick(k);
            let t = Tick {
                sensor: &s,
                i_v,
                missed,
                command_flags: flags,
            };
            let bits = d.check(k, &t);
            (bits != 0).then_some((k, bits))
        })
    }

    #[test]
    fn a_quiet_loop_fires_nothing() {
        let mut d = Detectors::new(&Config::default(), TS, 0.05);
        // A 20 mm / 2 Hz sine: 0.25 m/s at its peak.
        let hit = first_trip(&mut d, 20_000, |k| {
            let x = 0.02 * (2.0 * std::f64::consts::PI * 2.0 * k as f64 * TS).sin();
            (sensor(x), 0.02, k % 50 == 0, 0)
        });
        assert_eq!(hit, None);
        assert_eq!(d.warned, 0);
    }

    /// A tick's sample, valve current, miss and command flags, from the tick number.
    type TickOf = Box<dyn FnMut(u64) -> (SensorSample, f64, bool, u32)>;

    #[test]
    fn each_detector_trips_with_its_name() {
        let cfg = Config::default();
        let cases: [(u32, TickOf); 6] = [
            (
                fault::TRACKING_ERROR,
                Box::new(|_| (sensor(0.0), 0.0, false, command_flags::TRACKING_ERROR)),
            ),
            (
                fault::POSITION_LIMIT,
                Box::new(|_| (sensor(0.049), 0.0, false, 0)),
            ),
            // 1 m/s
            (
                fault::VELOCITY_LIMIT,
                Box::new(|k| (sensor(-0.04 + k as f64 * TS), 0.0, false, 0)),
            ),
            (
                fault::PRESSURE_LIMIT,
                Box::new(|k| {
                    let mut s = sensor(0.0);
                    s.p_b = if k > 3 { 25e6 } else { 10e6 };
                    (s, 0.0, false, 0)
                }),
            ),
            (
                fault::VALVE_SATURATED,
                Box::new(|_| (sensor(0.0), -0.05, false, 0)),
            ),
            // Every fourth tick answered.
            (
                fault::DEADLINE_MISS_RATE,
                Box::new(|k| (sensor(0.0), 0.0, k % 4 != 0, 0)),
            ),
        ];
        for (bit, tick) in cases {
            let mut d = Detectors::new(&cfg, TS, 0.05);
            let (at, bits) = first_trip(&mut d, 5_000, tick)
                .unwrap_or_else(|| panic!("{}", fault::describe(bit)));
            assert_eq!(bits, bit, "{} at {at}", fault::describe(bits));
        }
    }

    #[test]
    fn limits_are_where_the_config_puts_them() {
        let cfg = Config::default();
        // 0.1 s at the limit is allowed, one tick more is not.
        let mut d = Detectors::new(&cfg, TS, 0.05);
        let hit = first_trip(&mut d, 1_000, |_| (sensor(0.0), 0.05, false, 0));
        assert_eq!(hit, Some((500, fault::VALVE_SATURATED)));
        // 50 misses in 500 ticks (10 %) are allowed, 51 are not.
        let mut d = Detectors::new(&cfg, TS, 0.05);
        let hit = first_trip(&mut d, 5_000, |k| (sensor(0.0), 0.0, k % 500 < 50, 0));
        assert_eq!(hit, None);
        let mut d = Detectors::new(&cfg, TS, 0.05);
        let hit = first_trip(&mut d, 5_000, |k| (sensor(0.0), 0.0, k % 500 < 51, 0));
        assert_eq!(hit, Some((50, fault::DEADLINE_MISS_RATE)));
        // 0.79 m/s is under the speed limit.
        let mut d = Detectors::new(&cfg, TS, 0.05);
        let hit = first_trip(&mut d, 400, |k| {
            (sensor(-0.04 + 0.79 * k as f64 * TS), 0.0, false, 0)
        });
        assert_eq!(hit, None);
        // An invalid position channel is not held against the limits.
        let mut d = Detectors::new(&cfg, TS, 0.05);
        let hit = first_trip(&mut d, 10, |_| {
            let mut s = sensor(1.0);
            s.flags &= !sensor_flags::X;
            (s, 0.0, false, 0)
        });
        assert_eq!(hit, None);
    }

    #[test]
    fn a_warning_is_named_once_per_episode_and_trips_nothing() {
        let cfg = Config {
            position_action: Action::Warn,
            // The test's position jumps.
            velocity: 1e3,
            ..Default::default()
        };
        let mut d = Detectors::new(&cfg, TS, 0.05);
        // Out for 10 ticks, back, out again.
        let hit = first_trip(&mut d, 100, |k| {
            let out = (10..20).contains(&k) || (50..60).contains(&k);
            (sensor(if out { 0.05 } else { 0.0 }), 0.0, false, 0)
        });
        assert_eq!(hit, None);
        assert_eq!(d.warned, fault::POSITION_LIMIT);
        assert_eq!(d.warnings, 2);
    }

    #[test]
    fn clear_forgets_the_history() {
        let mut d = Detectors::new(&Config::default(), TS, 0.05);
        let hit = first_trip(&mut d, 499, |_| (sensor(0.0), 0.05, true, 0));
        assert_eq!(hit.map(|h| h.1), Some(fault::DEADLINE_MISS_RATE));
        d.clear();
        let hit = first_trip(&mut d, 400, |_| (sensor(0.0), 0.05, false, 0));
        assert_eq!(hit, None);
    }
}
