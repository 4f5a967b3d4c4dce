//! Skeletons, poses, forward kinematics, linear blend skinning with the root
//! factored out, sparse top-K weights, the MorphGS morphology
//! parameterisation and Blender's bone conventions ([`blender`]).

pub mod blender;
pub mod fk;
pub mod lbs;
pub mod morph;
pub mod rbf;
pub mod rot;
pub mod tree;

pub use fk::{FkRig, FkTape, Pose, PoseGrad, PoseTape, Rotations};
pub use lbs::SparseWeights;
pub use rot::{Affine, M3, V3};

use glam::Mat4;

use crate::error::{Error, Result};

/// A bone hierarchy in armature space (Blender Z up).
///
/// Invariants (checked by [`Skeleton::new`]): names unique and non-empty,
/// `parents[i] < i` for every non-root bone (bones sorted parents first),
/// rest matrices finite. `armature_from_bone_rest[i]` maps bone-local
/// coordinates of bone `i` at rest to armature space; its translation is the
/// bone's head.
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    pub names: Vec<String>,
    pub parents: Vec<Option<usize>>,
    pub armature_from_bone_rest: Vec<Mat4>,
}

impl Skeleton {
    /// Validates and builds a skeleton.
    pub fn new(
        names: Vec<String>,
        parents: Vec<Option<usize>>,
        armature_from_bone_rest: Vec<Mat4>,
    ) -> Result<Self> {
        let n = names.len();
        if n == 0 {
            return Err(Error::input("skeleton has no bones"));
        }
        if parents.len() != n || armature_from_bone_rest.len() != n {
            return Err(Error::input(format!(
                "skeleton arrays disagree: {n} names, {} parents, {} rest matrices",
                parents.len(),
                armature_from_bone_rest.len()
            )));
        }
        let mut seen = std::collections::HashSet::new();
        for (i, name) in names.iter().enumerate() {
            if name.is_empty() {
                return Err(Error::input(format!("bone {i} has an empty name")));
            }
            if !seen.insert(name.as_str()) {
                return Err(Error::input(format!("bone name {name:?} is used twice")));
            }
        }
        for (i, p) in parents.iter().enumerate() {
            if let Some(p) = *p {
                if p >= i {
                    return Err(Error::input(format!(
                        "bone {i} ({:?}) has parent {p}; bones must be sorted parents first",
                        names[i]
                    )));
                }
            }
        }
        if let Some(i) = armature_from_bone_rest.iter().position(|m| !m.is_finite()) {
            return Err(Error::input(format!(
                "bone {i} has a non-finite rest matrix"
            )));
        }
        Ok(Self {
            names,
            parents,
            armature_from_bone_rest,
        })
    }

    /// Number of bones.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Always false for a validated skeleton; present for clippy.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Children of every bone, increasing index order ([`tree::children`]).
    pub fn children(&self) -> Vec<Vec<usize>> {
        tree::children(&self.parents)
    }

    /// Depth of every bone, roots 0 ([`tree::depths`]).
    pub fn depths(&self) -> Vec<usize> {
        tree::depths(&self.parents)
    }

    /// Edges between bones `a` and `b` on the tree, `None` across trees.
    pub fn tree_distance(&self, a: usize, b: usize) -> Option<usize> {
        tree::tree_distance(&self.parents, &self.depths(), a, b)
    }

    /// Maximal single-child chains ([`tree::chains`]).
    pub fn chains(&self) -> Vec<Vec<usize>> {
        tree::chains(&self.parents)
    }

    /// Rest head (joint) positions: the rest matrices' translations.
    pub fn rest_heads(&self) -> Vec<glam::Vec3> {
        self.armature_from_bone_rest
            .iter()
            .map(|m| m.w_axis.truncate())
            .collect()
    }

    /// Index of the bone called `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }
}
