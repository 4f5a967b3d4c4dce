//! Writing a result as its source file plus edits, so that everything a
//! command did not change comes back: materials, textures, samplers,
//! images, UVs and every other attribute, node names, hierarchy and extras,
//! other meshes, cameras, lights and the extensions Limber understands.
//!
//! [`Source`] keeps a read file whole (its JSON, buffers and images, plus
//! the [`Scene`] the pipelines work on and where each part of it came
//! from). An [`Edit`] of it changes only what a pipeline made:
//! - [`Edit::add_skeleton`]: new joint nodes and a skin;
//! - [`Edit::bind_meshes`]: mesh nodes skinned to a new skeleton, their
//!   vertices (same count and order, per primitive) moved to where the file
//!   shows them at rest in world space, normals, tangents and morph deltas
//!   carried by the same per-vertex transform, new `JOINTS_0`/`WEIGHTS_0`;
//!   every other attribute and the materials stay as they are;
//! - [`Edit::add_clip`]: an animation (merged into the file's animation of
//!   the same name);
//! - [`Edit::add_morph_targets`], [`Edit::replace_geometry`] (new vertex
//!   positions, optionally split vertices, with normals and tangents
//!   re-derived keeping the file's smoothing), [`Edit::add_point_set`].
//!
//! [`Edit::finish`] then tidies what the edits orphaned (the replaced skin,
//! its joints and their channels), normalises what glTF requires and the
//! file may have missed (skin weights summing to one, skinned mesh nodes at
//! the root without transforms, which glTF ignores anyway), embeds every
//! image and buffer into one binary buffer, drops unused accessors, buffer
//! views and samplers, and encodes GLB or `.gltf` bytes. What cannot be
//! carried is named in [`Edit::warnings`]: extensions Limber does not know
//! are dropped with a warning (a file that *requires* one is refused when
//! read).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

use glam::{Mat3, Mat4, Quat, Vec3, Vec4};
use serde_json::{json, Map, Value};

use super::accessor::{read_f32, read_u32};
use super::gltf::{quat_to_gltf, scale_axes_swap, vec_to_gltf};
use super::gltf_read::{build_nodes, Nodes, Origins, Parsed};
use super::gltf_write::{base64, clean_influences};
use super::scene::{Channel, Clip, MeshPart, MorphTarget, PointSet, Scene, SkeletonData};
use super::uri::{ReadOptions, Resolver};
use crate::error::{Error, Result};

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_BYTE: u32 = 5121;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;

/// Extensions whose data Limber carries unchanged (they reference no
/// accessor, buffer view or node that edits could renumber, or only ones
/// [`Edit::finish`] renumbers). Others are dropped with a warning.
pub(crate) const KNOWN_EXTENSIONS: &[&str] = &[
    "KHR_materials_emissive_strength",
    "KHR_materials_unlit",
    "KHR_materials_clearcoat",
    "KHR_materials_transmission",
    "KHR_materials_volume",
    "KHR_materials_ior",
    "KHR_materials_specular",
    "KHR_materials_sheen",
    "KHR_materials_iridescence",
    "KHR_materials_anisotropy",
    "KHR_materials_dispersion",
    "KHR_materials_pbrSpecularGlossiness",
    "KHR_materials_variants",
    "KHR_texture_transform",
    "KHR_texture_basisu",
    "EXT_texture_webp",
    "EXT_texture_avif",
    "KHR_lights_punctual",
    "KHR_mesh_quantization",
    "KHR_xmp_json_ld",
    "EXT_mesh_gpu_instancing",
];

/// A read glTF file, kept whole for [`Edit`].
pub struct Source {
    scene: Scene,
    json: Value,
    buffers: Vec<Vec<u8>>,
    origins: Origins,
    /// The bytes and media type of each image given by URI (embedded when
    /// written); `None` for images already in a buffer view.
    images: Vec<Option<(Vec<u8>, String)>>,
    nodes: Nodes,
    doc: ::gltf::Document,
    warnings: Vec<String>,
}

impl Source {
    /// Reads a `.glb` / `.gltf` file with its buffers and images (URIs
    /// resolved as [`super::uri`] allows). Errors as `gltf::read_path`, and
    /// an [`Error::Input`] for a file that requires an extension Limber
    /// does not support.
    pub fn read(path: &Path, options: &ReadOptions) -> Result<Source> {
        let parsed = super::gltf::parse_path(path, options)?;
        let base = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        Source::from_parsed(parsed, &Resolver::new(Some(base), *options)).map_err(|e| match e {
            Error::Format(m) => Error::Format(format!("{}: {m}", path.display())),
            Error::Input(m) => Error::Input(format!("{}: {m}", path.display())),
            other => other,
        })
    }

    fn from_parsed(parsed: Parsed, resolver: &Resolver) -> Result<Source> {
        let Parsed {
            scene,
            mut json,
            buffers,
            origins,
        } = parsed;
        let mut warnings = Vec::new();
        // A file requiring an unknown extension was refused on reading
        // (`gltf_read::refuse_unknown_required_extensions`).
        let mut dropped = BTreeSet::new();
        drop_unknown_extensions(&mut json, &mut dropped);
        if let Some(used) = json.get_mut("extensionsUsed").and_then(Value::as_array_mut) {
            used.retain(|e| e.as_str().is_some_and(|e| KNOWN_EXTENSIONS.contains(&e)));
        }
        if !dropped.is_empty() {
            warnings.push(format!(
                "the output leaves out the glTF extension(s) {:?}, which Limber does not carry",
                dropped.into_iter().collect::<Vec<_>>()
            ));
        }
        let mut images = Vec::new();
        for (i, image) in array(&json, "images").iter().enumerate() {
            match image.get("uri").and_then(Value::as_str) {
                Some(uri) => {
                    let bytes = resolver.load(uri, &format!("image {i}"))?;
                    let mime = image
                        .get("mimeType")
                        .and_then(Value::as_str)
                        .map(str::to_owned)
                        .or_else(|| mime_of(uri, &bytes))
                        .ok_or_else(|| {
                            Error::format(format!(
                                "image {i} ({uri:?}) is neither PNG, JPEG, WebP nor KTX2 and gives no mimeType"
                            ))
                        })?;
                    images.push(Some((bytes, mime)));
                }
                None => images.push(None),
            }
        }
        let root: ::gltf::json::Root = serde_json::from_value(json.clone())
            .map_err(|e| Error::format(format!("not a valid glTF 2.0 file: {e}")))?;
        let doc = ::gltf::Document::from_json_without_validation(root);
        let nodes = build_nodes(&doc)?;
        Ok(Source {
            scene,
            json,
            buffers,
            origins,
            images,
            nodes,
            doc,
            warnings,
        })
    }

    /// The scene the pipelines work on (Blender space).
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// An edit of this file (nothing changed yet).
    pub fn edit(&self) -> Edit<'_> {
        Edit {
            src: self,
            json: self.json.clone(),
            new_bin: Vec::new(),
            added: Vec::new(),
            orphaned_skins: BTreeSet::new(),
            bound_nodes: BTreeSet::new(),
            added_targets: BTreeMap::new(),
            warnings: self.warnings.clone(),
        }
    }

    /// The file's JSON as read (less the extensions Limber does not carry),
    /// for readers of what [`Scene`] leaves out: materials, textures,
    /// samplers.
    pub fn json(&self) -> &Value {
        &self.json
    }

    /// The glTF primitives merged into scene mesh `mesh`, in merge order,
    /// each with its vertex range in the merged [`super::scene::MeshData`];
    /// `None` for a mesh the scene does not have.
    pub fn mesh_primitives(&self, mesh: usize) -> Option<Vec<PrimitiveVertices>> {
        let origin = self.origins.meshes.get(mesh)?;
        Some(
            origin
                .primitives
                .iter()
                .map(|s| PrimitiveVertices {
                    gltf_mesh: origin.mesh,
                    primitive: s.primitive,
                    first_vertex: s.first_vertex,
                    vertex_count: s.vertex_count,
                })
                .collect(),
        )
    }

    /// The encoded bytes of image `image` (PNG, JPEG, ...): what its URI
    /// names, or its buffer view's slice of a buffer.
    ///
    /// Errors: [`Error::Format`] for an image index, buffer view or range
    /// the file does not have.
    pub fn image_bytes(&self, image: usize) -> Result<&[u8]> {
        if let Some(Some((bytes, _))) = self.images.get(image) {
            return Ok(bytes);
        }
        let what = format!("image {image}");
        let json = array(&self.json, "images")
            .get(image)
            .ok_or_else(|| Error::format(format!("{what} does not exist")))?;
        let view_index = index_of(json.get("bufferView"))
            .ok_or_else(|| Error::format(format!("{what} has neither a uri nor a bufferView")))?;
        let view = array(&self.json, "bufferViews")
            .get(view_index)
            .ok_or_else(|| {
                Error::format(format!("{what}: buffer view {view_index} does not exist"))
            })?;
        let buffer = index_of(view.get("buffer"))
            .and_then(|b| self.buffers.get(b))
            .ok_or_else(|| {
                Error::format(format!(
                    "{what}: buffer view {view_index} names a missing buffer"
                ))
            })?;
        let offset = index_of(view.get("byteOffset")).unwrap_or(0);
        let length = index_of(view.get("byteLength")).unwrap_or(0);
        offset
            .checked_add(length)
            .and_then(|end| buffer.get(offset..end))
            .ok_or_else(|| {
                Error::format(format!(
                    "{what}: buffer view {view_index} runs past the end of its buffer"
                ))
            })
    }

    /// Float values of accessor `index` (normalised integers decoded),
    /// `want` listing the accepted component counts per element; `what`
    /// names it in errors.
    pub fn accessor_f32(&self, index: usize, want: &[usize], what: &str) -> Result<Vec<f32>> {
        self.floats(index, want, what)
    }

    fn accessor(&self, index: usize) -> Result<::gltf::Accessor<'_>> {
        self.doc
            .accessors()
            .nth(index)
            .ok_or_else(|| Error::format(format!("accessor {index} does not exist")))
    }

    fn floats(&self, index: usize, want: &[usize], what: &str) -> Result<Vec<f32>> {
        read_f32(&self.accessor(index)?, &self.buffers, want, what)
    }
}

/// Media type from a data URI, a file extension or the bytes' magic.
fn mime_of(uri: &str, bytes: &[u8]) -> Option<String> {
    if let Some(rest) = uri.strip_prefix("data:") {
        if let Some(m) = rest
            .split([';', ','])
            .next()
            .filter(|m| m.starts_with("image/"))
        {
            return Some(m.to_owned());
        }
    }
    let magic = if bytes.starts_with(b"\x89PNG") {
        "image/png"
    } else if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        "image/jpeg"
    } else if bytes.len() > 12 && &bytes[0..4] == b"RIFF" && &bytes[8..12] == b"WEBP" {
        "image/webp"
    } else if bytes.starts_with(b"\xABKTX 20") {
        "image/ktx2"
    } else {
        return None;
    };
    Some(magic.to_owned())
}

