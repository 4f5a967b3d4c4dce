//! Plain scene data exchanged with glTF files, in Blender space (Z up,
//! metres, characters facing -Y). glTF's Y-up is converted when reading and
//! writing, never here.

use glam::{Mat4, Quat, Vec3};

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
        Self { translation: Vec3::ZERO, rotation: Quat::IDENTITY, scale: Vec3::ONE }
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
    Translation { skeleton: usize, joint: usize, values: Vec<Vec3> },
    Rotation { skeleton: usize, joint: usize, values: Vec<Quat> },
    Scale { skeleton: usize, joint: usize, values: Vec<Vec3> },
    /// Morph weights of a mesh: `values[k]` has one weight per target.
    MorphWeights { mesh: usize, values: Vec<Vec<f32>> },
}

/// A coloured point set (a glTF POINTS primitive), e.g. decals.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointSet {
    pub name: String,
    pub positions: Vec<Vec3>,
    /// Linear RGBA per point.
    pub colors: Option<Vec<[f32; 4]>>,
    /// Index into [`Scene::meshes`] of the mesh these points belong to.
    pub parent_mesh: Option<usize>,
}
