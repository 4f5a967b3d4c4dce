//! Rasteriser benchmark (not a test): forward+backward against forward-only
//! of the same differentiable render, for the silhouette pass (raster ->
//! coverage -> antialias) and the colour pass (raster -> interpolate ->
//! antialias), at 256x256 and 512x512 with 5k / 20k / 100k triangles.
//!
//! Run: `cargo run --release -p limber-core --example bench_raster`
//! Prints one markdown row per case: median milliseconds of each and their
//! ratio. Both timings include projection and the L2 loss against a fixed
//! target; the edge topology is built once, outside the timing.

use std::time::Instant;

use limber_core::loss::image::l2;
use limber_core::render::antialias::{
    antialias, antialias_backward, antialias_events, EdgeTopology,
};
use limber_core::render::camera::{Camera, CameraKind, CameraView, SensorFit};
use limber_core::render::interp::{interpolate, interpolate_backward};
use limber_core::render::raster::{rasterize, rasterize_backward};
use limber_core::Result;

/// Welded UV sphere of radius 1 (one vertex per pole) with about
/// `target_tris` triangles and position-based vertex colours.
fn sphere(target_tris: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>, Vec<f32>) {
    let lat = ((target_tris as f64 / 4.0).sqrt().round() as usize).max(3);
    let lon = 2 * lat;
    let mut p = vec![[0.0f32, 0.0, 1.0]];
    for i in 1..lat {
        let th = std::f64::consts::PI * i as f64 / lat as f64;
        for j in 0..lon {
            let ph = 2.0 * std::f64::consts::PI * j as f64 / lon as f64;
            p.push([
                (th.sin() * ph.cos()) as f32,
                (th.sin() * ph.sin()) as f32,
                th.cos() as f32,
            ]);
        }
    }
    p.push([0.0, 0.0, -1.0]);
    let south = (p.len() - 1) as u32;
    let ring = |i: usize, j: usize| (1 + (i - 1) * lon + j % lon) as u32;
    let mut t = Vec::new();
    for j in 0..lon {
        t.push([0, ring(1, j), ring(1, j + 1)]);
        t.push([south, ring(lat - 1, j + 1), ring(lat - 1, j)]);
    }
    for i in 1..lat - 1 {
        for j in 0..lon {
            let (a, b, c, d) = (
                ring(i, j),
                ring(i, j + 1),
                ring(i + 1, j + 1),
                ring(i + 1, j),
            );
            t.push([a, d, c]);
            t.push([a, c, b]);
        }
    }
    let colours = p
        .iter()
        .flat_map(|v| [0.5 + 0.5 * v[0], 0.5 + 0.5 * v[1], 0.5 + 0.5 * v[2]])
        .collect();
    (p, t, colours)
}

fn camera(res: u32) -> Result<CameraView> {
    Camera {
        kind: CameraKind::Perspective,
        lens_mm: 50.0,
        sensor_width_mm: 36.0,
        sensor_height_mm: 24.0,
        sensor_fit: SensorFit::Auto,
        ortho_scale: None,
        resolution: [res, res],
        // On -Y looking +Y, +Z up, 3.5 m away.
        world_from_camera: [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, -3.5],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ],
        clip_start: 0.1,
        fps: None,
    }
    .view()
}

struct Case<'a> {
    view: &'a CameraView,
    p: &'a [[f32; 3]],
    tris: &'a [[u32; 3]],
    colours: &'a [f32],
    topo: &'a EdgeTopology,
    target: &'a [f32],
}

/// One silhouette render + loss; with `backward`, also the gradient to
/// world positions. Returns a checksum so nothing is optimised away.
fn silhouette(c: &Case, backward: bool) -> Result<f64> {
    let proj = c.view.project(c.p)?;
    let r = rasterize(&proj.screen, c.tris)?;
    let cov = r.coverage();
    let ev = antialias_events(&r, &proj.screen, c.tris, c.topo)?;
    let img = antialias(&cov, 1, &ev)?;
    let (loss, g) = l2(&img, c.target, 1, None)?;
    if !backward {
        return Ok(loss as f64);
    }
    let (_, d_screen) = antialias_backward(&cov, 1, &ev, &proj.screen, c.tris, &g)?;
    let d_p = c.view.project_backward(&proj, &d_screen)?;
    Ok(loss as f64 + d_p[0][0] as f64)
}

