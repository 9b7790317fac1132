//! Bounded Levenberg–Marquardt fits of the friction models (docs/physics.md §5.5).
//!
//! - `static`: Eq 16 with velocity in the exponent, one fit per direction:
//!   F = F_v v + sgn(v)(F_c + (F_s − F_c) exp(−(|v|/C_s)^δ)).
//! - `memory`: the same with the Stribeck term fed a first-order lag v_L of the velocity
//!   (τ per direction, chosen by the sign of v as in the plant), fitted jointly since v_L runs
//!   through both directions.
//!
//! Bounds (F_v, F_c, C_s, τ > 0 and F_s ≥ F_c) hold by construction: the solver works on
//! θ = ln F_v, ln F_c, ln(F_s − F_c), ln C_s, ln τ.

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::storage::Owned;
use nalgebra::{DMatrix, DVector, Dyn};

/// The data of a fit: per experiment the whole velocity series (for the lag), and the samples
/// that take part with their measured friction force.
#[derive(Debug, Clone, Default)]
pub struct FitData {
    pub series: Vec<Series>,
    pub points: Vec<Point>,
}

#[derive(Debug, Clone, Default)]
pub struct Series {
    /// m/s; NaN where it is not known.
    pub v: Vec<f64>,
    pub dt: f64,
}

#[derive(Debug, Clone, Copy)]
pub struct Point {
    pub series: usize,
    pub index: usize,
    pub v: f64,
    /// Measured friction force, N.
    pub f: f64,
}

impl Point {
    pub fn up(&self) -> bool {
        self.v > 0.0
    }
}

/// One direction's fitted coefficients.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Coeffs {
    pub f_v: f64,
    pub f_c: f64,
    pub f_s: f64,
    pub c_s: f64,
    pub tau_s: Option<f64>,
}

/// Standard errors of the coefficients (same units).
pub type StdErrs = Coeffs;

#[derive(Debug, Clone, Default)]
pub struct Side {
    pub coeffs: Coeffs,
    pub se: StdErrs,
    pub samples: usize,
    pub r2: f64,
    pub rmse_n: f64,
    pub nrmse: f64,
}

impl Side {
    /// The coefficients these data do not identify: a standard error that is not a number
    /// (the covariance of the fit cannot be inverted) or a value at its bound (θ = ln F, so a
    /// level of 0 N is the solver running off to −∞).
    pub fn unidentified(&self) -> Vec<&'static str> {
        let (c, e) = (&self.coeffs, &self.se);
        let scale = c.f_s.abs().max(1.0);
        [
            ("F_v", c.f_v, e.f_v, c.f_v < 1e-6 * scale),
            ("F_c", c.f_c, e.f_c, c.f_c < 1e-3 * scale),
            ("F_s", c.f_s, e.f_s, c.f_s - c.f_c < 1e-3 * scale),
            ("C_s", c.c_s, e.c_s, !(1e-5..=10.0).contains(&c.c_s)),
        ]
        .into_iter()
        .chain(c.tau_s.zip(e.tau_s).map(|(t, se)| ("τ", t, se, false)))
        .filter(|(_, v, se, at_bound)| *at_bound || !se.is_finite() || !v.is_finite())
        .map(|(name, ..)| name)
        .collect()
    }
}

#[derive(Debug, Clone, Default)]
pub struct FitResult {
    pub up: Side,
    pub down: Side,
    pub delta: f64,
    pub iterations: usize,
}

/// One direction's coefficients from θ = (ln F_v, ln F_c, ln(F_s − F_c), ln C_s).
#[derive(Clone, Copy)]
struct Params {
    f_v: f64,
    f_c: f64,
    span: f64,
    inv_c_s: f64,
    delta: f64,
}

impl Params {
    fn new(theta: &[f64], delta: f64) -> Self {
        Self {
            f_v: theta[0].exp(),
            f_c: theta[1].exp(),
            span: theta[2].exp(),
            inv_c_s: (-theta[3]).exp(),
            delta,
        }
    }

    /// F = F_v v + d (F_c + (F_s − F_c) e^{−(u/C_s)^δ}), u the speed the Stribeck term sees.
    fn force(&self, v: f64, u: f64) -> f64 {
        self.force_and_gradient(v, u).0
    }

