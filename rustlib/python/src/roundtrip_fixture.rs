//! `limber_core._roundtrip_fixture`: the scene round trip, a test fixture of
//! the read/write path (core: `roundtrip_fixture`). The leading underscore
//! says it is no part of the API: the suite calls it through the installed
//! extension; no pipeline, operator or CLI command does.

use std::path::PathBuf;

use limber_core::roundtrip_fixture::{
    self as rt, ArmatureInput, Config, Input, KeyAnimation, Output, PoseInput, ShapeKeyInput,
    SkinInput, VertexAnimation,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::arrays::{self, item, opt_item, Dim};
use crate::convert::{
    action_dict, armature_dict, config_of, job_of, json_to_py, owned, rest_armature, skin_dict,
    ActionArrays, ArmatureArrays, RestArmature,
};
use crate::errors::{self, guard, guard_detached, input};

fn parse_armature(
    py: Python<'_>,
    armature: &Bound<'_, PyAny>,
    skin: Option<&Bound<'_, PyAny>>,
    actions: Option<&Bound<'_, PyAny>>,
    vertex_count: usize,
) -> PyResult<ArmatureInput> {
    let d = arrays::dict(armature, "armature")?;
    let RestArmature {
        bone_names: names,
        parents,
        armature_from_bone_rest: rest,
        bone_lengths: lengths,
    } = rest_armature(py, &d)?;
    let b = names.len();
    let deform = match opt_item(&d, "deform")? {
        Some(x) => arrays::bools(&x, "armature['deform']", b)?,
        None => vec![true; b],
    };
    let object_from_armature = match opt_item(&d, "object_from_armature")? {
        Some(x) => arrays::matrix(&x, "armature['object_from_armature']")?,
        None => glam::Mat4::IDENTITY,
    };
    let skin = match skin {
        Some(s) if !s.is_none() => {
            let sd = arrays::dict(s, "skin")?;
            let group_names = arrays::strings(
                &item(&sd, "skin", "group_names")?,
                "skin['group_names']",
                None,
            )?;
            let (weights, _) = arrays::f32s(
                &item(&sd, "skin", "weights")?,
                "skin['weights']",
                &[Dim::Is(vertex_count), Dim::Is(group_names.len())],
            )?;
            Some(SkinInput {
                group_names,
                weights,
            })
        }
        _ => None,
    };
    let mut poses = Vec::new();
    if let Some(list) = actions.filter(|a| !a.is_none()) {
        let list = list
            .cast::<PyList>()
            .map_err(|_| input(py, "actions must be a list of dicts"))?;
        for (i, a) in list.iter().enumerate() {
            let label = format!("actions[{i}]");
            let ad = arrays::dict(&a, &label)?;
            let m = arrays::matrices(
                &item(&ad, &label, "armature_from_bone_posed")?,
                &format!("{label}['armature_from_bone_posed']"),
                &[Dim::Any, Dim::Is(b), Dim::Is(4), Dim::Is(4)],
            )?;
            if m.is_empty() {
                return Err(input(py, format!("{label} has no frames")));
            }
            poses.push(PoseInput {
                name: match opt_item(&ad, "name")? {
                    Some(n) => arrays::scalar(&n, &format!("{label}['name']"), "a str")?,
                    None => format!("action_{i}"),
                },
                fps: match opt_item(&ad, "fps")? {
                    Some(f) => arrays::scalar(&f, &format!("{label}['fps']"), "a number")?,
                    None => 24.0,
                },
                frame_start: match opt_item(&ad, "frame_start")? {
                    Some(f) => arrays::scalar(&f, &format!("{label}['frame_start']"), "an int")?,
                    None => 1,
                },
                armature_from_bone_posed: m,
            });
        }
    }
    Ok(ArmatureInput {
        bone_names: names,
        parents,
        armature_from_bone_rest: rest,
        bone_lengths: lengths,
        deform,
        object_from_armature,
        skin,
        poses,
    })
}

fn parse_shape_keys(py: Python<'_>, obj: &Bound<'_, PyAny>, v: usize) -> PyResult<ShapeKeyInput> {
    let d = arrays::dict(obj, "shape_keys")?;
    let names = arrays::strings(
        &item(&d, "shape_keys", "names")?,
        "shape_keys['names']",
        None,
    )?;
    let s = names.len();
    if s == 0 {
        return Err(input(
            py,
            "shape_keys['names'] is empty; pass shape_keys=None instead",
        ));
    }
    let positions = arrays::points(
        &item(&d, "shape_keys", "positions")?,
        "shape_keys['positions']",
        &[Dim::Is(s), Dim::Is(v), Dim::Is(3)],
    )?;
    let (relative_to, _) = arrays::indices(
        &item(&d, "shape_keys", "relative_to")?,
        "shape_keys['relative_to']",
        &[Dim::Is(s)],
        Some((s, "shape keys")),
    )?;
    let animation = match opt_item(&d, "animation")? {
        Some(a) => {
            let ad = arrays::dict(&a, "shape_keys['animation']")?;
            let (values, _) = arrays::f32s(
                &item(&ad, "shape_keys['animation']", "values")?,
                "shape_keys['animation']['values']",
                &[Dim::Any, Dim::Is(s)],
            )?;
            Some(KeyAnimation {
                name: opt_item(&ad, "name")?.map_or(Ok("shape_keys".to_string()), |n| {
                    arrays::scalar(&n, "shape_keys['animation']['name']", "a str")
                })?,
                fps: opt_item(&ad, "fps")?.map_or(Ok(24.0), |n| {
                    arrays::scalar(&n, "shape_keys['animation']['fps']", "a number")
                })?,
                frame_start: opt_item(&ad, "frame_start")?.map_or(Ok(1), |n| {
                    arrays::scalar(&n, "shape_keys['animation']['frame_start']", "an int")
                })?,
                values,
            })
        }
        None => None,
    };
    Ok(ShapeKeyInput {
        names,
        positions,
        relative_to: relative_to.iter().map(|&r| r as usize).collect(),
        animation,
    })
}

fn parse_vertex_animation(obj: &Bound<'_, PyAny>, v: usize) -> PyResult<VertexAnimation> {
    let d = arrays::dict(obj, "vertex_animation")?;
    let positions = arrays::points(
        &item(&d, "vertex_animation", "positions")?,
        "vertex_animation['positions']",
        &[Dim::Any, Dim::Is(v), Dim::Is(3)],
    )?;
    Ok(VertexAnimation {
        name: opt_item(&d, "name")?.map_or(Ok("cache".to_string()), |n| {
            arrays::scalar(&n, "vertex_animation['name']", "a str")
        })?,
        fps: opt_item(&d, "fps")?.map_or(Ok(24.0), |n| {
            arrays::scalar(&n, "vertex_animation['fps']", "a number")
        })?,
        frame_start: opt_item(&d, "frame_start")?.map_or(Ok(1), |n| {
            arrays::scalar(&n, "vertex_animation['frame_start']", "an int")
        })?,
        positions,
    })
}

/// The writeback payload of `scene_write.write_character`, every array made
/// in Rust and handed to numpy without a copy.
fn payload<'py>(py: Python<'py>, out: Output, mesh_name: &str) -> PyResult<Bound<'py, PyDict>> {
    let p = PyDict::new(py);
    let v = out.positions.len();
    let t = out.triangles.len();
    let mesh = PyDict::new(py);
    mesh.set_item(
        "positions",
        owned(py, out.positions.into_flattened(), &[v, 3])?,
    )?;
    mesh.set_item(
        "triangles",
        owned(py, out.triangles.into_flattened(), &[t, 3])?,
    )?;
    mesh.set_item(
        "normals",
        owned(py, out.vertex_normals.into_flattened(), &[v, 3])?,
    )?;
    p.set_item("mesh", mesh)?;
    if let Some(arm) = out.armature {
        let b = arm.bone_names.len();
        let armature = ArmatureArrays {
            name: arm.name,
            bone_names: arm.bone_names,
            parents: arm.parents,
            heads: arm.heads,
            tails: arm.tails,
            rolls: arm.rolls,
            deform: arm.deform,
        };
        p.set_item("armature", armature_dict(py, armature)?)?;
        if let Some(skin) = out.skin {
            p.set_item(
                "skin",
                skin_dict(py, skin.influences, skin.indices, skin.weights)?,
            )?;
        }
        let actions = PyList::empty(py);
        for act in out.actions {
            let action = ActionArrays {
                name: act.name,
                fps: act.fps,
                frame_start: act.frame_start,
                frames: act.frames,
                rotation_wxyz: act.rotation_quaternion,
                location: act.location,
                scale: Some(act.scale),
            };
            actions.append(action_dict(py, b, action)?)?;
        }
        if !actions.is_empty() {
            p.set_item("actions", actions)?;
        }
    }
    if let Some(keys) = out.shape_keys {
        let s = keys.names.len();
        let d = PyDict::new(py);
        d.set_item("names", keys.names)?;
        d.set_item(
            "deltas",
            owned(py, keys.deltas.into_flattened(), &[s, v, 3])?,
        )?;
        if let Some(anim) = keys.animation {
            let a = PyDict::new(py);
            let f = anim.values.len() / s.max(1);
            a.set_item("name", anim.name)?;
            a.set_item("fps", anim.fps)?;
            a.set_item("frame_start", anim.frame_start)?;
            a.set_item("values", owned(py, anim.values, &[f, s])?)?;
            d.set_item("animation", a)?;
        }
        p.set_item("shape_keys", d)?;
    }
    let color = PyDict::new(py);
    color.set_item("name", "limber_normal_grey")?;
    color.set_item("domain", "POINT")?;
    color.set_item(
        "data",
        owned(py, out.normal_grey.into_flattened(), &[v, 4])?,
    )?;
    p.set_item("colors", PyList::new(py, [color])?)?;
    let n = out.surface_points.len();
    if n > 0 {
        let pc = PyDict::new(py);
        pc.set_item("name", format!("{mesh_name}_surface"))?;
        pc.set_item(
            "positions",
            owned(py, out.surface_points.into_flattened(), &[n, 3])?,
        )?;
        pc.set_item(
            "colors",
            owned(py, out.surface_colors.into_flattened(), &[n, 4])?,
        )?;
        p.set_item("point_clouds", PyList::new(py, [pc])?)?;
    }
    Ok(p)
}

