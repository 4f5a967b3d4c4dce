//! glTF 2.0 -> [`Scene`] (see the module docs of `io::gltf` for the rules).

use std::collections::HashMap;

use ::gltf::animation::{Interpolation, Property};
use ::gltf::mesh::Mode;
use glam::{Mat3, Mat4, Quat, Vec3};

use super::accessor::{read_f32, read_u32};
use super::gltf::{mat_from_gltf, quat_from_gltf, scale_axes_swap, vec_from_gltf};
use super::scene::{
    Channel, Clip, MeshData, MorphTarget, PointSet, Scene, SkeletonData, SkinBinding, Trs,
};
use super::uri::Resolver;
use crate::error::{Error, Result};

pub(crate) fn gltf_error(e: ::gltf::Error) -> Error {
    match e {
        ::gltf::Error::Io(io) => Error::Io(format!("a buffer the glTF file references cannot be read: {io}")),
        ::gltf::Error::ExternalReferenceInSliceImport => Error::input(
            "the glTF references an external buffer file, which needs its directory: read it with read_path",
        ),
        other => Error::format(format!("not a valid glTF 2.0 file: {other}")),
    }
}

/// A node's place in the hierarchy, at rest, in glTF space.
pub(crate) struct Nodes {
    pub parent: Vec<Option<usize>>,
    /// gltf_world_from_node at rest.
    pub world: Vec<Mat4>,
    local_trs: Vec<(Vec3, Quat, Vec3)>,
    names: Vec<String>,
}

pub(crate) fn build_nodes(doc: &::gltf::Document) -> Result<Nodes> {
    let n = doc.nodes().len();
    let mut parent = vec![None; n];
    let mut local = vec![Mat4::IDENTITY; n];
    let mut local_trs = vec![(Vec3::ZERO, Quat::IDENTITY, Vec3::ONE); n];
    let mut names = vec![String::new(); n];
    for node in doc.nodes() {
        let i = node.index();
        let m = Mat4::from_cols_array_2d(&node.transform().matrix());
        if !m.is_finite() {
            return Err(Error::format(format!(
                "node {i} has a NaN or infinite transform"
            )));
        }
        local[i] = m;
        let (t, r, s) = node.transform().decomposed();
        local_trs[i] = (Vec3::from(t), Quat::from_array(r), Vec3::from(s));
        names[i] = node
            .name()
            .map(str::to_owned)
            .unwrap_or_else(|| format!("node_{i}"));
        for child in node.children() {
            let c = child.index();
            if parent[c].is_some() || c == i {
                return Err(Error::format(format!(
                    "node {c} has more than one parent; glTF node hierarchies must be trees"
                )));
            }
            parent[c] = Some(i);
        }
    }
    // Parents-first traversal from the roots; nodes never reached sit on a cycle.
    let mut world = vec![Mat4::IDENTITY; n];
    let mut done = vec![false; n];
    let mut stack: Vec<usize> = (0..n).filter(|&i| parent[i].is_none()).collect();
    while let Some(i) = stack.pop() {
        world[i] = match parent[i] {
            Some(p) => world[p] * local[i],
            None => local[i],
        };
        done[i] = true;
        for child in doc.nodes().nth(i).into_iter().flat_map(|nd| nd.children()) {
            stack.push(child.index());
        }
    }
    if let Some(i) = done.iter().position(|d| !d) {
        return Err(Error::format(format!(
            "node {i} is part of a cycle in the node hierarchy"
        )));
    }
    Ok(Nodes {
        parent,
        world,
        local_trs,
        names,
    })
}

/// Per-joint data of one Limber skeleton built from a glTF skin.
struct SkelBuild {
    /// glTF node of each joint, in Limber order.
    nodes: Vec<usize>,
    /// Limber joint index of each index into the skin's `joints` list.
    new_from_old: Vec<usize>,
    /// Blender-space offset between a joint's Limber parent (or the world)
    /// and its glTF parent node: `limber_parent_from_node_parent`.
    offsets: Vec<Option<(Vec3, Quat, Vec3)>>,
    /// Inverse bind matrices in Limber order, glTF space.
    ibm_gltf: Vec<Mat4>,
    data: SkeletonData,
}

/// Makes names unique the way Blender does (`name.001`), because Blender
/// bones and Limber skeletons require unique joint names.
fn unique_names(names: &mut [String]) {
    let mut seen: HashMap<String, usize> = HashMap::new();
    #[allow(clippy::needless_range_loop)]
    for i in 0..names.len() {
        if seen.contains_key(&names[i]) {
            let base = names[i].clone();
            let mut k = 1;
            while seen.contains_key(&format!("{base}.{k:03}")) {
                k += 1;
            }
            names[i] = format!("{base}.{k:03}");
        }
        seen.insert(names[i].clone(), i);
    }
}

fn is_identity(m: &Mat4) -> bool {
    m.abs_diff_eq(Mat4::IDENTITY, 1e-6)
}

