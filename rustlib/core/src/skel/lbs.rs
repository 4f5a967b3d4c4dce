//! Linear blend skinning with the root transform factored out (SFG Eq. 8),
//! on sparse top-K weights, batched over frames, with a hand-written
//! backward to the skinning matrices, the root transforms, the weights and
//! the rest vertices.
//!
//! `LBS(v) = T₀ Σ_k w_k M_{j_k} v`, where `M_j = T'_j B_j⁻¹` are the
//! root-space skinning matrices of [`super::fk`] and `T₀` the per-frame root
//! transform. The fast kernel runs in parallel over fixed vertex chunks
//! (sized from the vertex count only) and reduces the per-chunk partial
//! gradients in chunk order in f64, so results are bit-identical on any
//! number of threads. [`lbs_forward_reference`] / [`lbs_backward_reference`]
//! are its serial, literal twins.

// Index loops mirror the equations (matrix entries, frames x vertices).
#![allow(clippy::needless_range_loop)]

use rayon::prelude::*;

use super::fk::PoseTape;
use super::rot::{v3_zero, Affine, V3};
use crate::error::{Error, Result};
use crate::real::Real;

/// Default number of influences per vertex.
pub const DEFAULT_INFLUENCES: usize = 4;

/// Skin weights stored as `k` (bone index, weight) pairs per vertex,
/// row-major: entry `v * k + i`. Rows with fewer real influences are padded
/// with weight 0 on bone 0.
///
/// Invariants (checked by [`SparseWeights::new`]): `k >= 1`, arrays of
/// `vertex_count * k`, indices `< bone_count`, weights finite and `>= 0`,
/// every row summing to a positive value.
#[derive(Debug, Clone, PartialEq)]
pub struct SparseWeights<T> {
    pub k: usize,
    pub bone_count: usize,
    pub indices: Vec<u32>,
    pub values: Vec<T>,
}

impl<T: Real> SparseWeights<T> {
    /// Validates sparse weights as given (not renormalised; see
    /// [`SparseWeights::normalised`]).
    pub fn new(k: usize, bone_count: usize, indices: Vec<u32>, values: Vec<T>) -> Result<Self> {
        if k == 0 {
            return Err(Error::input(
                "sparse weights need at least one influence per vertex (k >= 1)",
            ));
        }
        if indices.len() != values.len() || indices.len() % k != 0 || indices.is_empty() {
            return Err(Error::input(format!(
                "sparse weights: {} indices and {} values do not form rows of k = {k}",
                indices.len(),
                values.len()
            )));
        }
        if let Some(i) = indices.iter().position(|&j| j as usize >= bone_count) {
            return Err(Error::input(format!(
                "vertex {} has influence bone {} but the skeleton has {bone_count} bones",
                i / k,
                indices[i]
            )));
        }
        if let Some(i) = values.iter().position(|w| !w.is_finite() || *w < T::zero()) {
            return Err(Error::input(format!(
                "vertex {} has weight {:?}; weights must be finite and non-negative",
                i / k,
                values[i]
            )));
        }
        if let Some(v) = values
            .chunks(k)
            .position(|row| row.iter().fold(T::zero(), |a, &b| a + b) <= T::zero())
        {
            return Err(Error::input(format!(
                "vertex {v} has no influence (its weights sum to 0); give every vertex at least one bone"
            )));
        }
        Ok(Self {
            k,
            bone_count,
            indices,
            values,
        })
    }

    /// Top-`k` of dense weights (`dense[v * bone_count + j]`), renormalised
    /// to sum to one; ties go to the lower bone index.
    pub fn from_dense(dense: &[T], bone_count: usize, k: usize) -> Result<Self> {
        if bone_count == 0 || dense.is_empty() || dense.len() % bone_count != 0 {
            return Err(Error::input(format!(
                "dense weights of length {} are not rows of {bone_count} bones",
                dense.len()
            )));
        }
        let k_eff = k.min(bone_count).max(1);
        let n = dense.len() / bone_count;
        let mut indices = Vec::with_capacity(n * k);
        let mut values = Vec::with_capacity(n * k);
        let mut order: Vec<usize> = Vec::with_capacity(bone_count);
        for row in dense.chunks(bone_count) {
            order.clear();
            order.extend(0..bone_count);
            // Stable sort, descending weight: ties keep the lower index.
            order.sort_by(|&a, &b| {
                row[b]
                    .partial_cmp(&row[a])
                    .unwrap_or(std::cmp::Ordering::Equal)
            });
            for i in 0..k {
                if i < k_eff {
                    indices.push(order[i] as u32);
                    values.push(row[order[i]]);
                } else {
                    indices.push(0);
                    values.push(T::zero());
                }
            }
        }
        Ok(Self::new(k, bone_count, indices, values)?.normalised())
    }

