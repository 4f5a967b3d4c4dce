//! `limber_core.animate_from_video`: a rigged static mesh animated from a
//! fixed-view video, root and local motion apart (core:
//! `pipeline::animate_from_video`, paper 000 Shape Flow Guidance).

use std::path::Path;

use glam::{Mat3, Mat4, Vec3};
use limber_core::image::Image;
use limber_core::io::gltf::ReadOptions;
use limber_core::mesh::TriMesh;
use limber_core::pipeline::animate_from_video::discover_rig::discover_rig;
use limber_core::pipeline::animate_from_video::pose_channels::pose_channels;
use limber_core::pipeline::animate_from_video::{
    self as afv, gltf_io, Config, Input, Output, ShapeFlowProvider, Video,
};
use limber_core::pipeline::rig_from_motion as rfm;
use limber_core::pipeline::video_camera::CameraEstimate;
use limber_core::render::Camera;
use limber_core::skel::{blender::roll_from_matrix, Skeleton, SparseWeights};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::arrays::{self, Dim};
use crate::convert::{
    action_dict, armature_dict, config_json, config_of, job_of, json_to_py, owned, parents_out,
    rest_armature, skin_dict, vec3s_out, ActionArrays, ArmatureArrays, RestArmature,
};
use crate::errors::{self, guard, guard_detached, input};
use crate::shape_flow::PyShapeFlow;

/// Most influences per vertex the skin keeps (Blender's Armature modifier
/// takes any number; the core's sparse LBS takes the strongest few).
const MAX_INFLUENCES: usize = 8;

/// The rig argument: `armature` {"bone_names", "parents" int32[B] (-1 for
/// roots, parents first), "armature_from_bone_rest" float32[B,4,4] rows
/// first, rigid, in the mesh's object space, "bone_lengths" float32[B]}.
pub(crate) struct Rig {
    pub(crate) skeleton: Skeleton,
    pub(crate) lengths: Vec<f32>,
}

pub(crate) fn rig_of(py: Python<'_>, armature: &Bound<'_, PyAny>) -> PyResult<Rig> {
    let d = arrays::dict(armature, "armature")?;
    let RestArmature {
        bone_names: names,
        parents,
        armature_from_bone_rest: rest,
        bone_lengths: lengths,
    } = rest_armature(py, &d)?;
    for (i, m) in rest.iter().enumerate() {
        let r = Mat3::from_mat4(*m);
        let off = (r.transpose() * r - Mat3::IDENTITY)
            .to_cols_array()
            .iter()
            .fold(0.0f32, |acc, x| acc.max(x.abs()));
        if off > 1e-3 || r.determinant() <= 0.0 {
            return Err(input(
                py,
                format!(
                    "bone {:?}: its rest matrix is not a rotation and translation (scaled or sheared); apply the armature's scale first",
                    names[i]
                ),
            ));
        }
    }
    if let Some(i) = lengths.iter().position(|l| !l.is_finite() || *l <= 0.0) {
        return Err(input(
            py,
            format!(
                "bone {:?} has length {}; bones need a positive length",
                names[i], lengths[i]
            ),
        ));
    }
    let skeleton = Skeleton::new(names, parents, rest).map_err(|e| errors::to_py(py, e.into()))?;
    Ok(Rig { skeleton, lengths })
}

/// Dense `weights` float32[V,B] (a vertex's weight on each bone, in the
/// armature's bone order) as the strongest few per vertex, renormalised.
pub(crate) fn skin_of(
    py: Python<'_>,
    weights: &Bound<'_, PyAny>,
    vertices: usize,
    bones: usize,
) -> PyResult<SparseWeights<f32>> {
    let (dense, _) = arrays::f32s(weights, "weights", &[Dim::Is(vertices), Dim::Is(bones)])?;
    let mut most = 1;
    for (v, row) in dense.chunks_exact(bones.max(1)).enumerate() {
        if row.iter().any(|w| *w < 0.0) {
            return Err(input(
                py,
                format!("weights: vertex {v} has a negative weight"),
            ));
        }
        let used = row.iter().filter(|w| **w > 0.0).count();
        if used == 0 {
            return Err(input(
                py,
                format!(
                    "vertex {v} has no weight on any deform bone: the armature would leave it behind; weight every vertex (Weight Paint, or Normalize All) first"
                ),
            ));
        }
        most = most.max(used);
    }
    SparseWeights::from_dense(&dense, bones, most.min(MAX_INFLUENCES).min(bones))
        .map_err(|e| errors::to_py(py, e.into()))
}