/// Runs the round trip (a test fixture, see the module docs) on a character
/// read from the scene.
///
/// Keyword-only arguments (shapes: V vertices, T triangles, B bones, G
/// vertex groups, F frames, S shape keys; matrices rows first):
/// - `positions` float32[V,3] rest positions, object space;
/// - `triangles` uint32 or int32 [T,3];
/// - `world_from_object` float32[4,4] (default identity);
/// - `armature` dict: `bone_names` list[str] (parents first), `parents`
///   int32[B] (-1 root), `armature_from_bone_rest` float32[B,4,4],
///   `bone_lengths` float32[B], optional `deform` bool[B] and
///   `object_from_armature` float32[4,4];
/// - `skin` dict: `group_names` list[str], `weights` float32[V,G] dense;
/// - `actions` list of dicts: `name`, `fps`, `frame_start`,
///   `armature_from_bone_posed` float32[F,B,4,4] (`pose_bone.matrix`);
/// - `shape_keys` dict: `names`, `positions` float32[S,V,3], `relative_to`
///   int32[S], optional `animation` {`name`, `fps`, `frame_start`, `values`
///   float32[F,S]};
/// - `vertex_animation` dict: `name`, `fps`, `frame_start`, `positions`
///   float32[F,V,3] (baked to one shape key per frame);
/// - `config`: JSON string or dict of `roundtrip_fixture::Config`;
/// - `job`: a `limber_core.Job` to poll and cancel;
/// - `gltf_path`: also write the result with the core's glTF writer;
/// - `name`: the character's name (point cloud, glTF mesh).
///
/// Returns `(payload, report)`: the payload is what
/// `scene_write.write_character` takes; the report counts and times stages.
/// The GIL is released while the core runs.
#[pyfunction]
#[pyo3(name = "_roundtrip_fixture", signature = (
    *, positions, triangles, world_from_object=None, armature=None, skin=None, actions=None,
    shape_keys=None, vertex_animation=None, config=None, job=None, gltf_path=None,
    name="character"
))]
#[allow(clippy::too_many_arguments)]
pub fn roundtrip_fixture<'py>(
    py: Python<'py>,
    positions: &Bound<'py, PyAny>,
    triangles: &Bound<'py, PyAny>,
    world_from_object: Option<&Bound<'py, PyAny>>,
    armature: Option<&Bound<'py, PyAny>>,
    skin: Option<&Bound<'py, PyAny>>,
    actions: Option<&Bound<'py, PyAny>>,
    shape_keys: Option<&Bound<'py, PyAny>>,
    vertex_animation: Option<&Bound<'py, PyAny>>,
    config: Option<&Bound<'py, PyAny>>,
    job: Option<&Bound<'py, PyAny>>,
    gltf_path: Option<PathBuf>,
    name: &str,
) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyAny>)> {
    guard(|| {
        let (positions, triangles) = arrays::mesh(py, positions, triangles)?;
        let v = positions.len();
        let world = match world_from_object.filter(|w| !w.is_none()) {
            Some(w) => arrays::matrix(w, "world_from_object")?,
            None => glam::Mat4::IDENTITY,
        };
        let armature = match armature.filter(|a| !a.is_none()) {
            Some(a) => Some(parse_armature(py, a, skin, actions, v)?),
            None => {
                if skin.is_some_and(|s| !s.is_none()) || actions.is_some_and(|s| !s.is_none()) {
                    return Err(input(py, "skin and actions need armature= as well"));
                }
                None
            }
        };
        let shape_keys = match shape_keys.filter(|s| !s.is_none()) {
            Some(s) => Some(parse_shape_keys(py, s, v)?),
            None => None,
        };
        let vertex_animation = match vertex_animation.filter(|s| !s.is_none()) {
            Some(s) => Some(parse_vertex_animation(s, v)?),
            None => None,
        };
        let config: Config = config_of(py, config, "round-trip")?;
        let job = job_of(job)?;
        let input_data = Input {
            positions,
            triangles,
            world_from_object: world,
            armature,
            shape_keys,
            vertex_animation,
        };
        let mesh_name = name.to_string();
        let result = py.detach(|| {
            guard_detached(|| {
                let (out, report) = rt::run(&input_data, &config, &job)?;
                if let Some(path) = &gltf_path {
                    job.stage("write glTF");
                    let scene = rt::output_to_scene(&out, &mesh_name);
                    limber_core::io::gltf::write_path(path, &scene)?;
                }
                Ok((out, report))
            })
        });
        let (out, report) = result.map_err(|e| errors::to_py(py, e))?;
        let report = json_to_py(py, &report)?;
        Ok((payload(py, out, name)?, report))
    })
}

/// The round-trip fixture's default config as a dict.
#[pyfunction]
#[pyo3(name = "_roundtrip_fixture_defaults")]
pub fn roundtrip_fixture_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyAny>> {
    guard(|| json_to_py(py, &Config::default()))
}
