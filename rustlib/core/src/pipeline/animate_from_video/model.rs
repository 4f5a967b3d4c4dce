//! The animation model (Sec. 4.2): per-frame root transform and local joint
//! rotations, FK in root space, Eq. 8's root-factored LBS and the
//! post-skinning correction network.
//!
//! For frame `l`, with rest vertex `v` and its skin weights `w_j`:
//!
//! ```text
//! u_l(v) = sum_j w_j T'_{l,j} B_j^-1 v            (Eq. 8, root space)
//! r_l(v) = u_l(v) + c_l(v)                         (post-skinning correction)
//! p_l(v) = T0_l r_l(v) = R0_l r_l(v) + t0_l        (Eq. 8's factored root)
//! ```
//!
//! `T'_{l,j}` comes from FK of the local rotations ([`crate::skel::fk`]);
//! skeleton roots keep the rest rotation (their motion is `T0`, so the two
//! are not redundant). The correction `c_l(v)` is an MLP of the rest
//! position's positional encoding and the frame's pose code (its non-root
//! local rotations), "a pose-dependent, per-vertex residual offset field"
//! in root space. Its first layer acts on the concatenation
//! `[gamma(v), z_l]`; it is evaluated as `W_v gamma(v) + W_z z_l + b`, the
//! same map computed once per vertex and once per frame instead of once per
//! (frame, vertex) row.
//!
//! Everything is generic over [`Real`] so the gradient checks run in f64.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::nn::encoding::SinusoidalEncoding;
use crate::nn::mlp::{Activation, Init, Mlp, MlpSpec, MlpTape};
use crate::real::Real;
use crate::skel::fk::{
    pose_backward, pose_forward, skinning_grad_to_bone_grad, FkRig, Pose, PoseTape, Rotations,
};
use crate::skel::lbs::{lbs_backward, lbs_forward, LbsInput, SparseWeights};
use crate::skel::rot::{mtv, outer, Affine, V3};
use crate::skel::Skeleton;

/// The optimised parameters, one flat slice per Adam group.
#[derive(Debug, Clone, PartialEq)]
pub struct Params<T> {
    /// `frames * bones * 3` local axis-angles (roots' entries stay 0).
    pub rotations: Vec<T>,
    /// `frames * 3` axis-angles of `R0`.
    pub root_rotation: Vec<T>,
    /// `frames * 3` translations `t0` (object units).
    pub root_translation: Vec<T>,
    /// The correction network's parameters (empty without one).
    pub correction: Vec<T>,
}

impl<T: Real> Params<T> {
    /// Zero gradients of the same shape.
    pub fn zeros_like(&self) -> Self {
        Self {
            rotations: vec![T::zero(); self.rotations.len()],
            root_rotation: vec![T::zero(); self.root_rotation.len()],
            root_translation: vec![T::zero(); self.root_translation.len()],
            correction: vec![T::zero(); self.correction.len()],
        }
    }
}

/// Shape of the correction network.
#[derive(Debug, Clone, PartialEq)]
pub struct CorrectionSpec {
    /// Hidden widths: the first is the concatenated-input layer, the rest
    /// the MLP head's (at least one entry).
    pub hidden: Vec<usize>,
    /// Positional-encoding octaves of the rest position.
    pub frequencies: usize,
    /// Output scale (object units): `c = scale * head(...)`.
    pub scale: f64,
}

/// The correction network's fixed parts.
#[derive(Debug, Clone)]
struct Correction<T> {
    /// `gamma(v)` per vertex, `vertices * enc_dim`.
    encoded: Vec<T>,
    enc_dim: usize,
    /// Bones whose rotations form the pose code (the non-roots).
    code_bones: Vec<usize>,
    width: usize,
    head: Mlp<T>,
    scale: T,
}

impl<T: Real> Correction<T> {
    fn code_dim(&self) -> usize {
        3 * self.code_bones.len()
    }

    /// Offsets of `W_v`, `W_z`, `b` and the head in the flat parameters.
    fn layout(&self) -> [usize; 4] {
        let wv = 0;
        let wz = wv + self.width * self.enc_dim;
        let b = wz + self.width * self.code_dim();
        let head = b + self.width;
        [wv, wz, b, head]
    }

    fn param_count(&self) -> usize {
        self.layout()[3] + self.head.param_count()
    }
}

