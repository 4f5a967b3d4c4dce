//! Animate from video (paper 000, Shape Flow Guidance): a static rigged mesh
//! animated from a fixed-view video, root and local motion apart.
//!
//! Stages, in the order [`run`] calls them:
//! - `validate`: every input check, before any work;
//! - `guidance` ([`shape_flow`]): the shape-flow guidance meshes (Sec. 4.1,
//!   Eq. 2-7) from a [`ShapeFlowProvider`] (none: `L_shape` is off);
//! - `initialise`: per-frame root translation from the masks' centroids,
//!   local rotations at rest, the correction network at zero output;
//! - `optimise` ([`model`], [`objective`]): Eq. 8's root-factored LBS plus
//!   the post-skinning correction network, fitted by Eq. 12 (rendering loss
//!   on colour and silhouette, Eq. 9's shape loss against the guidance,
//!   joint smoothness, ARAP and normal consistency) for `Config::epochs`
//!   epochs over all frames at once;
//! - `evaluate`: per-frame silhouette IoU against the masks.

pub mod config;
pub mod discover_rig;
pub mod gltf_io;
pub mod model;
pub mod objective;
pub mod pose_channels;
pub mod render;
pub mod shape_flow;

use std::time::Instant;

use glam::{Mat4, Vec3};
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::job::Job;
use crate::mesh::{SurfaceAnchors, Topology, TriMesh};
use crate::optim::{Adam, ParamGroupConfig, Schedule};
use crate::pipeline::video_camera::{self, CameraEstimate, CameraSearch};
use crate::render::{Camera, CameraView, EdgeTopology};
use crate::skel::{Skeleton, SparseWeights};

use model::Model;
use objective::LossTerms;
use render::{Look, Silhouette};

pub use config::{Config, CorrectionUse};
pub use shape_flow::ShapeFlowProvider;

/// The video: frames of one fixed camera, frame `k` at time `k / fps`.
#[derive(Debug, Clone)]
pub struct Video {
    /// Per frame `width * height * 3` linear RGB values (row 0 at the top)
    /// at the camera's resolution, straight alpha (not premultiplied by
    /// the mask: the objective compares `mask * rgb` with the render).
    pub rgb: Vec<Vec<f32>>,
    /// Per frame `width * height` mask values in [0, 1].
    pub masks: Vec<Vec<f32>>,
    pub fps: f32,
}

/// Everything the pipeline needs.
#[derive(Debug, Clone)]
pub struct Input {
    /// The static mesh at rest (its bind pose), in the armature's object
    /// space (Blender axes: Z up, facing -Y).
    pub mesh: TriMesh,
    /// The rig: `armature_from_bone_rest` in the same object space (the
    /// mesh's own skin, or one discovered by `rig_from_motion`).
    pub skeleton: Skeleton,
    /// Skin weights, one row per vertex of `mesh`.
    pub weights: SparseWeights<f32>,
    /// Linear RGB colour of every vertex (from COLOR_0, the base-colour
    /// texture sampled at the vertex's UV, or the flat base colour).
    pub colours: Vec<[f32; 3]>,
    /// The video's camera (camera.json) in the world the object stands in.
    pub camera: Camera,
    /// The object's placement in the camera's world (`matrix_world`).
    pub world_from_object: Mat4,
    pub video: Video,
    /// Where the rig came from, for the report ("mesh skin",
    /// "rig_from_motion").
    pub rig_source: String,
}

/// What the pipeline makes, per video frame.
#[derive(Debug, Clone)]
pub struct Output {
    /// Eq. 8's `T0 = [R0 | t0]` per frame: axis-angle of `R0` and `t0`, in
    /// object space (rotation about the armature origin, then translation).
    pub root_rotation: Vec<[f32; 3]>,
    pub root_translation: Vec<[f32; 3]>,
    /// Per frame, per bone, the local rotation (axis-angle) relative to the
    /// rest pose in the bone's own rest frame (Blender's pose-bone
    /// convention, [`crate::skel::fk`]); roots stay at rest (their motion is
    /// `T0`).
    pub rotations: Vec<Vec<[f32; 3]>>,
    /// Per frame, per vertex, the correction as a bind-space offset applied
    /// BEFORE skinning (glTF's morph-then-skin order): skinning `v + delta`
    /// gives exactly Eq. 8's post-skinning root-space correction.
    pub morph_deltas: Vec<Vec<Vec3>>,
    /// Per frame, the animated vertex positions in object space.
    pub vertices: Vec<Vec<Vec3>>,
}

