//! The articulated Gaussian model of MorphGS with its hand-written
//! backward.
//!
//! Canonical (Sec. D.1, main-paper Eq. 5-6, [`crate::skel::morph`]):
//! `v̄_k = s (p_k({l_b}) + o_k)`, with the anchors `p_k` the target's rest
//! positions re-posed at the rest rotations with bone lengths `l`.
//!
//! Frame `t` (Sec. A.2-A.3): the pose `(δ_t, θ_t)` (root translation and
//! per-joint axis-angle, from the pose network or per-frame parameters)
//! drives FK with the same lengths, `P_b = FK(θ_t, l)_b`, the adapted rest
//! is `Q_b = FK(I, l)_b = [R^A_b | h_b(l)]`, and linear blend skinning
//! carries the canonical Gaussians with `M_b = P_b Q_b⁻¹` (translations
//! scaled by `s`, as the whole skeleton is):
//!
//! ```text
//! y_k = Σ_b w_kb (M_b.m v̄_k + s M_b.t),
//! x_k = R(ω_t) (y_k + D δ_t) + D τ_t,
//! L_k = W R(ω_t) (Σ_b w_kb M_b.m) L̄_k,
//! ```
//!
//! where `[R(ω_t) | D τ_t]` is the per-frame source-target alignment
//! (A.3's root SE(3)), `D` the target's bounding-box diagonal (lengths,
//! offsets and translations are optimised in diagonals, as the paper's
//! characters are normalised), `W` the object's placement in the camera's
//! world and `L̄_k = R(q_k) diag(exp(log_scale_k))` the canonical
//! covariance factor (3DGS Eq. 6), so that the world covariance is
//! `L_k L_k^T`: the skinning transform's linear part applied to the
//! Gaussian, as deformable-Gaussian avatars carry covariances.

// Index loops mirror the equations.
#![allow(clippy::needless_range_loop)]

use rayon::prelude::*;

use super::gaussians::RestGaussians;
use crate::error::{Error, Result};
use crate::nn::pose::{PoseNet, PoseNetSpec, PoseNetTape};
use crate::render::{covariance_factor, covariance_factor_backward};
use crate::skel::fk::{fk_backward, fk_forward, FkRig, FkTape};
use crate::skel::morph::{morph_backward, morph_forward, MorphTape};
use crate::skel::rot::{
    add, axis_angle_to_matrix, m3_add, m3_zero, mm, mmt, mtm, mtv, mv, outer, pull_back3, scale,
    sub, Affine, M3, V3,
};
use crate::skel::Skeleton;

/// Chunk of Gaussians per parallel task (fixed, so sums are the same on
/// any thread count).
const CHUNK: usize = 512;

/// The motion's parameterisation (Table A6).
#[derive(Debug, Clone)]
pub enum Motion {
    /// The pose network; its parameters live in the network.
    Network(Box<PoseNet<f64>>),
    /// `F x (3 + 3 J)` free parameters in [`Params::motion`].
    PerFrame,
}

/// Every optimised quantity but the network's weights.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    /// `[s]`.
    pub scale: Vec<f64>,
    /// `l_b / D` per bone (ignored, with zero gradient, for roots and
    /// bones without length).
    pub lengths: Vec<f64>,
    /// `o_k / D`, `N x 3`.
    pub offsets: Vec<f64>,
    pub log_scale: Vec<f64>,
    /// `N x 4` quaternions.
    pub rotation: Vec<f64>,
    pub opacity_logit: Vec<f64>,
    /// Linear RGB, `N x 3`.
    pub colour: Vec<f64>,
    /// Per-frame poses `[δ (3) | θ (3 J)]` (empty with the network).
    pub motion: Vec<f64>,
    /// `ω_t`, `F x 3`.
    pub align_rotation: Vec<f64>,
    /// `τ_t / D`, `F x 3`.
    pub align_translation: Vec<f64>,
}

impl Params {
    /// All zeros, shaped like `self` (a gradient accumulator).
    pub fn zeros_like(&self) -> Self {
        let z = |v: &Vec<f64>| vec![0.0; v.len()];
        Self {
            scale: z(&self.scale),
            lengths: z(&self.lengths),
            offsets: z(&self.offsets),
            log_scale: z(&self.log_scale),
            rotation: z(&self.rotation),
            opacity_logit: z(&self.opacity_logit),
            colour: z(&self.colour),
            motion: z(&self.motion),
            align_rotation: z(&self.align_rotation),
            align_translation: z(&self.align_translation),
        }
    }
}

