//! Motion-transfer pairs with known answers (MorphGS Table A7's protocol):
//! a source character of known skeleton and motion filmed by a fixed
//! camera, a target of other proportions, and the scores that compare the
//! adapted target with the source.

use glam::{DMat3, DVec3, Mat4, Vec3};
use limber_core::error::Result;
use limber_core::job::Job;
use limber_core::mesh::TriMesh;
use limber_core::pipeline::transfer_motion::{Config, Input, Output, Report};
use limber_core::skel::fk::{clip_forward, FkRig, Pose};

use crate::synth::Character;
use crate::video::{bone_colours, case_of};

/// A source video and the target to move with it.
pub struct Pair {
    pub name: String,
    pub input: Input,
    /// The source's rest joints (heads), object space: the truth of the
    /// adapted skeleton.
    pub source_rest: Vec<Vec3>,
    /// The source's joints per frame, object space.
    pub source_joints: Vec<Vec<Vec3>>,
    /// The target's own rest joints.
    pub target_rest: Vec<Vec3>,
    /// The target's joints replaying the source's clip (joints by name,
    /// the target's proportions): the copy-rotations floor.
    pub retargeted_joints: Vec<Vec<Vec3>>,
    /// `L_char`: cube root of the source mesh's volume.
    pub l_char: f64,
}

/// Enclosed volume of a closed mesh (divergence theorem, absolute).
pub fn volume(mesh: &TriMesh) -> f64 {
    let mut v = 0.0;
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.positions[i as usize].as_dvec3());
        v += a.dot(b.cross(c)) / 6.0;
    }
    v.abs()
}

/// Joint heads of `c`'s skeleton playing `c`'s clip, per frame.
pub fn clip_joints(c: &Character) -> Result<Vec<Vec<Vec3>>> {
    let rig = FkRig::<f32>::new(&c.skeleton)?;
    let poses: Vec<Pose<f32>> = (0..c.clip.len()).map(|t| c.clip.pose(t)).collect();
    let tapes = clip_forward(&rig, &poses, &rig.rest_lengths)?;
    Ok(tapes
        .iter()
        .map(|tape| {
            tape.fk
                .root_from_bone
                .iter()
                .map(|g| Vec3::from_array(tape.world_from_root.apply(g.t)))
                .collect()
        })
        .collect())
}

fn rest_joints(c: &Character) -> Vec<Vec3> {
    c.skeleton
        .armature_from_bone_rest
        .iter()
        .map(|m| m.w_axis.truncate())
        .collect()
}

/// The pair of `target` moved by a video of `source` (the same skeleton's
/// names, other proportions) at `resolution` pixels square, the camera
/// framing the source, the target standing at the same origin.
pub fn pair(name: &str, target: &Character, source: &Character, resolution: u32) -> Result<Pair> {
    let video = case_of(
        &source.mesh,
        &source.skeleton,
        &source.weights,
        bone_colours(source),
        source.frames.clone(),
        source.clip.fps,
        resolution,
    )?;
    let input = Input {
        mesh: target.mesh.clone(),
        skeleton: target.skeleton.clone(),
        weights: target.weights.clone(),
        colours: bone_colours(target),
        camera: video.input.camera.clone(),
        world_from_object: Mat4::IDENTITY,
        video: video.input.video,
    };
    let retarget = Character {
        clip: source.clip.clone(),
        ..target.clone()
    };
    Ok(Pair {
        name: name.into(),
        input,
        source_rest: rest_joints(source),
        source_joints: clip_joints(source)?,
        target_rest: rest_joints(target),
        retargeted_joints: clip_joints(&retarget)?,
        l_char: volume(&source.mesh).cbrt(),
    })
}

/// Table A7's skeleton scores and the motion's.
#[derive(Debug, Clone)]
pub struct Scores {
    /// Rest-pose MPJPE / L_char after root alignment.
    pub mpjpe: f64,
    /// The same after root alignment and the best global scale about the
    /// root (what Sec. D's Proposition 1 says a monocular video
    /// determines: the proportions up to one scale).
    pub mpjpe_scaled: f64,
    pub pck10: f64,
    pub pck20: f64,
    /// Mean |adapted - true| / true bone length, %.
    pub bone_length_error: f64,
    /// Per-frame joint error after one similarity over all frames, / L_char.
    pub motion_error: f64,
    /// Mean norm of the joints' third difference, / L_char.
    pub jitter: f64,
    pub true_jitter: f64,
}