/// Time spent in one stage.
#[derive(Debug, Clone, Serialize)]
pub struct StageTiming {
    pub stage: String,
    pub seconds: f64,
}

/// What happened, for the user and the quality tables.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub frames: usize,
    pub vertices: usize,
    pub bones: usize,
    /// Where the rig came from ("mesh skin", "rig_from_motion").
    pub rig_source: String,
    /// The guidance used ("none", a provider's name).
    pub guidance: String,
    /// Whether the post-skinning correction network was fitted (see
    /// [`CorrectionUse`]).
    pub correction_fitted: bool,
    pub timings: Vec<StageTiming>,
    /// Per frame silhouette IoU of the result against the masks.
    pub iou: Vec<f64>,
    pub mean_iou: f64,
    /// Eq. 12's terms at the last epoch (unweighted).
    pub final_losses: objective::LossTerms,
    /// Eq. 12's weighted total at every epoch (convergence).
    pub loss_history: Vec<f64>,
    pub epochs: usize,
    pub warnings: Vec<String>,
}

/// The video's camera estimated as SFG does after V2M4 (issue 14 item 1):
/// azimuth, elevation and distance searched for `mesh` at rest, placed by
/// `world_from_object`, against `mask` (frame 0's, `width * height`
/// values, row 0 at the top), then refined (see
/// [`crate::pipeline::video_camera`]); the camera carries `fps`.
///
/// Errors ([`Error::Input`]): an empty mask, a mask of the wrong size, a
/// mesh with no faces, non-finite positions.
pub fn estimate_camera(
    mesh: &TriMesh,
    world_from_object: Mat4,
    mask: &[f32],
    width: usize,
    height: usize,
    fps: f32,
) -> Result<CameraEstimate> {
    let world: Vec<[f64; 3]> = mesh
        .positions
        .iter()
        .map(|p| world_from_object.transform_point3(*p).as_dvec3().to_array())
        .collect();
    let mut estimate = video_camera::estimate_camera(
        &world,
        &mesh.triangles,
        mask,
        width,
        height,
        &CameraSearch::default(),
    )?;
    estimate.camera.fps = Some(f64::from(fps));
    Ok(estimate)
}

fn stage_timer(timings: &mut Vec<StageTiming>, stage: &str, start: Instant) {
    timings.push(StageTiming {
        stage: stage.into(),
        seconds: start.elapsed().as_secs_f64(),
    });
}

