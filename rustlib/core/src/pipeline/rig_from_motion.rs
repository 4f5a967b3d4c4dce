//! Rig from motion (RfM, paper 001): a skeleton and skin weights discovered
//! from motion, with a dense medial skeleton pruned by Hard Concrete gates.
//!
//! Stages: dense skeleton (Sec. 4.1, [`dense`]); warm-up of the gated dense
//! model (Sec. 4.2-4.3, [`model`], [`fit`]); post-process to bones
//! ([`postprocess`]); refinement of the pruned rig at a constant rate
//! (supplement G: "to allow for quick adaptation to changed skeleton
//! topology"); conversion to Blender bones and actions ([`output`]).
//!
//! Motion sources ([`MotionSource`]): an example motion (a mesh's own
//! animation) fitted by vertex error, the setting RfM uses to evaluate
//! skinning on DeformingThings4D; a video with masks from one fixed camera
//! fitted by silhouette and Eq. S1 shading renders ([`video`]); and the
//! paper's own video-diffusion score, the SDS path of Eq. 1 and S2 through a
//! [`ScoreProvider`] ([`sds`]). Their data terms all stand where Eq. 15's
//! SDS term stands. Example motions start from per-bone rigid fits; videos
//! and scores have no per-vertex targets and start from the rest pose (a
//! video adds a root translation placing the mesh over its first mask).

pub mod bones;
pub mod config;
pub mod dense;
pub mod fit;
pub mod gltf_io;
pub mod metrics;
pub mod model;
pub mod output;
pub mod pivots;
pub mod postprocess;
pub mod render_view;
pub mod resample;
pub mod rigid_parts;
pub mod sds;
pub mod skin_solve;
pub mod video;

pub mod rigid_fit;

use std::sync::Arc;
use std::time::Instant;

use glam::{Mat4, Quat, Vec3};
use serde::Serialize;

pub use config::Config;

use crate::error::{Error, Result};
use crate::job::Job;
use crate::loss::gates::HardConcrete;
use crate::loss::motion::CrossingBarrier;
use crate::mesh::TriMesh;
use crate::optim::Schedule;
use crate::provider::ScoreProvider;
use crate::render::Camera;
use crate::skel::blender::bone_rotation;
use crate::skel::{FkRig, V3};
use dense::NormalisedFrame;
use model::{axis_aligned_skeleton, DataTarget, GateMode, ImageTerm, Model, MotionSlot, Weights};
use render_view::MeshLook;

/// How a motion relates to the ground (RfM Sec. 4.2: the ground, gravity
/// and smoothness terms are skipped for swimming and flying).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ground {
    /// Walking, running, ...: Eq. 7-8 apply (when the source asks for them).
    Grounded,
    /// Swimming or flying: no ground, gravity or smoothness terms.
    Airborne,
}

/// A video from one fixed camera (issue source (b)).
#[derive(Debug, Clone)]
pub struct VideoSource {
    /// The camera (camera.json) in the world the mesh object stands in.
    pub camera: Camera,
    /// The mesh object's placement in the camera's world (Blender's
    /// `matrix_world`; identity when the camera is in object space).
    pub world_from_mesh: Mat4,
    /// Per frame, `width * height` mask values in [0, 1] (row 0 at the
    /// top), the camera's resolution.
    pub masks: Vec<Vec<f32>>,
    /// Per frame grey in [0, 1] (display values) when the frames are
    /// normal-grey renders (Eq. S1 shading term); `None` for masks only.
    pub grey: Option<Vec<Vec<f32>>>,
}

/// A video-diffusion score (issue source (c)).
#[derive(Clone)]
pub struct ScoreSource {
    pub prompt: String,
    pub provider: Arc<dyn ScoreProvider>,
}

impl std::fmt::Debug for ScoreSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ScoreSource")
            .field("prompt", &self.prompt)
            .field("provider", &self.provider.name())
            .finish()
    }
}

/// Where a motion comes from.
// A handful of motions per run, built once: boxing the large variant would
// buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum MotionSource {
    /// Example motion: vertex positions per frame, same count and order as
    /// the rest mesh, in the mesh's object space.
    Example {
        frames: Vec<Vec<Vec3>>,
    },
    Video(VideoSource),
    /// `Config::sds_frames` frames distilled from the score.
    Score(ScoreSource),
}

impl MotionSource {
    /// A short label for reports.
    pub fn label(&self) -> String {
        match self {
            MotionSource::Example { .. } => "example".into(),
            MotionSource::Video(_) => "video".into(),
            MotionSource::Score(s) => format!("score:{}", s.provider.name()),
        }
    }
}

/// One motion to learn from.
#[derive(Debug, Clone)]
pub struct Motion {
    pub name: String,
    pub fps: f32,
    pub ground: Ground,
    pub source: MotionSource,
}

impl Motion {
    /// An example motion (vertex positions per frame, object space).
    pub fn example(
        name: impl Into<String>,
        fps: f32,
        ground: Ground,
        frames: Vec<Vec<Vec3>>,
    ) -> Self {
        Self {
            name: name.into(),
            fps,
            ground,
            source: MotionSource::Example { frames },
        }
    }

    /// Frames of this motion in the model.
    pub fn frame_count(&self, config: &Config) -> usize {
        match &self.source {
            MotionSource::Example { frames } => frames.len(),
            MotionSource::Video(v) => v.masks.len(),
            MotionSource::Score(_) => config.sds_frames,
        }
    }

    fn example_frames(&self) -> Option<&[Vec<Vec3>]> {
        match &self.source {
            MotionSource::Example { frames } => Some(frames),
            _ => None,
        }
    }
}

/// Everything the pipeline needs.
#[derive(Debug, Clone)]
pub struct Input {
    /// The rest (canonical) mesh, object space.
    pub mesh: TriMesh,
    pub motions: Vec<Motion>,
    /// The world's up as a direction in object space (Blender: the inverse
    /// of `matrix_world`'s 3x3 applied to world +Z). The normalised frame
    /// turns it onto +z, where Eq. 7-8's ground and gravity and the SDS
    /// cameras look for up. `None`: unknown, object +z (object +y when the
    /// mesh's mirror plane is object z = 0).
    pub up: Option<Vec3>,
}

/// One clip of the output, in Blender pose-bone terms.
#[derive(Debug, Clone, Serialize)]
pub struct ClipOut {
    pub name: String,
    pub fps: f32,
    pub frames: usize,
    /// Pose-bone rotations `(w, x, y, z)`, frame-major (`f * bones + b`).
    pub rotations_wxyz: Vec<[f32; 4]>,
    /// Pose-bone locations, frame-major.
    pub locations: Vec<[f32; 3]>,
}

/// The discovered rig, in the mesh's object space.
#[derive(Debug, Clone)]
pub struct Output {
    pub bone_names: Vec<String>,
    pub parents: Vec<Option<usize>>,
    pub heads: Vec<Vec3>,
    pub tails: Vec<Vec3>,
    pub rolls: Vec<f32>,
    /// `bone.matrix_local`: object (armature) space from bone rest frame.
    pub armature_from_bone_rest: Vec<Mat4>,
    /// Skin weights: `influences` (bone, weight) pairs per vertex, rows
    /// summing to one, zero-padded.
    pub influences: usize,
    pub weight_indices: Vec<u32>,
    pub weight_values: Vec<f32>,
    pub clips: Vec<ClipOut>,
    /// The fitted animation, object space, per motion and frame.
    pub fitted_frames: Vec<Vec<Vec<Vec3>>>,
}

