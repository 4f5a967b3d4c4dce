//! glTF in and out of the animate-from-video pipeline (the CLI's
//! `limber animate`).
//!
//! In: [`rig_from_source`] takes every mesh skinned to the file's first
//! skinned skeleton (a character split into several meshes, as real assets
//! are) and merges them into one [`TriMesh`], vertices concatenated in
//! scene-mesh order so that [`MeshPart`]s split the result back, with the
//! skeleton, top-4 weights and per-vertex linear colours.
//!
//! # Object space
//! The pipeline's object space is the glTF scene's world at rest, in
//! Blender axes (Z up, metres, io's conversion): where the file shows the
//! skinned vertices when nothing animates them (default morph weights
//! applied, every joint at its node's rest transform). Bone `j`'s
//! `armature_from_bone_rest` is joint `j`'s world transform at rest, so
//! skinning the rest mesh at rest is the identity. For the usual file,
//! whose joints rest at the bind pose, that transform is
//! `inverse(inverse_bind_matrix_j)` and the rest vertices are the file's
//! own (bind space). A file whose rest pose is not its bind pose is taken
//! at its rest pose: that is also where [`Edit::bind_meshes`] puts the
//! vertices of the output, whose new skin binds them there.
//!
//! Out: [`write_output`] writes the source file back (its nodes, meshes,
//! primitives, vertex counts and order, materials; see `io::gltf_edit`)
//! with a new skin of the same joint names and hierarchy, and one clip,
//! [`CLIP_NAME`], with frame `k` at time `k / fps`: every joint's
//! translation and rotation (the FK of [`crate::skel::fk`]: `L_i = [Q_i R_i
//! | t_i]`, roots `T0 ∘ A_i R_i`, SFG Eq. 8's factored root), plus, unless
//! every delta is zero, the per-frame correction as one morph target per
//! frame (morph then skin, as glTF orders them) with weight 1 at its frame
//! and 0 at the others.

use std::collections::HashMap;

use glam::{Mat4, Quat, Vec3};
use serde_json::Value;

use super::shape_flow::GuidanceMeshes;
use super::Output;
use crate::error::{Error, Result};
use crate::io::gltf::{self, ReadOptions};
use crate::io::gltf_edit::{Binding, Source};
use crate::io::images::{decode_image, list_numbered, LinearImage};
pub use crate::io::scene::MeshPart;
use crate::io::scene::{Channel, Clip, MorphTarget, Scene, SkeletonData, Trs};
use crate::mesh::TriMesh;
use crate::pipeline::rig_from_motion::gltf_io::sample_frame;
use crate::skel::{Skeleton, SparseWeights};

/// Name of the animation [`write_output`] adds.
pub const CLIP_NAME: &str = "animate_from_video";

/// Colour of a vertex whose primitive has neither a material nor
/// `COLOR_0` (Blender's default material grey).
pub const DEFAULT_GREY: f32 = 0.8;

/// Scene meshes merged into one rest mesh (vertices concatenated in
/// scene-mesh order), with their colours and parts.
struct Merged {
    positions: Vec<glam::Vec3>,
    triangles: Vec<[u32; 3]>,
    colours: Vec<[f32; 3]>,
    parts: Vec<MeshPart>,
    images: ImageCache,
}

impl Merged {
    fn new() -> Self {
        Self {
            positions: Vec::new(),
            triangles: Vec::new(),
            colours: Vec::new(),
            parts: Vec::new(),
            images: ImageCache::default(),
        }
    }

