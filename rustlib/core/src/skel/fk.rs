//! Forward kinematics from per-bone local rotations relative to the rest
//! pose, bone lengths and a root transform, with a hand-written backward.
//!
//! Model (SFG Eq. 8 factors the root out; MorphGS Eq. 7-8 drive bones by
//! FK). With `A_i = armature_from_bone_rest[i]` and parent `p`:
//! - rest local transform `A_p⁻¹ A_i = [Q_i | t_i]` (for a root: `A_i`);
//! - bone length `l_i`: the armature-space distance from the parent's head
//!   to bone `i`'s head, `l⁰_i = |head_i − head_p|` at rest. Changing it
//!   moves the head along the rest direction: offset `(l_i / l⁰_i) t_i`.
//!   Roots, and bones whose head coincides with the parent's (`l⁰ < 1e-9`),
//!   have no length: their entry is ignored and its gradient is 0;
//! - posed local transform `L_i = [Q_i R_i | (l_i/l⁰_i) t_i]`, where `R_i` is
//!   the local rotation in the bone's own rest frame (Blender's pose-bone
//!   convention): `R_i = I` is the rest pose;
//! - root-space transform `G_i = G_p ∘ L_i` (roots: `G_i = L_i`), skinning
//!   matrix `M_i = G_i ∘ A_i⁻¹` (`A_i` is the bind: `M_i = I` at rest);
//! - world transform `T₀ ∘ G_i` with `T₀ = [R(ω₀) | t₀]`, rotation about the
//!   armature origin then translation: SFG Eq. 8's factored root.

// Index loops mirror the equations (matrix entries, frames x vertices).
#![allow(clippy::needless_range_loop)]

use rayon::prelude::*;

use super::rot::{
    axis_angle_to_matrix, dot, mm, mmt, mtm, mtv, outer, pull_back3, pull_back4, quat_to_matrix,
    scale, sub, Affine, M3, V3,
};
use super::Skeleton;
use crate::error::{Error, Result};
use crate::real::Real;

/// Rest data of a skeleton prepared for FK in scalar type `T`.
#[derive(Debug, Clone)]
pub struct FkRig<T> {
    /// Parent of each bone, parents first.
    pub parents: Vec<Option<usize>>,
    /// `[Q_i | t_i]`: bone `i`'s rest frame in its parent's (or armature's).
    pub parent_from_bone_rest: Vec<Affine<T>>,
    /// `l⁰_i`; 0 for roots and zero-length offsets (lengths ignored there).
    pub rest_lengths: Vec<T>,
    /// `A_i⁻¹`: bind (rest) inverse.
    pub bone_from_armature_rest: Vec<Affine<T>>,
}

impl<T: Real> FkRig<T> {
    /// Prepares a validated skeleton. Fails if a rest matrix is singular.
    pub fn new(skeleton: &Skeleton) -> Result<Self> {
        let n = skeleton.len();
        let rest: Vec<Affine<f64>> = skeleton
            .armature_from_bone_rest
            .iter()
            .map(Affine::<f64>::from_mat4)
            .collect();
        let mut inv = Vec::with_capacity(n);
        for (i, a) in rest.iter().enumerate() {
            inv.push(a.inverse().ok_or_else(|| {
                Error::input(format!(
                    "bone {i} ({:?}) has a singular rest matrix; give every bone an invertible (rigid) rest transform",
                    skeleton.names[i]
                ))
            })?);
        }
        let mut local = Vec::with_capacity(n);
        let mut lengths = Vec::with_capacity(n);
        for i in 0..n {
            match skeleton.parents[i] {
                None => {
                    local.push(rest[i].cast());
                    lengths.push(T::zero());
                }
                Some(p) => {
                    local.push(inv[p].compose(&rest[i]).cast());
                    let l = super::rot::norm(sub(rest[i].t, rest[p].t));
                    lengths.push(T::of(if l < 1e-9 { 0.0 } else { l }));
                }
            }
        }
        Ok(Self {
            parents: skeleton.parents.clone(),
            parent_from_bone_rest: local,
            rest_lengths: lengths,
            bone_from_armature_rest: inv.iter().map(|a| a.cast()).collect(),
        })
    }

    /// Number of bones.
    pub fn len(&self) -> usize {
        self.parents.len()
    }

    /// Always false for a rig built from a validated skeleton.
    pub fn is_empty(&self) -> bool {
        self.parents.is_empty()
    }

    fn length_scale(&self, i: usize, lengths: &[T]) -> T {
        let l0 = self.rest_lengths[i];
        if l0 > T::zero() {
            lengths[i] / l0
        } else {
            T::one()
        }
    }
}