fn drop_unknown_extensions(v: &mut Value, dropped: &mut BTreeSet<String>) {
    match v {
        Value::Object(map) => {
            if let Some(Value::Object(ext)) = map.get_mut("extensions") {
                ext.retain(|k, _| {
                    let keep = KNOWN_EXTENSIONS.contains(&k.as_str());
                    if !keep {
                        dropped.insert(k.clone());
                    }
                    keep
                });
            }
            if map
                .get("extensions")
                .and_then(Value::as_object)
                .is_some_and(Map::is_empty)
            {
                map.remove("extensions");
            }
            for (k, child) in map.iter_mut() {
                if k != "extras" {
                    drop_unknown_extensions(child, dropped);
                }
            }
        }
        Value::Array(list) => {
            for child in list {
                drop_unknown_extensions(child, dropped);
            }
        }
        _ => {}
    }
}

fn array<'v>(json: &'v Value, key: &str) -> &'v [Value] {
    json.get(key)
        .and_then(Value::as_array)
        .map(Vec::as_slice)
        .unwrap_or(&[])
}

fn array_mut<'v>(json: &'v mut Value, key: &str) -> &'v mut Vec<Value> {
    if !json.is_object() {
        *json = Value::Object(Map::new());
    }
    if !json.get(key).is_some_and(Value::is_array) {
        json[key] = Value::Array(Vec::new());
    }
    list_of(json.get_mut(key))
}

/// The array in `slot`, made one just before (the fallback, an empty
/// list of 24 bytes, is never reached and keeps this free of panics).
fn list_of(slot: Option<&mut Value>) -> &mut Vec<Value> {
    match slot {
        Some(Value::Array(a)) => a,
        _ => Box::leak(Box::default()),
    }
}

fn push(json: &mut Value, key: &str, value: Value) -> usize {
    let list = array_mut(json, key);
    list.push(value);
    list.len() - 1
}

fn index_of(v: Option<&Value>) -> Option<usize> {
    v.and_then(Value::as_u64).map(|i| i as usize)
}

/// One glTF primitive's share of a merged scene mesh
/// ([`Source::mesh_primitives`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PrimitiveVertices {
    /// The glTF mesh (`meshes[gltf_mesh]` in the file's JSON).
    pub gltf_mesh: usize,
    /// The primitive's index in that glTF mesh.
    pub primitive: usize,
    /// Its first vertex in the merged scene mesh.
    pub first_vertex: usize,
    pub vertex_count: usize,
}

/// One mesh bound to an added skeleton: per vertex of the scene mesh (the
/// merged primitives, in file order), joint indices into that skeleton and
/// weights.
#[derive(Debug, Clone)]
pub struct Binding {
    /// Index into the source's [`Scene::meshes`].
    pub mesh: usize,
    pub joints: Vec<[u16; 4]>,
    pub weights: Vec<[f32; 4]>,
}

impl Binding {
    /// Scene mesh `part.mesh` bound with its rows of a merged mesh's skin:
    /// `k` (joint, weight) pairs per vertex in `indices` / `values` (row
    /// major over the merged vertices), the first 4 kept, zero-padded.
    /// `part` must lie inside the rows (the caller checks the lengths).
    pub fn of_part(part: &MeshPart, k: usize, indices: &[u32], values: &[f32]) -> Self {
        let rows = part.first_vertex..part.first_vertex + part.vertex_count;
        Self {
            mesh: part.mesh,
            joints: rows
                .clone()
                .map(|v| std::array::from_fn(|i| if i < k { indices[v * k + i] as u16 } else { 0 }))
                .collect(),
            weights: rows
                .map(|v| std::array::from_fn(|i| if i < k { values[v * k + i] } else { 0.0 }))
                .collect(),
        }
    }
}

/// What a rigging pipeline adds to a file (rig from motion today; animate
/// and transfer write through it too): one new skeleton, the meshes bound
/// to it, and clips. Channels name the new skeleton by the index
/// [`Edit::add_skeleton`] gives the first skeleton added, the source
/// scene's skeleton count (see [`Rigging::skeleton_index`]); they may also
/// animate the source's own skeletons and morph weights.
#[derive(Debug, Clone)]
pub struct Rigging {
    pub skeleton: SkeletonData,
    pub bindings: Vec<Binding>,
    pub clips: Vec<Clip>,
}

impl Rigging {
    /// The skeleton index the rigging's channels use for its skeleton.
    pub fn skeleton_index(scene: &Scene) -> usize {
        scene.skeletons.len()
    }
}

/// A file being edited (see the module docs).
pub struct Edit<'s> {
    src: &'s Source,
    json: Value,
    /// Bytes of the data the edits add (the virtual buffer numbered after
    /// the source's buffers).
    new_bin: Vec<u8>,
    /// Joint nodes of each added skeleton (Limber joint order).
    added: Vec<Vec<usize>>,
    orphaned_skins: BTreeSet<usize>,
    bound_nodes: BTreeSet<usize>,
    /// Morph targets added per scene mesh ([`Edit::add_morph_targets`]).
    added_targets: BTreeMap<usize, usize>,
    warnings: Vec<String>,
}

