//! Lee-Kashyap-Chu 1994 medial thinning of 3D occupancy grids ("Building
//! skeleton models via 3-D medial surface/axis thinning algorithms", CVGIP
//! 56(6)), in the variant of scikit-image's `skeletonize(method='lee')`
//! (itself Arganda-Carreras' Skeletonize3D for ImageJ), so that both give
//! the same voxels on the same grid. RfM (paper 001, Sec. 4.1) thins the
//! smoothed, binarised volume with it and takes the voxel centres as joints.
//!
//! The algorithm, with the grid padded by one background voxel on each side:
//! repeat until a full round over the border directions removes nothing;
//! for each border direction in the order -y, +y, +x, -x, +z, -z (skimage
//! 0.26's border codes 4, 3, 2, 1, 5, 6 on its `(p, r, c) = (z, y, x)` axes;
//! for a single-slice grid, `nz == 1`, only the first four):
//! 1. collect, in raster order (x fastest), every set voxel whose neighbour
//!    in that direction is background and which is not an end point (exactly
//!    one set 26-neighbour), is Euler invariant (Lee's condition 1: the
//!    octant table `delta G_26` of Lee Table 2 sums to 0) and is simple (the
//!    set 26-neighbours form at most one 26-connected component: conditions
//!    2 and 3, Lee's octree labelling);
//! 2. re-check the candidates one by one in that order against the current
//!    grid and delete those that are still simple (skimage 0.26 re-checks
//!    simplicity only; its unreleased main branch also re-checks Euler
//!    invariance and end points and uses the order 4, 2, 5, 3, 1, 6, which
//!    gives different voxels. `tests/test_thinning_vs_skimage.py` pins the
//!    installed release).
//!
//! Step 1 reads the grid only, so it runs in parallel over fixed chunks of
//! the foreground list and concatenates the chunk results in order; step 2
//! is sequential. The output is therefore identical on any thread count.
//!
//! The Euler table is not copied from the paper: it is derived here from
//! the local Euler characteristic of a union of closed unit cubes (the
//! 26-connected object), and a test checks that its octant sum equals eight
//! times the exact change of the Euler characteristic on random
//! neighbourhoods.

use rayon::prelude::*;

use super::VoxelGrid;
use crate::error::Result;
use crate::job::Job;

/// Bit of neighbour (dx, dy, dz), each in {-1, 0, 1}, in a 27-bit
/// neighbourhood mask; the centre is bit 13.
const fn bit_of(dx: i32, dy: i32, dz: i32) -> usize {
    ((dx + 1) + 3 * (dy + 1) + 9 * (dz + 1)) as usize
}

const CENTRE: usize = 13;

/// For each neighbour bit, the mask of the other non-centre neighbours that
/// are 26-adjacent to it.
const ADJACENT: [u32; 27] = {
    let mut table = [0u32; 27];
    let mut a = 0;
    while a < 27 {
        let mut b = 0;
        while b < 27 {
            let (ax, ay, az) = ((a % 3) as i32, ((a / 3) % 3) as i32, (a / 9) as i32);
            let (bx, by, bz) = ((b % 3) as i32, ((b / 3) % 3) as i32, (b / 9) as i32);
            let near = (ax - bx).abs() <= 1 && (ay - by).abs() <= 1 && (az - bz).abs() <= 1;
            if a != b && a != CENTRE && b != CENTRE && near {
                table[a] |= 1 << b;
            }
            b += 1;
        }
        a += 1;
    }
    table
};

