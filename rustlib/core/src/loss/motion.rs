//! Motion regularisers, each a fused value-and-gradient:
//! temporal smoothness (RfM Eq. 8 second differences; MorphGS appendix Eq. 2
//! first differences), transformation L1 (MorphGS Eq. 4), ground
//! penetration and gravity (RfM Eq. 7-8, RfM's "y up" is Blender's z up) and
//! the self-crossing barrier (RfM Eq. 9).
//!
//! Values are unweighted: the caller multiplies by the paper's weights
//! (RfM Table S3, MorphGS's λ). Sums accumulate in f64. Where a term is not
//! differentiable (|0|, ||0||, ReLU at 0) the subgradient 0 is used.

// Index loops mirror the equations (matrix entries, frames x vertices).
#![allow(clippy::needless_range_loop)]

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::real::Real;
use crate::skel::rot::{norm, sub, V3};
use crate::skel::tree;

fn finite3<T: Real>(p: &[V3<T>]) -> Result<()> {
    match p.iter().position(|v| !v.iter().all(|x| x.is_finite())) {
        Some(i) => Err(Error::input(format!("point {i} is not finite"))),
        None => Ok(()),
    }
}

fn sign<T: Real>(x: T) -> T {
    if x > T::zero() {
        T::one()
    } else if x < T::zero() {
        -T::one()
    } else {
        T::zero()
    }
}

/// RfM Eq. 8 `L_smooth = ⟨‖d²v_i(t)/dt²‖⟩_{i,t}`: the mean over vertices
/// and interior frames `t = 1..F-2` of the norm of the central second
/// difference `v(t+1) − 2v(t) + v(t−1)` (unit frame spacing). `positions`
/// is frame-major (`t * vertex_count + i`). Returns the value and its
/// gradient with respect to every position. Needs at least 3 frames.
pub fn smooth_second_difference<T: Real>(
    positions: &[V3<T>],
    vertex_count: usize,
) -> Result<(T, Vec<V3<T>>)> {
    if vertex_count == 0
        || positions.len() % vertex_count != 0
        || positions.len() / vertex_count < 3
    {
        return Err(Error::input(format!(
            "second-difference smoothness needs at least 3 frames of {vertex_count} vertices; got {} positions",
            positions.len()
        )));
    }
    finite3(positions)?;
    let nf = positions.len() / vertex_count;
    let count = ((nf - 2) * vertex_count) as f64;
    let mut grad = vec![[T::zero(); 3]; positions.len()];
    // Parallel over vertices: each vertex's gradient entries are written by
    // one task only; the value is summed per vertex then in vertex order.
    let per_vertex: Vec<(f64, Vec<V3<T>>)> = (0..vertex_count)
        .into_par_iter()
        .map(|i| {
            let mut s = 0.0f64;
            let mut g = vec![[T::zero(); 3]; nf];
            for t in 1..nf - 1 {
                let a = [0, 1, 2].map(|c| {
                    positions[(t + 1) * vertex_count + i][c]
                        - T::of(2.0) * positions[t * vertex_count + i][c]
                        + positions[(t - 1) * vertex_count + i][c]
                });
                let n = norm(a);
                s += n.to64();
                if n > T::zero() {
                    let u = [0, 1, 2].map(|c| a[c] / n / T::of(count));
                    for c in 0..3 {
                        g[t + 1][c] += u[c];
                        g[t][c] -= T::of(2.0) * u[c];
                        g[t - 1][c] += u[c];
                    }
                }
            }
            (s, g)
        })
        .collect();
    let mut total = 0.0f64;
    for (i, (s, g)) in per_vertex.into_iter().enumerate() {
        total += s;
        for (t, gt) in g.into_iter().enumerate() {
            grad[t * vertex_count + i] = gt;
        }
    }
    Ok((T::of(total / count), grad))
}

