//! Pole placement for the error dynamics e⃛ + k₃ë + k₂ė + k₁e = 0 (Eq 14 corrected,
//! docs/physics.md §3.5).

use eha_config::Poles;

/// Outer-loop gains: k₃ in 1/s, k₂ in 1/s², k₁ in 1/s³.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    pub k1: f64,
    pub k2: f64,
    pub k3: f64,
}

impl Gains {
    /// (s − p₁)(s − p₂)(s − p₃) = s³ + k₃s² + k₂s + k₁.
    pub fn from_poles(poles: &Poles) -> Self {
        match *poles {
            Poles::Real([p1, p2, p3]) => Self {
                k3: -(p1 + p2 + p3),
                k2: p1 * p2 + p1 * p3 + p2 * p3,
                k1: -p1 * p2 * p3,
            },
            Poles::RealAndPair {
                real,
                pair_re,
                pair_im,
            } => {
                // (s − r)(s² − 2a s + a² + b²)
                let m2 = pair_re * pair_re + pair_im * pair_im;
                Self {
                    k3: -real - 2.0 * pair_re,
                    k2: m2 + 2.0 * pair_re * real,
                    k1: -real * m2,
                }
            }
        }
    }

    /// Roots of s³ + k₃s² + k₂s + k₁ (for checks), as (re, im) pairs.
    pub fn roots(&self) -> [(f64, f64); 3] {
        // Newton on the real root from a point left of all roots, then deflate to a quadratic.
        let p = |s: f64| ((s + self.k3) * s + self.k2) * s + self.k1;
        let dp = |s: f64| (3.0 * s + 2.0 * self.k3) * s + self.k2;
        let mut s = -(1.0 + self.k3.abs() + self.k2.abs().sqrt() + self.k1.abs().cbrt());
        for _ in 0..200 {
            let d = dp(s);
            if d == 0.0 {
                break;
            }
            let step = p(s) / d;
            s -= step;
            if step.abs() <= 1e-15 * s.abs() {
                break;
            }
        }
        let r = s;
        // s² + b s + c with b = k₃ + r, c = k₂ + r b.
        let b = self.k3 + r;
        let c = self.k2 + r * b;
        let disc = b * b - 4.0 * c;
        if disc >= 0.0 {
            let q = disc.sqrt();
            [(r, 0.0), ((-b + q) / 2.0, 0.0), ((-b - q) / 2.0, 0.0)]
        } else {
            let q = (-disc).sqrt();
            [(r, 0.0), (-b / 2.0, q / 2.0), (-b / 2.0, -q / 2.0)]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// docs/physics.md §7.7.
    #[test]
    fn triple_pole_at_minus_300() {
        let g = Gains::from_poles(&Poles::Real([-300.0; 3]));
        assert_eq!((g.k3, g.k2, g.k1), (900.0, 2.7e5, 2.7e7));
        // A triple root is found only to about the cube root of machine precision.
        for (re, im) in g.roots() {
            assert!(
                (re + 300.0).abs() / 300.0 < 1e-4 && im.abs() < 1.0,
                "{re} {im}"
            );
        }
    }

    #[test]
    fn distinct_real_poles_are_recovered() {
        let g = Gains::from_poles(&Poles::Real([-100.0, -300.0, -700.0]));
        assert_eq!(g.k3, 1100.0);
        assert_eq!(g.k2, 100.0 * 300.0 + 100.0 * 700.0 + 300.0 * 700.0);
        assert_eq!(g.k1, 100.0 * 300.0 * 700.0);
        let mut re: Vec<f64> = g.roots().iter().map(|r| r.0).collect();
        re.sort_by(f64::total_cmp);
        for (got, want) in re.iter().zip([-700.0, -300.0, -100.0]) {
            assert!((got - want).abs() / want.abs() < 1e-6, "{got} {want}");
        }
    }

    #[test]
    fn complex_pair_is_recovered() {
        let g = Gains::from_poles(&Poles::RealAndPair {
            real: -300.0,
            pair_re: -200.0,
            pair_im: 150.0,
        });
        let roots = g.roots();
        assert!((roots[0].0 + 300.0).abs() < 1e-6);
        assert!((roots[1].0 + 200.0).abs() < 1e-6 && (roots[1].1.abs() - 150.0).abs() < 1e-6);
    }
}