    /// Appends scene mesh `m` at rest (it must have faces); returns its
    /// vertex count.
    fn push(&mut self, source: &Source, m: usize, warnings: &mut Vec<String>) -> Result<usize> {
        let scene = source.scene();
        let mesh = &scene.meshes[m];
        if mesh.triangles.is_empty() {
            return Err(Error::input(format!(
                "mesh {:?} has no faces (triangles); animating from video needs a surface",
                mesh.name
            )));
        }
        let base = self.positions.len();
        let rest = sample_frame(scene, m, &Clip::default(), 0)?;
        let nv = rest.len();
        self.positions.extend(rest);
        self.triangles
            .extend(mesh.triangles.iter().map(|t| t.map(|i| i + base as u32)));
        self.colours
            .extend(mesh_colours(source, m, &mut self.images, warnings)?);
        self.parts.push(MeshPart {
            mesh: m,
            name: mesh.name.clone(),
            first_vertex: base,
            vertex_count: nv,
        });
        Ok(nv)
    }
}

/// A file's meshes without a rig, for rigging from the video
/// ([`super::discover_rig`]) before animating: every mesh with faces,
/// merged as [`rig_from_source`] merges skinned ones.
#[derive(Debug, Clone)]
pub struct Unrigged {
    pub mesh: TriMesh,
    pub colours: Vec<[f32; 3]>,
    pub parts: Vec<MeshPart>,
    pub warnings: Vec<String>,
    /// The index the added skeleton will have in the written file.
    skeleton_index: usize,
}

impl Unrigged {
    /// The [`FileRig`] of these meshes under a discovered rig (its
    /// skeleton and weights in the same object space), named `name`.
    pub fn with_rig(self, skeleton: Skeleton, weights: SparseWeights<f32>, name: &str) -> FileRig {
        FileRig {
            mesh: self.mesh,
            skeleton,
            weights,
            colours: self.colours,
            parts: self.parts,
            skeleton_index: self.skeleton_index,
            skeleton_name: name.to_string(),
            warnings: self.warnings,
        }
    }
}

/// Whether the file has a skinned mesh (then [`rig_from_source`] reads
/// it; else [`unrigged_from_source`]).
pub fn has_skin(source: &Source) -> bool {
    source.scene().meshes.iter().any(|m| m.skin.is_some())
        || source
            .json()
            .get("nodes")
            .and_then(Value::as_array)
            .is_some_and(|nodes| nodes.iter().any(|n| n.get("skin").is_some()))
}

/// Every mesh of a file without a skin, merged at rest with its colours
/// (see [`rig_from_source`] for the colours and the space).
///
/// Errors ([`Error::Input`]): a file with a skin (read it with
/// [`rig_from_source`]), no mesh with faces.
pub fn unrigged_from_source(source: &Source) -> Result<Unrigged> {
    if has_skin(source) {
        return Err(Error::input(
            "the file has a skin; its own rig is used (rig_from_source)",
        ));
    }
    let scene = source.scene();
    let mut warnings = Vec::new();
    let mut merged = Merged::new();
    for (m, mesh) in scene.meshes.iter().enumerate() {
        if mesh.triangles.is_empty() {
            warnings.push(format!("mesh {:?} has no faces and is left out", mesh.name));
            continue;
        }
        merged.push(source, m, &mut warnings)?;
    }
    if merged.parts.is_empty() {
        return Err(Error::input(
            "the file has no mesh with faces (triangles); animating from video needs a surface",
        ));
    }
    Ok(Unrigged {
        mesh: TriMesh::new(merged.positions, merged.triangles)?,
        colours: merged.colours,
        parts: merged.parts,
        warnings,
        skeleton_index: scene.skeletons.len(),
    })
}

/// The pipeline's rig inputs read from a file, and how to write back.
#[derive(Debug, Clone)]
pub struct FileRig {
    /// The merged rest mesh in object space (see the module docs).
    pub mesh: TriMesh,
    pub skeleton: Skeleton,
    /// Top-4 weights from `JOINTS_0` / `WEIGHTS_0`, rows summing to one.
    pub weights: SparseWeights<f32>,
    /// Linear RGB per vertex ([`rig_from_source`] says how).
    pub colours: Vec<[f32; 3]>,
    /// The merged meshes, in merge order.
    pub parts: Vec<MeshPart>,
    /// Index into the source's [`Scene::skeletons`].
    pub skeleton_index: usize,
    pub skeleton_name: String,
    /// Notes for the user (meshes left still, textures not read).
    pub warnings: Vec<String>,
}