    /// F and its derivatives in θ.
    fn force_and_gradient(&self, v: f64, u: f64) -> (f64, [f64; 4]) {
        let d = if v >= 0.0 { 1.0 } else { -1.0 };
        let r = u.abs() * self.inv_c_s;
        let rd = if self.delta == 1.0 {
            r
        } else {
            r.powf(self.delta)
        };
        let e = (-rd).exp();
        let se = self.span * e;
        let f = self.f_v * v + d * (self.f_c + se);
        (
            f,
            [self.f_v * v, d * self.f_c, d * se, d * se * self.delta * rd],
        )
    }
}

/// The lagged velocity of a series: v̇_L = (v − v_L)/τ, τ by the sign of v; restarts after a
/// gap in the velocity.
pub fn lagged(v: &[f64], dt: f64, tau_up: f64, tau_down: f64, out: &mut Vec<f64>) {
    out.clear();
    let (a_up, a_down) = (1.0 - (-dt / tau_up).exp(), 1.0 - (-dt / tau_down).exp());
    let mut v_l = f64::NAN;
    for &vk in v {
        if !vk.is_finite() {
            v_l = f64::NAN;
        } else if !v_l.is_finite() {
            v_l = vk;
        } else {
            let a = if vk >= 0.0 { a_up } else { a_down };
            v_l += a * (vk - v_l);
        }
        out.push(v_l);
    }
}

/// Static fit of one direction.
struct StaticProblem<'a> {
    points: Vec<&'a Point>,
    theta: DVector<f64>,
    delta: f64,
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for StaticProblem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.theta.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.theta.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let m = Params::new(self.theta.as_slice(), self.delta);
        Some(DVector::from_iterator(
            self.points.len(),
            self.points.iter().map(|p| m.force(p.v, p.v) - p.f),
        ))
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let m = Params::new(self.theta.as_slice(), self.delta);
        let n = self.points.len();
        let mut j = DMatrix::zeros(n, 4);
        // Column-major storage: fill column by column.
        let grads: Vec<[f64; 4]> = self
            .points
            .iter()
            .map(|p| m.force_and_gradient(p.v, p.v).1)
            .collect();
        for c in 0..4 {
            for (dst, g) in j.column_mut(c).iter_mut().zip(&grads) {
                *dst = g[c];
            }
        }
        Some(j)
    }
}

/// Joint fit of both directions with frictional memory: θ = 4 up, 4 down, ln τ+, ln τ−.
/// The lag runs over the whole series of `data`; `points` are the samples that count.
struct MemoryProblem<'a> {
    data: &'a FitData,
    points: Vec<&'a Point>,
    theta: DVector<f64>,
    delta: f64,
}

impl MemoryProblem<'_> {
    fn lags(&self, tau_up: f64, tau_down: f64) -> Vec<Vec<f64>> {
        self.data
            .series
            .iter()
            .map(|s| {
                let mut out = Vec::with_capacity(s.v.len());
                lagged(&s.v, s.dt, tau_up, tau_down, &mut out);
                out
            })
            .collect()
    }

    fn residuals_with(&self, theta: &[f64]) -> DVector<f64> {
        let lags = self.lags(theta[8].exp(), theta[9].exp());
        let (up, down) = (
            Params::new(&theta[0..4], self.delta),
            Params::new(&theta[4..8], self.delta),
        );
        DVector::from_iterator(
            self.points.len(),
            self.points.iter().map(|p| {
                let m = if p.up() { &up } else { &down };
                m.force(p.v, lags[p.series][p.index]) - p.f
            }),
        )
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for MemoryProblem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.theta.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.theta.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        Some(self.residuals_with(self.theta.as_slice()))
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let th: Vec<f64> = self.theta.iter().copied().collect();
        let lags = self.lags(th[8].exp(), th[9].exp());
        let (up, down) = (
            Params::new(&th[0..4], self.delta),
            Params::new(&th[4..8], self.delta),
        );
        let n = self.points.len();
        let mut j = DMatrix::zeros(n, 10);
        for (i, p) in self.points.iter().enumerate() {
            let (off, m) = if p.up() { (0, &up) } else { (4, &down) };
            let (_, g) = m.force_and_gradient(p.v, lags[p.series][p.index]);
            for c in 0..4 {
                j[(i, off + c)] = g[c];
            }
        }
        // The lag constants enter through the filter: central differences.
        for c in 8..10 {
            let h = 1e-4;
            let mut plus = th.clone();
            plus[c] += h;
            let mut minus = th.clone();
            minus[c] -= h;
            let (rp, rm) = (self.residuals_with(&plus), self.residuals_with(&minus));
            for i in 0..n {
                j[(i, c)] = (rp[i] - rm[i]) / (2.0 * h);
            }
        }
        Some(j)
    }
}

