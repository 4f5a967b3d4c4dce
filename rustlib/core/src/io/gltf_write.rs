//! [`Scene`] -> glTF 2.0 (GLB or .gltf with an embedded buffer), written so
//! the Khronos glTF-Validator reports no errors: POSITION and animation-time
//! accessors carry exact min/max, normals and rotations are unit length,
//! weights sum to one in f32 with no duplicate influencing joints, skinned
//! mesh nodes are roots without transforms, node transforms are TRS.

use glam::{Mat3, Mat4, Quat, Vec3};
use serde_json::{json, Map, Value};

use super::gltf::{mat_to_gltf, quat_to_gltf, scale_axes_swap, vec_to_gltf};
use super::scene::{Channel, Scene};
use crate::error::{Error, Result};

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_BYTE: u32 = 5121;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;

#[derive(Default)]
struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Builder {
    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while self.bin.len() % 4 != 0 {
            self.bin.push(0);
        }
        let mut v = json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()});
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(v);
        self.views.len() - 1
    }

    /// A float accessor of `ty` ("SCALAR", "VEC3", ...) over `data`
    /// (`ncomp` floats per element), with exact min/max when asked.
    fn floats(
        &mut self,
        data: &[f32],
        ty: &str,
        ncomp: usize,
        target: Option<u32>,
        min_max: bool,
    ) -> usize {
        let bytes: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
        let view = self.view(&bytes, target);
        let mut acc = json!({
            "bufferView": view, "componentType": FLOAT, "count": data.len() / ncomp, "type": ty
        });
        if min_max {
            let mut lo = vec![f32::INFINITY; ncomp];
            let mut hi = vec![f32::NEG_INFINITY; ncomp];
            for e in data.chunks_exact(ncomp) {
                for c in 0..ncomp {
                    lo[c] = lo[c].min(e[c]);
                    hi[c] = hi[c].max(e[c]);
                }
            }
            acc["min"] = json!(lo);
            acc["max"] = json!(hi);
        }
        self.accessors.push(acc);
        self.accessors.len() - 1
    }

    fn indices(&mut self, tris: &[[u32; 3]]) -> usize {
        let bytes: Vec<u8> = tris
            .iter()
            .flatten()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let view = self.view(&bytes, Some(ELEMENT_ARRAY_BUFFER));
        self.accessors.push(json!({
            "bufferView": view, "componentType": UNSIGNED_INT, "count": tris.len() * 3, "type": "SCALAR"
        }));
        self.accessors.len() - 1
    }

    fn joints(&mut self, joints: &[[u16; 4]], joint_count: usize) -> usize {
        let (bytes, ty): (Vec<u8>, u32) = if joint_count <= 256 {
            (
                joints.iter().flatten().map(|&j| j as u8).collect(),
                UNSIGNED_BYTE,
            )
        } else {
            (
                joints
                    .iter()
                    .flatten()
                    .flat_map(|j| j.to_le_bytes())
                    .collect(),
                UNSIGNED_SHORT,
            )
        };
        let view = self.view(&bytes, Some(ARRAY_BUFFER));
        self.accessors.push(json!({
            "bufferView": view, "componentType": ty, "count": joints.len(), "type": "VEC4"
        }));
        self.accessors.len() - 1
    }
}

fn vec3s(v: impl Iterator<Item = Vec3>) -> Vec<f32> {
    v.flat_map(|p| p.to_array()).collect()
}

