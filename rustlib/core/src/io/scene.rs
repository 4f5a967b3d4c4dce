//! Plain scene data exchanged with glTF files, in Blender space (Z up,
//! metres, characters facing -Y). glTF's Y-up is converted when reading and
//! writing, never here.

use glam::{Mat4, Quat, Vec3};

use crate::error::{Error, Result};

/// Everything Limber reads from or writes to a glTF file.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scene {
    pub meshes: Vec<MeshData>,
    pub skeletons: Vec<SkeletonData>,
    pub clips: Vec<Clip>,
    pub point_sets: Vec<PointSet>,
}

/// One triangle mesh (a glTF mesh's triangle primitives merged, vertices
/// kept in file order so counts and order survive a round trip).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MeshData {
    pub name: String,
    /// Mesh-local positions.
    pub positions: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
    pub normals: Option<Vec<Vec3>>,
    /// Texture coordinates, glTF convention (v down); one set.
    pub uvs: Option<Vec<[f32; 2]>>,
    /// Linear RGBA vertex colours (COLOR_0).
    pub colors: Option<Vec<[f32; 4]>>,
    /// Morph targets: per-vertex position offsets with names.
    pub morph_targets: Vec<MorphTarget>,
    /// Default morph weights (glTF `mesh.weights`), one per target.
    pub morph_weights: Vec<f32>,
    pub skin: Option<SkinBinding>,
    /// Node transform of the mesh at rest.
    pub world_from_mesh: Mat4,
}

/// One scene mesh's share of several meshes merged into one (vertices
/// concatenated in scene-mesh order), as the pipelines that take a whole
/// character merge its meshes and split their results back.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct MeshPart {
    /// Index into the source's [`Scene::meshes`].
    pub mesh: usize,
    pub name: String,
    /// Its first vertex in the merged mesh.
    pub first_vertex: usize,
    pub vertex_count: usize,
}

/// A named set of per-vertex position offsets.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MorphTarget {
    pub name: String,
    pub position_deltas: Vec<Vec3>,
}

/// Skin of a mesh: which skeleton, and up to four influences per vertex.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SkinBinding {
    /// Index into [`Scene::skeletons`].
    pub skeleton: usize,
    /// Joint indices (into that skeleton's bones) per vertex.
    pub joints: Vec<[u16; 4]>,
    /// Weights per vertex, summing to one where the vertex is skinned.
    pub weights: Vec<[f32; 4]>,
}

/// A joint hierarchy (a glTF skin and its joint nodes).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SkeletonData {
    pub name: String,
    pub joint_names: Vec<String>,
    /// Parent joint of each joint, `None` for roots. Sorted parents first.
    pub parents: Vec<Option<usize>>,
    /// Rest local transform of each joint relative to its parent (or to the
    /// skeleton's world for roots), as translation / rotation / scale.
    pub rest_local: Vec<Trs>,
    /// glTF inverse bind matrices: bind_from_world per joint.
    pub bind_from_world: Vec<Mat4>,
}

/// Translation, rotation, scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trs {
    pub translation: Vec3,
    pub rotation: Quat,
    pub scale: Vec3,
}

impl Default for Trs {
    fn default() -> Self {
        Self {
            translation: Vec3::ZERO,
            rotation: Quat::IDENTITY,
            scale: Vec3::ONE,
        }
    }
}

impl Trs {
    /// The matrix `T * R * S`.
    pub fn matrix(&self) -> Mat4 {
        Mat4::from_scale_rotation_translation(self.scale, self.rotation, self.translation)
    }
}

/// One animation clip, sampled on shared key times.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Clip {
    pub name: String,
    /// Key times in seconds, strictly increasing.
    pub times: Vec<f32>,
    pub channels: Vec<Channel>,
}

/// What one channel animates, and its values at each of the clip's times.
#[derive(Debug, Clone, PartialEq)]
pub enum Channel {
    Translation {
        skeleton: usize,
        joint: usize,
        values: Vec<Vec3>,
    },
    Rotation {
        skeleton: usize,
        joint: usize,
        values: Vec<Quat>,
    },
    Scale {
        skeleton: usize,
        joint: usize,
        values: Vec<Vec3>,
    },
    /// Morph weights of a mesh: `values[k]` has one weight per target.
    MorphWeights { mesh: usize, values: Vec<Vec<f32>> },
}