/// A first guess for one direction (docs/physics.md §5.5): F_v and F_c from a straight line through
/// the faster half of the speeds, F_s from the slowest samples. C_s is not guessed: the fit
/// starts from several values of it (see [`fit_static`]).
fn initial(points: &[&Point], c_s: f64) -> [f64; 4] {
    let mut speeds: Vec<f64> = points.iter().map(|p| p.v.abs()).collect();
    speeds.sort_by(f64::total_cmp);
    let median = speeds[speeds.len() / 2];
    let fast: Vec<&&Point> = points.iter().filter(|p| p.v.abs() >= median).collect();
    let n = fast.len() as f64;
    let (sx, sy) = fast
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p.v.abs(), b + p.f.abs()));
    let (mx, my) = (sx / n, sy / n);
    let (sxx, sxy) = fast.iter().fold((0.0, 0.0), |(a, b), p| {
        (
            a + (p.v.abs() - mx).powi(2),
            b + (p.v.abs() - mx) * (p.f.abs() - my),
        )
    });
    let f_v = if sxx > 0.0 {
        (sxy / sxx).max(1.0)
    } else {
        1000.0
    };
    let f_c = (my - f_v * mx).max(1.0);
    let slow_cut = speeds[(speeds.len() / 10).min(speeds.len() - 1)];
    let slow: Vec<f64> = points
        .iter()
        .filter(|p| p.v.abs() <= slow_cut)
        .map(|p| p.f.abs() - f_v * p.v.abs())
        .collect();
    let excess = (slow.iter().sum::<f64>() / slow.len().max(1) as f64 - f_c).max(0.05 * f_c);
    [f_v.ln(), f_c.ln(), excess.ln(), c_s.ln()]
}

/// Starting values of C_s, m/s: the Stribeck velocity of hydraulic seals is a few cm/s, and
/// starting far below the truth can leave the solver in the flat valley C_s → 0.
const C_S_STARTS: [f64; 3] = [0.01, 0.03, 0.1];

/// Coefficients and their standard errors from θ and cov(θ) (delta method).
fn coeffs(theta: &[f64], cov: &DMatrix<f64>, off: usize, tau: Option<usize>) -> (Coeffs, StdErrs) {
    let e = |k: usize| theta[k].exp();
    let var = |a: usize, b: usize| cov[(a, b)];
    let (f_v, f_c, span, c_s) = (e(off), e(off + 1), e(off + 2), e(off + 3));
    let c = Coeffs {
        f_v,
        f_c,
        f_s: f_c + span,
        c_s,
        tau_s: tau.map(e),
    };
    // F_s = e^{θ1} + e^{θ2}: var = f_c² σ11 + span² σ22 + 2 f_c span σ12.
    let var_fs = f_c * f_c * var(off + 1, off + 1)
        + span * span * var(off + 2, off + 2)
        + 2.0 * f_c * span * var(off + 1, off + 2);
    // An unknown variance stays unknown (f64::max would turn NaN into 0: "± 0").
    let sd = |v: f64| {
        if v.is_nan() {
            f64::NAN
        } else {
            v.max(0.0).sqrt()
        }
    };
    let se = Coeffs {
        f_v: f_v * sd(var(off, off)),
        f_c: f_c * sd(var(off + 1, off + 1)),
        f_s: sd(var_fs),
        c_s: c_s * sd(var(off + 3, off + 3)),
        tau_s: tau.map(|k| e(k) * sd(var(k, k))),
    };
    (c, se)
}

/// The `p`×`p` matrix with `m`'s rows and columns at `at` and NaN elsewhere.
fn embed(m: &DMatrix<f64>, at: &[usize], p: usize) -> DMatrix<f64> {
    let mut out = DMatrix::from_element(p, p, f64::NAN);
    for (a, &i) in at.iter().enumerate() {
        for (b, &k) in at.iter().enumerate() {
            out[(i, k)] = m[(a, b)];
        }
    }
    out
}