/// Timings, counts and fit quality.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Report {
    pub vertices: usize,
    pub motions: usize,
    pub frames: usize,
    pub occupied_voxels: usize,
    pub skeleton_voxels: usize,
    pub dense_joints: usize,
    pub active_joints_after_pruning: usize,
    /// Gate logit below which joints were pruned: `Config::prune_logit`,
    /// or higher to meet `Config::max_bones`.
    pub prune_logit: f32,
    /// Joints moved from the medial skeleton to where their two rigid
    /// segments turn against each other (`Config::relocate_joints`,
    /// [`pivots`]).
    pub relocated_joints: usize,
    /// Where the bones come from: "medial_skeleton" (RfM) or "rigid_parts"
    /// (parts segmented by motion, when the medial rig fits poorly and the
    /// parts fit much better; [`rigid_parts`]).
    pub joint_source: String,
    /// Rigid parts of the rigid-part rig (0 when not used).
    pub rigid_parts: usize,
    /// The object axis ("x", "y" or "z") across which the rest mesh is
    /// mirror-symmetric, where Eq. 14 and the `.L`/`.R` names pair bones
    /// (`NormalisedFrame::of_mesh`).
    pub mirror_axis: String,
    /// The object-space direction the fit took as up (normalised +z): the
    /// given `Input::up` made perpendicular to the mirror axis, else the
    /// frame's own choice.
    pub up: [f32; 3],
    pub bones: usize,
    pub warmup: fit::StageLog,
    pub refine: fit::StageLog,
    /// False when the refined rig fitted the example motions worse than
    /// its starting point and the start was kept.
    pub refinement_kept: bool,
    /// Per motion: its source ("example", "video", "score:<provider>").
    pub sources: Vec<String>,
    /// Per motion: RMSE and MAE of the final rig's fit, % of the rest
    /// bounding-box diagonal (example motions; `None` for the others, which
    /// have no per-vertex truth).
    pub fit_rmse_percent_diagonal: Vec<Option<f64>>,
    pub fit_mae_percent_diagonal: Vec<Option<f64>>,
    /// How the skin weights were made: "rbf" (Sec. 4.3's summed RBF
    /// weights), "solved" (`Config::solve_skin_weights`; for a rigid-part
    /// rig, from weight 1 on each part's bone) or "rigid_parts" (weight 1
    /// on each part's bone).
    pub skin_weights: String,
    /// Per motion, when the weights were solved: the RMSE the RBF weights
    /// gave (same units as `fit_rmse_percent_diagonal`); empty otherwise.
    pub rbf_skin_rmse_percent_diagonal: Vec<Option<f64>>,
    /// Rounds of bone-motion refit and skin re-solve kept after the first
    /// solve (`Config::skin_solve_rounds`).
    pub skin_rounds: usize,
    /// Per motion: mean silhouette IoU over the video's frames after the
    /// initial placement and after the fit (video motions; `None` else).
    pub video_iou_initial: Vec<Option<f64>>,
    pub video_iou_final: Vec<Option<f64>>,
    /// Stage name and seconds, in order.
    pub timings: Vec<(String, f64)>,
    pub warnings: Vec<String>,
}

/// Fit error (RMSE, % of the bounding-box diagonal) above which the report
/// warns that the rig does not reproduce the motion. The procedural
/// characters with joints inside their volume fit to under 0.5 %
/// (bench/RESULTS.md); the hinged cabinet, whose hinges lie on its surface,
/// stays above 10 %.
pub const POOR_FIT_PERCENT: f64 = 1.0;

/// Fit error (RMSE, % of the diagonal) above which the rigid-part source
/// is tried beside the medial rig: the goal on characters with
/// joints inside their volume (they fit to under 0.1 % here). Lower than
/// [`POOR_FIT_PERCENT`] because learnt joints let a medial rig imitate
/// slides by turns about a joint inside the mesh (two sliding balls: 0.9 %)
/// where the motion's rigid parts are exact.
const RIGID_PART_TRY_PERCENT: f64 = 0.5;

/// Segmentation into rigid parts stops once the parts explain the motion
/// to this RMSE (% of the bounding-box diagonal).
const RIGID_PART_TOLERANCE_PERCENT: f64 = 0.05;

/// The rigid-part rig replaces the medial one only when its worst RMSE is
/// under this fraction of the medial rig's.
const RIGID_PART_ACCEPT: f64 = 0.5;

/// Distance (normalised units) within which a bone's mirror image must
/// match another bone at both ends for the two to be a `.L`/`.R` pair: 5 %
/// of the longest side.
const MIRROR_TOLERANCE: f32 = 0.1;

/// Largest per-vertex displacement (normalised units) below which a motion
/// counts as "no motion".
const STILL_TOLERANCE: f32 = 1e-5;

fn validate(input: &Input, config: &Config) -> Result<()> {
    if input.motions.is_empty() {
        return Err(Error::input(
            "rig from motion needs at least one motion; the mesh has no animation to learn from",
        ));
    }
    let nv = input.mesh.vertex_count();
    if let Some((v, p)) = input
        .mesh
        .positions
        .iter()
        .enumerate()
        .find(|(_, p)| !in_range(**p))
    {
        return Err(Error::input(format!(
            "rest vertex {v} is at {p}: a coordinate out of range (every coordinate must be finite and within ±{MAX_COORDINATE:e} m)"
        )));
    }
    for m in &input.motions {
        if !(m.fps.is_finite() && m.fps > 0.0) {
            return Err(Error::input(format!(
                "motion {:?} has frame rate {}; give a positive fps",
                m.name, m.fps
            )));
        }
        match &m.source {
            MotionSource::Example { frames } => validate_example(&m.name, frames, nv)?,
            MotionSource::Video(v) => validate_video(&m.name, v)?,
            MotionSource::Score(s) => {
                if s.prompt.trim().is_empty() {
                    return Err(Error::input(format!(
                        "score motion {:?} has an empty prompt; describe the motion to distil",
                        m.name
                    )));
                }
                if config.sds_frames < 2
                    || config.sds_resolution < 8
                    || config.sds_views_per_step == 0
                {
                    return Err(Error::input(
                        "sds_frames must be at least 2, sds_resolution at least 8 and sds_views_per_step at least 1",
                    ));
                }
                let [t0, t1] = config.sds_t_range;
                let [e0, e1] = config.sds_elevation_deg;
                let [d0, d1] = config.sds_distance;
                let t_range = t0 > 0.0 && t0 <= t1 && t1 < 1.0;
                let elevation = -90.0 < e0 && e0 <= e1 && e1 < 90.0;
                let distance = d0 > 1.0 && d0 <= d1;
                let fov = config.sds_fov_deg > 1.0 && config.sds_fov_deg < 170.0;
                if !(t_range && elevation && distance && fov) {
                    return Err(Error::input(
                        "sds_t_range must lie in (0, 1), sds_elevation_deg in (-90, 90), sds_distance above 1 (the character spans [-1, 1]) and sds_fov_deg in (1, 170), each range ordered low to high",
                    ));
                }
            }
        }
    }
    config.validate()
}

