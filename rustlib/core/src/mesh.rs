//! Triangle meshes: validation, topology, normals, areas, surface anchors,
//! BVH closest-point queries, kNN and robust voxelisation.
//!
//! Submodules: [`topology`] (edges, adjacency, one-rings, components,
//! welding), [`surface`] (normals, areas, SFG surface anchors), [`shapes`]
//! (analytic test meshes). The most used items are re-exported here.

pub mod bvh;
pub mod knn;
pub mod shapes;
pub mod surface;
pub mod topology;
pub mod voxel;

pub use bvh::{closest_point_brute_force, Bvh, ClosestHit};
pub use knn::{knn_brute_force, KdTree, Neighbours};
pub use surface::{face_normals, triangle_areas, vertex_normals, SurfaceAnchors};
pub use topology::{
    apply_weld, connected_components, weld_by_position, Components, Topology, WeldMap,
};
pub use voxel::{voxelize, VoxelGrid, WindingNumber};

use glam::Vec3;

use crate::error::{Error, Result};

/// An indexed triangle mesh in Blender space (Z up, metres).
///
/// Invariants (checked by [`TriMesh::new`]): at least one vertex and one
/// triangle, every coordinate finite, every index `< positions.len()`.
#[derive(Debug, Clone, PartialEq)]
pub struct TriMesh {
    pub positions: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
}

impl TriMesh {
    /// Validates and builds a mesh. Errors name the first offending vertex
    /// or triangle so the user can find it.
    pub fn new(positions: Vec<Vec3>, triangles: Vec<[u32; 3]>) -> Result<Self> {
        if positions.is_empty() {
            return Err(Error::input("mesh has no vertices"));
        }
        if triangles.is_empty() {
            return Err(Error::input("mesh has no triangles (faces)"));
        }
        if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
            return Err(Error::input(format!(
                "vertex {i} has a non-finite coordinate {:?} (NaN or infinite)",
                positions[i]
            )));
        }
        let n = positions.len() as u64;
        if let Some(t) = triangles
            .iter()
            .position(|tri| tri.iter().any(|&v| v as u64 >= n))
        {
            return Err(Error::input(format!(
                "triangle {t} refers to vertex {:?}, but the mesh has only {n} vertices",
                triangles[t]
            )));
        }
        Ok(Self {
            positions,
            triangles,
        })
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// The three corner positions of triangle `t`.
    pub fn corners(&self, t: usize) -> [Vec3; 3] {
        let [a, b, c] = self.triangles[t];
        [
            self.positions[a as usize],
            self.positions[b as usize],
            self.positions[c as usize],
        ]
    }

    /// Axis-aligned bounds (min, max).
    pub fn bounds(&self) -> (Vec3, Vec3) {
        self.positions.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), &p| (lo.min(p), hi.max(p)),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_meshes_with_named_culprit() {
        let tri = vec![[0, 1, 2]];
        let p = vec![Vec3::ZERO, Vec3::X, Vec3::Y];
        assert!(TriMesh::new(p.clone(), tri.clone()).is_ok());
        assert!(TriMesh::new(vec![], tri.clone()).is_err());
        assert!(TriMesh::new(p.clone(), vec![]).is_err());
        let mut nan = p.clone();
        nan[1].x = f32::NAN;
        let e = TriMesh::new(nan, tri.clone()).unwrap_err();
        assert!(e.to_string().contains("vertex 1"), "{e}");
        let e = TriMesh::new(p, vec![[0, 1, 3]]).unwrap_err();
        assert!(e.to_string().contains("triangle 0"), "{e}");
    }
}
