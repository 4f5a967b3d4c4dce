//! Central-difference gradients for the gradient checks of differentiable
//! kernels (DESIGN.md section 3: storage is f32, gradient checks run in f64).
//!
//! Plain `f64` slices in and out, so `limber-core`'s own unit tests can use
//! these through their dev-dependency on this crate (see the crate docs).

/// Central-difference gradient of `f` at `x` with step `h`:
/// `g_i = (f(x + h e_i) - f(x - h e_i)) / 2h`, error O(h^2).
pub fn numeric_gradient(f: &mut dyn FnMut(&[f64]) -> f64, x: &[f64], h: f64) -> Vec<f64> {
    let mut xp = x.to_vec();
    (0..x.len())
        .map(|i| {
            let xi = xp[i];
            xp[i] = xi + h;
            let fp = f(&xp);
            xp[i] = xi - h;
            let fm = f(&xp);
            xp[i] = xi;
            (fp - fm) / (2.0 * h)
        })
        .collect()
}

/// Largest relative error between an analytic and a numeric gradient,
/// `|a - n| / max(1, |a|, |n|)`.
pub fn max_relative_error(analytic: &[f64], numeric: &[f64]) -> f64 {
    analytic
        .iter()
        .zip(numeric)
        .map(|(a, n)| (a - n).abs() / 1f64.max(a.abs()).max(n.abs()))
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The central difference of a smooth function is off by about
    /// h^2 f'''/6; the relative error takes the larger magnitude.
    #[test]
    fn central_differences_of_a_known_function() {
        let mut f = |x: &[f64]| x[0].powi(3) + 2.0 * x[0] * x[1] - x[1].sin();
        let x = [0.7, -1.3];
        let exact = [3.0 * 0.49 + 2.0 * -1.3, 2.0 * 0.7 - (-1.3f64).cos()];
        let g = numeric_gradient(&mut f, &x, 1e-5);
        assert!(max_relative_error(&exact, &g) < 1e-9, "{g:?} vs {exact:?}");
        // Relative to the larger magnitude: 0.5 / 1.5.
        assert!((max_relative_error(&[1.0], &[1.5]) - 1.0 / 3.0).abs() < 1e-15);
        assert!(max_relative_error(&[100.0], &[101.0]) < 0.01 + 1e-12);
    }
}