impl Config {
    /// Checks the settings alone (ranges and signs), as [`run`] does at its
    /// entry, so a caller can refuse bad settings before reading any input.
    /// The score path's `sds_*` settings are checked by [`run`] only when a
    /// score motion uses them.
    pub fn validate(&self) -> Result<()> {
        if self.voxel_resolution < 16 || self.voxel_resolution > 1024 {
            return Err(Error::input(format!(
                "voxel_resolution {} must lie in 16..=1024",
                self.voxel_resolution
            )));
        }
        if self.rbf_neighbours == 0 || self.max_influences == 0 {
            return Err(Error::input(
                "rbf_neighbours and max_influences must be at least 1",
            ));
        }
        if !(self.d_min > 0.0 && self.smoothing_sigma > 0.0 && self.initial_radius_factor > 0.0) {
            return Err(Error::input(
                "d_min, smoothing_sigma and initial_radius_factor must be positive",
            ));
        }
        if self.learn_joints
            && !(self.lr_joints >= 0.0
                && self.lr_joints.is_finite()
                && self.w_joint_anchor >= 0.0
                && self.w_joint_anchor.is_finite())
        {
            return Err(Error::input(
                "lr_joints and w_joint_anchor must be finite and not negative",
            ));
        }
        if self.solve_skin_weights
            && !(self.skin_solve_regularisation >= 1e-12
                && self.skin_solve_regularisation.is_finite()
                && (1..=32).contains(&self.skin_solve_nodes)
                && self.skin_solve_rounds >= 1)
        {
            return Err(Error::input(
                "skin_solve_regularisation must be at least 1e-12, skin_solve_nodes lie in 1..=32 and skin_solve_rounds be at least 1",
            ));
        }
        Ok(())
    }
}

/// Largest coordinate (metres) a rig accepts: squared distances and the
/// normalisation stay far from f32's overflow (3.4e38) and underflow.
const MAX_COORDINATE: f32 = 1e15;

fn in_range(p: Vec3) -> bool {
    p.is_finite() && p.abs().max_element() <= MAX_COORDINATE
}

fn validate_example(name: &str, frames: &[Vec<Vec3>], nv: usize) -> Result<()> {
    if frames.len() < 2 {
        return Err(Error::input(format!(
            "motion {name:?} has {} frame(s); at least 2 frames are needed to see motion",
            frames.len()
        )));
    }
    for (f, frame) in frames.iter().enumerate() {
        if frame.len() != nv {
            return Err(Error::input(format!(
                "motion {name:?} frame {f} has {} vertices but the mesh has {nv}; the vertex count must stay constant",
                frame.len()
            )));
        }
        if let Some(v) = frame.iter().position(|p| !p.is_finite()) {
            return Err(Error::input(format!(
                "motion {name:?} frame {f} vertex {v} is not finite (NaN or infinite)"
            )));
        }
        if let Some(v) = frame.iter().position(|p| !in_range(*p)) {
            return Err(Error::input(format!(
                "motion {name:?} frame {f} vertex {v} is at {}: a coordinate out of range (every coordinate must lie within ±{MAX_COORDINATE:e} m)",
                frame[v]
            )));
        }
    }
    Ok(())
}

fn validate_video(name: &str, v: &VideoSource) -> Result<()> {
    let m = v.world_from_mesh;
    if !m.is_finite() || m.determinant().abs() < 1e-12 {
        return Err(Error::input(format!(
            "video {name:?}: world_from_mesh must be a finite, invertible matrix"
        )));
    }
    let view = v.camera.view().map_err(|e| match e {
        Error::Input(m) => Error::input(format!("video {name:?}: camera: {m}")),
        other => other,
    })?;
    if v.masks.len() < 2 {
        return Err(Error::input(format!(
            "video {name:?} has {} frame(s); at least 2 frames are needed to see motion",
            v.masks.len()
        )));
    }
    let px = view.width * view.height;
    for (f, mask) in v.masks.iter().enumerate() {
        if mask.len() != px {
            return Err(Error::input(format!(
                "video {name:?} mask {f} has {} pixels but the camera renders {}x{} = {px}; the masks must match camera.json's resolution",
                mask.len(),
                view.width,
                view.height
            )));
        }
        if let Some(p) = mask
            .iter()
            .position(|x| !(x.is_finite() && (0.0..=1.0).contains(x)))
        {
            return Err(Error::input(format!(
                "video {name:?} mask {f} pixel {p} is {}; mask values must lie in [0, 1]",
                mask[p]
            )));
        }
        if !mask.iter().any(|&x| x > 0.5) {
            return Err(Error::input(format!(
                "video {name:?} mask {f} is empty (no pixel above 0.5); every frame must show the character (check the frames' alpha)"
            )));
        }
    }
    if let Some(grey) = &v.grey {
        if grey.len() != v.masks.len() {
            return Err(Error::input(format!(
                "video {name:?} has {} grey frames for {} masks; give one per frame or none",
                grey.len(),
                v.masks.len()
            )));
        }
        for (f, g) in grey.iter().enumerate() {
            if g.len() != px || g.iter().any(|x| !x.is_finite()) {
                return Err(Error::input(format!(
                    "video {name:?} grey frame {f} must have {px} finite values (camera resolution)"
                )));
            }
        }
    }
    Ok(())
}

