//! Hard Concrete joint gates and the skeleton regularisers built on them
//! (RfM Sec. 3.2 and 4.3): gate samples (Eq. 2-3, supplement S3), the
//! nonzero probability and expected L0 (Eq. 4), L_sparse with its spatial
//! term (Eq. 11-13), symmetry over mirrored pairs (Eq. 14) and the gating of
//! rotation residuals around the mean pose (Eq. 10). Every function returns
//! its gradient with respect to the logits (and positions / rotations where
//! they enter).

// Index loops mirror the equations (matrix entries, frames x vertices).
#![allow(clippy::needless_range_loop)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::real::Real;
use crate::skel::rot::V3;

/// Hard Concrete parameters; defaults from RfM Table S3 (T_HC = 1,
/// γ = −0.1, ζ = 1.1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HardConcrete {
    pub temperature: f64,
    pub gamma: f64,
    pub zeta: f64,
}

impl Default for HardConcrete {
    fn default() -> Self {
        Self {
            temperature: 1.0,
            gamma: -0.1,
            zeta: 1.1,
        }
    }
}

fn sigmoid<T: Real>(x: T) -> T {
    // Split by sign so neither branch overflows exp.
    if x >= T::zero() {
        T::one() / (T::one() + (-x).exp())
    } else {
        let e = x.exp();
        e / (T::one() + e)
    }
}

fn finite_logits<T: Real>(logits: &[T]) -> Result<()> {
    match logits.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(Error::input(format!("gate logit {i} is not finite"))),
        None => Ok(()),
    }
}

/// Gate values with their derivative `dz_n/dx_n`.
#[derive(Debug, Clone, PartialEq)]
pub struct GateSample<T> {
    pub z: Vec<T>,
    pub dz_dx: Vec<T>,
}

impl HardConcrete {
    /// Checks `T > 0` and `γ < 0 < 1 < ζ`.
    pub fn validate(&self) -> Result<()> {
        if !(self.temperature > 0.0 && self.gamma < 0.0 && self.zeta > 1.0) {
            return Err(Error::input(format!(
                "Hard Concrete needs T > 0 and gamma < 0 < 1 < zeta; got T = {}, gamma = {}, zeta = {}",
                self.temperature, self.gamma, self.zeta
            )));
        }
        Ok(())
    }

    /// Eq. 2-3 with given noise `u_n ∈ (0, 1)`:
    /// `s = σ((ln u − ln(1 − u) + x)/T)`, `z = clip₀¹(s(ζ − γ) + γ)`,
    /// `dz/dx = (ζ − γ) s (1 − s) / T` inside (0, 1), 0 where clipped.
    pub fn sample_with_noise<T: Real>(&self, logits: &[T], noise: &[f64]) -> Result<GateSample<T>> {
        self.validate()?;
        finite_logits(logits)?;
        if noise.len() != logits.len() || noise.iter().any(|u| !(*u > 0.0 && *u < 1.0)) {
            return Err(Error::input(
                "Hard Concrete noise must be one value in (0, 1) per logit",
            ));
        }
        let (t, g, z) = (T::of(self.temperature), T::of(self.gamma), T::of(self.zeta));
        let mut out = GateSample {
            z: Vec::with_capacity(logits.len()),
            dz_dx: Vec::with_capacity(logits.len()),
        };
        for (&x, &u) in logits.iter().zip(noise) {
            let s = sigmoid((T::of(u.ln() - (1.0 - u).ln()) + x) / t);
            let raw = s * (z - g) + g;
            if raw <= T::zero() {
                out.z.push(T::zero());
                out.dz_dx.push(T::zero());
            } else if raw >= T::one() {
                out.z.push(T::one());
                out.dz_dx.push(T::zero());
            } else {
                out.z.push(raw);
                out.dz_dx.push((z - g) * s * (T::one() - s) / t);
            }
        }
        Ok(out)
    }