/// Eight times the Euler-characteristic contribution of the lattice vertex
/// shared by a 2x2x2 block of voxels, for a union of closed unit cubes.
/// Block bit `ax + 2 ay + 4 az` is the voxel on side `a` of the vertex along
/// each axis. The vertex counts 1, each of its 6 edges 1/2 (two vertices),
/// each of its 12 faces 1/4 (four vertices) and each of its 8 cubes 1/8,
/// every cell present when any voxel containing it is set.
const fn euler8_of_block(config: u32) -> i32 {
    if config == 0 {
        return 0;
    }
    let mut edges = 0;
    let mut axis = 0;
    while axis < 3 {
        let mut side = 0;
        while side < 2 {
            let mut v = 0;
            let mut hit = false;
            while v < 8 {
                if config >> v & 1 == 1 && (v >> axis) & 1 == side {
                    hit = true;
                }
                v += 1;
            }
            edges += hit as i32;
            side += 1;
        }
        axis += 1;
    }
    let mut faces = 0;
    let mut a = 0;
    while a < 3 {
        let mut b = a + 1;
        while b < 3 {
            let mut quadrant = 0;
            while quadrant < 4 {
                let (sa, sb) = (quadrant & 1, quadrant >> 1);
                let mut v = 0;
                let mut hit = false;
                while v < 8 {
                    if config >> v & 1 == 1 && (v >> a) & 1 == sa && (v >> b) & 1 == sb {
                        hit = true;
                    }
                    v += 1;
                }
                faces += hit as i32;
                quadrant += 1;
            }
            b += 1;
        }
        a += 1;
    }
    8 - 4 * edges + 2 * faces - config.count_ones() as i32
}

/// Lee's `delta G_26` for an octant: eight times the change of the Euler
/// characteristic at the octant's vertex when the centre voxel (block bit
/// 0) is added, indexed by the block configuration.
const EULER_DELTA: [i8; 256] = {
    let mut table = [0i8; 256];
    let mut c = 0u32;
    while c < 256 {
        if c & 1 == 1 {
            table[c as usize] = (euler8_of_block(c) - euler8_of_block(c & !1)) as i8;
        }
        c += 1;
    }
    table
};

/// For each of the 8 octants (signs of x, y, z), the neighbour bit of each
/// block voxel `ax + 2 ay + 4 az`.
const OCTANT_BITS: [[usize; 8]; 8] = {
    let mut table = [[0usize; 8]; 8];
    let mut o = 0;
    while o < 8 {
        let sx = if o & 1 == 1 { 1 } else { -1 };
        let sy = if o & 2 == 2 { 1 } else { -1 };
        let sz = if o & 4 == 4 { 1 } else { -1 };
        let mut v = 0;
        while v < 8 {
            let ax = (v & 1) as i32;
            let ay = ((v >> 1) & 1) as i32;
            let az = ((v >> 2) & 1) as i32;
            table[o][v] = bit_of(ax * sx, ay * sy, az * sz);
            v += 1;
        }
        o += 1;
    }
    table
};

/// Lee's condition 1: removing the centre keeps the Euler characteristic
/// (the octant contributions sum to zero).
#[inline]
fn is_euler_invariant(mask: u32) -> bool {
    let mut sum = 0i32;
    for bits in &OCTANT_BITS {
        let mut config = 0usize;
        for (v, &b) in bits.iter().enumerate() {
            config |= ((mask >> b & 1) as usize) << v;
        }
        sum += EULER_DELTA[config] as i32;
    }
    sum == 0
}

/// Lee's conditions 2-3 as skimage tests them: the set 26-neighbours form
/// at most one 26-connected component once the centre is removed.
#[inline]
fn is_simple(mask: u32) -> bool {
    let rest = mask & !(1 << CENTRE);
    if rest == 0 {
        return true;
    }
    let mut component = rest & rest.wrapping_neg();
    let mut frontier = component;
    while frontier != 0 {
        let mut grown = 0u32;
        let mut f = frontier;
        while f != 0 {
            let b = f.trailing_zeros() as usize;
            grown |= ADJACENT[b];
            f &= f - 1;
        }
        grown &= rest & !component;
        component |= grown;
        frontier = grown;
    }
    component == rest
}

/// An end point has exactly one set 26-neighbour.
#[inline]
fn is_endpoint(mask: u32) -> bool {
    (mask & !(1 << CENTRE)).count_ones() == 1
}

#[inline]
fn is_deletable(mask: u32) -> bool {
    !is_endpoint(mask) && is_euler_invariant(mask) && is_simple(mask)
}

