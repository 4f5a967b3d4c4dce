//! Motion transfer (paper 004, MorphGS): a video's motion onto a rigged
//! target of other proportions, its skeleton adapted.
//!
//! Stages, in the order [`run`] calls them:
//! - `validate`: every input check, before any work;
//! - `initialise`: the target's Gaussians ([`gaussians`]), the global
//!   scale from the first mask's area, per-frame alignment translations
//!   from the masks' centroids (animate from video's initialiser), the
//!   pose network near the rest pose;
//! - `optimise` ([`model`], [`objective`]): Eq. 1-5 for
//!   `Config::iterations` steps, each on `frames_per_step` frames, the
//!   offsets frozen in stage 1 (Sec. D.4);
//! - `evaluate`: per-frame silhouette IoU against the masks.

pub mod alignment;
pub mod config;
pub mod gaussians;
pub mod gltf_io;
pub mod model;
pub mod objective;

use std::time::Instant;

use glam::{Mat4, Vec3};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::job::Job;
use crate::mesh::TriMesh;
use crate::optim::{Adam, ParamGroupConfig, Schedule};
use crate::pipeline::animate_from_video::{self as afv, render::Look, Video};
use crate::render::{Camera, EdgeTopology};
use crate::skel::{Skeleton, SparseWeights};

use alignment::AlignmentBasis;
pub use config::{Config, PoseModel};
use gaussians::RestGaussians;
use model::{CanonicalGrads, Model, Motion, PoseGrads};
use objective::{LossTerms, Targets, Weights};

/// One 2D correspondence of L_keyp: target mesh vertex `vertex` seen at
/// `pixel` (x right, y down, pixel centres at `i + 0.5`) of a source frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    pub vertex: u32,
    pub pixel: [f64; 2],
}

/// Where L_keyp's matches come from (MorphGS: Geo-Aware features matched
/// between the source frames and the target's renders, a pretrained
/// network; the classical default is none, and `lambda_keyp` then has no
/// effect). A provider returns, per source frame, the target vertices it
/// matched and the pixels they were matched to.
pub trait CorrespondenceProvider: Sync {
    /// Shown in reports and messages.
    fn name(&self) -> &str;
    /// Frames the provider covers (must equal the video's).
    fn frames(&self) -> usize;
    /// Frame `frame`'s matches (may be empty).
    fn correspondences(&self, frame: usize) -> Result<Vec<Correspondence>>;
}

/// Everything the pipeline needs.
#[derive(Debug, Clone)]
pub struct Input {
    /// The target's mesh at rest (its bind pose), in the armature's object
    /// space (Blender axes).
    pub mesh: TriMesh,
    /// The target's rig: `armature_from_bone_rest` in the same space.
    pub skeleton: Skeleton,
    pub weights: SparseWeights<f32>,
    /// Linear RGB per vertex (texture, COLOR_0 or base colour).
    pub colours: Vec<[f32; 3]>,
    /// The source video's camera, in the world the target stands in.
    pub camera: Camera,
    /// The target's placement in the camera's world.
    pub world_from_object: Mat4,
    /// The source video (another character).
    pub video: Video,
}

/// The adapted target and its motion.
#[derive(Debug, Clone)]
pub struct Output {
    /// `s_global`.
    pub global_scale: f32,
    /// Per bone `s l_b / l⁰_b`, the adapted length over the target's (1
    /// for roots and bones without length).
    pub length_ratio: Vec<f32>,
    /// The adapted rest pose (same bones, names and hierarchy; rotations
    /// at rest, heads `s h_b(l)`), object space.
    pub armature_from_bone_rest: Vec<Mat4>,
    /// Mesh vertices at the adapted rest, without offsets: `s p_k(l)`.
    pub rest_vertices: Vec<Vec3>,
    /// Per mesh vertex the offset `s o_k` (the shape key).
    pub offsets: Vec<Vec3>,
    /// Per frame the root transform `T0 = [R(ω) | τ + R(ω) δ]` applied to
    /// the adapted armature: axis-angle and translation, object space.
    pub root_rotation: Vec<[f32; 3]>,
    pub root_translation: Vec<[f32; 3]>,
    /// Per frame, per bone, the local rotation (axis-angle) in the bone's
    /// rest frame (Blender's pose-bone convention, [`crate::skel::fk`]).
    pub rotations: Vec<Vec<[f32; 3]>>,
    /// Per frame the posed joint heads, object space.
    pub joints: Vec<Vec<Vec3>>,
    /// Per frame the posed mesh vertices (offsets applied), object space.
    pub vertices: Vec<Vec<Vec3>>,
}

