//! Parameter initialisation and the Adam loop shared by warm-up and
//! refinement.

use glam::{Mat3, Quat, Vec3};
use rayon::prelude::*;

use super::model::{Batch, Breakdown, DataTarget, GateMode, Model, Weights};
use super::rigid_fit::{fit_rigid, is_well_posed};
use crate::error::{Error, Result};
use crate::job::Job;
use crate::optim::{Adam, ParamGroupConfig, Schedule};
use crate::skel::rot::{matrix_to_axis_angle, mm, mtm, M3};
use crate::skel::{Affine, V3};

/// The affine map `x -> q x + t`.
pub fn affine_from(q: Quat, t: Vec3) -> Affine<f32> {
    let m = Mat3::from_quat(q);
    // Affine stores rows: m[r][c].
    Affine {
        m: std::array::from_fn(|r| std::array::from_fn(|c| m.col(c)[r])),
        t: [t.x, t.y, t.z],
    }
}

/// Sets the model's rotations and root so that each bone's world skinning
/// transform matches `target[s * bones + b]` as closely as the model allows:
/// the root transform takes the root bone's target exactly, every other
/// bone the rotation part of its target relative to its posed parent
/// (translations follow from the kinematic chain).
pub fn set_from_world(model: &mut Model, target: &[Affine<f32>]) -> Result<()> {
    let nb = model.bone_count;
    let samples = model.sample_count();
    if target.len() != nb * samples {
        return Err(Error::input(
            "world transforms do not match bones x samples",
        ));
    }
    let root_bone = (0..nb)
        .find(|&b| model.rig.parents[b].is_none())
        .unwrap_or(0);
    for s in 0..samples {
        let tgt = &target[s * nb..(s + 1) * nb];
        // T0 = the root bone's world skinning (its own rotation is identity,
        // so its skinning matrix in root space is the identity).
        let t0 = tgt[root_bone];
        let aa = matrix_to_axis_angle(&orthonormalise(&t0.m));
        model.root[s * 6..s * 6 + 3].copy_from_slice(&aa);
        model.root[s * 6 + 3..s * 6 + 6].copy_from_slice(&t0.t);
        // Parents first: G_b.m = G_p.m * Q_b * R_b with Q_b the rest
        // relative rotation; the target gives G_b.m = T0.m^T * S_b.m * A_b.m.
        let mut g_m: Vec<M3<f32>> = vec![[[0.0; 3]; 3]; nb];
        for b in 0..nb {
            let rest_rel = model.rig.parent_from_bone_rest[b].m;
            let bind = model.rig.bone_from_armature_rest[b];
            let a_m = inverse_rotation(&bind.m);
            let want = mm(&mtm(&t0.m, &tgt[b].m), &a_m);
            let r = match model.rig.parents[b] {
                None => [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                Some(p) => mtm(&mm(&g_m[p], &rest_rel), &want),
            };
            let r = if model.rig.parents[b].is_none() {
                r
            } else {
                orthonormalise(&r)
            };
            let aa = if model.rig.parents[b].is_none() {
                [0.0; 3]
            } else {
                matrix_to_axis_angle(&r)
            };
            model.rotations[(s * nb + b) * 3..(s * nb + b) * 3 + 3].copy_from_slice(&aa);
            let (rm, _) = crate::skel::rot::axis_angle_to_matrix(aa);
            g_m[b] = match model.rig.parents[b] {
                None => mm(&rest_rel, &rm),
                Some(p) => mm(&mm(&g_m[p], &rest_rel), &rm),
            };
        }
    }
    Ok(())
}

/// The inverse of a rotation block (its transpose); bind matrices here are
/// rigid.
fn inverse_rotation(m: &M3<f32>) -> M3<f32> {
    std::array::from_fn(|r| std::array::from_fn(|c| m[c][r]))
}

/// The nearest rotation to `m` (polar factor through a quaternion fit).
fn orthonormalise(m: &M3<f32>) -> M3<f32> {
    let cols = Mat3::from_cols(
        Vec3::new(m[0][0], m[1][0], m[2][0]),
        Vec3::new(m[0][1], m[1][1], m[2][1]),
        Vec3::new(m[0][2], m[1][2], m[2][2]),
    );
    let q = Quat::from_mat3(&cols).normalize();
    let r = Mat3::from_quat(q);
    std::array::from_fn(|row| std::array::from_fn(|c| r.col(c)[row]))
}

/// Least spread across its main axis (about `l2 / l1` of the weighted
/// covariance) that a bone's support must have for a rigid fit.
const WELL_POSED_RATIO: f64 = 1e-4;

/// Per sample and bone, the weighted least-squares rigid motion (Horn's
/// method) of the vertices the bone's dense nodes' RBF kernels cover,
/// weighted by the summed skin weight (`motions[s][b]`). `None` where the
/// bone has too little support (under four vertices, half a vertex of
/// summed weight, or all on one line) or the sample has no vertex targets
/// (an empty `frames[s]`).
pub fn rigid_bone_motions(
    model: &Model,
    rest: &[Vec3],
    frames: &[Vec<Vec3>],
) -> Result<Vec<Vec<Option<super::pivots::Rigid>>>> {
    let nb = model.bone_count;
    let mut support: Vec<Vec<(usize, f32)>> = vec![Vec::new(); nb];
    for (v, per_bone) in model.bone_weights(rest)?.into_iter().enumerate() {
        for (b, w) in per_bone {
            if w > 1e-3 {
                support[b as usize].push((v, w));
            }
        }
    }
    // Bones whose support would leave their turn undetermined (all on a
    // line) get no motion of their own; their children's and parents' fits
    // stand.
    let posed: Vec<bool> = support
        .iter()
        .map(|sup| {
            let a: Vec<Vec3> = sup.iter().map(|&(v, _)| rest[v]).collect();
            let w: Vec<f32> = sup.iter().map(|x| x.1).collect();
            is_well_posed(&a, &w, WELL_POSED_RATIO)
        })
        .collect();
    let samples = model.sample_count();
    Ok((0..samples)
        .into_par_iter()
        .map(|s| {
            let frame = match frames.get(s) {
                Some(f) if f.len() == rest.len() => f,
                _ => return vec![None; nb],
            };
            (0..nb)
                .map(|b| {
                    let sup = &support[b];
                    let total: f32 = sup.iter().map(|x| x.1).sum();
                    if sup.len() < 4 || total <= 0.5 || !posed[b] {
                        return None;
                    }
                    let a: Vec<Vec3> = sup.iter().map(|&(v, _)| rest[v]).collect();
                    let q: Vec<Vec3> = sup.iter().map(|&(v, _)| frame[v]).collect();
                    let w: Vec<f32> = sup.iter().map(|x| x.1).collect();
                    fit_rigid(&a, &q, &w)
                })
                .collect()
        })
        .collect())
}

/// Initialises an example-motion model by rigid fits: every bone's motion
/// is its [`rigid_bone_motions`] fit; bones without enough support inherit
/// their parent's, a root without support the whole mesh's. Then [`set_from_world`] turns those into rotations. (The
/// paper optimises from rest under SDS; with an example motion the data
/// term is known, and starting near its optimum saves most of the
/// optimisation.) Samples with no vertex targets get the rest pose.
pub fn init_from_example(model: &mut Model, rest: &[Vec3], frames: &[Vec<Vec3>]) -> Result<()> {
    let nb = model.bone_count;
    let motions = rigid_bone_motions(model, rest, frames)?;
    let parents = &model.rig.parents;
    let all = vec![1.0f32; rest.len()];
    let mut flat: Vec<Affine<f32>> = Vec::with_capacity(motions.len() * nb);
    for (s, sample) in motions.iter().enumerate() {
        let first = flat.len();
        // A root without support of its own takes the whole mesh's rigid
        // motion: left at rest, it would leave every bone to chase a
        // travelling mesh by gradient steps.
        let whole = || {
            frames
                .get(s)
                .filter(|f| f.len() == rest.len())
                .and_then(|f| fit_rigid(rest, f, &all))
                .map_or(Affine::identity(), |(q, t)| affine_from(q, t))
        };
        for b in 0..nb {
            let world = match (sample[b], parents[b]) {
                (Some((q, t)), _) => affine_from(q, t),
                (None, Some(p)) => flat[first + p],
                (None, None) => whole(),
            };
            flat.push(world);
        }
    }
    set_from_world(model, &flat)
}

/// One optimisation stage's settings.
#[derive(Debug, Clone)]
pub struct Stage {
    pub name: &'static str,
    pub steps: usize,
    pub lr_kinematics: f64,
    pub lr_kinematics_schedule: Schedule,
    pub lr_logits: f64,
    /// Learning rate of the rest heads when the model learns them
    /// ([`Model::head_learning`]); constant.
    pub lr_heads: f64,
    pub weights: Weights,
    pub batch_size: usize,
    pub crossing_samples_per_step: usize,
    pub seed: u64,
    /// Fraction of the stage's first steps whose rendered silhouettes are
    /// soft (a wide basin while the fit is far off; antialiased after).
    pub soft_fraction: f32,
}

/// Result of a stage: first and last loss breakdowns.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct StageLog {
    pub steps: usize,
    pub first: Breakdown,
    pub last: Breakdown,
}

