//! Dense skeleton initialisation (RfM Sec. 4.1): voxelise, smooth with a 3D
//! Gaussian (Eq. 5), binarise at 0.5, thin to the Lee-Kashyap-Chu medial
//! skeleton, take voxel centres as joints, connect them by Prim's minimum
//! spanning tree, root the tree at the joint nearest the centre of mass and
//! resample chains to a minimum spacing `d_min`.

use glam::{Mat3, Mat4, Vec3};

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

/// The normalised frame of the paper: `p_norm = R (p - centre) * scale`, the
/// mesh's longest bounding-box side spanning 2 (the [-1, 1] cube).
///
/// `R` (`norm_from_object`) puts the mesh's mirror plane on normalised
/// `x = 0`, where Eq. 14's mirror pairs and the `.L`/`.R` names look for it:
/// the identity when the mesh is most symmetric across object x (Blender's
/// convention for characters), a quarter turn about z when across y, and the
/// cyclic axis permutation (normalised x, y, z = object z, x, y) when across
/// z, as in CesiumMan imported into Blender (its object turns data whose
/// up is object -y). Every `R` is a proper rotation, so skinning and cross
/// products keep their handedness. When the world's up is known
/// ([`NormalisedFrame::of_mesh_with_up`], `Input::up`) `R` also turns it
/// onto normalised +z, which Eq. 7-8's ground and gravity and the SDS
/// cameras' orbit take as up; without it they see object z (or, with the
/// mirror plane on object z, object y) as up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalisedFrame {
    pub centre: Vec3,
    pub scale: f32,
    pub norm_from_object: Mat3,
}

/// Vertices whose mirror images are looked up when choosing the mirror
/// plane (an even stride through the mesh; all vertices are the targets).
const SYMMETRY_SAMPLES: usize = 1000;

/// Another axis replaces x as the mirror axis only when its mean mirror
/// error is below this fraction of x's: Blender's x wins near-ties.
const SYMMETRY_PREFERENCE: f32 = 0.5;

/// Mean mirror errors below this fraction of the longest bounding-box side
/// count as exact symmetry (float noise), so a mesh symmetric across two
/// planes (a tube, a snake) keeps x rather than a coin toss.
const SYMMETRY_EXACT: f32 = 1e-4;

impl NormalisedFrame {
    /// A frame with axes as in object space.
    pub fn new(centre: Vec3, scale: f32) -> Self {
        Self {
            centre,
            scale,
            norm_from_object: Mat3::IDENTITY,
        }
    }

    /// The frame of a mesh: bounding-box centre and scale, axes turned so
    /// the mirror plane that fits the rest mesh best is normalised x = 0
    /// ([`mirror_axis`]). Fails on a mesh with zero extent.
    pub fn of_mesh(mesh: &TriMesh) -> Result<Self> {
        Self::of_mesh_with_up(mesh, None)
    }

    /// [`Self::of_mesh`] for a mesh whose world up is the object-space
    /// direction `up`: the mirror plane is chosen among the object axes
    /// within 30 degrees of perpendicular to `up` (the one most nearly
    /// perpendicular when none is) and turned onto normalised x = 0, and
    /// `up`, made perpendicular to the mirror axis, onto normalised +z.
    /// `None`: up unknown, the axis choice of [`Self::of_mesh`]'s docs.
    /// Fails on a mesh with zero extent or an `up` that is zero or not
    /// finite.
    pub fn of_mesh_with_up(mesh: &TriMesh, up: Option<Vec3>) -> Result<Self> {
        let (lo, hi) = mesh.bounds();
        let side = (hi - lo).max_element();
        if !(side > 0.0 && side.is_finite()) {
            return Err(Error::input(
                "the mesh has zero size: all vertices coincide",
            ));
        }
        let centre = (lo + hi) * 0.5;
        let norm_from_object = match up {
            None => match mirror_axis(&mesh.positions, centre, [true; 3]) {
                1 => Mat3::from_cols(Vec3::new(0.0, -1.0, 0.0), Vec3::X, Vec3::Z),
                2 => Mat3::from_cols(Vec3::Y, Vec3::Z, Vec3::X),
                _ => Mat3::IDENTITY,
            },
            Some(up) => {
                let up = up
                    .try_normalize()
                    .filter(|u| u.is_finite())
                    .ok_or_else(|| {
                        Error::input("the up direction must be a finite, non-zero vector")
                    })?;
                let tilt = up.abs();
                let mut allowed = [tilt.x < 0.5, tilt.y < 0.5, tilt.z < 0.5];
                if !allowed.contains(&true) {
                    allowed[tilt.min_position()] = true;
                }
                let axis = mirror_axis(&mesh.positions, centre, allowed);
                let x = Vec3::AXES[axis];
                let z = (up - x * up.dot(x)).normalize();
                let y = z.cross(x);
                // Rows x, y, z: normalised coordinates are projections.
                Mat3::from_cols(x, y, z).transpose()
            }
        };
        Ok(Self {
            centre,
            scale: 2.0 / side,
            norm_from_object,
        })
    }
    /// Object space to normalised units.
    pub fn to_norm(&self, p: Vec3) -> Vec3 {
        self.norm_from_object * (p - self.centre) * self.scale
    }
    /// Normalised units back to object space.
    pub fn from_norm(&self, p: Vec3) -> Vec3 {
        self.norm_from_object.transpose() * p / self.scale + self.centre
    }
    /// The object axis that normalised x is: "x", "y" or "z".
    pub fn mirror_axis_name(&self) -> &'static str {
        let x = self.norm_from_object.transpose() * Vec3::X;
        if x.y.abs() > 0.5 {
            "y"
        } else if x.z.abs() > 0.5 {
            "z"
        } else {
            "x"
        }
    }
    /// [`Self::to_norm`] as a matrix.
    pub fn norm_from_object_mat4(&self) -> Mat4 {
        Mat4::from_mat3(self.norm_from_object)
            * Mat4::from_scale(Vec3::splat(self.scale))
            * Mat4::from_translation(-self.centre)
    }
    /// Pulls an object-space gradient back to normalised units: the
    /// transpose of `d from_norm / d p_norm = R^T / scale`.
    pub fn gradient_to_norm(&self, d_object: Vec3) -> Vec3 {
        self.norm_from_object * d_object / self.scale
    }
}