/// The six border directions in skimage 0.26's order (codes 4, 3, 2, 1, 5,
/// 6: `r - 1`, `r + 1`, `c + 1`, `c - 1`, `p + 1`, `p - 1`).
const BORDERS: [(i32, i32, i32); 6] = [
    (0, -1, 0),
    (0, 1, 0),
    (1, 0, 0),
    (-1, 0, 0),
    (0, 0, 1),
    (0, 0, -1),
];

/// A copy of the grid with a one-voxel background margin, so neighbourhood
/// reads never leave the buffer.
struct Padded {
    dims: [usize; 3],
    data: Vec<u8>,
    /// Linear offset of neighbour bit k.
    offsets: [isize; 27],
}

impl Padded {
    fn new(grid: &VoxelGrid<u8>) -> Self {
        let [nx, ny, nz] = grid.dims;
        let dims = [nx + 2, ny + 2, nz + 2];
        let mut data = vec![0u8; dims[0] * dims[1] * dims[2]];
        for z in 0..nz {
            for y in 0..ny {
                let src = &grid.data[grid.index(0, y, z)..grid.index(0, y, z) + nx];
                let start = 1 + dims[0] * (y + 1 + dims[1] * (z + 1));
                for (d, &s) in data[start..start + nx].iter_mut().zip(src) {
                    *d = (s != 0) as u8;
                }
            }
        }
        let mut offsets = [0isize; 27];
        for (k, o) in offsets.iter_mut().enumerate() {
            let (dx, dy, dz) = (
                (k % 3) as isize - 1,
                ((k / 3) % 3) as isize - 1,
                (k / 9) as isize - 1,
            );
            *o = dx + dims[0] as isize * (dy + dims[1] as isize * dz);
        }
        Self {
            dims,
            data,
            offsets,
        }
    }

    #[inline]
    fn mask(&self, i: usize) -> u32 {
        let mut m = 0u32;
        for (k, &o) in self.offsets.iter().enumerate() {
            // In range: i is an interior voxel and the margin is one voxel.
            m |= (self.data[(i as isize + o) as usize] as u32) << k;
        }
        m
    }

    fn unpad(&self, like: &VoxelGrid<u8>) -> VoxelGrid<u8> {
        let [nx, ny, nz] = like.dims;
        let mut data = Vec::with_capacity(nx * ny * nz);
        for z in 0..nz {
            for y in 0..ny {
                let start = 1 + self.dims[0] * (y + 1 + self.dims[1] * (z + 1));
                data.extend_from_slice(&self.data[start..start + nx]);
            }
        }
        VoxelGrid {
            dims: like.dims,
            origin: like.origin,
            cell_size: like.cell_size,
            data,
        }
    }
}

/// Foreground voxels per parallel work item in the candidate pass; fixed so
/// the chunking, and hence nothing about the result, depends on threads.
const CHUNK: usize = 4096;

