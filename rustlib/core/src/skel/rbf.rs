//! RBF skin weights over the K nearest joints with learnable radii (RfM
//! Eq. 6): `w_{i,n} = φ(|v_i − p_n| / r_n) / Σ_{m ∈ N_K(i)} φ(|v_i − p_m| / r_m)`
//! with the Gaussian kernel `φ(x) = exp(−x²)`, and its backward to the radii
//! and joint positions.
//!
//! The neighbour sets `N_K(i)` are chosen by Euclidean distance to the joint
//! (ties to the lower index) and held fixed in the backward: the selection
//! is piecewise constant, as in the paper. The normalisation is computed
//! from `a_n = −|v − p_n|² / r_n²` shifted by its maximum, so a vertex far
//! from every joint (all kernels underflowing) still gets finite weights.

// Index loops mirror the equations (matrix entries, frames x vertices).
#![allow(clippy::needless_range_loop)]

use rayon::prelude::*;

use super::lbs::SparseWeights;
use super::rot::{sub, v3_zero, V3};
use crate::error::{Error, Result};
use crate::real::Real;

/// Forward state of [`rbf_weights_forward`].
#[derive(Debug, Clone)]
pub struct RbfTape<T> {
    /// `w_{i,n}` over each vertex's K nearest joints (sum to one).
    pub weights: SparseWeights<T>,
}

/// Gradients of [`rbf_weights_backward`].
#[derive(Debug, Clone, PartialEq)]
pub struct RbfGrad<T> {
    pub radii: Vec<T>,
    pub joints: Vec<V3<T>>,
}

fn validate<T: Real>(vertices: &[V3<T>], joints: &[V3<T>], radii: &[T], k: usize) -> Result<()> {
    if vertices.is_empty() || joints.is_empty() {
        return Err(Error::input(
            "RBF weights need at least one vertex and one joint",
        ));
    }
    if radii.len() != joints.len() {
        return Err(Error::input(format!(
            "{} joints but {} radii; give one radius per joint",
            joints.len(),
            radii.len()
        )));
    }
    if k == 0 || k > joints.len() {
        return Err(Error::input(format!(
            "K = {k} nearest joints requested but there are {} joints",
            joints.len()
        )));
    }
    if let Some(n) = radii
        .iter()
        .position(|r| !(r.is_finite() && *r > T::zero()))
    {
        return Err(Error::input(format!(
            "radius of joint {n} is {:?}; radii must be positive and finite",
            radii[n]
        )));
    }
    let finite = |p: &V3<T>| p.iter().all(|x| x.is_finite());
    if let Some(n) = joints.iter().position(|p| !finite(p)) {
        return Err(Error::input(format!("joint {n} position is not finite")));
    }
    if let Some(i) = vertices.iter().position(|p| !finite(p)) {
        return Err(Error::input(format!("vertex {i} is not finite")));
    }
    Ok(())
}

