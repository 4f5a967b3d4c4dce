//! A rig for a mesh that has none, discovered from the video itself (issue
//! 14 item 2): the paper rigs such meshes with a learned rigger; Limber
//! rigs them with rig from motion's video source (paper 001: a dense medial
//! skeleton pruned by Hard Concrete gates, fitted to the masks), whose
//! skeleton and skin then carry Eq. 8's animation model.

use glam::{Mat4, Vec3};

use crate::error::{Error, Result};
use crate::job::Job;
use crate::mesh::TriMesh;
use crate::pipeline::rig_from_motion::{
    self as rfm, Ground, Input as RigInput, Motion, MotionSource, VideoSource,
};
use crate::render::Camera;
use crate::skel::{Skeleton, SparseWeights};

/// The discovered rig, in the mesh's object space.
#[derive(Debug, Clone)]
pub struct DiscoveredRig {
    pub skeleton: Skeleton,
    pub weights: SparseWeights<f32>,
    /// Bone lengths (head to tail), for writing edit bones back.
    pub lengths: Vec<f32>,
    /// Rig from motion's report of the discovery.
    pub report: rfm::Report,
}

/// Rig from motion on `masks` (one per video frame, `camera`'s resolution)
/// of `mesh` placed in the camera's world by `world_from_object`, the
/// world's +Z taken as up. `config` is rig from motion's (its defaults are
/// the paper's steps; fewer steps rig faster and coarser).
///
/// Errors: those of [`rfm::run`] (masks of the wrong size, an empty mask,
/// fewer than two frames, ...), [`Error::Input`] for a singular placement.
pub fn discover_rig(
    mesh: &TriMesh,
    camera: &Camera,
    world_from_object: Mat4,
    masks: &[Vec<f32>],
    fps: f32,
    config: &rfm::Config,
    job: &Job,
) -> Result<DiscoveredRig> {
    let linear = glam::Mat3::from_mat4(world_from_object);
    if !(world_from_object.is_finite() && linear.determinant().abs() > 1e-12) {
        return Err(Error::input(
            "the mesh's placement in the world is singular or not finite",
        ));
    }
    let up = (linear.inverse() * Vec3::Z).normalize_or_zero();
    let input = RigInput {
        mesh: mesh.clone(),
        motions: vec![Motion {
            name: "video".into(),
            fps,
            ground: Ground::Grounded,
            source: MotionSource::Video(VideoSource {
                camera: camera.clone(),
                world_from_mesh: world_from_object,
                masks: masks.to_vec(),
                grey: None,
            }),
        }],
        up: (up != Vec3::ZERO).then_some(up),
    };
    let (out, report) = rfm::run(&input, config, job)?;
    let bones = out.bone_names.len();
    let lengths = out
        .heads
        .iter()
        .zip(&out.tails)
        .map(|(h, t)| (*t - *h).length())
        .collect();
    let skeleton = Skeleton::new(out.bone_names, out.parents, out.armature_from_bone_rest)?;
    let weights = SparseWeights::new(out.influences, bones, out.weight_indices, out.weight_values)?
        .normalised();
    Ok(DiscoveredRig {
        skeleton,
        weights,
        lengths,
        report,
    })
}