/// Runs the whole pipeline. Inputs are checked before any work.
pub fn run(input: &Input, config: &Config, job: &Job) -> Result<(Output, Report)> {
    validate(input, config)?;
    let mut report = Report {
        vertices: input.mesh.vertex_count(),
        motions: input.motions.len(),
        refinement_kept: true,
        ..Report::default()
    };
    let mut clock = Instant::now();
    let mut lap = |name: &str, report: &mut Report| {
        report
            .timings
            .push((name.to_string(), clock.elapsed().as_secs_f64()));
        clock = Instant::now();
    };

    // Normalised units (Config::d_min).
    let frame = NormalisedFrame::of_mesh_with_up(&input.mesh, input.up)?;
    report.mirror_axis = frame.mirror_axis_name().to_string();
    report.up = (frame.norm_from_object.transpose() * Vec3::Z).to_array();
    let rest: Vec<Vec3> = input
        .mesh
        .positions
        .iter()
        .map(|&p| frame.to_norm(p))
        .collect();
    let mesh_norm = TriMesh::new(rest.clone(), input.mesh.triangles.clone())?;
    // Vertex targets per sample; samples of videos and scores get none.
    let targets: Vec<Vec<Vec3>> = input
        .motions
        .iter()
        .flat_map(|m| match m.example_frames() {
            Some(frames) => frames
                .iter()
                .map(|f| f.iter().map(|&p| frame.to_norm(p)).collect::<Vec<_>>())
                .collect::<Vec<_>>(),
            None => vec![Vec::new(); m.frame_count(config)],
        })
        .collect();
    let all_examples = input.motions.iter().all(|m| m.example_frames().is_some());
    let still = all_examples
        && input.motions.iter().all(|m| {
            m.example_frames().unwrap_or(&[]).iter().all(|f| {
                f.iter()
                    .zip(&input.mesh.positions)
                    .all(|(a, b)| ((*a - *b) * frame.scale).length() < STILL_TOLERANCE)
            })
        });
    if still {
        return Err(Error::input(
            "the motion never moves the mesh away from its rest shape; RfM needs motion to discover joints",
        ));
    }
    report.sources = input.motions.iter().map(|m| m.source.label()).collect();
    report.frames = targets.len();

    // --- Dense skeleton.
    job.stage("dense skeleton: voxelise");
    let dense = dense::build(&mesh_norm, config, job)?;
    report.occupied_voxels = dense.occupied_voxels;
    report.skeleton_voxels = dense.skeleton_voxels;
    report.dense_joints = dense.tree.positions.len();
    lap("dense skeleton", &mut report);
    if dense.tree.positions.len() < 2 {
        job.warn("the dense skeleton has a single joint: the mesh will move rigidly");
    }

    // --- Warm-up on the gated dense model.
    let hc = HardConcrete {
        temperature: config.hc_temperature as f64,
        gamma: config.hc_gamma as f64,
        zeta: config.hc_zeta as f64,
    };
    hc.validate()?;
    let motions = motion_slots(input, config);
    let nodes: Vec<V3<f32>> = dense
        .tree
        .positions
        .iter()
        .map(|p| [p.x, p.y, p.z])
        .collect();
    let node_count = nodes.len();
    let heads: Vec<Vec3> = (0..node_count)
        .map(|i| dense.tree.parents[i].map_or(dense.tree.positions[i], |p| dense.tree.positions[p]))
        .collect();
    let skeleton = axis_aligned_skeleton(&heads, &dense.tree.parents)?;
    let rig = FkRig::<f32>::new(&skeleton)?;
    let samples = targets.len();
    let rbf_k = config.rbf_neighbours.min(node_count);
    let crossing = CrossingBarrier::new(
        &dense.tree.parents,
        &nodes,
        &rest.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
        config.crossing_min_tree_distance,
    )?;
    let ground_z = rest.iter().map(|p| p.z).fold(f32::INFINITY, f32::min);
    let rest3: Vec<V3<f32>> = rest.iter().map(|p| [p.x, p.y, p.z]).collect();
    let neighbours = crate::skel::rbf::rbf_neighbours(&rest3, &nodes, rbf_k)?;
    let mut warm = Model {
        rig,
        bone_count: node_count,
        nodes: nodes.clone(),
        node_bone: (0..node_count as u32).collect(),
        gate_of: Some(
            (0..node_count)
                .map(|i| dense.tree.parents[i].unwrap_or(i))
                .collect(),
        ),
        hard_concrete: hc,
        motions: motions.clone(),
        rbf_k,
        rotations: vec![0.0; samples * node_count * 3],
        root: vec![0.0; samples * 6],
        radii: vec![config.initial_radius_factor * config.d_min; node_count],
        logits: vec![config.initial_logit; node_count],
        mirror: Vec::new(),
        crossing: Some(crossing),
        ground_z,
        sparsity_radius: config.sparsity_radius as f64,
        neighbours: neighbours.clone(),
        fixed_skin: None,
        head_learning: None,
    };
    warm.refresh_mirror();
    job.stage("warm-up: initial fit");
    fit::init_from_example(&mut warm, &rest, &targets)?;
    // Eq. S1's grey from object-space normals (the normalised frame may be
    // turned), as Blender and the round-trip fixture's colour attribute shade it.
    let look = MeshLook::of_rest(&input.mesh)?;
    let rest3_all: Vec<V3<f32>> = rest.iter().map(|p| [p.x, p.y, p.z]).collect();
    let slots = motion_slots(input, config);
    for (m, slot) in input.motions.iter().zip(&slots) {
        if let MotionSource::Video(v) = &m.source {
            let view = v.camera.view()?;
            let t = video::fit_root_translation(
                &view,
                frame,
                v.world_from_mesh,
                &look,
                &rest3_all,
                &v.masks[0],
            )?;
            for s in slot.first..slot.first + slot.frames {
                warm.root[s * 6 + 3..s * 6 + 6].copy_from_slice(&t);
            }
        }
    }
    let image_terms = image_terms(input, config, &slots, &look, frame, ground_z)?;
    report.video_iou_initial = video_ious(input, &rest, &slots, &warm, &look, frame)?;
    let warm_weights = Weights {
        data: config.w_data,
        image: 1.0,
        smooth: config.w_smooth,
        ground: config.w_ground,
        gravity: config.w_gravity,
        crossing: config.w_crossing,
        sparse: config.w_sparse,
        sym: config.w_sym,
    };
    let warm_steps =
        (config.warmup_steps_per_motion * input.motions.len()).min(config.warmup_steps_max);
    let warm_stage = fit::Stage {
        name: "warm-up",
        steps: warm_steps,
        lr_kinematics: config.lr_kinematics_start as f64,
        lr_kinematics_schedule: Schedule::Linear {
            final_lr: config.lr_kinematics_end as f64,
            steps: warm_steps as u64,
        },
        lr_logits: config.lr_logits as f64,
        lr_heads: 0.0,
        weights: warm_weights,
        batch_size: config.batch_vertices,
        crossing_samples_per_step: config.crossing_frames_per_step,
        seed: config.seed,
        soft_fraction: config.video_soft_fraction,
    };
    let target = DataTarget {
        images: &image_terms,
        ..DataTarget::vertices(&targets)
    };
    report.warmup = fit::optimise(&mut warm, &rest, &target, &warm_stage, job)?;
    lap("warm-up", &mut report);

    // --- Post-process: prune, merge, bones.
    job.stage("post-process");
    let (mut fin, budget) =
        postprocess::finalise_within(&dense.tree, &warm.logits, config, config.max_bones)?;
    report.prune_logit = budget.prune_logit;
    if !budget.met {
        job.warn(format!(
            "max_bones {}: even keeping only the most certain joints leaves {} bones (the root's \
             branches each need one)",
            config.max_bones,
            fin.heads.len()
        ));
    }
    report.active_joints_after_pruning = fin.active_after_pruning;
    report.bones = fin.heads.len();

    // --- Refinement on the pruned rig (no gates).
    let bone_count = fin.heads.len();
    let fin_skeleton = axis_aligned_skeleton(&fin.heads, &fin.parents)?;
    let mut refined = Model {
        rig: FkRig::<f32>::new(&fin_skeleton)?,
        bone_count,
        nodes,
        node_bone: fin.node_bone.clone(),
        gate_of: None,
        hard_concrete: hc,
        motions,
        rbf_k,
        rotations: vec![0.0; samples * bone_count * 3],
        root: vec![0.0; samples * 6],
        radii: warm.radii.clone(),
        logits: Vec::new(),
        mirror: Vec::new(),
        crossing: None,
        ground_z,
        sparsity_radius: config.sparsity_radius as f64,
        neighbours,
        fixed_skin: None,
        head_learning: None,
    };
    if config.relocate_joints && input.motions.iter().any(|m| m.example_frames().is_some()) {
        job.stage("post-process: joints from rigid segments");
        let segments = fit::rigid_bone_motions(&refined, &rest, &targets)?;
        let partners = bones::mirror_partners(&fin.heads, &fin.tails, 0.0, MIRROR_TOLERANCE);
        let mut heads = fin.heads.clone();
        let moves = pivots::relocate(&mut heads, &fin.parents, &segments, &partners);
        move_heads(&mut fin, &heads, config.d_min);
        report.relocated_joints = moves.len();
        refined.rig = FkRig::<f32>::new(&axis_aligned_skeleton(&fin.heads, &fin.parents)?)?;
    }
    // The pruned rig starts from whichever fits the example better: the
    // warm-up's own motion (each bone moving as a dense node of its chain,
    // under the deterministic gates) or fresh rigid fits of the pruned bones
    // (their summed dense weights). Both are cheap; neither always wins
    // (long rigid chains fit poorly as one rigid body, while merged joints
    // move the pivots the warm-up's motion was fitted about).
    let dense_world = warm.world_skinning(GateMode::Deterministic)?;
    let seed_world: Vec<_> = (0..samples)
        .flat_map(|s| fin.representative.iter().map(move |&n| (s, n)))
        .map(|(s, n)| dense_world[s * node_count + n])
        .collect();
    let probe = model::Batch::draw(rest.len(), 4096, config.seed ^ 0x0B5E);
    let data_only = Weights::data_only();
    fit::set_from_world(&mut refined, &seed_world)?;
    // Mean squared vertex error on the probe vertices (example motions).
    let probe_data = |m: &Model| -> Result<f64> {
        m.evaluate(
            &rest,
            &DataTarget::vertices(&targets),
            &probe,
            &data_only,
            GateMode::Deterministic,
            &[],
        )
        .map(|(b, _)| b.data)
    };
    // A rigid alternative exists only where every sample has vertex targets.
    if all_examples {
        let mut rigid = refined.clone();
        fit::init_from_example(&mut rigid, &rest, &targets)?;
        if probe_data(&rigid)? < probe_data(&refined)? {
            refined = rigid;
        }
    }
    if config.learn_joints {
        let partners = bones::mirror_partners(&fin.heads, &fin.tails, 0.0, MIRROR_TOLERANCE);
        // Mutual pairs stay mirror images; an unpaired bone on the mirror
        // plane stays on it (`(b, b)` maps its head to x = 0).
        let mirror_pairs = partners
            .iter()
            .enumerate()
            .filter_map(|(a, p)| match p {
                Some(b) if *b > a => Some((a, *b)),
                None if fin.heads[a].x.abs() < 1e-4 => Some((a, a)),
                _ => None,
            })
            .collect();
        // The rest mesh's box: a box symmetric about x = 0 when the mesh
        // is, so the mirror projection and the clamp agree.
        let (lo, hi) = rest.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), &p| (lo.min(p), hi.max(p)),
        );
        refined.head_learning = Some(model::HeadLearning {
            anchor: refined.heads(),
            weight: config.w_joint_anchor,
            mirror_pairs,
            bounds: (lo.to_array(), hi.to_array()),
        });
    }
    let refine_stage = fit::Stage {
        name: "refinement",
        steps: config.refine_steps,
        lr_kinematics: config.lr_refine as f64,
        lr_kinematics_schedule: Schedule::Constant,
        lr_logits: 0.0,
        lr_heads: config.lr_joints as f64,
        weights: Weights {
            sparse: 0.0,
            sym: 0.0,
            crossing: 0.0,
            ..warm_weights
        },
        batch_size: config.batch_vertices,
        crossing_samples_per_step: 0,
        seed: config.seed ^ 0x5EED,
        soft_fraction: 0.0,
    };
    let before_refinement = all_examples.then(|| refined.clone());
    report.refine = fit::optimise(&mut refined, &rest, &target, &refine_stage, job)?;
    if let Some(start) = before_refinement {
        // Adam's steps are about the learning rate whatever the gradient, so
        // from an exact start (a rigid part's rigid fit) refinement can only
        // add error: keep the start when it fits the probe vertices better.
        if probe_data(&start)? < probe_data(&refined)? {
            refined = start;
            report.refinement_kept = false;
        }
    }
    lap("refinement", &mut report);
    report.video_iou_final = video_ious(input, &rest, &slots, &refined, &look, frame)?;

    // --- Output in object space.
    job.stage("output");
    if refined.head_learning.is_some() {
        let learnt: Vec<Vec3> = refined
            .heads()
            .iter()
            .map(|h| Vec3::from_array(*h))
            .collect();
        move_heads(&mut fin, &learnt, config.d_min);
    }
    let rbf_weights = refined.bone_weights(&rest)?;
    report.skin_weights = "rbf".into();
    let mut out = build_output(
        input,
        config,
        &frame,
        &refined,
        &fin,
        &rbf_weights,
        &mut report,
    )?;
    if config.solve_skin_weights && all_examples {
        job.stage("skin weights from the motion");
        // A solve that fails (a program that does not converge) leaves the
        // RBF skin standing, and the user hears why.
        let solve_or_warn = |model: &Model| -> Result<Option<Vec<Vec<(u32, f32)>>>> {
            match solve_skin(config, &rest, &targets, model, &rbf_weights) {
                Ok(s) => Ok(Some(s)),
                Err(e @ (Error::Input(_) | Error::Numerical(_))) => {
                    job.warn(format!(
                        "the skin could not be solved from the motion ({e}); the last skin stands"
                    ));
                    Ok(None)
                }
                Err(e) => Err(e),
            }
        };
        if let Some(mut solved) = solve_or_warn(&refined)? {
            // Skinning decomposition's alternation (Le & Deng 2012): refit
            // the bone motion under the solved skin, then solve the skin
            // again; each round is kept only if it fits the probe vertices
            // better.
            refined.fixed_skin = Some(model::FixedSkin::from_lists(
                &solved,
                config.max_influences,
                bone_count,
            )?);
            for round in 1..config.skin_solve_rounds {
                job.checkpoint()?;
                let mut next = refined.clone();
                let stage = fit::Stage {
                    name: "skin rounds: bone motion",
                    steps: config.skin_round_steps,
                    seed: config.seed ^ 0x5EED ^ round as u64,
                    ..refine_stage.clone()
                };
                fit::optimise(
                    &mut next,
                    &rest,
                    &DataTarget::vertices(&targets),
                    &stage,
                    job,
                )?;
                if probe_data(&next)? >= probe_data(&refined)? {
                    break;
                }
                let Some(again) = solve_or_warn(&next)? else {
                    break;
                };
                next.fixed_skin = Some(model::FixedSkin::from_lists(
                    &again,
                    config.max_influences,
                    bone_count,
                )?);
                solved = again;
                refined = next;
                report.skin_rounds = round;
            }
            if refined.head_learning.is_some() {
                let learnt: Vec<Vec3> = refined
                    .heads()
                    .iter()
                    .map(|h| Vec3::from_array(*h))
                    .collect();
                move_heads(&mut fin, &learnt, config.d_min);
            }
            let rbf_rmse = std::mem::take(&mut report.fit_rmse_percent_diagonal);
            report.fit_mae_percent_diagonal.clear();
            out = build_output(input, config, &frame, &refined, &fin, &solved, &mut report)?;
            report.rbf_skin_rmse_percent_diagonal = rbf_rmse;
            report.skin_weights = "solved".into();
        }
        lap("skin weights", &mut report);
    }
    report.joint_source = "medial_skeleton".into();
    lap("output", &mut report);
    let worst = |r: &Report| {
        r.fit_rmse_percent_diagonal
            .iter()
            .flatten()
            .fold(0.0f64, |a, &b| a.max(b))
    };
    let medial_worst = worst(&report);
    if config.rigid_parts && all_examples && medial_worst > RIGID_PART_TRY_PERCENT {
        // The medial skeleton has no joint on hinges at the surface: try
        // the motion's rigid parts and keep them if they fit much better.
        job.stage("rigid parts by motion");
        let mut trial = Report {
            fit_rmse_percent_diagonal: Vec::new(),
            fit_mae_percent_diagonal: Vec::new(),
            ..report.clone()
        };
        match rigid_part_output(input, config, &frame, &rest, &targets, &mut trial, job) {
            Ok(parts) if worst(&trial) < RIGID_PART_ACCEPT * medial_worst => {
                let how = match trial.rigid_parts {
                    1 => "moves rigidly, rigged as one bone".to_string(),
                    n => format!("moves as {n} rigid parts, rigged by motion segmentation"),
                };
                job.warn(format!(
                    "the medial skeleton reproduces the motion only to {medial_worst:.2}% of the diagonal \
                     (RMSE); the mesh {how} instead ({:.3}%)",
                    worst(&trial)
                ));
                out = parts;
                report = trial;
                report.joint_source = "rigid_parts".into();
                // These described the medial rig, now discarded.
                report.relocated_joints = 0;
                report.refinement_kept = true;
                report.skin_rounds = 0;
                report.skin_weights = if config.solve_skin_weights {
                    "solved".into()
                } else {
                    "rigid_parts".into()
                };
                report.rbf_skin_rmse_percent_diagonal.clear();
            }
            Ok(_) => {}
            // The medial rig stands, and the user hears why no other came.
            Err(e @ (Error::Input(_) | Error::Numerical(_))) => {
                job.warn(format!(
                    "rigid parts by motion were not tried to the end: {e}; the medial rig stands"
                ));
            }
            Err(e) => return Err(e),
        }
        lap("rigid parts", &mut report);
    }
    for (m, rmse) in input.motions.iter().zip(&report.fit_rmse_percent_diagonal) {
        if let Some(rmse) = rmse.filter(|r| *r > POOR_FIT_PERCENT) {
            job.warn(format!(
                "motion '{}': the rig reproduces it only to {rmse:.2}% of the bounding-box diagonal (RMSE, \
                 above {POOR_FIT_PERCENT}%). Parts that turn about a hinge on their surface (lids, doors) \
                 or slide have no joint of the medial skeleton at the hinge; check the result, or rig \
                 such parts by hand",
                m.name
            ));
        }
    }
    report.warnings = job.warnings();
    Ok((out, report))
}

