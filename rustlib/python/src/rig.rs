//! `limber_core.rig_from_motion`: a skeleton, skin weights and actions
//! discovered from a mesh's own animation, a masked video from a fixed
//! camera, or a video-diffusion score given as a Python callable (core:
//! `pipeline::rig_from_motion`).

use std::sync::Arc;

use limber_core::image::Image;
use limber_core::mesh::TriMesh;
use limber_core::pipeline::rig_from_motion::{
    self as rfm, Config, Ground, Input, Motion, MotionSource, Output, ScoreSource, VideoSource,
};
use limber_core::provider::ScoreProvider;
use limber_core::render::Camera;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::arrays::{self, Dim};
use crate::convert::{
    action_dict, armature_dict, config_json, config_of, job_of, json_to_py, owned, parents_out,
    skin_dict, ActionArrays, ArmatureArrays,
};
use crate::errors::{self, guard, guard_detached, input};

/// The writeback payload of `scene_write.write_character` for a discovered
/// rig: armature, skin and one action per clip.
fn payload<'py>(py: Python<'py>, out: Output, rig_name: &str) -> PyResult<Bound<'py, PyDict>> {
    let p = PyDict::new(py);
    let b = out.bone_names.len();
    let armature = ArmatureArrays {
        name: rig_name.to_string(),
        parents: parents_out(&out.parents),
        bone_names: out.bone_names,
        heads: out.heads.iter().map(|v| v.to_array()).collect(),
        tails: out.tails.iter().map(|v| v.to_array()).collect(),
        rolls: out.rolls,
        deform: vec![true; b],
    };
    p.set_item("armature", armature_dict(py, armature)?)?;
    p.set_item(
        "skin",
        skin_dict(py, out.influences, out.weight_indices, out.weight_values)?,
    )?;
    let actions = PyList::empty(py);
    for clip in out.clips {
        let action = ActionArrays {
            name: clip.name,
            fps: clip.fps,
            frame_start: 1,
            frames: clip.frames,
            rotation_wxyz: clip.rotations_wxyz,
            location: clip.locations,
            scale: None,
        };
        actions.append(action_dict(py, b, action)?)?;
    }
    p.set_item("actions", actions)?;
    Ok(p)
}

/// A Python callable as a [`ScoreProvider`]:
/// `score(frames, prompt, negative_prompt, t, guidance_scale)` with
/// `frames` float32[F,H,W,3] in [0, 1], returning d loss / d frames of the
/// same shape. The GIL is taken for each call; an exception, a wrong shape
/// or a non-finite value becomes `Error::Provider` (`ProviderError`).
struct PyScore {
    callable: Py<PyAny>,
    name: String,
}

impl ScoreProvider for PyScore {
    fn name(&self) -> &str {
        &self.name
    }

    fn score(
        &self,
        frames: &[Image],
        prompt: &str,
        negative_prompt: &str,
        t: f32,
        guidance_scale: f32,
    ) -> limber_core::Result<Vec<f32>> {
        let provider = |m: String| {
            limber_core::Error::Provider(format!("score provider {:?}: {m}", self.name))
        };
        let Some(first) = frames.first() else {
            return Err(provider("called with no frames".into()));
        };
        let (f, h, w) = (frames.len(), first.height, first.width);
        let flat: Vec<f32> = frames
            .iter()
            .flat_map(|img| img.data.iter().flat_map(|p| [p[0], p[1], p[2]]))
            .collect();
        Python::attach(|py| {
            let array = owned(py, flat, &[f, h, w, 3]).map_err(|e| provider(e.to_string()))?;
            let result = self
                .callable
                .bind(py)
                .call1((array, prompt, negative_prompt, t, guidance_scale))
                .map_err(|e| provider(format!("raised {e}")))?;
            let (values, _) = arrays::f32s(
                &result,
                "the score's result",
                &[Dim::Is(f), Dim::Is(h), Dim::Is(w), Dim::Is(3)],
            )
            .map_err(|e| provider(e.to_string()))?;
            Ok(values)
        })
    }
}