/// cov(θ) = σ² (JᵀJ)⁻¹ with σ² = RSS/(n − p).
fn covariance(j: &DMatrix<f64>, rss: f64) -> DMatrix<f64> {
    let (n, p) = j.shape();
    let sigma2 = rss / (n.saturating_sub(p)).max(1) as f64;
    let jtj = j.transpose() * j;
    jtj.try_inverse()
        .map(|inv| inv * sigma2)
        .unwrap_or_else(|| DMatrix::from_element(p, p, f64::NAN))
}

/// R², RMSE and NRMSE (RMSE over the range of the measured force) of one direction.
fn quality(points: &[&Point], residuals: &[f64]) -> (f64, f64, f64) {
    let n = points.len().max(1) as f64;
    let mean = points.iter().map(|p| p.f).sum::<f64>() / n;
    let ss_tot: f64 = points.iter().map(|p| (p.f - mean).powi(2)).sum();
    let ss_res: f64 = residuals.iter().map(|r| r * r).sum();
    let (lo, hi) = points
        .iter()
        .fold((f64::MAX, f64::MIN), |(l, h), p| (l.min(p.f), h.max(p.f)));
    let rmse = (ss_res / n).sqrt();
    (
        1.0 - ss_res / ss_tot.max(f64::MIN_POSITIVE),
        rmse,
        rmse / (hi - lo).max(f64::MIN_POSITIVE),
    )
}

fn side(points: &[&Point], residuals: &[f64], c: Coeffs, se: StdErrs) -> Side {
    let (r2, rmse_n, nrmse) = quality(points, residuals);
    Side {
        coeffs: c,
        se,
        samples: points.len(),
        r2,
        rmse_n,
        nrmse,
    }
}

/// Searches from every start on at most this many samples, then refines on all of them.
const SEARCH_SAMPLES: usize = 20_000;

fn subsample<'a>(points: &[&'a Point]) -> Vec<&'a Point> {
    let step = points.len().div_ceil(SEARCH_SAMPLES).max(1);
    points.iter().step_by(step).copied().collect()
}

/// Levenberg-Marquardt from `theta`; returns the problem at its minimum, its RSS and the
/// number of evaluations.
fn minimize<P: Problem>(problem: P, rss: impl Fn(&P) -> f64) -> (P, f64, usize) {
    let (problem, report) = LevenbergMarquardt::new().minimize(Gram::new(problem));
    let problem = problem.inner;
    let r = rss(&problem);
    (problem, r, report.number_of_evaluations)
}

/// A least-squares problem of ours: dynamic sizes, owned storage, and its normal equations.
trait Problem:
    LeastSquaresProblem<
        f64,
        Dyn,
        Dyn,
        ResidualStorage = Owned<f64, Dyn>,
        JacobianStorage = Owned<f64, Dyn, Dyn>,
        ParameterStorage = Owned<f64, Dyn>,
    >
{
    /// JᵀJ, Jᵀr and |r|² at the current parameters.
    fn normal(&self) -> Option<(DMatrix<f64>, DVector<f64>, f64)> {
        let (r, j) = (self.residuals()?, self.jacobian()?);
        Some((j.tr_mul(&j), j.tr_mul(&r), r.norm_squared()))
    }
}

impl Problem for MemoryProblem<'_> {
    /// In one pass over the samples, without the m × 10 Jacobian; the lags' derivatives in
    /// ln τ± come from the filter's own sensitivity recursion ([`lag_sensitivities`]) where
    /// the Jacobian takes central differences.
    fn normal(&self) -> Option<(DMatrix<f64>, DVector<f64>, f64)> {
        let th = self.theta.as_slice();
        let (tau_up, tau_down) = (th[8].exp(), th[9].exp());
        let lags: Vec<[Vec<f64>; 3]> = self
            .data
            .series
            .iter()
            .map(|s| lag_sensitivities(&s.v, s.dt, tau_up, tau_down))
            .collect();
        let (up, down) = (
            Params::new(&th[0..4], self.delta),
            Params::new(&th[4..8], self.delta),
        );
        Some(normal_sums(&self.points, |p| {
            let [v_l, s_up, s_down] = &lags[p.series];
            let u = v_l[p.index];
            let (off, m) = if p.up() { (0, &up) } else { (4, &down) };
            let (f, g4) = m.force_and_gradient(p.v, u);
            // ∂F/∂u of the Stribeck term: −(its derivative in ln C_s)/u.
            let df_du = if u != 0.0 { -g4[3] / u } else { 0.0 };
            let mut g = [0.0; 10];
            g[off..off + 4].copy_from_slice(&g4);
            g[8] = df_du * s_up[p.index];
            g[9] = df_du * s_down[p.index];
            (f - p.f, g)
        }))
    }
}