/// Time spent in one stage.
#[derive(Debug, Clone, Serialize)]
pub struct StageTiming {
    pub stage: String,
    pub seconds: f64,
}

/// One bone's adaptation.
#[derive(Debug, Clone, Serialize)]
pub struct BoneLength {
    pub bone: String,
    /// Parent-head to head distance of the target, metres (0 for roots).
    pub rest: f64,
    /// The same distance adapted (`s l_b`).
    pub adapted: f64,
    /// `adapted / rest` (the global scale for bones without length).
    pub ratio: f64,
}

/// What happened, for the user and the quality tables.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub frames: usize,
    pub gaussians: usize,
    pub vertices: usize,
    pub bones: usize,
    pub pose_model: PoseModel,
    pub global_scale: f64,
    pub initial_scale: f64,
    pub bone_lengths: Vec<BoneLength>,
    pub timings: Vec<StageTiming>,
    /// Per frame silhouette IoU of the adapted, posed target.
    pub iou: Vec<f64>,
    pub mean_iou: f64,
    /// Terms of the last step (unweighted).
    pub final_losses: LossTerms,
    /// Weighted total per step.
    pub loss_history: Vec<f64>,
    pub iterations: usize,
    pub stage1_iterations: usize,
    pub warnings: Vec<String>,
}

fn stage_timer(timings: &mut Vec<StageTiming>, stage: &str, start: Instant) {
    timings.push(StageTiming {
        stage: stage.into(),
        seconds: start.elapsed().as_secs_f64(),
    });
}

/// Bones with a parent and a length, whose segments carry Eq. 3's points.
fn segments(skeleton: &Skeleton, rest_lengths: &[f64]) -> Vec<(usize, usize)> {
    (0..skeleton.len())
        .filter_map(|b| {
            let p = skeleton.parents[b]?;
            (rest_lengths[b] > 0.0).then_some((p, b))
        })
        .collect()
}

/// Runs the pipeline (module doc) without correspondences (the classical
/// default). Every input check runs before any work.
pub fn run(input: &Input, config: &Config, job: &Job) -> Result<(Output, Report)> {
    run_with(input, config, None, job)
}

