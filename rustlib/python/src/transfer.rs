//! `limber_core.transfer_motion`: a video's motion onto a rigged target of
//! other proportions, its skeleton adapted (core:
//! `pipeline::transfer_motion`, paper 004 MorphGS).
//!
//! The arguments are animate from video's (`crate::animate`), except that
//! the target's rig is required: motion transfer adapts a given skeleton.

use glam::Mat3;
use limber_core::mesh::TriMesh;
use limber_core::pipeline::animate_from_video::{self as afv, Video};
use limber_core::pipeline::transfer_motion::{self as tm, Config, Input, Output};
use limber_core::skel::{blender::roll_from_matrix, Skeleton};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::animate::{
    animated_out, camera_args, check_fps, pose_actions, rig_of, skin_of, video_args,
    with_estimate_warning, Rig,
};
use crate::arrays::{self, Dim};
use crate::convert::{
    armature_dict, config_of, job_of, json_to_py, owned, parents_out, vec3s_out, ArmatureArrays,
};
use crate::errors::{self, guard, guard_detached, input};

/// The adapted tails: each bone keeps its rest rotation and roll, and its
/// length grows by the length ratio of the child whose rest head lies
/// nearest the bone's old tail (that child's head is where the tail
/// pointed), or by the global scale for a bone without children.
fn adapted_tails(rig: &Rig, out: &Output) -> Vec<[f32; 3]> {
    let sk = &rig.skeleton;
    let b = sk.len();
    (0..b)
        .map(|i| {
            let rest = sk.armature_from_bone_rest[i];
            let axis = rest.y_axis.truncate();
            let tail = rest.w_axis.truncate() + axis * rig.lengths[i];
            let nearest = (0..b)
                .filter(|&c| sk.parents[c] == Some(i))
                .map(|c| {
                    let d = sk.armature_from_bone_rest[c]
                        .w_axis
                        .truncate()
                        .distance_squared(tail);
                    (c, d)
                })
                .min_by(|x, y| x.1.total_cmp(&y.1));
            let ratio = match nearest {
                Some((c, _)) => out.length_ratio[c],
                None => out.global_scale,
            };
            let ratio = if ratio.is_finite() && ratio > 0.0 {
                ratio
            } else {
                out.global_scale
            };
            let head = out.armature_from_bone_rest[i].w_axis.truncate();
            (head + axis * (rig.lengths[i] * ratio)).to_array()
        })
        .collect()
}

/// The payload (see [`transfer_motion`]).
#[allow(clippy::too_many_arguments)]
fn payload<'py>(
    py: Python<'py>,
    rig: &Rig,
    deform: Vec<bool>,
    out: &Output,
    report: &tm::Report,
    name: &str,
    fps: f32,
) -> PyResult<Bound<'py, PyDict>> {
    let sk = &rig.skeleton;
    let b = sk.len();
    let v = out.rest_vertices.len();
    let adapted = Skeleton::new(
        sk.names.clone(),
        sk.parents.clone(),
        out.armature_from_bone_rest.clone(),
    )
    .map_err(|e| errors::to_py(py, e.into()))?;
    let p = PyDict::new(py);
    let armature = ArmatureArrays {
        name: format!("{name}_rig"),
        bone_names: sk.names.clone(),
        parents: parents_out(&sk.parents),
        heads: out
            .armature_from_bone_rest
            .iter()
            .map(|m| m.w_axis.truncate().to_array())
            .collect(),
        tails: adapted_tails(rig, out),
        rolls: sk
            .armature_from_bone_rest
            .iter()
            .map(|m| roll_from_matrix(Mat3::from_mat4(*m)))
            .collect(),
        deform,
    };
    p.set_item("armature", armature_dict(py, armature)?)?;
    // The action poses the adapted armature: its rest matrices and the
    // transfer's roots and rotations, in animate from video's convention.
    let motion = afv::Output {
        root_rotation: out.root_rotation.clone(),
        root_translation: out.root_translation.clone(),
        rotations: out.rotations.clone(),
        morph_deltas: Vec::new(),
        vertices: Vec::new(),
    };
    p.set_item("actions", pose_actions(py, &adapted, &motion, name, fps)?)?;
    p.set_item(
        "rest_vertices",
        owned(py, vec3s_out(&out.rest_vertices), &[v, 3])?,
    )?;
    p.set_item("offsets", owned(py, vec3s_out(&out.offsets), &[v, 3])?)?;
    p.set_item("global_scale", out.global_scale)?;
    p.set_item("length_ratio", owned(py, out.length_ratio.clone(), &[b])?)?;
    p.set_item("bone_lengths", json_to_py(py, &report.bone_lengths)?)?;
    Ok(p)
}