/// JᵀJ, Jᵀr and |r|² of the residuals and gradients `each` gives for `points`, summed on
/// every core (the samples split into one contiguous part a core).
fn normal_sums<const N: usize>(
    points: &[&Point],
    each: impl Fn(&Point) -> (f64, [f64; N]) + Sync,
) -> (DMatrix<f64>, DVector<f64>, f64) {
    let part = |chunk: &[&Point]| {
        let (mut jtj, mut jtr, mut rr) = ([[0.0; N]; N], [0.0; N], 0.0);
        for p in chunk {
            let (r, g) = each(p);
            rr += r * r;
            for a in 0..N {
                if g[a] == 0.0 {
                    continue;
                }
                jtr[a] += g[a] * r;
                for b in a..N {
                    jtj[a][b] += g[a] * g[b];
                }
            }
        }
        (jtj, jtr, rr)
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let size = points.len().div_ceil(cores).max(1);
    let parts: Vec<_> = std::thread::scope(|scope| {
        let handles: Vec<_> = points
            .chunks(size)
            .map(|chunk| scope.spawn(|| part(chunk)))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a sum's thread"))
            .collect()
    });
    let (mut jtj, mut jtr, mut rr) = ([[0.0; N]; N], [0.0; N], 0.0);
    for (m, v, r) in parts {
        rr += r;
        for a in 0..N {
            jtr[a] += v[a];
            for b in a..N {
                jtj[a][b] += m[a][b];
            }
        }
    }
    let jtj = DMatrix::from_fn(N, N, |a, b| jtj[a.min(b)][a.max(b)]);
    (jtj, DVector::from_row_slice(&jtr), rr)
}

/// [`lagged`] of `v`, and its derivatives in ln τ+ and ln τ−: with a = 1 − e^{−dt/τ} by the
/// sign of v, v_L,k = v_L,k−1 + a (v_k − v_L,k−1), so s_k = (1 − a) s_k−1 + ∂a/∂ln τ ·
/// (v_k − v_L,k−1) for the τ in use, ∂a/∂ln τ = −(dt/τ) e^{−dt/τ}.
fn lag_sensitivities(v: &[f64], dt: f64, tau_up: f64, tau_down: f64) -> [Vec<f64>; 3] {
    let (e_up, e_down) = ((-dt / tau_up).exp(), (-dt / tau_down).exp());
    let (da_up, da_down) = (-(dt / tau_up) * e_up, -(dt / tau_down) * e_down);
    let mut out = [
        Vec::with_capacity(v.len()),
        Vec::with_capacity(v.len()),
        Vec::with_capacity(v.len()),
    ];
    let (mut v_l, mut s_up, mut s_down) = (f64::NAN, 0.0, 0.0);
    for &vk in v {
        if !vk.is_finite() {
            (v_l, s_up, s_down) = (f64::NAN, 0.0, 0.0);
        } else if !v_l.is_finite() {
            (v_l, s_up, s_down) = (vk, 0.0, 0.0);
        } else {
            let gap = vk - v_l;
            if vk >= 0.0 {
                s_up = e_up * s_up + da_up * gap;
                s_down *= e_up;
                v_l += (1.0 - e_up) * gap;
            } else {
                s_up *= e_down;
                s_down = e_down * s_down + da_down * gap;
                v_l += (1.0 - e_down) * gap;
            }
        }
        out[0].push(v_l);
        out[1].push(s_up);
        out[2].push(s_down);
    }
    out
}

impl Problem for StaticProblem<'_> {
    /// In one pass over the samples, without the m × 4 Jacobian.
    fn normal(&self) -> Option<(DMatrix<f64>, DVector<f64>, f64)> {
        let m = Params::new(self.theta.as_slice(), self.delta);
        Some(normal_sums(&self.points, |p| {
            let (f, g) = m.force_and_gradient(p.v, p.v);
            (f - p.f, g)
        }))
    }
}