/// Moves the final skeleton's heads to `heads`: a parent whose tail sat on
/// a moved head follows it, any other tail moves with its own head, and a
/// bone left shorter than 1e-4 gets a tail `d_min` above its head.
fn move_heads(fin: &mut postprocess::FinalSkeleton, heads: &[Vec3], d_min: f32) {
    let n = fin.heads.len();
    let mut on_child = vec![false; n];
    for b in 0..n {
        if let Some(p) = fin.parents[b] {
            if (fin.tails[p] - fin.heads[b]).length() < 1e-6 {
                fin.tails[p] = heads[b];
                on_child[p] = true;
            }
        }
    }
    // A tail on no child's head (leaves, the root bone) moves with its
    // own head, keeping the bone's length and direction.
    for b in 0..n {
        if !on_child[b] {
            fin.tails[b] += heads[b] - fin.heads[b];
        }
    }
    fin.heads = heads.to_vec();
    for b in 0..fin.heads.len() {
        if (fin.tails[b] - fin.heads[b]).length() < 1e-4 {
            fin.tails[b] = fin.heads[b] + Vec3::Z * d_min;
        }
    }
}

fn motion_slots(input: &Input, config: &Config) -> Vec<MotionSlot> {
    let mut first = 0;
    input
        .motions
        .iter()
        .map(|m| {
            let frames = m.frame_count(config);
            let wants = match m.source {
                MotionSource::Example { .. } => config.example_physics,
                MotionSource::Video(_) => config.video_physics,
                // The paper's own setting: Eq. 7-8 for grounded prompts.
                MotionSource::Score(_) => true,
            };
            let slot = MotionSlot {
                first,
                frames,
                physics: wants && m.ground == Ground::Grounded,
            };
            first += frames;
            slot
        })
        .collect()
}