/// [`run`] with an optional correspondence provider for L_keyp. Its
/// matches are read and checked (frame count, vertex indices, finite
/// pixels) before any optimisation.
pub fn run_with(
    input: &Input,
    config: &Config,
    correspondences: Option<&dyn CorrespondenceProvider>,
    job: &Job,
) -> Result<(Output, Report)> {
    config.validate()?;
    let view = afv::validate_rig_and_video(&afv::RigAndVideo {
        mesh: &input.mesh,
        skeleton: &input.skeleton,
        weights: &input.weights,
        colours: &input.colours,
        camera: &input.camera,
        world_from_object: input.world_from_object,
        video: &input.video,
    })?;
    let frames = input.video.masks.len();
    let mut timings = Vec::new();
    let (lo, hi) = input.mesh.bounds();
    let diag = f64::from((hi - lo).length());
    let matches: Vec<Vec<Correspondence>> = match correspondences {
        None => vec![],
        Some(provider) => {
            if provider.frames() != frames {
                return Err(Error::input(format!(
                    "the correspondences ({}) cover {} frames but the video has {frames}",
                    provider.name(),
                    provider.frames()
                )));
            }
            let nv = input.mesh.vertex_count();
            let mut all = Vec::with_capacity(frames);
            for f in 0..frames {
                let m = provider.correspondences(f)?;
                if let Some(c) = m
                    .iter()
                    .find(|c| c.vertex as usize >= nv || !c.pixel.iter().all(|v| v.is_finite()))
                {
                    return Err(Error::Provider(format!(
                        "the correspondences ({}) of frame {f} match vertex {} at pixel {:?}; vertices must be below {nv} and pixels finite",
                        provider.name(),
                        c.vertex,
                        c.pixel
                    )));
                }
                all.push(m);
            }
            all
        }
    };

    job.stage("initialise");
    let t = Instant::now();
    let gaussians = RestGaussians::sample(
        &input.mesh,
        &input.weights,
        &input.colours,
        config.gaussians,
        config.seed,
    )?;
    let pairs = gaussians.neighbour_pairs(config.arap_neighbours)?;
    let look = Look {
        triangles: input.mesh.triangles.clone(),
        topology: EdgeTopology::new(&input.mesh.triangles, input.mesh.vertex_count())?,
        colours: input.colours.iter().flatten().copied().collect(),
        world_from_object: input.world_from_object,
    };
    // The global scale that gives the rest silhouette frame 0's area (a
    // silhouette's area grows with the square of the size).
    let rest = afv::render::render(
        &view,
        &look,
        &input.mesh.positions,
        afv::render::Silhouette::Antialiased,
    )?;
    let area = |v: &[f32]| v.iter().filter(|&&x| x > 0.5).count() as f64;
    let rest_area = area(&rest.silhouette);
    let initial_scale = if rest_area > 0.0 {
        (area(&input.video.masks[0]) / rest_area)
            .sqrt()
            .clamp(0.2, 5.0)
    } else {
        1.0
    };
    let scaled = TriMesh::new(
        input
            .mesh
            .positions
            .iter()
            .map(|&p| p * initial_scale as f32)
            .collect(),
        input.mesh.triangles.clone(),
    )?;
    let translations = afv::initial_root_translations(&view, &look, &scaled, &input.video.masks)?;
    let mut model = Model::new(
        &input.skeleton,
        gaussians,
        diag,
        input.world_from_object,
        frames,
        (config.pose_model == PoseModel::Network).then(|| config.octaves(frames)),
        config.seed,
    )?;
    let mut params = model.initial_params(initial_scale, &translations);
    let skeleton_points: Vec<Vec<[f64; 2]>> = input
        .video
        .masks
        .iter()
        .map(|m| {
            objective::mask_skeleton_points(m, view.width, view.height, config.chamfer_mask_points)
        })
        .collect::<Result<_>>()?;
    let segments = segments(&input.skeleton, &model.rig.rest_lengths);
    stage_timer(&mut timings, "initialise", t);

    job.stage("optimise");
    let t = Instant::now();
    let targets = Targets {
        view: &view,
        rgb: &input.video.rgb,
        masks: &input.video.masks,
        skeleton_points: &skeleton_points,
        segments: &segments,
        points_per_bone: config.chamfer_points_per_bone,
        pairs: &pairs,
        correspondences: &matches,
    };
    let weights = Weights {
        render: f64::from(config.lambda_render),
        keyp: f64::from(config.lambda_keyp),
        mask: f64::from(config.mask_weight),
        chamf: f64::from(config.lambda_chamf),
        arap: f64::from(config.lambda_arap),
        smooth: f64::from(config.lambda_smooth),
        trans: f64::from(config.lambda_trans),
    };
    let constant = |name: &str, lr: f64| ParamGroupConfig::new(name, lr);
    let mut adam = Adam::new(vec![
        constant("motion encoder", config.lr_motion),
        constant("motion trunk", config.lr_motion),
        constant("per-frame motion", config.lr_motion),
        constant("global scale", config.lr_scale),
        ParamGroupConfig::new("bone lengths", config.lr_lengths).with_schedule(Schedule::Step {
            factor: config.lr_decay_factor,
            every: config.lr_decay_every,
            start: config.lr_decay_start,
        }),
        constant("offsets", config.lr_offsets),
        constant("log-scales", config.lr_log_scale),
        constant("rotations", config.lr_rotation),
        constant("opacities", config.lr_opacity),
        constant("colours", config.lr_colour),
        constant("alignment rotation", config.lr_alignment),
        constant("alignment translation", config.lr_alignment),
    ])?;
    let basis = config
        .alignment_knots(frames)
        .map(|k| AlignmentBasis::new(frames, k))
        .transpose()?;
    // A smooth alignment starts from the smooth path nearest the masks'
    // per-frame translations (their centroids move with the limbs, not only
    // with the body).
    let align_start = (
        vec![0.0; params.align_rotation.len()],
        vec![0.0; params.align_translation.len()],
    );
    let mut align_coef = match &basis {
        Some(b) => (
            b.fit(&params.align_rotation, 3),
            b.fit(&params.align_translation, 3),
        ),
        None => (Vec::new(), Vec::new()),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x7a5f);
    let mut order: Vec<usize> = Vec::new();
    let mut history = Vec::with_capacity(config.iterations);
    let mut last = LossTerms::default();
    let nb = model.bones();
    for it in 0..config.iterations {
        job.step(it, config.iterations)?;
        if let Some(b) = &basis {
            params.align_rotation = b.expand(&align_start.0, &align_coef.0, 3);
            params.align_translation = b.expand(&align_start.1, &align_coef.1, 3);
        }
        let poses = model.poses(&params)?;
        let canon = model.canonical(&params)?;
        let mut grads = params.zeros_like();
        let mut cg = CanonicalGrads::zeros(model.gaussians.len(), nb);
        let mut pg = PoseGrads::zeros(frames, nb);
        let share = 1.0 / config.frames_per_step as f64;
        let mut terms = LossTerms::default();
        for _ in 0..config.frames_per_step {
            if order.is_empty() {
                order = (0..frames).collect();
                order.shuffle(&mut rng);
            }
            let f = order.pop().unwrap_or(0);
            let frame = model.frame(&params, &canon, &poses, f)?;
            let (r, c, a, k) = objective::frame_terms(
                &model, &params, &canon, &frame, &targets, &weights, share, &mut cg, &mut pg,
                &mut grads,
            )?;
            terms.render += share * r;
            terms.chamfer += share * c;
            terms.arap += share * a;
            terms.keyp += share * k;
        }
        let (smooth, trans) =
            objective::motion_terms(&poses, &params, &weights, &mut pg, &mut grads);
        terms.smooth = smooth;
        terms.trans = trans;
        terms.total = weights.render * terms.render
            + weights.chamf * terms.chamfer
            + weights.arap * terms.arap
            + weights.keyp * terms.keyp
            + weights.smooth * smooth
            + weights.trans * trans;
        last = terms;
        history.push(terms.total);
        model.canonical_backward(&params, &canon, &cg, &mut grads)?;
        let net_grads = model.poses_backward(&poses, &pg, &mut grads)?;
        match (&mut model.motion, net_grads) {
            (Motion::Network(net), Some((enc, trunk))) => {
                adam.step(0, &mut net.encoder.params, &enc)?;
                adam.step(1, &mut net.trunk.params, &trunk)?;
            }
            _ => adam.step(2, &mut params.motion, &grads.motion)?,
        }
        adam.step(3, &mut params.scale, &grads.scale)?;
        adam.step(4, &mut params.lengths, &grads.lengths)?;
        if config.offsets_from_start || it >= config.stage1_iterations {
            adam.step(5, &mut params.offsets, &grads.offsets)?;
        }
        adam.step(6, &mut params.log_scale, &grads.log_scale)?;
        adam.step(7, &mut params.rotation, &grads.rotation)?;
        adam.step(8, &mut params.opacity_logit, &grads.opacity_logit)?;
        adam.step(9, &mut params.colour, &grads.colour)?;
        match &basis {
            Some(b) => {
                adam.step(10, &mut align_coef.0, &b.project(&grads.align_rotation, 3))?;
                adam.step(
                    11,
                    &mut align_coef.1,
                    &b.project(&grads.align_translation, 3),
                )?;
            }
            None => {
                adam.step(10, &mut params.align_rotation, &grads.align_rotation)?;
                adam.step(11, &mut params.align_translation, &grads.align_translation)?;
            }
        }
        if !params.scale[0].is_finite() || params.scale[0] <= 0.0 {
            return Err(Error::numerical(format!(
                "the global scale left the positive numbers at step {it} ({}); lower lr_scale",
                params.scale[0]
            )));
        }
    }
    if let Some(b) = &basis {
        params.align_rotation = b.expand(&align_start.0, &align_coef.0, 3);
        params.align_translation = b.expand(&align_start.1, &align_coef.1, 3);
    }
    stage_timer(&mut timings, "optimise", t);

    job.stage("evaluate");
    let t = Instant::now();
    let poses = model.poses(&params)?;
    let canon = model.canonical(&params)?;
    let posed: Vec<model::Frame> = (0..frames)
        .map(|f| model.frame(&params, &canon, &poses, f))
        .collect::<Result<_>>()?;
    let iou: Vec<f64> = posed
        .iter()
        .map(|fr| {
            let r = objective::render(&model, &params, fr, &view)?;
            Ok(objective::iou(&r.image.alpha, &input.video.masks[fr.frame]))
        })
        .collect::<Result<_>>()?;
    let s = canon.s;
    let nv = input.mesh.vertex_count();
    let v3 = |p: [f64; 3]| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32);
    let length_ratio: Vec<f32> = (0..nb)
        .map(|b| {
            let l0 = model.rig.rest_lengths[b];
            (if l0 > 0.0 {
                s * canon.lengths[b] / l0
            } else {
                s
            }) as f32
        })
        .collect();
    let mut root_rotation = Vec::with_capacity(frames);
    let mut root_translation = Vec::with_capacity(frames);
    for f in 0..frames {
        let omega = [0, 1, 2].map(|a| params.align_rotation[3 * f + a]);
        let tau = [0, 1, 2].map(|a| params.align_translation[3 * f + a] * diag);
        let (r, _) = crate::skel::rot::axis_angle_to_matrix(omega);
        let delta = poses.delta[f].map(|v| v * diag);
        let rd = crate::skel::rot::mv(&r, delta);
        root_rotation.push(omega.map(|v| v as f32));
        root_translation.push([0, 1, 2].map(|a| (tau[a] + rd[a]) as f32));
    }
    let output = Output {
        global_scale: s as f32,
        length_ratio: length_ratio.clone(),
        armature_from_bone_rest: model.adapted_rest(&canon),
        rest_vertices: canon.morph.anchors[..nv]
            .iter()
            .map(|p| v3(p.map(|x| x * s)))
            .collect(),
        offsets: canon.offsets[..nv]
            .iter()
            .map(|o| v3(o.map(|x| x * s)))
            .collect(),
        root_rotation,
        root_translation,
        rotations: poses
            .theta
            .iter()
            .map(|r| r.iter().map(|w| w.map(|v| v as f32)).collect())
            .collect(),
        joints: posed
            .iter()
            .map(|fr| fr.heads.iter().map(|&h| v3(h)).collect())
            .collect(),
        vertices: posed
            .iter()
            .map(|fr| fr.centres[..nv].iter().map(|&c| v3(c)).collect())
            .collect(),
    };
    stage_timer(&mut timings, "evaluate", t);
    let bone_lengths = (0..nb)
        .map(|b| {
            let l0 = model.rig.rest_lengths[b];
            BoneLength {
                bone: input.skeleton.names[b].clone(),
                rest: l0,
                adapted: s * canon.lengths[b],
                ratio: f64::from(length_ratio[b]),
            }
        })
        .collect();
    let mean_iou = iou.iter().sum::<f64>() / frames as f64;
    let report = Report {
        frames,
        gaussians: model.gaussians.len(),
        vertices: nv,
        bones: nb,
        pose_model: config.pose_model,
        global_scale: s,
        initial_scale,
        bone_lengths,
        timings,
        iou,
        mean_iou,
        final_losses: last,
        loss_history: history,
        iterations: config.iterations,
        stage1_iterations: if config.offsets_from_start {
            0
        } else {
            config.stage1_iterations
        },
        warnings: job.warnings(),
    };
    Ok((output, report))
}