/// The model's fixed parts: rig, rest mesh, weights, correction shape.
#[derive(Debug, Clone)]
pub struct Model<T> {
    pub rig: FkRig<T>,
    pub rest: Vec<V3<T>>,
    pub weights: SparseWeights<T>,
    pub frames: usize,
    is_root: Vec<bool>,
    correction: Option<Correction<T>>,
    /// Per bone, the arm of its frame points (see [`frame_points`]):
    /// [`FRAME_ARM`] of the rest mesh's bounding-box diagonal over the
    /// bone frame's own scale (a file's joints may carry a scale, which FK
    /// keeps), so every arm point sits that far from its head.
    arms: Vec<T>,
}

/// The frame points' arm as a fraction of the rest diagonal: a bone's turn
/// by `a` radians moves its arm points by `a * 0.1` diagonals, on the scale
/// of a limb's width, so L_joint weighs a turn like a limb-sized shift.
pub const FRAME_ARM: f64 = 0.1;

/// The world positions of four points fixed to each bone's posed frame:
/// its head `t` and `t + arms_i * axis_k` for its three axes (`T0 G_i`
/// applied to `0` and `arms_i e_k`). Their second differences over frames are those of
/// the joint transformations themselves (translation and rotation, the
/// rotation weighed by `arm`), which is what the paper's `L_joint`
/// penalises ("abrupt changes in joint transformations"); heads alone miss
/// a leaf bone's turn and every bone's twist.
pub fn frame_points<T: Real>(tape: &PoseTape<T>, arms: &[T]) -> Vec<V3<T>> {
    let w = &tape.world_from_root;
    let mut out = Vec::with_capacity(4 * tape.fk.root_from_bone.len());
    for (g, &arm) in tape.fk.root_from_bone.iter().zip(arms) {
        out.push(w.apply(g.t));
        for k in 0..3 {
            let axis = [g.m[0][k] * arm, g.m[1][k] * arm, g.m[2][k] * arm];
            out.push(w.apply(add3(g.t, axis)));
        }
    }
    out
}

/// Backward of [`frame_points`]: adds `dL/dG_i` into `d_root_from_bone` and
/// `dL/dT0` into `d_world_from_root`.
fn frame_points_backward<T: Real>(
    tape: &PoseTape<T>,
    arms: &[T],
    d_points: &[V3<T>],
    d_root_from_bone: &mut [Affine<T>],
    d_world_from_root: &mut Affine<T>,
) {
    let r0 = &tape.world_from_root.m;
    for (((g, dp), dg), &arm) in tape
        .fk
        .root_from_bone
        .iter()
        .zip(d_points.chunks_exact(4))
        .zip(d_root_from_bone.iter_mut())
        .zip(arms)
    {
        for (k, d) in dp.iter().enumerate() {
            // p = R0 (t + arm m e_k) + t0.
            let local = mtv(r0, *d);
            dg.t = add3(dg.t, local);
            let mut q = g.t;
            if k > 0 {
                let c = k - 1;
                for (i, row) in dg.m.iter_mut().enumerate() {
                    row[c] += local[i] * arm;
                }
                q = add3(q, [g.m[0][c] * arm, g.m[1][c] * arm, g.m[2][c] * arm]);
            }
            d_world_from_root.add_assign(&Affine {
                m: outer(*d, q),
                t: *d,
            });
        }
    }
}

/// What the backward needs from one forward.
pub struct Tape<T> {
    poses: Vec<PoseTape<T>>,
    /// `r_l`, root space, per frame.
    pub root_space: Vec<Vec<V3<T>>>,
    /// `p_l`, object space, per frame.
    pub object: Vec<Vec<V3<T>>>,
    /// Per frame, the world (object-space) [`frame_points`] of every bone,
    /// four per bone: what L_joint smooths.
    pub joints: Vec<Vec<V3<T>>>,
    correction: Option<CorrectionTape<T>>,
}

struct CorrectionTape<T> {
    /// Pre-activations of the first layer, `frames * vertices * width`.
    z1: Vec<T>,
    head: MlpTape<T>,
    head_params: Mlp<T>,
    /// Per frame, the pose code.
    codes: Vec<Vec<T>>,
    /// `c_l(v)` per frame.
    offsets: Vec<Vec<V3<T>>>,
}

