//! Separable 3D Gaussian filtering of voxel grids (RfM paper 001, Eq. 5:
//! `V_sigma = V * G(.; sigma)`) and binarisation at a threshold (0.5 in
//! RfM Sec. 4.1), the step that closes gaps between the shells of
//! multi-shell meshes before thinning.
//!
//! The kernel and boundary handling are those of
//! `scipy.ndimage.gaussian_filter(v, sigma, mode='constant', cval=0,
//! truncate=4.0)`: radius `floor(truncate * sigma + 0.5)`, weights
//! `exp(-x^2 / (2 sigma^2))` normalised to sum 1, voxels outside the grid
//! read as 0, axes filtered z, then y, then x (numpy axes 0, 1, 2 of the
//! `(nz, ny, nx)` view). Each output value is a fixed-order sum of at most
//! `2 * radius + 1` (25 for sigma 3) positive-weight terms per axis, so it is
//! accumulated in `f32`: the relative rounding error stays below 1e-6, far
//! under anything the 0.5 threshold can see, and it keeps the filter
//! vectorised. Every output value is computed by exactly one thread in a
//! fixed order, so results are bit-identical on any thread count.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::VoxelGrid;
use crate::error::{Error, Result};
use crate::job::Job;

/// Smoothing settings of RfM Sec. 4.1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GaussianConfig {
    /// Standard deviation in voxels (RfM Table S-params: sigma = 3.0 at a
    /// 256^3 grid; Eq. 5).
    pub sigma_voxels: f32,
    /// The kernel is cut at `truncate * sigma` voxels (scipy's default 4).
    pub truncate: f32,
    /// Voxels whose smoothed value is strictly greater than this are inside
    /// (RfM Sec. 4.1: binarise at 0.5).
    pub threshold: f32,
}

impl Default for GaussianConfig {
    fn default() -> Self {
        Self {
            sigma_voxels: 3.0,
            truncate: 4.0,
            threshold: 0.5,
        }
    }
}

impl GaussianConfig {
    fn validate(&self) -> Result<()> {
        if !(self.sigma_voxels.is_finite() && self.sigma_voxels >= 0.0) {
            return Err(Error::input(format!(
                "Gaussian sigma must be finite and >= 0 voxels, got {}",
                self.sigma_voxels
            )));
        }
        if !(self.truncate.is_finite() && self.truncate >= 0.0) {
            return Err(Error::input(format!(
                "Gaussian truncate must be finite and >= 0, got {}",
                self.truncate
            )));
        }
        if !self.threshold.is_finite() {
            return Err(Error::input(format!(
                "binarisation threshold must be finite, got {}",
                self.threshold
            )));
        }
        Ok(())
    }
}

/// The normalised 1D Gaussian weights for `sigma` (in samples), cut at
/// radius `floor(truncate * sigma + 0.5)`: `w[k] ~ exp(-(k - r)^2 / (2
/// sigma^2))`, summing to 1 (the discrete `G` of Eq. 5, as scipy builds it).
/// Sigma 0 gives the identity kernel `[1]`.
pub fn gaussian_kernel(sigma: f32, truncate: f32) -> Result<Vec<f32>> {
    GaussianConfig {
        sigma_voxels: sigma,
        truncate,
        threshold: 0.5,
    }
    .validate()?;
    let sigma = sigma as f64;
    let radius = (truncate as f64 * sigma + 0.5).floor() as i64;
    if sigma == 0.0 || radius == 0 {
        return Ok(vec![1.0]);
    }
    if radius > 1 << 20 {
        return Err(Error::input(format!(
            "Gaussian radius {radius} voxels is too large; lower sigma or truncate"
        )));
    }
    let raw: Vec<f64> = (-radius..=radius)
        .map(|x| (-0.5 / (sigma * sigma) * (x * x) as f64).exp())
        .collect();
    let sum: f64 = raw.iter().sum();
    Ok(raw.iter().map(|w| (w / sum) as f32).collect())
}