fn build_skeleton(
    skin: &::gltf::Skin,
    nodes: &Nodes,
    buffers: &[Vec<u8>],
) -> Result<(SkelBuild, Vec<Mat4>)> {
    let joints: Vec<usize> = skin.joints().map(|j| j.index()).collect();
    let what = format!("skin {}", skin.index());
    if joints.is_empty() {
        return Err(Error::format(format!("{what} lists no joints")));
    }
    let ibm_gltf: Vec<Mat4> = match skin.inverse_bind_matrices() {
        Some(acc) => {
            let v = read_f32(
                &acc,
                buffers,
                &[16],
                &format!("{what} inverse bind matrices"),
            )?;
            if v.len() < joints.len() * 16 {
                return Err(Error::format(format!(
                    "{what}: {} inverse bind matrices for {} joints",
                    v.len() / 16,
                    joints.len()
                )));
            }
            v.chunks_exact(16)
                .take(joints.len())
                .map(Mat4::from_cols_slice)
                .collect()
        }
        None => vec![Mat4::IDENTITY; joints.len()],
    };
    let index_of: HashMap<usize, usize> = joints.iter().enumerate().map(|(k, &n)| (n, k)).collect();
    if index_of.len() != joints.len() {
        return Err(Error::format(format!("{what} lists a joint node twice")));
    }
    // Nearest ancestor that is a joint of this skin.
    let joint_parent: Vec<Option<usize>> = joints
        .iter()
        .map(|&n| {
            let mut p = nodes.parent[n];
            while let Some(pn) = p {
                if let Some(&k) = index_of.get(&pn) {
                    return Some(k);
                }
                p = nodes.parent[pn];
            }
            None
        })
        .collect();
    // Stable parents-first order: emit each joint after its parent.
    let mut order = Vec::with_capacity(joints.len());
    let mut placed = vec![false; joints.len()];
    for k in 0..joints.len() {
        let mut chain = vec![k];
        let mut p = joint_parent[k];
        while let Some(pk) = p {
            if placed[pk] {
                break;
            }
            chain.push(pk);
            p = joint_parent[pk];
        }
        for &c in chain.iter().rev() {
            if !placed[c] {
                placed[c] = true;
                order.push(c);
            }
        }
    }
    let mut new_from_old = vec![0; joints.len()];
    for (new, &old) in order.iter().enumerate() {
        new_from_old[old] = new;
    }
    let mut data = SkeletonData {
        name: skin
            .name()
            .map(str::to_owned)
            .unwrap_or_else(|| format!("skin_{}", skin.index())),
        ..Default::default()
    };
    let mut offsets = Vec::with_capacity(order.len());
    let mut out_nodes = Vec::with_capacity(order.len());
    let mut ibm_new = Vec::with_capacity(order.len());
    for &old in &order {
        let node = joints[old];
        let (t, r, s) = nodes.local_trs[node];
        let local = Mat4::from_scale_rotation_translation(s, r, t);
        // limber_parent_from_node_parent, in glTF space.
        let offset = match (joint_parent[old], nodes.parent[node]) {
            (Some(pk), Some(pn)) if joints[pk] == pn => Mat4::IDENTITY,
            (Some(pk), Some(pn)) => nodes.world[joints[pk]].inverse() * nodes.world[pn],
            (None, Some(pn)) => nodes.world[pn],
            (_, None) => Mat4::IDENTITY,
        };
        let rest_b = if is_identity(&offset) {
            offsets.push(None);
            Trs {
                translation: vec_from_gltf(t),
                rotation: quat_from_gltf(r).normalize(),
                scale: scale_axes_swap(s),
            }
        } else {
            let (os, or, ot) = mat_from_gltf(offset).to_scale_rotation_translation();
            offsets.push(Some((ot, or.normalize(), os)));
            let (s2, r2, t2) = mat_from_gltf(offset * local).to_scale_rotation_translation();
            Trs {
                translation: t2,
                rotation: r2.normalize(),
                scale: s2,
            }
        };
        data.joint_names.push(nodes.names[node].clone());
        data.parents
            .push(joint_parent[old].map(|pk| new_from_old[pk]));
        data.rest_local.push(rest_b);
        data.bind_from_world.push(mat_from_gltf(ibm_gltf[old]));
        ibm_new.push(ibm_gltf[old]);
        out_nodes.push(node);
    }
    unique_names(&mut data.joint_names);
    Ok((
        SkelBuild {
            nodes: out_nodes,
            new_from_old,
            offsets,
            ibm_gltf: ibm_new,
            data,
        },
        ibm_gltf,
    ))
}