/// Runs Adam on the model (groups: rotations, root, radii, logits) for a
/// stage, reporting progress and honouring cancellation.
pub fn optimise(
    model: &mut Model,
    rest: &[Vec3],
    target: &DataTarget<'_>,
    stage: &Stage,
    job: &Job,
) -> Result<StageLog> {
    job.stage(stage.name);
    let kin = ParamGroupConfig::new("rotations", stage.lr_kinematics)
        .with_schedule(stage.lr_kinematics_schedule);
    let root = ParamGroupConfig::new("root", stage.lr_kinematics)
        .with_schedule(stage.lr_kinematics_schedule);
    let radii = ParamGroupConfig::new("radii", stage.lr_kinematics)
        .with_schedule(stage.lr_kinematics_schedule);
    let logits = ParamGroupConfig::new("logits", stage.lr_logits);
    let heads = ParamGroupConfig::new("heads", stage.lr_heads);
    let mut adam = Adam::new(vec![kin, root, radii, logits, heads])?;
    let learn_heads = model.head_learning.is_some() && stage.lr_heads > 0.0;
    let mut log = StageLog {
        steps: stage.steps,
        ..StageLog::default()
    };
    let samples = model.sample_count();
    let gated = model.gate_of.is_some();
    for step in 0..stage.steps {
        let step_seed = stage
            .seed
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(step as u64);
        // A render needs whole triangles: rendered terms pose every vertex.
        let batch_size = if target.images.is_empty() {
            stage.batch_size
        } else {
            0
        };
        let batch = Batch::draw(rest.len(), batch_size, step_seed);
        let step_target = DataTarget {
            step_seed: step_seed ^ 0x1A6E,
            soft: (step as f32) < stage.soft_fraction * stage.steps as f32,
            ..*target
        };
        let crossing: Vec<usize> = (0..stage.crossing_samples_per_step.min(samples))
            .map(|i| ((step_seed as usize).wrapping_add(i * 7919)) % samples.max(1))
            .collect();
        let gates = if gated {
            GateMode::Sampled(step_seed ^ 0xA5A5)
        } else {
            GateMode::Deterministic
        };
        // Eq. 14 at Table S3's weight (1e4) is a near-hard constraint: as a
        // gradient term its oscillation around equal logits swamps Adam's
        // second moments, so the consistent sparsity bias alone drives the
        // logits and whole limbs get pruned (measured: quadruped legs). It
        // is applied instead as its limit, a projection of mutual mirror
        // pairs onto equal logits after each step; its value is logged.
        let weights = Weights {
            sym: 0.0,
            ..stage.weights
        };
        let (mut loss, grads) =
            model.evaluate(rest, &step_target, &batch, &weights, gates, &crossing)?;
        if gated && stage.weights.sym > 0.0 {
            let (v, _) = crate::loss::gates::symmetry_loss(&model.logits, &model.mirror)?;
            loss.sym = v as f64;
        }
        if !loss.total.is_finite() {
            return Err(Error::numerical(format!(
                "{}: the loss became non-finite at step {step}",
                stage.name
            )));
        }
        if step == 0 {
            log.first = loss;
        }
        log.last = loss;
        adam.step(0, &mut model.rotations, &grads.rotations)?;
        adam.step(1, &mut model.root, &grads.root)?;
        adam.step(2, &mut model.radii, &grads.radii)?;
        // Radii stay positive: the RBF kernel needs r > 0.
        for r in &mut model.radii {
            *r = r.max(1e-4);
        }
        if gated {
            adam.step(3, &mut model.logits, &grads.logits)?;
            if stage.weights.sym > 0.0 {
                project_mirror_pairs(&mut model.logits, &model.mirror);
            }
        }
        if learn_heads {
            let mut flat: Vec<f32> = model.heads().iter().flatten().copied().collect();
            let grad: Vec<f32> = grads.heads.iter().flatten().copied().collect();
            adam.step(4, &mut flat, &grad)?;
            let mut heads: Vec<V3<f32>> = flat.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
            if let Some(hl) = &model.head_learning {
                mirror_heads(&mut heads, &hl.mirror_pairs);
                let (lo, hi) = hl.bounds;
                for h in &mut heads {
                    for c in 0..3 {
                        h[c] = h[c].clamp(lo[c], hi[c]);
                    }
                }
            }
            model.set_heads(&heads)?;
        }
        job.step(step + 1, stage.steps)?;
    }
    Ok(log)
}