/// Smooths `grid` with a separable Gaussian of `sigma_voxels` (Eq. 5), zero
/// outside the grid, truncated at `truncate` sigmas; see the module docs for
/// the exact kernel. Non-finite values are rejected before any work.
pub fn gaussian_filter(
    grid: &VoxelGrid<f32>,
    sigma_voxels: f32,
    truncate: f32,
    job: &Job,
) -> Result<VoxelGrid<f32>> {
    if let Some(i) = grid.data.iter().position(|v| !v.is_finite()) {
        return Err(Error::input(format!(
            "voxel {:?} holds a non-finite value {}; the Gaussian filter needs finite input",
            grid.coords(i),
            grid.data[i]
        )));
    }
    let weights = gaussian_kernel(sigma_voxels, truncate)?;
    let data = filter_separable(&grid.data, grid.dims, &weights, job)?;
    Ok(VoxelGrid {
        dims: grid.dims,
        origin: grid.origin,
        cell_size: grid.cell_size,
        data,
    })
}

/// Occupancy from a density: 1 where the value is strictly above `threshold`.
pub fn binarize(grid: &VoxelGrid<f32>, threshold: f32) -> VoxelGrid<u8> {
    grid.map(|v| (v > threshold) as u8)
}

/// RfM Sec. 4.1 in one call: Gaussian-smooth an occupancy grid (Eq. 5) and
/// binarise it at `config.threshold`. The input must hold only 0 and 1.
pub fn smooth_and_binarize(
    occupancy: &VoxelGrid<u8>,
    config: &GaussianConfig,
    job: &Job,
) -> Result<VoxelGrid<u8>> {
    config.validate()?;
    occupancy.check_binary()?;
    let weights = gaussian_kernel(config.sigma_voxels, config.truncate)?;
    let density: Vec<f32> = occupancy.data.par_iter().map(|&v| v as f32).collect();
    let smoothed = filter_separable(&density, occupancy.dims, &weights, job)?;
    let threshold = config.threshold;
    Ok(VoxelGrid {
        dims: occupancy.dims,
        origin: occupancy.origin,
        cell_size: occupancy.cell_size,
        data: smoothed
            .par_iter()
            .map(|&v| (v > threshold) as u8)
            .collect(),
    })
}

/// `out[i] += w * src[i]` over equal-length slices (vectorises).
#[inline]
fn axpy(out: &mut [f32], w: f32, src: &[f32]) {
    for (o, &s) in out.iter_mut().zip(src) {
        *o += w * s;
    }
}

/// One correlation of a line with `weights` centred on the middle tap, zero
/// outside `[0, len)`, taps summed in ascending order for every sample.
fn correlate_line(out: &mut [f32], src: &[f32], weights: &[f32]) {
    let len = src.len() as i64;
    let radius = (weights.len() / 2) as i64;
    out.fill(0.0);
    for (k, &w) in weights.iter().enumerate() {
        let shift = k as i64 - radius;
        // out[x] += w * src[x + shift] for x in [lo, hi).
        let lo = (-shift).clamp(0, len);
        let hi = (len - shift).clamp(0, len);
        if lo < hi {
            let (lo, hi) = (lo as usize, hi as usize);
            let s0 = (lo as i64 + shift) as usize;
            axpy(&mut out[lo..hi], w, &src[s0..s0 + (hi - lo)]);
        }
    }
}

/// Per row `(y, z)`: whether any value is non-zero. Occupancy grids of
/// characters are mostly empty, and skipping all-zero rows (whose terms
/// would add exactly 0) is what keeps a 256^3 filter well under a second.
fn nonzero_rows(data: &[f32], nx: usize) -> Vec<bool> {
    data.par_chunks(nx)
        .map(|row| row.iter().any(|&v| v != 0.0))
        .collect()
}