/// Rest-skeleton scores of `joints` against `truth` (roots aligned: both
/// translated so that joint 0 sits at the origin).
pub fn skeleton_scores(
    joints: &[Vec3],
    truth: &[Vec3],
    parents: &[Option<usize>],
    l: f64,
) -> (f64, f64, f64, f64) {
    let (a0, b0) = (joints[0], truth[0]);
    let errors: Vec<f64> = joints
        .iter()
        .zip(truth)
        .map(|(a, b)| f64::from(((*a - a0) - (*b - b0)).length()) / l)
        .collect();
    let n = errors.len() as f64;
    let mpjpe = errors.iter().sum::<f64>() / n;
    let pck = |t: f64| errors.iter().filter(|&&e| e < t).count() as f64 / n;
    let mut bl = Vec::new();
    for (b, p) in parents.iter().enumerate() {
        if let Some(p) = *p {
            let want = f64::from((truth[b] - truth[p]).length());
            if want > 1e-6 {
                let got = f64::from((joints[b] - joints[p]).length());
                bl.push(100.0 * (got - want).abs() / want);
            }
        }
    }
    let bone = bl.iter().sum::<f64>() / bl.len().max(1) as f64;
    (mpjpe, pck(0.1), pck(0.2), bone)
}

/// The similarity `x -> s R x + t` that best maps `a` onto `b` in least
/// squares (Horn's quaternion method; Umeyama's scale).
pub fn similarity(a: &[DVec3], b: &[DVec3]) -> (f64, DMat3, DVec3) {
    let n = a.len().max(1) as f64;
    let ca = a.iter().copied().sum::<DVec3>() / n;
    let cb = b.iter().copied().sum::<DVec3>() / n;
    let mut s = [[0.0f64; 3]; 3];
    let mut var_a = 0.0;
    for (p, q) in a.iter().zip(b) {
        let (p, q) = (*p - ca, *q - cb);
        var_a += p.length_squared();
        for i in 0..3 {
            for j in 0..3 {
                s[i][j] += p[i] * q[j];
            }
        }
    }
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
    let mut m = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    // Jacobi eigen-decomposition of the symmetric 4x4.
    let mut v = [[0.0f64; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _ in 0..60 {
        for p in 0..4 {
            for q in p + 1..4 {
                if m[p][q].abs() < 1e-15 {
                    continue;
                }
                let theta = (m[q][q] - m[p][p]) / (2.0 * m[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let sn = t * c;
                for k in 0..4 {
                    let (mkp, mkq) = (m[k][p], m[k][q]);
                    m[k][p] = c * mkp - sn * mkq;
                    m[k][q] = sn * mkp + c * mkq;
                }
                for k in 0..4 {
                    let (mpk, mqk) = (m[p][k], m[q][k]);
                    m[p][k] = c * mpk - sn * mqk;
                    m[q][k] = sn * mpk + c * mqk;
                }
                for row in v.iter_mut() {
                    let (vp, vq) = (row[p], row[q]);
                    row[p] = c * vp - sn * vq;
                    row[q] = sn * vp + c * vq;
                }
            }
        }
    }
    let best = (0..4)
        .max_by(|&i, &j| m[i][i].total_cmp(&m[j][j]))
        .unwrap_or(0);
    let q = glam::DQuat::from_xyzw(v[1][best], v[2][best], v[3][best], v[0][best]).normalize();
    let r = DMat3::from_quat(q);
    let mut dot = 0.0;
    for (p, qq) in a.iter().zip(b) {
        dot += (r * (*p - ca)).dot(*qq - cb);
    }
    let scale = if var_a > 0.0 { dot / var_a } else { 1.0 };
    (scale, r, cb - scale * (r * ca))
}

/// Mean joint error over frames after one similarity (all frames
/// together), / `l`.
pub fn motion_error(result: &[Vec<Vec3>], truth: &[Vec<Vec3>], l: f64) -> f64 {
    let a: Vec<DVec3> = result.iter().flatten().map(|p| p.as_dvec3()).collect();
    let b: Vec<DVec3> = truth.iter().flatten().map(|p| p.as_dvec3()).collect();
    let (s, r, t) = similarity(&a, &b);
    a.iter()
        .zip(&b)
        .map(|(p, q)| (s * (r * *p) + t - *q).length())
        .sum::<f64>()
        / a.len().max(1) as f64
        / l
}

/// Mean norm of the joints' third difference over frames, / `l`.
pub fn joint_jitter(frames: &[Vec<Vec3>], l: f64) -> f64 {
    let mut s = 0.0;
    let mut n = 0usize;
    for k in 3..frames.len() {
        for j in 0..frames[k].len() {
            let d =
                frames[k][j] - 3.0 * frames[k - 1][j] + 3.0 * frames[k - 2][j] - frames[k - 3][j];
            s += f64::from(d.length());
            n += 1;
        }
    }
    s / n.max(1) as f64 / l
}

/// Scores of a result (adapted rest heads and posed joints) on `pair`.
pub fn scores_of(pair: &Pair, rest: &[Vec3], joints: &[Vec<Vec3>]) -> Scores {
    let parents = &pair.input.skeleton.parents;
    let (mpjpe, pck10, pck20, bone) =
        skeleton_scores(rest, &pair.source_rest, parents, pair.l_char);
    // Least-squares scale of the root-relative joints onto the truth's.
    let (a0, b0) = (rest[0].as_dvec3(), pair.source_rest[0].as_dvec3());
    let (mut num, mut den) = (0.0, 0.0);
    for (a, b) in rest.iter().zip(&pair.source_rest) {
        let (a, b) = (a.as_dvec3() - a0, b.as_dvec3() - b0);
        num += a.dot(b);
        den += a.length_squared();
    }
    let k = if den > 0.0 { num / den } else { 1.0 };
    let mpjpe_scaled = rest
        .iter()
        .zip(&pair.source_rest)
        .map(|(a, b)| ((a.as_dvec3() - a0) * k - (b.as_dvec3() - b0)).length())
        .sum::<f64>()
        / rest.len().max(1) as f64
        / pair.l_char;
    Scores {
        mpjpe,
        mpjpe_scaled,
        pck10,
        pck20,
        bone_length_error: bone,
        motion_error: motion_error(joints, &pair.source_joints, pair.l_char),
        jitter: joint_jitter(joints, pair.l_char),
        true_jitter: joint_jitter(&pair.source_joints, pair.l_char),
    }
}

/// Runs the pipeline on `pair` and scores it.
pub fn score(pair: &Pair, config: &Config) -> Result<(Scores, Output, Report)> {
    score_with(pair, config, None)
}

/// [`score`] with a correspondence provider for L_keyp.
pub fn score_with(
    pair: &Pair,
    config: &Config,
    correspondences: Option<&dyn limber_core::pipeline::transfer_motion::CorrespondenceProvider>,
) -> Result<(Scores, Output, Report)> {
    let (out, report) = limber_core::pipeline::transfer_motion::run_with(
        &pair.input,
        config,
        correspondences,
        &Job::new(),
    )?;
    let rest: Vec<Vec3> = out
        .armature_from_bone_rest
        .iter()
        .map(|m| m.w_axis.truncate())
        .collect();
    Ok((scores_of(pair, &rest, &out.joints), out, report))
}

/// The floor: the unadapted target replaying the source's true clip.
pub fn floor(pair: &Pair) -> Scores {
    scores_of(pair, &pair.target_rest, &pair.retargeted_joints)
}

/// A real character of `tests/fixtures` (its own skin, merged meshes) as a
/// [`Character`] playing `frames` evenly spaced keys of its clip named like
/// `clip`, re-expressed in the core's FK (per frame the root's world
/// transform as `T0` and every other joint's rotation relative to its rest
/// in its own frame, from the joints' world transforms at each key; only
/// the rotation between a joint and its parent is kept, so the
/// character's frames are what the core's FK of that clip gives): a source of known skeleton and motion that can be
/// [`crate::synth::stretched`].
pub fn asset_character(file: &str, clip: &str, frames: usize) -> Result<Character> {
    use limber_core::io::gltf::ReadOptions;
    use limber_core::io::gltf_edit::Source;
    use limber_core::pipeline::animate_from_video::gltf_io::rig_from_source;
    use limber_core::pipeline::rig_from_motion::gltf_io::joint_world_transforms;

    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(file);
    let source = Source::read(&path, &ReadOptions::default())?;
    let rig = rig_from_source(&source)?;
    let scene = source.scene();
    let found = scene
        .clips
        .iter()
        .find(|c| c.name.contains(clip))
        .ok_or_else(|| limber_core::Error::input(format!("{file} has no clip like {clip:?}")))?;
    let sk = &scene.skeletons[rig.skeleton_index];
    let keys = found.times.len();
    if keys < frames || frames < 2 {
        return Err(limber_core::Error::input(format!(
            "{file}: {keys} keys for {frames} frames"
        )));
    }
    // Limber bone b is file joint order_of[b] (by name).
    let order_of: Vec<usize> = rig
        .skeleton
        .names
        .iter()
        .map(|n| sk.joint_names.iter().position(|m| m == n).unwrap_or(0))
        .collect();
    let a = &rig.skeleton.armature_from_bone_rest;
    let nb = rig.skeleton.len();
    let mut clip_out = crate::synth::Clip {
        rotations: Vec::with_capacity(frames),
        root_rotation: Vec::with_capacity(frames),
        root_translation: Vec::with_capacity(frames),
        fps: 0.0,
    };
    for i in 0..frames {
        let k = i * (keys - 1) / (frames - 1);
        let world = joint_world_transforms(sk, rig.skeleton_index, found, k);
        let w: Vec<Mat4> = order_of.iter().map(|&j| world[j]).collect();
        let mut rotations = vec![[0.0f32; 3]; nb];
        let mut root = None;
        for b in 0..nb {
            match rig.skeleton.parents[b] {
                None => {
                    if root.is_none() {
                        root = Some(w[b] * a[b].inverse());
                    }
                }
                Some(p) => {
                    let rest_rel = a[p].inverse() * a[b];
                    let posed_rel = w[p].inverse() * w[b];
                    let q = glam::Mat3::from_mat4(rest_rel).transpose()
                        * glam::Mat3::from_mat4(posed_rel);
                    rotations[b] = glam::Quat::from_mat3(&q)
                        .normalize()
                        .to_scaled_axis()
                        .to_array();
                }
            }
        }
        let t0 = root.unwrap_or(Mat4::IDENTITY);
        let (_, r0, t) = t0.to_scale_rotation_translation();
        clip_out.rotations.push(rotations);
        clip_out.root_rotation.push(r0.to_scaled_axis().to_array());
        clip_out.root_translation.push(t.to_array());
    }
    let span = found.times[keys - 1] - found.times[0];
    clip_out.fps = (frames - 1) as f32 / span.max(1e-3);
    crate::synth::play(
        file,
        rig.mesh.clone(),
        rig.skeleton.clone(),
        rig.weights.clone(),
        clip_out,
    )
}

/// Exact 2D correspondences for L_keyp: every `stride`-th target vertex at
/// the pixel where the source's same vertex projects (a pair of one
/// topology, as [`crate::synth::stretched`] makes): the bound of what a
/// feature matcher can give.
pub struct ExactCorrespondences {
    pub matches: Vec<Vec<limber_core::pipeline::transfer_motion::Correspondence>>,
}

impl ExactCorrespondences {
    pub fn of(
        source: &Character,
        camera: &limber_core::render::Camera,
        stride: usize,
    ) -> Result<Self> {
        let view = camera.view()?;
        let matches = source
            .frames
            .iter()
            .map(|f| {
                (0..f.len())
                    .step_by(stride.max(1))
                    .map(|v| {
                        let s = view.project_point(f[v].as_dvec3().to_array());
                        limber_core::pipeline::transfer_motion::Correspondence {
                            vertex: v as u32,
                            pixel: [s[0], s[1]],
                        }
                    })
                    .collect()
            })
            .collect();
        Ok(Self { matches })
    }
}

impl limber_core::pipeline::transfer_motion::CorrespondenceProvider for ExactCorrespondences {
    fn name(&self) -> &str {
        "exact correspondences"
    }

    fn frames(&self) -> usize {
        self.matches.len()
    }

    fn correspondences(
        &self,
        frame: usize,
    ) -> Result<Vec<limber_core::pipeline::transfer_motion::Correspondence>> {
        Ok(self.matches[frame].clone())
    }
}
