//! The MorphGS morphology parameterisation (MorphGS appendix D.1, restating
//! main-paper Eq. 5-6): canonical vertex `v̄_k = s_global (p_k({l_b}) + o_k)`.
//!
//! Precise definition used here. Each vertex `k` has rest position `v_k`
//! (the target rig's bind pose) and skin weights `w_kb`. Its local offset
//! in bone `b` is fixed at the rest pose: `local_kb = A_b⁻¹ v_k`. The anchor
//! places those offsets with the bones re-posed at rest rotations but new
//! lengths `l` ([`super::fk`]: `G_b(l) = G_p(l) ∘ [Q_b | (l_b/l⁰_b) t_b]`):
//! `p_k(l) = Σ_b w_kb G_b(l) local_kb = Σ_b w_kb (head_b(l) + R_b^rest local_kb)`,
//! i.e. linear blend skinning of `v_k` with skinning matrices `G_b(l) A_b⁻¹`.
//! At the rest lengths `p_k = v_k`, so `o_k = 0` reproduces the target mesh.
//! Gradients flow to `s_global`, `o_k` and, through LBS and FK, to `l_b`.

// Index loops mirror the equations (matrix entries, frames x vertices).
#![allow(clippy::needless_range_loop)]

use super::fk::{fk_backward, fk_forward, skinning_grad_to_bone_grad, FkRig, FkTape};
use super::lbs::{lbs_backward, lbs_forward, LbsInput, SparseWeights};
use super::rot::{add, m3_identity, Affine, V3};
use crate::error::{Error, Result};
use crate::real::Real;

/// Forward state of [`morph_forward`].
#[derive(Debug, Clone)]
pub struct MorphTape<T> {
    pub fk: FkTape<T>,
    /// `p_k(l)`.
    pub anchors: Vec<V3<T>>,
    /// `v̄_k = s (p_k + o_k)`.
    pub canonical: Vec<V3<T>>,
}

/// Gradients of [`morph_backward`].
#[derive(Debug, Clone, PartialEq)]
pub struct MorphGrad<T> {
    pub global_scale: T,
    pub lengths: Vec<T>,
    pub offsets: Vec<V3<T>>,
}

/// MorphGS D.1 forward: `v̄_k = s (p_k(l) + o_k)` (module doc).
pub fn morph_forward<T: Real>(
    rig: &FkRig<T>,
    rest: &[V3<T>],
    weights: &SparseWeights<T>,
    lengths: &[T],
    global_scale: T,
    offsets: &[V3<T>],
) -> Result<MorphTape<T>> {
    if offsets.len() != rest.len() {
        return Err(Error::input(format!(
            "{} vertices but {} offsets",
            rest.len(),
            offsets.len()
        )));
    }
    if !global_scale.is_finite() || !offsets.iter().all(|o| o.iter().all(|x| x.is_finite())) {
        return Err(Error::input("global scale or an offset is not finite"));
    }
    let fk = fk_forward(rig, &vec![m3_identity(); rig.len()], lengths)?;
    let roots = [Affine::identity()];
    let anchors = lbs_forward(&LbsInput {
        rest,
        weights,
        skinning: &fk.skinning,
        world_from_root: &roots,
    })?;
    let canonical = anchors
        .iter()
        .zip(offsets)
        .map(|(p, o)| {
            let q = add(*p, *o);
            [
                q[0] * global_scale,
                q[1] * global_scale,
                q[2] * global_scale,
            ]
        })
        .collect();
    Ok(MorphTape {
        fk,
        anchors,
        canonical,
    })
}

/// MorphGS D.1 backward: from `dL/dv̄_k` to `dL/ds`, `dL/dl_b`, `dL/do_k`.
pub fn morph_backward<T: Real>(
    rig: &FkRig<T>,
    rest: &[V3<T>],
    weights: &SparseWeights<T>,
    global_scale: T,
    offsets: &[V3<T>],
    tape: &MorphTape<T>,
    d_canonical: &[V3<T>],
) -> Result<MorphGrad<T>> {
    if d_canonical.len() != rest.len() {
        return Err(Error::input(
            "morph backward: one gradient per vertex is needed",
        ));
    }
    let mut ds = 0.0f64;
    let mut d_anchor = Vec::with_capacity(rest.len());
    for ((g, p), o) in d_canonical.iter().zip(&tape.anchors).zip(offsets) {
        for a in 0..3 {
            ds += g[a].to64() * (p[a] + o[a]).to64();
        }
        d_anchor.push([
            g[0] * global_scale,
            g[1] * global_scale,
            g[2] * global_scale,
        ]);
    }
    let roots = [Affine::identity()];
    let lg = lbs_backward(
        &LbsInput {
            rest,
            weights,
            skinning: &tape.fk.skinning,
            world_from_root: &roots,
        },
        &d_anchor,
    )?;
    let mut d_bone = vec![Affine::zero(); rig.len()];
    skinning_grad_to_bone_grad(rig, &lg.skinning, &mut d_bone);
    let (_, lengths) = fk_backward(rig, &tape.fk, &d_bone);
    Ok(MorphGrad {
        global_scale: T::of(ds),
        lengths,
        offsets: d_anchor,
    })
}