fn triangles_of(mode: Mode, idx: &[u32], what: &str) -> Result<Vec<[u32; 3]>> {
    let mut tris = Vec::new();
    match mode {
        Mode::Triangles => {
            if idx.len() % 3 != 0 {
                return Err(Error::format(format!(
                    "{what}: {} indices is not a multiple of 3",
                    idx.len()
                )));
            }
            tris.extend(idx.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
        }
        // Strip winding alternates so every triangle keeps the first's orientation.
        Mode::TriangleStrip => {
            for i in 2..idx.len() {
                if i % 2 == 0 {
                    tris.push([idx[i - 2], idx[i - 1], idx[i]]);
                } else {
                    tris.push([idx[i - 1], idx[i - 2], idx[i]]);
                }
            }
        }
        Mode::TriangleFan => {
            for i in 2..idx.len() {
                tris.push([idx[0], idx[i - 1], idx[i]]);
            }
        }
        _ => {}
    }
    Ok(tris)
}

/// What the node's mesh contributes before conversion.
struct RawMesh {
    data: MeshData,
    /// Joints (old skin indices) per vertex when the primitive had JOINTS_0.
    skin_joints: Vec<[u32; 4]>,
    skin_weights: Vec<[f32; 4]>,
    spans: Vec<PrimitiveSpan>,
}

/// A POINTS primitive's positions (glTF space, node-local) and colours.
type RawPoints = (Vec<Vec3>, Option<Vec<[f32; 4]>>);

fn to_vec3s(v: &[f32]) -> Vec<Vec3> {
    v.chunks_exact(3).map(Vec3::from_slice).collect()
}

fn colors_rgba(v: &[f32], ncomp: usize) -> Vec<[f32; 4]> {
    if ncomp == 3 {
        v.chunks_exact(3).map(|c| [c[0], c[1], c[2], 1.0]).collect()
    } else {
        v.chunks_exact(4)
            .map(|c| [c[0], c[1], c[2], c[3]])
            .collect()
    }
}

fn accessor_components(acc: &::gltf::Accessor) -> usize {
    acc.dimensions().multiplicity()
}

/// Reads the triangle primitives of `mesh` (in glTF space) and its point sets.
fn read_mesh(
    node: &::gltf::Node,
    mesh: &::gltf::Mesh,
    buffers: &[Vec<u8>],
) -> Result<(Option<RawMesh>, Vec<RawPoints>)> {
    let mname = mesh
        .name()
        .or(node.name())
        .map(str::to_owned)
        .unwrap_or_else(|| format!("mesh_{}", mesh.index()));
    let mut data = MeshData {
        name: mname.clone(),
        ..Default::default()
    };
    let mut normals: Vec<Vec3> = Vec::new();
    let mut uvs: Vec<[f32; 2]> = Vec::new();
    let mut colors: Vec<[f32; 4]> = Vec::new();
    let (mut all_normals, mut any_uv, mut any_color, mut any_skin) = (true, false, false, false);
    let mut joints: Vec<[u32; 4]> = Vec::new();
    let mut weights: Vec<[f32; 4]> = Vec::new();
    let mut deltas: Vec<Vec<Vec3>> = Vec::new();
    let mut target_count: Option<usize> = None;
    let mut points = Vec::new();
    let mut tri_prims = 0;
    let mut spans = Vec::new();
    for prim in mesh.primitives() {
        let what = format!("mesh '{mname}' primitive {}", prim.index());
        let pos_acc = prim
            .get(&::gltf::Semantic::Positions)
            .ok_or_else(|| Error::format(format!("{what} has no POSITION attribute")))?;
        let positions = to_vec3s(&read_f32(
            &pos_acc,
            buffers,
            &[3],
            &format!("{what} POSITION"),
        )?);
        let n = positions.len();
        let color_of = |what2: &str| -> Result<Option<Vec<[f32; 4]>>> {
            match prim.get(&::gltf::Semantic::Colors(0)) {
                Some(acc) => {
                    let c = read_f32(&acc, buffers, &[3, 4], what2)?;
                    // glTF COLOR_0 is in [0, 1]; clamp float overshoot from exporters.
                    let c: Vec<[f32; 4]> = colors_rgba(&c, accessor_components(&acc))
                        .into_iter()
                        .map(|c| c.map(|x| x.clamp(0.0, 1.0)))
                        .collect();
                    if c.len() != n {
                        return Err(Error::format(format!(
                            "{what2} has {} entries for {n} vertices",
                            c.len()
                        )));
                    }
                    Ok(Some(c))
                }
                None => Ok(None),
            }
        };
        match prim.mode() {
            Mode::Points => {
                points.push((positions, color_of(&format!("{what} COLOR_0"))?));
                continue;
            }
            Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan => {}
            // Lines carry no surface; Limber has no use for them.
            _ => continue,
        }
        tri_prims += 1;
        let base = data.positions.len() as u32;
        let first_triangle = data.triangles.len();
        let idx: Vec<u32> = match prim.indices() {
            Some(acc) => read_u32(&acc, buffers, 1, &format!("{what} indices"))?,
            None => (0..n as u32).collect(),
        };
        if let Some(bad) = idx.iter().find(|&&i| i as usize >= n) {
            return Err(Error::format(format!(
                "{what}: index {bad} is past its {n} vertices"
            )));
        }
        for t in triangles_of(prim.mode(), &idx, &what)? {
            data.triangles.push([t[0] + base, t[1] + base, t[2] + base]);
        }
        spans.push(PrimitiveSpan {
            primitive: prim.index(),
            first_vertex: base as usize,
            vertex_count: n,
            first_triangle,
            triangle_count: data.triangles.len() - first_triangle,
        });
        let check = |got: usize, attr: &str| -> Result<()> {
            if got != n {
                return Err(Error::format(format!(
                    "{what}: {attr} has {got} entries for {n} vertices"
                )));
            }
            Ok(())
        };
        match prim.get(&::gltf::Semantic::Normals) {
            Some(acc) if all_normals => {
                let v = to_vec3s(&read_f32(&acc, buffers, &[3], &format!("{what} NORMAL"))?);
                check(v.len(), "NORMAL")?;
                normals.extend(v);
            }
            _ => all_normals = false,
        }
        match prim.get(&::gltf::Semantic::TexCoords(0)) {
            Some(acc) => {
                let v = read_f32(&acc, buffers, &[2], &format!("{what} TEXCOORD_0"))?;
                check(v.len() / 2, "TEXCOORD_0")?;
                uvs.resize(data.positions.len(), [0.0, 0.0]);
                uvs.extend(v.chunks_exact(2).map(|c| [c[0], c[1]]));
                any_uv = true;
            }
            None => uvs.resize(data.positions.len() + n, [0.0, 0.0]),
        }
        match color_of(&format!("{what} COLOR_0"))? {
            Some(c) => {
                colors.resize(data.positions.len(), [1.0; 4]);
                colors.extend(c);
                any_color = true;
            }
            None => colors.resize(data.positions.len() + n, [1.0; 4]),
        }
        match (
            prim.get(&::gltf::Semantic::Joints(0)),
            prim.get(&::gltf::Semantic::Weights(0)),
        ) {
            (Some(ja), Some(wa)) => {
                let j = read_u32(&ja, buffers, 4, &format!("{what} JOINTS_0"))?;
                let w = read_f32(&wa, buffers, &[4], &format!("{what} WEIGHTS_0"))?;
                check(j.len() / 4, "JOINTS_0")?;
                check(w.len() / 4, "WEIGHTS_0")?;
                joints.resize(data.positions.len(), [0; 4]);
                weights.resize(data.positions.len(), [0.0; 4]);
                joints.extend(j.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]));
                weights.extend(w.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]));
                any_skin = true;
            }
            _ => {
                joints.resize(data.positions.len() + n, [0; 4]);
                weights.resize(data.positions.len() + n, [0.0; 4]);
            }
        }
        let targets: Vec<_> = prim.morph_targets().collect();
        match target_count {
            None => {
                target_count = Some(targets.len());
                deltas = vec![Vec::new(); targets.len()];
            }
            Some(c) if c != targets.len() => {
                return Err(Error::format(format!(
                    "{what} has {} morph targets but an earlier primitive of the mesh has {c}; glTF requires the same number",
                    targets.len()
                )))
            }
            _ => {}
        }
        for (k, target) in targets.iter().enumerate() {
            let start = data.positions.len();
            deltas[k].resize(start, Vec3::ZERO);
            if let Some(acc) = target.positions() {
                let v = to_vec3s(&read_f32(
                    &acc,
                    buffers,
                    &[3],
                    &format!("{what} morph target {k} POSITION"),
                )?);
                check(v.len(), "a morph target's POSITION")?;
                deltas[k].extend(v);
            } else {
                deltas[k].resize(start + n, Vec3::ZERO);
            }
        }
        data.positions.extend(positions);
    }
    if tri_prims == 0 || data.triangles.is_empty() {
        return Ok((None, points));
    }
    let nv = data.positions.len();
    data.normals = all_normals.then_some(normals);
    data.uvs = any_uv.then(|| {
        uvs.resize(nv, [0.0, 0.0]);
        uvs
    });
    data.colors = any_color.then(|| {
        colors.resize(nv, [1.0; 4]);
        colors
    });
    let names: Vec<String> = mesh
        .extras()
        .as_ref()
        .and_then(|raw| serde_json::from_str::<serde_json::Value>(raw.get()).ok())
        .and_then(|v| v.get("targetNames").cloned())
        .and_then(|v| serde_json::from_value::<Vec<String>>(v).ok())
        .unwrap_or_default();
    for (k, mut d) in deltas.into_iter().enumerate() {
        d.resize(nv, Vec3::ZERO);
        data.morph_targets.push(MorphTarget {
            name: names
                .get(k)
                .cloned()
                .unwrap_or_else(|| format!("target_{k}")),
            position_deltas: d,
        });
    }
    let nt = data.morph_targets.len();
    data.morph_weights = node
        .weights()
        .or_else(|| mesh.weights())
        .map(|w| w.to_vec())
        .unwrap_or_default();
    data.morph_weights.resize(nt, 0.0);
    if data.morph_weights.iter().any(|w| !w.is_finite()) {
        return Err(Error::format(format!(
            "mesh '{mname}': default morph weights are not finite"
        )));
    }
    let (skin_joints, skin_weights) = if any_skin {
        (joints, weights)
    } else {
        (Vec::new(), Vec::new())
    };
    Ok((
        Some(RawMesh {
            data,
            skin_joints,
            skin_weights,
            spans,
        }),
        points,
    ))
}