/// Everything FK computed, kept for the backward.
#[derive(Debug, Clone)]
pub struct FkTape<T> {
    /// `L_i`, posed local transforms.
    pub parent_from_bone: Vec<Affine<T>>,
    /// `G_i`, root space (before the root transform `T₀`).
    pub root_from_bone: Vec<Affine<T>>,
    /// `M_i = G_i A_i⁻¹`, root-space skinning matrices.
    pub skinning: Vec<Affine<T>>,
}

fn check_lengths<T: Real>(rig: &FkRig<T>, local_rotations: usize, lengths: &[T]) -> Result<()> {
    if local_rotations != rig.len() || lengths.len() != rig.len() {
        return Err(Error::input(format!(
            "FK needs one rotation and one length per bone ({} bones); got {local_rotations} rotations and {} lengths",
            rig.len(),
            lengths.len()
        )));
    }
    if let Some(i) = lengths.iter().position(|l| !l.is_finite()) {
        return Err(Error::input(format!("bone length {i} is not finite")));
    }
    Ok(())
}

/// FK forward: `G_i = G_p ∘ [Q_i R_i | (l_i/l⁰_i) t_i]`, `M_i = G_i A_i⁻¹`
/// (module doc). `local_rotations[i]` is `R_i`; `lengths[i]` is `l_i`
/// (use `rig.rest_lengths` for the rest proportions).
pub fn fk_forward<T: Real>(
    rig: &FkRig<T>,
    local_rotations: &[M3<T>],
    lengths: &[T],
) -> Result<FkTape<T>> {
    check_lengths(rig, local_rotations.len(), lengths)?;
    let n = rig.len();
    let mut local = Vec::with_capacity(n);
    let mut world: Vec<Affine<T>> = Vec::with_capacity(n);
    for i in 0..n {
        let rest = &rig.parent_from_bone_rest[i];
        let l = Affine {
            m: mm(&rest.m, &local_rotations[i]),
            t: scale(rest.t, rig.length_scale(i, lengths)),
        };
        let g = match rig.parents[i] {
            None => l,
            Some(p) => world[p].compose(&l),
        };
        local.push(l);
        world.push(g);
    }
    let skinning = world
        .iter()
        .zip(&rig.bone_from_armature_rest)
        .map(|(g, b)| g.compose(b))
        .collect();
    Ok(FkTape {
        parent_from_bone: local,
        root_from_bone: world,
        skinning,
    })
}

/// Maps gradients of the skinning matrices `M_i = G_i ∘ A_i⁻¹` to gradients
/// of the root-space transforms `G_i` (added to `d_root_from_bone`).
pub fn skinning_grad_to_bone_grad<T: Real>(
    rig: &FkRig<T>,
    d_skinning: &[Affine<T>],
    d_root_from_bone: &mut [Affine<T>],
) {
    for ((dg, dm), b) in d_root_from_bone
        .iter_mut()
        .zip(d_skinning)
        .zip(&rig.bone_from_armature_rest)
    {
        // M.m = G.m B.m, M.t = G.m B.t + G.t.
        let dgm = super::rot::m3_add(&mmt(&dm.m, &b.m), &outer(dm.t, b.t));
        dg.add_assign(&Affine { m: dgm, t: dm.t });
    }
}

/// FK backward: from `dL/dG_i` (root space) to `dL/dR_i` (one 3x3 matrix
/// gradient per bone) and `dL/dl_i` (0 for roots and zero-length bones).
pub fn fk_backward<T: Real>(
    rig: &FkRig<T>,
    tape: &FkTape<T>,
    d_root_from_bone: &[Affine<T>],
) -> (Vec<M3<T>>, Vec<T>) {
    let g = fk_backward_with_offsets(rig, tape, d_root_from_bone);
    (g.rotations, g.lengths)
}

/// Everything [`fk_backward_with_offsets`] returns.
#[derive(Debug, Clone)]
pub struct FkGrad<T> {
    /// `dL/dR_i`, a 3x3 matrix gradient per bone.
    pub rotations: Vec<M3<T>>,
    /// `dL/dl_i` (0 for roots and zero-length bones).
    pub lengths: Vec<T>,
    /// `dL/dτ_i` for the posed local translation `τ_i = (l_i/l⁰_i) t_i`
    /// (for a root, its rest translation).
    pub offsets: Vec<V3<T>>,
}