/// The writeback payload of `scene_write.write_character`: a copy of the
/// rig (same bones, in the target's object space), its skin, one action of
/// the video's frames and, when the correction moved anything, one shape
/// key per frame keyed 1 at its frame and 0 elsewhere.
fn payload<'py>(
    py: Python<'py>,
    rig: &Rig,
    weights: &SparseWeights<f32>,
    out: &Output,
    name: &str,
    fps: f32,
) -> PyResult<Bound<'py, PyDict>> {
    let sk = &rig.skeleton;
    let b = sk.len();
    let frames = out.rotations.len();
    let p = PyDict::new(py);
    let heads: Vec<[f32; 3]> = sk
        .armature_from_bone_rest
        .iter()
        .map(|m| m.w_axis.truncate().to_array())
        .collect();
    let tails = sk
        .armature_from_bone_rest
        .iter()
        .zip(&rig.lengths)
        .map(|(m, l)| (m.w_axis.truncate() + m.y_axis.truncate() * *l).to_array())
        .collect();
    let rolls = sk
        .armature_from_bone_rest
        .iter()
        .map(|m| roll_from_matrix(Mat3::from_mat4(*m)))
        .collect();
    let armature = ArmatureArrays {
        name: format!("{name}_rig"),
        bone_names: sk.names.clone(),
        parents: parents_out(&sk.parents),
        heads,
        tails,
        rolls,
        deform: vec![true; b],
    };
    p.set_item("armature", armature_dict(py, armature)?)?;
    p.set_item(
        "skin",
        skin_dict(
            py,
            weights.k,
            weights.indices.clone(),
            weights.values.clone(),
        )?,
    )?;
    p.set_item("actions", pose_actions(py, sk, out, name, fps)?)?;
    if out.morph_deltas.iter().flatten().any(|d| *d != Vec3::ZERO) {
        let v = out.morph_deltas[0].len();
        let keys = PyDict::new(py);
        let names: Vec<String> = (0..frames)
            .map(|k| format!("{}.{k:04}", gltf_io::CLIP_NAME))
            .collect();
        keys.set_item("names", names)?;
        let deltas: Vec<f32> = out
            .morph_deltas
            .iter()
            .flatten()
            .flat_map(|d| d.to_array())
            .collect();
        keys.set_item("deltas", owned(py, deltas, &[frames, v, 3])?)?;
        let animation = PyDict::new(py);
        animation.set_item("name", format!("{name}_correction"))?;
        animation.set_item("fps", fps)?;
        animation.set_item("frame_start", 1)?;
        let values: Vec<f32> = (0..frames * frames)
            .map(|i| if i / frames == i % frames { 1.0 } else { 0.0 })
            .collect();
        animation.set_item("values", owned(py, values, &[frames, frames])?)?;
        keys.set_item("animation", animation)?;
        p.set_item("shape_keys", keys)?;
    }
    Ok(p)
}

/// The payload's "actions": one action named `name` posing `skeleton`
/// with `out`'s roots and rotations (Blender's pose-bone channels), frame
/// k at `frame_start + k` at `fps`.
pub(crate) fn pose_actions<'py>(
    py: Python<'py>,
    skeleton: &Skeleton,
    out: &Output,
    name: &str,
    fps: f32,
) -> PyResult<Bound<'py, PyList>> {
    let channels = pose_channels(skeleton, out).map_err(|e| errors::to_py(py, e.into()))?;
    let action = ActionArrays {
        name: name.to_string(),
        fps,
        frame_start: 1,
        frames: out.rotations.len(),
        rotation_wxyz: channels.rotation_wxyz,
        location: channels.location,
        scale: None,
    };
    let actions = PyList::empty(py);
    actions.append(action_dict(py, skeleton.len(), action)?)?;
    Ok(actions)
}