fn video_space(v: &VideoSource, frame: NormalisedFrame) -> render_view::CameraSpace {
    render_view::CameraSpace::Object {
        frame,
        world_from_object: v.world_from_mesh,
    }
}

fn camera_rig(config: &Config) -> sds::CameraRig {
    sds::CameraRig {
        views: config.sds_views_per_step,
        resolution: config.sds_resolution,
        fov_deg: config.sds_fov_deg,
        elevation_deg: config.sds_elevation_deg,
        distance: config.sds_distance,
    }
}

/// The rendered data terms of the video and score motions.
fn image_terms<'a>(
    input: &'a Input,
    config: &Config,
    slots: &[MotionSlot],
    look: &'a MeshLook,
    frame: NormalisedFrame,
    ground_z: f32,
) -> Result<Vec<Box<dyn ImageTerm + 'a>>> {
    let mut terms: Vec<Box<dyn ImageTerm + 'a>> = Vec::new();
    for (i, (m, slot)) in input.motions.iter().zip(slots).enumerate() {
        match &m.source {
            MotionSource::Example { .. } => {}
            MotionSource::Video(v) => terms.push(Box::new(video::VideoTerm {
                first: slot.first,
                view: v.camera.view()?,
                space: video_space(v, frame),
                look,
                masks: &v.masks,
                grey: v.grey.as_deref(),
                w_silhouette: config.w_video_silhouette,
                w_shading: config.w_video_shading,
                soft_sigma: config.video_soft_sigma,
                frames_per_step: config.video_frames_per_step,
            })),
            MotionSource::Score(sc) => terms.push(Box::new(sds::ScoreTerm {
                first: slot.first,
                frames: slot.frames,
                look,
                provider: sc.provider.clone(),
                prompt: sc.prompt.clone(),
                negative_prompt: config.sds_negative_prompt.clone(),
                guidance: config.sds_guidance,
                t_range: config.sds_t_range,
                rig: camera_rig(config),
                resample_cameras: config.sds_resample_cameras,
                camera_seed: sds::motion_camera_seed(config.seed, i),
                ground_z,
                w_sds: config.w_sds,
            })),
        }
    }
    Ok(terms)
}