/// The object axis (0 x, 1 y, 2 z) across which `positions` are most
/// mirror-symmetric about the plane through `centre`: for each axis, the
/// mean distance from the mirror image of evenly strided sample vertices to
/// the nearest vertex. Only `allowed` axes compete; the first allowed one
/// (x when allowed) wins unless another scores below `SYMMETRY_PREFERENCE`
/// times its score.
pub fn mirror_axis(positions: &[Vec3], centre: Vec3, allowed: [bool; 3]) -> usize {
    let first_allowed = allowed.iter().position(|&a| a).unwrap_or(0);
    if positions.is_empty() {
        return first_allowed;
    }
    let stride = positions.len().div_ceil(SYMMETRY_SAMPLES).max(1);
    let samples: Vec<Vec3> = positions.iter().step_by(stride).copied().collect();
    let score = |axis: usize| -> f32 {
        let total: f64 = samples
            .iter()
            .map(|&p| {
                let mut q = p;
                q[axis] = 2.0 * centre[axis] - p[axis];
                positions
                    .iter()
                    .map(|&r| (r - q).length_squared())
                    .fold(f32::INFINITY, f32::min)
                    .sqrt() as f64
            })
            .sum();
        (total / samples.len() as f64) as f32
    };
    let side = {
        let (lo, hi) = positions.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), &p| (lo.min(p), hi.max(p)),
        );
        (hi - lo).max_element()
    };
    let exact = SYMMETRY_EXACT * side;
    let scores: [f32; 3] = std::array::from_fn(|a| {
        if !allowed[a] {
            f32::INFINITY
        } else {
            let s = score(a);
            if s < exact {
                0.0
            } else {
                s
            }
        }
    });
    let preferred = first_allowed;
    let (best, best_score) = (0..3)
        .filter(|&a| a != preferred && allowed[a])
        .map(|a| (a, scores[a]))
        .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
        .unwrap_or((preferred, scores[preferred]));
    if scores[preferred] > 0.0 && best_score < SYMMETRY_PREFERENCE * scores[preferred] {
        best
    } else {
        preferred
    }
}

/// Puts back, for every connected part of `closed` that thinning emptied,
/// the part's voxel nearest its centroid. Thinning preserves topology, so
/// each part should keep at least one voxel, but Lee-Kashyap-Chu thinning
/// with parallel candidate passes (and scikit-image's implementation, which
/// ours matches voxel for voxel) deletes every voxel of some symmetric
/// blobs (a ball, a box; scikit-image issue 3757). A blob's medial point is
/// its centre, which is what this restores.
fn keep_a_voxel_per_component(closed: &VoxelGrid<u8>, skeleton: &mut VoxelGrid<u8>) {
    let (labels, count) = closed.components_26();
    let mut kept = vec![false; count + 1];
    let mut sum = vec![[0.0f64; 3]; count + 1];
    let mut size = vec![0usize; count + 1];
    for (i, &l) in labels.iter().enumerate() {
        if l == 0 {
            continue;
        }
        let l = l as usize;
        kept[l] |= skeleton.data[i] != 0;
        let [x, y, z] = closed.coords(i);
        sum[l][0] += x as f64;
        sum[l][1] += y as f64;
        sum[l][2] += z as f64;
        size[l] += 1;
    }
    let mut nearest: Vec<(f64, usize)> = vec![(f64::INFINITY, usize::MAX); count + 1];
    for (i, &l) in labels.iter().enumerate() {
        let l = l as usize;
        if l == 0 || kept[l] {
            continue;
        }
        let [x, y, z] = closed.coords(i);
        let n = size[l] as f64;
        let d = (x as f64 - sum[l][0] / n).powi(2)
            + (y as f64 - sum[l][1] / n).powi(2)
            + (z as f64 - sum[l][2] / n).powi(2);
        if d < nearest[l].0 {
            nearest[l] = (d, i);
        }
    }
    for &(_, i) in nearest.iter().skip(1) {
        if i != usize::MAX {
            skeleton.data[i] = 1;
        }
    }
}