impl Edit<'_> {
    /// What the output cannot carry, and other notes for the user.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    fn new_buffer(&self) -> usize {
        self.src.buffers.len()
    }

    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while self.new_bin.len() % 4 != 0 {
            self.new_bin.push(0);
        }
        let mut v = json!({"buffer": self.new_buffer(), "byteOffset": self.new_bin.len(), "byteLength": bytes.len()});
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.new_bin.extend_from_slice(bytes);
        push(&mut self.json, "bufferViews", v)
    }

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
        let mut acc = json!({"bufferView": view, "componentType": FLOAT, "count": data.len() / ncomp, "type": ty});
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
        push(&mut self.json, "accessors", acc)
    }

    fn indices(&mut self, idx: &[u32]) -> usize {
        let bytes: Vec<u8> = idx.iter().flat_map(|x| x.to_le_bytes()).collect();
        let view = self.view(&bytes, Some(ELEMENT_ARRAY_BUFFER));
        push(
            &mut self.json,
            "accessors",
            json!({"bufferView": view, "componentType": UNSIGNED_INT, "count": idx.len(), "type": "SCALAR"}),
        )
    }

    /// `JOINTS_0` and `WEIGHTS_0` accessors, cleaned as the validator wants.
    fn influences(
        &mut self,
        joints: &[[u16; 4]],
        weights: &[[f32; 4]],
        joint_count: usize,
    ) -> (usize, usize) {
        let (js, ws): (Vec<[u16; 4]>, Vec<[f32; 4]>) = joints
            .iter()
            .zip(weights)
            .map(|(j, w)| clean_influences(*j, *w))
            .unzip();
        let (bytes, ty): (Vec<u8>, u32) = if joint_count <= 256 {
            (
                js.iter().flatten().map(|&j| j as u8).collect(),
                UNSIGNED_BYTE,
            )
        } else {
            (
                js.iter().flatten().flat_map(|j| j.to_le_bytes()).collect(),
                UNSIGNED_SHORT,
            )
        };
        let view = self.view(&bytes, Some(ARRAY_BUFFER));
        let j = push(
            &mut self.json,
            "accessors",
            json!({"bufferView": view, "componentType": ty, "count": js.len(), "type": "VEC4"}),
        );
        let flat: Vec<f32> = ws.iter().flatten().copied().collect();
        let w = self.floats(&flat, "VEC4", 4, Some(ARRAY_BUFFER), false);
        (j, w)
    }

    /// The scene root list of the (default) scene, created if missing.
    fn scene_roots(&mut self) -> &mut Vec<Value> {
        let scene = index_of(self.json.get("scene")).unwrap_or(0);
        if array(&self.json, "scenes").is_empty() {
            push(&mut self.json, "scenes", json!({"nodes": []}));
            self.json["scene"] = json!(0);
        }
        let scenes = array_mut(&mut self.json, "scenes");
        let scene = scene.min(scenes.len() - 1);
        let s = &mut scenes[scene];
        if !s.get("nodes").is_some_and(Value::is_array) {
            s["nodes"] = json!([]);
        }
        list_of(s.get_mut("nodes"))
    }

    /// Applies a [`Rigging`]: the same nodes, meshes, primitives, vertex
    /// counts and order and materials, plus the skin and the clips. Must be
    /// the first skeleton this edit adds.
    pub fn apply_rigging(&mut self, rigging: &Rigging) -> Result<()> {
        if !self.added.is_empty() {
            return Err(Error::input(
                "apply_rigging adds the edit's first skeleton; call it first",
            ));
        }
        let s = self.add_skeleton(&rigging.skeleton)?;
        self.bind_meshes(s, &rigging.bindings)?;
        for clip in &rigging.clips {
            self.add_clip(clip)?;
        }
        Ok(())
    }

    /// Adds a skeleton (Blender space, as [`SkeletonData`] holds it: root
    /// joints' rest transforms in world space) as joint nodes under the
    /// scene root and a skin. Returns its index for [`Binding`]s and clip
    /// channels: the source scene's skeleton count plus the number added
    /// before it.
    pub fn add_skeleton(&mut self, s: &SkeletonData) -> Result<usize> {
        let check = Scene {
            skeletons: vec![s.clone()],
            ..Default::default()
        };
        check.validate()?;
        let n = s.joint_names.len();
        let first = array(&self.json, "nodes").len();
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
            push(&mut self.json, "nodes", node);
        }
        let roots: Vec<usize> = (0..n)
            .filter(|&j| s.parents[j].is_none())
            .map(|j| first + j)
            .collect();
        // The validator wants a skin's joints under one common root.
        let root = if roots.len() > 1 {
            push(
                &mut self.json,
                "nodes",
                json!({"name": s.name, "children": roots}),
            )
        } else {
            roots[0]
        };
        self.scene_roots().push(json!(root));
        let ibm: Vec<f32> = s
            .bind_from_world
            .iter()
            .flat_map(|m| {
                let mut a = super::gltf::mat_to_gltf(*m).to_cols_array();
                a[3] = 0.0;
                a[7] = 0.0;
                a[11] = 0.0;
                a[15] = 1.0;
                a
            })
            .collect();
        let ibm_acc = self.floats(&ibm, "MAT4", 16, None, false);
        let joints: Vec<usize> = (first..first + n).collect();
        push(
            &mut self.json,
            "skins",
            json!({"name": s.name, "joints": joints, "inverseBindMatrices": ibm_acc, "skeleton": root}),
        );
        self.added.push(joints);
        Ok(self.src.scene.skeletons.len() + self.added.len() - 1)
    }

    /// The skin index of an added skeleton.
    fn added_skin(&self, skeleton: usize) -> Result<usize> {
        let k = skeleton
            .checked_sub(self.src.scene.skeletons.len())
            .filter(|&k| k < self.added.len())
            .ok_or_else(|| {
                Error::input(format!("skeleton {skeleton} is not one added by this edit"))
            })?;
        let added_before = self.added.len() - 1 - k;
        Ok(array(&self.json, "skins").len() - 1 - added_before)
    }

    /// glTF-space `world_from_file` per vertex of a primitive at rest: the
    /// node's world matrix, or for a skinned node its vertices' blend of
    /// `joint_world * inverse_bind`.
    fn rest_transforms(
        &self,
        node: usize,
        mesh: usize,
        prim: usize,
        count: usize,
    ) -> Result<Vec<Mat4>> {
        let src = self.src;
        let what = format!("mesh {mesh} primitive {prim}");
        let skin = index_of(src.json["nodes"][node].get("skin"));
        let Some(skin) = skin else {
            return Ok(vec![src.nodes.world[node]; count]);
        };
        let skin_json = &src.json["skins"][skin];
        let joints: Vec<usize> = skin_json["joints"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|v| v.as_u64().map(|x| x as usize))
                    .collect()
            })
            .unwrap_or_default();
        let ibm: Vec<Mat4> = match index_of(skin_json.get("inverseBindMatrices")) {
            Some(a) => src
                .floats(a, &[16], &format!("skin {skin} inverse bind matrices"))?
                .chunks_exact(16)
                .map(Mat4::from_cols_slice)
                .collect(),
            None => vec![Mat4::IDENTITY; joints.len()],
        };
        let skinning: Vec<Mat4> = joints
            .iter()
            .zip(&ibm)
            .map(|(&j, b)| src.nodes.world.get(j).copied().unwrap_or(Mat4::IDENTITY) * *b)
            .collect();
        let attrs = &src.json["meshes"][mesh]["primitives"][prim]["attributes"];
        let (Some(ja), Some(wa)) = (
            index_of(attrs.get("JOINTS_0")),
            index_of(attrs.get("WEIGHTS_0")),
        ) else {
            return Err(Error::format(format!(
                "{what} is skinned but has no JOINTS_0/WEIGHTS_0"
            )));
        };
        let js = read_u32(
            &src.accessor(ja)?,
            &src.buffers,
            4,
            &format!("{what} JOINTS_0"),
        )?;
        let ws = src.floats(wa, &[4], &format!("{what} WEIGHTS_0"))?;
        if js.len() != count * 4 || ws.len() != count * 4 {
            return Err(Error::format(format!(
                "{what}: JOINTS_0/WEIGHTS_0 do not have one entry per vertex"
            )));
        }
        let mut out = Vec::with_capacity(count);
        for v in 0..count {
            let mut m = Mat4::ZERO;
            let mut sum = 0.0f32;
            for k in 0..4 {
                let w = ws[v * 4 + k].max(0.0);
                if w > 0.0 {
                    let j = js[v * 4 + k] as usize;
                    let s = skinning.get(j).ok_or_else(|| {
                        Error::format(format!(
                            "{what}: vertex {v} is bound to joint {j} past its skin's joints"
                        ))
                    })?;
                    m += *s * w;
                    sum += w;
                }
            }
            out.push(if sum > 0.0 {
                m * (1.0 / sum)
            } else {
                Mat4::IDENTITY
            });
        }
        Ok(out)
    }

    /// Binds mesh nodes to an added skeleton (see the module docs). The
    /// skeleton's `bind_from_world` must match the meshes as the file shows
    /// them at rest, in world space (what the pipelines' rest meshes are).
    /// Morph-weight and transform channels that animated a bound node are
    /// dropped: the skeleton carries its motion now.
    pub fn bind_meshes(&mut self, skeleton: usize, bindings: &[Binding]) -> Result<()> {
        let skin = self.added_skin(skeleton)?;
        let joint_count = self.added[skeleton - self.src.scene.skeletons.len()].len();
        for b in bindings {
            let origin = self
                .src
                .origins
                .meshes
                .get(b.mesh)
                .ok_or_else(|| {
                    Error::input(format!(
                        "binding for mesh {} which the scene does not have",
                        b.mesh
                    ))
                })?
                .clone();
            let nv = self.src.scene.meshes[b.mesh].positions.len();
            if b.joints.len() != nv || b.weights.len() != nv {
                return Err(Error::input(format!(
                    "binding for mesh {}: {} joints and {} weights for {nv} vertices",
                    b.mesh,
                    b.joints.len(),
                    b.weights.len()
                )));
            }
            if let Some(v) = b.joints.iter().zip(&b.weights).position(|(j, w)| {
                w.iter().any(|x| !x.is_finite() || *x < 0.0)
                    || w.iter().sum::<f32>() <= 0.0
                    || j.iter()
                        .zip(w)
                        .any(|(j, w)| *w > 0.0 && *j as usize >= joint_count)
            }) {
                return Err(Error::input(format!(
                    "binding for mesh {}: vertex {v} has no valid influence (weights must be finite, non-negative, not all zero, on joints of the skeleton)",
                    b.mesh
                )));
            }
            let node = origin.node;
            if let Some(old) = index_of(self.json["nodes"][node].get("skin")) {
                self.orphaned_skins.insert(old);
            }
            let mesh = self.own_mesh(node, origin.mesh);
            for span in &origin.primitives {
                let m =
                    self.rest_transforms(node, origin.mesh, span.primitive, span.vertex_count)?;
                let range = span.first_vertex..span.first_vertex + span.vertex_count;
                self.move_primitive(mesh, span.primitive, &m)?;
                let (ja, wa) =
                    self.influences(&b.joints[range.clone()], &b.weights[range], joint_count);
                let attrs = self.json["meshes"][mesh]["primitives"][span.primitive]["attributes"]
                    .as_object_mut()
                    .ok_or_else(|| Error::format("a primitive without attributes"))?;
                attrs.retain(|k, _| !(k.starts_with("JOINTS_") || k.starts_with("WEIGHTS_")));
                attrs.insert("JOINTS_0".into(), json!(ja));
                attrs.insert("WEIGHTS_0".into(), json!(wa));
            }
            self.split_off_other_primitives(node, mesh, &origin.primitives);
            self.json["nodes"][node]["skin"] = json!(skin);
            self.detach_to_root(node);
            self.bound_nodes.insert(node);
            let dropped = self.drop_channels(|n, _| n == node);
            if dropped.iter().any(|p| p != "weights") {
                self.warnings.push(format!(
                    "the transform animation of node {node} ('{}') was dropped: the node is skinned now and its motion is in the new skeleton",
                    self.src.scene.meshes[b.mesh].name
                ));
            }
        }
        Ok(())
    }

    /// Moves the vertices of a mesh [`Edit::bind_meshes`] bound to new
    /// world-space positions (Blender axes, one per scene-mesh vertex in
    /// scene order), keeping every other attribute; normals, where the
    /// primitive has them, are re-derived from the new positions (area
    /// weighted over each vertex's own triangles, so split vertices keep
    /// their hard edges). For a pipeline that changes the rest shape with
    /// the skeleton (motion transfer's adapted proportions).
    pub fn set_bound_positions(&mut self, mesh: usize, world_positions: &[Vec3]) -> Result<()> {
        let origin = self
            .src
            .origins
            .meshes
            .get(mesh)
            .ok_or_else(|| {
                Error::input(format!(
                    "positions for mesh {mesh} which the scene does not have"
                ))
            })?
            .clone();
        let scene_mesh = &self.src.scene.meshes[mesh];
        if world_positions.len() != scene_mesh.positions.len()
            || world_positions.iter().any(|p| !p.is_finite())
        {
            return Err(Error::input(format!(
                "new positions for mesh '{}': {} finite positions are needed, one per vertex, {} given",
                scene_mesh.name,
                scene_mesh.positions.len(),
                world_positions.len()
            )));
        }
        if !self.bound_nodes.contains(&origin.node) {
            return Err(Error::input(format!(
                "mesh '{}' is not bound to an added skeleton; bind it first",
                scene_mesh.name
            )));
        }
        let mut normals = vec![Vec3::ZERO; world_positions.len()];
        for t in &scene_mesh.triangles {
            let [a, b, c] = t.map(|i| world_positions[i as usize]);
            let n = (b - a).cross(c - a);
            for &i in t {
                normals[i as usize] += n;
            }
        }
        let gmesh = index_of(self.json["nodes"][origin.node].get("mesh"))
            .ok_or_else(|| Error::format("a bound node without a mesh"))?;
        for span in &origin.primitives {
            let range = span.first_vertex..span.first_vertex + span.vertex_count;
            let positions: Vec<f32> = world_positions[range.clone()]
                .iter()
                .flat_map(|&p| vec_to_gltf(p).to_array())
                .collect();
            let acc = self.floats(&positions, "VEC3", 3, Some(ARRAY_BUFFER), true);
            let attrs = &mut self.json["meshes"][gmesh]["primitives"][span.primitive]["attributes"];
            attrs["POSITION"] = json!(acc);
            if attrs.get("NORMAL").is_some() {
                let n: Vec<f32> = normals[range]
                    .iter()
                    .flat_map(|&n| vec_to_gltf(n.try_normalize().unwrap_or(Vec3::Z)).to_array())
                    .collect();
                let acc = self.floats(&n, "VEC3", 3, Some(ARRAY_BUFFER), false);
                self.json["meshes"][gmesh]["primitives"][span.primitive]["attributes"]["NORMAL"] =
                    json!(acc);
            }
        }
        Ok(())
    }

    /// Gives `node` a mesh of its own (a copy when other nodes share it).
    fn own_mesh(&mut self, node: usize, mesh: usize) -> usize {
        let users = array(&self.json, "nodes")
            .iter()
            .filter(|n| index_of(n.get("mesh")) == Some(mesh))
            .count();
        if users <= 1 {
            return mesh;
        }
        let copy = self.json["meshes"][mesh].clone();
        let m = push(&mut self.json, "meshes", copy);
        self.json["nodes"][node]["mesh"] = json!(m);
        m
    }

    /// Moves a primitive's non-triangle siblings (points, lines: not part
    /// of the scene mesh) to a mesh of their own on a child node left where
    /// `node` was, so that skinning the node does not take them along.
    fn split_off_other_primitives(
        &mut self,
        node: usize,
        mesh: usize,
        spans: &[super::gltf_read::PrimitiveSpan],
    ) {
        let keep: BTreeSet<usize> = spans.iter().map(|s| s.primitive).collect();
        let prims = self.json["meshes"][mesh]["primitives"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        if prims.len() == keep.len() {
            return;
        }
        let (mine, others): (Vec<_>, Vec<_>) = prims
            .into_iter()
            .enumerate()
            .partition(|(i, _)| keep.contains(i));
        self.json["meshes"][mesh]["primitives"] =
            Value::Array(mine.into_iter().map(|p| p.1).collect());
        let name = self.json["nodes"][node]
            .get("name")
            .cloned()
            .unwrap_or(json!("points"));
        let m = push(
            &mut self.json,
            "meshes",
            json!({"name": name, "primitives": others.into_iter().map(|p| p.1).collect::<Vec<_>>()}),
        );
        let holder = self.placeholder(node);
        self.json["nodes"][holder]["mesh"] = json!(m);
    }

    /// A node left in `node`'s place (same name, transform, children,
    /// extras and extensions, no mesh) so that `node` can move to the root;
    /// made once per node.
    fn placeholder(&mut self, node: usize) -> usize {
        let key = format!("limber_placeholder_{node}");
        if let Some(i) = array(&self.json, "nodes")
            .iter()
            .position(|n| n.get("__limber") == Some(&json!(key)))
        {
            return i;
        }
        let mut holder = self.json["nodes"][node].clone();
        if let Some(o) = holder.as_object_mut() {
            o.remove("mesh");
            o.remove("skin");
            o.remove("weights");
            o.insert("__limber".into(), json!(key));
        }
        let h = push(&mut self.json, "nodes", holder);
        // The holder takes the node's place in its parent (or the scenes).
        for n in array_mut(&mut self.json, "nodes").iter_mut() {
            if let Some(children) = n.get_mut("children").and_then(Value::as_array_mut) {
                for c in children.iter_mut() {
                    if index_of(Some(c)) == Some(node) {
                        *c = json!(h);
                    }
                }
            }
        }
        for s in array_mut(&mut self.json, "scenes").iter_mut() {
            if let Some(list) = s.get_mut("nodes").and_then(Value::as_array_mut) {
                for c in list.iter_mut() {
                    if index_of(Some(c)) == Some(node) {
                        *c = json!(h);
                    }
                }
            }
        }
        if let Some(o) = self.json["nodes"][node].as_object_mut() {
            o.remove("children");
            for k in ["camera", "extensions"] {
                o.remove(k);
            }
        }
        h
    }

    /// Makes a skinned node a scene root without a transform (glTF ignores
    /// both for skinned meshes); a placeholder keeps its children, camera
    /// and lights where they were.
    fn detach_to_root(&mut self, node: usize) {
        let n = &self.json["nodes"][node];
        let has_children = n
            .get("children")
            .and_then(Value::as_array)
            .is_some_and(|c| !c.is_empty());
        let has_extra_roles = n.get("camera").is_some() || n.get("extensions").is_some();
        let parent = array(&self.json, "nodes").iter().position(|p| {
            p.get("children")
                .and_then(Value::as_array)
                .is_some_and(|c| c.iter().any(|c| index_of(Some(c)) == Some(node)))
        });
        if has_children || has_extra_roles {
            self.placeholder(node);
        } else if let Some(p) = parent {
            if let Some(children) = self.json["nodes"][p]
                .get_mut("children")
                .and_then(Value::as_array_mut)
            {
                children.retain(|c| index_of(Some(c)) != Some(node));
            }
        }
        if let Some(o) = self.json["nodes"][node].as_object_mut() {
            for k in ["translation", "rotation", "scale", "matrix"] {
                o.remove(k);
            }
        }
        let in_scene = self
            .scene_roots()
            .iter()
            .any(|c| index_of(Some(c)) == Some(node));
        if !in_scene {
            self.scene_roots().push(json!(node));
        }
    }

    /// Moves a primitive's vertex data by per-vertex `world_from_file`
    /// transforms (glTF space): POSITION, NORMAL, TANGENT and morph deltas.
    fn move_primitive(&mut self, mesh: usize, prim: usize, m: &[Mat4]) -> Result<()> {
        let what = format!("mesh {mesh} primitive {prim}");
        let p = self.json["meshes"][mesh]["primitives"][prim].clone();
        let attrs = &p["attributes"];
        let linear: Vec<Mat3> = m.iter().map(|x| Mat3::from_mat4(*x)).collect();
        let normal: Vec<Mat3> = linear.iter().map(|l| l.inverse().transpose()).collect();
        let set = |edit: &mut Self, target: Option<usize>, key: &str, value: usize| {
            let slot = match target {
                None => &mut edit.json["meshes"][mesh]["primitives"][prim]["attributes"][key],
                Some(t) => &mut edit.json["meshes"][mesh]["primitives"][prim]["targets"][t][key],
            };
            *slot = json!(value);
        };
        let map3 = |edit: &mut Self,
                    acc: usize,
                    f: &dyn Fn(usize, Vec3) -> Vec3,
                    unit: bool,
                    min_max: bool,
                    label: &str|
         -> Result<usize> {
            let v = edit.src.floats(acc, &[3], &format!("{what} {label}"))?;
            if v.len() != m.len() * 3 {
                return Err(Error::format(format!(
                    "{what}: {label} does not have one entry per vertex"
                )));
            }
            let mut out = Vec::with_capacity(v.len());
            for (i, c) in v.chunks_exact(3).enumerate() {
                let mut r = f(i, Vec3::from_slice(c));
                if unit {
                    r = r.try_normalize().unwrap_or(Vec3::Z);
                }
                out.extend(r.to_array());
            }
            Ok(edit.floats(&out, "VEC3", 3, Some(ARRAY_BUFFER), min_max))
        };
        if let Some(a) = index_of(attrs.get("POSITION")) {
            let n = map3(
                self,
                a,
                &|i, p| m[i].transform_point3(p),
                false,
                true,
                "POSITION",
            )?;
            set(self, None, "POSITION", n);
        }
        if let Some(a) = index_of(attrs.get("NORMAL")) {
            let n = map3(self, a, &|i, v| normal[i] * v, true, false, "NORMAL")?;
            set(self, None, "NORMAL", n);
        }
        if let Some(a) = index_of(attrs.get("TANGENT")) {
            let v = self.src.floats(a, &[4], &format!("{what} TANGENT"))?;
            let mut out = Vec::with_capacity(v.len());
            for (i, c) in v.chunks_exact(4).enumerate() {
                let t = (linear[i] * Vec3::new(c[0], c[1], c[2]))
                    .try_normalize()
                    .unwrap_or(Vec3::X);
                out.extend([t.x, t.y, t.z, if c[3] < 0.0 { -1.0 } else { 1.0 }]);
            }
            let n = self.floats(&out, "VEC4", 4, Some(ARRAY_BUFFER), false);
            set(self, None, "TANGENT", n);
        }
        if let Some(targets) = p.get("targets").and_then(Value::as_array) {
            for (t, target) in targets.iter().enumerate() {
                for (key, mat, min_max) in [
                    ("POSITION", &linear, true),
                    ("NORMAL", &linear, false),
                    ("TANGENT", &linear, false),
                ] {
                    if let Some(a) = index_of(target.get(key)) {
                        let n = map3(
                            self,
                            a,
                            &|i, d| mat[i] * d,
                            false,
                            min_max,
                            &format!("morph target {t} {key}"),
                        )?;
                        set(self, Some(t), key, n);
                    }
                }
            }
        }
        Ok(())
    }

    /// Removes animation channels for which `drop(node, path)` holds and
    /// returns the paths removed.
    fn drop_channels(&mut self, drop: impl Fn(usize, &str) -> bool) -> Vec<String> {
        let mut removed = Vec::new();
        for anim in array_mut(&mut self.json, "animations").iter_mut() {
            if let Some(chs) = anim.get_mut("channels").and_then(Value::as_array_mut) {
                chs.retain(|c| {
                    let node = index_of(c["target"].get("node"));
                    let path = c["target"]["path"].as_str().unwrap_or("");
                    let gone = node.is_some_and(|n| drop(n, path));
                    if gone {
                        removed.push(path.to_owned());
                    }
                    !gone
                });
            }
        }
        removed
    }

    /// Adds one clip. Channels name skeletons by scene index (the source's
    /// skeletons, then those added by [`Edit::add_skeleton`]) and meshes by
    /// scene index. The clip joins the file's animation of the same name
    /// (replacing its channels on the same targets), else becomes a new one.
    pub fn add_clip(&mut self, clip: &Clip) -> Result<()> {
        let nsrc = self.src.scene.skeletons.len();
        // Validate against a scene holding the skeletons it references and,
        // per mesh, as many morph targets as the file has now (the source's
        // and those this edit added): a one-vertex stand-in is all the
        // clip's checks read of a mesh.
        let mut check = Scene {
            meshes: self
                .src
                .scene
                .meshes
                .iter()
                .enumerate()
                .map(|(m, mesh)| {
                    let targets =
                        mesh.morph_targets.len() + self.added_targets.get(&m).copied().unwrap_or(0);
                    super::scene::MeshData {
                        positions: vec![Vec3::ZERO],
                        triangles: vec![[0, 0, 0]],
                        morph_targets: vec![
                            MorphTarget {
                                name: String::new(),
                                position_deltas: vec![Vec3::ZERO],
                            };
                            targets
                        ],
                        world_from_mesh: Mat4::IDENTITY,
                        ..Default::default()
                    }
                })
                .collect(),
            skeletons: self.src.scene.skeletons.clone(),
            clips: vec![clip.clone()],
            ..Default::default()
        };
        for joints in &self.added {
            check.skeletons.push(SkeletonData {
                name: String::new(),
                joint_names: (0..joints.len()).map(|j| format!("j{j}")).collect(),
                parents: vec![None; joints.len()],
                rest_local: vec![Default::default(); joints.len()],
                bind_from_world: vec![Mat4::IDENTITY; joints.len()],
            });
        }
        check.validate()?;
        let input = self.floats(&clip.times, "SCALAR", 1, None, true);
        let mut samplers = Vec::new();
        let mut channels = Vec::new();
        for ch in &clip.channels {
            let (node, path, output) = match ch {
                Channel::Translation {
                    skeleton,
                    joint,
                    values,
                } => {
                    let (node, off) = self.joint_node(*skeleton, *joint, nsrc);
                    let d: Vec<f32> = values
                        .iter()
                        .flat_map(|v| {
                            let p = match off {
                                Some((ot, or, os)) => (or.inverse() * (*v - ot)) / os,
                                None => *v,
                            };
                            vec_to_gltf(p).to_array()
                        })
                        .collect();
                    (node, "translation", self.floats(&d, "VEC3", 3, None, false))
                }
                Channel::Rotation {
                    skeleton,
                    joint,
                    values,
                } => {
                    let (node, off) = self.joint_node(*skeleton, *joint, nsrc);
                    let d: Vec<f32> = values
                        .iter()
                        .flat_map(|q| {
                            let q = match off {
                                Some((_, or, _)) => or.inverse() * *q,
                                None => *q,
                            };
                            quat_to_gltf(q.normalize()).to_array()
                        })
                        .collect();
                    (node, "rotation", self.floats(&d, "VEC4", 4, None, false))
                }
                Channel::Scale {
                    skeleton,
                    joint,
                    values,
                } => {
                    let (node, off) = self.joint_node(*skeleton, *joint, nsrc);
                    let d: Vec<f32> = values
                        .iter()
                        .flat_map(|s| {
                            let s = match off {
                                Some((_, _, os)) => *s / os,
                                None => *s,
                            };
                            scale_axes_swap(s).to_array()
                        })
                        .collect();
                    (node, "scale", self.floats(&d, "VEC3", 3, None, false))
                }
                Channel::MorphWeights { mesh, values } => {
                    let node = self.src.origins.meshes[*mesh].node;
                    let d: Vec<f32> = values.iter().flatten().copied().collect();
                    (node, "weights", self.floats(&d, "SCALAR", 1, None, false))
                }
            };
            samplers.push(json!({"input": input, "output": output, "interpolation": "LINEAR"}));
            channels.push(
                json!({"sampler": samplers.len() - 1, "target": {"node": node, "path": path}}),
            );
        }
        if channels.is_empty() {
            return Ok(());
        }
        let existing = self
            .src
            .scene
            .clips
            .iter()
            .position(|c| c.name == clip.name)
            .and_then(|c| self.src.origins.clips.get(c))
            .and_then(|anims| anims.first().copied())
            .or_else(|| {
                array(&self.json, "animations")
                    .iter()
                    .position(|a| a.get("name").and_then(Value::as_str) == Some(clip.name.as_str()))
            });
        match existing {
            Some(a) if a < array(&self.json, "animations").len() => {
                let anim = &mut self.json["animations"][a];
                let targets: BTreeSet<(u64, String)> = channels
                    .iter()
                    .map(|c| {
                        (
                            c["target"]["node"].as_u64().unwrap_or(0),
                            c["target"]["path"].as_str().unwrap_or("").to_owned(),
                        )
                    })
                    .collect();
                if let Some(chs) = anim.get_mut("channels").and_then(Value::as_array_mut) {
                    chs.retain(|c| {
                        !targets.contains(&(
                            c["target"]["node"].as_u64().unwrap_or(u64::MAX),
                            c["target"]["path"].as_str().unwrap_or("").to_owned(),
                        ))
                    });
                }
                if !anim.get("samplers").is_some_and(Value::is_array) {
                    anim["samplers"] = json!([]);
                }
                if !anim.get("channels").is_some_and(Value::is_array) {
                    anim["channels"] = json!([]);
                }
                let base = anim["samplers"].as_array().map_or(0, Vec::len);
                for s in samplers {
                    list_of(anim.get_mut("samplers")).push(s);
                }
                for mut c in channels {
                    let k = c["sampler"].as_u64().unwrap_or(0) as usize + base;
                    c["sampler"] = json!(k);
                    list_of(anim.get_mut("channels")).push(c);
                }
            }
            _ => {
                push(
                    &mut self.json,
                    "animations",
                    json!({"name": clip.name, "samplers": samplers, "channels": channels}),
                );
            }
        }
        Ok(())
    }

    /// The node of a joint and the reader's parent offset to undo.
    fn joint_node(
        &self,
        skeleton: usize,
        joint: usize,
        nsrc: usize,
    ) -> (usize, Option<(Vec3, Quat, Vec3)>) {
        if skeleton < nsrc {
            let o = &self.src.origins.skeletons[skeleton];
            (o.joint_nodes[joint], o.offsets[joint])
        } else {
            (self.added[skeleton - nsrc][joint], None)
        }
    }

    /// Appends morph targets (scene space deltas, one per vertex of the
    /// scene mesh) to every primitive of a mesh, with default weight 0.
    /// For a mesh [`Edit::bind_meshes`] bound, whose vertices now lie
    /// where the file showed them at rest in world space, the deltas are in
    /// that world space (for a skinned mesh bound at its bind pose, the
    /// same as scene space). A clip added after this may animate the new
    /// targets' weights (a [`Channel::MorphWeights`] with one weight per
    /// target, the source's first).
    pub fn add_morph_targets(&mut self, mesh: usize, targets: &[MorphTarget]) -> Result<()> {
        let origin = self
            .src
            .origins
            .meshes
            .get(mesh)
            .ok_or_else(|| {
                Error::input(format!(
                    "morph targets for mesh {mesh} which the scene does not have"
                ))
            })?
            .clone();
        let nv = self.src.scene.meshes[mesh].positions.len();
        if let Some(t) = targets.iter().find(|t| {
            t.position_deltas.len() != nv || t.position_deltas.iter().any(|d| !d.is_finite())
        }) {
            return Err(Error::input(format!(
                "morph target '{}' needs one finite delta per vertex ({nv})",
                t.name
            )));
        }
        let gmesh = self.own_mesh(origin.node, origin.mesh);
        let file_from_scene = if self.bound_nodes.contains(&origin.node) {
            Mat3::IDENTITY
        } else {
            Mat3::from_mat4(origin.file_from_scene)
        };
        for span in &origin.primitives {
            for t in targets {
                let d: Vec<f32> = t.position_deltas
                    [span.first_vertex..span.first_vertex + span.vertex_count]
                    .iter()
                    .flat_map(|d| (file_from_scene * vec_to_gltf(*d)).to_array())
                    .collect();
                let acc = self.floats(&d, "VEC3", 3, Some(ARRAY_BUFFER), true);
                let prim = &mut self.json["meshes"][gmesh]["primitives"][span.primitive];
                if !prim.get("targets").is_some_and(Value::is_array) {
                    prim["targets"] = json!([]);
                }
                list_of(prim.get_mut("targets")).push(json!({"POSITION": acc}));
            }
        }
        let m = &mut self.json["meshes"][gmesh];
        let count = m["primitives"][origin.primitives[0].primitive]["targets"]
            .as_array()
            .map_or(0, Vec::len);
        let mut weights: Vec<Value> = m
            .get("weights")
            .and_then(Value::as_array)
            .cloned()
            .unwrap_or_default();
        weights.resize(count, json!(0.0));
        m["weights"] = Value::Array(weights);
        let mut names: Vec<Value> = m["extras"]["targetNames"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        if names.len() + targets.len() == count {
            names.extend(targets.iter().map(|t| json!(t.name)));
            if !m.get("extras").is_some_and(Value::is_object) {
                m["extras"] = json!({});
            }
            m["extras"]["targetNames"] = Value::Array(names);
        }
        // A node's own weights override the mesh's: keep them one per target.
        if let Some(w) = self.json["nodes"][origin.node]
            .get_mut("weights")
            .and_then(Value::as_array_mut)
        {
            w.resize(count, json!(0.0));
        }
        *self.added_targets.entry(mesh).or_insert(0) += targets.len();
        Ok(())
    }

    /// Replaces a mesh's geometry: new world-space positions per output
    /// vertex, each output vertex a copy of input vertex `sources[v]`, and
    /// new triangles (same count and order as the scene mesh's). Every
    /// other attribute is gathered from the source vertex; normals and
    /// tangents are re-derived, keeping the file's smoothing (corners that
    /// shared a position and a normal still share one); `colors` (linear
    /// RGBA) replaces `COLOR_0`.
    pub fn replace_geometry(
        &mut self,
        mesh: usize,
        sources: &[u32],
        triangles: &[[u32; 3]],
        world_positions: &[Vec3],
        colors: Option<&[[f32; 4]]>,
    ) -> Result<()> {
        let origin = self
            .src
            .origins
            .meshes
            .get(mesh)
            .ok_or_else(|| {
                Error::input(format!(
                    "geometry for mesh {mesh} which the scene does not have"
                ))
            })?
            .clone();
        let scene_mesh = &self.src.scene.meshes[mesh];
        if triangles.len() != scene_mesh.triangles.len() {
            return Err(Error::input(format!(
                "new geometry for mesh '{}' has {} triangles for its {}; keep the triangle count and order",
                scene_mesh.name,
                triangles.len(),
                scene_mesh.triangles.len()
            )));
        }
        if world_positions.len() != sources.len()
            || colors.is_some_and(|c| c.len() != sources.len())
        {
            return Err(Error::input(
                "one position (and colour) per output vertex is needed",
            ));
        }
        if triangles
            .iter()
            .flatten()
            .any(|&v| v as usize >= sources.len())
            || world_positions.iter().any(|p| !p.is_finite())
        {
            return Err(Error::input(
                "new geometry: a triangle indexes past the vertices, or a position is not finite",
            ));
        }
        if self.json["nodes"][origin.node].get("skin").is_some() {
            return Err(Error::input(format!(
                "mesh '{}' is skinned; replace_geometry edits static meshes",
                scene_mesh.name
            )));
        }
        let gmesh = self.own_mesh(origin.node, origin.mesh);
        // glTF mesh-local from Blender world.
        let local_from_world = self.src.nodes.world[origin.node].inverse();
        for span in &origin.primitives {
            let range = span.first_vertex..span.first_vertex + span.vertex_count;
            let tris = &triangles[span.first_triangle..span.first_triangle + span.triangle_count];
            // Output vertices of this primitive: its own vertices in order,
            // then the copies its triangles use.
            let mut order: Vec<u32> = Vec::new();
            let mut local: HashMap<u32, u32> = HashMap::new();
            for v in 0..sources.len() as u32 {
                if range.contains(&(v as usize)) {
                    local.insert(v, order.len() as u32);
                    order.push(v);
                }
            }
            let mut extra: BTreeSet<u32> = BTreeSet::new();
            for &v in tris.iter().flatten() {
                if !local.contains_key(&v) {
                    extra.insert(v);
                }
            }
            for v in extra {
                local.insert(v, order.len() as u32);
                order.push(v);
            }
            let mut src_index = Vec::with_capacity(order.len());
            for &v in &order {
                let s = sources[v as usize] as usize;
                if !range.contains(&s) {
                    return Err(Error::input(format!(
                        "output vertex {v} copies vertex {s}, which belongs to another primitive than the triangles using it"
                    )));
                }
                src_index.push(s - span.first_vertex);
            }
            let idx: Vec<u32> = tris.iter().flatten().map(|v| local[v]).collect();
            let positions: Vec<Vec3> = order
                .iter()
                .map(|&v| {
                    local_from_world.transform_point3(vec_to_gltf(world_positions[v as usize]))
                })
                .collect();
            let prim = self.json["meshes"][gmesh]["primitives"][span.primitive].clone();
            let mut attrs = Map::new();
            let pos: Vec<f32> = positions.iter().flat_map(|p| p.to_array()).collect();
            attrs.insert(
                "POSITION".into(),
                json!(self.floats(&pos, "VEC3", 3, Some(ARRAY_BUFFER), true)),
            );
            let local_tris: Vec<[usize; 3]> = idx
                .chunks_exact(3)
                .map(|t| [t[0] as usize, t[1] as usize, t[2] as usize])
                .collect();
            let src_attrs = prim["attributes"].as_object().cloned().unwrap_or_default();
            // Smoothing groups of the file: corners at one position with one normal.
            let old_pos = match index_of(src_attrs.get("POSITION")) {
                Some(a) => self.src.floats(a, &[3], "POSITION")?,
                None => return Err(Error::format("a primitive without POSITION")),
            };
            let old_normals = match index_of(src_attrs.get("NORMAL")) {
                Some(a) => Some(self.src.floats(a, &[3], "NORMAL")?),
                None => None,
            };
            let groups = smoothing_groups(&src_index, &old_pos, old_normals.as_deref());
            for (key, value) in &src_attrs {
                let Some(a) = index_of(Some(value)) else {
                    continue;
                };
                match key.as_str() {
                    "POSITION" => {}
                    "NORMAL" => {
                        let n = vertex_normals(&positions, &local_tris, &groups);
                        let flat: Vec<f32> = n.iter().flat_map(|v| v.to_array()).collect();
                        attrs.insert(
                            key.clone(),
                            json!(self.floats(&flat, "VEC3", 3, Some(ARRAY_BUFFER), false)),
                        );
                    }
                    "TANGENT" => {
                        let n = vertex_normals(&positions, &local_tris, &groups);
                        let uv_key = "TEXCOORD_0";
                        let uvs = match index_of(src_attrs.get(uv_key)) {
                            Some(u) => {
                                Some(gather(&self.src.floats(u, &[2], uv_key)?, 2, &src_index))
                            }
                            None => None,
                        };
                        let old = gather(&self.src.floats(a, &[4], "TANGENT")?, 4, &src_index);
                        let t = vertex_tangents(&positions, &local_tris, &n, uvs.as_deref(), &old);
                        attrs.insert(
                            key.clone(),
                            json!(self.floats(&t, "VEC4", 4, Some(ARRAY_BUFFER), false)),
                        );
                    }
                    "COLOR_0" if colors.is_some() => {}
                    _ => {
                        let copied = self.gather_accessor(a, &src_index)?;
                        attrs.insert(key.clone(), json!(copied));
                    }
                }
            }
            if let Some(c) = colors {
                let flat: Vec<f32> = order.iter().flat_map(|&v| c[v as usize]).collect();
                attrs.insert(
                    "COLOR_0".into(),
                    json!(self.floats(&flat, "VEC4", 4, Some(ARRAY_BUFFER), false)),
                );
            }
            let indices = self.indices(&idx);
            let mut targets_out = Vec::new();
            if let Some(targets) = prim.get("targets").and_then(Value::as_array) {
                for target in targets {
                    let mut t = Map::new();
                    if let Some(obj) = target.as_object() {
                        for (key, value) in obj {
                            if let Some(a) = index_of(Some(value)) {
                                t.insert(key.clone(), json!(self.gather_accessor(a, &src_index)?));
                            }
                        }
                    }
                    targets_out.push(Value::Object(t));
                }
            }
            let p = &mut self.json["meshes"][gmesh]["primitives"][span.primitive];
            p["attributes"] = Value::Object(attrs);
            p["indices"] = json!(indices);
            p["mode"] = json!(4);
            if !targets_out.is_empty() {
                p["targets"] = Value::Array(targets_out);
            }
        }
        Ok(())
    }

    /// A copy of a source accessor's elements at `rows` (any type; integer
    /// types keep their component type, so JOINTS stay integers).
    fn gather_accessor(&mut self, acc: usize, rows: &[usize]) -> Result<usize> {
        let a = self.src.accessor(acc)?;
        let ncomp = a.dimensions().multiplicity();
        let ty = &self.src.json["accessors"][acc]["type"];
        let component = self.src.json["accessors"][acc]["componentType"]
            .as_u64()
            .unwrap_or(FLOAT as u64) as u32;
        let normalized = a.normalized();
        let (values, _) =
            super::accessor::read_f64(&a, &self.src.buffers, &format!("accessor {acc}"))?;
        let picked: Vec<f64> = rows
            .iter()
            .flat_map(|&r| {
                values
                    .get(r * ncomp..(r + 1) * ncomp)
                    .map(<[f64]>::to_vec)
                    .unwrap_or_else(|| vec![0.0; ncomp])
            })
            .collect();
        let (bytes, size): (Vec<u8>, usize) = match (component, normalized) {
            (c, false) if c == UNSIGNED_BYTE => (picked.iter().map(|&v| v as u8).collect(), 1),
            (c, false) if c == UNSIGNED_SHORT => (
                picked
                    .iter()
                    .flat_map(|&v| (v as u16).to_le_bytes())
                    .collect(),
                2,
            ),
            (c, false) if c == UNSIGNED_INT => (
                picked
                    .iter()
                    .flat_map(|&v| (v as u32).to_le_bytes())
                    .collect(),
                4,
            ),
            _ => (
                picked
                    .iter()
                    .flat_map(|&v| (v as f32).to_le_bytes())
                    .collect(),
                4,
            ),
        };
        let component = if size == 4 && component != UNSIGNED_INT {
            FLOAT
        } else {
            component
        };
        // Vertex attributes need 4-byte aligned elements.
        let elem = size * ncomp;
        let stride = elem.div_ceil(4) * 4;
        let bytes = if stride != elem {
            let mut padded = Vec::with_capacity(rows.len() * stride);
            for chunk in bytes.chunks_exact(elem) {
                padded.extend_from_slice(chunk);
                padded.resize(padded.len() + stride - elem, 0);
            }
            padded
        } else {
            bytes
        };
        let view = self.view(&bytes, Some(ARRAY_BUFFER));
        if stride != elem {
            self.json["bufferViews"][view]["byteStride"] = json!(stride);
        }
        let mut acc_json = json!({"bufferView": view, "componentType": component, "count": rows.len(), "type": ty});
        if self.src.json["accessors"][acc].get("min").is_some() {
            let mut lo = vec![f64::INFINITY; ncomp];
            let mut hi = vec![f64::NEG_INFINITY; ncomp];
            for e in picked.chunks_exact(ncomp) {
                for c in 0..ncomp {
                    let v = if component == FLOAT {
                        e[c] as f32 as f64
                    } else {
                        e[c]
                    };
                    lo[c] = lo[c].min(v);
                    hi[c] = hi[c].max(v);
                }
            }
            if !rows.is_empty() {
                acc_json["min"] = json!(lo);
                acc_json["max"] = json!(hi);
            }
        }
        Ok(push(&mut self.json, "accessors", acc_json))
    }

    /// Adds a coloured point set as a child node of a mesh's node (or at
    /// the root), positions in Blender world space.
    pub fn add_point_set(&mut self, points: &PointSet, parent_mesh: Option<usize>) -> Result<()> {
        let check = Scene {
            meshes: self.src.scene.meshes.clone(),
            point_sets: vec![PointSet {
                parent_mesh,
                ..points.clone()
            }],
            ..Default::default()
        };
        check.validate()?;
        let parent = parent_mesh.map(|m| self.src.origins.meshes[m].node);
        let local_from_world = match parent {
            Some(n) => self.src.nodes.world[n].inverse(),
            None => Mat4::IDENTITY,
        };
        let pos: Vec<f32> = points
            .positions
            .iter()
            .flat_map(|p| {
                local_from_world
                    .transform_point3(vec_to_gltf(*p))
                    .to_array()
            })
            .collect();
        let mut attrs = Map::new();
        attrs.insert(
            "POSITION".into(),
            json!(self.floats(&pos, "VEC3", 3, Some(ARRAY_BUFFER), true)),
        );
        if let Some(c) = &points.colors {
            let flat: Vec<f32> = c.iter().flatten().copied().collect();
            attrs.insert(
                "COLOR_0".into(),
                json!(self.floats(&flat, "VEC4", 4, Some(ARRAY_BUFFER), false)),
            );
        }
        let mesh = push(
            &mut self.json,
            "meshes",
            json!({"name": points.name, "primitives": [{"attributes": attrs, "mode": 0}]}),
        );
        let node = push(
            &mut self.json,
            "nodes",
            json!({"name": points.name, "mesh": mesh}),
        );
        match parent {
            Some(p) => {
                let n = &mut self.json["nodes"][p];
                if !n.get("children").is_some_and(Value::is_array) {
                    n["children"] = json!([]);
                }
                list_of(n.get_mut("children")).push(json!(node));
            }
            None => self.scene_roots().push(json!(node)),
        }
        Ok(())
    }

    /// Tidies, normalises and encodes the file (see the module docs): GLB
    /// bytes, or `.gltf` JSON with the buffer embedded when `gltf_json`.
    pub fn finish(mut self, gltf_json: bool) -> Result<(Vec<u8>, Vec<String>)> {
        self.normalise_skinned_nodes()?;
        self.prune_orphans();
        self.embed_images();
        let (mut json, bin) = self.pack()?;
        if let Some(asset) = json.get_mut("asset").and_then(Value::as_object_mut) {
            let generator = asset
                .get("generator")
                .and_then(Value::as_str)
                .map(str::to_owned);
            let ours = concat!("Limber ", env!("CARGO_PKG_VERSION"));
            asset.insert(
                "generator".into(),
                json!(match generator {
                    Some(g) if !g.starts_with("Limber") => format!("{ours} (from {g})"),
                    _ => ours.to_owned(),
                }),
            );
        }
        let bytes = if gltf_json {
            if !bin.is_empty() {
                json["buffers"] = json!([{"byteLength": bin.len(), "uri": format!("data:application/octet-stream;base64,{}", base64(&bin))}]);
            }
            serde_json::to_vec_pretty(&json)
                .map_err(|e| Error::input(format!("cannot encode glTF JSON: {e}")))?
        } else {
            glb(&json, &bin)?
        };
        Ok((bytes, self.warnings))
    }

    /// Skinned mesh nodes become roots without transforms, and their skin
    /// weights sum to one with no duplicate joints (what glTF requires;
    /// for a valid file this changes nothing a viewer shows).
    fn normalise_skinned_nodes(&mut self) -> Result<()> {
        let skinned: Vec<(usize, usize, usize)> = array(&self.json, "nodes")
            .iter()
            .enumerate()
            .filter_map(|(i, n)| Some((i, index_of(n.get("mesh"))?, index_of(n.get("skin"))?)))
            .collect();
        let mut done_meshes = BTreeSet::new();
        for (node, mesh, skin) in skinned {
            let n = &self.json["nodes"][node];
            let has_transform = ["translation", "rotation", "scale", "matrix"]
                .iter()
                .any(|k| n.get(*k).is_some());
            let is_root = !array(&self.json, "nodes").iter().any(|p| {
                p.get("children")
                    .and_then(Value::as_array)
                    .is_some_and(|c| c.iter().any(|c| index_of(Some(c)) == Some(node)))
            });
            if has_transform || !is_root {
                self.detach_to_root(node);
            }
            if self.bound_nodes.contains(&node) || !done_meshes.insert(mesh) {
                continue;
            }
            let joint_count = self.json["skins"][skin]["joints"]
                .as_array()
                .map_or(0, Vec::len);
            let prims = self.json["meshes"][mesh]["primitives"]
                .as_array()
                .cloned()
                .unwrap_or_default();
            for (p, prim) in prims.iter().enumerate() {
                let attrs = &prim["attributes"];
                if attrs.get("JOINTS_1").is_some() {
                    continue;
                }
                let (Some(ja), Some(wa)) = (
                    index_of(attrs.get("JOINTS_0")),
                    index_of(attrs.get("WEIGHTS_0")),
                ) else {
                    continue;
                };
                if ja >= self.src.doc.accessors().len() || wa >= self.src.doc.accessors().len() {
                    continue;
                }
                let js = read_u32(&self.src.accessor(ja)?, &self.src.buffers, 4, "JOINTS_0")?;
                let ws = self.src.floats(wa, &[4], "WEIGHTS_0")?;
                let joints: Vec<[u16; 4]> = js
                    .chunks_exact(4)
                    .map(|c| [c[0] as u16, c[1] as u16, c[2] as u16, c[3] as u16])
                    .collect();
                let mut weights: Vec<[f32; 4]> = ws
                    .chunks_exact(4)
                    .map(|c| [c[0], c[1], c[2], c[3]].map(|w| w.max(0.0)))
                    .collect();
                for w in &mut weights {
                    if w.iter().sum::<f32>() <= 0.0 {
                        *w = [1.0, 0.0, 0.0, 0.0];
                    }
                }
                let (j2, w2) = self.influences(
                    &joints,
                    &weights,
                    joint_count.max(js.iter().map(|&j| j as usize + 1).max().unwrap_or(0)),
                );
                let a = &mut self.json["meshes"][mesh]["primitives"][p]["attributes"];
                a["JOINTS_0"] = json!(j2);
                a["WEIGHTS_0"] = json!(w2);
            }
        }
        Ok(())
    }

    /// Removes the skins the edits orphaned, their joint nodes that nothing
    /// else needs (and empty ancestors left behind), the channels on
    /// removed nodes and animations left empty.
    fn prune_orphans(&mut self) {
        let used_skins: BTreeSet<usize> = array(&self.json, "nodes")
            .iter()
            .filter_map(|n| index_of(n.get("skin")))
            .collect();
        let dead_skins: BTreeSet<usize> = self
            .orphaned_skins
            .iter()
            .copied()
            .filter(|s| !used_skins.contains(s))
            .collect();
        let skins = array(&self.json, "skins").to_vec();
        let joints_of = |s: usize| -> Vec<usize> {
            skins[s]["joints"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|v| v.as_u64().map(|x| x as usize))
                        .collect()
                })
                .unwrap_or_default()
        };
        let mut live_joints = BTreeSet::new();
        for s in 0..skins.len() {
            if !dead_skins.contains(&s) {
                live_joints.extend(joints_of(s));
            }
        }
        let mut candidates = BTreeSet::new();
        for &s in &dead_skins {
            candidates.extend(
                joints_of(s)
                    .into_iter()
                    .filter(|j| !live_joints.contains(j)),
            );
        }
        let nodes = array(&self.json, "nodes").to_vec();
        let nn = nodes.len();
        let children = |n: usize| -> Vec<usize> {
            nodes[n]["children"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|v| v.as_u64().map(|x| x as usize))
                        .filter(|&c| c < nn)
                        .collect()
                })
                .unwrap_or_default()
        };
        let mut parent = vec![None; nn];
        for n in 0..nn {
            for c in children(n) {
                parent[c] = Some(n);
            }
        }
        let plain = |n: usize| -> bool {
            let o = &nodes[n];
            o.get("mesh").is_none()
                && o.get("camera").is_none()
                && o.get("extensions").is_none()
                && o.get("skin").is_none()
                && !live_joints.contains(&n)
        };
        // A node goes when it is plain and all its children go; joints of
        // dead skins start the search, empty ancestors follow.
        let mut removed = vec![false; nn];
        fn removable(
            n: usize,
            plain: &dyn Fn(usize) -> bool,
            children: &dyn Fn(usize) -> Vec<usize>,
            memo: &mut HashMap<usize, bool>,
        ) -> bool {
            if let Some(&r) = memo.get(&n) {
                return r;
            }
            let r = plain(n)
                && children(n)
                    .into_iter()
                    .all(|c| removable(c, plain, children, memo));
            memo.insert(n, r);
            r
        }
        let mut memo = HashMap::new();
        let mut frontier: Vec<usize> = candidates.iter().copied().filter(|&n| n < nn).collect();
        while let Some(n) = frontier.pop() {
            if removed[n] || !removable(n, &plain, &children, &mut memo) {
                continue;
            }
            let mut stack = vec![n];
            while let Some(m) = stack.pop() {
                if !removed[m] {
                    removed[m] = true;
                    stack.extend(children(m));
                }
            }
            // An ancestor left with no children and no role goes too.
            if let Some(p) = parent[n] {
                let left = children(p).into_iter().filter(|&c| !removed[c]).count();
                if left == 0 && plain(p) {
                    memo.insert(p, true);
                    frontier.push(p);
                }
            }
        }
        self.remove_nodes(&removed);
        self.remove_skins(&dead_skins);
        // Animations left without channels, and samplers nothing uses.
        let anims = array_mut(&mut self.json, "animations");
        for a in anims.iter_mut() {
            let chs = a["channels"].as_array().cloned().unwrap_or_default();
            let samplers = a["samplers"].as_array().cloned().unwrap_or_default();
            let mut map = vec![None; samplers.len()];
            let mut kept = Vec::new();
            for c in &chs {
                if let Some(s) = index_of(c.get("sampler")).filter(|&s| s < samplers.len()) {
                    if map[s].is_none() {
                        map[s] = Some(kept.len());
                        kept.push(samplers[s].clone());
                    }
                }
            }
            let chs: Vec<Value> = chs
                .into_iter()
                .filter_map(|mut c| {
                    let s =
                        index_of(c.get("sampler")).and_then(|s| map.get(s).copied().flatten())?;
                    c["sampler"] = json!(s);
                    Some(c)
                })
                .collect();
            a["channels"] = Value::Array(chs);
            a["samplers"] = Value::Array(kept);
        }
        anims.retain(|a| a["channels"].as_array().is_some_and(|c| !c.is_empty()));
    }

    fn remove_nodes(&mut self, removed: &[bool]) {
        if !removed.iter().any(|&r| r) {
            return;
        }
        let mut map = vec![None; removed.len()];
        let mut k = 0;
        for (i, r) in removed.iter().enumerate() {
            if !r {
                map[i] = Some(k);
                k += 1;
            }
        }
        let remap_list = |v: &mut Value| {
            if let Some(list) = v.as_array_mut() {
                let out: Vec<Value> = list
                    .iter()
                    .filter_map(|x| index_of(Some(x)).and_then(|i| map.get(i).copied().flatten()))
                    .map(|i| json!(i))
                    .collect();
                *list = out;
            }
        };
        let nodes = array_mut(&mut self.json, "nodes");
        let mut kept = Vec::new();
        for (i, mut n) in std::mem::take(nodes).into_iter().enumerate() {
            if removed[i] {
                continue;
            }
            if let Some(c) = n.get_mut("children") {
                remap_list(c);
                if c.as_array().is_some_and(Vec::is_empty) {
                    n.as_object_mut().map(|o| o.remove("children"));
                }
            }
            kept.push(n);
        }
        *nodes = kept;
        for s in array_mut(&mut self.json, "scenes").iter_mut() {
            if let Some(list) = s.get_mut("nodes") {
                remap_list(list);
            }
        }
        for s in array_mut(&mut self.json, "skins").iter_mut() {
            if let Some(list) = s.get_mut("joints") {
                remap_list(list);
            }
            match index_of(s.get("skeleton")).map(|i| map.get(i).copied().flatten()) {
                Some(Some(i)) => s["skeleton"] = json!(i),
                Some(None) => {
                    s.as_object_mut().map(|o| o.remove("skeleton"));
                }
                None => {}
            }
        }
        for a in array_mut(&mut self.json, "animations").iter_mut() {
            if let Some(chs) = a.get_mut("channels").and_then(Value::as_array_mut) {
                chs.retain_mut(|c| {
                    match index_of(c["target"].get("node")).map(|i| map.get(i).copied().flatten()) {
                        Some(Some(i)) => {
                            c["target"]["node"] = json!(i);
                            true
                        }
                        Some(None) => false,
                        None => true,
                    }
                });
            }
        }
        self.added = self
            .added
            .iter()
            .map(|j| j.iter().filter_map(|&i| map[i]).collect())
            .collect();
        self.bound_nodes = self.bound_nodes.iter().filter_map(|&i| map[i]).collect();
    }

    fn remove_skins(&mut self, dead: &BTreeSet<usize>) {
        if dead.is_empty() {
            return;
        }
        let n = array(&self.json, "skins").len();
        let mut map = vec![None; n];
        let mut k = 0;
        for (i, slot) in map.iter_mut().enumerate() {
            if !dead.contains(&i) {
                *slot = Some(k);
                k += 1;
            }
        }
        let skins = array_mut(&mut self.json, "skins");
        let kept: Vec<Value> = std::mem::take(skins)
            .into_iter()
            .enumerate()
            .filter(|(i, _)| !dead.contains(i))
            .map(|x| x.1)
            .collect();
        *skins = kept;
        for node in array_mut(&mut self.json, "nodes").iter_mut() {
            if let Some(s) = index_of(node.get("skin")) {
                match map.get(s).copied().flatten() {
                    Some(i) => node["skin"] = json!(i),
                    None => {
                        node.as_object_mut().map(|o| o.remove("skin"));
                    }
                }
            }
        }
    }

    /// Images given by URI become buffer views of the output's buffer.
    fn embed_images(&mut self) {
        let images = self.src.images.clone();
        for (i, img) in images.into_iter().enumerate() {
            let Some((bytes, mime)) = img else { continue };
            let view = self.view(&bytes, None);
            if let Some(o) = self.json["images"][i].as_object_mut() {
                o.remove("uri");
                o.insert("bufferView".into(), json!(view));
                o.insert("mimeType".into(), json!(mime));
            }
        }
    }

    /// One binary buffer holding every buffer view still used, unused
    /// accessors, views and samplers dropped, empty arrays removed.
    fn pack(&mut self) -> Result<(Value, Vec<u8>)> {
        let json = &mut self.json;
        // --- Accessors in use.
        let n_acc = array(json, "accessors").len();
        let mut acc_used = vec![false; n_acc];
        let mark = |v: Option<&Value>, used: &mut Vec<bool>| {
            if let Some(i) = index_of(v) {
                if i < used.len() {
                    used[i] = true;
                }
            }
        };
        for m in array(json, "meshes") {
            for p in m["primitives"].as_array().map(Vec::as_slice).unwrap_or(&[]) {
                if let Some(a) = p["attributes"].as_object() {
                    for v in a.values() {
                        mark(Some(v), &mut acc_used);
                    }
                }
                mark(p.get("indices"), &mut acc_used);
                for t in p["targets"].as_array().map(Vec::as_slice).unwrap_or(&[]) {
                    if let Some(t) = t.as_object() {
                        for v in t.values() {
                            mark(Some(v), &mut acc_used);
                        }
                    }
                }
            }
        }
        for s in array(json, "skins") {
            mark(s.get("inverseBindMatrices"), &mut acc_used);
        }
        for a in array(json, "animations") {
            for s in a["samplers"].as_array().map(Vec::as_slice).unwrap_or(&[]) {
                mark(s.get("input"), &mut acc_used);
                mark(s.get("output"), &mut acc_used);
            }
        }
        for n in array(json, "nodes") {
            if let Some(a) = n["extensions"]["EXT_mesh_gpu_instancing"]["attributes"].as_object() {
                for v in a.values() {
                    mark(Some(v), &mut acc_used);
                }
            }
        }
        let acc_map = compact(&acc_used);
        let accessors: Vec<Value> = array(json, "accessors")
            .iter()
            .enumerate()
            .filter(|(i, _)| acc_used[*i])
            .map(|x| x.1.clone())
            .collect();
        // --- Views in use.
        let n_views = array(json, "bufferViews").len();
        let mut view_used = vec![false; n_views];
        for a in &accessors {
            mark(a.get("bufferView"), &mut view_used);
            mark(a["sparse"]["indices"].get("bufferView"), &mut view_used);
            mark(a["sparse"]["values"].get("bufferView"), &mut view_used);
        }
        for img in array(json, "images") {
            mark(img.get("bufferView"), &mut view_used);
        }
        let view_map = compact(&view_used);
        // --- One buffer.
        let mut bin: Vec<u8> = Vec::new();
        let mut views = Vec::new();
        for (i, v) in array(json, "bufferViews").iter().enumerate() {
            if !view_used[i] {
                continue;
            }
            let buffer = index_of(v.get("buffer")).unwrap_or(0);
            let offset = index_of(v.get("byteOffset")).unwrap_or(0);
            let length = index_of(v.get("byteLength")).unwrap_or(0);
            let data: &[u8] = if buffer == self.src.buffers.len() {
                &self.new_bin
            } else {
                self.src
                    .buffers
                    .get(buffer)
                    .map(Vec::as_slice)
                    .unwrap_or(&[])
            };
            let bytes = offset
                .checked_add(length)
                .and_then(|end| data.get(offset..end))
                .ok_or_else(|| {
                    Error::format(format!(
                        "buffer view {i} reads past its buffer; the file is truncated or corrupt"
                    ))
                })?;
            // Keep the view's alignment modulo 4 (accessor offsets inside
            // it rely on it).
            while bin.len() % 4 != offset % 4 {
                bin.push(0);
            }
            let mut nv = v.clone();
            nv["buffer"] = json!(0);
            nv["byteOffset"] = json!(bin.len());
            if bin.is_empty() {
                nv.as_object_mut().map(|o| o.remove("byteOffset"));
            }
            bin.extend_from_slice(bytes);
            views.push(nv);
        }
        while bin.len() % 4 != 0 {
            bin.push(0);
        }
        let remap = |v: &mut Value, key: &str, map: &[Option<usize>]| {
            if let Some(i) = index_of(v.get(key)) {
                match map.get(i).copied().flatten() {
                    Some(k) => v[key] = json!(k),
                    None => {
                        v.as_object_mut().map(|o| o.remove(key));
                    }
                }
            }
        };
        let mut accessors = accessors;
        for a in &mut accessors {
            remap(a, "bufferView", &view_map);
            if a.get("sparse").is_some() {
                remap(&mut a["sparse"]["indices"], "bufferView", &view_map);
                remap(&mut a["sparse"]["values"], "bufferView", &view_map);
            }
        }
        for img in array_mut(json, "images").iter_mut() {
            remap(img, "bufferView", &view_map);
        }
        for m in array_mut(json, "meshes").iter_mut() {
            for p in m
                .get_mut("primitives")
                .and_then(Value::as_array_mut)
                .map(|v| v.as_mut_slice())
                .unwrap_or(&mut [])
            {
                if let Some(a) = p.get_mut("attributes").and_then(Value::as_object_mut) {
                    for v in a.values_mut() {
                        if let Some(k) = index_of(Some(v)).and_then(|i| acc_map[i]) {
                            *v = json!(k);
                        }
                    }
                }
                remap(p, "indices", &acc_map);
                for t in p
                    .get_mut("targets")
                    .and_then(Value::as_array_mut)
                    .map(|v| v.as_mut_slice())
                    .unwrap_or(&mut [])
                {
                    if let Some(t) = t.as_object_mut() {
                        for v in t.values_mut() {
                            if let Some(k) = index_of(Some(v)).and_then(|i| acc_map[i]) {
                                *v = json!(k);
                            }
                        }
                    }
                }
            }
        }
        for s in array_mut(json, "skins").iter_mut() {
            remap(s, "inverseBindMatrices", &acc_map);
        }
        for a in array_mut(json, "animations").iter_mut() {
            for s in a
                .get_mut("samplers")
                .and_then(Value::as_array_mut)
                .map(|v| v.as_mut_slice())
                .unwrap_or(&mut [])
            {
                remap(s, "input", &acc_map);
                remap(s, "output", &acc_map);
            }
        }
        for n in array_mut(json, "nodes").iter_mut() {
            if let Some(a) = n
                .pointer_mut("/extensions/EXT_mesh_gpu_instancing/attributes")
                .and_then(Value::as_object_mut)
            {
                for v in a.values_mut() {
                    if let Some(k) = index_of(Some(v)).and_then(|i| acc_map[i]) {
                        *v = json!(k);
                    }
                }
            }
            n.as_object_mut().map(|o| o.remove("__limber"));
        }
        // --- Samplers in use.
        let n_samplers = array(json, "samplers").len();
        let mut sampler_used = vec![false; n_samplers];
        for t in array(json, "textures") {
            mark(t.get("sampler"), &mut sampler_used);
        }
        let sampler_map = compact(&sampler_used);
        let samplers: Vec<Value> = array(json, "samplers")
            .iter()
            .enumerate()
            .filter(|(i, _)| sampler_used[*i])
            .map(|x| x.1.clone())
            .collect();
        for t in array_mut(json, "textures").iter_mut() {
            remap(t, "sampler", &sampler_map);
        }
        let obj = json
            .as_object_mut()
            .ok_or_else(|| Error::format("glTF root is not an object"))?;
        obj.insert("accessors".into(), Value::Array(accessors));
        obj.insert("bufferViews".into(), Value::Array(views));
        obj.insert("samplers".into(), Value::Array(samplers));
        obj.insert(
            "buffers".into(),
            if bin.is_empty() {
                json!([])
            } else {
                json!([{"byteLength": bin.len()}])
            },
        );
        // glTF arrays may not be empty.
        obj.retain(|_, v| !v.as_array().is_some_and(Vec::is_empty));
        if obj.get("extensionsUsed").is_none() {
            obj.remove("extensionsRequired");
        }
        Ok((json.clone(), bin))
    }
}

