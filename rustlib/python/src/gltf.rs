//! `limber_core.read_gltf` / `write_gltf`: the core's glTF reader and writer
//! (`io::gltf`) over a plain dict mirroring `io::scene::Scene`, in Blender
//! space (Z up; the axis change happens in the core's `io` only).
//!
//! Scene dict (matrices rows first, quaternions `(w, x, y, z)`):
//! ```text
//! {"meshes": [{"name", "positions" f32[V,3], "triangles" u32[T,3],
//!              "normals" f32[V,3]|None, "uvs" f32[V,2]|None, "colors" f32[V,4]|None,
//!              "morph_targets": [{"name", "position_deltas" f32[V,3]}],
//!              "morph_weights" f32[M],
//!              "skin": None | {"skeleton" int, "joints" u32[V,4], "weights" f32[V,4]},
//!              "world_from_mesh" f32[4,4]}],
//!  "skeletons": [{"name", "joint_names", "parents" i32[B] (-1 root),
//!                 "rest_translation" f32[B,3], "rest_rotation" f32[B,4],
//!                 "rest_scale" f32[B,3], "bind_from_world" f32[B,4,4]}],
//!  "clips": [{"name", "times" f32[K], "channels": [
//!             {"path": "translation"|"rotation"|"scale", "skeleton", "joint",
//!              "values" f32[K,3|4]} | {"path": "weights", "mesh", "values" f32[K,M]}]}],
//!  "point_sets": [{"name", "positions" f32[P,3], "colors" f32[P,4]|None,
//!                  "parent_mesh" int|None}]}
//! ```

use std::path::PathBuf;