/// Applies `m` (glTF space) to a raw mesh's geometry, then converts it to
/// Blender space.
fn convert_geometry(data: &mut MeshData, m: Mat4) {
    let linear = Mat3::from_mat4(m);
    let normal_matrix = linear.inverse().transpose();
    for p in &mut data.positions {
        *p = vec_from_gltf(m.transform_point3(*p));
    }
    if let Some(ns) = &mut data.normals {
        for nrm in ns.iter_mut() {
            let v = normal_matrix * *nrm;
            let len = v.length();
            *nrm = vec_from_gltf(if len > 0.0 && len.is_finite() {
                v / len
            } else {
                *nrm
            });
        }
    }
    for t in &mut data.morph_targets {
        for d in &mut t.position_deltas {
            *d = vec_from_gltf(linear * *d);
        }
    }
}

/// Renormalises skin weights to sum to one (zero rows stay zero) and maps
/// old skin joint indices to Limber's order.
fn skin_binding(raw: &RawMesh, skel: usize, build: &SkelBuild) -> Result<SkinBinding> {
    let count = build.new_from_old.len();
    let mut binding = SkinBinding {
        skeleton: skel,
        joints: Vec::new(),
        weights: Vec::new(),
    };
    for (v, (js, ws)) in raw.skin_joints.iter().zip(&raw.skin_weights).enumerate() {
        let sum: f64 = ws.iter().map(|&w| w.max(0.0) as f64).sum();
        let mut jo = [0u16; 4];
        let mut wo = [0f32; 4];
        for k in 0..4 {
            let w = ws[k].max(0.0);
            if w > 0.0 {
                let j = js[k] as usize;
                if j >= count {
                    return Err(Error::format(format!(
                        "mesh '{}': vertex {v} is bound to joint {j} but its skin has {count} joints",
                        raw.data.name
                    )));
                }
                jo[k] = build.new_from_old[j] as u16;
                wo[k] = (w as f64 / sum) as f32;
            }
        }
        binding.joints.push(jo);
        binding.weights.push(wo);
    }
    Ok(binding)
}