    /// Every row divided by its sum (rows sum to one).
    pub fn normalised(mut self) -> Self {
        for row in self.values.chunks_mut(self.k) {
            let s = row.iter().fold(T::zero(), |a, &b| a + b);
            if s > T::zero() {
                row.iter_mut().for_each(|w| *w = *w / s);
            }
        }
        self
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.indices.len() / self.k
    }

    /// Dense `vertex_count x bone_count` copy (row-major).
    pub fn to_dense(&self) -> Vec<T> {
        let mut d = vec![T::zero(); self.vertex_count() * self.bone_count];
        for (v, (idx, val)) in self
            .indices
            .chunks(self.k)
            .zip(self.values.chunks(self.k))
            .enumerate()
        {
            for (&j, &w) in idx.iter().zip(val) {
                d[v * self.bone_count + j as usize] += w;
            }
        }
        d
    }

    /// Converts the scalar type.
    pub fn cast<U: Real>(&self) -> SparseWeights<U> {
        SparseWeights {
            k: self.k,
            bone_count: self.bone_count,
            indices: self.indices.clone(),
            values: self.values.iter().map(|w| U::of(w.to64())).collect(),
        }
    }
}

/// Backward of [`SparseWeights::normalised`] for one set of raw weights:
/// given raw `a` and `dL/dw` with `w = a / Σa` per row, returns `dL/da =
/// (dL/dw − Σ_k w_k dL/dw_k) / Σa`.
pub fn normalise_backward<T: Real>(raw: &SparseWeights<T>, d_normalised: &[T]) -> Vec<T> {
    let k = raw.k;
    let mut out = vec![T::zero(); raw.values.len()];
    for ((row, drow), orow) in raw
        .values
        .chunks(k)
        .zip(d_normalised.chunks(k))
        .zip(out.chunks_mut(k))
    {
        let s = row.iter().fold(T::zero(), |a, &b| a + b);
        let wd = row
            .iter()
            .zip(drow)
            .fold(T::zero(), |acc, (&a, &d)| acc + a / s * d);
        for ((o, &d), _) in orow.iter_mut().zip(drow).zip(row) {
            *o = (d - wd) / s;
        }
    }
    out
}

/// The inputs of a batched LBS evaluation over `F` frames.
#[derive(Debug, Clone, Copy)]
pub struct LbsInput<'a, T> {
    /// Rest (bind) vertices `v`, in armature space.
    pub rest: &'a [V3<T>],
    pub weights: &'a SparseWeights<T>,
    /// Root-space skinning matrices `M_{f,j}`, frame-major (`f * J + j`).
    pub skinning: &'a [Affine<T>],
    /// `T₀` per frame.
    pub world_from_root: &'a [Affine<T>],
}

/// Gradients of a loss with respect to every [`LbsInput`] array.
#[derive(Debug, Clone, PartialEq)]
pub struct LbsGrad<T> {
    pub skinning: Vec<Affine<T>>,
    pub world_from_root: Vec<Affine<T>>,
    /// Same layout as `SparseWeights::values`.
    pub weights: Vec<T>,
    pub rest: Vec<V3<T>>,
}