/// Old index -> new index for the kept entries.
fn compact(used: &[bool]) -> Vec<Option<usize>> {
    let mut k = 0;
    used.iter()
        .map(|&u| {
            u.then(|| {
                k += 1;
                k - 1
            })
        })
        .collect()
}

/// GLB container (glTF 2.0 section 4.4).
fn glb(json: &Value, bin: &[u8]) -> Result<Vec<u8>> {
    let mut text = serde_json::to_vec(json)
        .map_err(|e| Error::input(format!("cannot encode glTF JSON: {e}")))?;
    while text.len() % 4 != 0 {
        text.push(b' ');
    }
    let total = 12 + 8 + text.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    let total32 = u32::try_from(total).map_err(|_| {
        Error::input(format!(
            "the output needs {total} bytes, over GLB's 4 GiB limit"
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
        out.extend_from_slice(bin);
    }
    Ok(out)
}

/// Rows `rows` of a flat array of `n`-component elements.
fn gather(values: &[f32], n: usize, rows: &[usize]) -> Vec<f32> {
    rows.iter()
        .flat_map(|&r| {
            values
                .get(r * n..(r + 1) * n)
                .map(<[f32]>::to_vec)
                .unwrap_or_else(|| vec![0.0; n])
        })
        .collect()
}

/// For each output vertex, the group of output vertices whose source
/// corners shared a position (and, when the file has normals, a normal):
/// the file's smoothing, which re-derived normals keep.
fn smoothing_groups(src_index: &[usize], positions: &[f32], normals: Option<&[f32]>) -> Vec<usize> {
    let key = |s: usize| -> (u32, u32, u32, i32, i32, i32) {
        let p = &positions[s * 3..s * 3 + 3];
        let n = normals.map_or([0.0; 3], |n| [n[s * 3], n[s * 3 + 1], n[s * 3 + 2]]);
        let q = |x: f32| (x * 1000.0).round() as i32;
        (
            p[0].to_bits(),
            p[1].to_bits(),
            p[2].to_bits(),
            q(n[0]),
            q(n[1]),
            q(n[2]),
        )
    };
    let mut ids: BTreeMap<(u32, u32, u32, i32, i32, i32), usize> = BTreeMap::new();
    src_index
        .iter()
        .map(|&s| {
            let n = ids.len();
            *ids.entry(key(s)).or_insert(n)
        })
        .collect()
}

/// Area-weighted vertex normals accumulated over smoothing groups.
fn vertex_normals(positions: &[Vec3], tris: &[[usize; 3]], groups: &[usize]) -> Vec<Vec3> {
    let ng = groups.iter().max().map_or(0, |m| m + 1);
    let mut acc = vec![glam::DVec3::ZERO; ng];
    for t in tris {
        let [a, b, c] = t.map(|v| positions[v].as_dvec3());
        let n = (b - a).cross(c - a);
        for &v in t {
            acc[groups[v]] += n;
        }
    }
    groups
        .iter()
        .map(|&g| acc[g].normalize_or_zero().as_vec3())
        .map(|n| if n == Vec3::ZERO { Vec3::Z } else { n })
        .collect()
}

/// Tangents from UVs (Lengyel's per-triangle method, accumulated per
/// vertex, orthogonalised against the normal; handedness from the
/// bitangent); vertices without UVs or with degenerate UVs keep their old
/// tangent projected onto the new normal.
fn vertex_tangents(
    positions: &[Vec3],
    tris: &[[usize; 3]],
    normals: &[Vec3],
    uvs: Option<&[f32]>,
    old: &[f32],
) -> Vec<f32> {
    let n = positions.len();
    let mut t_acc = vec![glam::DVec3::ZERO; n];
    let mut b_acc = vec![glam::DVec3::ZERO; n];
    if let Some(uv) = uvs {
        for t in tris {
            let [a, b, c] = *t;
            let (p0, p1, p2) = (
                positions[a].as_dvec3(),
                positions[b].as_dvec3(),
                positions[c].as_dvec3(),
            );
            let uv_of = |v: usize| glam::DVec2::new(uv[v * 2] as f64, uv[v * 2 + 1] as f64);
            let (w0, w1, w2) = (uv_of(a), uv_of(b), uv_of(c));
            let (e1, e2) = (p1 - p0, p2 - p0);
            let (d1, d2) = (w1 - w0, w2 - w0);
            let det = d1.x * d2.y - d2.x * d1.y;
            if det.abs() < 1e-20 {
                continue;
            }
            let r = 1.0 / det;
            let tangent = (e1 * d2.y - e2 * d1.y) * r;
            let bitangent = (e2 * d1.x - e1 * d2.x) * r;
            for &v in t {
                t_acc[v] += tangent;
                b_acc[v] += bitangent;
            }
        }
    }
    let mut out = Vec::with_capacity(n * 4);
    for v in 0..n {
        let nrm = normals[v].as_dvec3();
        let o = Vec4::from_slice(&old[v * 4..v * 4 + 4]);
        let raw = if t_acc[v].length_squared() > 0.0 {
            t_acc[v]
        } else {
            o.truncate().as_dvec3()
        };
        let t = (raw - nrm * nrm.dot(raw)).normalize_or_zero();
        let t = if t == glam::DVec3::ZERO {
            nrm.any_orthonormal_vector()
        } else {
            t
        };
        let w = if t_acc[v].length_squared() > 0.0 {
            if nrm.cross(t).dot(b_acc[v]) < 0.0 {
                -1.0
            } else {
                1.0
            }
        } else if o.w < 0.0 {
            -1.0
        } else {
            1.0
        };
        out.extend([t.x as f32, t.y as f32, t.z as f32, w]);
    }
    out
}

/// Test access: parse a file from memory as a [`Source`].
#[cfg(test)]
pub(crate) fn source_from_slice(bytes: &[u8]) -> Result<Source> {
    let resolver = Resolver::new(None, ReadOptions::default());
    let parsed = super::gltf_read::read(bytes, &resolver)?;
    Source::from_parsed(parsed, &resolver)
}