/// Samples a keyed track of `dim`-component values at `t`.
fn sample(
    times: &[f32],
    values: &[f32],
    dim: usize,
    interp: Interpolation,
    rotation: bool,
    t: f32,
) -> Vec<f32> {
    let n = times.len();
    // For CUBICSPLINE, key k's value sits at [3k+1] (in-tangent, value, out-tangent).
    let val = |k: usize| -> &[f32] {
        let e = if interp == Interpolation::CubicSpline {
            3 * k + 1
        } else {
            k
        };
        &values[e * dim..(e + 1) * dim]
    };
    if t <= times[0] || n == 1 {
        return val(0).to_vec();
    }
    if t >= times[n - 1] {
        return val(n - 1).to_vec();
    }
    let k = times.partition_point(|&x| x <= t) - 1;
    let (t0, t1) = (times[k], times[k + 1]);
    let td = t1 - t0;
    let s = if td > 0.0 { (t - t0) / td } else { 0.0 };
    match interp {
        Interpolation::Step => val(k).to_vec(),
        Interpolation::Linear => {
            if rotation {
                let a = Quat::from_slice(val(k)).normalize();
                let b = Quat::from_slice(val(k + 1)).normalize();
                a.slerp(b, s).normalize().to_array().to_vec()
            } else {
                val(k)
                    .iter()
                    .zip(val(k + 1))
                    .map(|(a, b)| a + (b - a) * s)
                    .collect()
            }
        }
        Interpolation::CubicSpline => {
            // glTF 2.0 Appendix C: Hermite spline with tangents scaled by td.
            let (s2, s3) = (s * s, s * s * s);
            let h00 = 2.0 * s3 - 3.0 * s2 + 1.0;
            let h10 = s3 - 2.0 * s2 + s;
            let h01 = -2.0 * s3 + 3.0 * s2;
            let h11 = s3 - s2;
            let out_tan = &values[(3 * k + 2) * dim..(3 * k + 3) * dim];
            let in_tan = &values[(3 * (k + 1)) * dim..(3 * (k + 1) + 1) * dim];
            let mut r: Vec<f32> = (0..dim)
                .map(|c| {
                    h00 * val(k)[c]
                        + h10 * td * out_tan[c]
                        + h01 * val(k + 1)[c]
                        + h11 * td * in_tan[c]
                })
                .collect();
            if rotation {
                let q = Quat::from_slice(&r).normalize();
                r = q.to_array().to_vec();
            }
            r
        }
    }
}

struct Track {
    node: usize,
    property: Property,
    times: Vec<f32>,
    values: Vec<f32>,
    dim: usize,
    interp: Interpolation,
}

fn read_track(
    ch: &::gltf::animation::Channel,
    buffers: &[Vec<u8>],
    what: &str,
    morph_counts: &HashMap<usize, usize>,
) -> Result<Option<Track>> {
    let node = ch.target().node().index();
    let property = ch.target().property();
    let sampler = ch.sampler();
    let times = read_f32(
        &sampler.input(),
        buffers,
        &[1],
        &format!("{what} key times"),
    )?;
    if times.is_empty() {
        return Err(Error::format(format!("{what} has no key times")));
    }
    if times.windows(2).any(|w| w[1] < w[0]) {
        return Err(Error::format(format!("{what}: key times decrease")));
    }
    let dim = match property {
        Property::Translation | Property::Scale => 3,
        Property::Rotation => 4,
        Property::MorphTargetWeights => match morph_counts.get(&node) {
            Some(&c) if c > 0 => c,
            _ => return Ok(None),
        },
    };
    let values = read_f32(
        &sampler.output(),
        buffers,
        &[1, 3, 4],
        &format!("{what} values"),
    )?;
    let interp = sampler.interpolation();
    let per_key = if interp == Interpolation::CubicSpline {
        3
    } else {
        1
    };
    if values.len() < times.len() * per_key * dim {
        return Err(Error::format(format!(
            "{what}: {} values for {} keys of {dim} components ({interp:?})",
            values.len(),
            times.len()
        )));
    }
    Ok(Some(Track {
        node,
        property,
        times,
        values,
        dim,
        interp,
    }))
}

/// Counts panics of the third-party parser turned into errors; the fuzz test
/// checks it stays zero, so every known failure mode is handled explicitly.
#[cfg(test)]
pub(crate) static PANICS_CAUGHT: std::sync::atomic::AtomicUsize =
    std::sync::atomic::AtomicUsize::new(0);