impl<'a, T: Real> LbsInput<'a, T> {
    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.world_from_root.len()
    }

    fn validate(&self) -> Result<()> {
        let n = self.rest.len();
        let j = self.weights.bone_count;
        if n == 0 {
            return Err(Error::input("LBS needs at least one vertex"));
        }
        if self.weights.vertex_count() != n {
            return Err(Error::input(format!(
                "{n} rest vertices but weights for {} vertices",
                self.weights.vertex_count()
            )));
        }
        if self.world_from_root.is_empty() || self.skinning.len() != self.frames() * j {
            return Err(Error::input(format!(
                "LBS needs frames x bones = {} x {j} skinning matrices, got {}",
                self.frames(),
                self.skinning.len()
            )));
        }
        if let Some(v) = self
            .rest
            .iter()
            .position(|p| !p.iter().all(|x| x.is_finite()))
        {
            return Err(Error::input(format!("rest vertex {v} is not finite")));
        }
        Ok(())
    }
}

/// Chunk size from the vertex count alone (at most 16 chunks, at least 1024
/// vertices each), so the reduction order never depends on threads.
fn chunk_size(n: usize) -> usize {
    n.div_ceil(16).max(1024)
}

/// LBS forward (SFG Eq. 8): `out[f * N + v] = T₀_f Σ_k w_vk M_{f, j_vk} v`.
/// The fast path folds `R₀_f` (not `t₀_f`, which would be scaled by the
/// weight sum) into each frame's matrices first and adds `t₀_f` after.
pub fn lbs_forward<T: Real>(input: &LbsInput<T>) -> Result<Vec<V3<T>>> {
    input.validate()?;
    let n = input.rest.len();
    let nb = input.weights.bone_count;
    let k = input.weights.k;
    let world_from_bind: Vec<Affine<T>> = (0..input.frames())
        .flat_map(|f| {
            let r0 = Affine {
                m: input.world_from_root[f].m,
                t: v3_zero(),
            };
            input.skinning[f * nb..(f + 1) * nb]
                .iter()
                .map(move |m| r0.compose(m))
        })
        .collect();
    let chunk = chunk_size(n);
    let mut out = vec![v3_zero::<T>(); n * input.frames()];
    out.par_chunks_mut(n)
        .enumerate()
        .for_each(|(f, frame_out)| {
            let mats = &world_from_bind[f * nb..(f + 1) * nb];
            let t0 = input.world_from_root[f].t;
            frame_out
                .par_chunks_mut(chunk)
                .enumerate()
                .for_each(|(c, block)| {
                    let v0 = c * chunk;
                    for (i, o) in block.iter_mut().enumerate() {
                        let v = v0 + i;
                        let p = input.rest[v];
                        let idx = &input.weights.indices[v * k..(v + 1) * k];
                        let wts = &input.weights.values[v * k..(v + 1) * k];
                        let mut acc = t0;
                        for (&j, &w) in idx.iter().zip(wts) {
                            let q = mats[j as usize].apply(p);
                            acc = [acc[0] + w * q[0], acc[1] + w * q[1], acc[2] + w * q[2]];
                        }
                        *o = acc;
                    }
                });
        });
    Ok(out)
}

/// One chunk's share of the backward.
struct ChunkGrad<T> {
    weights: Vec<T>,
    rest: Vec<V3<T>>,
    /// `F * J` partial skinning gradients, 12 f64 each (m row-major, then t).
    skinning: Vec<[f64; 12]>,
    root: Vec<[f64; 12]>,
}

fn add12(acc: &mut [f64; 12], g: V3<f64>, x: V3<f64>) {
    for r in 0..3 {
        acc[3 * r] += g[r] * x[0];
        acc[3 * r + 1] += g[r] * x[1];
        acc[3 * r + 2] += g[r] * x[2];
        acc[9 + r] += g[r];
    }
}

/// `acc += g [x; 1]ᵀ` in the 12-entry layout of [`add12`].
#[inline]
fn outer_acc<T: Real>(acc: &mut [T; 12], g: V3<T>, x: V3<T>) {
    for r in 0..3 {
        acc[3 * r] += g[r] * x[0];
        acc[3 * r + 1] += g[r] * x[1];
        acc[3 * r + 2] += g[r] * x[2];
        acc[9 + r] += g[r];
    }
}

fn affine_of12<T: Real>(a: &[f64; 12]) -> Affine<T> {
    Affine {
        m: std::array::from_fn(|r| std::array::from_fn(|c| T::of(a[3 * r + c]))),
        t: std::array::from_fn(|r| T::of(a[9 + r])),
    }
}