/// MorphGS appendix Eq. 2 (without λ_smooth), summed over frames:
/// `Σ_{t≥1} ‖x^t − x^{t−1}‖₁`, where `params[t]` is frame `t`'s parameter
/// vector (the joints' axis-angles θ_j^t followed by the root translation
/// δ_root^t). Returns the value and the gradient for every frame's vector.
pub fn smooth_first_difference_l1<T: Real>(params: &[Vec<T>]) -> Result<(T, Vec<Vec<T>>)> {
    let d = params.first().map(|p| p.len()).unwrap_or(0);
    if params.len() < 2 || params.iter().any(|p| p.len() != d) {
        return Err(Error::input(
            "first-difference smoothness needs at least 2 frames of equal-length parameters",
        ));
    }
    if params.iter().flatten().any(|x| !x.is_finite()) {
        return Err(Error::input(
            "first-difference smoothness: a parameter is not finite",
        ));
    }
    let mut total = 0.0f64;
    let mut grad = vec![vec![T::zero(); d]; params.len()];
    for t in 1..params.len() {
        for c in 0..d {
            let diff = params[t][c] - params[t - 1][c];
            total += diff.abs().to64();
            let s = sign(diff);
            grad[t][c] += s;
            grad[t - 1][c] -= s;
        }
    }
    Ok((T::of(total), grad))
}

/// MorphGS Eq. 4 (without λ_trans) for one frame:
/// `(‖δ_root‖₁ + Σ_j |α_j|) / J` with `α_j = ‖θ_j‖` the rotation angle of
/// joint `j`'s axis-angle `θ_j` and `J` the joint count. Returns the value,
/// `dL/dθ_j` and `dL/dδ_root`.
pub fn transformation_l1<T: Real>(
    axis_angles: &[V3<T>],
    root_translation: V3<T>,
) -> Result<(T, Vec<V3<T>>, V3<T>)> {
    if axis_angles.is_empty() {
        return Err(Error::input("transformation L1 needs at least one joint"));
    }
    finite3(axis_angles)?;
    finite3(&[root_translation])?;
    let j = T::of(axis_angles.len() as f64);
    let mut total = root_translation.iter().map(|x| x.abs().to64()).sum::<f64>();
    let mut d_rot = Vec::with_capacity(axis_angles.len());
    for w in axis_angles {
        let a = norm(*w);
        total += a.to64();
        d_rot.push(if a > T::zero() {
            [w[0] / a / j, w[1] / a / j, w[2] / a / j]
        } else {
            [T::zero(); 3]
        });
    }
    let d_root = root_translation.map(|x| sign(x) / j);
    Ok((T::of(total) / j, d_rot, d_root))
}

/// RfM Eq. 7 `L_ground = (1/|V₋|) Σ_{v ∈ V₋} |v_z|` over the points below
/// the ground plane z = 0 (`V₋`, counted as a constant). 0 with zero
/// gradient when nothing is below. Returns value and gradient.
pub fn ground_penetration<T: Real>(points: &[V3<T>]) -> Result<(T, Vec<V3<T>>)> {
    finite3(points)?;
    let below = points.iter().filter(|p| p[2] < T::zero()).count();
    let mut grad = vec![[T::zero(); 3]; points.len()];
    if below == 0 {
        return Ok((T::zero(), grad));
    }
    let inv = 1.0 / below as f64;
    let mut total = 0.0f64;
    for (p, g) in points.iter().zip(grad.iter_mut()) {
        if p[2] < T::zero() {
            total -= p[2].to64();
            g[2] = T::of(-inv);
        }
    }
    Ok((T::of(total * inv), grad))
}

/// RfM Eq. 8 `L_gravity = (1/|V|) Σ_v v_z`. Returns value and gradient.
pub fn gravity<T: Real>(points: &[V3<T>]) -> Result<(T, Vec<V3<T>>)> {
    if points.is_empty() {
        return Err(Error::input("gravity term needs at least one point"));
    }
    finite3(points)?;
    let inv = 1.0 / points.len() as f64;
    let total: f64 = points.iter().map(|p| p[2].to64()).sum();
    let grad = points
        .iter()
        .map(|_| [T::zero(), T::zero(), T::of(inv)])
        .collect();
    Ok((T::of(total * inv), grad))
}