/// Runs the pipeline: validate, elicit the shape flow (when a provider is
/// given), initialise, optimise Eq. 12 for `config.epochs` epochs over all
/// frames, evaluate. Every input check runs before any work.
pub fn run(
    input: &Input,
    config: &Config,
    guidance: Option<&dyn ShapeFlowProvider>,
    job: &Job,
) -> Result<(Output, Report)> {
    let view = validate(input, config, guidance)?;
    let frames = input.video.masks.len();
    let mut timings = Vec::new();
    let (lo, hi) = input.mesh.bounds();
    let diagonal = (hi - lo).length();

    job.stage("guidance");
    let t = Instant::now();
    let guidance_frames = match guidance {
        None => None,
        Some(provider) => {
            if provider.as_given().is_some() {
                job.warn(format!(
                    "the guidance ({}) has meshes of several topologies: they are used as given, without the shape flow's smoothing across frames (Eq. 7 couples frames vertex by vertex)",
                    provider.name()
                ));
            }
            let meshes = shape_flow::elicit(provider, config, job)?;
            Some(shape_flow::guidance_frames(&meshes, config)?)
        }
    };
    stage_timer(&mut timings, "guidance", t);

    job.stage("initialise");
    let t = Instant::now();
    let look = Look {
        triangles: input.mesh.triangles.clone(),
        topology: EdgeTopology::new(&input.mesh.triangles, input.mesh.vertex_count())?,
        colours: input.colours.iter().flatten().copied().collect(),
        world_from_object: input.world_from_object,
    };
    let rest: Vec<[f32; 3]> = input.mesh.positions.iter().map(|p| p.to_array()).collect();
    let correction = config
        .correction
        .applies(guidance_frames.is_some())
        .then(|| model::CorrectionSpec {
            hidden: config.correction_hidden.clone(),
            frequencies: config.correction_frequencies,
            scale: (config.correction_scale * diagonal) as f64,
        });
    let (model, correction_params) = Model::new(
        &input.skeleton,
        &rest,
        input.weights.clone(),
        frames,
        correction.as_ref(),
        config.seed,
    )?;
    let translations = initial_root_translations(&view, &look, &input.mesh, &input.video.masks)?;
    let mut params = model.initial_params(correction_params, translations);
    let topology = Topology::build(&input.mesh);
    let anchors = SurfaceAnchors::sample(&input.mesh, config.anchors, config.seed ^ 0xa4c4)?;
    let targets = objective::Targets {
        view: &view,
        look: &look,
        rgb: &input.video.rgb,
        masks: &input.video.masks,
        guidance: guidance_frames.as_deref(),
        anchors: &anchors,
        rest: &rest,
        edges: &topology.edges,
        face_pairs: &topology.interior_face_pairs(),
        diagonal,
    };
    stage_timer(&mut timings, "initialise", t);

    job.stage("optimise");
    let t = Instant::now();
    let weights = objective::Weights {
        silhouette: config.w_silhouette,
        colour: config.w_colour,
        shape: if guidance_frames.is_some() {
            config.w_shape
        } else {
            0.0
        },
        lambda_reg: config.lambda_reg,
        joint: config.w_joint,
        arap: config.w_arap,
        normal: config.w_normal,
    };
    let epochs = config.epochs as u64;
    let decay = |lr: f64| {
        ParamGroupConfig::new("", lr).with_schedule(Schedule::Linear {
            final_lr: lr * config.lr_final_factor,
            steps: epochs,
        })
    };
    let mut adam = Adam::new(vec![
        decay(config.lr_rotation),
        decay(config.lr_root_rotation),
        decay(config.lr_root_translation * diagonal as f64),
        decay(config.lr_correction),
    ])?;
    let mut last = LossTerms::default();
    let mut history = Vec::with_capacity(config.epochs);
    for epoch in 0..config.epochs {
        job.step(epoch, config.epochs)?;
        let silhouette = if epoch < config.soft_epochs {
            Silhouette::Soft(config.soft_sigma)
        } else {
            Silhouette::Antialiased
        };
        let tape = model.forward(&params)?;
        let (terms, d_out) = objective::evaluate(&tape, &targets, &weights, silhouette)?;
        last = terms;
        history.push(terms.total);
        let grad = model.backward(&params, &tape, &d_out)?;
        if config.local_motion {
            adam.step(0, &mut params.rotations, &grad.rotations)?;
        }
        adam.step(1, &mut params.root_rotation, &grad.root_rotation)?;
        adam.step(2, &mut params.root_translation, &grad.root_translation)?;
        if config.local_motion && !params.correction.is_empty() {
            adam.step(3, &mut params.correction, &grad.correction)?;
        }
    }
    stage_timer(&mut timings, "optimise", t);

    job.stage("evaluate");
    let t = Instant::now();
    let tape = model.forward(&params)?;
    let iou: Vec<f64> = tape
        .object
        .par_iter()
        .zip(&input.video.masks)
        .map(|(p, m)| {
            let positions: Vec<Vec3> = p.iter().map(|x| Vec3::from_array(*x)).collect();
            let r = render::render(&view, &look, &positions, Silhouette::Antialiased)?;
            Ok(render::iou(&r.silhouette, m))
        })
        .collect::<Result<_>>()?;
    let to_vec3 = |f: &Vec<[f32; 3]>| f.iter().map(|x| Vec3::from_array(*x)).collect::<Vec<_>>();
    let bones = model.bones();
    let output = Output {
        root_rotation: params
            .root_rotation
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect(),
        root_translation: params
            .root_translation
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect(),
        rotations: params
            .rotations
            .chunks_exact(3 * bones)
            .map(|f| f.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
            .collect(),
        morph_deltas: model
            .bind_space_offsets(&tape)
            .iter()
            .map(to_vec3)
            .collect(),
        vertices: tape.object.iter().map(to_vec3).collect(),
    };
    stage_timer(&mut timings, "evaluate", t);
    let mean_iou = iou.iter().sum::<f64>() / frames as f64;
    let report = Report {
        frames,
        vertices: input.mesh.vertex_count(),
        bones,
        rig_source: input.rig_source.clone(),
        guidance: guidance.map_or_else(|| "none".to_owned(), |g| g.name().to_owned()),
        correction_fitted: correction.is_some(),
        timings,
        iou,
        mean_iou,
        final_losses: last,
        loss_history: history,
        epochs: config.epochs,
        warnings: job.warnings(),
    };
    Ok((output, report))
}

/// Every input check, before any work; returns the camera's view.
fn validate(
    input: &Input,
    config: &Config,
    guidance: Option<&dyn ShapeFlowProvider>,
) -> Result<CameraView> {
    config.validate()?;
    let view = validate_rig_and_video(&RigAndVideo {
        mesh: &input.mesh,
        skeleton: &input.skeleton,
        weights: &input.weights,
        colours: &input.colours,
        camera: &input.camera,
        world_from_object: input.world_from_object,
        video: &input.video,
    })?;
    let frames = input.video.masks.len();
    if let Some(g) = guidance {
        if g.frames() != frames {
            return Err(Error::input(format!(
                "the guidance ({}) has {} frames but the video {frames}; give one guidance mesh per frame",
                g.name(),
                g.frames()
            )));
        }
    }
    Ok(view)
}

/// A rigged, coloured mesh and a video of one fixed camera: what animate
/// from video and motion transfer both take.
pub(crate) struct RigAndVideo<'a> {
    pub mesh: &'a TriMesh,
    pub skeleton: &'a Skeleton,
    pub weights: &'a SparseWeights<f32>,
    pub colours: &'a [[f32; 3]],
    pub camera: &'a Camera,
    pub world_from_object: Mat4,
    pub video: &'a Video,
}