    /// Eq. 2-3 with `u_n ~ U(0, 1)` drawn from ChaCha8 seeded by `seed`
    /// (clamped to [1e-6, 1 − 1e-6] so the logs stay finite): the same seed
    /// gives the same gates on any machine.
    pub fn sample<T: Real>(&self, logits: &[T], seed: u64) -> Result<GateSample<T>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise: Vec<f64> = (0..logits.len())
            .map(|_| rng.random::<f64>().clamp(1e-6, 1.0 - 1e-6))
            .collect();
        self.sample_with_noise(logits, &noise)
    }

    /// The deterministic test-time gate of Louizos et al. (2018), which
    /// RfM's gates follow: `z = clip₀¹(σ(x)(ζ − γ) + γ)`, with `dz/dx`.
    pub fn test_gate<T: Real>(&self, logits: &[T]) -> Result<GateSample<T>> {
        self.validate()?;
        finite_logits(logits)?;
        let (g, z) = (T::of(self.gamma), T::of(self.zeta));
        let mut out = GateSample {
            z: Vec::new(),
            dz_dx: Vec::new(),
        };
        for &x in logits {
            let s = sigmoid(x);
            let raw = s * (z - g) + g;
            let inside = raw > T::zero() && raw < T::one();
            out.z.push(raw.max(T::zero()).min(T::one()));
            out.dz_dx.push(if inside {
                (z - g) * s * (T::one() - s)
            } else {
                T::zero()
            });
        }
        Ok(out)
    }

    /// Eq. 4 `P(z_n ≠ 0) = σ(x_n − T ln(−γ/ζ))`, with its derivative
    /// `P(1 − P)`.
    pub fn prob_nonzero<T: Real>(&self, logits: &[T]) -> Result<(Vec<T>, Vec<T>)> {
        self.validate()?;
        finite_logits(logits)?;
        let shift = T::of(self.temperature * (-self.gamma / self.zeta).ln());
        let p: Vec<T> = logits.iter().map(|&x| sigmoid(x - shift)).collect();
        let dp = p.iter().map(|&q| q * (T::one() - q)).collect();
        Ok((p, dp))
    }

    /// Eq. 4 `L0 = Σ_n P(z_n ≠ 0)` and its gradient.
    pub fn expected_l0<T: Real>(&self, logits: &[T]) -> Result<(T, Vec<T>)> {
        let (p, dp) = self.prob_nonzero(logits)?;
        let total: f64 = p.iter().map(|x| x.to64()).sum();
        Ok((T::of(total), dp))
    }

    /// Eq. 11-13: `L_sparse = (1/N²) Σ_{m,n} H_mn S_mn` with
    /// `H_mn = √(P_m P_n)` (Eq. 12), `S_mn = exp(−d_mn²/r²)` (`S_mm = 1`, so
    /// the diagonal is `L0`, Eq. 13). RfM Table S3: `r = 0.1` (normalised
    /// units). Writing `a_m = √P_m`, `L = (1/N²) Σ a_m a_n S_mn`, so
    /// `dL/dx_m = (1/N²)(1 − P_m) a_m Σ_n S_mn a_n` and
    /// `dL/dp_m = (2/N²) Σ_{n≠m} a_m a_n S_mn (−2/r²)(p_m − p_n)`.
    /// O(N²); returns `(value, dL/dx, dL/dp)`.
    pub fn sparse_loss<T: Real>(
        &self,
        logits: &[T],
        positions: &[V3<T>],
        radius: f64,
    ) -> Result<(T, Vec<T>, Vec<V3<T>>)> {
        if positions.len() != logits.len() || logits.is_empty() {
            return Err(Error::input(
                "L_sparse needs one position per logit (and at least one joint)",
            ));
        }
        if !(radius > 0.0 && radius.is_finite()) {
            return Err(Error::input("L_sparse radius r must be positive"));
        }
        if positions.iter().any(|p| !p.iter().all(|x| x.is_finite())) {
            return Err(Error::input("L_sparse: a joint position is not finite"));
        }
        let (p, _) = self.prob_nonzero(logits)?;
        let n = logits.len();
        let a: Vec<f64> = p.iter().map(|x| x.to64().sqrt()).collect();
        let inv_n2 = 1.0 / (n * n) as f64;
        let inv_r2 = 1.0 / (radius * radius);
        let pos: Vec<[f64; 3]> = positions.iter().map(|q| q.map(|x| x.to64())).collect();
        let mut total = 0.0;
        let mut dx = Vec::with_capacity(n);
        let mut dp = vec![[T::zero(); 3]; n];
        for m in 0..n {
            let mut row = 0.0; // Σ_n S_mn a_n
            let mut gpos = [0.0f64; 3];
            for k in 0..n {
                let s = if k == m {
                    1.0
                } else {
                    let d = [
                        pos[m][0] - pos[k][0],
                        pos[m][1] - pos[k][1],
                        pos[m][2] - pos[k][2],
                    ];
                    let s = (-(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) * inv_r2).exp();
                    for c in 0..3 {
                        gpos[c] += 2.0 * inv_n2 * a[m] * a[k] * s * (-2.0 * inv_r2) * d[c];
                    }
                    s
                };
                row += s * a[k];
            }
            total += a[m] * row;
            dx.push(T::of(inv_n2 * (1.0 - p[m].to64()) * a[m] * row));
            dp[m] = gpos.map(T::of);
        }
        Ok((T::of(total * inv_n2), dx, dp))
    }
}