/// Weights as the validator wants them: duplicate joints merged, unused slots
/// pointing at joint 0 with weight 0, the f32 sum equal to one (the largest
/// weight absorbs the rounding).
pub(crate) fn clean_influences(js: [u16; 4], ws: [f32; 4]) -> ([u16; 4], [f32; 4]) {
    let mut merged: Vec<(u16, f64)> = Vec::with_capacity(4);
    for k in 0..4 {
        if ws[k] > 0.0 {
            match merged.iter_mut().find(|(j, _)| *j == js[k]) {
                Some(e) => e.1 += ws[k] as f64,
                None => merged.push((js[k], ws[k] as f64)),
            }
        }
    }
    let sum: f64 = merged.iter().map(|e| e.1).sum();
    let mut jo = [0u16; 4];
    let mut wo = [0f32; 4];
    for (k, (j, w)) in merged.iter().enumerate() {
        jo[k] = *j;
        wo[k] = (*w / sum) as f32;
    }
    let big = (0..merged.len())
        .max_by(|&a, &b| wo[a].total_cmp(&wo[b]))
        .unwrap_or(0);
    let rest: f32 = (0..4).filter(|&k| k != big).map(|k| wo[k]).sum();
    wo[big] = 1.0 - rest;
    (jo, wo)
}

/// A node transform as glTF TRS fields, or `None` when `m` is not a TRS
/// matrix (shear) and must be baked into the vertices instead.
fn trs_fields(m: Mat4) -> Option<Map<String, Value>> {
    let (s, r, t) = m.to_scale_rotation_translation();
    let back = Mat4::from_scale_rotation_translation(s, r, t);
    if !back.abs_diff_eq(
        m,
        1e-5 * (1.0 + m.abs().to_cols_array().iter().fold(0f32, |a, &b| a.max(b))),
    ) {
        return None;
    }
    let mut f = Map::new();
    if t != Vec3::ZERO {
        f.insert("translation".into(), json!(t.to_array()));
    }
    if r != Quat::IDENTITY {
        f.insert("rotation".into(), json!(r.normalize().to_array()));
    }
    if s != Vec3::ONE {
        f.insert("scale".into(), json!(s.to_array()));
    }
    Some(f)
}