/// The checks of a rigged mesh and its video (faces, skin and colour
/// sizes, placement, at least two frames of the camera's size with
/// non-empty masks in [0, 1], the camera seeing the mesh at rest); returns
/// the camera's view.
pub(crate) fn validate_rig_and_video(input: &RigAndVideo) -> Result<CameraView> {
    let n = input.mesh.vertex_count();
    if input.mesh.triangle_count() == 0 {
        return Err(Error::input(
            "the mesh has no faces; animate a triangle mesh",
        ));
    }
    if input.weights.vertex_count() != n || input.weights.bone_count != input.skeleton.len() {
        return Err(Error::input(format!(
            "the skin weights cover {} vertices and {} bones, but the mesh has {n} vertices and the skeleton {} bones",
            input.weights.vertex_count(),
            input.weights.bone_count,
            input.skeleton.len()
        )));
    }
    if input.colours.len() != n {
        return Err(Error::input(format!(
            "{} vertex colours for {n} vertices; give one linear RGB colour per vertex",
            input.colours.len()
        )));
    }
    if input.colours.iter().flatten().any(|c| !c.is_finite()) {
        return Err(Error::input("a vertex colour is not finite"));
    }
    let m = input.world_from_object;
    if !m.is_finite() || m.determinant().abs() < 1e-12 {
        return Err(Error::input(
            "world_from_object must be a finite, invertible matrix",
        ));
    }
    let view = input.camera.view()?;
    let video = input.video;
    let frames = video.masks.len();
    if frames < 2 {
        return Err(Error::input(format!(
            "the video has {frames} frame(s); at least 2 frames are needed to see motion"
        )));
    }
    if video.rgb.len() != frames {
        return Err(Error::input(format!(
            "{} colour frames but {frames} masks; give one mask per frame",
            video.rgb.len()
        )));
    }
    if !(video.fps.is_finite() && video.fps > 0.0) {
        return Err(Error::input(format!(
            "fps is {}; it must be positive",
            video.fps
        )));
    }
    let px = view.width * view.height;
    for f in 0..frames {
        let (mask, rgb) = (&video.masks[f], &video.rgb[f]);
        if mask.len() != px || rgb.len() != 3 * px {
            return Err(Error::input(format!(
                "frame {f} is not {}x{} (the camera's resolution); every frame and mask must have the camera's size",
                view.width, view.height
            )));
        }
        if mask
            .iter()
            .any(|x| !(x.is_finite() && (0.0..=1.0).contains(x)))
        {
            return Err(Error::input(format!("mask {f} has values outside [0, 1]")));
        }
        if !mask.iter().any(|&x| x > 0.5) {
            return Err(Error::input(format!(
                "mask {f} is empty (no pixel above 0.5); every frame must show the character (check the frames' alpha or the masks)"
            )));
        }
        if rgb.iter().any(|x| !x.is_finite()) {
            return Err(Error::input(format!("frame {f} has a non-finite colour")));
        }
    }
    // The camera must see the mesh where it stands at rest.
    let world: Vec<[f64; 3]> = input
        .mesh
        .positions
        .iter()
        .map(|&p| m.transform_point3(p).as_dvec3().to_array())
        .collect();
    let seen = world.iter().any(|&p| {
        let s = view.project_point(p);
        s[2] > view.clip_start
            && (0.0..view.width as f64).contains(&s[0])
            && (0.0..view.height as f64).contains(&s[1])
    });
    if !seen {
        return Err(Error::input(
            "the camera does not see the mesh at rest (no vertex projects into the image in front of the camera); check camera.json's world_from_camera and the mesh's placement",
        ));
    }
    Ok(view)
}

