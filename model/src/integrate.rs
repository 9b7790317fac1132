//! Fixed-step classical Runge-Kutta (RK4) on a fixed-size state: no allocation, deterministic.

/// Advances `y` by `dt` with the right-hand side `f`.
pub fn rk4_step<const N: usize>(
    y: &mut [f64; N],
    dt: f64,
    mut f: impl FnMut(&[f64; N]) -> [f64; N],
) {
    let k1 = f(y);
    let k2 = f(&axpy(y, 0.5 * dt, &k1));
    let k3 = f(&axpy(y, 0.5 * dt, &k2));
    let k4 = f(&axpy(y, dt, &k3));
    for i in 0..N {
        y[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
}

fn axpy<const N: usize>(y: &[f64; N], h: f64, k: &[f64; N]) -> [f64; N] {
    let mut out = *y;
    for i in 0..N {
        out[i] += h * k[i];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fourth order: halving the step divides the error of y' = -y by about 16.
    #[test]
    fn fourth_order_convergence() {
        let err = |n: usize| {
            let mut y = [1.0];
            let dt = 1.0 / n as f64;
            for _ in 0..n {
                rk4_step(&mut y, dt, |y| [-y[0]]);
            }
            (y[0] - (-1.0f64).exp()).abs()
        };
        let ratio = err(10) / err(20);
        assert!((ratio - 16.0).abs() < 1.0, "{ratio}");
    }

    #[test]
    fn harmonic_oscillator_keeps_energy() {
        let mut y = [1.0, 0.0];
        let dt = 1e-3;
        for _ in 0..(2.0 * std::f64::consts::PI / dt) as usize {
            rk4_step(&mut y, dt, |y| [y[1], -y[0]]);
        }
        assert!((y[0] * y[0] + y[1] * y[1] - 1.0).abs() < 1e-9);
    }
}
