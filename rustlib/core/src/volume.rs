//! Dense voxel grids, separable 3D Gaussian filtering with binarisation, and
//! Lee-Kashyap-Chu 1994 medial thinning: the raster half of RfM's dense
//! skeleton (paper 001, Sec. 4.1: voxelise, smooth with Eq. 5, binarise at
//! 0.5, thin, take voxel centres as joints).
//!
//! Layout: a grid of `dims = [nx, ny, nz]` voxels stored x fastest, then y,
//! then z (`index = x + nx * (y + ny * z)`). Read as a C-ordered numpy array
//! that buffer has shape `(nz, ny, nx)`, so numpy axis 0 is z and axis 2 is
//! x; this is the convention the skimage comparison test relies on.
//! `origin` is the world position of the *centre* of voxel (0, 0, 0) and
//! `cell_size` the voxel edge length, so voxel (x, y, z) has its centre at
//! `origin + cell_size * (x, y, z)`.

pub mod filter;
pub mod thin;

use glam::Vec3;

use crate::error::{Error, Result};

pub use filter::{binarize, gaussian_filter, gaussian_kernel, smooth_and_binarize, GaussianConfig};
pub use thin::{thin_lee, thin_lee_reference};

/// A dense voxel grid of values `T` (`u8` occupancy 0/1, `f32` density).
///
/// Invariants (checked by [`VoxelGrid::new`]): every dimension >= 1, the
/// product fits in `usize`, `data.len() == nx * ny * nz`, `origin` finite
/// and `cell_size` finite and > 0.
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelGrid<T> {
    /// Voxel counts along x, y, z.
    pub dims: [usize; 3],
    /// World position of the centre of voxel (0, 0, 0).
    pub origin: Vec3,
    /// Edge length of one voxel, in world units.
    pub cell_size: f32,
    /// Values, x fastest, then y, then z.
    pub data: Vec<T>,
}

impl<T: Copy> VoxelGrid<T> {
    /// Validates and builds a grid from its parts.
    pub fn new(dims: [usize; 3], origin: Vec3, cell_size: f32, data: Vec<T>) -> Result<Self> {
        let count = checked_count(dims)?;
        if data.len() != count {
            return Err(Error::input(format!(
                "voxel grid of dims {dims:?} needs {count} values, got {}",
                data.len()
            )));
        }
        if !origin.is_finite() {
            return Err(Error::input(format!(
                "voxel grid origin {origin:?} is not finite"
            )));
        }
        if !(cell_size.is_finite() && cell_size > 0.0) {
            return Err(Error::input(format!(
                "voxel cell size must be finite and > 0, got {cell_size}"
            )));
        }
        Ok(Self {
            dims,
            origin,
            cell_size,
            data,
        })
    }

    /// A grid of the given geometry with every voxel set to `value`.
    pub fn filled(dims: [usize; 3], origin: Vec3, cell_size: f32, value: T) -> Result<Self> {
        let count = checked_count(dims)?;
        Self::new(dims, origin, cell_size, vec![value; count])
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// True when the grid holds no voxel (never, for a validated grid).
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Linear index of voxel (x, y, z); the caller keeps coordinates in range.
    #[inline]
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        x + self.dims[0] * (y + self.dims[1] * z)
    }

    /// (x, y, z) of a linear index.
    #[inline]
    pub fn coords(&self, index: usize) -> [usize; 3] {
        let nx = self.dims[0];
        let ny = self.dims[1];
        [index % nx, (index / nx) % ny, index / (nx * ny)]
    }

    /// Value at (x, y, z), or `None` outside the grid.
    pub fn get(&self, x: usize, y: usize, z: usize) -> Option<T> {
        if x < self.dims[0] && y < self.dims[1] && z < self.dims[2] {
            Some(self.data[self.index(x, y, z)])
        } else {
            None
        }
    }

    /// World position of the centre of voxel (x, y, z).
    #[inline]
    pub fn world_from_voxel(&self, x: usize, y: usize, z: usize) -> Vec3 {
        self.origin + self.cell_size * Vec3::new(x as f32, y as f32, z as f32)
    }

    /// A grid with the same geometry and values mapped by `f`.
    pub fn map<U: Copy>(&self, f: impl Fn(T) -> U) -> VoxelGrid<U> {
        VoxelGrid {
            dims: self.dims,
            origin: self.origin,
            cell_size: self.cell_size,
            data: self.data.iter().map(|&v| f(v)).collect(),
        }
    }
}

impl VoxelGrid<u8> {
    /// An occupancy grid (1 = inside) from booleans, x fastest; for callers
    /// such as a mesh voxeliser that produce a `Vec<bool>`.
    pub fn from_occupancy(
        dims: [usize; 3],
        origin: Vec3,
        cell_size: f32,
        inside: &[bool],
    ) -> Result<Self> {
        Self::new(
            dims,
            origin,
            cell_size,
            inside.iter().map(|&b| b as u8).collect(),
        )
    }

    /// Checks that every value is 0 or 1, naming the first offender.
    pub fn check_binary(&self) -> Result<()> {
        match self.data.iter().position(|&v| v > 1) {
            None => Ok(()),
            Some(i) => Err(Error::input(format!(
                "occupancy grid must hold only 0 and 1, but voxel {:?} holds {}",
                self.coords(i),
                self.data[i]
            ))),
        }
    }

    /// Number of set voxels.
    pub fn count_set(&self) -> usize {
        self.data.iter().filter(|&&v| v != 0).count()
    }