/// Reads the rig inputs of the pipeline from a file (see the module docs
/// for the space). Colours are what glTF's metallic-roughness model gives
/// as base colour: `baseColorFactor × baseColorTexture(uv) × COLOR_0`, each
/// factor where the primitive has it (the texture sampled bilinearly at the
/// vertex's `TEXCOORD_n` with the texture's sampler wrap modes and
/// `KHR_texture_transform`; decoded from sRGB); a primitive with neither a
/// material nor `COLOR_0` is [`DEFAULT_GREY`]. A texture that cannot be
/// decoded falls back to the factor, with a warning.
///
/// Errors ([`Error::Input`]): no skinned mesh, a skin of several joints
/// none of which is another's child, a merged mesh with no faces, a
/// skinned vertex without weight.
pub fn rig_from_source(source: &Source) -> Result<FileRig> {
    let scene = source.scene();
    let Some(skeleton_index) = scene
        .meshes
        .iter()
        .find_map(|m| m.skin.as_ref().map(|s| s.skeleton))
    else {
        return Err(no_skinned_mesh(source));
    };
    let sk = scene.skeletons.get(skeleton_index).ok_or_else(|| {
        Error::format(format!(
            "a mesh is skinned to skeleton {skeleton_index}, which the file does not have"
        ))
    })?;
    let nb = sk.joint_names.len();
    if nb > 1 && sk.parents.iter().all(Option::is_none) {
        return Err(Error::input(format!(
            "the skin {:?} has {nb} joints but none is the child of another: animating from video poses bones down a hierarchy; parent the joints (or run `limber rig` to give the mesh a rig)",
            sk.name
        )));
    }
    let armature_from_bone_rest = rest_world(sk);
    let skeleton = Skeleton::new(
        sk.joint_names.clone(),
        sk.parents.clone(),
        armature_from_bone_rest,
    )?;
    let mut warnings = Vec::new();
    let mut merged = Merged::new();
    let mut indices = Vec::new();
    let mut values = Vec::new();
    for (m, mesh) in scene.meshes.iter().enumerate() {
        let Some(skin) = mesh.skin.as_ref().filter(|s| s.skeleton == skeleton_index) else {
            warnings.push(format!(
                "mesh {:?} is not skinned to the skin {:?} and stays still",
                mesh.name, sk.name
            ));
            continue;
        };
        let nv = merged.push(source, m, &mut warnings)?;
        if skin.joints.len() != nv || skin.weights.len() != nv {
            return Err(Error::format(format!(
                "mesh {:?}: {} joints and {} weights for {nv} vertices",
                mesh.name,
                skin.joints.len(),
                skin.weights.len()
            )));
        }
        for (v, (js, ws)) in skin.joints.iter().zip(&skin.weights).enumerate() {
            if !(ws.iter().all(|w| w.is_finite() && *w >= 0.0) && ws.iter().sum::<f32>() > 0.0) {
                return Err(Error::input(format!(
                    "mesh {:?}: vertex {v} has skin weights {ws:?}; bind every vertex to at least one joint (weights finite, non-negative, not all zero)",
                    mesh.name
                )));
            }
            for (j, w) in js.iter().zip(ws) {
                let j = if *w > 0.0 { *j as usize } else { 0 };
                if j >= nb {
                    return Err(Error::input(format!(
                        "mesh {:?}: vertex {v} is bound to joint {j} but the skin has {nb} joints",
                        mesh.name
                    )));
                }
                indices.push(j as u32);
                values.push(if *w > 0.0 { *w } else { 0.0 });
            }
        }
    }
    let mesh = TriMesh::new(merged.positions, merged.triangles)?;
    let weights = SparseWeights::new(4, nb, indices, values)?.normalised();
    Ok(FileRig {
        mesh,
        skeleton,
        weights,
        colours: merged.colours,
        parts: merged.parts,
        skeleton_index,
        skeleton_name: sk.name.clone(),
        warnings,
    })
}