/// Poses of every frame.
#[derive(Debug, Clone)]
pub struct Poses {
    /// `δ_t`, diagonals.
    pub delta: Vec<V3<f64>>,
    /// `θ_t`, `F` rows of `J` axis-angles.
    pub theta: Vec<Vec<V3<f64>>>,
    tape: Option<PoseNetTape<f64>>,
}

/// Gradients of the poses.
#[derive(Debug, Clone)]
pub struct PoseGrads {
    pub delta: Vec<V3<f64>>,
    pub theta: Vec<Vec<V3<f64>>>,
}

impl PoseGrads {
    pub fn zeros(frames: usize, joints: usize) -> Self {
        Self {
            delta: vec![[0.0; 3]; frames],
            theta: vec![vec![[0.0; 3]; joints]; frames],
        }
    }
}

/// The canonical model of one step (frame-independent).
#[derive(Debug, Clone)]
pub struct Canonical {
    pub morph: MorphTape<f64>,
    /// `l_b` in metres.
    pub lengths: Vec<f64>,
    pub offsets: Vec<V3<f64>>,
    pub s: f64,
    /// `L̄_k`.
    pub factor: Vec<M3<f64>>,
}

/// Gradients of the canonical model, accumulated over a step's frames.
#[derive(Debug, Clone)]
pub struct CanonicalGrads {
    pub canonical: Vec<V3<f64>>,
    pub factor: Vec<M3<f64>>,
    /// Of the adapted rest heads `h_b(l)`.
    pub heads: Vec<V3<f64>>,
    pub s: f64,
    /// Of the lengths in metres through the posed FK.
    pub lengths: Vec<f64>,
}

impl CanonicalGrads {
    pub fn zeros(gaussians: usize, bones: usize) -> Self {
        Self {
            canonical: vec![[0.0; 3]; gaussians],
            factor: vec![m3_zero(); gaussians],
            heads: vec![[0.0; 3]; bones],
            s: 0.0,
            lengths: vec![0.0; bones],
        }
    }
}

/// One posed frame.
#[derive(Debug, Clone)]
pub struct Frame {
    pub frame: usize,
    fk: FkTape<f64>,
    rot_jac: Vec<[M3<f64>; 3]>,
    align: M3<f64>,
    align_jac: [M3<f64>; 3],
    skin: Vec<Affine<f64>>,
    /// `Σ_b w_kb M_b.m`.
    blend: Vec<M3<f64>>,
    /// `y_k + D δ_t`.
    pre_root: Vec<V3<f64>>,
    /// `x_k`, object space.
    pub centres: Vec<V3<f64>>,
    /// `L_k`, world space.
    pub factors: Vec<M3<f64>>,
    /// Posed joint heads, object space.
    pub heads: Vec<V3<f64>>,
    /// `s P_b.t + D δ_t` per bone.
    heads_pre_root: Vec<V3<f64>>,
}

/// The model's fixed parts.
#[derive(Debug, Clone)]
pub struct Model {
    pub rig: FkRig<f64>,
    pub gaussians: RestGaussians,
    pub diag: f64,
    pub world_from_object: Affine<f64>,
    pub frames: usize,
    pub motion: Motion,
    rest: Vec<V3<f64>>,
}

fn angle_axis_to_m3(w: V3<f64>) -> (M3<f64>, [M3<f64>; 3]) {
    axis_angle_to_matrix(w)
}

impl Model {
    /// The model of `skeleton` and `gaussians` over `frames` frames;
    /// `network` picks Appendix A.2's pose network (seeded, `octaves` in
    /// its time embedding) over per-frame poses.
    pub fn new(
        skeleton: &Skeleton,
        gaussians: RestGaussians,
        diag: f64,
        world_from_object: glam::Mat4,
        frames: usize,
        network: Option<usize>,
        seed: u64,
    ) -> Result<Self> {
        if !(diag.is_finite() && diag > 0.0) {
            return Err(Error::input("the target has no extent"));
        }
        let rig = FkRig::<f64>::new(skeleton)?;
        let motion = match network {
            Some(octaves) => Motion::Network(Box::new(PoseNet::new(
                PoseNetSpec {
                    time_frequencies: octaves,
                    ..PoseNetSpec::morphgs(skeleton.len())
                },
                seed,
            )?)),
            None => Motion::PerFrame,
        };
        let rest = gaussians.rest.clone();
        Ok(Self {
            rig,
            gaussians,
            diag,
            world_from_object: Affine::from_mat4(&world_from_object),
            frames,
            motion,
            rest,
        })
    }