/// Thins a 0/1 occupancy grid to its Lee-Kashyap-Chu medial skeleton (see
/// the module docs); returns a grid of the same geometry holding only the
/// skeleton voxels. Gives the same voxels as `skimage.morphology.
/// skeletonize(v, method='lee')` on the `(nz, ny, nx)` view of the data.
/// Errors: a value other than 0/1 (before any work), or cancellation.
pub fn thin_lee(occupancy: &VoxelGrid<u8>, job: &Job) -> Result<VoxelGrid<u8>> {
    occupancy.check_binary()?;
    let mut grid = Padded::new(occupancy);
    let mut foreground: Vec<usize> = grid
        .data
        .iter()
        .enumerate()
        .filter(|(_, &v)| v == 1)
        .map(|(i, _)| i)
        .collect();
    let start_count = foreground.len().max(1);
    let num_borders = if occupancy.dims[2] == 1 { 4 } else { 6 };
    let border_offsets: Vec<isize> = BORDERS[..num_borders]
        .iter()
        .map(|&(dx, dy, dz)| grid.offsets[bit_of(dx, dy, dz)])
        .collect();

    let mut unchanged = 0;
    while unchanged < num_borders {
        unchanged = 0;
        for &border in &border_offsets {
            job.checkpoint()?;
            let data = &grid.data;
            let candidates: Vec<usize> = foreground
                .par_chunks(CHUNK)
                .map(|chunk| {
                    chunk
                        .iter()
                        .copied()
                        .filter(|&i| {
                            data[(i as isize + border) as usize] == 0 && is_deletable(grid.mask(i))
                        })
                        .collect::<Vec<_>>()
                })
                .collect::<Vec<_>>()
                .concat();
            let mut removed = false;
            for &i in &candidates {
                if is_simple(grid.mask(i)) {
                    grid.data[i] = 0;
                    removed = true;
                }
            }
            if removed {
                let data = &grid.data;
                foreground.retain(|&i| data[i] == 1);
                job.set_fraction(1.0 - foreground.len() as f32 / start_count as f32);
            } else {
                unchanged += 1;
            }
        }
    }
    Ok(grid.unpad(occupancy))
}

/// Slow twin of [`thin_lee`] for tests: full raster scans of the padded
/// grid, simple points by breadth-first search over explicit coordinates,
/// Euler invariance by counting the cells of the closed-cube complex of the
/// 3x3x3 neighbourhood with and without the centre.
pub fn thin_lee_reference(occupancy: &VoxelGrid<u8>) -> Result<VoxelGrid<u8>> {
    occupancy.check_binary()?;
    let mut grid = Padded::new(occupancy);
    let [px, py, pz] = grid.dims;
    let num_borders = if occupancy.dims[2] == 1 { 4 } else { 6 };
    let deletable = |n: &[u8; 27]| -> bool {
        let count: u32 = n.iter().map(|&v| v as u32).sum();
        count != 2 && reference::euler_change(n) == 0 && reference::components(n) <= 1
    };
    let mut unchanged = 0;
    while unchanged < num_borders {
        unchanged = 0;
        for &(bx, by, bz) in &BORDERS[..num_borders] {
            let mut candidates = Vec::new();
            for z in 1..pz - 1 {
                for y in 1..py - 1 {
                    for x in 1..px - 1 {
                        let i = x + px * (y + py * z);
                        let border = (x as i32 + bx) as usize
                            + px * ((y as i32 + by) as usize + py * (z as i32 + bz) as usize);
                        if grid.data[i] == 1 && grid.data[border] == 0 {
                            let n = reference::neighbourhood(&grid.data, [px, py], [x, y, z]);
                            if deletable(&n) {
                                candidates.push([x, y, z]);
                            }
                        }
                    }
                }
            }
            let mut removed = false;
            for [x, y, z] in candidates {
                let n = reference::neighbourhood(&grid.data, [px, py], [x, y, z]);
                if reference::components(&n) <= 1 {
                    grid.data[x + px * (y + py * z)] = 0;
                    removed = true;
                }
            }
            if !removed {
                unchanged += 1;
            }
        }
    }
    Ok(grid.unpad(occupancy))
}

mod reference {
    /// The 27 values around (x, y, z), index `(dx+1) + 3 (dy+1) + 9 (dz+1)`.
    pub fn neighbourhood(data: &[u8], [px, py]: [usize; 2], [x, y, z]: [usize; 3]) -> [u8; 27] {
        let mut n = [0u8; 27];
        for (k, v) in n.iter_mut().enumerate() {
            let (xx, yy, zz) = (x + k % 3 - 1, y + (k / 3) % 3 - 1, z + k / 9 - 1);
            *v = data[xx + px * (yy + py * zz)];
        }
        n
    }