/// A problem of m residuals in p parameters as Levenberg-Marquardt sees it through p + 1:
/// a square root J_c of JᵀJ (from its eigen decomposition, J_c = Λ^½ Vᵀ) and r_c = (y, s)
/// with J_cᵀ y = Jᵀ r and |r_c| = |r|. Every quantity the method uses (JᵀJ, Jᵀr, |r|, the
/// column norms of J) is the same, so it takes the same steps; but its QR factorisation is
/// of a (p + 1) × p matrix instead of m × p, which for 500 000 samples was half of a fit's
/// time. A singular JᵀJ (a coefficient the data do not identify) has zero eigenvalues, whose
/// directions J_c and y leave out, as the pseudo-inverse does.
struct Gram<P> {
    inner: P,
    /// J_c and r_c at the inner problem's parameters; computed once per parameter set.
    at: std::cell::RefCell<Option<(DMatrix<f64>, DVector<f64>)>>,
}

impl<P: Problem> Gram<P> {
    fn new(inner: P) -> Self {
        Self {
            inner,
            at: std::cell::RefCell::new(None),
        }
    }

    fn compressed(&self) -> Option<(DMatrix<f64>, DVector<f64>)> {
        if let Some(c) = self.at.borrow().as_ref() {
            return Some(c.clone());
        }
        let (jtj, jtr, rr) = self.inner.normal()?;
        let p = jtj.ncols();
        let eigen = nalgebra::SymmetricEigen::new(jtj);
        let largest = eigen.eigenvalues.iter().fold(0.0f64, |a, &l| a.max(l));
        let mut jc = DMatrix::zeros(p + 1, p);
        let mut rc = DVector::zeros(p + 1);
        for k in 0..p {
            let lambda = eigen.eigenvalues[k];
            if lambda.partial_cmp(&(largest * 1e-14)) != Some(std::cmp::Ordering::Greater) {
                continue;
            }
            let v = eigen.eigenvectors.column(k);
            let root = lambda.sqrt();
            for c in 0..p {
                jc[(k, c)] = root * v[c];
            }
            rc[k] = v.dot(&jtr) / root;
        }
        let explained: f64 = rc.rows(0, p).norm_squared();
        rc[p] = (rr - explained).max(0.0).sqrt();
        *self.at.borrow_mut() = Some((jc.clone(), rc.clone()));
        Some((jc, rc))
    }
}

impl<P: Problem> LeastSquaresProblem<f64, Dyn, Dyn> for Gram<P> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.inner.set_params(x);
        *self.at.borrow_mut() = None;
    }

    fn params(&self) -> DVector<f64> {
        self.inner.params()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        self.compressed().map(|(_, r)| r)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        self.compressed().map(|(j, _)| j)
    }
}

pub fn fit_static(data: &FitData, delta: f64) -> FitResult {
    let mut out = FitResult {
        delta,
        ..Default::default()
    };
    for up in [true, false] {
        let points: Vec<&Point> = data.points.iter().filter(|p| p.up() == up).collect();
        let search = subsample(&points);
        let rss = |p: &StaticProblem| p.residuals().map_or(f64::INFINITY, |r| r.norm_squared());
        let mut best: Option<(f64, DVector<f64>)> = None;
        for c_s in C_S_STARTS {
            let problem = StaticProblem {
                theta: DVector::from_row_slice(&initial(&search, c_s)),
                points: search.clone(),
                delta,
            };
            let (problem, r, n) = minimize(problem, rss);
            out.iterations += n;
            if r.is_finite() && best.as_ref().is_none_or(|(b, _)| r < *b) {
                best = Some((r, problem.theta));
            }
        }
        let Some((_, theta)) = best else { continue };
        let (problem, _, n) = minimize(
            StaticProblem {
                theta,
                points,
                delta,
            },
            rss,
        );
        out.iterations += n;
        let residuals = problem.residuals().unwrap_or_else(|| DVector::zeros(0));
        let j = problem.jacobian().unwrap_or_else(|| DMatrix::zeros(0, 4));
        let rss = residuals.norm_squared();
        let cov = covariance(&j, rss);
        let (c, se) = coeffs(problem.theta.as_slice(), &cov, 0, None);
        let s = side(&problem.points, residuals.as_slice(), c, se);
        if up {
            out.up = s;
        } else {
            out.down = s;
        }
    }
    out
}