/// Gradients of a loss with respect to the model's outputs.
pub struct OutputGrads<T> {
    /// `dL/dp_l(v)`, object space.
    pub object: Vec<Vec<V3<T>>>,
    /// `dL/dr_l(v)`, root space (shape, ARAP and normal terms).
    pub root_space: Vec<Vec<V3<T>>>,
    /// `dL/d joint_l(j)`, object space.
    pub joints: Vec<Vec<V3<T>>>,
}

impl<T: Real> Model<T> {
    /// The model of `skeleton` skinning `rest` with `weights` over `frames`
    /// frames; `correction` adds the post-skinning network (seeded).
    pub fn new(
        skeleton: &Skeleton,
        rest: &[V3<T>],
        weights: SparseWeights<T>,
        frames: usize,
        correction: Option<&CorrectionSpec>,
        seed: u64,
    ) -> Result<(Self, Vec<T>)> {
        if frames == 0 {
            return Err(Error::input("the animation model needs at least one frame"));
        }
        if weights.vertex_count() != rest.len() || weights.bone_count != skeleton.len() {
            return Err(Error::input(format!(
                "skin weights cover {} vertices and {} bones; the mesh has {} vertices and the skeleton {} bones",
                weights.vertex_count(),
                weights.bone_count,
                rest.len(),
                skeleton.len()
            )));
        }
        let rig = FkRig::new(skeleton)?;
        let is_root: Vec<bool> = skeleton.parents.iter().map(Option::is_none).collect();
        let (correction, params) = match correction {
            None => (None, Vec::new()),
            Some(spec) => {
                let c = build_correction(rest, &is_root, spec, seed)?;
                let params = initial_correction_params(&c, seed);
                (Some(c), params)
            }
        };
        let (lo, hi) = rest.iter().fold(
            ([T::of(f64::MAX); 3], [T::of(f64::MIN); 3]),
            |(lo, hi), p| {
                (
                    std::array::from_fn(|k| lo[k].min(p[k])),
                    std::array::from_fn(|k| hi[k].max(p[k])),
                )
            },
        );
        let diagonal = (0..3)
            .map(|k| (hi[k] - lo[k]) * (hi[k] - lo[k]))
            .fold(T::zero(), |a, b| a + b)
            .sqrt();
        let arm = diagonal * T::of(FRAME_ARM);
        let arms = skeleton
            .armature_from_bone_rest
            .iter()
            .map(|m| {
                let scale = f64::from(m.x_axis.truncate().length());
                if scale > 1e-12 {
                    arm / T::of(scale)
                } else {
                    arm
                }
            })
            .collect();
        Ok((
            Self {
                rig,
                rest: rest.to_vec(),
                weights,
                frames,
                is_root,
                correction,
                arms,
            },
            params,
        ))
    }

    /// Bones.
    pub fn bones(&self) -> usize {
        self.rig.len()
    }

    /// Rest parameters: every rotation 0, root translations as given.
    pub fn initial_params(&self, correction: Vec<T>, root_translation: Vec<V3<T>>) -> Params<T> {
        Params {
            rotations: vec![T::zero(); self.frames * self.bones() * 3],
            root_rotation: vec![T::zero(); self.frames * 3],
            root_translation: root_translation.into_iter().flatten().collect(),
            correction,
        }
    }

    fn check(&self, p: &Params<T>) -> Result<()> {
        let (f, b) = (self.frames, self.bones());
        let want = self.correction.as_ref().map_or(0, |c| c.param_count());
        if p.rotations.len() != f * b * 3
            || p.root_rotation.len() != f * 3
            || p.root_translation.len() != f * 3
            || p.correction.len() != want
        {
            return Err(Error::input(
                "animation parameters do not match the model's frames, bones or network",
            ));
        }
        Ok(())
    }

    fn pose(&self, p: &Params<T>, l: usize) -> Pose<T> {
        let b = self.bones();
        let rotations = (0..b)
            .map(|j| {
                if self.is_root[j] {
                    [T::zero(); 3]
                } else {
                    let o = (l * b + j) * 3;
                    [p.rotations[o], p.rotations[o + 1], p.rotations[o + 2]]
                }
            })
            .collect();
        let r = &p.root_rotation[3 * l..3 * l + 3];
        let t = &p.root_translation[3 * l..3 * l + 3];
        Pose {
            rotations: Rotations::AxisAngle(rotations),
            root_rotation: [r[0], r[1], r[2]],
            root_translation: [t[0], t[1], t[2]],
        }
    }