use glam::{Mat4, Quat, Vec3};
use limber_core::io::scene::{
    Channel, Clip, MeshData, MorphTarget, PointSet, Scene, SkeletonData, SkinBinding, Trs,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::arrays::{self, item, opt_item, Dim};
use crate::convert::{mats_out, owned, parents_out, quats_out, vec3s_out};
use crate::errors::{self, guard, guard_detached, input};

fn scene_to_py<'py>(py: Python<'py>, scene: Scene) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let meshes = PyList::empty(py);
    for m in scene.meshes {
        let md = PyDict::new(py);
        let v = m.positions.len();
        md.set_item("name", m.name)?;
        md.set_item("positions", owned(py, vec3s_out(&m.positions), &[v, 3])?)?;
        let t = m.triangles.len();
        md.set_item(
            "triangles",
            owned(py, m.triangles.into_flattened(), &[t, 3])?,
        )?;
        md.set_item(
            "normals",
            m.normals
                .map(|n| owned(py, vec3s_out(&n), &[v, 3]))
                .transpose()?,
        )?;
        md.set_item(
            "uvs",
            m.uvs
                .map(|u| owned(py, u.into_flattened(), &[v, 2]))
                .transpose()?,
        )?;
        md.set_item(
            "colors",
            m.colors
                .map(|c| owned(py, c.into_flattened(), &[v, 4]))
                .transpose()?,
        )?;
        let targets = PyList::empty(py);
        for mt in m.morph_targets {
            let td = PyDict::new(py);
            td.set_item("name", mt.name)?;
            td.set_item(
                "position_deltas",
                owned(py, vec3s_out(&mt.position_deltas), &[v, 3])?,
            )?;
            targets.append(td)?;
        }
        md.set_item("morph_targets", targets)?;
        let mw = m.morph_weights.len();
        md.set_item("morph_weights", owned(py, m.morph_weights, &[mw])?)?;
        match m.skin {
            Some(s) => {
                let sd = PyDict::new(py);
                sd.set_item("skeleton", s.skeleton)?;
                let joints: Vec<u32> = s.joints.iter().flat_map(|j| j.map(u32::from)).collect();
                sd.set_item("joints", owned(py, joints, &[s.joints.len(), 4])?)?;
                let n = s.weights.len();
                sd.set_item("weights", owned(py, s.weights.into_flattened(), &[n, 4])?)?;
                md.set_item("skin", sd)?;
            }
            None => md.set_item("skin", py.None())?,
        }
        md.set_item(
            "world_from_mesh",
            owned(py, mats_out(&[m.world_from_mesh]), &[4, 4])?,
        )?;
        meshes.append(md)?;
    }
    d.set_item("meshes", meshes)?;
    let skeletons = PyList::empty(py);
    for s in scene.skeletons {
        let sd = PyDict::new(py);
        let b = s.joint_names.len();
        sd.set_item("name", s.name)?;
        sd.set_item("joint_names", s.joint_names)?;
        sd.set_item("parents", owned(py, parents_out(&s.parents), &[b])?)?;
        let tr: Vec<Vec3> = s.rest_local.iter().map(|t| t.translation).collect();
        let rot: Vec<Quat> = s.rest_local.iter().map(|t| t.rotation).collect();
        let sc: Vec<Vec3> = s.rest_local.iter().map(|t| t.scale).collect();
        sd.set_item("rest_translation", owned(py, vec3s_out(&tr), &[b, 3])?)?;
        sd.set_item("rest_rotation", owned(py, quats_out(&rot), &[b, 4])?)?;
        sd.set_item("rest_scale", owned(py, vec3s_out(&sc), &[b, 3])?)?;
        let n = s.bind_from_world.len();
        sd.set_item(
            "bind_from_world",
            owned(py, mats_out(&s.bind_from_world), &[n, 4, 4])?,
        )?;
        skeletons.append(sd)?;
    }
    d.set_item("skeletons", skeletons)?;
    let clips = PyList::empty(py);
    for c in scene.clips {
        let cd = PyDict::new(py);
        let k = c.times.len();
        cd.set_item("name", c.name)?;
        cd.set_item("times", owned(py, c.times, &[k])?)?;
        let channels = PyList::empty(py);
        for ch in c.channels {
            let chd = PyDict::new(py);
            match ch {
                Channel::Translation {
                    skeleton,
                    joint,
                    values,
                } => {
                    chd.set_item("path", "translation")?;
                    chd.set_item("skeleton", skeleton)?;
                    chd.set_item("joint", joint)?;
                    chd.set_item("values", owned(py, vec3s_out(&values), &[values.len(), 3])?)?;
                }
                Channel::Rotation {
                    skeleton,
                    joint,
                    values,
                } => {
                    chd.set_item("path", "rotation")?;
                    chd.set_item("skeleton", skeleton)?;
                    chd.set_item("joint", joint)?;
                    chd.set_item("values", owned(py, quats_out(&values), &[values.len(), 4])?)?;
                }
                Channel::Scale {
                    skeleton,
                    joint,
                    values,
                } => {
                    chd.set_item("path", "scale")?;
                    chd.set_item("skeleton", skeleton)?;
                    chd.set_item("joint", joint)?;
                    chd.set_item("values", owned(py, vec3s_out(&values), &[values.len(), 3])?)?;
                }
                Channel::MorphWeights { mesh, values } => {
                    chd.set_item("path", "weights")?;
                    chd.set_item("mesh", mesh)?;
                    let m = values.first().map_or(0, |r| r.len());
                    let rows = values.len();
                    let flat: Vec<f32> = values.into_iter().flatten().collect();
                    if flat.len() != rows * m {
                        return Err(errors::raise(
                            py,
                            errors::Kind::Format,
                            "a morph-weight channel has rows of different lengths",
                        ));
                    }
                    chd.set_item("values", owned(py, flat, &[rows, m])?)?;
                }
            }
            channels.append(chd)?;
        }
        cd.set_item("channels", channels)?;
        clips.append(cd)?;
    }
    d.set_item("clips", clips)?;
    let sets = PyList::empty(py);
    for p in scene.point_sets {
        let pd = PyDict::new(py);
        let n = p.positions.len();
        pd.set_item("name", p.name)?;
        pd.set_item("positions", owned(py, vec3s_out(&p.positions), &[n, 3])?)?;
        pd.set_item(
            "colors",
            p.colors
                .map(|c| owned(py, c.into_flattened(), &[n, 4]))
                .transpose()?,
        )?;
        pd.set_item("parent_mesh", p.parent_mesh)?;
        sets.append(pd)?;
    }
    d.set_item("point_sets", sets)?;
    Ok(d)
}