pub fn fit_memory(data: &FitData, delta: f64) -> FitResult {
    // Start from the same first guesses as the static fit (a static fit of hysteretic data is
    // biased, sometimes degenerate) with a few C_s and lags of 10 ms; search on a subsample,
    // refine on every sample.
    let all: Vec<&Point> = data.points.iter().collect();
    let search = subsample(&all);
    let up: Vec<&Point> = search.iter().copied().filter(|p| p.up()).collect();
    let down: Vec<&Point> = search.iter().copied().filter(|p| !p.up()).collect();
    let rss = |p: &MemoryProblem| p.residuals_with(p.theta.as_slice()).norm_squared();
    let mut best: Option<(f64, DVector<f64>)> = None;
    let mut evaluations = 0;
    for c_s in C_S_STARTS {
        let mut theta = Vec::with_capacity(10);
        theta.extend(initial(&up, c_s));
        theta.extend(initial(&down, c_s));
        theta.extend([0.01f64.ln(), 0.01f64.ln()]);
        let problem = MemoryProblem {
            data,
            points: search.clone(),
            theta: DVector::from_vec(theta),
            delta,
        };
        let (problem, r, n) = minimize(problem, rss);
        evaluations += n;
        if r.is_finite() && best.as_ref().is_none_or(|(b, _)| r < *b) {
            best = Some((r, problem.theta));
        }
    }
    let Some((_, theta)) = best else {
        return fit_static(data, delta);
    };
    let (problem, _, n) = minimize(
        MemoryProblem {
            data,
            points: all,
            theta,
            delta,
        },
        rss,
    );
    evaluations += n;
    let th: Vec<f64> = problem.theta.iter().copied().collect();
    let residuals = problem.residuals_with(&th);
    let j = problem.jacobian().unwrap_or_else(|| DMatrix::zeros(0, 10));
    // A lag shorter than the sample time leaves no trace in the data (v_L = v at every
    // sample): its column of J is zero, JᵀJ singular, and every standard error would be
    // unknown. Such a τ is not resolved (its error is NaN); the others' come without it.
    let dt = data
        .series
        .iter()
        .map(|s| s.dt)
        .fold(f64::INFINITY, f64::min);
    let resolved: Vec<usize> = (0..10).filter(|&k| k < 8 || th[k].exp() >= dt).collect();
    let cov = embed(
        &covariance(&j.select_columns(&resolved), residuals.norm_squared()),
        &resolved,
        10,
    );
    let mut out = FitResult {
        delta,
        iterations: evaluations,
        ..Default::default()
    };
    for up in [true, false] {
        let idx: Vec<usize> = (0..data.points.len())
            .filter(|&i| data.points[i].up() == up)
            .collect();
        let points: Vec<&Point> = idx.iter().map(|&i| &data.points[i]).collect();
        let res: Vec<f64> = idx.iter().map(|&i| residuals[i]).collect();
        let (off, tau) = if up { (0, 8) } else { (4, 9) };
        let (c, se) = coeffs(&th, &cov, off, Some(tau));
        let s = side(&points, &res, c, se);
        if up {
            out.up = s;
        } else {
            out.down = s;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A coefficient with no standard error, or at its bound, is one the data do not
    /// identify; a fit with finite errors away from the bounds has none.
    #[test]
    fn unidentified_coefficients_are_named() {
        let good = Side {
            coeffs: Coeffs {
                f_v: 1500.0,
                f_c: 250.0,
                f_s: 400.0,
                c_s: 0.025,
                tau_s: None,
            },
            se: Coeffs {
                f_v: 1.0,
                f_c: 1.0,
                f_s: 1.0,
                c_s: 1e-4,
                tau_s: None,
            },
            ..Default::default()
        };
        assert!(good.unidentified().is_empty());
        let mut singular = good.clone();
        singular.se.c_s = f64::NAN;
        assert_eq!(singular.unidentified(), vec!["C_s"]);
        let mut at_bound = good.clone();
        at_bound.coeffs.f_c = 0.0;
        at_bound.coeffs.f_s = 294.0;
        assert_eq!(at_bound.unidentified(), vec!["F_c"]);
    }

    /// The lag's sensitivities in ln τ± are its central differences, and its value is
    /// `lagged`'s to the bit.
    #[test]
    fn lag_sensitivities_are_the_lags_derivatives() {
        let dt = 2e-4;
        let v: Vec<f64> = (0..4000)
            .map(|k| 0.1 * (k as f64 * dt * 2.0 * std::f64::consts::TAU).sin())
            .collect();
        let (up, down) = (0.02, 0.005);
        let [v_l, s_up, s_down] = lag_sensitivities(&v, dt, up, down);
        let mut plain = Vec::new();
        lagged(&v, dt, up, down, &mut plain);
        assert_eq!(v_l, plain);
        let h: f64 = 1e-5;
        let at = |tu: f64, td: f64| {
            let mut out = Vec::new();
            lagged(&v, dt, tu, td, &mut out);
            out
        };
        let (pu, mu) = (at(up * h.exp(), down), at(up * (-h).exp(), down));
        let (pd, md) = (at(up, down * h.exp()), at(up, down * (-h).exp()));
        for k in (0..v.len()).step_by(97) {
            let du = (pu[k] - mu[k]) / (2.0 * h);
            let dd = (pd[k] - md[k]) / (2.0 * h);
            assert!(
                (s_up[k] - du).abs() <= 1e-6 * (1.0 + du.abs()),
                "{k}: {} {du}",
                s_up[k]
            );
            assert!(
                (s_down[k] - dd).abs() <= 1e-6 * (1.0 + dd.abs()),
                "{k}: {} {dd}",
                s_down[k]
            );
        }
    }
    use eha_model::FrictionSets;

    /// Four cycles of the paper's 2 Hz sine at 5 kHz through the memory model (lags τ+, τ−;
    /// none: the Stribeck term sees v itself), with a deterministic 5 N ripple as noise.
    fn sine(lags: Option<(f64, f64)>) -> (FitData, FrictionSets) {
        let truth = FrictionSets::default();
        let dt = 2e-4;
        let w = 4.0 * std::f64::consts::PI;
        let v: Vec<f64> = (0..10_000)
            .map(|k| 0.44 * (w * k as f64 * dt).sin())
            .collect();
        let mut v_l = v.clone();
        if let Some((up, down)) = lags {
            lagged(&v, dt, up, down, &mut v_l);
        }
        let mut data = FitData::default();
        for k in (0..v.len()).filter(|&k| v[k].abs() >= 0.005) {
            let set = truth.for_velocity(v[k]);
            let level = set.f_c + (set.f_s - set.f_c) * (-v_l[k].abs() / set.c_s).exp();
            let ripple = 5.0 * (1.7 * k as f64).sin();
            data.points.push(Point {
                series: 0,
                index: k,
                v: v[k],
                f: set.f_v * v[k] + v[k].signum() * level + ripple,
            });
        }
        data.series.push(Series { v, dt });
        (data, truth)
    }

    #[test]
    fn a_lag_below_the_sample_time_is_not_resolved_and_the_rest_keep_their_errors() {
        let (data, truth) = sine(None);
        let r = fit_memory(&data, 1.0);
        for (side, set) in [(&r.up, &truth.up), (&r.down, &truth.down)] {
            let tau = side.coeffs.tau_s.unwrap();
            assert!(tau < 2e-4, "τ = {tau}");
            assert!(side.se.tau_s.unwrap().is_nan());
            for (got, se, want) in [
                (side.coeffs.f_v, side.se.f_v, set.f_v),
                (side.coeffs.f_c, side.se.f_c, set.f_c),
                (side.coeffs.f_s, side.se.f_s, set.f_s),
            ] {
                assert!(se.is_finite() && se > 0.0, "se {se}");
                assert!((got - want).abs() < 0.02 * want, "{got} vs {want}");
            }
        }
    }

    #[test]
    fn a_resolved_lag_has_a_standard_error() {
        let (data, _) = sine(Some((0.020, 0.005)));
        let r = fit_memory(&data, 1.0);
        for (side, want) in [(&r.up, 0.020), (&r.down, 0.005)] {
            let (tau, se) = (side.coeffs.tau_s.unwrap(), side.se.tau_s.unwrap());
            assert!((tau - want).abs() < 0.1 * want, "τ = {tau}, want {want}");
            assert!(se.is_finite() && se > 0.0, "se {se}");
        }
    }
}