/// Parses a glTF or GLB document and converts it to a Blender-space scene.
///
/// Backstop: the `gltf` crate unwraps some of its own parse results, so a
/// hostile file the checks here do not anticipate could still panic inside
/// it. Such a panic is caught and returned as an [`Error::Format`] rather
/// than crossing into the CLI or Python.
/// An [`Error::Input`] naming the extensions a file lists in
/// `extensionsRequired` that Limber does not carry: such a file cannot be
/// read faithfully, so it is refused before gltf-json's validator (which
/// would call it a format error) sees it.
fn refuse_unknown_required_extensions(json: &serde_json::Value) -> Result<()> {
    let Some(required) = json
        .get("extensionsRequired")
        .and_then(serde_json::Value::as_array)
    else {
        return Ok(());
    };
    let unknown: Vec<&str> = required
        .iter()
        .filter_map(serde_json::Value::as_str)
        .filter(|e| !super::gltf_edit::KNOWN_EXTENSIONS.contains(e))
        .collect();
    if unknown.is_empty() {
        Ok(())
    } else {
        Err(Error::input(format!(
            "the file requires the glTF extension(s) {unknown:?}, which Limber does not support"
        )))
    }
}

pub(crate) fn read(bytes: &[u8], resolver: &Resolver) -> Result<Parsed> {
    match std::panic::catch_unwind(|| read_unguarded(bytes, resolver)) {
        Ok(result) => result,
        Err(_) => {
            #[cfg(test)]
            PANICS_CAUGHT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            Err(Error::format(
                "malformed glTF: the parser rejected inconsistent data in the file",
            ))
        }
    }
}

/// Where each part of a [`Scene`] came from in the file, for writers that
/// edit the file instead of rebuilding it (`io::gltf_edit`).
#[derive(Debug, Clone, Default)]
pub(crate) struct Origins {
    /// Per scene mesh: the node and glTF mesh, and each merged primitive's
    /// vertex and triangle range.
    pub meshes: Vec<MeshOrigin>,
    /// Per scene skeleton: the glTF skins merged into it and the joint node
    /// of each Limber joint.
    pub skeletons: Vec<SkeletonOrigin>,
    /// Per scene clip: the glTF animations merged into it.
    pub clips: Vec<Vec<usize>>,
}

#[derive(Debug, Clone)]
pub(crate) struct MeshOrigin {
    pub node: usize,
    pub mesh: usize,
    /// glTF-space map from the scene mesh's (converted) positions back to
    /// the file's: the identity except for rigid parts, whose vertices the
    /// reader re-expressed for the joint they hang under.
    pub file_from_scene: Mat4,
    pub primitives: Vec<PrimitiveSpan>,
}

/// One triangle primitive's share of a merged [`MeshData`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct PrimitiveSpan {
    pub primitive: usize,
    pub first_vertex: usize,
    pub vertex_count: usize,
    pub first_triangle: usize,
    pub triangle_count: usize,
}

#[derive(Debug, Clone)]
pub(crate) struct SkeletonOrigin {
    pub skins: Vec<usize>,
    pub joint_nodes: Vec<usize>,
    /// `limber_parent_from_node_parent` per joint (Blender space), as the
    /// reader applied it to rest and animated transforms.
    pub offsets: Vec<Option<(Vec3, Quat, Vec3)>>,
}

/// A read file: the scene, the file's own JSON and buffers, and where the
/// scene's parts came from.
pub(crate) struct Parsed {
    pub scene: Scene,
    pub json: serde_json::Value,
    pub buffers: Vec<Vec<u8>>,
    pub origins: Origins,
}

/// The file's JSON text: the GLB's JSON chunk, or the whole `.gltf`.
fn json_text(bytes: &[u8]) -> Result<std::borrow::Cow<'_, [u8]>> {
    if bytes.starts_with(b"glTF") {
        let glb = ::gltf::Glb::from_slice(bytes).map_err(gltf_error)?;
        Ok(glb.json)
    } else {
        Ok(std::borrow::Cow::Borrowed(bytes))
    }
}

/// Each buffer's bytes: the GLB's BIN chunk or what its URI names (through
/// `resolver`, which keeps reads inside the asset), at least as long as the
/// buffer declares (checked before any accessor reads it).
fn load_buffers(
    doc: &::gltf::Document,
    blob: Option<Vec<u8>>,
    resolver: &Resolver,
) -> Result<Vec<Vec<u8>>> {
    let mut blob = blob;
    let mut out = Vec::with_capacity(doc.buffers().len());
    for buffer in doc.buffers() {
        let what = format!("buffer {}", buffer.index());
        let data = match buffer.source() {
            ::gltf::buffer::Source::Bin => blob.take().ok_or_else(|| {
                Error::format(format!(
                    "{what} refers to the GLB's binary chunk, which is missing"
                ))
            })?,
            ::gltf::buffer::Source::Uri(uri) => resolver.load(uri, &what)?,
        };
        if data.len() < buffer.length() {
            return Err(Error::format(format!(
                "{what} declares {} bytes but holds only {}; the file is truncated or corrupt",
                buffer.length(),
                data.len()
            )));
        }
        out.push(data);
    }
    Ok(out)
}