/// Discovers a rig from motion: a mesh's animation (`frames`), a masked
/// video from a fixed camera (`video` + `camera`), and/or a video-diffusion
/// score (`score` + `prompts`, one motion per prompt). Several sources
/// give several motions sharing one skeleton.
///
/// Keyword-only arguments (V vertices, T triangles, F frames, H x W pixels):
/// - `positions` float32[V,3] rest positions, object space;
/// - `triangles` uint32 or int32 [T,3];
/// - `frames` float32[F,V,3] the animated positions (F >= 2), or None;
/// - `video` float32[F,H,W] masks in [0, 1] (row 0 at the top) seen by
///   `camera` (camera.json as a JSON string or dict, Blender world);
///   `world_from_mesh` float32[4,4] (rows first) places the mesh object in
///   that world (default identity); `video_grey` float32[F,H,W] the frames'
///   grey in display values when they are normal-grey renders (shading
///   term), else None;
/// - `score` a callable `score(frames f32[F,H,W,3], prompt, negative_prompt,
///   t, guidance_scale) -> f32[F,H,W,3]` (d loss / d frames) and `prompts`
///   a list of motion prompts; `score_name` names it in reports;
/// - `fps` the frame rate; `name` the motion's (and action's) name;
///   `grounded` False for swimming/flying (no ground terms);
/// - `up` float32[3]: the world's up as an object-space direction (Blender:
///   `matrix_world.to_3x3().inverted() @ Z`), turned onto the normalised
///   frame's +z where the ground, gravity and SDS cameras take up to be;
///   None: unknown (object +z, or +y when the mirror plane is object z);
/// - `config`: JSON string or dict of `pipeline::rig_from_motion::Config`;
/// - `job`: a `limber_core.Job` to poll and cancel.
///
/// Returns `(payload, report)`: the payload is what
/// `scene_write.write_character` takes (armature named `name + "_rig"`,
/// skin, one action per motion); the report counts, times and scores the
/// fit and names each motion's source. The GIL is released while the core
/// runs and taken back only inside `score` calls.
#[pyfunction]
#[pyo3(signature = (
    *, positions, triangles, frames=None, fps=24.0, name="motion", grounded=true, config=None,
    job=None, video=None, camera=None, world_from_mesh=None, video_grey=None, score=None,
    prompts=None, score_name="python-score", up=None
))]
#[allow(clippy::too_many_arguments)]
pub fn rig_from_motion<'py>(
    py: Python<'py>,
    positions: &Bound<'py, PyAny>,
    triangles: &Bound<'py, PyAny>,
    frames: Option<&Bound<'py, PyAny>>,
    fps: f32,
    name: &str,
    grounded: bool,
    config: Option<&Bound<'py, PyAny>>,
    job: Option<&Bound<'py, PyAny>>,
    video: Option<&Bound<'py, PyAny>>,
    camera: Option<&Bound<'py, PyAny>>,
    world_from_mesh: Option<&Bound<'py, PyAny>>,
    video_grey: Option<&Bound<'py, PyAny>>,
    score: Option<&Bound<'py, PyAny>>,
    prompts: Option<&Bound<'py, PyAny>>,
    score_name: &str,
    up: Option<&Bound<'py, PyAny>>,
) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyAny>)> {
    guard(|| {
        let (p, t, v) = arrays::mesh(py, positions, triangles)?;
        let config: Config = config_of(py, config, "rig-from-motion")?;
        let job = job_of(job)?;
        let ground = if grounded {
            Ground::Grounded
        } else {
            Ground::Airborne
        };
        let up = match up {
            Some(u) => {
                let (u, _) = arrays::f32s(u, "up", &[Dim::Is(3)])?;
                Some(glam::Vec3::new(u[0], u[1], u[2]))
            }
            None => None,
        };
        let mut motions = Vec::new();
        if let Some(frames) = frames {
            let (fr, shape) = arrays::f32s(frames, "frames", &[Dim::Any, Dim::Is(v), Dim::Is(3)])?;
            let frame_list: Vec<_> = (0..shape[0])
                .map(|f| arrays::vec3s(&fr[f * v * 3..(f + 1) * v * 3]))
                .collect();
            motions.push(Motion::example(name, fps, ground, frame_list));
        }
        match (video, camera) {
            (Some(video), Some(camera)) => {
                let camera: Camera = Camera::from_json(&config_json(py, Some(camera))?)
                    .map_err(|e| input(py, format!("camera: {e}")))?;
                let (m, shape) = arrays::f32s(video, "video", &[Dim::Any, Dim::Any, Dim::Any])?;
                let px = shape[1] * shape[2];
                let masks: Vec<Vec<f32>> = m.chunks(px.max(1)).map(<[f32]>::to_vec).collect();
                let grey = match video_grey {
                    Some(g) => {
                        let (g, _) = arrays::f32s(
                            g,
                            "video_grey",
                            &[Dim::Is(shape[0]), Dim::Is(shape[1]), Dim::Is(shape[2])],
                        )?;
                        Some(g.chunks(px.max(1)).map(<[f32]>::to_vec).collect())
                    }
                    None => None,
                };
                let world_from_mesh = match world_from_mesh {
                    Some(m) => {
                        let (m, _) = arrays::f32s(m, "world_from_mesh", &[Dim::Is(4), Dim::Is(4)])?;
                        // Rows first (Blender's matrix_world) to glam's columns.
                        glam::Mat4::from_cols_slice(&m).transpose()
                    }
                    None => glam::Mat4::IDENTITY,
                };
                motions.push(Motion {
                    name: name.to_string(),
                    fps,
                    ground,
                    source: MotionSource::Video(VideoSource {
                        camera,
                        world_from_mesh,
                        masks,
                        grey,
                    }),
                });
            }
            (None, None) => {
                if video_grey.is_some() || world_from_mesh.is_some() {
                    return Err(input(py, "video_grey and world_from_mesh go with video="));
                }
            }
            (Some(_), None) => {
                return Err(input(
                    py,
                    "video= needs camera= (camera.json of the fixed camera that filmed it)",
                ))
            }
            (None, Some(_)) => return Err(input(py, "camera= goes with video= (the masks)")),
        }
        match (score, prompts) {
            (Some(score), Some(prompts)) => {
                if !score.is_callable() {
                    return Err(input(
                        py,
                        "score= must be a callable score(frames, prompt, negative_prompt, t, guidance_scale)",
                    ));
                }
                let prompts = arrays::strings(prompts, "prompts", None)?;
                if prompts.is_empty() {
                    return Err(input(
                        py,
                        "prompts= is empty; give at least one motion prompt",
                    ));
                }
                let provider: Arc<dyn ScoreProvider> = Arc::new(PyScore {
                    callable: score.clone().unbind(),
                    name: score_name.to_string(),
                });
                for (i, prompt) in prompts.into_iter().enumerate() {
                    motions.push(Motion {
                        name: if i == 0 {
                            format!("{name}_score")
                        } else {
                            format!("{name}_score_{i}")
                        },
                        fps,
                        ground,
                        source: MotionSource::Score(ScoreSource {
                            prompt,
                            provider: provider.clone(),
                        }),
                    });
                }
            }
            (None, None) => {}
            (Some(_), None) => {
                return Err(input(
                    py,
                    "score= needs prompts= (a list of motion prompts)",
                ))
            }
            (None, Some(_)) => {
                return Err(input(
                    py,
                    "prompts= needs a score provider: pass score=<callable> (see addon/providers/)",
                ))
            }
        }
        if motions.is_empty() {
            return Err(input(
                py,
                "give a motion: frames= (an animation), video= with camera=, or score= with prompts=",
            ));
        }
        let positions = arrays::vec3s(&p);
        let triangles: Vec<[u32; 3]> = t.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let result = py.detach(|| {
            guard_detached(|| {
                let input_data = Input {
                    mesh: TriMesh::new(positions, triangles)?,
                    motions,
                    up,
                };
                rfm::run(&input_data, &config, &job)
            })
        });
        let (out, report) = result.map_err(|e| errors::to_py(py, e))?;
        let report = json_to_py(py, &report)?;
        Ok((payload(py, out, &format!("{name}_rig"))?, report))
    })
}

/// The rig-from-motion default config as a dict.
#[pyfunction]
pub fn rig_from_motion_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyAny>> {
    guard(|| json_to_py(py, &Config::default()))
}