/// The error for a medial skeleton of more than `cap` voxels, whose joint
/// tree (Prim over the complete graph) would dominate the run.
fn check_skeleton_size(voxels: usize, cap: usize) -> Result<()> {
    if voxels > cap {
        return Err(Error::input(format!(
            "the medial skeleton has {voxels} voxels (more than {cap}): the mesh is too large or too \
             flat for this resolution (a wide slab's medial skeleton is a surface); lower voxel_resolution"
        )));
    }
    Ok(())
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
    let mut closed = smooth_and_binarize(&grid, &gauss, job)?;
    if config.keep_thin_parts {
        // Smoothing is there to close gaps between shells; the union keeps
        // what it would erode away (parts thinner than about 1.4 sigma).
        for (c, &s) in closed.data.iter_mut().zip(&grid.data) {
            *c |= s;
        }
    }
    if closed.count_set() == 0 {
        return Err(Error::input(format!(
            "after Gaussian smoothing (sigma {sigma} voxels) nothing is left: every part of the mesh is \
             thinner than about {:.1} voxels at resolution {}; raise voxel_resolution or lower smoothing_sigma",
            1.4 * sigma,
            config.voxel_resolution
        )));
    }
    job.stage("dense skeleton: medial thinning");
    let mut skeleton = thin_lee(&closed, job)?;
    keep_a_voxel_per_component(&closed, &mut skeleton);
    let points = skeleton.set_voxel_centres();
    if points.is_empty() {
        return Err(Error::numerical("medial thinning left no voxels"));
    }
    check_skeleton_size(points.len(), MAX_SKELETON_VOXELS)?;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A ball thins to nothing under Lee's parallel passes (as in
    /// scikit-image); the dense skeleton keeps its centre voxel, one per
    /// ball.
    #[test]
    fn balls_keep_a_centre_joint_each() {
        use crate::mesh::shapes::{concat, uv_sphere};
        let mesh = concat(&[
            uv_sphere(Vec3::new(-0.6, 0.0, 0.0), 0.3, 16, 10),
            uv_sphere(Vec3::new(0.6, 0.0, 0.0), 0.3, 16, 10),
        ]);
        let frame = NormalisedFrame::of_mesh(&mesh).unwrap();
        let norm = TriMesh::new(
            mesh.positions.iter().map(|&p| frame.to_norm(p)).collect(),
            mesh.triangles.clone(),
        )
        .unwrap();
        let config = Config {
            voxel_resolution: 64,
            smoothing_sigma: 1.0,
            ..Config::default()
        };
        let dense = build(&norm, &config, &Job::new()).unwrap();
        let centres = [
            frame.to_norm(Vec3::new(-0.6, 0.0, 0.0)),
            frame.to_norm(Vec3::new(0.6, 0.0, 0.0)),
        ];
        for c in centres {
            let d = dense
                .tree
                .positions
                .iter()
                .map(|p| (*p - c).length())
                .fold(f32::INFINITY, f32::min);
            assert!(
                d < 0.05,
                "no joint near ball centre {c}: {d} ({:?})",
                dense.tree.positions
            );
        }
    }

    #[test]
    fn too_large_a_skeleton_names_the_fix() {
        assert!(check_skeleton_size(10, 10).is_ok());
        let err = check_skeleton_size(11, 10).unwrap_err();
        assert!(
            matches!(&err, Error::Input(m) if m.contains("lower voxel_resolution")),
            "{err}"
        );
    }

    #[test]
    fn gradient_to_norm_is_the_adjoint_of_from_norm() {
        let frame = NormalisedFrame {
            centre: Vec3::new(0.3, -0.2, 0.5),
            scale: 1.7,
            norm_from_object: Mat3::from_cols(Vec3::Y, Vec3::Z, Vec3::X),
        };
        let (p, d) = (Vec3::new(0.1, 0.4, -0.3), Vec3::new(0.7, -0.2, 0.9));
        // <d, J dp> = <J^T d, dp> with J = d from_norm / d p_norm.
        for dp in [Vec3::X, Vec3::Y, Vec3::Z] {
            let j_dp = frame.from_norm(p + dp) - frame.from_norm(p);
            let lhs = d.dot(j_dp);
            let rhs = frame.gradient_to_norm(d).dot(dp);
            assert!((lhs - rhs).abs() < 1e-5, "{lhs} vs {rhs}");
        }
    }
}