/// The error for a file without a skinned mesh, naming skinned nodes
/// whose meshes have no faces (the scene leaves those out).
fn no_skinned_mesh(source: &Source) -> Error {
    let faceless = source
        .json()
        .get("nodes")
        .and_then(Value::as_array)
        .into_iter()
        .flatten()
        .enumerate()
        .find(|(_, n)| n.get("skin").is_some() && n.get("mesh").is_some());
    match faceless {
        Some((i, n)) => Error::input(format!(
            "the skinned mesh of node {i} ({}) has no faces (triangles); animating from video needs a surface",
            n.get("name").and_then(Value::as_str).unwrap_or("unnamed")
        )),
        None => Error::input(
            "the file has no skinned mesh: animating from video needs a rigged character; run `limber rig` first to give it a skin",
        ),
    }
}

/// Every joint's world transform at rest (Blender space): the chain of
/// rest transforms.
fn rest_world(sk: &SkeletonData) -> Vec<Mat4> {
    let mut world: Vec<Mat4> = Vec::with_capacity(sk.rest_local.len());
    for (j, t) in sk.rest_local.iter().enumerate() {
        let l = t.matrix();
        let w = match sk.parents[j] {
            Some(p) if p < j => world[p] * l,
            _ => l,
        };
        world.push(w);
    }
    world
}

/// Decoded images by index (`None`: not decodable, warned once).
#[derive(Default)]
struct ImageCache {
    images: HashMap<usize, Option<LinearImage>>,
}

impl ImageCache {
    fn get(
        &mut self,
        source: &Source,
        image: usize,
        warnings: &mut Vec<String>,
    ) -> Option<&LinearImage> {
        self.images
            .entry(image)
            .or_insert_with(|| {
                match source
                    .image_bytes(image)
                    .and_then(|b| decode_image(b, &format!("image {image}")))
                {
                    Ok(img) => Some(img),
                    Err(e) => {
                        warnings.push(format!(
                            "the base-colour texture (image {image}) cannot be read ({e}); its material's flat colour is used"
                        ));
                        None
                    }
                }
            })
            .as_ref()
    }
}

/// glTF sampler wrap modes.
const CLAMP_TO_EDGE: u64 = 33071;
const MIRRORED_REPEAT: u64 = 33648;

/// A texture coordinate on one axis of `n` texels wrapped to a texel index.
fn wrap(i: i64, n: usize, mode: u64) -> usize {
    let n = n as i64;
    let k = match mode {
        CLAMP_TO_EDGE => i.clamp(0, n - 1),
        MIRRORED_REPEAT => {
            let period = 2 * n;
            let m = i.rem_euclid(period);
            if m < n {
                m
            } else {
                period - 1 - m
            }
        }
        _ => i.rem_euclid(n),
    };
    k as usize
}

/// Bilinear sample of linear RGB at glTF uv (v down, texel centres at
/// `(i + 0.5) / n`).
fn sample_bilinear(img: &LinearImage, uv: [f32; 2], wrap_s: u64, wrap_t: u64) -> [f32; 3] {
    let (w, h) = (img.width as usize, img.height as usize);
    // Bounded so that the texel arithmetic below cannot overflow on a
    // file's extreme (or infinite) uv: past 1e12 texels a repeat pattern
    // has no precision left and a clamp is at its edge either way.
    let x = (uv[0] as f64 * w as f64 - 0.5).clamp(-1e12, 1e12);
    let y = (uv[1] as f64 * h as f64 - 0.5).clamp(-1e12, 1e12);
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let mut out = [0.0f32; 3];
    for (dy, wy) in [(0, 1.0 - fy), (1, fy)] {
        for (dx, wx) in [(0, 1.0 - fx), (1, fx)] {
            let weight = wx * wy;
            if weight == 0.0 {
                continue;
            }
            let px = wrap(x0 + dx, w, wrap_s);
            let py = wrap(y0 + dy, h, wrap_t);
            let o = (py * w + px) * 4;
            for (acc, x) in out.iter_mut().zip(&img.rgba[o..o + 3]) {
                *acc += weight * x;
            }
        }
    }
    out
}