fn to64<T: Real>(v: V3<T>) -> V3<f64> {
    [v[0].to64(), v[1].to64(), v[2].to64()]
}

/// LBS backward: from `d_out` (`dL/d out[f * N + v]`) to every input's
/// gradient. With `u = Σ_k w_k M_k v` and `g = dL/d out`:
/// `dT₀ = Σ_v g [u; 1]ᵀ`, `du = R₀ᵀ g`, `dM_k += w_k du [v; 1]ᵀ`,
/// `dw_k = du · M_k v`, `dv = Σ_k w_k M_kᵀ du` (summed over frames).
pub fn lbs_backward<T: Real>(input: &LbsInput<T>, d_out: &[V3<T>]) -> Result<LbsGrad<T>> {
    input.validate()?;
    let n = input.rest.len();
    let nf = input.frames();
    let nb = input.weights.bone_count;
    let k = input.weights.k;
    if d_out.len() != n * nf {
        return Err(Error::input(format!(
            "LBS backward needs frames x vertices = {nf} x {n} output gradients, got {}",
            d_out.len()
        )));
    }
    let chunk = chunk_size(n);
    let n_chunks = n.div_ceil(chunk);
    let parts: Vec<ChunkGrad<T>> = (0..n_chunks)
        .into_par_iter()
        .map(|c| {
            let v0 = c * chunk;
            let v1 = (v0 + chunk).min(n);
            let len = v1 - v0;
            let mut part = ChunkGrad {
                weights: vec![T::zero(); len * k],
                rest: vec![v3_zero(); len],
                skinning: vec![[0.0; 12]; nf * nb],
                root: vec![[0.0; 12]; nf],
            };
            // Frame-outer order keeps one frame's bone accumulators in L1;
            // they sum at most BLOCK vertices in T before flushing to f64.
            const BLOCK: usize = 256;
            let mut acc: Vec<[T; 12]> = vec![[T::zero(); 12]; nb];
            let mut mv_k: Vec<V3<T>> = vec![v3_zero(); k];
            for f in 0..nf {
                let t0 = &input.world_from_root[f];
                let mats = &input.skinning[f * nb..(f + 1) * nb];
                let mut b0 = v0;
                while b0 < v1 {
                    let b1 = (b0 + BLOCK).min(v1);
                    acc.iter_mut().for_each(|a| *a = [T::zero(); 12]);
                    let mut acc_root = [T::zero(); 12];
                    for v in b0..b1 {
                        let p = input.rest[v];
                        let lv = v - v0;
                        let idx = &input.weights.indices[v * k..(v + 1) * k];
                        let wts = &input.weights.values[v * k..(v + 1) * k];
                        let g = d_out[f * n + v];
                        let mut u = v3_zero::<T>();
                        for i in 0..k {
                            let q = mats[idx[i] as usize].apply(p);
                            mv_k[i] = q;
                            u = [
                                u[0] + wts[i] * q[0],
                                u[1] + wts[i] * q[1],
                                u[2] + wts[i] * q[2],
                            ];
                        }
                        outer_acc(&mut acc_root, g, u);
                        let du = super::rot::mtv(&t0.m, g);
                        let mut dp = part.rest[lv];
                        for i in 0..k {
                            let j = idx[i] as usize;
                            let w = wts[i];
                            part.weights[lv * k + i] += super::rot::dot(du, mv_k[i]);
                            let wdu = [w * du[0], w * du[1], w * du[2]];
                            let back = super::rot::mtv(&mats[j].m, wdu);
                            dp = [dp[0] + back[0], dp[1] + back[1], dp[2] + back[2]];
                            outer_acc(&mut acc[j], wdu, p);
                        }
                        part.rest[lv] = dp;
                    }
                    for (dst, src) in part.skinning[f * nb..(f + 1) * nb].iter_mut().zip(&acc) {
                        for (d, s) in dst.iter_mut().zip(src) {
                            *d += s.to64();
                        }
                    }
                    for (d, s) in part.root[f].iter_mut().zip(&acc_root) {
                        *d += s.to64();
                    }
                    b0 = b1;
                }
            }
            part
        })
        .collect();
    let reduce =
        |pick: &(dyn Fn(&ChunkGrad<T>) -> &Vec<[f64; 12]> + Sync), len: usize| -> Vec<Affine<T>> {
            (0..len)
                .into_par_iter()
                .map(|i| {
                    let mut acc = [0.0f64; 12];
                    for part in &parts {
                        let x = &pick(part)[i];
                        for (a, b) in acc.iter_mut().zip(x) {
                            *a += b;
                        }
                    }
                    affine_of12(&acc)
                })
                .collect()
        };
    let skinning = reduce(&|p| &p.skinning, nf * nb);
    let world_from_root = reduce(&|p| &p.root, nf);
    let mut weights = Vec::with_capacity(n * k);
    let mut rest = Vec::with_capacity(n);
    for part in &parts {
        weights.extend_from_slice(&part.weights);
        rest.extend_from_slice(&part.rest);
    }
    Ok(LbsGrad {
        skinning,
        world_from_root,
        weights,
        rest,
    })
}