    /// The forward pass over every frame.
    pub fn forward(&self, p: &Params<T>) -> Result<Tape<T>> {
        self.check(p)?;
        let poses: Vec<PoseTape<T>> = (0..self.frames)
            .into_par_iter()
            .map(|l| pose_forward(&self.rig, &self.pose(p, l), &self.rig.rest_lengths))
            .collect::<Result<_>>()?;
        let skinned: Vec<Vec<V3<T>>> = poses
            .par_iter()
            .map(|tape| {
                lbs_forward(&LbsInput {
                    rest: &self.rest,
                    weights: &self.weights,
                    skinning: &tape.fk.skinning,
                    world_from_root: &[Affine::identity()],
                })
            })
            .collect::<Result<_>>()?;
        let correction = match &self.correction {
            None => None,
            Some(c) => Some(self.correction_forward(c, p)?),
        };
        let root_space: Vec<Vec<V3<T>>> = match &correction {
            None => skinned,
            Some(ct) => skinned
                .into_iter()
                .zip(&ct.offsets)
                .map(|(u, c)| u.iter().zip(c).map(|(a, b)| add3(*a, *b)).collect())
                .collect(),
        };
        let object = root_space
            .par_iter()
            .zip(&poses)
            .map(|(r, tape)| r.iter().map(|&x| tape.world_from_root.apply(x)).collect())
            .collect();
        let joints = poses.iter().map(|p| frame_points(p, &self.arms)).collect();
        Ok(Tape {
            poses,
            root_space,
            object,
            joints,
            correction,
        })
    }

    fn code(&self, c: &Correction<T>, p: &Params<T>, l: usize) -> Vec<T> {
        let b = self.bones();
        c.code_bones
            .iter()
            .flat_map(|&j| {
                let o = (l * b + j) * 3;
                [p.rotations[o], p.rotations[o + 1], p.rotations[o + 2]]
            })
            .collect()
    }

    fn correction_forward(&self, c: &Correction<T>, p: &Params<T>) -> Result<CorrectionTape<T>> {
        let [wv, wz, b1, head_at] = c.layout();
        let (h, e, cd) = (c.width, c.enc_dim, c.code_dim());
        let n = self.rest.len();
        let w = &p.correction;
        // A[v] = W_v gamma(v), B[l] = W_z z_l + b.
        let a: Vec<T> = (0..n)
            .into_par_iter()
            .flat_map_iter(|v| {
                let x = &c.encoded[v * e..(v + 1) * e];
                (0..h).map(move |k| dot_row(&w[wv + k * e..wv + (k + 1) * e], x))
            })
            .collect();
        let codes: Vec<Vec<T>> = (0..self.frames).map(|l| self.code(c, p, l)).collect();
        let bias: Vec<Vec<T>> = codes
            .iter()
            .map(|z| {
                (0..h)
                    .map(|k| dot_row(&w[wz + k * cd..wz + (k + 1) * cd], z) + w[b1 + k])
                    .collect()
            })
            .collect();
        let mut z1 = vec![T::zero(); self.frames * n * h];
        z1.par_chunks_mut(n * h).enumerate().for_each(|(l, zl)| {
            for (v, row) in zl.chunks_mut(h).enumerate() {
                for k in 0..h {
                    row[k] = a[v * h + k] + bias[l][k];
                }
            }
        });
        let h1: Vec<T> = z1.par_iter().map(|&z| Activation::Silu.apply(z)).collect();
        let mut head = c.head.clone();
        head.params.copy_from_slice(&w[head_at..]);
        let (out, tape) = head.forward(&h1)?;
        let offsets = out
            .chunks_exact(3 * n)
            .map(|f| {
                f.chunks_exact(3)
                    .map(|o| [c.scale * o[0], c.scale * o[1], c.scale * o[2]])
                    .collect()
            })
            .collect();
        Ok(CorrectionTape {
            z1,
            head: tape,
            head_params: head,
            codes,
            offsets,
        })
    }