/// `KHR_texture_transform` of a texture info: uv' = T R S uv.
fn texture_transform(info: &Value) -> Option<[[f32; 3]; 2]> {
    let t = info.get("extensions")?.get("KHR_texture_transform")?;
    let pair = |key: &str, default: [f32; 2]| -> [f32; 2] {
        t.get(key)
            .and_then(Value::as_array)
            .and_then(|a| Some([a.first()?.as_f64()? as f32, a.get(1)?.as_f64()? as f32]))
            .unwrap_or(default)
    };
    let [ox, oy] = pair("offset", [0.0, 0.0]);
    let [sx, sy] = pair("scale", [1.0, 1.0]);
    let r = t.get("rotation").and_then(Value::as_f64).unwrap_or(0.0) as f32;
    let (s, c) = r.sin_cos();
    Some([[c * sx, s * sy, ox], [-s * sx, c * sy, oy]])
}

/// Linear RGB per vertex of scene mesh `m` (see [`rig_from_source`]).
fn mesh_colours(
    source: &Source,
    m: usize,
    images: &mut ImageCache,
    warnings: &mut Vec<String>,
) -> Result<Vec<[f32; 3]>> {
    let mesh = &source.scene().meshes[m];
    let nv = mesh.positions.len();
    let json = source.json();
    let spans = source.mesh_primitives(m).unwrap_or_default();
    let mut out = vec![[DEFAULT_GREY; 3]; nv];
    for span in spans {
        let prim = &json["meshes"][span.gltf_mesh]["primitives"][span.primitive];
        let range = span.first_vertex..(span.first_vertex + span.vertex_count).min(nv);
        let colour_attr = prim["attributes"].get("COLOR_0").is_some();
        let material = prim
            .get("material")
            .and_then(Value::as_u64)
            .map(|i| &json["materials"][i as usize])
            .filter(|m| m.is_object());
        let Some(material) = material else {
            if colour_attr {
                if let Some(c) = &mesh.colors {
                    for v in range {
                        out[v] = [c[v][0], c[v][1], c[v][2]];
                    }
                }
            }
            continue;
        };
        let pbr = &material["pbrMetallicRoughness"];
        let factor: [f32; 3] = pbr
            .get("baseColorFactor")
            .and_then(Value::as_array)
            .and_then(|a| {
                Some([
                    a.first()?.as_f64()? as f32,
                    a.get(1)?.as_f64()? as f32,
                    a.get(2)?.as_f64()? as f32,
                ])
            })
            .unwrap_or([1.0; 3]);
        // The texture, its uv per vertex of the span and its wrap modes.
        let mut texture: Option<(&LinearImage, Vec<[f32; 2]>, u64, u64)> = None;
        if let Some(info) = pbr.get("baseColorTexture").filter(|i| i.is_object()) {
            let tex = info
                .get("index")
                .and_then(Value::as_u64)
                .map(|i| &json["textures"][i as usize]);
            let image = tex.and_then(|t| t.get("source")).and_then(Value::as_u64);
            let transform = texture_transform(info);
            let set = info
                .get("extensions")
                .and_then(|e| e.get("KHR_texture_transform"))
                .and_then(|t| t.get("texCoord"))
                .or_else(|| info.get("texCoord"))
                .and_then(Value::as_u64)
                .unwrap_or(0);
            let sampler = tex
                .and_then(|t| t.get("sampler"))
                .and_then(Value::as_u64)
                .map(|s| &json["samplers"][s as usize]);
            let mode = |key: &str| {
                sampler
                    .and_then(|s| s.get(key))
                    .and_then(Value::as_u64)
                    .unwrap_or(10497)
            };
            let uvs = prim["attributes"]
                .get(format!("TEXCOORD_{set}"))
                .and_then(Value::as_u64)
                .map(|a| {
                    source.accessor_f32(
                        a as usize,
                        &[2],
                        &format!("mesh {:?} TEXCOORD_{set}", mesh.name),
                    )
                })
                .transpose()?;
            match (image, uvs) {
                (Some(image), Some(uvs)) if uvs.len() == span.vertex_count * 2 => {
                    if let Some(img) = images.get(source, image as usize, warnings) {
                        let uvs = uvs
                            .chunks_exact(2)
                            .map(|c| match transform {
                                Some(t) => [
                                    t[0][0] * c[0] + t[0][1] * c[1] + t[0][2],
                                    t[1][0] * c[0] + t[1][1] * c[1] + t[1][2],
                                ],
                                None => [c[0], c[1]],
                            })
                            .collect();
                        texture = Some((img, uvs, mode("wrapS"), mode("wrapT")));
                    }
                }
                (None, _) => warnings.push(format!(
                    "mesh {:?}: the base-colour texture has no image Limber reads; its material's flat colour is used",
                    mesh.name
                )),
                _ => warnings.push(format!(
                    "mesh {:?}: the base-colour texture's TEXCOORD_{set} is missing; its material's flat colour is used",
                    mesh.name
                )),
            }
        }
        for (i, v) in range.enumerate() {
            let mut c = factor;
            if let Some((img, uvs, ws, wt)) = &texture {
                let t = sample_bilinear(img, uvs[i], *ws, *wt);
                c = [c[0] * t[0], c[1] * t[1], c[2] * t[2]];
            }
            if colour_attr {
                if let Some(vc) = &mesh.colors {
                    c = [c[0] * vc[v][0], c[1] * vc[v][1], c[2] * vc[v][2]];
                }
            }
            out[v] = c.map(|x| x.clamp(0.0, 1.0));
        }
    }
    Ok(out)
}