/// The self-crossing barrier of RfM Eq. 9 for a fixed (dense) skeleton.
///
/// `L = Σ_{(m,n): d_T(m,n) ≥ d_min} ReLU(q_n − ‖p_m − p_n‖)` over ordered
/// pairs, where `q_n` is node `n`'s distance to the nearest canonical
/// vertex and `d_T` the tree distance (RfM uses `d_min = 10`). The paper
/// gives only the per-pair penalty; we sum over pairs (per frame).
#[derive(Debug, Clone)]
pub struct CrossingBarrier<T> {
    /// `q_n`.
    pub radii: Vec<T>,
    /// Ordered pairs `(m, n)` far enough apart on the tree.
    pub pairs: Vec<(u32, u32)>,
}

/// RfM's tree-distance threshold for Eq. 9.
pub const CROSSING_MIN_TREE_DISTANCE: usize = 10;

impl<T: Real> CrossingBarrier<T> {
    /// Builds the barrier: `q_n` by brute force over the canonical vertices
    /// (parallel over nodes), pairs from all-pairs tree distances. Nodes in
    /// different trees of a forest count as infinitely far apart.
    pub fn new(
        parents: &[Option<usize>],
        canonical_nodes: &[V3<T>],
        canonical_vertices: &[V3<T>],
        min_tree_distance: usize,
    ) -> Result<Self> {
        tree::validate_parents(parents)?;
        if parents.len() != canonical_nodes.len() || canonical_vertices.is_empty() {
            return Err(Error::input(format!(
                "crossing barrier: {} parents, {} nodes and {} vertices; need one node per parent entry and a non-empty mesh",
                parents.len(),
                canonical_nodes.len(),
                canonical_vertices.len()
            )));
        }
        finite3(canonical_nodes)?;
        finite3(canonical_vertices)?;
        let radii = canonical_nodes
            .par_iter()
            .map(|&p| {
                canonical_vertices
                    .iter()
                    .map(|&v| norm(sub(v, p)))
                    .fold(T::infinity(), |a, b| a.min(b))
            })
            .collect();
        let dist = tree::tree_distance_matrix(parents);
        let mut pairs = Vec::new();
        for (m, row) in dist.iter().enumerate() {
            for (n, &d) in row.iter().enumerate() {
                if m != n && d >= min_tree_distance {
                    pairs.push((m as u32, n as u32));
                }
            }
        }
        Ok(Self { radii, pairs })
    }