    /// Number of 26-connected components of the set neighbours, centre excluded.
    pub fn components(n: &[u8; 27]) -> usize {
        let mut seen = [false; 27];
        let mut count = 0;
        for start in 0..27 {
            if start == 13 || n[start] == 0 || seen[start] {
                continue;
            }
            count += 1;
            let mut stack = vec![start];
            seen[start] = true;
            while let Some(a) = stack.pop() {
                for b in 0..27 {
                    let d = |p: usize, q: usize| (p as i32 - q as i32).abs() <= 1;
                    let near = d(a % 3, b % 3) && d((a / 3) % 3, (b / 3) % 3) && d(a / 9, b / 9);
                    if b != 13 && n[b] == 1 && !seen[b] && near {
                        seen[b] = true;
                        stack.push(b);
                    }
                }
            }
        }
        count
    }

    /// Euler characteristic of the union of the closed unit cubes of the set
    /// voxels, by counting the cells of the doubled 7x7x7 lattice.
    pub fn euler_characteristic(n: &[u8; 27]) -> i32 {
        let mut chi = 0;
        for c in 0..7 * 7 * 7 {
            let cell = [c % 7, (c / 7) % 7, c / 49];
            // Voxel v covers doubled coordinates [2v, 2v + 2] on each axis.
            let range = |q: usize| (q.saturating_sub(2).div_ceil(2))..=(q / 2).min(2);
            let mut present = false;
            for vz in range(cell[2]) {
                for vy in range(cell[1]) {
                    for vx in range(cell[0]) {
                        present |= n[vx + 3 * vy + 9 * vz] == 1;
                    }
                }
            }
            if present {
                let dim = cell.iter().filter(|&&q| q % 2 == 1).count();
                chi += if dim % 2 == 0 { 1 } else { -1 };
            }
        }
        chi
    }

    /// Change of the Euler characteristic when the centre voxel is removed.
    pub fn euler_change(n: &[u8; 27]) -> i32 {
        let mut without = *n;
        without[13] = 0;
        euler_characteristic(n) - euler_characteristic(&without)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::binarize;
    use glam::Vec3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_neighbourhood(rng: &mut ChaCha8Rng) -> ([u8; 27], u32) {
        let p = rng.random::<f64>();
        let mut n = [0u8; 27];
        let mut mask = 0u32;
        for (k, v) in n.iter_mut().enumerate() {
            *v = (k == CENTRE || rng.random_bool(p)) as u8;
            mask |= (*v as u32) << k;
        }
        (n, mask)
    }

    #[test]
    fn euler_table_sums_to_eight_times_the_exact_euler_change() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..3000 {
            let (n, mask) = random_neighbourhood(&mut rng);
            let sum: i32 = OCTANT_BITS
                .iter()
                .map(|bits| {
                    let config: usize = bits
                        .iter()
                        .enumerate()
                        .map(|(v, &b)| ((mask >> b & 1) as usize) << v)
                        .sum();
                    EULER_DELTA[config] as i32
                })
                .sum();
            assert_eq!(sum, 8 * reference::euler_change(&n), "{n:?}");
            assert_eq!(is_euler_invariant(mask), reference::euler_change(&n) == 0);
        }
        // Lee Table 2 spot checks: a lone centre adds one component (+1 in
        // each of the 8 octants), a centre filling a full octant gives -1.
        assert_eq!(EULER_DELTA[1], 1);
        assert_eq!(EULER_DELTA[255], -1);
    }