fn list<'py>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<Vec<Bound<'py, PyAny>>> {
    match opt_item(d, key)? {
        None => Ok(Vec::new()),
        Some(l) => {
            let l = l
                .cast::<PyList>()
                .map_err(|_| input(d.py(), format!("scene[{key:?}] must be a list")))?;
            Ok(l.iter().collect())
        }
    }
}

fn opt_f32s(
    d: &Bound<'_, PyDict>,
    key: &str,
    label: &str,
    dims: &[Dim],
) -> PyResult<Option<Vec<f32>>> {
    opt_item(d, key)?
        .map(|x| arrays::f32s(&x, &format!("{label}[{key:?}]"), dims).map(|r| r.0))
        .transpose()
}

fn rows<const N: usize>(flat: &[f32]) -> Vec<[f32; N]> {
    flat.chunks_exact(N)
        .map(|c| {
            let mut a = [0f32; N];
            a.copy_from_slice(c);
            a
        })
        .collect()
}

fn quats(flat: &[f32]) -> Vec<Quat> {
    flat.chunks_exact(4)
        .map(|c| Quat::from_xyzw(c[1], c[2], c[3], c[0]))
        .collect()
}

fn scene_from_py(py: Python<'_>, obj: &Bound<'_, PyAny>) -> PyResult<Scene> {
    let d = arrays::dict(obj, "scene")?;
    let mut scene = Scene::default();
    for (i, m) in list(&d, "meshes")?.iter().enumerate() {
        let label = format!("scene['meshes'][{i}]");
        let md = arrays::dict(m, &label)?;
        let (pos, _) = arrays::f32s(
            &item(&md, &label, "positions")?,
            &format!("{label}['positions']"),
            &[Dim::Any, Dim::Is(3)],
        )?;
        let v = pos.len() / 3;
        let (tri, _) = arrays::indices(
            &item(&md, &label, "triangles")?,
            &format!("{label}['triangles']"),
            &[Dim::Any, Dim::Is(3)],
            Some((v, "vertices")),
        )?;
        let mut targets = Vec::new();
        for (k, t) in list(&md, "morph_targets")?.iter().enumerate() {
            let tl = format!("{label}['morph_targets'][{k}]");
            let td = arrays::dict(t, &tl)?;
            let (dl, _) = arrays::f32s(
                &item(&td, &tl, "position_deltas")?,
                &format!("{tl}['position_deltas']"),
                &[Dim::Is(v), Dim::Is(3)],
            )?;
            targets.push(MorphTarget {
                name: arrays::scalar(&item(&td, &tl, "name")?, &format!("{tl}['name']"), "a str")?,
                position_deltas: arrays::vec3s(&dl),
            });
        }
        let morph_weights = opt_f32s(&md, "morph_weights", &label, &[Dim::Is(targets.len())])?
            .unwrap_or_else(|| vec![0.0; targets.len()]);
        let skin = match opt_item(&md, "skin")? {
            None => None,
            Some(s) => {
                let sl = format!("{label}['skin']");
                let sd = arrays::dict(&s, &sl)?;
                let (j, _) = arrays::indices(
                    &item(&sd, &sl, "joints")?,
                    &format!("{sl}['joints']"),
                    &[Dim::Is(v), Dim::Is(4)],
                    Some((65536, "joint slots (u16)")),
                )?;
                let (w, _) = arrays::f32s(
                    &item(&sd, &sl, "weights")?,
                    &format!("{sl}['weights']"),
                    &[Dim::Is(v), Dim::Is(4)],
                )?;
                Some(SkinBinding {
                    skeleton: arrays::scalar(
                        &item(&sd, &sl, "skeleton")?,
                        &format!("{sl}['skeleton']"),
                        "an int",
                    )?,
                    joints: j
                        .chunks_exact(4)
                        .map(|c| [0, 1, 2, 3].map(|i| c[i] as u16))
                        .collect(),
                    weights: rows::<4>(&w),
                })
            }
        };
        let world = opt_f32s(&md, "world_from_mesh", &label, &[Dim::Is(4), Dim::Is(4)])?
            .map_or(Mat4::IDENTITY, |m| arrays::mat4s(&m)[0]);
        scene.meshes.push(MeshData {
            name: opt_item(&md, "name")?.map_or(Ok(format!("mesh_{i}")), |n| {
                arrays::scalar(&n, &label, "a str")
            })?,
            positions: arrays::vec3s(&pos),
            triangles: tri.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            normals: opt_f32s(&md, "normals", &label, &[Dim::Is(v), Dim::Is(3)])?
                .map(|n| arrays::vec3s(&n)),
            uvs: opt_f32s(&md, "uvs", &label, &[Dim::Is(v), Dim::Is(2)])?.map(|u| rows::<2>(&u)),
            colors: opt_f32s(&md, "colors", &label, &[Dim::Is(v), Dim::Is(4)])?
                .map(|c| rows::<4>(&c)),
            morph_targets: targets,
            morph_weights,
            skin,
            world_from_mesh: world,
        });
    }
    for (i, s) in list(&d, "skeletons")?.iter().enumerate() {
        let label = format!("scene['skeletons'][{i}]");
        let sd = arrays::dict(s, &label)?;
        let names = arrays::strings(
            &item(&sd, &label, "joint_names")?,
            &format!("{label}['joint_names']"),
            None,
        )?;
        let b = names.len();
        let parents = arrays::parents(
            &item(&sd, &label, "parents")?,
            &format!("{label}['parents']"),
            b,
        )?;
        let t = opt_f32s(&sd, "rest_translation", &label, &[Dim::Is(b), Dim::Is(3)])?
            .unwrap_or_else(|| vec![0.0; b * 3]);
        let r = opt_f32s(&sd, "rest_rotation", &label, &[Dim::Is(b), Dim::Is(4)])?
            .unwrap_or_else(|| [1.0, 0.0, 0.0, 0.0].repeat(b));
        let sc = opt_f32s(&sd, "rest_scale", &label, &[Dim::Is(b), Dim::Is(3)])?
            .unwrap_or_else(|| vec![1.0; b * 3]);
        let bind = opt_f32s(
            &sd,
            "bind_from_world",
            &label,
            &[Dim::Is(b), Dim::Is(4), Dim::Is(4)],
        )?
        .map_or_else(|| vec![Mat4::IDENTITY; b], |m| arrays::mat4s(&m));
        let (tv, rq, sv) = (arrays::vec3s(&t), quats(&r), arrays::vec3s(&sc));
        scene.skeletons.push(SkeletonData {
            name: opt_item(&sd, "name")?.map_or(Ok(format!("skeleton_{i}")), |n| {
                arrays::scalar(&n, &label, "a str")
            })?,
            joint_names: names,
            parents,
            rest_local: (0..b)
                .map(|j| Trs {
                    translation: tv[j],
                    rotation: rq[j],
                    scale: sv[j],
                })
                .collect(),
            bind_from_world: bind,
        });
    }
    for (i, c) in list(&d, "clips")?.iter().enumerate() {
        let label = format!("scene['clips'][{i}]");
        let cd = arrays::dict(c, &label)?;
        let (times, _) = arrays::f32s(
            &item(&cd, &label, "times")?,
            &format!("{label}['times']"),
            &[Dim::Any],
        )?;
        let k = times.len();
        let mut channels = Vec::new();
        for (j, ch) in list(&cd, "channels")?.iter().enumerate() {
            let cl = format!("{label}['channels'][{j}]");
            let chd = arrays::dict(ch, &cl)?;
            let path: String =
                arrays::scalar(&item(&chd, &cl, "path")?, &format!("{cl}['path']"), "a str")?;
            let values = item(&chd, &cl, "values")?;
            let vl = format!("{cl}['values']");
            let idx = |key: &str| -> PyResult<usize> {
                arrays::scalar(&item(&chd, &cl, key)?, &format!("{cl}[{key:?}]"), "an int")
            };
            channels.push(match path.as_str() {
                "translation" | "scale" => {
                    let (v, _) = arrays::f32s(&values, &vl, &[Dim::Is(k), Dim::Is(3)])?;
                    let (skeleton, joint) = (idx("skeleton")?, idx("joint")?);
                    let values = arrays::vec3s(&v);
                    if path == "translation" {
                        Channel::Translation {
                            skeleton,
                            joint,
                            values,
                        }
                    } else {
                        Channel::Scale {
                            skeleton,
                            joint,
                            values,
                        }
                    }
                }
                "rotation" => {
                    let (v, _) = arrays::f32s(&values, &vl, &[Dim::Is(k), Dim::Is(4)])?;
                    Channel::Rotation {
                        skeleton: idx("skeleton")?,
                        joint: idx("joint")?,
                        values: quats(&v),
                    }
                }
                "weights" => {
                    let (v, shape) = arrays::f32s(&values, &vl, &[Dim::Is(k), Dim::Any])?;
                    let m = shape[1];
                    Channel::MorphWeights {
                        mesh: idx("mesh")?,
                        values: v.chunks(m.max(1)).map(|r| r.to_vec()).take(k).collect(),
                    }
                }
                other => {
                    return Err(input(
                        py,
                        format!(
                            "{cl}['path'] is {other:?}; use translation, rotation, scale or weights"
                        ),
                    ))
                }
            });
        }
        scene.clips.push(Clip {
            name: opt_item(&cd, "name")?.map_or(Ok(format!("clip_{i}")), |n| {
                arrays::scalar(&n, &label, "a str")
            })?,
            times,
            channels,
        });
    }
    for (i, p) in list(&d, "point_sets")?.iter().enumerate() {
        let label = format!("scene['point_sets'][{i}]");
        let pd = arrays::dict(p, &label)?;
        let (pos, _) = arrays::f32s(
            &item(&pd, &label, "positions")?,
            &format!("{label}['positions']"),
            &[Dim::Any, Dim::Is(3)],
        )?;
        let n = pos.len() / 3;
        scene.point_sets.push(PointSet {
            name: opt_item(&pd, "name")?.map_or(Ok(format!("points_{i}")), |n| {
                arrays::scalar(&n, &label, "a str")
            })?,
            positions: arrays::vec3s(&pos),
            colors: opt_f32s(&pd, "colors", &label, &[Dim::Is(n), Dim::Is(4)])?
                .map(|c| rows::<4>(&c)),
            parent_mesh: opt_item(&pd, "parent_mesh")?
                .map(|x| arrays::scalar(&x, &format!("{label}['parent_mesh']"), "an int"))
                .transpose()?,
        });
    }
    Ok(scene)
}

/// Reads a `.glb`/`.gltf` file with the core's reader into a scene dict (see
/// the module docs). Raises `IoError` (unreadable), `FormatError`
/// (malformed or truncated) or `InputError`.
#[pyfunction]
#[pyo3(signature = (path))]
pub fn read_gltf(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyDict>> {
    guard(|| {
        let scene = py
            .detach(|| guard_detached(|| limber_core::io::gltf::read_path(&path)))
            .map_err(|e| errors::to_py(py, e))?;
        scene_to_py(py, scene)
    })
}

/// Writes a scene dict (see the module docs) as glTF with the core's writer
/// (binary `.glb` or JSON `.gltf` by extension, as the core decides).
#[pyfunction]
#[pyo3(signature = (path, scene))]
pub fn write_gltf(py: Python<'_>, path: PathBuf, scene: &Bound<'_, PyAny>) -> PyResult<()> {
    guard(|| {
        let scene = scene_from_py(py, scene)?;
        py.detach(|| guard_detached(|| limber_core::io::gltf::write_path(&path, &scene)))
            .map_err(|e| errors::to_py(py, e))
    })
}