/// Where the masks come from: given, or a segmenter run on the frames.
pub(crate) enum MasksFrom {
    Given(Vec<Vec<f32>>),
    Segmenter(Box<dyn limber_core::provider::SegmentProvider>),
}

/// Linear RGB frames as the sRGB images a segmenter takes.
pub(crate) fn srgb_frames(
    rgb: &[Vec<f32>],
    width: usize,
    height: usize,
) -> limber_core::Result<Vec<Image>> {
    let encode = limber_core::image::colour::linear_to_srgb;
    rgb.iter()
        .map(|f| {
            let data = f
                .chunks_exact(3)
                .map(|p| [encode(p[0]), encode(p[1]), encode(p[2]), 1.0])
                .collect();
            Image::new(width, height, data)
        })
        .collect()
}

/// The video arguments read and checked: frames, their size and where
/// their masks come from.
pub(crate) struct VideoArgs {
    pub(crate) rgb: Vec<Vec<f32>>,
    pub(crate) height: usize,
    pub(crate) width: usize,
    pub(crate) masks_from: MasksFrom,
}

/// Reads `frames` float32[F,H,W,3] (F >= 2) and `masks` float32[F,H,W] or
/// a `segment` spec (one of the two); `purpose` ("animating from video")
/// names the job in the errors.
pub(crate) fn video_args(
    py: Python<'_>,
    frames: &Bound<'_, PyAny>,
    masks: Option<&Bound<'_, PyAny>>,
    segment: Option<&str>,
    purpose: &str,
) -> PyResult<VideoArgs> {
    let (rgb, shape) = arrays::read_f32s(
        frames,
        "frames",
        &[Dim::Any, Dim::Any, Dim::Any, Dim::Is(3)],
        |data, shape| {
            let px = (shape[1] * shape[2] * 3).max(1);
            (
                data.chunks(px).map(<[f32]>::to_vec).collect::<Vec<_>>(),
                shape.to_vec(),
            )
        },
    )?;
    let (count, height, width) = (shape[0], shape[1], shape[2]);
    if count < 2 {
        return Err(input(
            py,
            format!("frames holds {count} frame; {purpose} needs at least two"),
        ));
    }
    let masks_from = match (masks, segment) {
        (Some(_), Some(_)) => {
            return Err(input(py, "give masks= or segment=, not both"));
        }
        (None, None) => {
            return Err(input(
                py,
                "give masks= (one mask per frame) or segment= (\"median\" finds the subject against a fixed camera's background)",
            ));
        }
        (None, Some(spec)) => MasksFrom::Segmenter(
            limber_core::provider::segment::from_spec(spec)
                .map_err(|e| errors::to_py(py, e.into()))?,
        ),
        (Some(m), None) => MasksFrom::Given(arrays::read_f32s(
            m,
            "masks",
            &[Dim::Is(count), Dim::Is(height), Dim::Is(width)],
            |data, _| {
                data.chunks((height * width).max(1))
                    .map(<[f32]>::to_vec)
                    .collect::<Vec<_>>()
            },
        )?),
    };
    Ok(VideoArgs {
        rgb,
        height,
        width,
        masks_from,
    })
}

impl MasksFrom {
    /// The masks and their source's name ("masks" or the segmenter's),
    /// running the segmenter on the frames when there is one.
    pub(crate) fn resolve(
        self,
        rgb: &[Vec<f32>],
        width: usize,
        height: usize,
        job: &limber_core::Job,
    ) -> limber_core::Result<(Vec<Vec<f32>>, String)> {
        let count = rgb.len();
        match self {
            MasksFrom::Given(m) => Ok((m, "masks".to_string())),
            MasksFrom::Segmenter(s) => {
                job.stage("segmenting the frames");
                let m = s.segment(&srgb_frames(rgb, width, height)?)?;
                if m.len() != count || m.iter().any(|x| x.len() != width * height) {
                    return Err(limber_core::Error::Provider(format!(
                        "the {} segmenter returned {} masks for {count} frames",
                        s.name(),
                        m.len()
                    )));
                }
                Ok((m, s.name().to_string()))
            }
        }
    }
}