    /// Value and gradient for one frame's node positions.
    pub fn value_and_grad(&self, nodes: &[V3<T>]) -> Result<(T, Vec<V3<T>>)> {
        if nodes.len() != self.radii.len() {
            return Err(Error::input(format!(
                "crossing barrier built for {} nodes, got {}",
                self.radii.len(),
                nodes.len()
            )));
        }
        finite3(nodes)?;
        let mut total = 0.0f64;
        let mut grad = vec![[T::zero(); 3]; nodes.len()];
        for &(m, n) in &self.pairs {
            let (m, n) = (m as usize, n as usize);
            let d = sub(nodes[m], nodes[n]);
            let len = norm(d);
            let gap = self.radii[n] - len;
            if gap > T::zero() {
                total += gap.to64();
                if len > T::zero() {
                    for c in 0..3 {
                        let u = d[c] / len;
                        grad[m][c] -= u;
                        grad[n][c] += u;
                    }
                }
            }
        }
        Ok((T::of(total), grad))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn pts(x: &[f64]) -> Vec<V3<f64>> {
        x.chunks(3).map(|c| [c[0], c[1], c[2]]).collect()
    }
    fn flat(p: &[V3<f64>]) -> Vec<f64> {
        p.iter().flatten().copied().collect()
    }

    #[test]
    fn smoothness_gradients_and_values() {
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        let x: Vec<f64> = (0..5 * 4 * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let (v, g) = smooth_second_difference(&pts(&x), 4).unwrap();
        let num = numeric_gradient(
            &mut |x: &[f64]| smooth_second_difference(&pts(x), 4).unwrap().0,
            &x,
            1e-6,
        );
        assert!(max_relative_error(&flat(&g), &num) < 1e-7 && v > 0.0);
        // Constant velocity has zero acceleration.
        let lin: Vec<V3<f64>> = (0..4).map(|t| [t as f64 * 0.3, 1.0, -(t as f64)]).collect();
        assert!(smooth_second_difference(&lin, 1).unwrap().0.abs() < 1e-12);
        assert!(smooth_second_difference(&lin[..2], 1).is_err());

        let params: Vec<Vec<f64>> = (0..4)
            .map(|_| (0..5).map(|_| rng.random_range(-1.0..1.0)).collect())
            .collect();
        let (v1, g1) = smooth_first_difference_l1(&params).unwrap();
        let xf: Vec<f64> = params.iter().flatten().copied().collect();
        let num = numeric_gradient(
            &mut |x: &[f64]| {
                smooth_first_difference_l1(&x.chunks(5).map(|c| c.to_vec()).collect::<Vec<_>>())
                    .unwrap()
                    .0
            },
            &xf,
            1e-7,
        );
        assert!(max_relative_error(&g1.concat(), &num) < 1e-6 && v1 > 0.0);
    }

    #[test]
    fn transformation_ground_gravity_gradients() {
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let x: Vec<f64> = (0..12).map(|_| rng.random_range(-1.0..1.0)).collect();
        let f = |x: &[f64]| transformation_l1(&pts(&x[..9]), [x[9], x[10], x[11]]).unwrap();
        let (v, dr, dt) = f(&x);
        let mut a = flat(&dr);
        a.extend_from_slice(&dt);
        let num = numeric_gradient(&mut |x: &[f64]| f(x).0, &x, 1e-7);
        assert!(max_relative_error(&a, &num) < 1e-6);
        let angles: f64 = pts(&x[..9]).iter().map(|w| norm(*w)).sum();
        assert!((v - (angles + x[9].abs() + x[10].abs() + x[11].abs()) / 3.0).abs() < 1e-12);

        let p = pts(&x);
        let (vg, gg) = ground_penetration(&p).unwrap();
        let below: Vec<f64> = p.iter().filter(|q| q[2] < 0.0).map(|q| -q[2]).collect();
        assert!((vg - below.iter().sum::<f64>() / below.len() as f64).abs() < 1e-12);
        let num = numeric_gradient(
            &mut |x: &[f64]| ground_penetration(&pts(x)).unwrap().0,
            &x,
            1e-7,
        );
        assert!(max_relative_error(&flat(&gg), &num) < 1e-6);
        assert_eq!(ground_penetration(&[[0.0, 0.0, 1.0f64]]).unwrap().0, 0.0);
        let (vz, gz) = gravity(&p).unwrap();
        let num = numeric_gradient(&mut |x: &[f64]| gravity(&pts(x)).unwrap().0, &x, 1e-7);
        assert!(max_relative_error(&flat(&gz), &num) < 1e-8);
        assert!((vz - p.iter().map(|q| q[2]).sum::<f64>() / 4.0).abs() < 1e-12);
    }

    #[test]
    fn crossing_barrier_only_between_far_tree_nodes() {
        // A 12-node chain folded so node 11 sits near node 0.
        let parents: Vec<Option<usize>> = (0..12)
            .map(|i| if i == 0 { None } else { Some(i - 1) })
            .collect();
        let nodes: Vec<V3<f64>> = (0..12).map(|i| [i as f64 * 0.1, 0.0, 0.0]).collect();
        // Canonical surface: a tube of radius 0.05 around the chain.
        let verts: Vec<V3<f64>> = (0..12).map(|i| [i as f64 * 0.1, 0.05, 0.0]).collect();
        let b = CrossingBarrier::new(&parents, &nodes, &verts, CROSSING_MIN_TREE_DISTANCE).unwrap();
        assert!(b.radii.iter().all(|q| (q - 0.05).abs() < 1e-12));
        assert_eq!(b.pairs.len(), 6); // (0,10), (0,11), (1,11) and reversed.
        assert_eq!(b.value_and_grad(&nodes).unwrap().0, 0.0);
        let mut folded = nodes.clone();
        folded[11] = [0.02, 0.01, 0.0];
        folded[10] = [0.3, 0.2, 0.1];
        let (v, g) = b.value_and_grad(&folded).unwrap();
        assert!(v > 0.0);
        let x = flat(&folded);
        let num = numeric_gradient(
            &mut |x: &[f64]| b.value_and_grad(&pts(x)).unwrap().0,
            &x,
            1e-7,
        );
        assert!(max_relative_error(&flat(&g), &num) < 1e-6);
    }
}