fn read_unguarded(bytes: &[u8], resolver: &Resolver) -> Result<Parsed> {
    if bytes.is_empty() {
        return Err(Error::format(
            "empty file: expected glTF 2.0 (.glb or .gltf)",
        ));
    }
    let gltf = ::gltf::Gltf::from_slice_without_validation(bytes).map_err(gltf_error)?;
    let ::gltf::Gltf { document, blob } = gltf;
    let json: serde_json::Value = serde_json::from_slice(&json_text(bytes)?)
        .map_err(|e| Error::format(format!("not a valid glTF 2.0 file: {e}")))?;
    refuse_unknown_required_extensions(&json)?;
    let root = document.into_json();
    // gltf-json's validator indexes `accessors` with a primitive's POSITION
    // index unchecked (a panic on corrupt files), so check that first.
    for (mi, mesh) in root.meshes.iter().enumerate() {
        for (pi, prim) in mesh.primitives.iter().enumerate() {
            for (semantic, index) in &prim.attributes {
                if index.value() >= root.accessors.len() {
                    return Err(Error::format(format!(
                        "not a valid glTF 2.0 file: mesh {mi} primitive {pi} attribute {semantic:?} references accessor {} but there are {}",
                        index.value(),
                        root.accessors.len()
                    )));
                }
            }
        }
    }
    // Its validator also lets an unknown animation path through, on which
    // `Target::property` would panic.
    for (ai, anim) in root.animations.iter().enumerate() {
        for (ci, ch) in anim.channels.iter().enumerate() {
            if matches!(ch.target.path, ::gltf::json::validation::Checked::Invalid) {
                return Err(Error::format(format!(
                    "not a valid glTF 2.0 file: animation {ai} channel {ci} targets an unknown property path"
                )));
            }
        }
    }
    let doc = ::gltf::Document::from_json(root).map_err(gltf_error)?;
    let buffers = load_buffers(&doc, blob, resolver)?;
    let mut origins = Origins::default();
    let nodes = build_nodes(&doc)?;

    // Skins -> skeletons, merging skins with identical joints and bind matrices.
    let mut skel_builds: Vec<SkelBuild> = Vec::new();
    let mut skel_keys: Vec<(Vec<usize>, Vec<[f32; 16]>)> = Vec::new();
    let mut skel_of_skin: Vec<usize> = Vec::new();
    for skin in doc.skins() {
        let (build, ibm) = build_skeleton(&skin, &nodes, &buffers)?;
        let key = (
            skin.joints().map(|j| j.index()).collect::<Vec<_>>(),
            ibm.iter().map(|m| m.to_cols_array()).collect(),
        );
        match skel_keys.iter().position(|k| *k == key) {
            Some(s) => {
                skel_of_skin.push(s);
                origins.skeletons[s].skins.push(skin.index());
            }
            None => {
                skel_of_skin.push(skel_builds.len());
                skel_keys.push(key);
                origins.skeletons.push(SkeletonOrigin {
                    skins: vec![skin.index()],
                    joint_nodes: build.nodes.clone(),
                    offsets: build.offsets.clone(),
                });
                skel_builds.push(build);
            }
        }
    }
    // Node -> (skeleton, Limber joint index), first skeleton wins for rigid parts.
    let mut joint_of_node: HashMap<usize, Vec<(usize, usize)>> = HashMap::new();
    for (s, b) in skel_builds.iter().enumerate() {
        for (j, &n) in b.nodes.iter().enumerate() {
            joint_of_node.entry(n).or_default().push((s, j));
        }
    }

    let mut scene = Scene::default();
    let mut mesh_of_node: HashMap<usize, usize> = HashMap::new();
    let mut raw_points: Vec<(usize, RawPoints)> = Vec::new();
    for node in doc.nodes() {
        let Some(mesh) = node.mesh() else { continue };
        let (raw, points) = read_mesh(&node, &mesh, &buffers)?;
        for pc in points {
            raw_points.push((node.index(), pc));
        }
        let Some(mut raw) = raw else { continue };
        let ni = node.index();
        let rigid_joint = {
            let mut p = nodes.parent[ni];
            let mut found = None;
            while let Some(pn) = p {
                if let Some(list) = joint_of_node.get(&pn) {
                    found = list.first().copied();
                    break;
                }
                p = nodes.parent[pn];
            }
            found
        };
        let mut file_from_scene = Mat4::IDENTITY;
        match (node.skin(), rigid_joint) {
            (Some(skin), _) => {
                // glTF ignores a skinned mesh node's transform: vertices are
                // already where the bind matrices expect them.
                let s = skel_of_skin[skin.index()];
                convert_geometry(&mut raw.data, Mat4::IDENTITY);
                if raw.skin_joints.is_empty() {
                    return Err(Error::format(format!(
                        "mesh '{}' is skinned but has no JOINTS_0/WEIGHTS_0",
                        raw.data.name
                    )));
                }
                raw.data.skin = Some(skin_binding(&raw, s, &skel_builds[s])?);
                raw.data.world_from_mesh = Mat4::IDENTITY;
            }
            (None, Some((s, j))) => {
                // Rigid part under joint j: p' = ibm^-1 * world_joint^-1 * world_mesh * p
                // makes world_joint * ibm * p' reproduce the node hierarchy.
                let ibm = skel_builds[s].ibm_gltf[j];
                let m = ibm.inverse()
                    * nodes.world[skel_builds[s].nodes[j]].inverse()
                    * nodes.world[ni];
                convert_geometry(&mut raw.data, m);
                file_from_scene = m.inverse();
                let nv = raw.data.positions.len();
                raw.data.skin = Some(SkinBinding {
                    skeleton: s,
                    joints: vec![[j as u16, 0, 0, 0]; nv],
                    weights: vec![[1.0, 0.0, 0.0, 0.0]; nv],
                });
                raw.data.world_from_mesh = Mat4::IDENTITY;
            }
            (None, None) => {
                convert_geometry(&mut raw.data, Mat4::IDENTITY);
                raw.data.world_from_mesh = mat_from_gltf(nodes.world[ni]);
            }
        }
        mesh_of_node.insert(ni, scene.meshes.len());
        origins.meshes.push(MeshOrigin {
            node: ni,
            mesh: mesh.index(),
            file_from_scene,
            primitives: raw.spans,
        });
        scene.meshes.push(raw.data);
    }
    for (node, (positions, colors)) in raw_points {
        let world = nodes.world[node];
        let mut parent_mesh = None;
        let mut p = Some(node);
        while let Some(pn) = p {
            if let Some(&m) = mesh_of_node.get(&pn) {
                parent_mesh = Some(m);
                break;
            }
            p = nodes.parent[pn];
        }
        scene.point_sets.push(PointSet {
            name: nodes.names[node].clone(),
            positions: positions
                .into_iter()
                .map(|q| vec_from_gltf(world.transform_point3(q)))
                .collect(),
            colors,
            parent_mesh,
        });
    }

    // Animations -> clips.
    let morph_counts: HashMap<usize, usize> = mesh_of_node
        .iter()
        .map(|(&n, &m)| (n, scene.meshes[m].morph_targets.len()))
        .collect();
    let mut groups: Vec<(String, Vec<Track>, Vec<usize>)> = Vec::new();
    let mut last_unnamed = false;
    for anim in doc.animations() {
        let what = format!("animation {}", anim.index());
        let mut tracks = Vec::new();
        for ch in anim.channels() {
            if let Some(t) = read_track(
                &ch,
                &buffers,
                &format!("{what} channel {}", ch.index()),
                &morph_counts,
            )? {
                tracks.push(t);
            }
        }
        let named = anim.name().is_some();
        let merge = !named
            && last_unnamed
            && groups.last().is_some_and(|(_, g, _)| {
                tracks.iter().all(|t| {
                    !g.iter()
                        .any(|u| u.node == t.node && u.property == t.property)
                })
            });
        match groups.last_mut() {
            Some((_, g, anims)) if merge => {
                g.extend(tracks);
                anims.push(anim.index());
            }
            _ => groups.push((
                anim.name().map(str::to_owned).unwrap_or_default(),
                tracks,
                vec![anim.index()],
            )),
        }
        last_unnamed = !named;
    }
    let unnamed_total = groups.iter().filter(|(n, _, _)| n.is_empty()).count();
    let mut unnamed_seen = 0;
    for (name, tracks, anims) in groups {
        let name = if name.is_empty() {
            unnamed_seen += 1;
            if unnamed_total == 1 {
                "Animation".to_owned()
            } else {
                format!("Animation_{unnamed_seen}")
            }
        } else {
            name
        };
        let mut times: Vec<f32> = tracks
            .iter()
            .flat_map(|t| t.times.iter().copied())
            .collect();
        times.sort_by(f32::total_cmp);
        times.dedup_by(|a, b| (*a - *b).abs() <= 1e-6);
        let mut clip = Clip {
            name,
            times,
            channels: Vec::new(),
        };
        for t in &tracks {
            let rotation = t.property == Property::Rotation;
            let samples: Vec<Vec<f32>> = clip
                .times
                .iter()
                .map(|&x| sample(&t.times, &t.values, t.dim, t.interp, rotation, x))
                .collect();
            if t.property == Property::MorphTargetWeights {
                if let Some(&m) = mesh_of_node.get(&t.node) {
                    clip.channels.push(Channel::MorphWeights {
                        mesh: m,
                        values: samples,
                    });
                }
                continue;
            }
            for &(s, j) in joint_of_node
                .get(&t.node)
                .map(|v| v.as_slice())
                .unwrap_or(&[])
            {
                let off = skel_builds[s].offsets[j];
                let ch = match t.property {
                    Property::Translation => Channel::Translation {
                        skeleton: s,
                        joint: j,
                        values: samples
                            .iter()
                            .map(|v| {
                                let p = vec_from_gltf(Vec3::from_slice(v));
                                match off {
                                    Some((ot, or, os)) => ot + or * (os * p),
                                    None => p,
                                }
                            })
                            .collect(),
                    },
                    Property::Rotation => Channel::Rotation {
                        skeleton: s,
                        joint: j,
                        values: samples
                            .iter()
                            .map(|v| {
                                let q = quat_from_gltf(Quat::from_slice(v)).normalize();
                                match off {
                                    Some((_, or, _)) => (or * q).normalize(),
                                    None => q,
                                }
                            })
                            .collect(),
                    },
                    Property::Scale => Channel::Scale {
                        skeleton: s,
                        joint: j,
                        values: samples
                            .iter()
                            .map(|v| {
                                let sc = scale_axes_swap(Vec3::from_slice(v));
                                match off {
                                    Some((_, _, os)) => os * sc,
                                    None => sc,
                                }
                            })
                            .collect(),
                    },
                    Property::MorphTargetWeights => continue,
                };
                clip.channels.push(ch);
            }
        }
        if !clip.channels.is_empty() {
            scene.clips.push(clip);
            origins.clips.push(anims);
        }
    }
    scene.skeletons = skel_builds.into_iter().map(|b| b.data).collect();
    scene
        .validate()
        .map_err(|e| Error::format(format!("the file's content is inconsistent: {e}")))?;
    Ok(Parsed {
        scene,
        json,
        buffers,
        origins,
    })
}

/// Test access to the track sampler (non-rotation tracks).
#[cfg(test)]
pub(crate) fn sample_for_test(
    times: &[f32],
    values: &[f32],
    dim: usize,
    interp: Interpolation,
    t: f32,
) -> Vec<f32> {
    sample(times, values, dim, interp, false, t)
}