/// [`fk_backward`], also keeping the gradient of each posed local
/// translation (for [`rest_head_grads`]).
pub fn fk_backward_with_offsets<T: Real>(
    rig: &FkRig<T>,
    tape: &FkTape<T>,
    d_root_from_bone: &[Affine<T>],
) -> FkGrad<T> {
    let n = rig.len();
    let mut dg: Vec<Affine<T>> = d_root_from_bone.to_vec();
    let mut d_rot = vec![super::rot::m3_zero(); n];
    let mut d_len = vec![T::zero(); n];
    let mut d_off = vec![[T::zero(); 3]; n];
    for i in (0..n).rev() {
        let dgi = dg[i];
        let dl = match rig.parents[i] {
            None => dgi,
            Some(p) => {
                let gp = &tape.root_from_bone[p];
                let li = &tape.parent_from_bone[i];
                let dl = Affine {
                    m: mtm(&gp.m, &dgi.m),
                    t: mtv(&gp.m, dgi.t),
                };
                let dgp = Affine {
                    m: super::rot::m3_add(&mmt(&dgi.m, &li.m), &outer(dgi.t, li.t)),
                    t: dgi.t,
                };
                dg[p].add_assign(&dgp);
                dl
            }
        };
        let rest = &rig.parent_from_bone_rest[i];
        d_rot[i] = mtm(&rest.m, &dl.m);
        let l0 = rig.rest_lengths[i];
        if l0 > T::zero() {
            d_len[i] = dot(dl.t, rest.t) / l0;
        }
        d_off[i] = dl.t;
    }
    FkGrad {
        rotations: d_rot,
        lengths: d_len,
        offsets: d_off,
    }
}

/// Gradient with respect to the rest heads `h_i` (armature space, the
/// translations of `A_i`), rest orientations `Q_i` and length ratios
/// `l_i / l⁰_i` held fixed. With `t_i = Q_pᵀ (h_i − h_p)` (roots:
/// `t_i = h_i`), `τ_i = (l_i/l⁰_i) t_i` and the bind `A_i⁻¹ = [Q_iᵀ | −Q_iᵀ h_i]`
/// in `M_i = G_i A_i⁻¹`:
/// `dL/dh_i = s_i Q_p dL/dτ_i − Σ_c s_c Q_i dL/dτ_c − Q_i G_iᵀ dL/dM_i.t`,
/// where `offsets` is [`FkGrad::offsets`] (which already holds every path
/// through `G`) and `d_skinning` the gradient of the skinning matrices.
pub fn rest_head_grads<T: Real>(
    rig: &FkRig<T>,
    tape: &FkTape<T>,
    lengths: &[T],
    offsets: &[V3<T>],
    d_skinning: &[Affine<T>],
) -> Vec<V3<T>> {
    let n = rig.len();
    let mut d_heads = vec![[T::zero(); 3]; n];
    for i in 0..n {
        // Q_i = (A_i⁻¹).mᵀ, so Q_i v = mtv((A_i⁻¹).m, v).
        let q_of = |b: usize, v: V3<T>| mtv(&rig.bone_from_armature_rest[b].m, v);
        match rig.parents[i] {
            None => d_heads[i] = super::rot::add(d_heads[i], offsets[i]),
            Some(p) => {
                let d = q_of(p, scale(offsets[i], rig.length_scale(i, lengths)));
                d_heads[i] = super::rot::add(d_heads[i], d);
                d_heads[p] = sub(d_heads[p], d);
            }
        }
        let through_bind = q_of(i, mtv(&tape.root_from_bone[i].m, d_skinning[i].t));
        d_heads[i] = sub(d_heads[i], through_bind);
    }
    d_heads
}

/// Local rotations of a pose, in one of two parameterisations.
#[derive(Debug, Clone, PartialEq)]
pub enum Rotations<T> {
    /// Axis-angle vectors (angle = norm), one per bone.
    AxisAngle(Vec<V3<T>>),
    /// Quaternions `[x, y, z, w]`, one per bone, normalised inside.
    Quaternion(Vec<[T; 4]>),
}

impl<T: Real> Rotations<T> {
    /// Number of bones.
    pub fn len(&self) -> usize {
        match self {
            Rotations::AxisAngle(v) => v.len(),
            Rotations::Quaternion(v) => v.len(),
        }
    }

    /// True when there are no rotations.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One frame's pose: local rotations relative to rest, plus the factored
/// root transform `T₀ = [R(root_rotation) | root_translation]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose<T> {
    pub rotations: Rotations<T>,
    /// Axis-angle of `R₀`.
    pub root_rotation: V3<T>,
    /// `t₀`.
    pub root_translation: V3<T>,
}

impl<T: Real> Pose<T> {
    /// The rest pose of `n` bones (identity rotations, identity root).
    pub fn rest(n: usize) -> Self {
        Self {
            rotations: Rotations::AxisAngle(vec![[T::zero(); 3]; n]),
            root_rotation: [T::zero(); 3],
            root_translation: [T::zero(); 3],
        }
    }
}

/// Gradient of a loss with respect to a [`Pose`] (same parameterisation).
#[derive(Debug, Clone, PartialEq)]
pub struct PoseGrad<T> {
    pub rotations: Rotations<T>,
    pub root_rotation: V3<T>,
    pub root_translation: V3<T>,
}