    pub fn bones(&self) -> usize {
        self.rig.len()
    }

    /// Parameters at the target's own proportions and appearance, at the
    /// rest pose, with scale `s` and per-frame alignment translations `τ`
    /// (object space, metres).
    pub fn initial_params(&self, s: f64, align_translation: &[[f32; 3]]) -> Params {
        let g = &self.gaussians;
        let n = g.len();
        let d = self.diag;
        Params {
            scale: vec![s],
            lengths: self.rig.rest_lengths.iter().map(|l| l / d).collect(),
            offsets: vec![0.0; 3 * n],
            log_scale: g.log_scale.iter().flatten().copied().collect(),
            rotation: g.rotation.iter().flatten().copied().collect(),
            opacity_logit: g.opacity_logit.clone(),
            colour: g.colour.iter().flatten().copied().collect(),
            motion: match self.motion {
                Motion::Network(_) => vec![],
                Motion::PerFrame => vec![0.0; self.frames * (3 + 3 * self.bones())],
            },
            align_rotation: vec![0.0; 3 * self.frames],
            align_translation: align_translation
                .iter()
                .flat_map(|t| t.map(|v| f64::from(v) / d))
                .collect(),
        }
    }

    /// Frame times in [0, 1] for the pose network.
    fn times(&self) -> Vec<f64> {
        let f = self.frames;
        (0..f)
            .map(|k| {
                if f > 1 {
                    k as f64 / (f - 1) as f64
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// Poses of every frame (network or per-frame parameters).
    pub fn poses(&self, p: &Params) -> Result<Poses> {
        let j = self.bones();
        let f = self.frames;
        match &self.motion {
            Motion::Network(net) => {
                let (out, tape) = net.forward(&self.times())?;
                Ok(Poses {
                    delta: out
                        .translation
                        .chunks_exact(3)
                        .map(|c| [c[0], c[1], c[2]])
                        .collect(),
                    theta: out
                        .axis_angle
                        .chunks_exact(3 * j)
                        .map(|r| r.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
                        .collect(),
                    tape: Some(tape),
                })
            }
            Motion::PerFrame => {
                let stride = 3 + 3 * j;
                Ok(Poses {
                    delta: (0..f)
                        .map(|t| {
                            let c = &p.motion[t * stride..t * stride + 3];
                            [c[0], c[1], c[2]]
                        })
                        .collect(),
                    theta: (0..f)
                        .map(|t| {
                            p.motion[t * stride + 3..(t + 1) * stride]
                                .chunks_exact(3)
                                .map(|c| [c[0], c[1], c[2]])
                                .collect()
                        })
                        .collect(),
                    tape: None,
                })
            }
        }
    }

    /// Backward of [`Model::poses`]: writes the per-frame gradients into
    /// `grads.motion`, or returns the network's `(encoder, trunk)`
    /// parameter gradients.
    pub fn poses_backward(
        &self,
        poses: &Poses,
        d: &PoseGrads,
        grads: &mut Params,
    ) -> Result<Option<(Vec<f64>, Vec<f64>)>> {
        match (&self.motion, &poses.tape) {
            (Motion::Network(net), Some(tape)) => {
                let dt: Vec<f64> = d.delta.iter().flatten().copied().collect();
                let dr: Vec<f64> = d.theta.iter().flatten().flatten().copied().collect();
                let g = net.backward(tape, &dt, &dr)?;
                Ok(Some((g.encoder, g.trunk)))
            }
            (Motion::PerFrame, _) => {
                let stride = 3 + 3 * self.bones();
                for t in 0..self.frames {
                    for a in 0..3 {
                        grads.motion[t * stride + a] += d.delta[t][a];
                    }
                    for (b, w) in d.theta[t].iter().enumerate() {
                        for a in 0..3 {
                            grads.motion[t * stride + 3 + 3 * b + a] += w[a];
                        }
                    }
                }
                Ok(None)
            }
            _ => Err(Error::numerical("pose network tape missing")),
        }
    }

    /// The canonical model (module doc).
    pub fn canonical(&self, p: &Params) -> Result<Canonical> {
        let d = self.diag;
        let lengths: Vec<f64> = p.lengths.iter().map(|l| l * d).collect();
        let offsets: Vec<V3<f64>> = p
            .offsets
            .chunks_exact(3)
            .map(|c| [c[0] * d, c[1] * d, c[2] * d])
            .collect();
        let s = p.scale[0];
        let morph = morph_forward(
            &self.rig,
            &self.rest,
            &self.gaussians.weights,
            &lengths,
            s,
            &offsets,
        )?;
        let factor = (0..self.gaussians.len())
            .map(|k| {
                covariance_factor(
                    [
                        p.log_scale[3 * k],
                        p.log_scale[3 * k + 1],
                        p.log_scale[3 * k + 2],
                    ],
                    [
                        p.rotation[4 * k],
                        p.rotation[4 * k + 1],
                        p.rotation[4 * k + 2],
                        p.rotation[4 * k + 3],
                    ],
                )
            })
            .collect();
        Ok(Canonical {
            morph,
            lengths,
            offsets,
            s,
            factor,
        })
    }

    /// Poses frame `t` (module doc).
    pub fn frame(&self, p: &Params, c: &Canonical, poses: &Poses, t: usize) -> Result<Frame> {
        let nb = self.bones();
        let d = self.diag;
        let s = c.s;
        let (rots, rot_jac): (Vec<M3<f64>>, Vec<[M3<f64>; 3]>) =
            poses.theta[t].iter().map(|&w| angle_axis_to_m3(w)).unzip();
        let fk = fk_forward(&self.rig, &rots, &c.lengths)?;
        let rest = &c.morph.fk.root_from_bone;
        let skin: Vec<Affine<f64>> = (0..nb)
            .map(|b| {
                let m = mmt(&fk.root_from_bone[b].m, &rest[b].m);
                let t = sub(fk.root_from_bone[b].t, mv(&m, rest[b].t));
                Affine { m, t }
            })
            .collect();
        let omega = [
            p.align_rotation[3 * t],
            p.align_rotation[3 * t + 1],
            p.align_rotation[3 * t + 2],
        ];
        let tau = [
            p.align_translation[3 * t] * d,
            p.align_translation[3 * t + 1] * d,
            p.align_translation[3 * t + 2] * d,
        ];
        let delta = scale(poses.delta[t], d);
        let (align, align_jac) = angle_axis_to_m3(omega);
        let w_lin = self.world_from_object.m;
        let wr = mm(&w_lin, &align);
        let weights = &self.gaussians.weights;
        let k = weights.k;
        let n = self.gaussians.len();
        let per: Vec<(M3<f64>, V3<f64>, V3<f64>, M3<f64>)> = (0..n)
            .into_par_iter()
            .with_min_len(CHUNK)
            .map(|g| {
                let v = c.morph.canonical[g];
                let mut blend = m3_zero();
                let mut y = [0.0; 3];
                for i in 0..k {
                    let w = weights.values[g * k + i];
                    if w == 0.0 {
                        continue;
                    }
                    let m = &skin[weights.indices[g * k + i] as usize];
                    for r in 0..3 {
                        for cc in 0..3 {
                            blend[r][cc] += w * m.m[r][cc];
                        }
                    }
                    y = add(y, scale(add(mv(&m.m, v), scale(m.t, s)), w));
                }
                let pre = add(y, delta);
                let x = add(mv(&align, pre), tau);
                let factor = mm(&mm(&wr, &blend), &c.factor[g]);
                (blend, pre, x, factor)
            })
            .collect();
        let mut frame = Frame {
            frame: t,
            fk,
            rot_jac,
            align,
            align_jac,
            skin,
            blend: Vec::with_capacity(n),
            pre_root: Vec::with_capacity(n),
            centres: Vec::with_capacity(n),
            factors: Vec::with_capacity(n),
            heads: Vec::with_capacity(nb),
            heads_pre_root: Vec::with_capacity(nb),
        };
        for (b, pre, x, f) in per {
            frame.blend.push(b);
            frame.pre_root.push(pre);
            frame.centres.push(x);
            frame.factors.push(f);
        }
        for b in 0..nb {
            let pre = add(scale(frame.fk.root_from_bone[b].t, s), delta);
            frame.heads_pre_root.push(pre);
            frame.heads.push(add(mv(&align, pre), tau));
        }
        Ok(frame)
    }

    /// World centres of a posed frame.
    pub fn world_centres(&self, frame: &Frame) -> Vec<[f64; 3]> {
        frame
            .centres
            .iter()
            .map(|&x| self.world_from_object.apply(x))
            .collect()
    }

    /// Backward of [`Model::frame`]: from the gradients of the object-space
    /// centres, the world factors and the object-space joint heads, adds
    /// into the canonical, pose and alignment gradients.
    #[allow(clippy::too_many_arguments)]
    pub fn frame_backward(
        &self,
        c: &Canonical,
        frame: &Frame,
        d_centres: &[V3<f64>],
        d_factors: &[M3<f64>],
        d_heads: &[V3<f64>],
        cg: &mut CanonicalGrads,
        pg: &mut PoseGrads,
        grads: &mut Params,
    ) -> Result<()> {
        let nb = self.bones();
        let n = self.gaussians.len();
        if d_centres.len() != n || d_factors.len() != n || d_heads.len() != nb {
            return Err(Error::numerical("frame backward: gradient sizes disagree"));
        }
        let t = frame.frame;
        let d = self.diag;
        let s = c.s;
        let align = &frame.align;
        let w_lin = self.world_from_object.m;
        let wr = mm(&w_lin, align);
        let weights = &self.gaussians.weights;
        let k = weights.k;
        // Per chunk: d skin (per bone), d align matrix, d s, d pre-root sum;
        // per Gaussian: d canonical, d canonical factor.
        struct Part {
            d_skin: Vec<Affine<f64>>,
            d_align: M3<f64>,
            d_s: f64,
            d_pre: V3<f64>,
            d_canon: Vec<V3<f64>>,
            d_factor: Vec<M3<f64>>,
        }
        let chunks: Vec<Part> = (0..n.div_ceil(CHUNK))
            .into_par_iter()
            .map(|ci| {
                let lo = ci * CHUNK;
                let hi = (lo + CHUNK).min(n);
                let mut part = Part {
                    d_skin: vec![Affine::zero(); nb],
                    d_align: m3_zero(),
                    d_s: 0.0,
                    d_pre: [0.0; 3],
                    d_canon: Vec::with_capacity(hi - lo),
                    d_factor: Vec::with_capacity(hi - lo),
                };
                for g in lo..hi {
                    let v = c.morph.canonical[g];
                    // x = R pre + tau.
                    let gx = d_centres[g];
                    part.d_align = m3_add(&part.d_align, &outer(gx, frame.pre_root[g]));
                    let gy = mtv(align, gx);
                    part.d_pre = add(part.d_pre, gy);
                    // L = W R B Lc.
                    let gl = d_factors[g];
                    let b = &frame.blend[g];
                    let wrb = mm(&wr, b);
                    let d_lc = mtm(&wrb, &gl);
                    let d_b_outer = mmt(&gl, &c.factor[g]); // d (W R B)
                    let d_blend = mtm(&wr, &d_b_outer);
                    // d R from W R B: W^T dX B^T.
                    part.d_align = m3_add(&part.d_align, &mmt(&mtm(&w_lin, &d_b_outer), b));
                    let mut d_v = [0.0; 3];
                    for i in 0..k {
                        let w = weights.values[g * k + i];
                        if w == 0.0 {
                            continue;
                        }
                        let bone = weights.indices[g * k + i] as usize;
                        let m = &frame.skin[bone];
                        let ds = &mut part.d_skin[bone];
                        // y += w (M.m v + s M.t).
                        let gyw = scale(gy, w);
                        ds.m = m3_add(&ds.m, &outer(gyw, v));
                        ds.t = add(ds.t, scale(gyw, s));
                        part.d_s += w * (gy[0] * m.t[0] + gy[1] * m.t[1] + gy[2] * m.t[2]);
                        d_v = add(d_v, mtv(&m.m, gyw));
                        // blend += w M.m.
                        for r in 0..3 {
                            for cc in 0..3 {
                                ds.m[r][cc] += w * d_blend[r][cc];
                            }
                        }
                    }
                    part.d_canon.push(d_v);
                    part.d_factor.push(d_lc);
                }
                part
            })
            .collect();
        let mut d_skin = vec![Affine::<f64>::zero(); nb];
        let mut d_align = m3_zero();
        let mut d_pre = [0.0; 3];
        let mut g_index = 0;
        for part in chunks {
            for b in 0..nb {
                d_skin[b].add_assign(&part.d_skin[b]);
            }
            d_align = m3_add(&d_align, &part.d_align);
            cg.s += part.d_s;
            d_pre = add(d_pre, part.d_pre);
            for (dv, df) in part.d_canon.iter().zip(&part.d_factor) {
                cg.canonical[g_index] = add(cg.canonical[g_index], *dv);
                cg.factor[g_index] = m3_add(&cg.factor[g_index], df);
                g_index += 1;
            }
        }
        // Joint heads: head = R (s P.t + D delta) + tau.
        let mut d_root_from_bone = vec![Affine::<f64>::zero(); nb];
        for b in 0..nb {
            let gh = d_heads[b];
            d_align = m3_add(&d_align, &outer(gh, frame.heads_pre_root[b]));
            let gpre = mtv(align, gh);
            d_pre = add(d_pre, gpre);
            d_root_from_bone[b].t = add(d_root_from_bone[b].t, scale(gpre, s));
            let pt = frame.fk.root_from_bone[b].t;
            cg.s += gpre[0] * pt[0] + gpre[1] * pt[1] + gpre[2] * pt[2];
        }
        // tau = D tau', its gradient the sum of dx (and of d heads).
        let mut d_tau = [0.0; 3];
        for g in d_centres.iter().chain(d_heads) {
            d_tau = add(d_tau, *g);
        }
        for a in 0..3 {
            grads.align_translation[3 * t + a] += d * d_tau[a];
            pg.delta[t][a] += d * d_pre[a];
        }
        let d_omega = pull_back3(&frame.align_jac, &d_align);
        for a in 0..3 {
            grads.align_rotation[3 * t + a] += d_omega[a];
        }
        // M = P Q^-1: M.m = P.m Q.m^T, M.t = P.t - M.m h.
        let rest = &c.morph.fk.root_from_bone;
        for b in 0..nb {
            let dm = d_skin[b];
            let h = rest[b].t;
            let m_eff = sub_m3(&dm.m, &outer(dm.t, h));
            let dp = &mut d_root_from_bone[b];
            dp.m = m3_add(&dp.m, &mm(&m_eff, &rest[b].m));
            dp.t = add(dp.t, dm.t);
            let dh = mtv(&frame.skin[b].m, dm.t);
            cg.heads[b] = sub(cg.heads[b], dh);
        }
        let (d_rot, d_len) = fk_backward(&self.rig, &frame.fk, &d_root_from_bone);
        for b in 0..nb {
            cg.lengths[b] += d_len[b];
            let w = pull_back3(&frame.rot_jac[b], &d_rot[b]);
            pg.theta[t][b] = add(pg.theta[t][b], w);
        }
        Ok(())
    }

    /// Backward of [`Model::canonical`] from the accumulated gradients:
    /// adds into the scale, length, offset, log-scale and rotation
    /// gradients.
    pub fn canonical_backward(
        &self,
        p: &Params,
        c: &Canonical,
        cg: &CanonicalGrads,
        grads: &mut Params,
    ) -> Result<()> {
        let d = self.diag;
        let nb = self.bones();
        let mg = morph_backward(
            &self.rig,
            &self.rest,
            &self.gaussians.weights,
            c.s,
            &c.offsets,
            &c.morph,
            &cg.canonical,
        )?;
        // Rest heads h_b(l) = Q_b.t through the rest FK.
        let d_rest: Vec<Affine<f64>> = cg
            .heads
            .iter()
            .map(|&h| Affine { m: m3_zero(), t: h })
            .collect();
        let (_, d_len_rest) = fk_backward(&self.rig, &c.morph.fk, &d_rest);
        grads.scale[0] += mg.global_scale + cg.s;
        for b in 0..nb {
            if self.rig.rest_lengths[b] > 0.0 {
                grads.lengths[b] += d * (mg.lengths[b] + d_len_rest[b] + cg.lengths[b]);
            }
        }
        for (k, o) in mg.offsets.iter().enumerate() {
            for a in 0..3 {
                grads.offsets[3 * k + a] += d * o[a];
            }
        }
        for k in 0..self.gaussians.len() {
            let ls = [
                p.log_scale[3 * k],
                p.log_scale[3 * k + 1],
                p.log_scale[3 * k + 2],
            ];
            let q = [
                p.rotation[4 * k],
                p.rotation[4 * k + 1],
                p.rotation[4 * k + 2],
                p.rotation[4 * k + 3],
            ];
            let (dls, dq) = covariance_factor_backward(ls, q, &cg.factor[k]);
            for a in 0..3 {
                grads.log_scale[3 * k + a] += dls[a];
            }
            for a in 0..4 {
                grads.rotation[4 * k + a] += dq[a];
            }
        }
        Ok(())
    }

    /// The adapted rest skeleton: the target's bones with heads
    /// `s h_b(l)` and their rest rotations (`armature_from_bone_rest`).
    pub fn adapted_rest(&self, c: &Canonical) -> Vec<glam::Mat4> {
        c.morph
            .fk
            .root_from_bone
            .iter()
            .map(|q| {
                let m = q.m;
                let t = scale(q.t, c.s);
                glam::Mat4::from_cols_array(&[
                    m[0][0] as f32,
                    m[1][0] as f32,
                    m[2][0] as f32,
                    0.0,
                    m[0][1] as f32,
                    m[1][1] as f32,
                    m[2][1] as f32,
                    0.0,
                    m[0][2] as f32,
                    m[1][2] as f32,
                    m[2][2] as f32,
                    0.0,
                    t[0] as f32,
                    t[1] as f32,
                    t[2] as f32,
                    1.0,
                ])
            })
            .collect()
    }
}

fn sub_m3(a: &M3<f64>, b: &M3<f64>) -> M3<f64> {
    let mut out = *a;
    for r in 0..3 {
        for c in 0..3 {
            out[r][c] -= b[r][c];
        }
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::skel::fk::tests::random_skeleton;
    use crate::skel::SparseWeights;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    pub(crate) fn fixture(network: bool) -> (Model, Params) {
        let skel = random_skeleton(5);
        let nb = skel.len();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let n = 20;
        let rest: Vec<[f64; 3]> = (0..n)
            .map(|_| [0; 3].map(|_| rng.random_range(-1.0..1.0)))
            .collect();
        let dense: Vec<f64> = (0..n * nb).map(|_| rng.random_range(0.0..1.0)).collect();
        let weights = SparseWeights::from_dense(&dense, nb, 4)
            .unwrap()
            .normalised();
        let g = RestGaussians {
            rest,
            weights,
            colour: vec![[0.5; 3]; n],
            log_scale: (0..n)
                .map(|_| [0; 3].map(|_| rng.random_range(-3.0..-1.0)))
                .collect(),
            rotation: (0..n)
                .map(|_| [0; 4].map(|_| rng.random_range(-1.0..1.0)))
                .collect(),
            opacity_logit: vec![1.0; n],
            vertex_count: n,
        };
        let world = glam::Mat4::from_rotation_translation(
            glam::Quat::from_rotation_z(0.3),
            glam::Vec3::new(0.1, -0.2, 0.3),
        );
        let model = Model::new(&skel, g, 1.7, world, 3, network.then_some(6), 9).unwrap();
        let mut p = model.initial_params(1.2, &[[0.1, 0.2, 0.3], [0.0, 0.1, 0.0], [0.2, 0.0, 0.1]]);
        for v in p.lengths.iter_mut() {
            *v *= rng.random_range(0.7..1.3);
        }
        for v in p
            .offsets
            .iter_mut()
            .chain(p.align_rotation.iter_mut())
            .chain(p.motion.iter_mut())
        {
            *v = rng.random_range(-0.3..0.3);
        }
        (model, p)
    }

    /// A random linear functional of frame 1's centres, factors and heads.
    fn probe(model: &Model) -> (Vec<V3<f64>>, Vec<M3<f64>>, Vec<V3<f64>>) {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = model.gaussians.len();
        let nb = model.bones();
        (
            (0..n)
                .map(|_| [0; 3].map(|_| rng.random_range(-1.0..1.0)))
                .collect(),
            (0..n)
                .map(|_| [0; 3].map(|_| [0; 3].map(|_| rng.random_range(-1.0..1.0))))
                .collect(),
            (0..nb)
                .map(|_| [0; 3].map(|_| rng.random_range(-1.0..1.0)))
                .collect(),
        )
    }

    fn value(model: &Model, p: &Params, probe: &(Vec<V3<f64>>, Vec<M3<f64>>, Vec<V3<f64>>)) -> f64 {
        let poses = model.poses(p).unwrap();
        let c = model.canonical(p).unwrap();
        let f = model.frame(p, &c, &poses, 1).unwrap();
        let mut v = 0.0;
        for k in 0..f.centres.len() {
            for a in 0..3 {
                v += probe.0[k][a] * f.centres[k][a];
                for b in 0..3 {
                    v += probe.1[k][a][b] * f.factors[k][a][b];
                }
            }
        }
        for (h, g) in f.heads.iter().zip(&probe.2) {
            v += h[0] * g[0] + h[1] * g[1] + h[2] * g[2];
        }
        v
    }

    /// Every parameter but the appearance's opacities and colours, flat.
    pub(crate) fn flatten(p: &Params) -> Vec<f64> {
        [
            &p.scale,
            &p.lengths,
            &p.offsets,
            &p.log_scale,
            &p.rotation,
            &p.motion,
            &p.align_rotation,
            &p.align_translation,
        ]
        .iter()
        .flat_map(|v| v.iter().copied())
        .collect()
    }

    /// [`flatten`]'s inverse on top of `p`.
    pub(crate) fn unflatten(p: &Params, x: &[f64]) -> Params {
        let mut q = p.clone();
        let mut i = 0;
        for v in [
            &mut q.scale,
            &mut q.lengths,
            &mut q.offsets,
            &mut q.log_scale,
            &mut q.rotation,
            &mut q.motion,
            &mut q.align_rotation,
            &mut q.align_translation,
        ] {
            for e in v.iter_mut() {
                *e = x[i];
                i += 1;
            }
        }
        q
    }

    #[test]
    fn frame_and_canonical_backward_match_central_differences() {
        let (model, p) = fixture(false);
        let pr = probe(&model);
        let poses = model.poses(&p).unwrap();
        let c = model.canonical(&p).unwrap();
        let f = model.frame(&p, &c, &poses, 1).unwrap();
        let mut grads = p.zeros_like();
        let mut cg = CanonicalGrads::zeros(model.gaussians.len(), model.bones());
        let mut pg = PoseGrads::zeros(3, model.bones());
        model
            .frame_backward(&c, &f, &pr.0, &pr.1, &pr.2, &mut cg, &mut pg, &mut grads)
            .unwrap();
        model.canonical_backward(&p, &c, &cg, &mut grads).unwrap();
        model.poses_backward(&poses, &pg, &mut grads).unwrap();
        let analytic = flatten(&grads);
        let x = flatten(&p);
        let numeric = numeric_gradient(
            &mut |x: &[f64]| value(&model, &unflatten(&p, x), &pr),
            &x,
            1e-6,
        );
        let err = max_relative_error(&analytic, &numeric);
        assert!(err < 1e-6, "relative error {err}");
        // At the target's proportions, the rest pose and zero offsets,
        // the canonical Gaussians are the target's own (times s).
        let (model, _) = fixture(false);
        let rest = model.initial_params(1.0, &[[0.0; 3]; 3]);
        let c = model.canonical(&rest).unwrap();
        for (a, b) in c.morph.canonical.iter().zip(&model.gaussians.rest) {
            assert!((0..3).all(|i| (a[i] - b[i]).abs() < 1e-9));
        }
    }

    #[test]
    fn the_pose_network_path_backpropagates_to_its_weights() {
        let (mut model, p) = fixture(true);
        let pr = probe(&model);
        let poses = model.poses(&p).unwrap();
        let c = model.canonical(&p).unwrap();
        let f = model.frame(&p, &c, &poses, 1).unwrap();
        let mut grads = p.zeros_like();
        let mut cg = CanonicalGrads::zeros(model.gaussians.len(), model.bones());
        let mut pg = PoseGrads::zeros(3, model.bones());
        model
            .frame_backward(&c, &f, &pr.0, &pr.1, &pr.2, &mut cg, &mut pg, &mut grads)
            .unwrap();
        let (_, trunk) = model
            .poses_backward(&poses, &pg, &mut grads)
            .unwrap()
            .unwrap();
        // Check a handful of the trunk's last-layer weights.
        let len = trunk.len();
        for idx in [len - 1, len - 7, len - 300] {
            let h = 1e-6;
            let mut at = |d: f64| {
                if let Motion::Network(net) = &mut model.motion {
                    net.trunk.params[idx] += d;
                }
                let v = value(&model, &p, &pr);
                if let Motion::Network(net) = &mut model.motion {
                    net.trunk.params[idx] -= d;
                }
                v
            };
            let numeric = (at(h) - at(-h)) / (2.0 * h);
            assert!(
                (numeric - trunk[idx]).abs() <= 1e-6 * (1.0 + numeric.abs()),
                "{idx}: {numeric} vs {}",
                trunk[idx]
            );
        }
    }
}