/// Mirror pairs for Eq. 14: `M(n)` is the joint nearest to `n` mirrored
/// across the x = 0 plane (Blender space: characters' left is +X). Ties go
/// to the lower index; a joint on the plane usually pairs with itself.
pub fn mirror_pairs<T: Real>(positions: &[V3<T>]) -> Vec<usize> {
    positions
        .iter()
        .map(|p| {
            let q = [-p[0], p[1], p[2]];
            let mut best = (f64::INFINITY, 0usize);
            for (m, r) in positions.iter().enumerate() {
                let d: f64 = (0..3).map(|c| (r[c] - q[c]).to64().powi(2)).sum();
                if d < best.0 {
                    best = (d, m);
                }
            }
            best.1
        })
        .collect()
}

/// Eq. 14 `L_sym = (1/N) Σ_n (x_n − x_{M(n)})²` and its gradient.
pub fn symmetry_loss<T: Real>(logits: &[T], pairs: &[usize]) -> Result<(T, Vec<T>)> {
    if pairs.len() != logits.len() || pairs.iter().any(|&m| m >= logits.len()) || logits.is_empty()
    {
        return Err(Error::input(
            "symmetry loss: need one in-range mirror partner per logit",
        ));
    }
    finite_logits(logits)?;
    let inv_n = 1.0 / logits.len() as f64;
    let mut total = 0.0;
    let mut grad = vec![T::zero(); logits.len()];
    for (n, &m) in pairs.iter().enumerate() {
        let d = (logits[n] - logits[m]).to64();
        total += d * d;
        grad[n] += T::of(2.0 * d * inv_n);
        grad[m] -= T::of(2.0 * d * inv_n);
    }
    Ok((T::of(total * inv_n), grad))
}

/// Eq. 10 forward: `R'_e = ⟨R_e⟩ + z_{g(e)} (R_e − ⟨R_e⟩)`, where
/// `rotations[s * E + e]` is slot `e` (an edge's axis-angle) of sample `s`
/// (all prompts x frames, `S` samples), `⟨·⟩` the mean over samples, and
/// `gate_of[e]` the joint whose gate scales slot `e` (RfM stores edge
/// rotations on the parent node).
pub fn gate_residuals_forward<T: Real>(
    rotations: &[V3<T>],
    gate_of: &[usize],
    z: &[T],
) -> Result<Vec<V3<T>>> {
    let e = gate_of.len();
    if e == 0
        || rotations.is_empty()
        || rotations.len() % e != 0
        || gate_of.iter().any(|&g| g >= z.len())
    {
        return Err(Error::input(
            "gate residuals: rotations must be samples x slots, each slot with an in-range gate",
        ));
    }
    let mean = slot_means(rotations, e);
    Ok(rotations
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let (slot, zg) = (i % e, z[gate_of[i % e]]);
            [0, 1, 2].map(|c| mean[slot][c] + zg * (r[c] - mean[slot][c]))
        })
        .collect())
}

fn slot_means<T: Real>(rotations: &[V3<T>], e: usize) -> Vec<V3<T>> {
    let s = (rotations.len() / e) as f64;
    (0..e)
        .map(|slot| {
            let mut acc = [0.0f64; 3];
            for r in rotations.iter().skip(slot).step_by(e) {
                for c in 0..3 {
                    acc[c] += r[c].to64();
                }
            }
            acc.map(|x| T::of(x / s))
        })
        .collect()
}