/// The cameras score motion `motion` uses at every step when
/// `sds_resample_cameras` is off (what a provider tied to fixed views, such
/// as [`crate::provider::quadratic_score::QuadraticScore`], must be built
/// for), in normalised units. Errors if `motion` is not a score motion.
pub fn sds_fixed_cameras(input: &Input, config: &Config, motion: usize) -> Result<Vec<Camera>> {
    let slots = motion_slots(input, config);
    match (input.motions.get(motion), slots.get(motion)) {
        (
            Some(Motion {
                source: MotionSource::Score(_),
                ..
            }),
            Some(slot),
        ) => Ok(sds::motion_cameras(
            &camera_rig(config),
            sds::motion_camera_seed(config.seed, motion),
            slot.first,
        )),
        _ => Err(Error::input(format!(
            "motion {motion} is not a score motion"
        ))),
    }
}

/// Mean silhouette IoU of each video motion under `model` (deterministic
/// gates); `None` for other motions.
fn video_ious(
    input: &Input,
    rest: &[Vec3],
    slots: &[MotionSlot],
    model: &Model,
    look: &MeshLook,
    frame: NormalisedFrame,
) -> Result<Vec<Option<f64>>> {
    if !input
        .motions
        .iter()
        .any(|m| matches!(m.source, MotionSource::Video(_)))
    {
        return Ok(vec![None; input.motions.len()]);
    }
    let posed = model.posed_vertices(rest, GateMode::Deterministic)?;
    input
        .motions
        .iter()
        .zip(slots)
        .map(|(m, slot)| match &m.source {
            MotionSource::Video(v) => {
                let frames: Vec<&[V3<f32>]> = (slot.first..slot.first + slot.frames)
                    .map(|s| posed[s].as_slice())
                    .collect();
                video::mean_iou(
                    &v.camera.view()?,
                    video_space(v, frame),
                    look,
                    &frames,
                    &v.masks,
                )
                .map(Some)
            }
            _ => Ok(None),
        })
        .collect()
}

/// Object space from normalised units, for a transform: `N^-1 S N`.
fn to_object_space(frame: &NormalisedFrame, s: &crate::skel::Affine<f32>) -> Mat4 {
    let m = output::mat4_of(s);
    let n = frame.norm_from_object_mat4();
    n.inverse() * m * n
}

/// Per vertex skin weights solved against the example motions with the
/// refined bone motion fixed ([`skin_solve`]), starting from and pulled
/// towards `rbf` ([`Model::bone_weights`]).
fn solve_skin(
    config: &Config,
    rest: &[Vec3],
    targets: &[Vec<Vec3>],
    model: &Model,
    rbf: &[Vec<(u32, f32)>],
) -> Result<Vec<Vec<(u32, f32)>>> {
    // The prior's bones first, so a cap on the program's size never drops
    // them.
    let near = model.candidate_bones(rest, config.skin_solve_nodes)?;
    let candidates: Vec<Vec<u32>> = near
        .iter()
        .zip(rbf)
        .map(|(near, prior)| {
            let mut c: Vec<u32> = prior.iter().map(|e| e.0).collect();
            for &b in near {
                if !c.contains(&b) {
                    c.push(b);
                }
            }
            c.truncate(crate::solve::simplex_qp::MAX_VARIABLES);
            c
        })
        .collect();
    let world = model.world_skinning(GateMode::Deterministic)?;
    skin_solve::solve(
        rest,
        targets,
        &world,
        model.bone_count,
        rbf,
        &candidates,
        skin_solve::SkinSolveSettings {
            regularisation: config.skin_solve_regularisation as f64,
            max_influences: config.max_influences,
        },
    )
}

/// The output of the medial rig: skin weights `per_vertex` ((bone, weight)
/// pairs, cut to the largest `max_influences` and renormalised), the
/// model's fitted motion.
fn build_output(
    input: &Input,
    config: &Config,
    frame: &NormalisedFrame,
    model: &Model,
    fin: &postprocess::FinalSkeleton,
    per_vertex: &[Vec<(u32, f32)>],
    report: &mut Report,
) -> Result<Output> {
    let influences = config.max_influences;
    let mut weight_indices = Vec::with_capacity(per_vertex.len() * influences);
    let mut weight_values = Vec::with_capacity(per_vertex.len() * influences);
    for per_bone in per_vertex {
        let mut per_bone = per_bone.clone();
        per_bone.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        per_bone.truncate(influences);
        let sum: f32 = per_bone.iter().map(|e| e.1).sum();
        for i in 0..influences {
            let (b, w) = per_bone.get(i).copied().unwrap_or((0, 0.0));
            weight_indices.push(b);
            weight_values.push(if sum > 0.0 {
                w / sum
            } else if i == 0 {
                1.0
            } else {
                0.0
            });
        }
    }
    let world = model.world_skinning(GateMode::Deterministic)?;
    let skin = Skin {
        influences,
        indices: weight_indices,
        values: weight_values,
    };
    assemble_output(
        input,
        config,
        frame,
        &fin.heads,
        &fin.tails,
        &fin.parents,
        skin,
        &world,
        report,
    )
}

/// Skin weights: `influences` (bone, weight) pairs per vertex.
struct Skin {
    influences: usize,
    indices: Vec<u32>,
    values: Vec<f32>,
}

/// The rig of rigid parts found by motion ([`rigid_parts`]): one bone per
/// part, moving with the part's fitted motion, weight 1 on its vertices
/// (with `Config::solve_skin_weights`, the start of a skin solve over each
/// part's bone and its neighbours in the tree). Needs vertex targets for
/// every sample.
fn rigid_part_output(
    input: &Input,
    config: &Config,
    frame: &NormalisedFrame,
    rest: &[Vec3],
    targets: &[Vec<Vec3>],
    report: &mut Report,
    job: &Job,
) -> Result<Output> {
    let (lo, hi) = rest.iter().fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(lo, hi), &p| (lo.min(p), hi.max(p)),
    );
    let tolerance = RIGID_PART_TOLERANCE_PERCENT / 100.0 * (hi - lo).length() as f64;
    // One bone per part: a bone budget caps the parts too.
    let max_parts = match config.max_bones {
        0 => config.rigid_parts_max,
        budget => config.rigid_parts_max.min(budget),
    };
    let seg = rigid_parts::segment(rest, targets, max_parts, tolerance, job)?;
    let tree = rigid_parts::part_tree(rest, &seg, postprocess::ROOT_BONE_LENGTH)?;
    let mut bone_of_part = vec![0u32; seg.parts];
    for (bone, &part) in tree.part.iter().enumerate() {
        bone_of_part[part] = bone as u32;
    }
    let influences = config.max_influences;
    let mut skin = Skin {
        influences,
        indices: vec![0; rest.len() * influences],
        values: vec![0.0; rest.len() * influences],
    };
    for (v, &part) in seg.part_of.iter().enumerate() {
        skin.indices[v * influences] = bone_of_part[part as usize];
        skin.values[v * influences] = 1.0;
    }
    let world: Vec<crate::skel::Affine<f32>> = seg
        .motions
        .iter()
        .flat_map(|m| {
            tree.part
                .iter()
                .map(move |&p| fit::affine_from(m[p].0, m[p].1))
        })
        .collect();
    if config.solve_skin_weights {
        // Blend across the joints where the parts are not quite rigid (a
        // skinned character cut into parts): each vertex may also take its
        // part bone's parent and children, starting from weight 1 on its own.
        let nb = tree.part.len();
        let mut neighbours: Vec<Vec<u32>> = (0..nb).map(|b| vec![b as u32]).collect();
        for (b, p) in tree.parents.iter().enumerate() {
            if let Some(p) = *p {
                neighbours[b].push(p as u32);
                neighbours[p].push(b as u32);
            }
        }
        let prior: Vec<Vec<(u32, f32)>> = seg
            .part_of
            .iter()
            .map(|&part| vec![(bone_of_part[part as usize], 1.0)])
            .collect();
        let candidates: Vec<Vec<u32>> = prior
            .iter()
            .map(|p| {
                let own = &neighbours[p[0].0 as usize];
                own[..own.len().min(crate::solve::simplex_qp::MAX_VARIABLES)].to_vec()
            })
            .collect();
        let solved = skin_solve::solve(
            rest,
            targets,
            &world,
            nb,
            &prior,
            &candidates,
            skin_solve::SkinSolveSettings {
                regularisation: config.skin_solve_regularisation as f64,
                max_influences: influences,
            },
        );
        match solved {
            Ok(solved) => {
                skin.values.fill(0.0);
                for (v, list) in solved.iter().enumerate() {
                    for (i, &(b, w)) in list.iter().enumerate() {
                        skin.indices[v * influences + i] = b;
                        skin.values[v * influences + i] = w;
                    }
                }
            }
            // Weight 1 per part stands.
            Err(e @ (Error::Input(_) | Error::Numerical(_))) => job.warn(format!(
                "the rigid parts' skin could not be solved from the motion ({e}); weight 1 per part stands"
            )),
            Err(e) => return Err(e),
        }
    }
    report.rigid_parts = seg.parts;
    report.bones = tree.part.len();
    assemble_output(
        input,
        config,
        frame,
        &tree.heads,
        &tree.tails,
        &tree.parents,
        skin,
        &world,
        report,
    )
}

