//! Conversions between Python objects and the core's values, shared by every
//! entry point: `config=` and small dicts through JSON, the `job=` handle,
//! numpy arrays that own Rust memory, and the parts of the
//! `scene_write.write_character` payload (armature, skin, actions) that
//! several pipelines return. (Numpy *arguments* are checked in
//! [`crate::arrays`].)
//!
//! Small structured values (configs, reports, cameras) cross as JSON text
//! through Python's `json` module rather than through a serde-to-Python
//! crate such as `pythonize`: they are a few kilobytes at most, converted
//! once per call (`rig_from_motion_defaults()`, the whole 63-key config as
//! 1.6 kB of JSON, takes about 30 us on the project's 2-core machine, against
//! jobs of seconds), one serde path serves both a JSON string and a dict
//! for `config=` with one error format, non-finite report values arrive as
//! `None` exactly as in the CLI's JSON reports, and the binding keeps no
//! dependency that must move in lock-step with pyo3's version. Bulk data never takes this path: it is numpy arrays made by
//! [`owned`], without a copy.

use std::sync::Arc;

use glam::{Mat4, Quat, Vec3};
use limber_core::Job;
use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use serde::de::DeserializeOwned;

use crate::arrays::{self, item, Dim};
use crate::errors::{self, input};
use crate::job::PyJob;

/// The JSON text of `config=`: `None` is `{}`, a `str` is used as is, a
/// `dict` goes through `json.dumps`.
pub fn config_json(py: Python<'_>, config: Option<&Bound<'_, PyAny>>) -> PyResult<String> {
    match config {
        None => Ok("{}".to_string()),
        Some(c) if c.is_none() => Ok("{}".to_string()),
        Some(c) => {
            if let Ok(s) = c.extract::<String>() {
                Ok(s)
            } else if c.cast::<PyDict>().is_ok() {
                py.import("json")?.call_method1("dumps", (c,))?.extract()
            } else {
                Err(input(py, "config must be a JSON string or a dict"))
            }
        }
    }
}

/// `config=` (JSON string, dict or None) as a pipeline's `Config`; unknown
/// keys and wrong types are an `InputError` naming `what` (e.g.
/// "rig-from-motion").
pub fn config_of<C: DeserializeOwned>(
    py: Python<'_>,
    config: Option<&Bound<'_, PyAny>>,
    what: &str,
) -> PyResult<C> {
    let text = config_json(py, config)?;
    serde_json::from_str(&text)
        .map_err(|e| input(py, format!("config is not a valid {what} config: {e}")))
}

/// A serialisable value (report, config, camera) as a Python object, via
/// `json.loads` of its JSON text.
pub fn json_to_py<'py>(
    py: Python<'py>,
    value: &impl serde::Serialize,
) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(value)
        .map_err(|e| errors::raise(py, errors::Kind::Limber, format!("internal error: {e}")))?;
    py.import("json")?.call_method1("loads", (text,))
}

/// The job of `job=`: a `limber_core.Job`'s core handle, or a fresh one for
/// `None` (nobody polls it then).
pub fn job_of(job: Option<&Bound<'_, PyAny>>) -> PyResult<Arc<Job>> {
    match job {
        None => Ok(Arc::new(Job::new())),
        Some(j) if j.is_none() => Ok(Arc::new(Job::new())),
        Some(j) => {
            let j = j
                .cast::<PyJob>()
                .map_err(|_| input(j.py(), "job must be a limber_core.Job or None"))?;
            Ok(j.get().inner.clone())
        }
    }
}

/// A Rust-owned vector as a numpy array of `shape` (no copy: the array's
/// memory is the vector's).
pub fn owned<'py, T: numpy::Element>(
    py: Python<'py>,
    data: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyArray1::from_vec(py, data)
        .reshape(shape.to_vec())?
        .into_any())
}

/// Vectors as a flat `[x, y, z, ...]` row buffer.
pub fn vec3s_out(vs: &[Vec3]) -> Vec<f32> {
    vs.iter().flat_map(|v| v.to_array()).collect()
}

/// Quaternions as a flat `[w, x, y, z, ...]` buffer (Blender's order).
pub fn quats_out(qs: &[Quat]) -> Vec<f32> {
    qs.iter().flat_map(|q| [q.w, q.x, q.y, q.z]).collect()
}

/// Matrices as flat rows-first 4x4 buffers (Blender's and numpy's reading
/// of `matrix_world`; glam stores columns).
pub fn mats_out(ms: &[Mat4]) -> Vec<f32> {
    ms.iter()
        .flat_map(|m| m.transpose().to_cols_array())
        .collect()
}

/// Parent indices as int32 with -1 for roots.
pub fn parents_out(parents: &[Option<usize>]) -> Vec<i32> {
    parents.iter().map(|p| p.map_or(-1, |i| i as i32)).collect()
}

/// The rest skeleton of an `armature=` dict argument.
pub struct RestArmature {
    pub bone_names: Vec<String>,
    pub parents: Vec<Option<usize>>,
    pub armature_from_bone_rest: Vec<Mat4>,
    pub bone_lengths: Vec<f32>,
}