/// Eq. 10 backward: `dL/dR_{s,e} = z g_{s,e} + (1 − z)/S Σ_s' g_{s',e}` and
/// `dL/dz_n = Σ_{s, e: gate_of[e] = n} g_{s,e} · (R_{s,e} − ⟨R_e⟩)`.
pub fn gate_residuals_backward<T: Real>(
    rotations: &[V3<T>],
    gate_of: &[usize],
    z: &[T],
    d_out: &[V3<T>],
) -> Result<(Vec<V3<T>>, Vec<T>)> {
    let e = gate_of.len();
    if d_out.len() != rotations.len() {
        return Err(Error::input(
            "gate residuals backward: gradient length differs from the rotations",
        ));
    }
    gate_residuals_forward(rotations, gate_of, z)?;
    let mean = slot_means(rotations, e);
    let gsum = slot_means(d_out, e); // mean over samples = sum / S
    let mut dz = vec![0.0f64; z.len()];
    let d_rot = rotations
        .iter()
        .zip(d_out)
        .enumerate()
        .map(|(i, (r, g))| {
            let (slot, gi) = (i % e, gate_of[i % e]);
            let zg = z[gi];
            for c in 0..3 {
                dz[gi] += (g[c] * (r[c] - mean[slot][c])).to64();
            }
            [0, 1, 2].map(|c| zg * g[c] + (T::one() - zg) * gsum[slot][c])
        })
        .collect();
    Ok((d_rot, dz.into_iter().map(T::of).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};

    #[test]
    fn hard_concrete_samples_are_seeded_clipped_and_differentiable() {
        let hc = HardConcrete::default();
        let x: Vec<f64> = vec![-6.0, -0.5, 0.0, 0.7, 6.0];
        let a = hc.sample(&x, 7).unwrap();
        assert_eq!(a, hc.sample(&x, 7).unwrap());
        assert_ne!(a.z, hc.sample(&x, 8).unwrap().z);
        assert!(a.z.iter().all(|z| (0.0..=1.0).contains(z)));
        let noise = vec![0.3, 0.5, 0.45, 0.6, 0.2];
        let s = hc.sample_with_noise(&x, &noise).unwrap();
        let num = numeric_gradient(
            &mut |x: &[f64]| hc.sample_with_noise(x, &noise).unwrap().z.iter().sum(),
            &x,
            1e-6,
        );
        assert!(max_relative_error(&s.dz_dx, &num) < 1e-6);
        // Saturated logits clip to exact 0 / 1 (the point masses of S3).
        assert_eq!(s.z[0], 0.0);
        assert_eq!(s.z[4], 1.0);
        let t = hc.test_gate(&x).unwrap();
        assert_eq!((t.z[0], t.z[4]), (0.0, 1.0));
        assert!((t.z[2] - 0.5).abs() < 1e-12);
        assert!(HardConcrete { gamma: 0.1, ..hc }.validate().is_err());
    }

    #[test]
    fn prob_nonzero_matches_monte_carlo_and_l0_gradient() {
        let hc = HardConcrete::default();
        let x = vec![-1.0f64, 0.3, 2.0];
        let (p, _) = hc.prob_nonzero(&x).unwrap();
        let trials = 40000;
        let mut nonzero = [0usize; 3];
        for s in 0..trials {
            let g = hc.sample(&x, s).unwrap();
            g.z.iter()
                .enumerate()
                .for_each(|(i, z)| nonzero[i] += (*z > 0.0) as usize);
        }
        for i in 0..3 {
            let mc = nonzero[i] as f64 / trials as f64;
            assert!((mc - p[i]).abs() < 0.01, "{i}: {mc} vs {}", p[i]);
        }
        let (_, g) = hc.expected_l0(&x).unwrap();
        let num = numeric_gradient(&mut |x: &[f64]| hc.expected_l0(x).unwrap().0, &x, 1e-6);
        assert!(max_relative_error(&g, &num) < 1e-8);
    }

    #[test]
    fn sparse_loss_diagonal_is_l0_and_gradients_check() {
        let hc = HardConcrete::default();
        let x = vec![0.4f64, -0.3, 1.2, 0.0];
        // Far apart joints: L_sparse = L0 / N².
        let far: Vec<V3<f64>> = (0..4).map(|i| [i as f64 * 10.0, 0.0, 0.0]).collect();
        let (v, _, _) = hc.sparse_loss(&x, &far, 0.1).unwrap();
        assert!((v - hc.expected_l0(&x).unwrap().0 / 16.0).abs() < 1e-12);
        let near: Vec<V3<f64>> = vec![
            [0.0, 0.0, 0.0],
            [0.05, 0.02, 0.0],
            [0.1, -0.04, 0.03],
            [0.02, 0.09, -0.05],
        ];
        let (v2, dx, dp) = hc.sparse_loss(&x, &near, 0.1).unwrap();
        assert!(v2 > v);
        let mut xx = x.clone();
        near.iter().for_each(|p| xx.extend_from_slice(p));
        let num = numeric_gradient(
            &mut |y: &[f64]| {
                let pos: Vec<V3<f64>> = y[4..].chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
                hc.sparse_loss(&y[..4], &pos, 0.1).unwrap().0
            },
            &xx,
            1e-6,
        );
        let mut an = dx.clone();
        dp.iter().for_each(|p| an.extend_from_slice(p));
        assert!(max_relative_error(&an, &num) < 1e-7);
    }

    #[test]
    fn symmetry_pairs_mirror_across_x_and_loss_gradients() {
        let pos: Vec<V3<f64>> = vec![
            [0.0, 0.0, 1.0],
            [0.3, 0.0, 0.5],
            [-0.31, 0.01, 0.5],
            [0.2, 0.1, 1.5],
        ];
        let pairs = mirror_pairs(&pos);
        assert_eq!(pairs[..3], [0, 2, 1]);
        let x = vec![0.5f64, 1.0, -1.0, 0.2];
        let (v, g) = symmetry_loss(&x, &pairs).unwrap();
        assert!(v > 0.0);
        let num = numeric_gradient(
            &mut |y: &[f64]| symmetry_loss(y, &pairs).unwrap().0,
            &x,
            1e-6,
        );
        assert!(max_relative_error(&g, &num) < 1e-8);
    }

    #[test]
    fn gated_residuals_lock_to_mean_and_gradients_check() {
        let rot: Vec<V3<f64>> = (0..12)
            .map(|i| [(i as f64).sin(), (i as f64 * 0.7).cos(), 0.1 * i as f64])
            .collect();
        let gate_of = vec![0, 1, 1]; // 4 samples x 3 slots, 2 gates
        let z = vec![0.0, 1.0];
        let out = gate_residuals_forward(&rot, &gate_of, &z).unwrap();
        let mean = slot_means(&rot, 3);
        for s in 0..4 {
            assert_eq!(out[s * 3], mean[0]); // z = 0: the mean pose
            assert!((0..3).all(|c| (out[s * 3 + 1][c] - rot[s * 3 + 1][c]).abs() < 1e-12));
            // z = 1: full motion
        }
        let z = vec![0.3, 0.8];
        let g: Vec<V3<f64>> = (0..12)
            .map(|i| [(i as f64 * 1.3).cos(), 0.5, -(i as f64 * 0.2)])
            .collect();
        let (dr, dz) = gate_residuals_backward(&rot, &gate_of, &z, &g).unwrap();
        let mut x: Vec<f64> = rot.iter().flatten().copied().collect();
        x.extend_from_slice(&z);
        let num = numeric_gradient(
            &mut |y: &[f64]| {
                let r: Vec<V3<f64>> = y[..36].chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
                let o = gate_residuals_forward(&r, &gate_of, &y[36..]).unwrap();
                o.iter()
                    .zip(&g)
                    .map(|(a, b)| a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
                    .sum()
            },
            &x,
            1e-6,
        );
        let mut an: Vec<f64> = dr.iter().flatten().copied().collect();
        an.extend_from_slice(&dz);
        assert!(max_relative_error(&an, &num) < 1e-8);
    }
}