/// Serial literal twin of [`lbs_forward`]: blends `M_j v` with the weights,
/// then applies `T₀` (the factored form of SFG Eq. 8), all in f64.
pub fn lbs_forward_reference<T: Real>(input: &LbsInput<T>) -> Result<Vec<V3<T>>> {
    input.validate()?;
    let n = input.rest.len();
    let nb = input.weights.bone_count;
    let k = input.weights.k;
    let mut out = Vec::with_capacity(n * input.frames());
    for f in 0..input.frames() {
        let t0: Affine<f64> = input.world_from_root[f].cast();
        for v in 0..n {
            let p = to64(input.rest[v]);
            let mut u = [0.0f64; 3];
            for i in 0..k {
                let m: Affine<f64> =
                    input.skinning[f * nb + input.weights.indices[v * k + i] as usize].cast();
                let w = input.weights.values[v * k + i].to64();
                let q = m.apply(p);
                for r in 0..3 {
                    u[r] += w * q[r];
                }
            }
            let o = t0.apply(u);
            out.push([T::of(o[0]), T::of(o[1]), T::of(o[2])]);
        }
    }
    Ok(out)
}

/// Serial literal twin of [`lbs_backward`], in f64, summing in vertex order.
pub fn lbs_backward_reference<T: Real>(input: &LbsInput<T>, d_out: &[V3<T>]) -> Result<LbsGrad<T>> {
    input.validate()?;
    let n = input.rest.len();
    let nf = input.frames();
    let nb = input.weights.bone_count;
    let k = input.weights.k;
    if d_out.len() != n * nf {
        return Err(Error::input(
            "LBS backward: output gradient has the wrong length",
        ));
    }
    let mut d_skin = vec![[0.0f64; 12]; nf * nb];
    let mut d_root = vec![[0.0f64; 12]; nf];
    let mut d_w = vec![0.0f64; n * k];
    let mut d_rest = vec![[0.0f64; 3]; n];
    for f in 0..nf {
        let t0: Affine<f64> = input.world_from_root[f].cast();
        for v in 0..n {
            let p = to64(input.rest[v]);
            let g = to64(d_out[f * n + v]);
            let mut u = [0.0f64; 3];
            let du = super::rot::mtv(&t0.m, g);
            for i in 0..k {
                let j = input.weights.indices[v * k + i] as usize;
                let m: Affine<f64> = input.skinning[f * nb + j].cast();
                let w = input.weights.values[v * k + i].to64();
                let q = m.apply(p);
                for r in 0..3 {
                    u[r] += w * q[r];
                }
                d_w[v * k + i] += super::rot::dot(du, q);
                let back = super::rot::mtv(&m.m, super::rot::scale(du, w));
                for r in 0..3 {
                    d_rest[v][r] += back[r];
                }
                add12(&mut d_skin[f * nb + j], super::rot::scale(du, w), p);
            }
            add12(&mut d_root[f], g, u);
        }
    }
    Ok(LbsGrad {
        skinning: d_skin.iter().map(affine_of12).collect(),
        world_from_root: d_root.iter().map(affine_of12).collect(),
        weights: d_w.iter().map(|&x| T::of(x)).collect(),
        rest: d_rest
            .iter()
            .map(|r| [T::of(r[0]), T::of(r[1]), T::of(r[2])])
            .collect(),
    })
}