    /// The backward pass: parameter gradients from the output gradients.
    pub fn backward(&self, p: &Params<T>, tape: &Tape<T>, d: &OutputGrads<T>) -> Result<Params<T>> {
        self.check(p)?;
        let (f, b) = (self.frames, self.bones());
        if d.object.len() != f || d.root_space.len() != f || d.joints.len() != f {
            return Err(Error::input("output gradients do not cover every frame"));
        }
        // Per frame: d r (root space, every term) and the pose gradient.
        let per_frame: Vec<(Vec<V3<T>>, Pose<T>)> = (0..f)
            .into_par_iter()
            .map(|l| {
                let pose = &tape.poses[l];
                let r = &tape.root_space[l];
                let m = &pose.world_from_root.m;
                let mut d_root = Affine::<T>::zero();
                let mut d_r: Vec<V3<T>> = d.root_space[l].clone();
                for ((g, x), dr) in d.object[l].iter().zip(r).zip(d_r.iter_mut()) {
                    for i in 0..3 {
                        d_root.t[i] += g[i];
                        for k in 0..3 {
                            d_root.m[i][k] += g[i] * x[k];
                            // R0^T g
                            dr[k] += m[i][k] * g[i];
                        }
                    }
                }
                let lbs = lbs_backward(
                    &LbsInput {
                        rest: &self.rest,
                        weights: &self.weights,
                        skinning: &pose.fk.skinning,
                        world_from_root: &[Affine::identity()],
                    },
                    &d_r,
                )?;
                let mut d_bone = vec![Affine::<T>::zero(); b];
                skinning_grad_to_bone_grad(&self.rig, &lbs.skinning, &mut d_bone);
                frame_points_backward(pose, &self.arms, &d.joints[l], &mut d_bone, &mut d_root);
                let (g, _) = pose_backward(&self.rig, pose, &d_bone, &d_root);
                let rotations = match g.rotations {
                    Rotations::AxisAngle(v) => Rotations::AxisAngle(v),
                    Rotations::Quaternion(_) => {
                        return Err(Error::input("the animation model poses by axis-angle"))
                    }
                };
                Ok((
                    d_r,
                    Pose {
                        rotations,
                        root_rotation: g.root_rotation,
                        root_translation: g.root_translation,
                    },
                ))
            })
            .collect::<Result<_>>()?;
        let mut grad = p.zeros_like();
        for (l, (_, g)) in per_frame.iter().enumerate() {
            if let Rotations::AxisAngle(v) = &g.rotations {
                for j in 0..b {
                    if !self.is_root[j] {
                        for k in 0..3 {
                            grad.rotations[(l * b + j) * 3 + k] = v[j][k];
                        }
                    }
                }
            }
            for k in 0..3 {
                grad.root_rotation[3 * l + k] = g.root_rotation[k];
                grad.root_translation[3 * l + k] = g.root_translation[k];
            }
        }
        if let (Some(c), Some(ct)) = (&self.correction, &tape.correction) {
            let d_r: Vec<&Vec<V3<T>>> = per_frame.iter().map(|(d, _)| d).collect();
            self.correction_backward(c, ct, p, &d_r, &mut grad)?;
        }
        Ok(grad)
    }

    fn correction_backward(
        &self,
        c: &Correction<T>,
        ct: &CorrectionTape<T>,
        p: &Params<T>,
        d_r: &[&Vec<V3<T>>],
        grad: &mut Params<T>,
    ) -> Result<()> {
        let [wv, wz, b1, head_at] = c.layout();
        let (h, e, cd) = (c.width, c.enc_dim, c.code_dim());
        let n = self.rest.len();
        let d_out: Vec<T> = d_r
            .iter()
            .flat_map(|f| f.iter().flat_map(|g| g.map(|x| x * c.scale)))
            .collect();
        let hg = ct.head_params.backward(&ct.head, &d_out)?;
        grad.correction[head_at..].copy_from_slice(&hg.params);
        let d_z1: Vec<T> = hg
            .inputs
            .par_iter()
            .zip(&ct.z1)
            .map(|(&g, &z)| g * Activation::Silu.derivative(z))
            .collect();
        // dA[v] = sum_l dz1[l, v]; dB[l] = sum_v dz1[l, v] (fixed order).
        let d_a: Vec<f64> = (0..n)
            .into_par_iter()
            .flat_map_iter(|v| {
                let d_z1 = &d_z1;
                (0..h).map(move |k| {
                    (0..self.frames)
                        .map(|l| d_z1[(l * n + v) * h + k].to64())
                        .sum::<f64>()
                })
            })
            .collect();
        let d_b: Vec<Vec<f64>> = d_z1
            .par_chunks(n * h)
            .map(|zl| {
                let mut acc = vec![0f64; h];
                for row in zl.chunks_exact(h) {
                    for k in 0..h {
                        acc[k] += row[k].to64();
                    }
                }
                acc
            })
            .collect();
        let g = &mut grad.correction;
        for k in 0..h {
            for i in 0..e {
                let s: f64 = (0..n)
                    .map(|v| d_a[v * h + k] * c.encoded[v * e + i].to64())
                    .sum();
                g[wv + k * e + i] = T::of(s);
            }
            let mut db = 0f64;
            for (l, dbl) in d_b.iter().enumerate() {
                db += dbl[k];
                for i in 0..cd {
                    g[wz + k * cd + i] += T::of(dbl[k] * ct.codes[l][i].to64());
                }
            }
            g[b1 + k] = T::of(db);
        }
        // The pose code is the rotations themselves: d z_l = W_z^T dB[l].
        let w = &p.correction;
        let b = self.bones();
        for (l, dbl) in d_b.iter().enumerate() {
            for (ci, &j) in c.code_bones.iter().enumerate() {
                for a in 0..3 {
                    let i = 3 * ci + a;
                    let s: f64 = (0..h).map(|k| w[wz + k * cd + i].to64() * dbl[k]).sum();
                    grad.rotations[(l * b + j) * 3 + a] += T::of(s);
                }
            }
        }
        Ok(())
    }