/// The three 1D passes: z, then y, then x (scipy's axis order), each one
/// parallel over z-slices with a fixed per-sample summation order. Rows of
/// zeros are skipped, which changes no value.
fn filter_separable(src: &[f32], dims: [usize; 3], weights: &[f32], job: &Job) -> Result<Vec<f32>> {
    let [nx, ny, nz] = dims;
    let slice = nx * ny;
    let radius = (weights.len() / 2) as i64;
    job.checkpoint()?;

    // z pass: row (y, z) of the output sums rows (y, z + k) of the input.
    let live = nonzero_rows(src, nx);
    let mut after_z = vec![0f32; src.len()];
    after_z
        .par_chunks_mut(slice)
        .enumerate()
        .for_each(|(z, out)| {
            for (k, &w) in weights.iter().enumerate() {
                let zz = z as i64 + k as i64 - radius;
                if zz < 0 || zz as usize >= nz {
                    continue;
                }
                let zz = zz as usize;
                for y in 0..ny {
                    if live[y + ny * zz] {
                        let s = (y + ny * zz) * nx;
                        axpy(&mut out[y * nx..(y + 1) * nx], w, &src[s..s + nx]);
                    }
                }
            }
        });
    job.checkpoint()?;

    // y pass: inside each slice, row y sums rows y + k.
    let live = nonzero_rows(&after_z, nx);
    let mut after_y = vec![0f32; src.len()];
    after_y
        .par_chunks_mut(slice)
        .zip(after_z.par_chunks(slice))
        .enumerate()
        .for_each(|(z, (out, inp))| {
            for y in 0..ny {
                let row = &mut out[y * nx..(y + 1) * nx];
                for (k, &w) in weights.iter().enumerate() {
                    let yy = y as i64 + k as i64 - radius;
                    if yy >= 0 && (yy as usize) < ny && live[yy as usize + ny * z] {
                        let yy = yy as usize;
                        axpy(row, w, &inp[yy * nx..(yy + 1) * nx]);
                    }
                }
            }
        });
    job.checkpoint()?;

    // x pass: along each row, into the z pass's buffer (fully overwritten).
    let live = nonzero_rows(&after_y, nx);
    let mut after_x = after_z;
    after_x
        .par_chunks_mut(slice)
        .zip(after_y.par_chunks(slice))
        .enumerate()
        .for_each(|(z, (out, inp))| {
            for (y, (o, i)) in out.chunks_mut(nx).zip(inp.chunks(nx)).enumerate() {
                if live[y + ny * z] {
                    correlate_line(o, i, weights);
                } else {
                    o.fill(0.0);
                }
            }
        });
    job.checkpoint()?;
    Ok(after_x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Direct (non-separable) correlation with the product kernel: the slow
    /// twin of `filter_separable`, accumulated in f64.
    fn filter_reference(src: &[f32], dims: [usize; 3], weights: &[f32]) -> Vec<f32> {
        let [nx, ny, nz] = dims;
        let r = (weights.len() / 2) as i64;
        let mut out = vec![0f32; src.len()];
        for z in 0..nz as i64 {
            for y in 0..ny as i64 {
                for x in 0..nx as i64 {
                    let mut acc = 0f64;
                    for dz in -r..=r {
                        for dy in -r..=r {
                            for dx in -r..=r {
                                let (xx, yy, zz) = (x + dx, y + dy, z + dz);
                                if xx < 0
                                    || yy < 0
                                    || zz < 0
                                    || xx >= nx as i64
                                    || yy >= ny as i64
                                    || zz >= nz as i64
                                {
                                    continue;
                                }
                                let w = weights[(dx + r) as usize] as f64
                                    * weights[(dy + r) as usize] as f64
                                    * weights[(dz + r) as usize] as f64;
                                acc += w * src[(xx + nx as i64 * (yy + ny as i64 * zz)) as usize]
                                    as f64;
                            }
                        }
                    }
                    out[(x + nx as i64 * (y + ny as i64 * z)) as usize] = acc as f32;
                }
            }
        }
        out
    }

    #[test]
    fn kernel_matches_scipy_construction() {
        let w = gaussian_kernel(3.0, 4.0).unwrap();
        assert_eq!(w.len(), 25);
        let sum: f64 = w.iter().map(|&v| v as f64).sum();
        assert!((sum - 1.0).abs() < 1e-6);
        // scipy.ndimage._filters._gaussian_kernel1d(3, 0, 12)[12].
        assert!((w[12] - 0.132_984_54).abs() < 1e-7, "{}", w[12]);
        assert!((w[0] - w[24]).abs() == 0.0);
        assert_eq!(gaussian_kernel(0.0, 4.0).unwrap(), vec![1.0]);
        assert_eq!(gaussian_kernel(1.0, 1.4).unwrap().len(), 3);
        assert!(gaussian_kernel(f32::NAN, 4.0).is_err());
        assert!(gaussian_kernel(-1.0, 4.0).is_err());
    }

    #[test]
    fn separable_filter_matches_direct_reference() {
        let dims = [7, 5, 6];
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let src: Vec<f32> = (0..7 * 5 * 6).map(|_| rng.random::<f32>()).collect();
        for sigma in [0.7f32, 1.3] {
            let w = gaussian_kernel(sigma, 4.0).unwrap();
            let fast = filter_separable(&src, dims, &w, &Job::new()).unwrap();
            let slow = filter_reference(&src, dims, &w);
            for (a, b) in fast.iter().zip(&slow) {
                assert!((a - b).abs() < 1e-5, "{a} vs {b}");
            }
        }
    }

    #[test]
    fn constant_interior_is_preserved_and_edges_fall_off() {
        let g = VoxelGrid::filled([30, 30, 30], Vec3::ZERO, 1.0, 1.0f32).unwrap();
        let s = gaussian_filter(&g, 2.0, 4.0, &Job::new()).unwrap();
        let c = s.data[s.index(15, 15, 15)];
        assert!((c - 1.0).abs() < 1e-5, "{c}");
        // Zero padding: scipy's gaussian_filter(ones, 2, mode='constant')
        // gives 0.21571645 at a corner.
        let corner = s.data[0];
        assert!((corner - 0.215_716_45).abs() < 1e-6, "{corner}");
    }

    #[test]
    fn smoothing_closes_a_one_voxel_gap_between_shells() {
        // Two slabs separated by a one-voxel gap fuse after sigma-1 smoothing.
        let mut g = VoxelGrid::filled([20, 20, 20], Vec3::ZERO, 1.0, 0u8).unwrap();
        for z in 3..17 {
            for y in 3..17 {
                for x in (3..9).chain(10..16) {
                    let i = g.index(x, y, z);
                    g.data[i] = 1;
                }
            }
        }
        let cfg = GaussianConfig {
            sigma_voxels: 1.0,
            ..Default::default()
        };
        let b = smooth_and_binarize(&g, &cfg, &Job::new()).unwrap();
        assert_eq!(b.data[b.index(9, 10, 10)], 1);
        assert_eq!(b.data[b.index(0, 10, 10)], 0);
    }

    #[test]
    fn deterministic_across_thread_counts() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let dims = [33, 17, 21];
        let data: Vec<u8> = (0..33 * 17 * 21)
            .map(|_| rng.random_bool(0.4) as u8)
            .collect();
        let g = VoxelGrid::new(dims, Vec3::ZERO, 1.0, data).unwrap();
        let run = |threads| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let f = gaussian_filter(&g.map(|v| v as f32), 1.5, 4.0, &Job::new()).unwrap();
                f.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            })
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn rejects_bad_input_and_honours_cancel() {
        let g = VoxelGrid::filled([2, 2, 2], Vec3::ZERO, 1.0, f32::NAN).unwrap();
        assert!(gaussian_filter(&g, 1.0, 4.0, &Job::new()).is_err());
        let occ = VoxelGrid::filled([2, 2, 2], Vec3::ZERO, 1.0, 3u8).unwrap();
        assert!(smooth_and_binarize(&occ, &GaussianConfig::default(), &Job::new()).is_err());
        let job = Job::new();
        job.cancel();
        let ok = VoxelGrid::filled([2, 2, 2], Vec3::ZERO, 1.0, 1u8).unwrap();
        assert_eq!(
            smooth_and_binarize(&ok, &GaussianConfig::default(), &job),
            Err(Error::Cancelled)
        );
    }
}