/// The forward state of one posed frame.
#[derive(Debug, Clone)]
pub struct PoseTape<T> {
    pub fk: FkTape<T>,
    /// `T₀`, world from root space.
    pub world_from_root: Affine<T>,
    root_jacobian: [M3<T>; 3],
    rotation_jacobians: RotationJacobians<T>,
}

#[derive(Debug, Clone)]
enum RotationJacobians<T> {
    AxisAngle(Vec<[M3<T>; 3]>),
    Quaternion(Vec<[M3<T>; 4]>),
}

/// Poses one frame: rotation matrices from the pose's parameters, FK
/// ([`fk_forward`]) and the root transform.
pub fn pose_forward<T: Real>(rig: &FkRig<T>, pose: &Pose<T>, lengths: &[T]) -> Result<PoseTape<T>> {
    if pose.rotations.len() != rig.len() {
        return Err(Error::input(format!(
            "pose has {} rotations but the skeleton has {} bones",
            pose.rotations.len(),
            rig.len()
        )));
    }
    let finite = |v: &[T]| v.iter().all(|x| x.is_finite());
    if !finite(&pose.root_rotation) || !finite(&pose.root_translation) {
        return Err(Error::input(
            "pose root rotation or translation is not finite",
        ));
    }
    let (mats, jacs): (Vec<M3<T>>, RotationJacobians<T>) = match &pose.rotations {
        Rotations::AxisAngle(w) => {
            if let Some(i) = w.iter().position(|x| !finite(x)) {
                return Err(Error::input(format!(
                    "axis-angle rotation of bone {i} is not finite"
                )));
            }
            let (m, j): (Vec<_>, Vec<_>) = w.iter().map(|&x| axis_angle_to_matrix(x)).unzip();
            (m, RotationJacobians::AxisAngle(j))
        }
        Rotations::Quaternion(q) => {
            let mut m = Vec::with_capacity(q.len());
            let mut j = Vec::with_capacity(q.len());
            for (i, &x) in q.iter().enumerate() {
                let (mi, ji) = quat_to_matrix(x).filter(|_| finite(&x)).ok_or_else(|| {
                    Error::input(format!("quaternion of bone {i} is zero or not finite; use [0, 0, 0, 1] for no rotation"))
                })?;
                m.push(mi);
                j.push(ji);
            }
            (m, RotationJacobians::Quaternion(j))
        }
    };
    let fk = fk_forward(rig, &mats, lengths)?;
    let (r0, root_jacobian) = axis_angle_to_matrix(pose.root_rotation);
    Ok(PoseTape {
        fk,
        world_from_root: Affine {
            m: r0,
            t: pose.root_translation,
        },
        root_jacobian,
        rotation_jacobians: jacs,
    })
}

/// Poses every frame of a clip in parallel (one task per frame, so the
/// result does not depend on the thread count).
pub fn clip_forward<T: Real>(
    rig: &FkRig<T>,
    poses: &[Pose<T>],
    lengths: &[T],
) -> Result<Vec<PoseTape<T>>> {
    poses
        .par_iter()
        .map(|p| pose_forward(rig, p, lengths))
        .collect()
}

/// Pose backward: from `dL/dG_i` (root-space bone transforms) and `dL/dT₀`
/// to the pose's parameter gradients and `dL/dl_i`.
pub fn pose_backward<T: Real>(
    rig: &FkRig<T>,
    tape: &PoseTape<T>,
    d_root_from_bone: &[Affine<T>],
    d_world_from_root: &Affine<T>,
) -> (PoseGrad<T>, Vec<T>) {
    let (grad, fk) = pose_backward_with_offsets(rig, tape, d_root_from_bone, d_world_from_root);
    (grad, fk.lengths)
}

/// [`pose_backward`], also returning FK's own gradients ([`FkGrad`], whose
/// `offsets` feed [`rest_head_grads`]).
pub fn pose_backward_with_offsets<T: Real>(
    rig: &FkRig<T>,
    tape: &PoseTape<T>,
    d_root_from_bone: &[Affine<T>],
    d_world_from_root: &Affine<T>,
) -> (PoseGrad<T>, FkGrad<T>) {
    let fk = fk_backward_with_offsets(rig, &tape.fk, d_root_from_bone);
    let d_rot = &fk.rotations;
    let rotations = match &tape.rotation_jacobians {
        RotationJacobians::AxisAngle(j) => {
            Rotations::AxisAngle(j.iter().zip(d_rot).map(|(j, d)| pull_back3(j, d)).collect())
        }
        RotationJacobians::Quaternion(j) => {
            Rotations::Quaternion(j.iter().zip(d_rot).map(|(j, d)| pull_back4(j, d)).collect())
        }
    };
    let grad = PoseGrad {
        rotations,
        root_rotation: pull_back3(&tape.root_jacobian, &d_world_from_root.m),
        root_translation: d_world_from_root.t,
    };
    (grad, fk)
}