#[cfg(test)]
mod tests {
    use super::super::fk::tests::random_skeleton;
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn rest_lengths_and_zero_offsets_reproduce_the_mesh_and_gradients_check() {
        let skel = random_skeleton(31);
        let rig = FkRig::<f64>::new(&skel).unwrap();
        let nb = skel.len();
        let mut rng = ChaCha8Rng::seed_from_u64(32);
        let rest: Vec<V3<f64>> = (0..25)
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.5)))
            .collect();
        let dense: Vec<f64> = (0..25 * nb).map(|_| rng.random_range(0.0..1.0)).collect();
        let w = SparseWeights::from_dense(&dense, nb, 4).unwrap();
        let zero = vec![[0.0; 3]; 25];
        let t = morph_forward(&rig, &rest, &w, &rig.rest_lengths, 1.0, &zero).unwrap();
        for (a, b) in t.canonical.iter().zip(&rest) {
            assert!((0..3).all(|i| (a[i] - b[i]).abs() < 1e-12));
        }
        // Gradient check at a non-trivial point.
        let lengths: Vec<f64> = rig
            .rest_lengths
            .iter()
            .map(|l| l * rng.random_range(0.6..1.4))
            .collect();
        let offsets: Vec<V3<f64>> = (0..25)
            .map(|_| std::array::from_fn(|_| rng.random_range(-0.1..0.1)))
            .collect();
        let g: Vec<V3<f64>> = (0..25)
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
            .collect();
        let s = 1.3;
        let t = morph_forward(&rig, &rest, &w, &lengths, s, &offsets).unwrap();
        let grad = morph_backward(&rig, &rest, &w, s, &offsets, &t, &g).unwrap();
        let mut x = vec![s];
        x.extend_from_slice(&lengths);
        offsets.iter().for_each(|o| x.extend_from_slice(o));
        let numeric = numeric_gradient(
            &mut |x: &[f64]| {
                let offs: Vec<V3<f64>> = (0..25)
                    .map(|k| [x[1 + nb + 3 * k], x[2 + nb + 3 * k], x[3 + nb + 3 * k]])
                    .collect();
                let t = morph_forward(&rig, &rest, &w, &x[1..1 + nb], x[0], &offs).unwrap();
                t.canonical
                    .iter()
                    .zip(&g)
                    .map(|(a, b)| super::super::rot::dot(*a, *b))
                    .sum()
            },
            &x,
            1e-6,
        );
        let mut analytic = vec![grad.global_scale];
        analytic.extend_from_slice(&grad.lengths);
        grad.offsets
            .iter()
            .for_each(|o| analytic.extend_from_slice(o));
        assert!(max_relative_error(&analytic, &numeric) < 1e-7);
        // Longer bones move the anchors of their subtree only outward along
        // the rest direction: doubling bone 4 moves a vertex fully bound to 4.
        let mut l2 = rig.rest_lengths.clone();
        l2[4] *= 2.0;
        let one = SparseWeights::new(1, nb, vec![4], vec![1.0]).unwrap();
        let head4 = skel.armature_from_bone_rest[4].w_axis;
        let head3 = skel.armature_from_bone_rest[3].w_axis;
        let v = [[head4.x as f64, head4.y as f64, head4.z as f64]];
        let t = morph_forward(&rig, &v, &one, &l2, 1.0, &[[0.0; 3]]).unwrap();
        let want = head4 + (head4 - head3);
        for (a, b) in t.canonical[0].iter().zip([want.x, want.y, want.z]) {
            assert!((a - b as f64).abs() < 1e-5);
        }
    }
}