/// Reads `{"bone_names", "parents" int32[B] (-1 roots, parents first),
/// "armature_from_bone_rest" float32[B,4,4] rows first, "bone_lengths"
/// float32[B]}` (other keys are the caller's); B >= 1. Errors name the key.
pub fn rest_armature(py: Python<'_>, d: &Bound<'_, PyDict>) -> PyResult<RestArmature> {
    let names = arrays::strings(
        &item(d, "armature", "bone_names")?,
        "armature['bone_names']",
        None,
    )?;
    let b = names.len();
    if b == 0 {
        return Err(input(
            py,
            "armature['bone_names'] is empty; an armature needs bones",
        ));
    }
    let parents = arrays::parents(&item(d, "armature", "parents")?, "armature['parents']", b)?;
    let rest = arrays::matrices(
        &item(d, "armature", "armature_from_bone_rest")?,
        "armature['armature_from_bone_rest']",
        &[Dim::Is(b), Dim::Is(4), Dim::Is(4)],
    )?;
    let (lengths, _) = arrays::f32s(
        &item(d, "armature", "bone_lengths")?,
        "armature['bone_lengths']",
        &[Dim::Is(b)],
    )?;
    Ok(RestArmature {
        bone_names: names,
        parents,
        armature_from_bone_rest: rest,
        bone_lengths: lengths,
    })
}

/// An armature to write (`scene_write.write_character`'s `armature`),
/// in the target object's space.
pub struct ArmatureArrays {
    pub name: String,
    pub bone_names: Vec<String>,
    /// Parent index per bone, -1 for roots, parents first.
    pub parents: Vec<i32>,
    pub heads: Vec<[f32; 3]>,
    pub tails: Vec<[f32; 3]>,
    /// Blender bone rolls, radians (`limber_core::skel::blender`).
    pub rolls: Vec<f32>,
    pub deform: Vec<bool>,
}

/// `{"name", "bone_names", "parents" int32[B], "heads" float32[B,3],
/// "tails" float32[B,3], "rolls" float32[B], "deform" bool[B]}`.
pub fn armature_dict<'py>(py: Python<'py>, a: ArmatureArrays) -> PyResult<Bound<'py, PyDict>> {
    let b = a.bone_names.len();
    let d = PyDict::new(py);
    d.set_item("name", a.name)?;
    d.set_item("bone_names", a.bone_names)?;
    d.set_item("parents", owned(py, a.parents, &[b])?)?;
    d.set_item("heads", owned(py, a.heads.into_flattened(), &[b, 3])?)?;
    d.set_item("tails", owned(py, a.tails.into_flattened(), &[b, 3])?)?;
    d.set_item("rolls", owned(py, a.rolls, &[b])?)?;
    d.set_item("deform", owned(py, a.deform, &[b])?)?;
    Ok(d)
}

/// `{"indices" uint32[V,K], "weights" float32[V,K]}`: `influences` (bone,
/// weight) pairs per vertex, row-major.
pub fn skin_dict<'py>(
    py: Python<'py>,
    influences: usize,
    indices: Vec<u32>,
    weights: Vec<f32>,
) -> PyResult<Bound<'py, PyDict>> {
    let v = weights.len().checked_div(influences).unwrap_or(0);
    let d = PyDict::new(py);
    d.set_item("indices", owned(py, indices, &[v, influences])?)?;
    d.set_item("weights", owned(py, weights, &[v, influences])?)?;
    Ok(d)
}

/// One action to write: pose-bone channels, frame-major `[F, B]`.
pub struct ActionArrays {
    pub name: String,
    pub fps: f32,
    pub frame_start: i32,
    pub frames: usize,
    /// `(w, x, y, z)`, Blender's `rotation_quaternion` order.
    pub rotation_wxyz: Vec<[f32; 4]>,
    pub location: Vec<[f32; 3]>,
    /// None: unit scale (the key is not written).
    pub scale: Option<Vec<[f32; 3]>>,
}

/// `{"name", "fps", "frame_start", "rotation_quaternion" float32[F,B,4],
/// "location" float32[F,B,3], "scale" float32[F,B,3] (when given)}` for
/// `bones` bones.
pub fn action_dict<'py>(
    py: Python<'py>,
    bones: usize,
    a: ActionArrays,
) -> PyResult<Bound<'py, PyDict>> {
    let f = a.frames;
    let d = PyDict::new(py);
    d.set_item("name", a.name)?;
    d.set_item("fps", a.fps)?;
    d.set_item("frame_start", a.frame_start)?;
    d.set_item(
        "rotation_quaternion",
        owned(py, a.rotation_wxyz.into_flattened(), &[f, bones, 4])?,
    )?;
    d.set_item(
        "location",
        owned(py, a.location.into_flattened(), &[f, bones, 3])?,
    )?;
    if let Some(scale) = a.scale {
        d.set_item("scale", owned(py, scale.into_flattened(), &[f, bones, 3])?)?;
    }
    Ok(d)
}