/// World positions of the bones' heads (the joints): `T₀ ∘ G_i` applied to
/// the origin.
pub fn joint_positions<T: Real>(tape: &PoseTape<T>) -> Vec<V3<T>> {
    tape.fk
        .root_from_bone
        .iter()
        .map(|g| tape.world_from_root.apply(g.t))
        .collect()
}

/// Backward of [`joint_positions`]: adds `dL/dG_i` into `d_root_from_bone`
/// and `dL/dT₀` into `d_world_from_root`.
pub fn joint_positions_backward<T: Real>(
    tape: &PoseTape<T>,
    d_positions: &[V3<T>],
    d_root_from_bone: &mut [Affine<T>],
    d_world_from_root: &mut Affine<T>,
) {
    let r0 = &tape.world_from_root.m;
    for ((g, dp), dg) in tape
        .fk
        .root_from_bone
        .iter()
        .zip(d_positions)
        .zip(d_root_from_bone.iter_mut())
    {
        dg.t = super::rot::add(dg.t, mtv(r0, *dp));
        d_world_from_root.add_assign(&Affine {
            m: outer(*dp, g.t),
            t: *dp,
        });
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::super::rot::{m3_identity, m3_inner};
    use super::*;
    use glam::{Mat4, Quat, Vec3};
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random skeleton with rotated rest frames: 0 root, 1..4 a chain,
    /// 5 a branch off 1, 6 a second root.
    pub(crate) fn random_skeleton(seed: u64) -> Skeleton {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let parents = vec![None, Some(0), Some(1), Some(2), Some(3), Some(1), None];
        let mut rest = Vec::new();
        let mut heads = Vec::new();
        for (i, p) in parents.iter().enumerate() {
            let head = match p {
                None => Vec3::new(rng.random_range(-1.0..1.0), 0.0, 1.0),
                Some(p) => {
                    heads[*p]
                        + Vec3::new(
                            rng.random_range(-0.5..0.5),
                            rng.random_range(-0.5..0.5),
                            rng.random_range(0.2..0.6),
                        )
                }
            };
            heads.push(head);
            let axis = Vec3::new(rng.random(), rng.random(), rng.random()).normalize() * 1.0;
            let q = Quat::from_axis_angle(axis, rng.random_range(-1.5..1.5));
            rest.push(Mat4::from_rotation_translation(q, head));
            let _ = i;
        }
        let names = (0..parents.len()).map(|i| format!("b{i}")).collect();
        Skeleton::new(names, parents, rest).unwrap()
    }

    fn random_pose(rng: &mut ChaCha8Rng, n: usize, quat: bool) -> Pose<f64> {
        let mut r3 = || -> V3<f64> { std::array::from_fn(|_| rng.random_range(-1.0..1.0)) };
        let aa: Vec<V3<f64>> = (0..n).map(|_| r3()).collect();
        let rotations = if quat {
            Rotations::Quaternion(
                aa.iter()
                    .map(|&w| super::super::rot::quat_from_axis_angle(w))
                    .collect(),
            )
        } else {
            Rotations::AxisAngle(aa)
        };
        Pose {
            rotations,
            root_rotation: r3(),
            root_translation: r3(),
        }
    }

    fn flatten(p: &Pose<f64>, lengths: &[f64]) -> Vec<f64> {
        let mut x = Vec::new();
        match &p.rotations {
            Rotations::AxisAngle(v) => v.iter().for_each(|r| x.extend_from_slice(r)),
            Rotations::Quaternion(v) => v.iter().for_each(|r| x.extend_from_slice(r)),
        }
        x.extend_from_slice(&p.root_rotation);
        x.extend_from_slice(&p.root_translation);
        x.extend_from_slice(lengths);
        x
    }

    fn unflatten(x: &[f64], like: &Pose<f64>, n: usize) -> (Pose<f64>, Vec<f64>) {
        let (rotations, off) = match &like.rotations {
            Rotations::AxisAngle(_) => (
                Rotations::AxisAngle(
                    (0..n)
                        .map(|i| [x[3 * i], x[3 * i + 1], x[3 * i + 2]])
                        .collect(),
                ),
                3 * n,
            ),
            Rotations::Quaternion(_) => (
                Rotations::Quaternion(
                    (0..n)
                        .map(|i| [x[4 * i], x[4 * i + 1], x[4 * i + 2], x[4 * i + 3]])
                        .collect(),
                ),
                4 * n,
            ),
        };
        let pose = Pose {
            rotations,
            root_rotation: [x[off], x[off + 1], x[off + 2]],
            root_translation: [x[off + 3], x[off + 4], x[off + 5]],
        };
        (pose, x[off + 6..].to_vec())
    }

    /// [`rest_head_grads`] against central differences of a loss on the
    /// skinning matrices and joint positions, moving one rest head at a
    /// time with the rest orientations and length ratios held.
    #[test]
    fn rest_head_gradient_matches_central_differences() {
        let skel = random_skeleton(4);
        let n = skel.len();
        let rig = FkRig::<f64>::new(&skel).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let pose = random_pose(&mut rng, n, false);
        let ratios: Vec<f64> = (0..n).map(|_| rng.random_range(0.7..1.3)).collect();
        let lengths_of = |rig: &FkRig<f64>| -> Vec<f64> {
            rig.rest_lengths
                .iter()
                .zip(&ratios)
                .map(|(l, r)| l * r)
                .collect()
        };
        let w_skin: Vec<Affine<f64>> = (0..n)
            .map(|_| Affine {
                m: std::array::from_fn(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0))),
                t: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
            })
            .collect();
        let w_joint: Vec<V3<f64>> = (0..n)
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
            .collect();
        let heads0: Vec<Vec3> = skel
            .armature_from_bone_rest
            .iter()
            .map(|a| a.w_axis.truncate())
            .collect();
        let loss = |heads: &[f64]| -> f64 {
            let rest = skel
                .armature_from_bone_rest
                .iter()
                .enumerate()
                .map(|(i, a)| {
                    let mut a = *a;
                    a.w_axis = glam::Vec4::new(
                        heads[3 * i] as f32,
                        heads[3 * i + 1] as f32,
                        heads[3 * i + 2] as f32,
                        1.0,
                    );
                    a
                })
                .collect();
            let moved = Skeleton::new(skel.names.clone(), skel.parents.clone(), rest).unwrap();
            let rig = FkRig::<f64>::new(&moved).unwrap();
            let tape = pose_forward(&rig, &pose, &lengths_of(&rig)).unwrap();
            let mut s = 0.0;
            for (m, w) in tape.fk.skinning.iter().zip(&w_skin) {
                s += m3_inner(&m.m, &w.m) + dot(m.t, w.t);
            }
            for (p, w) in joint_positions(&tape).iter().zip(&w_joint) {
                s += dot(*p, *w);
            }
            s
        };
        let lengths = lengths_of(&rig);
        let tape = pose_forward(&rig, &pose, &lengths).unwrap();
        let mut d_g = vec![Affine::zero(); n];
        skinning_grad_to_bone_grad(&rig, &w_skin, &mut d_g);
        let mut d_t0 = Affine::zero();
        joint_positions_backward(&tape, &w_joint, &mut d_g, &mut d_t0);
        let g = fk_backward_with_offsets(&rig, &tape.fk, &d_g);
        let analytic: Vec<f64> = rest_head_grads(&rig, &tape.fk, &lengths, &g.offsets, &w_skin)
            .iter()
            .flatten()
            .copied()
            .collect();
        let x0: Vec<f64> = heads0
            .iter()
            .flat_map(|h| [h.x as f64, h.y as f64, h.z as f64])
            .collect();
        // The heads pass through f32 rest matrices: a step well above its rounding.
        let numeric = numeric_gradient(&mut |x: &[f64]| loss(x), &x0, 1e-3);
        let err = max_relative_error(&analytic, &numeric);
        assert!(err < 2e-3, "{err}: {analytic:?} vs {numeric:?}");
        assert!(
            analytic.iter().any(|x| x.abs() > 0.1),
            "gradient ~0, the check proves nothing"
        );
    }

    #[test]
    fn rest_pose_gives_identity_skinning_and_rest_heads() {
        let skel = random_skeleton(1);
        let rig = FkRig::<f64>::new(&skel).unwrap();
        let tape = pose_forward(&rig, &Pose::rest(skel.len()), &rig.rest_lengths).unwrap();
        for m in &tape.fk.skinning {
            for i in 0..3 {
                for j in 0..3 {
                    assert!((m.m[i][j] - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
                }
                assert!(m.t[i].abs() < 1e-12);
            }
        }
        for (p, a) in joint_positions(&tape)
            .iter()
            .zip(&skel.armature_from_bone_rest)
        {
            let h = a.w_axis;
            assert!(
                (p[0] - h.x as f64).abs() + (p[1] - h.y as f64).abs() + (p[2] - h.z as f64).abs()
                    < 1e-6
            );
        }
    }

    #[test]
    fn fk_gradient_matches_central_differences_axis_angle_and_quaternion() {
        let skel = random_skeleton(2);
        let rig = FkRig::<f64>::new(&skel).unwrap();
        let n = skel.len();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for quat in [false, true] {
            let pose = random_pose(&mut rng, n, quat);
            let lengths: Vec<f64> = rig
                .rest_lengths
                .iter()
                .map(|l| l * rng.random_range(0.7..1.3))
                .collect();
            // Loss: random linear functional of skinning matrices and joints.
            let w_skin: Vec<Affine<f64>> = (0..n)
                .map(|_| Affine {
                    m: std::array::from_fn(|_| {
                        std::array::from_fn(|_| rng.random_range(-1.0..1.0))
                    }),
                    t: std::array::from_fn(|_| rng.random_range(-1.0..1.0)),
                })
                .collect();
            let w_joint: Vec<V3<f64>> = (0..n)
                .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
                .collect();
            let loss = |pose: &Pose<f64>, lengths: &[f64]| -> f64 {
                let tape = pose_forward(&rig, pose, lengths).unwrap();
                let mut s = 0.0;
                for (m, w) in tape.fk.skinning.iter().zip(&w_skin) {
                    s += m3_inner(&m.m, &w.m) + dot(m.t, w.t);
                }
                for (p, w) in joint_positions(&tape).iter().zip(&w_joint) {
                    s += dot(*p, *w);
                }
                s
            };
            let tape = pose_forward(&rig, &pose, &lengths).unwrap();
            let mut d_g = vec![Affine::zero(); n];
            skinning_grad_to_bone_grad(&rig, &w_skin, &mut d_g);
            let mut d_t0 = Affine::zero();
            joint_positions_backward(&tape, &w_joint, &mut d_g, &mut d_t0);
            let (grad, d_len) = pose_backward(&rig, &tape, &d_g, &d_t0);
            let gpose = Pose {
                rotations: grad.rotations,
                root_rotation: grad.root_rotation,
                root_translation: grad.root_translation,
            };
            let analytic = flatten(&gpose, &d_len);
            let x0 = flatten(&pose, &lengths);
            let numeric = numeric_gradient(
                &mut |x: &[f64]| {
                    let (p, l) = unflatten(x, &pose, n);
                    loss(&p, &l)
                },
                &x0,
                1e-6,
            );
            let err = max_relative_error(&analytic, &numeric);
            assert!(err < 1e-6, "quat={quat} err={err}");
            // Roots have no length: their gradient is exactly zero.
            assert_eq!(d_len[0], 0.0);
            assert_eq!(d_len[6], 0.0);
        }
    }

    #[test]
    fn composed_rotations_give_composed_fk() {
        // Rotating bone 1 by R_a R_b moves its subtree by the rigid motion
        // G_1(R_a) G_1(I)^-1 applied to the FK with R_b ... checked here in
        // its simplest exact form: posing the root by R_a R_b equals moving
        // the whole FK result of R_b by A_0 R_a A_0^-1.
        let skel = random_skeleton(3);
        let rig = FkRig::<f64>::new(&skel).unwrap();
        let n = skel.len();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let wa: V3<f64> = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let wb: V3<f64> = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let (ra, rb) = (axis_angle_to_matrix(wa).0, axis_angle_to_matrix(wb).0);
        let mut rots: Vec<M3<f64>> = (0..n)
            .map(|_| axis_angle_to_matrix(std::array::from_fn(|_| rng.random_range(-1.0..1.0))).0)
            .collect();
        rots[0] = rb;
        let base = fk_forward(&rig, &rots, &rig.rest_lengths).unwrap();
        rots[0] = mm(&ra, &rb);
        let composed = fk_forward(&rig, &rots, &rig.rest_lengths).unwrap();
        let a0 = Affine::<f64>::from_mat4(&skel.armature_from_bone_rest[0]);
        let motion = a0
            .compose(&Affine { m: ra, t: [0.0; 3] })
            .compose(&a0.inverse().unwrap());
        for i in 0..6 {
            let want = motion.compose(&base.root_from_bone[i]);
            let got = composed.root_from_bone[i];
            for r in 0..3 {
                for c in 0..3 {
                    assert!((want.m[r][c] - got.m[r][c]).abs() < 1e-10);
                }
                assert!((want.t[r] - got.t[r]).abs() < 1e-10);
            }
        }
        // The second root (bone 6) is unaffected.
        assert_eq!(base.root_from_bone[6], composed.root_from_bone[6]);
        // Quaternion and axis-angle parameterisations agree.
        let w: Vec<V3<f64>> = (0..n)
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
            .collect();
        let q = w
            .iter()
            .map(|&x| super::super::rot::quat_from_axis_angle(x))
            .collect();
        let pa = Pose {
            rotations: Rotations::AxisAngle(w),
            root_rotation: wa,
            root_translation: [0.1, 0.2, 0.3],
        };
        let pq = Pose {
            rotations: Rotations::Quaternion(q),
            ..pa.clone()
        };
        let ta = pose_forward(&rig, &pa, &rig.rest_lengths).unwrap();
        let tq = pose_forward(&rig, &pq, &rig.rest_lengths).unwrap();
        for (a, b) in joint_positions(&ta).iter().zip(joint_positions(&tq).iter()) {
            assert!(super::super::rot::norm(sub(*a, *b)) < 1e-12);
        }
        let _ = m3_identity::<f64>();
    }

    /// Issue 3's convergence test: recover the bone lengths of a 4-bone
    /// chain from orthographic 2D projections (front view: image = (x, z))
    /// of its joints in several known poses, by gradient descent with a
    /// small local Adam, from lengths 40% off.
    #[test]
    fn recovers_chain_bone_lengths_from_projected_joints() {
        let names = (0..5).map(|i| format!("b{i}")).collect();
        let parents = vec![None, Some(0), Some(1), Some(2), Some(3)];
        let rest = (0..5)
            .map(|i| Mat4::from_translation(Vec3::new(0.0, 0.0, 0.3 * i as f32)))
            .collect();
        let skel = Skeleton::new(names, parents, rest).unwrap();
        let rig = FkRig::<f64>::new(&skel).unwrap();
        let truth = vec![0.0, 0.5, 0.25, 0.4, 0.15];
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        let poses: Vec<Pose<f64>> = (0..6)
            .map(|_| Pose {
                rotations: Rotations::AxisAngle(
                    (0..5)
                        .map(|_| {
                            [
                                rng.random_range(-0.8..0.8),
                                rng.random_range(-0.8..0.8),
                                rng.random_range(-0.8..0.8),
                            ]
                        })
                        .collect(),
                ),
                root_rotation: [0.0, 0.0, rng.random_range(-0.5..0.5)],
                root_translation: [rng.random_range(-0.2..0.2), 0.0, 0.0],
            })
            .collect();
        let project = |p: V3<f64>| [p[0], p[2]];
        let observed: Vec<Vec<[f64; 2]>> = poses
            .iter()
            .map(|pose| {
                joint_positions(&pose_forward(&rig, pose, &truth).unwrap())
                    .into_iter()
                    .map(project)
                    .collect()
            })
            .collect();
        let mut lengths: Vec<f64> = truth.iter().map(|l| l * 0.6).collect();
        let (lr, b1, b2) = (0.01, 0.9, 0.999);
        let (mut m, mut v) = ([0.0; 5], [0.0; 5]);
        let mut loss = f64::INFINITY;
        for step in 1..=1500 {
            let mut grad = [0.0; 5];
            loss = 0.0;
            for (pose, obs) in poses.iter().zip(&observed) {
                let tape = pose_forward(&rig, pose, &lengths).unwrap();
                let joints = joint_positions(&tape);
                let mut dj = vec![[0.0; 3]; 5];
                for ((p, o), d) in joints.iter().zip(obs).zip(dj.iter_mut()) {
                    let r = [p[0] - o[0], p[2] - o[1]];
                    loss += r[0] * r[0] + r[1] * r[1];
                    *d = [2.0 * r[0], 0.0, 2.0 * r[1]];
                }
                let mut dg = vec![Affine::zero(); 5];
                let mut dt0 = Affine::zero();
                joint_positions_backward(&tape, &dj, &mut dg, &mut dt0);
                let (_, dl) = pose_backward(&rig, &tape, &dg, &dt0);
                grad.iter_mut().zip(dl).for_each(|(a, b)| *a += b);
            }
            for i in 0..5 {
                m[i] = b1 * m[i] + (1.0 - b1) * grad[i];
                v[i] = b2 * v[i] + (1.0 - b2) * grad[i] * grad[i];
                let mh = m[i] / (1.0 - b1.powi(step));
                let vh = v[i] / (1.0 - b2.powi(step));
                lengths[i] -= lr * mh / (vh.sqrt() + 1e-12);
            }
        }
        for i in 1..5 {
            assert!(
                (lengths[i] - truth[i]).abs() < 1e-3,
                "bone {i}: {} vs {} (loss {loss})",
                lengths[i],
                truth[i]
            );
        }
    }

    #[test]
    fn bad_inputs_are_rejected() {
        let skel = random_skeleton(4);
        let rig = FkRig::<f64>::new(&skel).unwrap();
        assert!(fk_forward(&rig, &[], &rig.rest_lengths).is_err());
        let mut p = Pose::<f64>::rest(skel.len());
        p.root_translation[1] = f64::NAN;
        assert!(pose_forward(&rig, &p, &rig.rest_lengths).is_err());
        let pq = Pose {
            rotations: Rotations::Quaternion(vec![[0.0; 4]; skel.len()]),
            ..Pose::rest(skel.len())
        };
        let e = pose_forward(&rig, &pq, &rig.rest_lengths).unwrap_err();
        assert!(e.to_string().contains("quaternion of bone 0"), "{e}");
    }
}