/// Makes each pair `(a, b)` of heads mirror images across x = 0 (the
/// normalised frame's mirror plane), at the mean of `a` and `b`'s mirror:
/// the closest symmetric pair.
pub fn mirror_heads(heads: &mut [V3<f32>], pairs: &[(usize, usize)]) {
    for &(a, b) in pairs {
        let (ha, hb) = (heads[a], heads[b]);
        let x = 0.5 * (ha[0] - hb[0]);
        let y = 0.5 * (ha[1] + hb[1]);
        let z = 0.5 * (ha[2] + hb[2]);
        heads[a] = [x, y, z];
        heads[b] = [-x, y, z];
    }
}

/// Sets the logits of every mutual mirror pair (`M(M(n)) = n`, Eq. 14's
/// pairs) to their mean: the minimiser of `L_sym` over each pair with the
/// pair's sum fixed. Joints whose mirror is not mutual are left alone.
pub fn project_mirror_pairs(logits: &mut [f32], mirror: &[usize]) {
    for n in 0..logits.len() {
        let m = mirror[n];
        if m > n && m < logits.len() && mirror[m] == n {
            let mean = 0.5 * (logits[n] + logits[m]);
            logits[n] = mean;
            logits[m] = mean;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_projection_equalises_mutual_pairs_only() {
        // 0 <-> 1 mutual, 2 -> 1 one-way, 3 on the plane (its own mirror).
        let mirror = vec![1, 0, 1, 3];
        let mut logits = vec![1.0f32, 3.0, -5.0, 7.0];
        project_mirror_pairs(&mut logits, &mirror);
        assert_eq!(logits, vec![2.0, 2.0, -5.0, 7.0]);
        // Eq. 14 over the mutual pair is now zero; the pair's sum is kept.
        let (v, _) = crate::loss::gates::symmetry_loss(&logits[..2], &[1, 0]).unwrap();
        assert_eq!(v, 0.0);
    }
}