/// A coloured point set (a glTF POINTS primitive), e.g. decals.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointSet {
    pub name: String,
    /// World-space positions (Blender space), whether or not the set has a
    /// parent mesh.
    pub positions: Vec<Vec3>,
    /// Linear RGBA per point.
    pub colors: Option<Vec<[f32; 4]>>,
    /// Index into [`Scene::meshes`] of the mesh these points belong to.
    pub parent_mesh: Option<usize>,
}

fn finite3(v: &Vec3) -> bool {
    v.is_finite()
}

fn check_len(what: &str, got: usize, want: usize) -> Result<()> {
    if got != want {
        return Err(Error::input(format!(
            "{what} has {got} entries but the mesh has {want} vertices; give one per vertex"
        )));
    }
    Ok(())
}

fn check_colors(what: &str, colors: &[[f32; 4]]) -> Result<()> {
    if let Some(i) = colors
        .iter()
        .position(|c| c.iter().any(|x| !(0.0..=1.0).contains(x)))
    {
        return Err(Error::input(format!(
            "{what}: colour {i} is {:?}; linear RGBA components must lie in [0, 1] (and not be NaN)",
            colors[i]
        )));
    }
    Ok(())
}

impl Scene {
    /// Checks every invariant the glTF writer and the pipelines rely on, and
    /// returns the first violation as an [`Error::Input`] that names the
    /// element and says how to fix it.
    ///
    /// Invariants: finite values everywhere; every mesh has vertices and at
    /// least one triangle with indices in range; per-vertex arrays (normals,
    /// uvs, colours in [0, 1], morph deltas, joints, weights) have one entry
    /// per vertex; normals non-zero; `morph_weights` empty or one per target;
    /// skinned vertices have non-negative weights with a positive sum and
    /// joint indices in range where the weight is positive; skeletons have
    /// matching array lengths, `parents[i] < i`, non-zero rotations; clip
    /// times non-empty, strictly increasing and >= 0; channels reference
    /// existing joints / morphing meshes, have one value per key time, and
    /// no two channels of a clip animate the same property; point sets are
    /// non-empty with a valid parent mesh.
    pub fn validate(&self) -> Result<()> {
        for (si, s) in self.skeletons.iter().enumerate() {
            let n = s.joint_names.len();
            let what = format!("skeleton {si} ('{}')", s.name);
            if n == 0 {
                return Err(Error::input(format!("{what} has no joints")));
            }
            if s.parents.len() != n || s.rest_local.len() != n || s.bind_from_world.len() != n {
                return Err(Error::input(format!(
                    "{what}: {n} joint names but {} parents, {} rest transforms, {} inverse bind matrices; give one of each per joint",
                    s.parents.len(),
                    s.rest_local.len(),
                    s.bind_from_world.len()
                )));
            }
            for (j, p) in s.parents.iter().enumerate() {
                if let Some(p) = *p {
                    if p >= j {
                        return Err(Error::input(format!(
                            "{what}: joint {j} has parent {p}; joints must be sorted parents first (parent index < joint index)"
                        )));
                    }
                }
            }
            for (j, t) in s.rest_local.iter().enumerate() {
                if !t.translation.is_finite()
                    || !t.rotation.is_finite()
                    || !t.scale.is_finite()
                    || t.rotation.length() < 1e-6
                {
                    return Err(Error::input(format!(
                        "{what}: rest transform of joint {j} is not finite or has a zero rotation"
                    )));
                }
            }
            if let Some(j) = s.bind_from_world.iter().position(|m| !m.is_finite()) {
                return Err(Error::input(format!(
                    "{what}: inverse bind matrix {j} is not finite"
                )));
            }
            if let Some(j) = s.bind_from_world.iter().position(|m| {
                let r = m.row(3);
                r.x.abs() > 1e-4 || r.y.abs() > 1e-4 || r.z.abs() > 1e-4 || (r.w - 1.0).abs() > 1e-4
            }) {
                return Err(Error::input(format!(
                    "{what}: inverse bind matrix {j} is not affine (last row {}); give a rigid or affine bind_from_world",
                    s.bind_from_world[j].row(3)
                )));
            }
        }
        for (mi, m) in self.meshes.iter().enumerate() {
            let what = format!("mesh {mi} ('{}')", m.name);
            let n = m.positions.len();
            if n == 0 {
                return Err(Error::input(format!("{what} has no vertices")));
            }
            if m.triangles.is_empty() {
                return Err(Error::input(format!(
                    "{what} has no triangles; store loose points as a PointSet"
                )));
            }
            if let Some(i) = m.positions.iter().position(|p| !finite3(p)) {
                return Err(Error::input(format!(
                    "{what}: position {i} is NaN or infinite"
                )));
            }
            if let Some(t) = m
                .triangles
                .iter()
                .position(|t| t.iter().any(|&v| v as usize >= n))
            {
                return Err(Error::input(format!(
                    "{what}: triangle {t} {:?} indexes past the {n} vertices",
                    m.triangles[t]
                )));
            }
            if !m.world_from_mesh.is_finite() {
                return Err(Error::input(format!(
                    "{what}: world_from_mesh is not finite"
                )));
            }
            if let Some(normals) = &m.normals {
                check_len(&format!("{what} normals"), normals.len(), n)?;
                if let Some(i) = normals
                    .iter()
                    .position(|v| !finite3(v) || v.length_squared() < 1e-20)
                {
                    return Err(Error::input(format!(
                        "{what}: normal {i} is zero, NaN or infinite"
                    )));
                }
            }
            if let Some(uvs) = &m.uvs {
                check_len(&format!("{what} uvs"), uvs.len(), n)?;
                if let Some(i) = uvs
                    .iter()
                    .position(|v| !v[0].is_finite() || !v[1].is_finite())
                {
                    return Err(Error::input(format!("{what}: uv {i} is NaN or infinite")));
                }
            }
            if let Some(colors) = &m.colors {
                check_len(&format!("{what} colors"), colors.len(), n)?;
                check_colors(&what, colors)?;
            }
            for (ti, t) in m.morph_targets.iter().enumerate() {
                check_len(
                    &format!("{what} morph target {ti} ('{}')", t.name),
                    t.position_deltas.len(),
                    n,
                )?;
                if let Some(i) = t.position_deltas.iter().position(|v| !finite3(v)) {
                    return Err(Error::input(format!(
                        "{what}: morph target {ti} delta {i} is NaN or infinite"
                    )));
                }
            }
            if !m.morph_weights.is_empty() && m.morph_weights.len() != m.morph_targets.len() {
                return Err(Error::input(format!(
                    "{what}: {} morph weights for {} morph targets; give one per target (or none for zeros)",
                    m.morph_weights.len(),
                    m.morph_targets.len()
                )));
            }
            if m.morph_weights.iter().any(|w| !w.is_finite()) {
                return Err(Error::input(format!(
                    "{what}: a morph weight is NaN or infinite"
                )));
            }
            if let Some(skin) = &m.skin {
                let skel = self.skeletons.get(skin.skeleton).ok_or_else(|| {
                    Error::input(format!(
                        "{what}: skin references skeleton {} but the scene has {}",
                        skin.skeleton,
                        self.skeletons.len()
                    ))
                })?;
                check_len(&format!("{what} skin joints"), skin.joints.len(), n)?;
                check_len(&format!("{what} skin weights"), skin.weights.len(), n)?;
                let joint_count = skel.joint_names.len();
                for (v, (js, ws)) in skin.joints.iter().zip(&skin.weights).enumerate() {
                    if ws.iter().any(|w| !w.is_finite() || *w < 0.0) {
                        return Err(Error::input(format!(
                            "{what}: vertex {v} has weights {ws:?}; weights must be finite and non-negative"
                        )));
                    }
                    if ws.iter().map(|&w| w as f64).sum::<f64>() <= 0.0 {
                        return Err(Error::input(format!(
                            "{what}: vertex {v} has no positive skin weight; bind every skinned vertex to at least one joint"
                        )));
                    }
                    for (j, w) in js.iter().zip(ws) {
                        if *w > 0.0 && *j as usize >= joint_count {
                            return Err(Error::input(format!(
                                "{what}: vertex {v} is bound to joint {j} but its skeleton has {joint_count} joints"
                            )));
                        }
                    }
                }
            }
        }
        for (ci, c) in self.clips.iter().enumerate() {
            let what = format!("clip {ci} ('{}')", c.name);
            if c.times.is_empty() {
                return Err(Error::input(format!("{what} has no key times")));
            }
            if c.times.iter().any(|t| !t.is_finite() || *t < 0.0) {
                return Err(Error::input(format!(
                    "{what}: key times must be finite and >= 0 seconds (glTF requires it)"
                )));
            }
            if c.times.windows(2).any(|w| w[1] <= w[0]) {
                return Err(Error::input(format!(
                    "{what}: key times must be strictly increasing"
                )));
            }
            let k = c.times.len();
            let mut targets: Vec<(u8, usize, usize)> = Vec::with_capacity(c.channels.len());
            for (hi, ch) in c.channels.iter().enumerate() {
                let chwhat = format!("{what} channel {hi}");
                let (kind, a, b, len, finite) = match ch {
                    Channel::Translation {
                        skeleton,
                        joint,
                        values,
                    } => (
                        0u8,
                        *skeleton,
                        *joint,
                        values.len(),
                        values.iter().all(finite3),
                    ),
                    Channel::Rotation {
                        skeleton,
                        joint,
                        values,
                    } => (
                        1,
                        *skeleton,
                        *joint,
                        values.len(),
                        values.iter().all(|q| q.is_finite() && q.length() > 1e-6),
                    ),
                    Channel::Scale {
                        skeleton,
                        joint,
                        values,
                    } => (
                        2,
                        *skeleton,
                        *joint,
                        values.len(),
                        values.iter().all(finite3),
                    ),
                    Channel::MorphWeights { mesh, values } => {
                        let mesh_data = self.meshes.get(*mesh).ok_or_else(|| {
                            Error::input(format!(
                                "{chwhat} animates mesh {mesh} but the scene has {} meshes",
                                self.meshes.len()
                            ))
                        })?;
                        let nt = mesh_data.morph_targets.len();
                        if nt == 0 {
                            return Err(Error::input(format!("{chwhat} animates morph weights of mesh {mesh}, which has no morph targets")));
                        }
                        if let Some(bad) = values.iter().position(|v| v.len() != nt) {
                            return Err(Error::input(format!(
                                "{chwhat}: key {bad} has {} weights but mesh {mesh} has {nt} morph targets",
                                values[bad].len()
                            )));
                        }
                        (
                            3,
                            *mesh,
                            0,
                            values.len(),
                            values.iter().flatten().all(|w| w.is_finite()),
                        )
                    }
                };
                if kind < 3 {
                    let skel = self.skeletons.get(a).ok_or_else(|| {
                        Error::input(format!(
                            "{chwhat} animates skeleton {a} but the scene has {}",
                            self.skeletons.len()
                        ))
                    })?;
                    if b >= skel.joint_names.len() {
                        return Err(Error::input(format!(
                            "{chwhat} animates joint {b} but skeleton {a} has {} joints",
                            skel.joint_names.len()
                        )));
                    }
                }
                if len != k {
                    return Err(Error::input(format!(
                        "{chwhat} has {len} values for {k} key times; give one per key time"
                    )));
                }
                if !finite {
                    return Err(Error::input(format!(
                        "{chwhat} holds NaN, infinite or zero-length (rotation) values"
                    )));
                }
                if targets.contains(&(kind, a, b)) {
                    return Err(Error::input(format!(
                        "{chwhat} animates the same property as an earlier channel; merge them"
                    )));
                }
                targets.push((kind, a, b));
            }
        }
        for (pi, p) in self.point_sets.iter().enumerate() {
            let what = format!("point set {pi} ('{}')", p.name);
            if p.positions.is_empty() {
                return Err(Error::input(format!("{what} has no points")));
            }
            if let Some(i) = p.positions.iter().position(|v| !finite3(v)) {
                return Err(Error::input(format!(
                    "{what}: position {i} is NaN or infinite"
                )));
            }
            if let Some(colors) = &p.colors {
                if colors.len() != p.positions.len() {
                    return Err(Error::input(format!(
                        "{what} has {} colours for {} points; give one per point",
                        colors.len(),
                        p.positions.len()
                    )));
                }
                check_colors(&what, colors)?;
            }
            if let Some(m) = p.parent_mesh {
                if m >= self.meshes.len() {
                    return Err(Error::input(format!(
                        "{what}: parent mesh {m} does not exist ({} meshes)",
                        self.meshes.len()
                    )));
                }
            }
        }
        Ok(())
    }
}