fn colour(c: &Case, backward: bool) -> Result<f64> {
    let proj = c.view.project(c.p)?;
    let r = rasterize(&proj.screen, c.tris)?;
    let shaded = interpolate(&r, c.tris, c.colours, 3)?;
    let ev = antialias_events(&r, &proj.screen, c.tris, c.topo)?;
    let img = antialias(&shaded, 3, &ev)?;
    let (loss, g) = l2(&img, c.target, 3, None)?;
    if !backward {
        return Ok(loss as f64);
    }
    let (d_shaded, mut d_screen) = antialias_backward(&shaded, 3, &ev, &proj.screen, c.tris, &g)?;
    let (d_col, d_bary) = interpolate_backward(&r, c.tris, c.colours, 3, &d_shaded)?;
    let d_from_bary = rasterize_backward(&r, &proj.screen, c.tris, &d_bary)?;
    for (a, b) in d_screen.iter_mut().zip(&d_from_bary) {
        for k in 0..3 {
            a[k] += b[k];
        }
    }
    let d_p = c.view.project_backward(&proj, &d_screen)?;
    Ok(loss as f64 + d_p[0][0] as f64 + d_col[0] as f64)
}

/// Median milliseconds of `forward` and of `both`, timed alternately so
/// that both see the same machine load (the 2-core machine is shared).
fn paired_median_ms(
    c: &Case,
    run: fn(&Case, bool) -> Result<f64>,
    reps: usize,
) -> Result<(f64, f64)> {
    let mut sink = 0.0;
    for _ in 0..3 {
        sink += run(c, false)? + run(c, true)?;
    }
    let (mut fwd, mut both) = (Vec::with_capacity(reps), Vec::with_capacity(reps));
    for _ in 0..reps {
        let s = Instant::now();
        sink += run(c, false)?;
        fwd.push(s.elapsed().as_secs_f64() * 1e3);
        let s = Instant::now();
        sink += run(c, true)?;
        both.push(s.elapsed().as_secs_f64() * 1e3);
    }
    if !sink.is_finite() {
        eprintln!("non-finite checksum");
    }
    fwd.sort_by(f64::total_cmp);
    both.sort_by(f64::total_cmp);
    Ok((fwd[reps / 2], both[reps / 2]))
}

fn main() -> Result<()> {
    println!("threads: {}", rayon::current_num_threads());
    println!("| pass | image | triangles | forward ms | forward+backward ms | ratio |");
    println!("|---|---|---|---|---|---|");
    for res in [256u32, 512] {
        let view = camera(res)?;
        for n in [5_000usize, 20_000, 100_000] {
            let (p, tris, colours) = sphere(n);
            let topo = EdgeTopology::new(&tris, p.len())?;
            // Target: the same sphere shifted a little, so gradients are
            // non-zero along the whole silhouette.
            let shifted: Vec<[f32; 3]> = p
                .iter()
                .map(|v| [v[0] * 0.95 + 0.03, v[1], v[2] * 0.95 - 0.02])
                .collect();
            for pass in ["silhouette", "colour"] {
                let mut case = Case {
                    view: &view,
                    p: &shifted,
                    tris: &tris,
                    colours: &colours,
                    topo: &topo,
                    target: &[],
                };
                let target = if pass == "silhouette" {
                    let proj = view.project(&shifted)?;
                    let r = rasterize(&proj.screen, &tris)?;
                    antialias(
                        &r.coverage(),
                        1,
                        &antialias_events(&r, &proj.screen, &tris, &topo)?,
                    )?
                } else {
                    let proj = view.project(&shifted)?;
                    let r = rasterize(&proj.screen, &tris)?;
                    let s = interpolate(&r, &tris, &colours, 3)?;
                    antialias(&s, 3, &antialias_events(&r, &proj.screen, &tris, &topo)?)?
                };
                case.target = &target;
                case.p = &p;
                let run: fn(&Case, bool) -> Result<f64> = if pass == "silhouette" {
                    silhouette
                } else {
                    colour
                };
                let reps = if n >= 100_000 { 21 } else { 41 };
                let (fwd, both) = paired_median_ms(&case, run, reps)?;
                println!(
                    "| {pass} | {res}x{res} | {} | {fwd:.2} | {both:.2} | {:.2} |",
                    tris.len(),
                    both / fwd
                );
            }
        }
    }
    Ok(())
}