    #[test]
    fn simple_point_test_counts_26_components() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..3000 {
            let (n, mask) = random_neighbourhood(&mut rng);
            assert_eq!(is_simple(mask), reference::components(&n) <= 1, "{n:?}");
        }
    }

    fn grid_from_fn(dims: [usize; 3], f: impl Fn(f32, f32, f32) -> bool) -> VoxelGrid<u8> {
        let mut g = VoxelGrid::filled(dims, Vec3::ZERO, 1.0, 0u8).unwrap();
        for i in 0..g.len() {
            let [x, y, z] = g.coords(i);
            g.data[i] = f(x as f32, y as f32, z as f32) as u8;
        }
        g
    }

    /// Random noise smoothed with sigma 1.5 and cut at its mean: blobby
    /// shapes with tunnels and cavities.
    fn random_blob(seed: u64, dims: [usize; 3]) -> VoxelGrid<u8> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut g = VoxelGrid::filled(dims, Vec3::ZERO, 1.0, 0f32).unwrap();
        for v in g.data.iter_mut() {
            *v = rng.random::<f32>();
        }
        let s = crate::volume::gaussian_filter(&g, 1.5, 4.0, &Job::new()).unwrap();
        let mean = s.data.iter().sum::<f32>() / s.len() as f32;
        binarize(&s, mean)
    }

    #[test]
    fn fast_thinning_matches_reference_twin() {
        let shapes = vec![
            grid_from_fn([12, 9, 8], |x, y, z| {
                (2.0..10.0).contains(&x) && (2.0..7.0).contains(&y) && (2.0..6.0).contains(&z)
            }),
            grid_from_fn([16, 16, 8], |x, y, z| {
                let r = ((x - 7.5).powi(2) + (y - 7.5).powi(2)).sqrt();
                (r - 5.0).powi(2) + (z - 3.5).powi(2) < 4.0
            }),
            random_blob(5, [14, 13, 12]),
            random_blob(6, [15, 11, 1]),
        ];
        for g in shapes {
            let fast = thin_lee(&g, &Job::new()).unwrap();
            let slow = thin_lee_reference(&g).unwrap();
            assert_eq!(fast, slow);
            assert!(fast.count_set() > 0, "{} set before", g.count_set());
            assert!(fast.count_set() < g.count_set());
        }
    }

    #[test]
    fn thin_bar_becomes_a_line_and_keeps_its_ends() {
        let g = grid_from_fn([20, 7, 7], |x, y, z| {
            (2.0..18.0).contains(&x) && (2.0..5.0).contains(&y) && (2.0..5.0).contains(&z)
        });
        let s = thin_lee(&g, &Job::new()).unwrap();
        let pts = s.set_voxel_centres();
        assert!(pts.len() >= 10, "{}", pts.len());
        for p in &pts {
            assert!(
                (p.y - 3.0).abs() <= 1.0 && (p.z - 3.0).abs() <= 1.0,
                "{p:?}"
            );
        }
        let xs: Vec<f32> = pts.iter().map(|p| p.x).collect();
        assert!(xs.iter().cloned().fold(f32::INFINITY, f32::min) <= 4.0);
        assert!(xs.iter().cloned().fold(f32::NEG_INFINITY, f32::max) >= 15.0);
    }

    #[test]
    fn torus_skeleton_keeps_its_loop() {
        // A loop survives thinning: the skeleton of a solid torus is a ring,
        // so it is one component whose removal of any voxel is never simple.
        let g = grid_from_fn([20, 20, 9], |x, y, z| {
            let r = ((x - 9.5).powi(2) + (y - 9.5).powi(2)).sqrt();
            (r - 6.0).powi(2) + (z - 4.0).powi(2) < 6.0
        });
        let s = thin_lee(&g, &Job::new()).unwrap();
        let n = s.count_set();
        assert!(n >= 20, "{n}");
        for p in s.set_voxel_centres() {
            let r = ((p.x - 9.5).powi(2) + (p.y - 9.5).powi(2)).sqrt();
            assert!((r - 6.0).abs() < 1.6, "{p:?}");
        }
    }

    #[test]
    fn deterministic_across_thread_counts() {
        let g = random_blob(11, [40, 36, 30]);
        let run = |threads| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| thin_lee(&g, &Job::new()).unwrap())
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn rejects_non_binary_and_honours_cancel() {
        let g = VoxelGrid::filled([3, 3, 3], Vec3::ZERO, 1.0, 2u8).unwrap();
        assert!(thin_lee(&g, &Job::new()).is_err());
        let job = Job::new();
        job.cancel();
        let g = VoxelGrid::filled([3, 3, 3], Vec3::ZERO, 1.0, 1u8).unwrap();
        assert_eq!(thin_lee(&g, &job), Err(crate::error::Error::Cancelled));
    }
}
