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
pub mod gltf_io;
pub mod model;
pub mod objective;
pub mod render;
pub mod shape_flow;

use glam::{Mat4, Vec3};
use serde::Serialize;

use crate::mesh::TriMesh;
use crate::render::Camera;
use crate::skel::{SparseWeights, Skeleton};

pub use config::Config;
pub use shape_flow::ShapeFlowProvider;

/// The video: frames of one fixed camera, frame `k` at time `k / fps`.
#[derive(Debug, Clone)]
pub struct Video {
    /// Per frame `width * height * 3` linear RGB values (row 0 at the top)
    /// at the camera's resolution.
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
    pub timings: Vec<StageTiming>,
    /// Per frame silhouette IoU of the result against the masks.
    pub iou: Vec<f64>,
    pub mean_iou: f64,
    /// Eq. 12's terms at the last epoch (unweighted).
    pub final_losses: objective::LossTerms,
    pub epochs: usize,
    pub warnings: Vec<String>,
}