fn trs_of(m: Mat4) -> Trs {
    let (scale, rotation, translation) = m.to_scale_rotation_translation();
    Trs {
        translation,
        rotation: rotation.normalize(),
        scale,
    }
}

/// Checks that an [`Output`] fits the rig it is written onto.
fn check_output(rig: &FileRig, out: &Output, fps: f32) -> Result<usize> {
    let frames = out.rotations.len();
    let nb = rig.skeleton.len();
    let nv = rig.mesh.vertex_count();
    if frames == 0 {
        return Err(Error::input("the animation has no frames to write"));
    }
    if !(fps.is_finite() && fps > 0.0) {
        return Err(Error::input(format!(
            "fps must be a positive number (got {fps})"
        )));
    }
    if out.root_rotation.len() != frames || out.root_translation.len() != frames {
        return Err(Error::input(format!(
            "{frames} frames of rotations but {} root rotations and {} root translations",
            out.root_rotation.len(),
            out.root_translation.len()
        )));
    }
    if let Some(k) = out.rotations.iter().position(|r| r.len() != nb) {
        return Err(Error::input(format!(
            "frame {k} has {} bone rotations for {nb} bones",
            out.rotations[k].len()
        )));
    }
    let finite = |v: &[f32; 3]| v.iter().all(|x| x.is_finite());
    if !(out.root_rotation.iter().all(finite)
        && out.root_translation.iter().all(finite)
        && out.rotations.iter().flatten().all(finite))
    {
        return Err(Error::input("the animation holds NaN or infinite values"));
    }
    if !out.morph_deltas.is_empty() {
        if out.morph_deltas.len() != frames {
            return Err(Error::input(format!(
                "{} frames of morph deltas for {frames} frames",
                out.morph_deltas.len()
            )));
        }
        if let Some(k) = out
            .morph_deltas
            .iter()
            .position(|d| d.len() != nv || d.iter().any(|x| !x.is_finite()))
        {
            return Err(Error::input(format!(
                "frame {k} has {} morph deltas for {nv} vertices, or a non-finite one",
                out.morph_deltas[k].len()
            )));
        }
    }
    Ok(frames)
}