/// Bones in object space with Blender rest frames and names, the skin, and
/// per motion the pose-bone clip and the fitted animation (scored against
/// example motions into `report`), from a rig in normalised units: bone
/// `heads`, `tails`, `parents` (parents first) and `world`, the skinning
/// transform of every bone in every sample (`s * bones + b`).
#[allow(clippy::too_many_arguments)]
fn assemble_output(
    input: &Input,
    config: &Config,
    frame: &NormalisedFrame,
    heads_norm: &[Vec3],
    tails_norm: &[Vec3],
    parents: &[Option<usize>],
    skin: Skin,
    world: &[crate::skel::Affine<f32>],
    report: &mut Report,
) -> Result<Output> {
    let nb = heads_norm.len();
    let heads: Vec<Vec3> = heads_norm.iter().map(|&p| frame.from_norm(p)).collect();
    let tails: Vec<Vec3> = tails_norm.iter().map(|&p| frame.from_norm(p)).collect();
    let rolls: Vec<f32> = heads
        .iter()
        .zip(&tails)
        .map(|(h, t)| output::sensible_roll(*t - *h))
        .collect();
    let armature_from_bone_rest: Vec<Mat4> = (0..nb)
        .map(|b| {
            Mat4::from_rotation_translation(
                Quat::from_mat3(&bone_rotation(tails[b] - heads[b], rolls[b])),
                heads[b],
            )
        })
        .collect();
    // Named in normalised units, whose x = 0 is the mesh's mirror plane
    // (`NormalisedFrame::of_mesh`).
    let names = bones::name_bones(heads_norm, tails_norm, parents, 0.0, MIRROR_TOLERANCE);
    let Skin {
        influences,
        indices: weight_indices,
        values: weight_values,
    } = skin;

    // Clips and the fitted animation.
    let mut clips = Vec::new();
    let mut fitted_frames = Vec::new();
    let mut first = 0;
    let diagonal = {
        let (lo, hi) = input.mesh.bounds();
        (hi - lo).length()
    };
    for m in &input.motions {
        let n_frames = m.frame_count(config);
        let mut rotations_wxyz = Vec::with_capacity(n_frames * nb);
        let mut locations = Vec::with_capacity(n_frames * nb);
        let mut fitted = Vec::with_capacity(n_frames);
        for f in 0..n_frames {
            let s = first + f;
            let skin_obj: Vec<Mat4> = (0..nb)
                .map(|b| to_object_space(frame, &world[s * nb + b]))
                .collect();
            for (q, t) in output::pose_basis(&armature_from_bone_rest, parents, &skin_obj) {
                rotations_wxyz.push([q.w, q.x, q.y, q.z]);
                locations.push([t.x, t.y, t.z]);
            }
            let posed: Vec<Vec3> = (0..input.mesh.vertex_count())
                .map(|v| {
                    (0..influences).fold(Vec3::ZERO, |acc, i| {
                        let w = weight_values[v * influences + i];
                        let b = weight_indices[v * influences + i] as usize;
                        acc + skin_obj[b].transform_point3(input.mesh.positions[v]) * w
                    })
                })
                .collect();
            fitted.push(posed);
        }
        let scores = match m.example_frames() {
            Some(truth) => Some(
                metrics::reconstruction_scores(&fitted, truth, diagonal)
                    .ok_or_else(|| Error::numerical("could not score the fit"))?,
            ),
            None => None,
        };
        report
            .fit_rmse_percent_diagonal
            .push(scores.as_ref().map(|s| s.rmse_percent_diagonal));
        report
            .fit_mae_percent_diagonal
            .push(scores.as_ref().map(|s| s.mae_percent_diagonal));
        clips.push(ClipOut {
            name: m.name.clone(),
            fps: m.fps,
            frames: n_frames,
            rotations_wxyz,
            locations,
        });
        fitted_frames.push(fitted);
        first += n_frames;
    }
    Ok(Output {
        bone_names: names,
        parents: parents.to_vec(),
        heads,
        tails,
        rolls,
        armature_from_bone_rest,
        influences,
        weight_indices,
        weight_values,
        clips,
        fitted_frames,
    })
}

#[cfg(test)]
mod source_tests;

#[cfg(test)]
mod asset_tests {
    use super::*;

    /// RobotExpressive is made of rigid parts, each skinned to one joint;
    /// its torso's clips are rigid motions, whose rigid initial fit is exact
    /// (its seam-duplicated vertices once gave bones a support on one line
    /// and a free turn, 8 % RMSE) and which refinement must not spoil.
    #[test]
    fn a_robot_part_moving_rigidly_is_reproduced_exactly() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../tests/fixtures/RobotExpressive.glb");
        let scene = crate::io::gltf::read_path(&path).unwrap();
        let found = gltf_io::input_from_scene(
            &scene,
            gltf_io::FrameBudget {
                per_clip: 60,
                total: usize::MAX,
            },
            Some("Torso"),
        )
        .unwrap();
        let mut input = found.input.clone();
        input.motions.truncate(2);
        let config = Config {
            voxel_resolution: 96,
            smoothing_sigma: 1.5,
            warmup_steps_per_motion: 50,
            refine_steps: 50,
            rigid_parts: false,
            ..Config::default()
        };
        let (_, report) = run(&input, &config, &Job::new()).unwrap();
        for rmse in &report.fit_rmse_percent_diagonal {
            assert!(rmse.unwrap() < 0.01, "{report:?}");
        }
        assert!(report.warnings.is_empty(), "{:?}", report.warnings);
    }
}