/// Builds the glTF JSON document and its binary buffer.
fn build(scene: &Scene) -> Result<(Value, Vec<u8>)> {
    scene.validate()?;
    let mut b = Builder::default();
    let mut nodes: Vec<Value> = Vec::new();
    let mut roots: Vec<usize> = Vec::new();
    let mut skins: Vec<Value> = Vec::new();
    let mut joint_nodes: Vec<Vec<usize>> = Vec::new();

    for s in &scene.skeletons {
        let first = nodes.len();
        let n = s.joint_names.len();
        let root_count = s.parents.iter().filter(|p| p.is_none()).count();
        let mut ids: Vec<usize> = (0..n).map(|j| first + j).collect();
        for j in 0..n {
            let t = &s.rest_local[j];
            let mut node = json!({
                "name": s.joint_names[j],
                "translation": vec_to_gltf(t.translation).to_array(),
                "rotation": quat_to_gltf(t.rotation).normalize().to_array(),
                "scale": scale_axes_swap(t.scale).to_array(),
            });
            let children: Vec<usize> = (0..n)
                .filter(|&c| s.parents[c] == Some(j))
                .map(|c| first + c)
                .collect();
            if !children.is_empty() {
                node["children"] = json!(children);
            }
            nodes.push(node);
        }
        // The validator requires a skin's joints to share one root node.
        let skeleton_root = if root_count > 1 {
            let joint_roots: Vec<usize> = (0..n)
                .filter(|&j| s.parents[j].is_none())
                .map(|j| first + j)
                .collect();
            nodes.push(json!({"name": s.name, "children": joint_roots}));
            nodes.len() - 1
        } else {
            let r = (0..n).find(|&j| s.parents[j].is_none()).unwrap_or(0);
            first + r
        };
        roots.push(skeleton_root);
        // glTF requires inverse bind matrices to be exactly affine; inverting
        // in f32 leaves ~1e-7 residue in the last row, so snap it.
        let ibm: Vec<f32> = s
            .bind_from_world
            .iter()
            .flat_map(|m| {
                let mut a = mat_to_gltf(*m).to_cols_array();
                a[3] = 0.0;
                a[7] = 0.0;
                a[11] = 0.0;
                a[15] = 1.0;
                a
            })
            .collect();
        let ibm_acc = b.floats(&ibm, "MAT4", 16, None, false);
        skins.push(json!({
            "name": s.name, "joints": ids.clone(), "inverseBindMatrices": ibm_acc, "skeleton": skeleton_root
        }));
        joint_nodes.push(std::mem::take(&mut ids));
    }

    let mut meshes: Vec<Value> = Vec::new();
    let mut mesh_nodes: Vec<usize> = Vec::new();
    // Transform the written node carries, to express child point sets locally.
    let mut mesh_node_world: Vec<Mat4> = Vec::new();
    for m in &scene.meshes {
        let skinned = m.skin.is_some();
        let fields = if skinned {
            None
        } else {
            trs_fields(mat_to_gltf(m.world_from_mesh))
        };
        let (bake, node_world) = match &fields {
            Some(_) => (Mat4::IDENTITY, m.world_from_mesh),
            None => (m.world_from_mesh, Mat4::IDENTITY),
        };
        let linear = Mat3::from_mat4(bake);
        let normal_matrix = linear.inverse().transpose();
        let positions = vec3s(
            m.positions
                .iter()
                .map(|p| vec_to_gltf(bake.transform_point3(*p))),
        );
        let mut attributes = Map::new();
        attributes.insert(
            "POSITION".into(),
            json!(b.floats(&positions, "VEC3", 3, Some(ARRAY_BUFFER), true)),
        );
        if let Some(ns) = &m.normals {
            let mut out = Vec::with_capacity(ns.len() * 3);
            for (i, nrm) in ns.iter().enumerate() {
                let v = vec_to_gltf(normal_matrix * *nrm).normalize();
                if !v.is_finite() {
                    return Err(Error::input(format!(
                        "mesh '{}': normal {i} collapses under world_from_mesh; give an invertible transform",
                        m.name
                    )));
                }
                out.extend(v.to_array());
            }
            attributes.insert(
                "NORMAL".into(),
                json!(b.floats(&out, "VEC3", 3, Some(ARRAY_BUFFER), false)),
            );
        }
        if let Some(uvs) = &m.uvs {
            let flat: Vec<f32> = uvs.iter().flatten().copied().collect();
            attributes.insert(
                "TEXCOORD_0".into(),
                json!(b.floats(&flat, "VEC2", 2, Some(ARRAY_BUFFER), false)),
            );
        }
        if let Some(colors) = &m.colors {
            let flat: Vec<f32> = colors.iter().flatten().copied().collect();
            attributes.insert(
                "COLOR_0".into(),
                json!(b.floats(&flat, "VEC4", 4, Some(ARRAY_BUFFER), false)),
            );
        }
        if let Some(skin) = &m.skin {
            let (js, ws): (Vec<[u16; 4]>, Vec<[f32; 4]>) = skin
                .joints
                .iter()
                .zip(&skin.weights)
                .map(|(j, w)| clean_influences(*j, *w))
                .unzip();
            let count = scene.skeletons[skin.skeleton].joint_names.len();
            attributes.insert("JOINTS_0".into(), json!(b.joints(&js, count)));
            let flat: Vec<f32> = ws.iter().flatten().copied().collect();
            attributes.insert(
                "WEIGHTS_0".into(),
                json!(b.floats(&flat, "VEC4", 4, Some(ARRAY_BUFFER), false)),
            );
        }
        let mut prim =
            json!({"attributes": attributes, "indices": b.indices(&m.triangles), "mode": 4});
        if !m.morph_targets.is_empty() {
            let targets: Vec<Value> = m
                .morph_targets
                .iter()
                .map(|t| {
                    let d = vec3s(t.position_deltas.iter().map(|d| vec_to_gltf(linear * *d)));
                    json!({"POSITION": b.floats(&d, "VEC3", 3, Some(ARRAY_BUFFER), true)})
                })
                .collect();
            prim["targets"] = json!(targets);
        }
        let mut mesh = json!({"name": m.name, "primitives": [prim]});
        if !m.morph_targets.is_empty() {
            let mut w = m.morph_weights.clone();
            w.resize(m.morph_targets.len(), 0.0);
            mesh["weights"] = json!(w);
            let names: Vec<&str> = m.morph_targets.iter().map(|t| t.name.as_str()).collect();
            mesh["extras"] = json!({"targetNames": names});
        }
        meshes.push(mesh);
        let mut node = Map::new();
        node.insert("name".into(), json!(m.name));
        node.insert("mesh".into(), json!(meshes.len() - 1));
        if let Some(skin) = &m.skin {
            node.insert("skin".into(), json!(skin.skeleton));
        }
        if let Some(f) = fields.clone() {
            node.extend(f);
        }
        nodes.push(Value::Object(node));
        mesh_nodes.push(nodes.len() - 1);
        mesh_node_world.push(node_world);
        roots.push(nodes.len() - 1);
    }

    for p in &scene.point_sets {
        let (parent_node, world) = match p.parent_mesh {
            Some(m) => (Some(mesh_nodes[m]), mesh_node_world[m]),
            None => (None, Mat4::IDENTITY),
        };
        let local_from_world = world.inverse();
        let positions = vec3s(
            p.positions
                .iter()
                .map(|q| vec_to_gltf(local_from_world.transform_point3(*q))),
        );
        let mut attributes = Map::new();
        attributes.insert(
            "POSITION".into(),
            json!(b.floats(&positions, "VEC3", 3, Some(ARRAY_BUFFER), true)),
        );
        if let Some(colors) = &p.colors {
            let flat: Vec<f32> = colors.iter().flatten().copied().collect();
            attributes.insert(
                "COLOR_0".into(),
                json!(b.floats(&flat, "VEC4", 4, Some(ARRAY_BUFFER), false)),
            );
        }
        meshes.push(json!({"name": p.name, "primitives": [{"attributes": attributes, "mode": 0}]}));
        nodes.push(json!({"name": p.name, "mesh": meshes.len() - 1}));
        let id = nodes.len() - 1;
        match parent_node {
            Some(pn) => {
                let children = nodes[pn]
                    .as_object_mut()
                    .map(|o| o.entry("children").or_insert_with(|| json!([])));
                if let Some(Value::Array(list)) = children {
                    list.push(json!(id));
                }
            }
            None => roots.push(id),
        }
    }

    let mut animations: Vec<Value> = Vec::new();
    for c in &scene.clips {
        let input = b.floats(&c.times, "SCALAR", 1, None, true);
        let mut samplers = Vec::new();
        let mut channels = Vec::new();
        for ch in &c.channels {
            let (node, path, output) = match ch {
                Channel::Translation {
                    skeleton,
                    joint,
                    values,
                } => {
                    let d = vec3s(values.iter().map(|v| vec_to_gltf(*v)));
                    (
                        joint_nodes[*skeleton][*joint],
                        "translation",
                        b.floats(&d, "VEC3", 3, None, false),
                    )
                }
                Channel::Rotation {
                    skeleton,
                    joint,
                    values,
                } => {
                    let d: Vec<f32> = values
                        .iter()
                        .flat_map(|q| quat_to_gltf(q.normalize()).to_array())
                        .collect();
                    (
                        joint_nodes[*skeleton][*joint],
                        "rotation",
                        b.floats(&d, "VEC4", 4, None, false),
                    )
                }
                Channel::Scale {
                    skeleton,
                    joint,
                    values,
                } => {
                    let d = vec3s(values.iter().map(|v| scale_axes_swap(*v)));
                    (
                        joint_nodes[*skeleton][*joint],
                        "scale",
                        b.floats(&d, "VEC3", 3, None, false),
                    )
                }
                Channel::MorphWeights { mesh, values } => {
                    let d: Vec<f32> = values.iter().flatten().copied().collect();
                    (
                        mesh_nodes[*mesh],
                        "weights",
                        b.floats(&d, "SCALAR", 1, None, false),
                    )
                }
            };
            samplers.push(json!({"input": input, "output": output, "interpolation": "LINEAR"}));
            channels.push(
                json!({"sampler": samplers.len() - 1, "target": {"node": node, "path": path}}),
            );
        }
        if channels.is_empty() {
            continue;
        }
        animations.push(json!({"name": c.name, "samplers": samplers, "channels": channels}));
    }

    let mut root = json!({
        "asset": {"version": "2.0", "generator": concat!("Limber ", env!("CARGO_PKG_VERSION"))},
        "scene": 0,
        "scenes": [ if roots.is_empty() { json!({}) } else { json!({"nodes": roots}) } ],
    });
    let obj = root
        .as_object_mut()
        .ok_or_else(|| Error::numerical("internal: glTF root is not an object"))?;
    for (key, list) in [
        ("nodes", nodes),
        ("meshes", meshes),
        ("skins", skins),
        ("animations", animations),
        ("accessors", b.accessors),
        ("bufferViews", b.views),
    ] {
        if !list.is_empty() {
            obj.insert(key.into(), Value::Array(list));
        }
    }
    while b.bin.len() % 4 != 0 {
        b.bin.push(0);
    }
    if !b.bin.is_empty() {
        obj.insert("buffers".into(), json!([{"byteLength": b.bin.len()}]));
    }
    Ok((root, b.bin))
}