/// A positive, finite `fps=`, else an `InputError`.
pub(crate) fn check_fps(py: Python<'_>, fps: f32) -> PyResult<()> {
    if !(fps.is_finite() && fps > 0.0) {
        return Err(input(
            py,
            format!("fps must be a positive number, got {fps}"),
        ));
    }
    Ok(())
}

/// Reads `camera` (camera.json text or dict, Blender world; None to
/// estimate it) and `world_from_mesh` float32[4,4] rows first (default
/// identity; finite and invertible).
pub(crate) fn camera_args(
    py: Python<'_>,
    camera: Option<&Bound<'_, PyAny>>,
    world_from_mesh: Option<&Bound<'_, PyAny>>,
) -> PyResult<(Option<Camera>, Mat4)> {
    let camera: Option<Camera> = match camera {
        Some(c) if !c.is_none() => Some(
            Camera::from_json(&config_json(py, Some(c))?)
                .map_err(|e| input(py, format!("camera: {e}")))?,
        ),
        _ => None,
    };
    let world_from_object = match world_from_mesh {
        Some(m) => arrays::matrix(m, "world_from_mesh")?,
        None => Mat4::IDENTITY,
    };
    if !(world_from_object.is_finite() && world_from_object.determinant().abs() > 1e-12) {
        return Err(input(py, "world_from_mesh is singular or not finite"));
    }
    Ok((camera, world_from_object))
}

/// The video as the detached run resolves it before its fit (see
/// [`VideoArgs::masks_and_camera`]): its frames and masks, and the camera
/// that filmed them.
pub(crate) struct Filmed {
    pub(crate) rgb: Vec<Vec<f32>>,
    pub(crate) height: usize,
    pub(crate) width: usize,
    pub(crate) masks: Vec<Vec<f32>>,
    /// "masks" or the segmenter's name.
    pub(crate) mask_source: String,
    pub(crate) camera: Camera,
    /// The estimate when no camera was given.
    pub(crate) estimate: Option<CameraEstimate>,
    /// The camera's frame rate, else the `fps=` given.
    pub(crate) fps: f32,
}

/// The core's `warnings` and, when the camera `estimate` is ambiguous, its
/// warning.
pub(crate) fn with_estimate_warning(
    core: &[String],
    estimate: Option<&CameraEstimate>,
) -> Vec<String> {
    let mut warnings = core.to_vec();
    warnings.extend(estimate.and_then(|e| {
        e.ambiguity_warning("choose the camera object if the motion looks mirrored")
    }));
    warnings
}

impl VideoArgs {
    /// The masks ([`MasksFrom::resolve`]) and the camera: `camera` when
    /// given, else estimated from frame 0's mask on `mesh` at rest placed by
    /// `world_from_object`; the fps is the camera's when it has one.
    pub(crate) fn masks_and_camera(
        self,
        camera: Option<Camera>,
        mesh: &TriMesh,
        world_from_object: Mat4,
        fps: f32,
        job: &limber_core::Job,
    ) -> limber_core::Result<Filmed> {
        let VideoArgs {
            rgb,
            height,
            width,
            masks_from,
        } = self;
        let (masks, mask_source) = masks_from.resolve(&rgb, width, height, job)?;
        let (camera, estimate) = match camera {
            Some(c) => (c, None),
            None => {
                job.stage("estimating the camera");
                let e =
                    afv::estimate_camera(mesh, world_from_object, &masks[0], width, height, fps)?;
                (e.camera.clone(), Some(e))
            }
        };
        let fps = camera.fps.map_or(fps, |f| f as f32);
        Ok(Filmed {
            rgb,
            height,
            width,
            masks,
            mask_source,
            camera,
            estimate,
            fps,
        })
    }
}

/// Every frame's mesh, `frames` of `v` vertices, as float32[F,V,3].
pub(crate) fn animated_out<'py>(
    py: Python<'py>,
    frames: &[Vec<Vec3>],
    v: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let animated: Vec<f32> = frames.iter().flat_map(|frame| vec3s_out(frame)).collect();
    owned(py, animated, &[frames.len(), v, 3])
}

