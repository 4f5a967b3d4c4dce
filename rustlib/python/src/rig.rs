//! `limber_core.rig_from_motion`: a skeleton, skin weights and an action
//! discovered from a mesh's own animation (core: `pipeline::rig_from_motion`).

use limber_core::mesh::TriMesh;
use limber_core::pipeline::rig_from_motion::{self as rfm, Config, Ground, Input, Motion, Output};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::arrays::{self, Dim};
use crate::errors::{self, guard, guard_detached, input};
use crate::roundtrip::{config_json, job_of, json_to_py, owned};

/// The writeback payload of `scene_write.write_character` for a discovered
/// rig: armature, skin and one action per clip.
fn payload<'py>(py: Python<'py>, out: Output, rig_name: &str) -> PyResult<Bound<'py, PyDict>> {
    let p = PyDict::new(py);
    let b = out.bone_names.len();
    let a = PyDict::new(py);
    a.set_item("name", rig_name)?;
    a.set_item("bone_names", out.bone_names)?;
    let parents: Vec<i32> = out
        .parents
        .iter()
        .map(|p| p.map_or(-1, |i| i as i32))
        .collect();
    a.set_item("parents", owned(py, parents, &[b])?)?;
    a.set_item(
        "heads",
        owned(
            py,
            out.heads
                .into_iter()
                .map(|v| v.to_array())
                .collect::<Vec<_>>()
                .into_flattened(),
            &[b, 3],
        )?,
    )?;
    a.set_item(
        "tails",
        owned(
            py,
            out.tails
                .into_iter()
                .map(|v| v.to_array())
                .collect::<Vec<_>>()
                .into_flattened(),
            &[b, 3],
        )?,
    )?;
    a.set_item("rolls", owned(py, out.rolls, &[b])?)?;
    a.set_item("deform", owned(py, vec![true; b], &[b])?)?;
    p.set_item("armature", a)?;
    let k = out.influences;
    let v = if k == 0 {
        0
    } else {
        out.weight_values.len() / k
    };
    let s = PyDict::new(py);
    s.set_item("indices", owned(py, out.weight_indices, &[v, k])?)?;
    s.set_item("weights", owned(py, out.weight_values, &[v, k])?)?;
    p.set_item("skin", s)?;
    let actions = PyList::empty(py);
    for clip in out.clips {
        let d = PyDict::new(py);
        let f = clip.frames;
        d.set_item("name", clip.name)?;
        d.set_item("fps", clip.fps)?;
        d.set_item("frame_start", 1)?;
        d.set_item(
            "rotation_quaternion",
            owned(py, clip.rotations_wxyz.into_flattened(), &[f, b, 4])?,
        )?;
        d.set_item(
            "location",
            owned(py, clip.locations.into_flattened(), &[f, b, 3])?,
        )?;
        actions.append(d)?;
    }
    p.set_item("actions", actions)?;
    Ok(p)
}

/// Discovers a rig from a mesh's animation.
///
/// Keyword-only arguments (V vertices, T triangles, F frames):
/// - `positions` float32[V,3] rest positions, object space;
/// - `triangles` uint32 or int32 [T,3];
/// - `frames` float32[F,V,3] the animated positions (F >= 2);
/// - `fps` the animation's frame rate; `name` the motion's (and action's)
///   name; `grounded` False for swimming/flying (no ground terms);
/// - `config`: JSON string or dict of `pipeline::rig_from_motion::Config`;
/// - `job`: a `limber_core.Job` to poll and cancel.
///
/// Returns `(payload, report)`: the payload is what
/// `scene_write.write_character` takes (armature named `name + "_rig"`,
/// skin, one action); the report counts, times and scores the fit.
/// The GIL is released while the core runs.
#[pyfunction]
#[pyo3(signature = (
    *, positions, triangles, frames, fps=24.0, name="motion", grounded=true, config=None, job=None
))]
#[allow(clippy::too_many_arguments)]
pub fn rig_from_motion<'py>(
    py: Python<'py>,
    positions: &Bound<'py, PyAny>,
    triangles: &Bound<'py, PyAny>,
    frames: &Bound<'py, PyAny>,
    fps: f32,
    name: &str,
    grounded: bool,
    config: Option<&Bound<'py, PyAny>>,
    job: Option<&Bound<'py, PyAny>>,
) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyAny>)> {
    guard(|| {
        let (p, t, v) = arrays::mesh(py, positions, triangles)?;
        let (fr, shape) = arrays::f32s(frames, "frames", &[Dim::Any, Dim::Is(v), Dim::Is(3)])?;
        let frame_list: Vec<_> = (0..shape[0])
            .map(|f| arrays::vec3s(&fr[f * v * 3..(f + 1) * v * 3]))
            .collect();
        let text = config_json(py, config)?;
        let config: Config = serde_json::from_str(&text).map_err(|e| {
            input(
                py,
                format!("config is not a valid rig-from-motion config: {e}"),
            )
        })?;
        let job = job_of(job)?;
        let positions = arrays::vec3s(&p);
        let triangles: Vec<[u32; 3]> = t.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let motion = Motion {
            name: name.to_string(),
            fps,
            ground: if grounded {
                Ground::Grounded
            } else {
                Ground::Airborne
            },
            frames: frame_list,
        };
        let result = py.detach(|| {
            guard_detached(|| {
                let input_data = Input {
                    mesh: TriMesh::new(positions, triangles)?,
                    motions: vec![motion],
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
