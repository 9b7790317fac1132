//! Savitzky–Golay derivative: the slope at the centre of a least-squares polynomial fit over a
//! sliding window (scipy's `savgol_filter(x, window, order, deriv=1, delta=dt)`).

use nalgebra::{DMatrix, DVector};

/// Default window (samples) and polynomial order: 31 samples = 6 ms at 5 kHz, order 3
/// (docs/physics.md §5.2 recommends order 3 over 21-51 samples at 1 kHz).
pub const WINDOW: usize = 31;
pub const ORDER: usize = 3;

/// Convolution weights of the first derivative at the window's centre, per unit time step.
pub fn derivative_weights(window: usize, order: usize) -> Result<Vec<f64>, String> {
    if window.is_multiple_of(2) || window < 3 {
        return Err(format!(
            "Savitzky-Golay window {window}: must be odd and >= 3"
        ));
    }
    if order < 1 || order >= window {
        return Err(format!(
            "Savitzky-Golay order {order}: must be >= 1 and below the window {window}"
        ));
    }
    let m = (window / 2) as i64;
    let a = DMatrix::from_fn(window, order + 1, |i, j| {
        ((i as i64 - m) as f64).powi(j as i32)
    });
    let ata = a.transpose() * &a;
    let inv = ata
        .try_inverse()
        .ok_or_else(|| "Savitzky-Golay system is singular".to_string())?;
    // Row 1 of (AᵀA)⁻¹Aᵀ gives the coefficient of the linear term, i.e. the slope.
    let e1 = DVector::from_fn(order + 1, |j, _| if j == 1 { 1.0 } else { 0.0 });
    let w = a * (inv * e1);
    Ok(w.iter().copied().collect())
}

/// dx/dt at every sample whose whole window is valid (NaN elsewhere).
pub fn derivative(x: &[f64], valid: &[bool], dt: f64, weights: &[f64]) -> Vec<f64> {
    let n = x.len();
    let w = weights.len();
    let m = w / 2;
    let mut out = vec![f64::NAN; n];
    // Invalid samples in the current window, kept up to date as it slides.
    let mut bad = valid[..w.min(n)].iter().filter(|v| !**v).count();
    for c in m..n.saturating_sub(m) {
        if c > m {
            bad -= !valid[c - m - 1] as usize;
            bad += !valid[c + m] as usize;
        }
        if bad == 0 {
            let window = &x[c - m..=c + m];
            out[c] = window.iter().zip(weights).map(|(x, w)| x * w).sum::<f64>() / dt;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_for_polynomials_up_to_the_order() {
        let w = derivative_weights(21, 3).unwrap();
        let dt = 1e-3;
        let x: Vec<f64> = (0..200)
            .map(|k| {
                let t = k as f64 * dt;
                1.0 + 2.0 * t - 3.0 * t * t + 4.0 * t * t * t
            })
            .collect();
        let valid = vec![true; x.len()];
        let v = derivative(&x, &valid, dt, &w);
        for (k, vk) in v.iter().enumerate().take(190).skip(10) {
            let t = k as f64 * dt;
            let want = 2.0 - 6.0 * t + 12.0 * t * t;
            assert!((vk - want).abs() < 1e-9, "{k}: {vk} vs {want}");
        }
        assert!(v[5].is_nan() && v[195].is_nan());
    }

    #[test]
    fn an_invalid_sample_poisons_only_its_windows() {
        let w = derivative_weights(5, 2).unwrap();
        let x: Vec<f64> = (0..20).map(|k| k as f64).collect();
        let mut valid = vec![true; 20];
        valid[10] = false;
        let v = derivative(&x, &valid, 1.0, &w);
        for (k, vk) in v.iter().enumerate().take(18).skip(2) {
            assert_eq!(vk.is_nan(), (8..=12).contains(&k), "{k}");
        }
        assert!((v[4] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_windows_are_refused() {
        assert!(derivative_weights(4, 2).is_err());
        assert!(derivative_weights(5, 5).is_err());
    }
}
