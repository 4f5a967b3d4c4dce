//! Small dense convex quadratic programs over the probability simplex:
//! `min ½ wᵀ G w − bᵀ w` subject to `w ≥ 0`, `Σ w = 1`, by the primal
//! active-set method (Nocedal & Wright 2006, Algorithm 16.3). Skin-weight
//! solves use it (one program per vertex, a handful of bones each).

use crate::error::{Error, Result};

/// Largest program [`solve`] takes: the KKT systems are solved densely.
pub const MAX_VARIABLES: usize = 64;

/// Iteration cap: each iteration adds or drops one bound, so a program of
/// `n` variables needs at most a few times `n` of them.
const MAX_ITERATIONS_PER_VARIABLE: usize = 20;

/// The minimiser of `½ wᵀ G w − bᵀ w` over the simplex, for a symmetric
/// positive definite `G` (`n x n`, row-major) and `b` (`n`), started from
/// the feasible `start` (uniform weights when `None`). The program is
/// strictly convex, so the answer is unique; it satisfies the KKT
/// conditions to rounding (tested against enumeration of every support in
/// [`solve_by_enumeration`]).
pub fn solve(g: &[f64], b: &[f64], start: Option<&[f64]>) -> Result<Vec<f64>> {
    let n = b.len();
    if n == 0 || n > MAX_VARIABLES || g.len() != n * n {
        return Err(Error::input(format!(
            "simplex QP: need 1 to {MAX_VARIABLES} variables and an n x n matrix (n = {n}, {} entries)",
            g.len()
        )));
    }
    if g.iter().chain(b).any(|x| !x.is_finite()) {
        return Err(Error::numerical(
            "simplex QP: the program has a non-finite entry",
        ));
    }
    let mut w = match start {
        Some(s) => {
            let sum: f64 = s.iter().sum();
            if s.len() != n || s.iter().any(|&x| !(x >= 0.0)) || (sum - 1.0).abs() > 1e-6 {
                return Err(Error::input(
                    "simplex QP: the start must be non-negative and sum to 1",
                ));
            }
            s.iter().map(|&x| x / sum).collect()
        }
        None => vec![1.0 / n as f64; n],
    };
    // Working set: variables held at their bound 0.
    let mut at_bound: Vec<bool> = w.iter().map(|&x| x == 0.0).collect();
    let scale = g.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-300);
    for _ in 0..MAX_ITERATIONS_PER_VARIABLE * n {
        let free: Vec<usize> = (0..n).filter(|&j| !at_bound[j]).collect();
        let grad: Vec<f64> = (0..n)
            .map(|i| (0..n).map(|j| g[i * n + j] * w[j]).sum::<f64>() - b[i])
            .collect();
        // Step p on the free set: min ½ pᵀGp + gradᵀp, Σ p = 0.
        let (p_free, mu) = equality_step(g, n, &free, &grad)?;
        let step_size = p_free.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        // Weights live in [0, 1]: a step below 1e-9 is rounding (where the
        // motion cannot tell bones apart, G's smallest eigenvalues are near
        // the regularisation and re-solving leaves ~1e-11 of noise).
        if step_size <= 1e-9 {
            // Stationary on this working set: multipliers of the bounds
            // held, λ_j = grad_j + μ (Lagrangian f − Σ λ w + μ (Σ w − 1)).
            let worst = (0..n)
                .filter(|&j| at_bound[j])
                .map(|j| (j, grad[j] + mu))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            match worst {
                Some((j, lambda)) if lambda < -1e-12 * scale => at_bound[j] = false,
                _ => return Ok(clean(w)),
            }
            continue;
        }
        // Longest step along p that stays feasible.
        let mut alpha = 1.0f64;
        let mut blocking = None;
        for (k, &j) in free.iter().enumerate() {
            if p_free[k] < 0.0 {
                let a = -w[j] / p_free[k];
                if a < alpha {
                    alpha = a;
                    blocking = Some(j);
                }
            }
        }
        for (k, &j) in free.iter().enumerate() {
            w[j] += alpha * p_free[k];
        }
        if let Some(j) = blocking {
            w[j] = 0.0;
            at_bound[j] = true;
        }
    }
    Err(Error::numerical(
        "simplex QP: the active-set method did not converge",
    ))
}

/// Clips rounding below zero and restores the sum to exactly 1.
fn clean(mut w: Vec<f64>) -> Vec<f64> {
    for x in &mut w {
        *x = x.max(0.0);
    }
    let sum: f64 = w.iter().sum();
    for x in &mut w {
        *x /= sum;
    }
    w
}

/// Solves the KKT system of `min ½ pᵀ G_FF p + grad_Fᵀ p` s.t. `Σ p = 0`
/// on the free set `F`: `[G_FF 1; 1ᵀ 0] [p; μ] = [−grad_F; 0]`.
fn equality_step(g: &[f64], n: usize, free: &[usize], grad: &[f64]) -> Result<(Vec<f64>, f64)> {
    let f = free.len();
    if f == 0 {
        return Err(Error::numerical(
            "simplex QP: every variable is at its bound",
        ));
    }
    let m = f + 1;
    let mut a = vec![0.0f64; m * m];
    let mut rhs = vec![0.0f64; m];
    for (r, &i) in free.iter().enumerate() {
        for (c, &j) in free.iter().enumerate() {
            a[r * m + c] = g[i * n + j];
        }
        a[r * m + f] = 1.0;
        a[f * m + r] = 1.0;
        rhs[r] = -grad[i];
    }
    let x = solve_dense(&mut a, &mut rhs, m)?;
    Ok((x[..f].to_vec(), x[f]))
}

