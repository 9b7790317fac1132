//! Round-trip statistics: a histogram over the whole run and a short window for `status`.
//! Both are allocated once; recording never allocates.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// p50/p99/p99.9/max of a set of durations, ns.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Quantiles {
    pub p50: u64,
    pub p99: u64,
    pub p999: u64,
    pub max: u64,
    pub count: u64,
}

impl Quantiles {
    /// `round trip: p50 … µs, p99 …, p99.9 …, max …`, as the summary and the benches print it.
    pub fn round_trip_line(&self) -> String {
        format!(
            "round trip: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs",
            self.p50 as f64 / 1e3,
            self.p99 as f64 / 1e3,
            self.p999 as f64 / 1e3,
            self.max as f64 / 1e3
        )
    }
}

/// Whole-run latency histogram, 1 ns to 10 s at 3 significant digits.
pub struct RunHistogram(Histogram<u64>);

impl Default for RunHistogram {
    fn default() -> Self {
        Self(Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid histogram bounds"))
    }
}

impl RunHistogram {
    pub fn record(&mut self, ns: u64) {
        self.0.saturating_record(ns.max(1));
    }

    /// Counts per power-of-two bucket from 1 µs: (upper bound ns, count), empty buckets
    /// after the last one left out.
    pub fn buckets(&self) -> Vec<(u64, u64)> {
        if self.0.is_empty() {
            return Vec::new();
        }
        self.0
            .iter_log(1_000, 2.0)
            .map(|v| (v.value_iterated_to(), v.count_since_last_iteration()))
            .collect()
    }

    pub fn quantiles(&self) -> Quantiles {
        let h = &self.0;
        if h.is_empty() {
            return Quantiles::default();
        }
        Quantiles {
            p50: h.value_at_quantile(0.50),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            max: h.max(),
            count: h.len(),
        }
    }
}

/// The last `capacity` durations, for the quantiles of a short window.
pub struct Window {
    values: Vec<u64>,
    scratch: Vec<u64>,
    next: usize,
    filled: bool,
}

impl Window {
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            values: vec![0; capacity],
            scratch: Vec::with_capacity(capacity),
            next: 0,
            filled: false,
        }
    }

    pub fn record(&mut self, ns: u64) {
        self.values[self.next] = ns;
        self.next += 1;
        if self.next == self.values.len() {
            self.next = 0;
            self.filled = true;
        }
    }

    /// (p50, p99, max) of the window, ns; zeros when empty.
    pub fn quantiles(&mut self) -> (u64, u64, u64) {
        let n = if self.filled {
            self.values.len()
        } else {
            self.next
        };
        if n == 0 {
            return (0, 0, 0);
        }
        self.scratch.clear();
        self.scratch.extend_from_slice(&self.values[..n]);
        self.scratch.sort_unstable();
        let at = |q: f64| self.scratch[((q * n as f64).ceil() as usize).clamp(1, n) - 1];
        (at(0.50), at(0.99), self.scratch[n - 1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_quantiles() {
        let mut w = Window::new(100);
        assert_eq!(w.quantiles(), (0, 0, 0));
        for v in 1..=100 {
            w.record(v);
        }
        assert_eq!(w.quantiles(), (50, 99, 100));
        for _ in 0..100 {
            w.record(7);
        }
        assert_eq!(w.quantiles(), (7, 7, 7));
    }

    #[test]
    fn histogram_quantiles() {
        let mut h = RunHistogram::default();
        for v in 1..=1000u64 {
            h.record(v * 1000);
        }
        let q = h.quantiles();
        assert_eq!(q.count, 1000);
        assert!((q.p50 as f64 - 500_000.0).abs() < 1000.0, "{q:?}");
        assert!(q.max >= 1_000_000 && q.max < 1_002_000);
    }
}