/// Transfers the motion of a video (another character filmed by a fixed
/// camera) onto a rigged target, adapting its global scale, bone lengths
/// and shape to the filmed character (MorphGS, paper 004, Eq. 1-5).
///
/// Keyword-only arguments (V vertices, T triangles, B bones, F frames,
/// H x W pixels):
/// - `positions` float32[V,3] the target at rest (its bind pose) in its
///   object space; `triangles` uint32 or int32 [T,3]; `colors`
///   float32[V,3] linear RGB per vertex;
/// - `armature` {"bone_names", "parents" int32[B] (-1 roots, parents
///   first), "armature_from_bone_rest" float32[B,4,4] rows first (rigid,
///   in the mesh's object space), "bone_lengths" float32[B], optionally
///   "deform" bool[B] (kept on the adapted armature; default all)} and
///   `weights` float32[V,B] (every vertex weighted): both required, a
///   missing one is an `InputError` before any work;
/// - `frames` float32[F,H,W,3] linear RGB (F >= 2); `masks`
///   float32[F,H,W] in [0, 1], or None with `segment=` ("median",
///   "key=RRGGBB");
/// - `camera` the video's fixed camera (camera.json text or dict, Blender
///   world) or None to estimate it from frame 0's mask on the target at
///   rest; `world_from_mesh` float32[4,4] rows first (default identity);
///   `fps` when the camera gives none;
/// - `config` JSON string or dict of `pipeline::transfer_motion::Config`;
///   `seed`, when given, replaces the config's; `job` a `limber_core.Job`;
///   `name` names the action and the armature (`name + "_rig"`).
///
/// Returns `(payload, report, animated)`. The payload: "armature" (the
/// same bone names, parents, rolls and deform flags; heads at the adapted
/// rest, each tail moved along its bone by the length ratio of the child
/// whose head was nearest it, or the global scale), "actions" (one action
/// posing the adapted armature, frame k at `frame_start + k * scene_fps /
/// fps`), "rest_vertices" float32[V,3] (the adapted rest, without
/// offsets), "offsets" float32[V,3] (the shape key's deltas),
/// "global_scale", "length_ratio" float32[B] and "bone_lengths" (per bone
/// {"bone", "rest", "adapted", "ratio"}), all in the mesh's object space.
/// The report is the core's with the camera used ("camera",
/// "camera_estimate" when estimated), the mask source, fps, warnings and
/// the config; `animated` float32[F,V,3] every frame's mesh in object
/// space. The GIL is released while the core runs.
#[pyfunction]
#[pyo3(signature = (
    *, positions, triangles, colors, frames, armature=None, weights=None, masks=None,
    segment=None, camera=None, world_from_mesh=None, fps=24.0, config=None, seed=None,
    job=None, name="transfer"
))]
#[allow(clippy::too_many_arguments)]
pub fn transfer_motion<'py>(
    py: Python<'py>,
    positions: &Bound<'py, PyAny>,
    triangles: &Bound<'py, PyAny>,
    colors: &Bound<'py, PyAny>,
    frames: &Bound<'py, PyAny>,
    armature: Option<&Bound<'py, PyAny>>,
    weights: Option<&Bound<'py, PyAny>>,
    masks: Option<&Bound<'py, PyAny>>,
    segment: Option<&str>,
    camera: Option<&Bound<'py, PyAny>>,
    world_from_mesh: Option<&Bound<'py, PyAny>>,
    fps: f32,
    config: Option<&Bound<'py, PyAny>>,
    seed: Option<u64>,
    job: Option<&Bound<'py, PyAny>>,
    name: &str,
) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    guard(|| {
        let (armature, weights) = match (armature, weights) {
            (Some(a), Some(w)) if !a.is_none() && !w.is_none() => (a, w),
            _ => {
                return Err(input(
                    py,
                    "motion transfer moves a rigged target: give armature= and weights= (the target's rig and skin); rig the mesh first, e.g. with Rig From Motion",
                ))
            }
        };
        let (positions, triangles) = arrays::mesh(py, positions, triangles)?;
        let v = positions.len();
        let mut config: Config = config_of(py, config, "motion-transfer")?;
        if let Some(seed) = seed {
            config.seed = seed;
        }
        config.validate().map_err(|e| errors::to_py(py, e.into()))?;
        let job = job_of(job)?;
        check_fps(py, fps)?;
        let (colours, _) = arrays::f32_rows::<3>(colors, "colors", &[Dim::Is(v), Dim::Is(3)])?;
        let rig = rig_of(py, armature)?;
        let b = rig.skeleton.len();
        let deform = match arrays::opt_item(&arrays::dict(armature, "armature")?, "deform")? {
            Some(d) => arrays::bools(&d, "armature['deform']", b)?,
            None => vec![true; b],
        };
        let skin = skin_of(py, weights, v, b)?;
        let video = video_args(py, frames, masks, segment, "motion transfer")?;
        let (camera, world_from_object) = camera_args(py, camera, world_from_mesh)?;
        let result = py.detach(|| {
            guard_detached(|| {
                let mesh = TriMesh::new(positions, triangles)?;
                let filmed = video.masks_and_camera(camera, &mesh, world_from_object, fps, &job)?;
                let fps = filmed.fps;
                let input_data = Input {
                    mesh,
                    skeleton: rig.skeleton.clone(),
                    weights: skin,
                    colours,
                    camera: filmed.camera.clone(),
                    world_from_object,
                    video: Video {
                        rgb: filmed.rgb,
                        masks: filmed.masks,
                        fps,
                    },
                };
                let (out, report) = tm::run(&input_data, &config, &job)?;
                let warnings = with_estimate_warning(&report.warnings, filmed.estimate.as_ref());
                let summary = serde_json::json!({
                    "report": report,
                    "camera": filmed.camera,
                    "camera_estimate": filmed.estimate,
                    "masks": filmed.mask_source,
                    "fps": fps,
                    "warnings": warnings,
                    "config": config,
                });
                Ok((out, report, summary, fps))
            })
        });
        let (out, report, summary, fps) = result.map_err(|e| errors::to_py(py, e))?;
        if out.rest_vertices.len() != v || out.armature_from_bone_rest.len() != b {
            return Err(errors::raise(
                py,
                errors::Kind::Limber,
                "internal error: the transfer's output does not match the target",
            ));
        }
        let payload = payload(py, &rig, deform, &out, &report, name, fps)?;
        let animated = animated_out(py, &out.vertices, v)?;
        Ok((payload, json_to_py(py, &summary)?, animated))
    })
}

/// The motion-transfer default config as a dict.
#[pyfunction]
pub fn transfer_motion_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyAny>> {
    guard(|| json_to_py(py, &Config::default()))
}