/// A clip's joint motion: per frame the root transform `T0` (axis-angle,
/// translation) and every bone's local rotation in its rest frame.
pub(crate) struct JointMotion<'a> {
    pub root_rotation: &'a [[f32; 3]],
    pub root_translation: &'a [[f32; 3]],
    pub rotations: &'a [Vec<[f32; 3]>],
}

/// Starts the output edit shared by the pipelines that animate a file's
/// meshes: a new skin of `rig.skeleton` (the rig's joint names and
/// hierarchy, its rest pose as the bind pose), every part bound to it with
/// `rig.weights`, and the joints' translation and rotation channels (the
/// FK of [`crate::skel::fk`]: `L_i = [Q_i R_i | t_i]`, roots
/// `T0 ∘ A_i R_i`). Returns the edit, the new skeleton's index and the
/// channels.
pub(crate) fn bind_and_animate_joints<'s>(
    source: &'s Source,
    rig: &FileRig,
    motion: &JointMotion,
) -> Result<(crate::io::gltf_edit::Edit<'s>, usize, Vec<Channel>)> {
    let frames = motion.rotations.len();
    let sk = &rig.skeleton;
    let nb = sk.len();
    let a = &sk.armature_from_bone_rest;
    let rest_rel: Vec<Mat4> = (0..nb)
        .map(|b| match sk.parents[b] {
            None => a[b],
            Some(p) => a[p].inverse() * a[b],
        })
        .collect();
    let skeleton = SkeletonData {
        name: rig.skeleton_name.clone(),
        joint_names: sk.names.clone(),
        parents: sk.parents.clone(),
        rest_local: rest_rel.iter().map(|&m| trs_of(m)).collect(),
        bind_from_world: a.iter().map(|m| m.inverse()).collect(),
    };
    let w = &rig.weights;
    let bindings: Vec<Binding> = rig
        .parts
        .iter()
        .map(|part| Binding::of_part(part, w.k, &w.indices, &w.values))
        .collect();
    let mut edit = source.edit();
    let skel_index = edit.add_skeleton(&skeleton)?;
    edit.bind_meshes(skel_index, &bindings)?;

    let mut channels = Vec::with_capacity(2 * nb + rig.parts.len());
    for b in 0..nb {
        let mut translations = Vec::with_capacity(frames);
        let mut rotations: Vec<Quat> = Vec::with_capacity(frames);
        for k in 0..frames {
            let r = Mat4::from_quat(Quat::from_scaled_axis(Vec3::from(motion.rotations[k][b])));
            let local = match sk.parents[b] {
                None => {
                    let t0 = Mat4::from_rotation_translation(
                        Quat::from_scaled_axis(Vec3::from(motion.root_rotation[k])),
                        Vec3::from(motion.root_translation[k]),
                    );
                    t0 * a[b] * r
                }
                Some(_) => rest_rel[b] * r,
            };
            let trs = trs_of(local);
            // Neighbouring keys on one hemisphere, so interpolation takes
            // the short way.
            let q = match rotations.last() {
                Some(prev) if prev.dot(trs.rotation) < 0.0 => -trs.rotation,
                _ => trs.rotation,
            };
            translations.push(trs.translation);
            rotations.push(q);
        }
        channels.push(Channel::Translation {
            skeleton: skel_index,
            joint: b,
            values: translations,
        });
        channels.push(Channel::Rotation {
            skeleton: skel_index,
            joint: b,
            values: rotations,
        });
    }
    Ok((edit, skel_index, channels))
}