/// Stacks posed frames into the `(skinning, world_from_root)` arrays of
/// [`LbsInput`] (frame-major).
pub fn stack_frames<T: Real>(tapes: &[PoseTape<T>]) -> (Vec<Affine<T>>, Vec<Affine<T>>) {
    let skinning = tapes
        .iter()
        .flat_map(|t| t.fk.skinning.iter().copied())
        .collect();
    let roots = tapes.iter().map(|t| t.world_from_root).collect();
    (skinning, roots)
}

#[cfg(test)]
mod tests {
    use super::super::fk::{
        clip_forward, pose_backward, skinning_grad_to_bone_grad, tests::random_skeleton, FkRig,
        Pose, Rotations,
    };
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn rand_affine(rng: &mut ChaCha8Rng) -> Affine<f64> {
        Affine {
            m: std::array::from_fn(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0))),
            t: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
        }
    }

    struct Case {
        rest: Vec<V3<f64>>,
        weights: SparseWeights<f64>,
        skinning: Vec<Affine<f64>>,
        roots: Vec<Affine<f64>>,
    }

    fn case(seed: u64, n: usize, nb: usize, nf: usize, k: usize) -> Case {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let rest = (0..n)
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
            .collect();
        let dense: Vec<f64> = (0..n * nb)
            .map(|_| rng.random_range(0.0..1.0f64).powi(3))
            .collect();
        let weights = SparseWeights::from_dense(&dense, nb, k).unwrap();
        let skinning = (0..nf * nb).map(|_| rand_affine(&mut rng)).collect();
        let roots = (0..nf).map(|_| rand_affine(&mut rng)).collect();
        Case {
            rest,
            weights,
            skinning,
            roots,
        }
    }

    impl Case {
        fn input(&self) -> LbsInput<'_, f64> {
            LbsInput {
                rest: &self.rest,
                weights: &self.weights,
                skinning: &self.skinning,
                world_from_root: &self.roots,
            }
        }
    }

    #[test]
    fn top_k_weights_sum_to_one_and_keep_the_largest() {
        let dense: Vec<f64> = vec![0.1, 0.5, 0.2, 0.2, 0.0, 0.0, 3.0, 1.0];
        let w = SparseWeights::from_dense(&dense, 4, 2).unwrap();
        assert_eq!(w.indices, vec![1, 2, 2, 3]);
        assert!((w.values[0] - 0.5 / 0.7).abs() < 1e-12);
        for row in w.values.chunks(2) {
            assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
        // k larger than the bone count pads with zero weights.
        let w = SparseWeights::from_dense(&dense, 4, 6).unwrap();
        assert_eq!(w.values.len(), 12);
        assert!((w.values[..6].iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(SparseWeights::<f64>::new(1, 2, vec![2], vec![1.0]).is_err());
        assert!(SparseWeights::<f64>::new(1, 2, vec![0], vec![0.0]).is_err());
        assert!(SparseWeights::<f64>::new(1, 2, vec![0], vec![f64::NAN]).is_err());
    }

    #[test]
    fn normalise_backward_matches_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let raw = SparseWeights::new(
            3,
            5,
            vec![0, 1, 2, 3, 4, 0],
            (0..6).map(|_| rng.random_range(0.1..1.0)).collect(),
        )
        .unwrap();
        let g: Vec<f64> = (0..6).map(|_| rng.random_range(-1.0..1.0)).collect();
        let analytic = normalise_backward(&raw, &g);
        let numeric = numeric_gradient(
            &mut |x: &[f64]| {
                let w = SparseWeights {
                    values: x.to_vec(),
                    ..raw.clone()
                }
                .normalised();
                w.values.iter().zip(&g).map(|(a, b)| a * b).sum()
            },
            &raw.values,
            1e-6,
        );
        assert!(max_relative_error(&analytic, &numeric) < 1e-8);
    }

    #[test]
    fn identity_transforms_give_the_rest_mesh() {
        let mut c = case(1, 50, 6, 3, 4);
        c.skinning.iter_mut().for_each(|m| *m = Affine::identity());
        c.roots.iter_mut().for_each(|m| *m = Affine::identity());
        let out = lbs_forward(&c.input()).unwrap();
        for f in 0..3 {
            for v in 0..50 {
                for r in 0..3 {
                    assert!((out[f * 50 + v][r] - c.rest[v][r]).abs() < 1e-14);
                }
            }
        }
    }

    #[test]
    fn fast_equals_reference_and_root_factoring_equals_unfactored_form() {
        let c = case(2, 2500, 7, 3, 4);
        let fast = lbs_forward(&c.input()).unwrap();
        let slow = lbs_forward_reference(&c.input()).unwrap();
        // Unfactored: T₀ folded into every bone matrix, identity root.
        let folded: Vec<Affine<f64>> = (0..3)
            .flat_map(|f| (0..7).map(move |j| (f, j)))
            .map(|(f, j)| c.roots[f].compose(&c.skinning[f * 7 + j]))
            .collect();
        let ids = vec![Affine::identity(); 3];
        let unfactored = lbs_forward_reference(&LbsInput {
            skinning: &folded,
            world_from_root: &ids,
            ..c.input()
        })
        .unwrap();
        for ((a, b), u) in fast.iter().zip(&slow).zip(&unfactored) {
            for r in 0..3 {
                assert!((a[r] - b[r]).abs() < 1e-12 && (b[r] - u[r]).abs() < 1e-12);
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let g: Vec<V3<f64>> = (0..fast.len())
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
            .collect();
        let gf = lbs_backward(&c.input(), &g).unwrap();
        let gs = lbs_backward_reference(&c.input(), &g).unwrap();
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()));
        for (a, b) in gf
            .skinning
            .iter()
            .zip(&gs.skinning)
            .chain(gf.world_from_root.iter().zip(&gs.world_from_root))
        {
            for r in 0..3 {
                assert!(close(a.t[r], b.t[r]));
                for cc in 0..3 {
                    assert!(close(a.m[r][cc], b.m[r][cc]));
                }
            }
        }
        assert!(gf
            .weights
            .iter()
            .zip(&gs.weights)
            .all(|(a, b)| close(*a, *b)));
        assert!(gf
            .rest
            .iter()
            .zip(&gs.rest)
            .all(|(a, b)| (0..3).all(|r| close(a[r], b[r]))));
    }

    #[test]
    fn lbs_gradient_matches_central_differences() {
        let c = case(4, 6, 4, 2, 3);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let g: Vec<V3<f64>> = (0..12)
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
            .collect();
        let grad = lbs_backward(&c.input(), &g).unwrap();
        let loss = |c: &Case| -> f64 {
            let out = lbs_forward(&c.input()).unwrap();
            out.iter()
                .zip(&g)
                .map(|(o, g)| super::super::rot::dot(*o, *g))
                .sum()
        };
        let pack = |c: &Case| -> Vec<f64> {
            let mut x = Vec::new();
            for a in c.skinning.iter().chain(&c.roots) {
                a.m.iter().for_each(|r| x.extend_from_slice(r));
                x.extend_from_slice(&a.t);
            }
            x.extend_from_slice(&c.weights.values);
            c.rest.iter().for_each(|r| x.extend_from_slice(r));
            x
        };
        let unpack = |x: &[f64]| -> Case {
            let mut it = x.iter().copied();
            let read_affine = |it: &mut dyn Iterator<Item = f64>| {
                let mut a = Affine::<f64>::zero();
                for r in 0..3 {
                    for cc in 0..3 {
                        a.m[r][cc] = it.next().unwrap();
                    }
                }
                for r in 0..3 {
                    a.t[r] = it.next().unwrap();
                }
                a
            };
            let skinning = (0..8).map(|_| read_affine(&mut it)).collect();
            let roots = (0..2).map(|_| read_affine(&mut it)).collect();
            let values = (0..18).map(|_| it.next().unwrap()).collect();
            let rest = (0..6)
                .map(|_| [it.next().unwrap(), it.next().unwrap(), it.next().unwrap()])
                .collect();
            Case {
                rest,
                weights: SparseWeights {
                    values,
                    ..c.weights.clone()
                },
                skinning,
                roots,
            }
        };
        let analytic = pack(&Case {
            rest: grad.rest.clone(),
            weights: SparseWeights {
                values: grad.weights.clone(),
                ..c.weights.clone()
            },
            skinning: grad.skinning.clone(),
            roots: grad.world_from_root.clone(),
        });
        let numeric = numeric_gradient(&mut |x: &[f64]| loss(&unpack(x)), &pack(&c), 1e-6);
        assert!(max_relative_error(&analytic, &numeric) < 1e-7);
    }

    #[test]
    fn lbs_is_bit_identical_across_thread_counts() {
        let c = case(6, 5000, 9, 4, 4);
        let w32 = c.weights.cast::<f32>();
        let rest: Vec<V3<f32>> = c
            .rest
            .iter()
            .map(|r| [r[0] as f32, r[1] as f32, r[2] as f32])
            .collect();
        let skin: Vec<Affine<f32>> = c.skinning.iter().map(|a| a.cast()).collect();
        let roots: Vec<Affine<f32>> = c.roots.iter().map(|a| a.cast()).collect();
        let input = LbsInput {
            rest: &rest,
            weights: &w32,
            skinning: &skin,
            world_from_root: &roots,
        };
        let g: Vec<V3<f32>> = (0..20000)
            .map(|i| [(i as f32).sin(), (i as f32 * 0.3).cos(), 0.5])
            .collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                (
                    lbs_forward(&input).unwrap(),
                    lbs_backward(&input, &g).unwrap(),
                )
            })
        };
        let (a, b) = (run(1), run(2));
        assert!(a.0 == b.0 && a.1 == b.1);
    }

    #[test]
    fn skinning_chain_rule_through_fk_matches_central_differences() {
        // LBS over FK: gradient to local rotations, root and bone lengths.
        let skel = random_skeleton(8);
        let rig = FkRig::<f64>::new(&skel).unwrap();
        let nb = skel.len();
        let c = case(9, 20, nb, 2, 3);
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        let poses: Vec<Pose<f64>> = (0..2)
            .map(|_| Pose {
                rotations: Rotations::AxisAngle(
                    (0..nb)
                        .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
                        .collect(),
                ),
                root_rotation: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
                root_translation: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
            })
            .collect();
        let g: Vec<V3<f64>> = (0..40)
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
            .collect();
        let loss = |x: &[f64]| -> f64 {
            let lengths = &x[..nb];
            let tapes = clip_forward(&rig, &poses, lengths).unwrap();
            let (s, r) = stack_frames(&tapes);
            let out = lbs_forward(&LbsInput {
                rest: &c.rest,
                weights: &c.weights,
                skinning: &s,
                world_from_root: &r,
            })
            .unwrap();
            out.iter()
                .zip(&g)
                .map(|(o, g)| super::super::rot::dot(*o, *g))
                .sum()
        };
        let tapes = clip_forward(&rig, &poses, &rig.rest_lengths).unwrap();
        let (s, r) = stack_frames(&tapes);
        let lg = lbs_backward(
            &LbsInput {
                rest: &c.rest,
                weights: &c.weights,
                skinning: &s,
                world_from_root: &r,
            },
            &g,
        )
        .unwrap();
        let mut d_len = vec![0.0; nb];
        for f in 0..2 {
            let mut dg = vec![Affine::zero(); nb];
            skinning_grad_to_bone_grad(&rig, &lg.skinning[f * nb..(f + 1) * nb], &mut dg);
            let (_, dl) = pose_backward(&rig, &tapes[f], &dg, &lg.world_from_root[f]);
            d_len.iter_mut().zip(dl).for_each(|(a, b)| *a += b);
        }
        let numeric = numeric_gradient(&mut |x: &[f64]| loss(x), &rig.rest_lengths, 1e-6);
        assert!(
            max_relative_error(&d_len, &numeric) < 1e-7,
            "{d_len:?} {numeric:?}"
        );
    }
}