/// GLB container: 12-byte header, JSON chunk padded with spaces, BIN chunk
/// padded with zeros (glTF 2.0 section 4.4).
pub(crate) fn to_glb(scene: &Scene) -> Result<Vec<u8>> {
    let (json, bin) = build(scene)?;
    let mut text = serde_json::to_vec(&json)
        .map_err(|e| Error::input(format!("cannot encode glTF JSON: {e}")))?;
    while text.len() % 4 != 0 {
        text.push(b' ');
    }
    let total = 12 + 8 + text.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    let total32 = u32::try_from(total).map_err(|_| {
        Error::input(format!(
            "the scene needs {total} bytes, over GLB's 4 GiB limit; split it"
        ))
    })?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    if !bin.is_empty() {
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&bin);
    }
    Ok(out)
}

/// Standard base64 (RFC 4648) for the embedded buffer of `.gltf` output.
pub(crate) fn base64(data: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(data.len().div_ceil(3) * 4);
    for chunk in data.chunks(3) {
        let b = [
            chunk[0],
            *chunk.get(1).unwrap_or(&0),
            *chunk.get(2).unwrap_or(&0),
        ];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(ALPHABET[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// `.gltf` JSON with the buffer embedded as a `data:` URI.
pub(crate) fn to_gltf_json(scene: &Scene) -> Result<Vec<u8>> {
    let (mut json, bin) = build(scene)?;
    if !bin.is_empty() {
        json["buffers"] = json!([{
            "byteLength": bin.len(),
            "uri": format!("data:application/octet-stream;base64,{}", base64(&bin)),
        }]);
    }
    serde_json::to_vec_pretty(&json)
        .map_err(|e| Error::input(format!("cannot encode glTF JSON: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
    }

    #[test]
    fn influences_sum_to_one_without_duplicates() {
        let (j, w) = clean_influences([3, 3, 1, 7], [0.2, 0.3, 0.1, 0.0]);
        assert_eq!(j, [3, 1, 0, 0]);
        assert_eq!(w[2], 0.0);
        assert_eq!(w.iter().sum::<f32>(), 1.0);
        assert!((w[0] - 5.0 / 6.0).abs() < 1e-6);
    }
}