/// Writes the pipeline's [`Output`] onto its source file (see the module
/// docs): `.gltf` JSON when `gltf_json`, else GLB. Returns the bytes and
/// what the output cannot carry.
///
/// Errors ([`Error::Input`]): an output whose frame, bone or vertex counts
/// do not match `rig`, non-finite values, a non-positive fps.
pub fn write_output(
    source: &Source,
    rig: &FileRig,
    out: &Output,
    fps: f32,
    gltf_json: bool,
) -> Result<(Vec<u8>, Vec<String>)> {
    let frames = check_output(rig, out, fps)?;
    let scene: &Scene = source.scene();
    let (mut edit, _, mut channels) = bind_and_animate_joints(
        source,
        rig,
        &JointMotion {
            root_rotation: &out.root_rotation,
            root_translation: &out.root_translation,
            rotations: &out.rotations,
        },
    )?;
    let any_delta = out.morph_deltas.iter().flatten().any(|d| *d != Vec3::ZERO);
    if any_delta {
        for part in &rig.parts {
            let rows = part.first_vertex..part.first_vertex + part.vertex_count;
            let targets: Vec<MorphTarget> = out
                .morph_deltas
                .iter()
                .enumerate()
                .map(|(k, d)| MorphTarget {
                    name: format!("{CLIP_NAME}.{k:04}"),
                    position_deltas: d[rows.clone()].to_vec(),
                })
                .collect();
            edit.add_morph_targets(part.mesh, &targets)?;
            // The source's own targets keep their default weights.
            let mesh = &scene.meshes[part.mesh];
            let mut own = mesh.morph_weights.clone();
            own.resize(mesh.morph_targets.len(), 0.0);
            let values = (0..frames)
                .map(|k| {
                    let mut w = own.clone();
                    w.extend((0..frames).map(|f| if f == k { 1.0 } else { 0.0 }));
                    w
                })
                .collect();
            channels.push(Channel::MorphWeights {
                mesh: part.mesh,
                values,
            });
        }
    }
    edit.add_clip(&Clip {
        name: CLIP_NAME.into(),
        times: (0..frames).map(|k| k as f32 / fps).collect(),
        channels,
    })?;
    edit.finish(gltf_json)
}

/// The guidance meshes `dir/mesh_0000.glb` (or `.gltf`), `mesh_0001`, ...
/// in number order (consecutive numbers, as frames are): each file's first
/// mesh at rest in the file's world (Blender axes), carried into the
/// pipeline's object space by `object_from_world`.
///
/// Errors ([`Error::Input`]): no mesh files, a gap or a repeated number, a
/// file without a mesh, meshes of different topologies, a non-invertible
/// `object_from_world`.
pub fn read_guidance(
    dir: &std::path::Path,
    read: &ReadOptions,
    object_from_world: Mat4,
) -> Result<GuidanceMeshes> {
    if !(object_from_world.is_finite() && object_from_world.determinant().abs() > 1e-12) {
        return Err(Error::input(
            "the mesh object's matrix is singular or not finite; guidance meshes cannot be placed in its space",
        ));
    }
    let numbered = list_numbered(
        dir,
        "guidance meshes",
        &["mesh_"],
        &["glb", "gltf"],
        "mesh_0000.glb (or .gltf), mesh_0001.glb, ...",
    )?;
    let mut meshes = Vec::with_capacity(numbered.len());
    for (_, path) in &numbered {
        let scene = gltf::read_path_with(path, read)?;
        if scene.meshes.is_empty() {
            return Err(Error::input(format!("{} has no mesh", path.display())));
        }
        let positions = sample_frame(&scene, 0, &Clip::default(), 0)?
            .into_iter()
            .map(|p| object_from_world.transform_point3(p))
            .collect();
        meshes.push(TriMesh::new(positions, scene.meshes[0].triangles.clone())?);
    }
    GuidanceMeshes::new(meshes)
}

#[cfg(test)]
#[path = "gltf_io_tests.rs"]
mod tests;