    /// World-space centres of the set voxels in storage order (x fastest):
    /// RfM Sec. 4.1 takes the skeleton's voxel centres as the dense joints.
    pub fn set_voxel_centres(&self) -> Vec<Vec3> {
        self.data
            .iter()
            .enumerate()
            .filter(|(_, &v)| v != 0)
            .map(|(i, _)| {
                let [x, y, z] = self.coords(i);
                self.world_from_voxel(x, y, z)
            })
            .collect()
    }
}

impl VoxelGrid<u8> {
    /// Connected components of the set voxels under 26-connectivity: a
    /// label per voxel (0 for unset voxels, components numbered from 1 in
    /// order of their first voxel in storage order) and the count.
    pub fn components_26(&self) -> (Vec<u32>, usize) {
        let [nx, ny, nz] = self.dims;
        let mut labels = vec![0u32; self.data.len()];
        let mut count = 0u32;
        let mut stack = Vec::new();
        for start in 0..self.data.len() {
            if self.data[start] == 0 || labels[start] != 0 {
                continue;
            }
            count += 1;
            labels[start] = count;
            stack.push(start);
            while let Some(i) = stack.pop() {
                let [x, y, z] = self.coords(i);
                for dz in -1i64..=1 {
                    for dy in -1i64..=1 {
                        for dx in -1i64..=1 {
                            let (xx, yy, zz) = (x as i64 + dx, y as i64 + dy, z as i64 + dz);
                            if xx < 0
                                || yy < 0
                                || zz < 0
                                || xx >= nx as i64
                                || yy >= ny as i64
                                || zz >= nz as i64
                            {
                                continue;
                            }
                            let j = self.index(xx as usize, yy as usize, zz as usize);
                            if self.data[j] != 0 && labels[j] == 0 {
                                labels[j] = count;
                                stack.push(j);
                            }
                        }
                    }
                }
            }
        }
        (labels, count as usize)
    }
}

impl From<crate::mesh::VoxelGrid> for VoxelGrid<u8> {
    /// Takes over the mesh voxeliser's occupancy without copying: both use
    /// the same layout (x fastest, origin at the centre of voxel (0, 0, 0)).
    fn from(grid: crate::mesh::VoxelGrid) -> Self {
        Self {
            dims: grid.dims,
            origin: grid.origin,
            cell_size: grid.cell,
            data: grid.occupied,
        }
    }
}

fn checked_count(dims: [usize; 3]) -> Result<usize> {
    if dims.contains(&0) {
        return Err(Error::input(format!(
            "voxel grid dims must all be >= 1, got {dims:?}"
        )));
    }
    dims.iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| {
            Error::input(format!(
                "voxel grid dims {dims:?} overflow the address space"
            ))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geometry_and_indexing_round_trip() {
        let g = VoxelGrid::filled([3, 4, 5], Vec3::new(1.0, 2.0, 3.0), 0.5, 0u8).unwrap();
        assert_eq!(g.len(), 60);
        for i in 0..g.len() {
            let [x, y, z] = g.coords(i);
            assert_eq!(g.index(x, y, z), i);
        }
        assert_eq!(g.world_from_voxel(0, 0, 0), Vec3::new(1.0, 2.0, 3.0));
        assert_eq!(g.world_from_voxel(2, 1, 4), Vec3::new(2.0, 2.5, 5.0));
        assert_eq!(g.get(3, 0, 0), None);
    }

    #[test]
    fn rejects_bad_grids() {
        assert!(VoxelGrid::new([0, 1, 1], Vec3::ZERO, 1.0, Vec::<u8>::new()).is_err());
        assert!(VoxelGrid::new([2, 1, 1], Vec3::ZERO, 1.0, vec![0u8]).is_err());
        assert!(VoxelGrid::new([1, 1, 1], Vec3::NAN, 1.0, vec![0u8]).is_err());
        assert!(VoxelGrid::new([1, 1, 1], Vec3::ZERO, 0.0, vec![0u8]).is_err());
        assert!(VoxelGrid::new([usize::MAX, 2, 1], Vec3::ZERO, 1.0, vec![0u8]).is_err());
        let g = VoxelGrid::new([2, 1, 1], Vec3::ZERO, 1.0, vec![0u8, 2]).unwrap();
        let e = g.check_binary().unwrap_err();
        assert!(e.to_string().contains("[1, 0, 0]"), "{e}");
    }

    #[test]
    fn voxel_centres_are_world_points_in_storage_order() {
        let mut g = VoxelGrid::filled([2, 2, 2], Vec3::new(-1.0, 0.0, 0.0), 0.25, 0u8).unwrap();
        let a = g.index(1, 0, 0);
        let b = g.index(0, 1, 1);
        g.data[a] = 1;
        g.data[b] = 1;
        assert_eq!(g.count_set(), 2);
        assert_eq!(
            g.set_voxel_centres(),
            vec![Vec3::new(-0.75, 0.0, 0.0), Vec3::new(-1.0, 0.25, 0.25)]
        );
    }

    #[test]
    fn components_26_joins_diagonal_neighbours_and_splits_gaps() {
        let mut g = VoxelGrid::filled([5, 3, 3], Vec3::ZERO, 1.0, 0u8).unwrap();
        let a = g.index(0, 0, 0);
        let b = g.index(1, 1, 1); // diagonal to a: same component
        let c = g.index(4, 2, 2); // two voxels away: its own
        for i in [a, b, c] {
            g.data[i] = 1;
        }
        let (labels, count) = g.components_26();
        assert_eq!(count, 2);
        assert_eq!((labels[a], labels[b], labels[c]), (1, 1, 2));
        assert_eq!(labels.iter().filter(|&&l| l != 0).count(), 3);
    }
}