fn sq_dist<T: Real>(a: V3<T>, b: V3<T>) -> T {
    let d = sub(a, b);
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

/// The `k` nearest joints of `v`, nearest first (ties: lower index).
fn nearest<T: Real>(v: V3<T>, joints: &[V3<T>], k: usize, out: &mut Vec<(T, u32)>) {
    out.clear();
    for (n, &p) in joints.iter().enumerate() {
        let d = sq_dist(v, p);
        if out.len() == k && d >= out[k - 1].0 {
            continue;
        }
        let pos = out.iter().position(|&(e, _)| d < e).unwrap_or(out.len());
        out.insert(pos, (d, n as u32));
        out.truncate(k);
    }
}

/// The `k` nearest joints of every vertex (row-major, nearest first, ties
/// to the lower index): the neighbour sets `N_K(i)` of Eq. 6. They depend
/// only on positions, so an optimisation that keeps joints fixed computes
/// them once and passes them to [`rbf_weights_with_neighbours`].
pub fn rbf_neighbours<T: Real>(vertices: &[V3<T>], joints: &[V3<T>], k: usize) -> Result<Vec<u32>> {
    if vertices.is_empty() || joints.is_empty() || k == 0 || k > joints.len() {
        return Err(Error::input(format!(
            "RBF neighbours: {} vertices, {} joints, K = {k}; need K in 1..=joints",
            vertices.len(),
            joints.len()
        )));
    }
    let rows: Vec<Vec<u32>> = vertices
        .par_chunks(1024)
        .flat_map_iter(|chunk| {
            let mut near = Vec::with_capacity(k + 1);
            chunk
                .iter()
                .map(|&v| {
                    nearest(v, joints, k, &mut near);
                    near.iter().map(|&(_, n)| n).collect::<Vec<u32>>()
                })
                .collect::<Vec<_>>()
        })
        .collect();
    Ok(rows.into_iter().flatten().collect())
}

/// RfM Eq. 6 forward over given neighbour sets (`neighbours[i * k + m]`,
/// as [`rbf_neighbours`] returns): the normalised Gaussian weights
/// `exp(−d²/r_n²) / Σ_{m ∈ N_K(i)} exp(−d²/r_m²)`.
pub fn rbf_weights_with_neighbours<T: Real>(
    vertices: &[V3<T>],
    joints: &[V3<T>],
    radii: &[T],
    k: usize,
    neighbours: &[u32],
) -> Result<RbfTape<T>> {
    validate(vertices, joints, radii, k)?;
    if neighbours.len() != vertices.len() * k
        || neighbours.iter().any(|&n| n as usize >= joints.len())
    {
        return Err(Error::input(
            "RBF neighbour sets do not match the vertices, K and joints",
        ));
    }
    let values: Vec<T> = vertices
        .par_chunks(1024)
        .zip(neighbours.par_chunks(1024 * k))
        .flat_map_iter(|(chunk, near)| {
            chunk
                .iter()
                .zip(near.chunks(k))
                .flat_map(|(&v, row)| {
                    let a: Vec<T> = row
                        .iter()
                        .map(|&n| {
                            -sq_dist(v, joints[n as usize])
                                / (radii[n as usize] * radii[n as usize])
                        })
                        .collect();
                    let amax = a.iter().fold(T::neg_infinity(), |m, &x| m.max(x));
                    let e: Vec<T> = a.iter().map(|&x| (x - amax).exp()).collect();
                    let s = e.iter().fold(T::zero(), |acc, &x| acc + x);
                    e.into_iter().map(move |x| x / s)
                })
                .collect::<Vec<_>>()
        })
        .collect();
    Ok(RbfTape {
        weights: SparseWeights::new(k, joints.len(), neighbours.to_vec(), values)?,
    })
}

/// RfM Eq. 6 forward: per vertex, the `k` nearest joints and their
/// normalised Gaussian weights `exp(−d²/r_n²) / Σ exp(−d²/r_m²)`.
pub fn rbf_weights_forward<T: Real>(
    vertices: &[V3<T>],
    joints: &[V3<T>],
    radii: &[T],
    k: usize,
) -> Result<RbfTape<T>> {
    validate(vertices, joints, radii, k)?;
    let neighbours = rbf_neighbours(vertices, joints, k)?;
    rbf_weights_with_neighbours(vertices, joints, radii, k, &neighbours)
}

/// RfM Eq. 6 backward: from `dL/dw` (layout of `tape.weights.values`) to
/// `dL/dr_n` and `dL/dp_n`. With `a = −d²/r²` and `w = softmax(a)`:
/// `dL/da_k = w_k (g_k − Σ_m w_m g_m)`, `da/dr = 2d²/r³`,
/// `da/dp = 2(v − p)/r²`. Sums over vertices run over fixed chunks reduced in
/// order (thread-count independent), accumulated in f64.
pub fn rbf_weights_backward<T: Real>(
    vertices: &[V3<T>],
    joints: &[V3<T>],
    radii: &[T],
    tape: &RbfTape<T>,
    d_weights: &[T],
) -> Result<RbfGrad<T>> {
    let k = tape.weights.k;
    validate(vertices, joints, radii, k)?;
    if d_weights.len() != vertices.len() * k || tape.weights.vertex_count() != vertices.len() {
        return Err(Error::input(
            "RBF backward: weight gradient does not match the vertices and K",
        ));
    }
    let nj = joints.len();
    let chunk = vertices.len().div_ceil(16).max(1024);
    let parts: Vec<(Vec<f64>, Vec<[f64; 3]>)> = (0..vertices.len().div_ceil(chunk))
        .into_par_iter()
        .map(|c| {
            let mut dr = vec![0.0f64; nj];
            let mut dp = vec![[0.0f64; 3]; nj];
            for i in c * chunk..((c + 1) * chunk).min(vertices.len()) {
                let w = &tape.weights.values[i * k..(i + 1) * k];
                let g = &d_weights[i * k..(i + 1) * k];
                let wg: f64 = w.iter().zip(g).map(|(a, b)| a.to64() * b.to64()).sum();
                for m in 0..k {
                    let n = tape.weights.indices[i * k + m] as usize;
                    let da = w[m].to64() * (g[m].to64() - wg);
                    let r = radii[n].to64();
                    let diff = sub(vertices[i], joints[n]);
                    let d2 = sq_dist(vertices[i], joints[n]).to64();
                    dr[n] += da * 2.0 * d2 / (r * r * r);
                    for a in 0..3 {
                        dp[n][a] += da * 2.0 * diff[a].to64() / (r * r);
                    }
                }
            }
            (dr, dp)
        })
        .collect();
    let mut dr = vec![0.0f64; nj];
    let mut dp = vec![[0.0f64; 3]; nj];
    for (pr, pp) in &parts {
        for n in 0..nj {
            dr[n] += pr[n];
            for a in 0..3 {
                dp[n][a] += pp[n][a];
            }
        }
    }
    Ok(RbfGrad {
        radii: dr.into_iter().map(T::of).collect(),
        joints: dp
            .into_iter()
            .map(|p| {
                let mut o = v3_zero();
                o.iter_mut().zip(p).for_each(|(a, b)| *a = T::of(b));
                o
            })
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn rbf_weights_sum_to_one_pick_nearest_and_survive_underflow() {
        let joints: Vec<V3<f64>> = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [5.0, 0.0, 0.0]];
        let verts: Vec<V3<f64>> = vec![[0.2, 0.0, 0.0], [100.0, 0.0, 0.0]];
        let t = rbf_weights_forward(&verts, &joints, &[0.1, 0.1, 0.1], 2).unwrap();
        assert_eq!(&t.weights.indices[..2], &[0, 1]);
        assert_eq!(&t.weights.indices[2..], &[2, 1]);
        for row in t.weights.values.chunks(2) {
            assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            assert!(row.iter().all(|w| w.is_finite()));
        }
        assert!(rbf_weights_forward(&verts, &joints, &[0.1, 0.0, 0.1], 2).is_err());
        assert!(rbf_weights_forward(&verts, &joints, &[0.1, 0.1, 0.1], 4).is_err());
    }

    #[test]
    fn rbf_gradient_matches_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let mut r3 = |s: f64| -> V3<f64> { std::array::from_fn(|_| rng.random_range(-s..s)) };
        let verts: Vec<V3<f64>> = (0..30).map(|_| r3(1.0)).collect();
        let joints: Vec<V3<f64>> = (0..6).map(|_| r3(1.0)).collect();
        let radii: Vec<f64> = (0..6).map(|i| 0.4 + 0.1 * i as f64).collect();
        let g: Vec<f64> = (0..90).map(|i| ((i * 7) as f64).sin()).collect();
        let tape = rbf_weights_forward(&verts, &joints, &radii, 3).unwrap();
        let grad = rbf_weights_backward(&verts, &joints, &radii, &tape, &g).unwrap();
        let loss = |joints: &[V3<f64>], radii: &[f64]| -> f64 {
            let t = rbf_weights_forward(&verts, joints, radii, 3).unwrap();
            assert_eq!(
                t.weights.indices, tape.weights.indices,
                "step changed a neighbour set"
            );
            t.weights.values.iter().zip(&g).map(|(a, b)| a * b).sum()
        };
        let mut x: Vec<f64> = radii.clone();
        joints.iter().for_each(|p| x.extend_from_slice(p));
        let numeric = numeric_gradient(
            &mut |x: &[f64]| {
                let j: Vec<V3<f64>> = (0..6)
                    .map(|n| [x[6 + 3 * n], x[7 + 3 * n], x[8 + 3 * n]])
                    .collect();
                loss(&j, &x[..6])
            },
            &x,
            1e-6,
        );
        let mut analytic = grad.radii.clone();
        grad.joints
            .iter()
            .for_each(|p| analytic.extend_from_slice(p));
        assert!(max_relative_error(&analytic, &numeric) < 1e-7);
    }
}