/// Gaussian elimination with partial pivoting of the `m x m` system `a x = rhs`
/// (both overwritten).
fn solve_dense(a: &mut [f64], rhs: &mut [f64], m: usize) -> Result<Vec<f64>> {
    let scale = a.iter().fold(0.0f64, |s, x| s.max(x.abs()));
    for col in 0..m {
        let pivot = (col..m)
            .max_by(|&r, &s| a[r * m + col].abs().total_cmp(&a[s * m + col].abs()))
            .unwrap_or(col);
        if !(a[pivot * m + col].abs() > 1e-14 * scale) {
            return Err(Error::numerical(
                "simplex QP: singular KKT system (is G positive definite?)",
            ));
        }
        if pivot != col {
            for c in 0..m {
                a.swap(col * m + c, pivot * m + c);
            }
            rhs.swap(col, pivot);
        }
        for r in col + 1..m {
            let factor = a[r * m + col] / a[col * m + col];
            if factor != 0.0 {
                for c in col..m {
                    a[r * m + c] -= factor * a[col * m + c];
                }
                rhs[r] -= factor * rhs[col];
            }
        }
    }
    let mut x = vec![0.0f64; m];
    for r in (0..m).rev() {
        let tail: f64 = (r + 1..m).map(|c| a[r * m + c] * x[c]).sum();
        x[r] = (rhs[r] - tail) / a[r * m + r];
    }
    Ok(x)
}

/// Slow reference twin of [`solve`]: the equality-constrained minimiser on
/// every support (2ⁿ − 1 of them), keeping the feasible one of least
/// objective. Only for tests and small `n`.
pub fn solve_by_enumeration(g: &[f64], b: &[f64]) -> Result<Vec<f64>> {
    let n = b.len();
    if n == 0 || n > 16 || g.len() != n * n {
        return Err(Error::input("enumeration: need 1 to 16 variables"));
    }
    let objective = |w: &[f64]| -> f64 {
        let quad: f64 = (0..n)
            .map(|i| (0..n).map(|j| w[i] * g[i * n + j] * w[j]).sum::<f64>())
            .sum();
        0.5 * quad - (0..n).map(|i| b[i] * w[i]).sum::<f64>()
    };
    let mut best: Option<(f64, Vec<f64>)> = None;
    for mask in 1u32..(1 << n) {
        let support: Vec<usize> = (0..n).filter(|&j| mask & (1 << j) != 0).collect();
        // The minimiser on the support's affine hull: [G_SS 1; 1ᵀ 0] [w; μ'] = [b; 1].
        let m = support.len() + 1;
        let mut a = vec![0.0f64; m * m];
        let mut rhs = vec![0.0f64; m];
        for (r, &i) in support.iter().enumerate() {
            for (c, &j) in support.iter().enumerate() {
                a[r * m + c] = g[i * n + j];
            }
            a[r * m + m - 1] = 1.0;
            a[(m - 1) * m + r] = 1.0;
            rhs[r] = b[i];
        }
        rhs[m - 1] = 1.0;
        let Ok(x) = solve_dense(&mut a, &mut rhs, m) else {
            continue;
        };
        if x[..m - 1].iter().any(|&v| v < -1e-12) {
            continue;
        }
        let mut w = vec![0.0f64; n];
        for (k, &j) in support.iter().enumerate() {
            w[j] = x[k].max(0.0);
        }
        let value = objective(&w);
        if best.as_ref().is_none_or(|(v, _)| value < *v) {
            best = Some((value, w));
        }
    }
    best.map(|(_, w)| clean(w))
        .ok_or_else(|| Error::numerical("enumeration: no feasible support"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random SPD `G = AᵀA + εI` and `b`.
    fn program(n: usize, rng: &mut ChaCha8Rng) -> (Vec<f64>, Vec<f64>) {
        let rows = n + 2;
        let a: Vec<f64> = (0..rows * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut g = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                g[i * n + j] = (0..rows).map(|r| a[r * n + i] * a[r * n + j]).sum::<f64>();
            }
            g[i * n + i] += 1e-3;
        }
        let b = (0..n).map(|_| rng.random_range(-2.0..2.0)).collect();
        (g, b)
    }

    #[test]
    fn active_set_matches_enumeration() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut interior = 0;
        for trial in 0..300 {
            let n = 1 + trial % 7;
            let (g, b) = program(n, &mut rng);
            let fast = solve(&g, &b, None).unwrap();
            let slow = solve_by_enumeration(&g, &b).unwrap();
            for j in 0..n {
                assert!(
                    (fast[j] - slow[j]).abs() < 1e-7,
                    "trial {trial}: {fast:?} vs {slow:?}"
                );
            }
            assert!((fast.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            if fast.iter().filter(|&&x| x > 0.0).count() > 1 {
                interior += 1;
            }
        }
        // Both kinds of answer occur: not only vertices of the simplex.
        assert!(interior > 30, "{interior}");
    }

    #[test]
    fn start_point_does_not_change_the_answer() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..50 {
            let (g, b) = program(5, &mut rng);
            let a = solve(&g, &b, None).unwrap();
            let c = solve(&g, &b, Some(&[0.0, 0.0, 1.0, 0.0, 0.0])).unwrap();
            for j in 0..5 {
                assert!((a[j] - c[j]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn bad_programs_are_errors() {
        assert!(solve(&[], &[], None).is_err());
        assert!(solve(&[1.0, 0.0, 0.0], &[1.0, 1.0], None).is_err());
        assert!(solve(&[f64::NAN], &[1.0], None).is_err());
        assert!(solve(&[1.0, 0.0, 0.0, 1.0], &[1.0, 1.0], Some(&[0.7, 0.7])).is_err());
    }
}
