//! Times RfM Sec. 4.1's raster steps at the paper's 256^3 resolution:
//! Gaussian smoothing (sigma 3, Eq. 5) + binarisation at 0.5, then Lee
//! thinning. Run: `cargo run --release -p limber-core --example
//! volume_smooth_bench [N]`. Prints one line per step (best of 3 for the
//! filter). The scipy peer is `bench/volume_smooth_peer.py`.

use std::time::Instant;

use glam::Vec3;
use limber_core::volume::{smooth_and_binarize, thin_lee, GaussianConfig, VoxelGrid};
use limber_core::Job;

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(256);
    // A character-like solid: an ellipsoid body with four limbs, one voxel gap between shells.
    let mut g = VoxelGrid::filled([n, n, n], Vec3::ZERO, 1.0 / n as f32, 0u8).expect("grid");
    let c = n as f32 / 2.0;
    for i in 0..g.len() {
        let [x, y, z] = g.coords(i);
        let (x, y, z) = (x as f32 - c, y as f32 - c, z as f32 - c);
        let s = n as f32;
        let body =
            (x / (0.18 * s)).powi(2) + (y / (0.12 * s)).powi(2) + (z / (0.3 * s)).powi(2) < 1.0;
        let limb = |ox: f32, oz: f32| {
            ((x - ox).powi(2) + y.powi(2)).sqrt() < 0.04 * s && (z - oz).abs() < 0.18 * s
        };
        let limbs = limb(0.22 * s, -0.05 * s)
            || limb(-0.22 * s, -0.05 * s)
            || limb(0.08 * s, -0.38 * s)
            || limb(-0.08 * s, -0.38 * s);
        g.data[i] = (body || limbs) as u8;
    }
    let job = Job::new();
    let cfg = GaussianConfig::default();
    let mut best = f64::INFINITY;
    let mut smooth = None;
    for _ in 0..3 {
        let t = Instant::now();
        let s = smooth_and_binarize(&g, &cfg, &job).expect("smooth");
        best = best.min(t.elapsed().as_secs_f64());
        smooth = Some(s);
    }
    let smooth = smooth.expect("ran");
    println!(
        "smooth_and_binarize {n}^3 sigma 3: {:.3} s (best of 3, {} threads), {} voxels inside",
        best,
        rayon::current_num_threads(),
        smooth.count_set()
    );
    let t = Instant::now();
    let skel = thin_lee(&smooth, &job).expect("thin");
    println!(
        "thin_lee {n}^3: {:.3} s, {} skeleton voxels",
        t.elapsed().as_secs_f64(),
        skel.count_set()
    );
    std::fs::write("/tmp/volume_bench_smooth.raw", &smooth.data).ok();
}
