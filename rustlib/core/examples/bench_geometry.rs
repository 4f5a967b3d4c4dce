//! Geometry benchmark driver (not a test): closest-point queries, kNN and
//! voxelisation on a 20k-triangle multi-shell mesh.
//!
//! `cargo run --release -p limber-core --example bench_geometry -- OUT_DIR`
//! writes the mesh and query points to OUT_DIR (raw little-endian f32 / u32)
//! so `bench/bench_geometry.py` can time its peers on the same data, and
//! prints one JSON object of timings (best of several runs, seconds).

use std::io::Write;
use std::time::Instant;

use glam::Vec3;
use limber_core::mesh::shapes::{concat, open_box, uv_sphere};
use limber_core::mesh::{closest_point_brute_force, voxelize, Bvh, KdTree, TriMesh};
use limber_core::Job;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Six interpenetrating UV spheres (one inside-out) and an open box:
/// 20,006 triangles in seven shells.
fn bench_mesh() -> TriMesh {
    let mut shells = Vec::new();
    let centres = [
        Vec3::new(0.0, 0.0, 0.0),
        Vec3::new(0.8, 0.0, 0.1),
        Vec3::new(-0.7, 0.3, 0.0),
        Vec3::new(0.0, 0.9, -0.2),
        Vec3::new(0.1, -0.8, 0.3),
        Vec3::new(0.0, 0.1, 0.8),
    ];
    for (i, c) in centres.iter().enumerate() {
        let mut s = uv_sphere(*c, 0.55 + 0.05 * i as f32, 64, 27);
        if i == 3 {
            for t in s.triangles.iter_mut() {
                t.swap(1, 2);
            }
        }
        shells.push(s);
    }
    let mut b = open_box(0.5);
    for p in b.positions.iter_mut() {
        *p += Vec3::new(0.0, 0.0, -1.0);
    }
    shells.push(b);
    concat(&shells)
}

fn best_of<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..runs {
        let t = Instant::now();
        let r = f();
        best = best.min(t.elapsed().as_secs_f64());
        out = Some(r);
    }
    (best, out.expect("runs >= 1"))
}

fn write_f32(path: &std::path::Path, data: &[f32]) -> std::io::Result<()> {
    let mut f = std::fs::File::create(path)?;
    for x in data {
        f.write_all(&x.to_le_bytes())?;
    }
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out_dir = std::path::PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "/tmp/limber_bench_geometry".into()),
    );
    std::fs::create_dir_all(&out_dir)?;
    let mesh = bench_mesh();
    let (lo, hi) = mesh.bounds();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let n_points = 100_000;
    let pad = 0.1 * (hi - lo);
    let queries: Vec<Vec3> = (0..n_points)
        .map(|_| {
            Vec3::new(
                rng.random_range(lo.x - pad.x..hi.x + pad.x),
                rng.random_range(lo.y - pad.y..hi.y + pad.y),
                rng.random_range(lo.z - pad.z..hi.z + pad.z),
            )
        })
        .collect();
    write_f32(
        &out_dir.join("vertices.f32"),
        &mesh
            .positions
            .iter()
            .flat_map(|p| p.to_array())
            .collect::<Vec<_>>(),
    )?;
    write_f32(
        &out_dir.join("queries.f32"),
        &queries
            .iter()
            .flat_map(|p| p.to_array())
            .collect::<Vec<_>>(),
    )?;
    let tris: Vec<u8> = mesh
        .triangles
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    std::fs::write(out_dir.join("triangles.u32"), tris)?;

    let threads = rayon::current_num_threads();
    let (bvh_build, bvh) = best_of(5, || Bvh::build(&mesh));
    let (closest, hits) = best_of(5, || bvh.closest_points(&queries));
    let hits = hits?;
    let mean_distance = hits.iter().map(|h| h.distance as f64).sum::<f64>() / hits.len() as f64;
    // Brute-force bound on a 1,000-point subset (serial), scaled to 100k.
    let (brute_subset, _) = best_of(1, || {
        queries[..1000]
            .iter()
            .map(|q| closest_point_brute_force(&mesh, *q))
            .collect::<Vec<_>>()
    });
    let brute_estimate = brute_subset * (n_points as f64 / 1000.0) / threads as f64;

    let (kd_build, tree) = best_of(5, || KdTree::build(&queries));
    let tree = tree?;
    let (knn, nb) = best_of(5, || tree.knn(&queries, 8));
    let nb = nb?;
    let mean_knn_d2 =
        nb.distances_sq.iter().map(|&d| d as f64).sum::<f64>() / nb.distances_sq.len() as f64;

    let job = Job::new();
    let (voxel, grid) = best_of(3, || voxelize(&mesh, 256, 0, &job));
    let grid = grid?;
    println!(
        "{{\"threads\": {threads}, \"triangles\": {}, \"points\": {n_points}, \"bvh_build_s\": {bvh_build:.6}, \
         \"closest_s\": {closest:.6}, \"closest_mean_distance\": {mean_distance:.6}, \"closest_brute_force_estimate_s\": {brute_estimate:.4}, \
         \"kd_build_s\": {kd_build:.6}, \"knn8_s\": {knn:.6}, \"knn8_mean_d2\": {mean_knn_d2:.8}, \
         \"voxel_256_s\": {voxel:.4}, \"voxel_dims\": {:?}, \"voxel_occupied\": {}}}",
        mesh.triangles.len(),
        grid.dims,
        grid.occupied_count()
    );
    Ok(())
}
