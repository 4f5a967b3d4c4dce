//! Dense skeleton initialisation (RfM Sec. 4.1): voxelise, smooth with a 3D
//! Gaussian (Eq. 5), binarise at 0.5, thin to the Lee-Kashyap-Chu medial
//! skeleton, take voxel centres as joints, connect them by Prim's minimum
//! spanning tree, root the tree at the joint nearest the centre of mass and
//! resample chains to a minimum spacing `d_min`.

use glam::Vec3;

use super::resample::{resample_chains, JointTree};
use super::Config;
use crate::error::{Error, Result};
use crate::graph::{mst_points, root_tree};
use crate::job::Job;
use crate::mesh::{voxelize, TriMesh};
use crate::volume::{smooth_and_binarize, thin_lee, GaussianConfig, VoxelGrid};

/// Above this many skeleton voxels the O(n^2) Prim over the complete graph
/// would dominate the run; the user is told to lower the resolution.
const MAX_SKELETON_VOXELS: usize = 60_000;

/// The normalised frame of the paper: `p_norm = (p - centre) * scale`, the
/// mesh's longest bounding-box side spanning 2 (the [-1, 1] cube).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalisedFrame {
    pub centre: Vec3,
    pub scale: f32,
}

impl NormalisedFrame {
    /// The frame of a mesh. Fails on a mesh with zero extent.
    pub fn of_mesh(mesh: &TriMesh) -> Result<Self> {
        let (lo, hi) = mesh.bounds();
        let side = (hi - lo).max_element();
        if !(side > 0.0 && side.is_finite()) {
            return Err(Error::input(
                "the mesh has zero size: all vertices coincide",
            ));
        }
        Ok(Self {
            centre: (lo + hi) * 0.5,
            scale: 2.0 / side,
        })
    }
    /// Object space to normalised units.
    pub fn to_norm(&self, p: Vec3) -> Vec3 {
        (p - self.centre) * self.scale
    }
    /// Normalised units back to object space.
    pub fn from_norm(&self, p: Vec3) -> Vec3 {
        p / self.scale + self.centre
    }
}

/// The dense skeleton and what it took to build it (for the report).
#[derive(Debug, Clone)]
pub struct DenseSkeleton {
    /// Joints in normalised units, parents first, root first.
    pub tree: JointTree,
    pub occupied_voxels: usize,
    pub skeleton_voxels: usize,
    /// Solid centre of mass (normalised units) the root was chosen by.
    pub centre_of_mass: Vec3,
}

/// Builds the dense skeleton of `mesh_norm` (already in normalised units).
pub fn build(mesh_norm: &TriMesh, config: &Config, job: &Job) -> Result<DenseSkeleton> {
    let sigma = config.smoothing_sigma;
    // Room for the Gaussian's support so smoothing never clips at the border.
    let padding = (4.0 * sigma).ceil() as usize + 2;
    let solid = voxelize(mesh_norm, config.voxel_resolution, padding, job)?;
    let occupied_voxels = solid.occupied_count();
    if occupied_voxels == 0 {
        return Err(Error::input(format!(
            "the mesh encloses no volume at voxel resolution {}: it is too thin or open to voxelise; \
             raise voxel_resolution or close the mesh",
            config.voxel_resolution
        )));
    }
    let grid = VoxelGrid::new(solid.dims, solid.origin, solid.cell, solid.occupied)?;
    let centre_of_mass = {
        let centres = grid.set_voxel_centres();
        centres.iter().fold(Vec3::ZERO, |a, &b| a + b) / centres.len() as f32
    };
    job.checkpoint()?;
    job.stage("dense skeleton: smoothing");
    let gauss = GaussianConfig {
        sigma_voxels: sigma,
        threshold: config.binarize_threshold,
        ..GaussianConfig::default()
    };
    let closed = smooth_and_binarize(&grid, &gauss, job)?;
    if closed.count_set() == 0 {
        return Err(Error::input(format!(
            "after Gaussian smoothing (sigma {sigma} voxels) nothing is left: every part of the mesh is \
             thinner than about {:.1} voxels at resolution {}; raise voxel_resolution or lower smoothing_sigma",
            1.4 * sigma,
            config.voxel_resolution
        )));
    }
    job.stage("dense skeleton: medial thinning");
    let skeleton = thin_lee(&closed, job)?;
    let points = skeleton.set_voxel_centres();
    if points.is_empty() {
        return Err(Error::numerical("medial thinning left no voxels"));
    }
    if points.len() > MAX_SKELETON_VOXELS {
        return Err(Error::input(format!(
            "the medial skeleton has {} voxels (more than {MAX_SKELETON_VOXELS}); lower voxel_resolution",
            points.len()
        )));
    }
    job.stage("dense skeleton: spanning tree");
    let root = points
        .iter()
        .enumerate()
        .min_by(|a, b| {
            (*a.1 - centre_of_mass)
                .length_squared()
                .total_cmp(&(*b.1 - centre_of_mass).length_squared())
        })
        .map(|(i, _)| i)
        .unwrap_or(0);
    let tree = if points.len() == 1 {
        JointTree {
            positions: points.clone(),
            parents: vec![None],
        }
    } else {
        let edges = mst_points(&points)?;
        let rooted = root_tree(points.len(), &edges, root)?;
        reorder_parents_first(&points, &rooted.parent, root)
    };
    job.checkpoint()?;
    let (tree, _) = resample_chains(&tree, config.d_min);
    Ok(DenseSkeleton {
        tree,
        occupied_voxels,
        skeleton_voxels: points.len(),
        centre_of_mass,
    })
}

/// Reorders a rooted tree (`parents[i]` any order) breadth-first from the
/// root so that parents precede children, children in index order.
pub fn reorder_parents_first(points: &[Vec3], parents: &[Option<usize>], root: usize) -> JointTree {
    let n = parents.len();
    let mut children = vec![Vec::new(); n];
    for (i, p) in parents.iter().enumerate() {
        if let Some(p) = *p {
            children[p].push(i);
        }
    }
    let mut order = Vec::with_capacity(n);
    let mut new_index = vec![usize::MAX; n];
    let mut queue = std::collections::VecDeque::from([root]);
    while let Some(v) = queue.pop_front() {
        new_index[v] = order.len();
        order.push(v);
        queue.extend(children[v].iter().copied());
    }
    JointTree {
        positions: order.iter().map(|&v| points[v]).collect(),
        parents: order
            .iter()
            .map(|&v| parents[v].map(|p| new_index[p]))
            .collect(),
    }
}