    /// Per frame and vertex, the bind-space offset whose skinning is the
    /// root-space correction: `delta = (sum_j w_j R'_j)^-1 c` with `R'_j`
    /// the linear part of `T'_j B_j^-1` (glTF morphs before it skins).
    /// Vertices whose blended rotation is singular keep `c` unchanged.
    pub fn bind_space_offsets(&self, tape: &Tape<T>) -> Vec<Vec<V3<T>>> {
        let Some(ct) = &tape.correction else {
            return vec![vec![[T::zero(); 3]; self.rest.len()]; self.frames];
        };
        let k = self.weights.k;
        (0..self.frames)
            .into_par_iter()
            .map(|l| {
                let skin = &tape.poses[l].fk.skinning;
                (0..self.rest.len())
                    .map(|v| {
                        let mut m = [[0f64; 3]; 3];
                        for s in 0..k {
                            let j = self.weights.indices[v * k + s] as usize;
                            let w = self.weights.values[v * k + s].to64();
                            for r in 0..3 {
                                for q in 0..3 {
                                    m[r][q] += w * skin[j].m[r][q].to64();
                                }
                            }
                        }
                        let c = ct.offsets[l][v];
                        solve3(&m, [c[0].to64(), c[1].to64(), c[2].to64()])
                            .map(|x| x.map(T::of))
                            .unwrap_or(c)
                    })
                    .collect()
            })
            .collect()
    }
}

fn add3<T: Real>(a: V3<T>, b: V3<T>) -> V3<T> {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn dot_row<T: Real>(w: &[T], x: &[T]) -> T {
    w.iter().zip(x).fold(T::zero(), |s, (&a, &b)| s + a * b)
}

/// `m x = y` by Cramer's rule; `None` when `m` is (nearly) singular.
fn solve3(m: &[[f64; 3]; 3], y: [f64; 3]) -> Option<[f64; 3]> {
    let det = |a: &[[f64; 3]; 3]| {
        a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
            - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
            + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
    };
    let d = det(m);
    if d.abs() < 1e-9 {
        return None;
    }
    let mut x = [0f64; 3];
    for (c, xc) in x.iter_mut().enumerate() {
        let mut a = *m;
        for r in 0..3 {
            a[r][c] = y[r];
        }
        *xc = det(&a) / d;
    }
    Some(x)
}

fn build_correction<T: Real>(
    rest: &[V3<T>],
    is_root: &[bool],
    spec: &CorrectionSpec,
    seed: u64,
) -> Result<Correction<T>> {
    let Some((&width, head_hidden)) = spec.hidden.split_first() else {
        return Err(Error::input(
            "the correction network needs at least one hidden layer width",
        ));
    };
    if width == 0 || !(spec.scale.is_finite() && spec.scale > 0.0) {
        return Err(Error::input(
            "the correction network's widths must be at least 1 and its scale positive",
        ));
    }
    // Rest positions to the [-1, 1] box of their longest side.
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in rest {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k].to64());
            hi[k] = hi[k].max(p[k].to64());
        }
    }
    let half = (0..3).map(|k| hi[k] - lo[k]).fold(0f64, f64::max) / 2.0;
    let half = if half > 0.0 { half } else { 1.0 };
    let unit: Vec<T> = rest
        .iter()
        .flat_map(|p| (0..3).map(move |k| T::of((p[k].to64() - (lo[k] + hi[k]) / 2.0) / half)))
        .collect();
    let encoding = SinusoidalEncoding::nerf(spec.frequencies);
    let encoded = encoding.encode(&unit, 3)?;
    let enc_dim = encoding.output_dim(3);
    let head = Mlp::new(
        MlpSpec {
            input_dim: width,
            hidden: head_hidden.to_vec(),
            output_dim: 3,
            activation: Activation::Silu,
            output_activation: Activation::Identity,
            skips: Vec::new(),
            init: Init::Kaiming,
            // Near-zero start: the model begins as plain LBS.
            output_init_scale: 1e-3,
        },
        seed ^ 0x5fc0_77ec,
    )?;
    Ok(Correction {
        encoded,
        enc_dim,
        code_bones: (0..is_root.len()).filter(|&j| !is_root[j]).collect(),
        width,
        head,
        scale: T::of(spec.scale),
    })
}

