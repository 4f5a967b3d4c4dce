//! glTF in and out of motion transfer (the CLI's `limber transfer`).
//!
//! In: the target's meshes skinned to the file's first skin, merged, with
//! weights and colours, exactly as animate from video reads them
//! ([`afv::gltf_io::rig_from_source`]; its module docs give the object
//! space: the file's world at rest, Blender axes).
//!
//! Out: [`write_output`] writes the target file back (every node, mesh,
//! primitive and material; vertex counts and order kept) with a new skin
//! of the same joint names and hierarchy whose rest pose is the adapted
//! skeleton and equals its bind pose; the meshes moved to the adapted rest
//! (`s p_k(l)`) and bound to it; the offsets `s o_k` as one morph target,
//! [`OFFSETS_TARGET`] (morph then skin, as glTF orders them), which the
//! clip keeps at weight 1 on every frame (its default weight is 0, as the
//! edit gives every added target); and one clip, [`CLIP_NAME`], frame `k`
//! at time `k / fps`.

use glam::Vec3;

use super::Output;
use crate::error::{Error, Result};
use crate::io::gltf_edit::Source;
use crate::io::scene::{Channel, Clip, MorphTarget};
use crate::pipeline::animate_from_video::gltf_io::{self as afv_io, FileRig};
use crate::skel::Skeleton;

/// Name of the animation [`write_output`] adds.
pub const CLIP_NAME: &str = "limber_transfer";
/// Name of the offsets' morph target (the Blender shape key).
pub const OFFSETS_TARGET: &str = "limber_offsets";

/// The target's rig read from a file (see the module docs).
///
/// Errors ([`Error::Input`]): a file without a skinned mesh (motion
/// transfer moves a rigged target; rig it first, e.g. with `limber rig`),
/// and every error of [`afv_io::rig_from_source`].
pub fn target_from_source(source: &Source) -> Result<FileRig> {
    if !afv_io::has_skin(source) {
        return Err(Error::input(
            "the target has no skinned mesh: motion transfer moves a rigged character (a glTF skin with joints and weights); rig it first, e.g. with `limber rig`",
        ));
    }
    afv_io::rig_from_source(source)
}

/// The output file (module docs) and the writer's notes.
///
/// Errors ([`Error::Input`]): an output whose frames, bones or vertices do
/// not match `rig`, non-finite values, a non-positive `fps`.
pub fn write_output(
    source: &Source,
    rig: &FileRig,
    out: &Output,
    fps: f32,
    gltf_json: bool,
) -> Result<(Vec<u8>, Vec<String>)> {
    let frames = out.rotations.len();
    let nb = rig.skeleton.len();
    let nv = rig.mesh.vertex_count();
    if frames == 0 || !(fps.is_finite() && fps > 0.0) {
        return Err(Error::input(format!(
            "nothing to write: {frames} frames at {fps} fps"
        )));
    }
    if out.armature_from_bone_rest.len() != nb
        || out.rest_vertices.len() != nv
        || out.offsets.len() != nv
        || out.root_rotation.len() != frames
        || out.root_translation.len() != frames
        || out.rotations.iter().any(|r| r.len() != nb)
    {
        return Err(Error::input(
            "the transfer's output does not match the target's bones, vertices or frames",
        ));
    }
    let finite = out
        .rest_vertices
        .iter()
        .chain(&out.offsets)
        .all(|v| v.is_finite())
        && out.armature_from_bone_rest.iter().all(|m| m.is_finite())
        && out
            .rotations
            .iter()
            .flatten()
            .chain(&out.root_rotation)
            .chain(&out.root_translation)
            .flatten()
            .all(|v| v.is_finite());
    if !finite {
        return Err(Error::input(
            "the transfer's output holds NaN or infinite values",
        ));
    }
    let adapted = FileRig {
        skeleton: Skeleton::new(
            rig.skeleton.names.clone(),
            rig.skeleton.parents.clone(),
            out.armature_from_bone_rest.clone(),
        )?,
        ..rig.clone()
    };
    let (mut edit, _, mut channels) = afv_io::bind_and_animate_joints(
        source,
        &adapted,
        &afv_io::JointMotion {
            root_rotation: &out.root_rotation,
            root_translation: &out.root_translation,
            rotations: &out.rotations,
        },
    )?;
    let scene = source.scene();
    for part in &rig.parts {
        let rows = part.first_vertex..part.first_vertex + part.vertex_count;
        edit.set_bound_positions(part.mesh, &out.rest_vertices[rows.clone()])?;
        let deltas: Vec<Vec3> = out.offsets[rows].to_vec();
        edit.add_morph_targets(
            part.mesh,
            &[MorphTarget {
                name: OFFSETS_TARGET.into(),
                position_deltas: deltas,
            }],
        )?;
        // The source's own targets keep their default weights; the offsets
        // are on (weight 1) at every frame.
        let mesh = &scene.meshes[part.mesh];
        let mut w = mesh.morph_weights.clone();
        w.resize(mesh.morph_targets.len(), 0.0);
        w.push(1.0);
        channels.push(Channel::MorphWeights {
            mesh: part.mesh,
            values: vec![w; frames],
        });
    }
    edit.add_clip(&Clip {
        name: CLIP_NAME.into(),
        times: (0..frames).map(|k| k as f32 / fps).collect(),
        channels,
    })?;
    edit.finish(gltf_json)
}