/// Per-frame root translations (object space) that carry the rest mesh's
/// silhouette centroid onto each mask's centroid, in the image plane at the
/// rest mesh's depth: `J delta = d_pixels` solved for the smallest `delta`
/// (`J` the 2x3 Jacobian of the projection at the mesh centroid), three
/// fixed-point rounds since a silhouette's centroid is not the projection
/// of one point. Depth follows the mask's area relative to frame 0's
/// (the static mesh stands where frame 0 shows it, as the paper assumes):
/// a perspective camera's apparent area falls with the square of the
/// distance, so frame `l`'s centroid sits at `d_0 sqrt(A_0 / A_l)` from the
/// eye; an orthographic camera leaves depth to the optimisation. Per
/// frame the rest placement, the image-plane track at rest depth and the
/// track at area depth compete by the rest pose's silhouette IoU.
pub(crate) fn initial_root_translations(
    view: &CameraView,
    look: &Look,
    mesh: &TriMesh,
    masks: &[Vec<f32>],
) -> Result<Vec<[f32; 3]>> {
    let area_of = |values: &[f32]| values.iter().filter(|&&v| v > 0.5).count() as f64;
    let first_area = area_of(&masks[0]).max(1.0);
    let eye = glam::DVec3::from_array(view.eye);
    let first_depth = (look
        .world_from_object
        .transform_point3(
            mesh.positions.iter().fold(Vec3::ZERO, |s, &p| s + p) / mesh.vertex_count() as f32,
        )
        .as_dvec3()
        - eye)
        .length();
    let centroid_of = |values: &[f32]| -> Option<[f64; 2]> {
        let (mut a, mut sx, mut sy) = (0f64, 0f64, 0f64);
        for (p, &v) in values.iter().enumerate() {
            if v > 0.5 {
                a += 1.0;
                sx += (p % view.width) as f64 + 0.5;
                sy += (p / view.width) as f64 + 0.5;
            }
        }
        (a > 0.0).then(|| [sx / a, sy / a])
    };
    let n = mesh.vertex_count() as f32;
    let centre = mesh.positions.iter().fold(Vec3::ZERO, |s, &p| s + p) / n;
    let object_from_world = look.world_from_object.inverse();
    let (lo, hi) = mesh.bounds();
    // Finite-difference step of the projection's Jacobian.
    let h = 1e-3 * (hi - lo).length() as f64;
    let iou_at = |mask: &[f32], t: Vec3| -> Result<f64> {
        let moved: Vec<Vec3> = mesh.positions.iter().map(|&p| p + t).collect();
        let r = render::render(view, look, &moved, Silhouette::Antialiased)?;
        Ok(render::iou(&r.silhouette, mask))
    };
    masks
        .par_iter()
        .map(|mask| {
            let target = centroid_of(mask).ok_or_else(|| {
                Error::input("a mask is empty; every frame must show the character")
            })?;
            let track = |depth: f64| -> Result<Vec3> {
                let mut t = Vec3::ZERO;
                for _ in 0..3 {
                    if view.perspective {
                        let c = look
                            .world_from_object
                            .transform_point3(centre + t)
                            .as_dvec3();
                        let now = (c - eye).length();
                        if now > 0.0 {
                            let moved = eye + (c - eye) * (depth / now);
                            t += object_from_world.transform_vector3((moved - c).as_vec3());
                        }
                    }
                    let moved: Vec<Vec3> = mesh.positions.iter().map(|&p| p + t).collect();
                    let r = render::render(view, look, &moved, Silhouette::Antialiased)?;
                    let Some(now) = centroid_of(&r.silhouette) else {
                        break;
                    };
                    let c = look
                        .world_from_object
                        .transform_point3(centre + t)
                        .as_dvec3();
                    let base = view.project_point(c.to_array());
                    let mut jac = [[0f64; 3]; 2];
                    for k in 0..3 {
                        let mut q = c;
                        q[k] += h;
                        let s = view.project_point(q.to_array());
                        jac[0][k] = (s[0] - base[0]) / h;
                        jac[1][k] = (s[1] - base[1]) / h;
                    }
                    let d = [target[0] - now[0], target[1] - now[1]];
                    // delta = J^T (J J^T)^-1 d
                    let a = [
                        [dot3(jac[0], jac[0]), dot3(jac[0], jac[1])],
                        [dot3(jac[1], jac[0]), dot3(jac[1], jac[1])],
                    ];
                    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
                    if det.abs() < 1e-12 {
                        break;
                    }
                    let y = [
                        (a[1][1] * d[0] - a[0][1] * d[1]) / det,
                        (-a[1][0] * d[0] + a[0][0] * d[1]) / det,
                    ];
                    let delta_world = glam::DVec3::new(
                        jac[0][0] * y[0] + jac[1][0] * y[1],
                        jac[0][1] * y[0] + jac[1][1] * y[1],
                        jac[0][2] * y[0] + jac[1][2] * y[1],
                    );
                    t += object_from_world.transform_vector3(delta_world.as_vec3());
                }
                Ok(t)
            };
            // A mask also changes when parts move: a lid that opens lifts
            // the centroid and grows the area with the root standing still.
            // So the tracked placements compete with the rest placement,
            // and the one whose rest-pose silhouette overlaps the mask best
            // wins (ties keep the earlier, simpler candidate).
            let candidates = [
                Vec3::ZERO,
                track(first_depth)?,
                track(first_depth * (first_area / area_of(mask).max(1.0)).sqrt())?,
            ];
            let mut best = (Vec3::ZERO, f64::NEG_INFINITY);
            for t in candidates {
                let score = iou_at(mask, t)?;
                if score > best.1 + 1e-3 {
                    best = (t, score);
                }
            }
            Ok(best.0.to_array())
        })
        .collect()
}

fn dot3(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