/// First layer Kaiming-uniform over its concatenated fan-in, bias 0, then
/// the head's own initial parameters.
fn initial_correction_params<T: Real>(c: &Correction<T>, seed: u64) -> Vec<T> {
    use rand::{Rng, SeedableRng};
    let [_, _, b1, _] = c.layout();
    let fan_in = c.enc_dim + c.code_dim();
    let bound = (6.0 / fan_in as f64).sqrt();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x1a7e_0001);
    let mut params: Vec<T> = (0..b1)
        .map(|_| T::of(rng.random_range(-bound..bound)))
        .collect();
    params.extend(std::iter::repeat_n(T::zero(), c.width));
    params.extend_from_slice(&c.head.params);
    params
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{Mat4, Quat, Vec3};

    /// A three-bone chain along +X skinning a strip of vertices.
    fn chain() -> (Skeleton, Vec<V3<f64>>, SparseWeights<f64>) {
        let skeleton = Skeleton::new(
            vec!["root".into(), "a".into(), "b".into()],
            vec![None, Some(0), Some(1)],
            vec![
                Mat4::IDENTITY,
                Mat4::from_rotation_translation(
                    Quat::from_rotation_z(0.2),
                    Vec3::new(1.0, 0.0, 0.0),
                ),
                Mat4::from_translation(Vec3::new(2.0, 0.1, 0.0)),
            ],
        )
        .unwrap();
        let rest: Vec<V3<f64>> = (0..7)
            .map(|i| [i as f64 * 0.4, 0.1 * (i % 2) as f64, 0.05 * i as f64])
            .collect();
        let mut idx = Vec::new();
        let mut val = Vec::new();
        for i in 0..7 {
            let t = i as f64 / 6.0;
            idx.extend([0u32, 1, 2]);
            let w = [(1.0 - t) * 0.6, 0.4, t * 0.6];
            let s: f64 = w.iter().sum();
            val.extend(w.map(|x| x / s));
        }
        let weights = SparseWeights::new(3, 3, idx, val).unwrap();
        (skeleton, rest, weights)
    }

    fn random_params(model: &Model<f64>, correction: Vec<f64>, seed: u64) -> Params<f64> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut p = model.initial_params(correction, vec![[0.1, -0.2, 0.3]; model.frames]);
        for x in p
            .rotations
            .iter_mut()
            .chain(&mut p.root_rotation)
            .chain(&mut p.root_translation)
        {
            *x += rng.random_range(-0.5..0.5);
        }
        for x in &mut p.correction {
            *x += rng.random_range(-0.3..0.3);
        }
        p
    }

    /// A fixed random linear functional of every output.
    fn loss(tape: &Tape<f64>) -> f64 {
        let mut s = 0.0;
        let mut k = 0.0f64;
        for f in tape
            .object
            .iter()
            .chain(&tape.root_space)
            .chain(&tape.joints)
        {
            for v in f {
                for c in v {
                    k += 1.0;
                    s += (k * 0.37).sin() * c + 0.1 * c * c;
                }
            }
        }
        s
    }

    fn loss_grads(tape: &Tape<f64>) -> OutputGrads<f64> {
        let mut k = 0.0f64;
        let mut g = |frames: &Vec<Vec<V3<f64>>>| -> Vec<Vec<V3<f64>>> {
            frames
                .iter()
                .map(|f| {
                    f.iter()
                        .map(|v| {
                            v.map(|c| {
                                k += 1.0;
                                (k * 0.37).sin() + 0.2 * c
                            })
                        })
                        .collect()
                })
                .collect()
        };
        let object = g(&tape.object);
        let root_space = g(&tape.root_space);
        let joints = g(&tape.joints);
        OutputGrads {
            object,
            root_space,
            joints,
        }
    }

    fn flatten(p: &Params<f64>) -> Vec<f64> {
        p.rotations
            .iter()
            .chain(&p.root_rotation)
            .chain(&p.root_translation)
            .chain(&p.correction)
            .copied()
            .collect()
    }

    fn unflatten(template: &Params<f64>, x: &[f64]) -> Params<f64> {
        let mut p = template.clone();
        let mut it = x.iter().copied();
        for v in p
            .rotations
            .iter_mut()
            .chain(&mut p.root_rotation)
            .chain(&mut p.root_translation)
            .chain(&mut p.correction)
        {
            *v = it.next().unwrap();
        }
        p
    }

    #[test]
    fn the_backward_matches_central_differences_with_and_without_the_correction() {
        let (skeleton, rest, weights) = chain();
        let spec = CorrectionSpec {
            hidden: vec![5, 4],
            frequencies: 1,
            scale: 0.2,
        };
        for correction in [None, Some(&spec)] {
            let (model, c0) =
                Model::new(&skeleton, &rest, weights.clone(), 3, correction, 7).unwrap();
            let p = random_params(&model, c0, 11);
            let tape = model.forward(&p).unwrap();
            let grad = model.backward(&p, &tape, &loss_grads(&tape)).unwrap();
            let x = flatten(&p);
            let numeric = limber_testkit::gradient::numeric_gradient(
                &mut |y| loss(&model.forward(&unflatten(&p, y)).unwrap()),
                &x,
                1e-6,
            );
            let analytic = flatten(&grad);
            let err = limber_testkit::gradient::max_relative_error(&analytic, &numeric);
            assert!(
                err < 1e-5,
                "relative error {err} (correction: {})",
                correction.is_some()
            );
            // Roots' rotations are not parameters: zero gradient.
            for l in 0..3 {
                assert_eq!(&analytic[l * 9..l * 9 + 3], &[0.0; 3]);
            }
        }
    }

    #[test]
    fn rest_parameters_reproduce_the_rest_mesh_moved_by_the_root() {
        let (skeleton, rest, weights) = chain();
        let (model, _) = Model::new(&skeleton, &rest, weights, 2, None, 0).unwrap();
        let p = model.initial_params(Vec::new(), vec![[1.0, 2.0, 3.0], [0.0; 3]]);
        let tape = model.forward(&p).unwrap();
        for (v, r) in rest.iter().enumerate() {
            for k in 0..3 {
                assert!((tape.object[0][v][k] - r[k] - [1.0, 2.0, 3.0][k]).abs() < 1e-12);
                assert!((tape.object[1][v][k] - r[k]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn bind_space_offsets_skin_to_the_root_space_correction() {
        let (skeleton, rest, weights) = chain();
        let spec = CorrectionSpec {
            hidden: vec![6, 4],
            frequencies: 2,
            scale: 0.3,
        };
        let (model, c0) = Model::new(&skeleton, &rest, weights.clone(), 2, Some(&spec), 3).unwrap();
        let p = random_params(&model, c0, 5);
        let tape = model.forward(&p).unwrap();
        let deltas = model.bind_space_offsets(&tape);
        // Skinning rest + delta with the root-space matrices gives r_l.
        for l in 0..2 {
            let moved: Vec<V3<f64>> = rest
                .iter()
                .zip(&deltas[l])
                .map(|(a, b)| add3(*a, *b))
                .collect();
            let skinned = lbs_forward(&LbsInput {
                rest: &moved,
                weights: &weights,
                skinning: &tape.poses[l].fk.skinning,
                world_from_root: &[Affine::identity()],
            })
            .unwrap();
            for (a, b) in skinned.iter().zip(&tape.root_space[l]) {
                for k in 0..3 {
                    assert!((a[k] - b[k]).abs() < 1e-9, "{a:?} vs {b:?}");
                }
            }
        }
    }
}