/// Animates a rigged static mesh from a fixed-view video (SFG, paper 000):
/// per-frame root motion and local joint rotations fitted to the frames'
/// colour and silhouette (Eq. 8-12), guided by shape flow when guidance
/// meshes are given (Eq. 2-7).
///
/// Keyword-only arguments (V vertices, T triangles, B bones, F frames,
/// H x W pixels):
/// - `positions` float32[V,3] the mesh at rest (its bind pose) in its
///   object space; `triangles` uint32 or int32 [T,3];
/// - `colors` float32[V,3] linear RGB per vertex (texture sampled at the
///   vertex, colour attribute or base colour);
/// - `armature` {"bone_names", "parents" int32[B] (-1 roots, parents
///   first), "armature_from_bone_rest" float32[B,4,4] rows first (rigid,
///   in the mesh's object space), "bone_lengths" float32[B]};
/// - `weights` float32[V,B]: each vertex's weight per bone (every vertex
///   weighted; the strongest 8 are kept). Without `armature` and
///   `weights` a rig is discovered from the video's masks by rig from
///   motion (its config as `rig_config`), then animated;
/// - `frames` float32[F,H,W,3] linear RGB, straight alpha, row 0 at the
///   top; `masks` float32[F,H,W] in [0, 1], or None with `segment=`: a
///   segmenter spec ("median", "key=RRGGBB") that finds the subject;
/// - `camera` the fixed camera (camera.json as a JSON string or dict,
///   Blender world), or None to estimate it from frame 0's mask;
///   `world_from_mesh` float32[4,4] rows first places the mesh in that
///   world (default identity); `fps` the frame rate when the camera gives
///   none;
/// - `guidance_dir` a folder of mesh_0000.glb, ... (one per frame, in the
///   world without the root motion; Eq. 9's guidance, smoothed by Eq. 7
///   when they share one topology), or `shape_flow` a Python
///   rectified-flow shape generator (see [`crate::shape_flow`]; e.g. the
///   TRELLIS adapter in addon/providers/), or neither (L_shape off);
/// - `config` JSON string or dict of `pipeline::animate_from_video::Config`;
///   `job` a `limber_core.Job` to poll and cancel; `name` names the action.
///
/// Returns `(payload, report, animated)`: the payload is what
/// `scene_write.write_character` takes (armature named `name + "_rig"`
/// with the given bones, skin, one action with frame k at `frame_start + k
/// * scene_fps / fps`, and per-frame shape keys for the correction when it
/// moved anything); the report is the core's with the camera used
/// ("camera", "camera_estimate" when estimated) and the mask source; and
/// `animated` float32[F,V,3] is every frame's mesh in object space. The GIL
/// is released while the core runs.
#[pyfunction]
#[pyo3(signature = (
    *, positions, triangles, colors, frames, armature=None, weights=None, masks=None,
    segment=None, camera=None, world_from_mesh=None, fps=24.0, guidance_dir=None,
    shape_flow=None, config=None, rig_config=None, job=None, name="video"
))]
#[allow(clippy::too_many_arguments)]
pub fn animate_from_video<'py>(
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
    guidance_dir: Option<&str>,
    shape_flow: Option<&Bound<'py, PyAny>>,
    config: Option<&Bound<'py, PyAny>>,
    rig_config: Option<&Bound<'py, PyAny>>,
    job: Option<&Bound<'py, PyAny>>,
    name: &str,
) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    guard(|| {
        let (positions, triangles) = arrays::mesh(py, positions, triangles)?;
        let v = positions.len();
        let config: Config = config_of(py, config, "animate-from-video")?;
        let job = job_of(job)?;
        check_fps(py, fps)?;
        let (colours, _) = arrays::f32_rows::<3>(colors, "colors", &[Dim::Is(v), Dim::Is(3)])?;
        let given_rig = match (armature, weights) {
            (Some(a), Some(w)) => {
                if rig_config.is_some() {
                    return Err(input(
                        py,
                        "rig_config= configures discovering a rig; it goes without armature= and weights=",
                    ));
                }
                let rig = rig_of(py, a)?;
                let skin = skin_of(py, w, v, rig.skeleton.len())?;
                Some((rig, skin))
            }
            (None, None) => None,
            _ => {
                return Err(input(
                    py,
                    "give armature= and weights= together (the mesh's rig), or neither to discover a rig from the video",
                ))
            }
        };
        let rig_config: rfm::Config = config_of(py, rig_config, "rig-from-motion")?;
        let video = video_args(py, frames, masks, segment, "animating from video")?;
        let (camera, world_from_object) = camera_args(py, camera, world_from_mesh)?;
        if let Some(dir) = guidance_dir {
            if !Path::new(dir).is_dir() {
                return Err(input(py, format!("guidance folder {dir:?} does not exist")));
            }
        }
        if guidance_dir.is_some() && shape_flow.is_some() {
            return Err(input(
                py,
                "give guidance_dir= or shape_flow=, not both (both are the shape guidance)",
            ));
        }
        let guidance_dir = guidance_dir.map(str::to_string);
        let shape_flow = shape_flow.map(|s| s.clone().unbind());
        let result = py.detach(|| {
            guard_detached(|| {
                let mesh = TriMesh::new(positions, triangles)?;
                let filmed = video.masks_and_camera(camera, &mesh, world_from_object, fps, &job)?;
                let fps = filmed.fps;
                let guidance: Option<Box<dyn ShapeFlowProvider>> = match (&guidance_dir, shape_flow)
                {
                    (Some(dir), _) => {
                        job.stage("reading the guidance");
                        Some(Box::new(gltf_io::read_guidance(
                            Path::new(dir),
                            &ReadOptions::default(),
                            world_from_object.inverse(),
                        )?))
                    }
                    (None, Some(object)) => {
                        job.stage("encoding the frames for the shape flow");
                        Some(Box::new(PyShapeFlow::new(
                            object,
                            &filmed.rgb,
                            &filmed.masks,
                            filmed.width,
                            filmed.height,
                        )?))
                    }
                    (None, None) => None,
                };
                let (rig, skin, rig_report) = match given_rig {
                    Some((rig, skin)) => (rig, skin, None),
                    None => {
                        job.stage("discovering a rig");
                        let found = discover_rig(
                            &mesh,
                            &filmed.camera,
                            world_from_object,
                            &filmed.masks,
                            fps,
                            &rig_config,
                            &job,
                        )?;
                        let rig = Rig {
                            skeleton: found.skeleton,
                            lengths: found.lengths,
                        };
                        (rig, found.weights, Some(found.report))
                    }
                };
                let input_data = Input {
                    mesh,
                    skeleton: rig.skeleton.clone(),
                    weights: skin.clone(),
                    colours,
                    camera: filmed.camera.clone(),
                    world_from_object,
                    video: Video {
                        rgb: filmed.rgb,
                        masks: filmed.masks,
                        fps,
                    },
                    rig_source: if rig_report.is_some() {
                        "rig_from_motion".into()
                    } else {
                        "mesh skin".into()
                    },
                };
                let provider = guidance.as_deref();
                let (out, report) = afv::run(&input_data, &config, provider, &job)?;
                let warnings = with_estimate_warning(&report.warnings, filmed.estimate.as_ref());
                let report = serde_json::json!({
                    "report": report,
                    "camera": filmed.camera,
                    "camera_estimate": filmed.estimate,
                    "masks": filmed.mask_source,
                    "rig_report": rig_report,
                    "fps": fps,
                    "warnings": warnings,
                    "config": config,
                });
                Ok((out, report, fps, skin, rig))
            })
        });
        let (out, report, fps, skin, rig) = result.map_err(|e| errors::to_py(py, e))?;
        let payload = payload(py, &rig, &skin, &out, name, fps)?;
        let animated = animated_out(py, &out.vertices, v)?;
        Ok((payload, json_to_py(py, &report)?, animated))
    })
}

/// The animate-from-video default config as a dict.
#[pyfunction]
pub fn animate_from_video_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyAny>> {
    guard(|| json_to_py(py, &Config::default()))
}
