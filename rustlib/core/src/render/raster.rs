//! Tile-binned rasterisation: per pixel the front triangle, its
//! perspective-correct barycentrics and its depth, with a hand-written
//! backward from barycentric gradients to screen vertices.
//!
//! Screen-space barycentrics at a pixel centre `p` are the edge-function
//! ratios `l_k = E_k(p) / A`. Under perspective the surface barycentrics are
//! `b_k = (l_k / z_k) / sum_j (l_j / z_j)` (the hyperbolic interpolation of
//! nvdiffrast / OpenGL, written with view depth `z`), orthographic views use
//! `b_k = l_k`; depth is `sum_k b_k z_k` in both. A pixel is covered when all
//! three `l_k >= 0`; the nearest triangle wins, ties going to the lower
//! triangle index. Both faces are rasterised (no culling), triangles with a
//! corner nearer than `near` or with zero screen area are skipped.
//!
//! [`rasterize`] bins triangles by their screen bounding box into
//! [`TILE_SIZE`]² tiles and runs bands of tiles in parallel;
//! [`rasterize_reference`] loops every pixel over every triangle. Both call
//! the same per-pixel evaluation, so they agree bit for bit.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::real::Real;

/// Side of a square raster tile in pixels.
pub const TILE_SIZE: usize = 16;
/// Triangle id of a pixel no triangle covers.
pub const NO_TRIANGLE: u32 = u32::MAX;

/// Mesh vertices in screen space: `(x_px, y_px, depth)` per vertex (see
/// [`super::camera`]), the image size, and whether the view is perspective.
#[derive(Debug, Clone, PartialEq)]
pub struct ScreenVertices<T> {
    pub width: usize,
    pub height: usize,
    pub perspective: bool,
    /// Triangles with a corner at depth `<= near` are not rasterised.
    pub near: T,
    pub xyz: Vec<[T; 3]>,
}

/// Per-pixel rasterisation output, row-major, `width * height` entries.
#[derive(Debug, Clone, PartialEq)]
pub struct Raster<T> {
    pub width: usize,
    pub height: usize,
    pub perspective: bool,
    /// Front triangle per pixel, or [`NO_TRIANGLE`].
    pub triangle: Vec<u32>,
    /// Perspective-correct barycentrics of the front triangle (zero where
    /// no triangle).
    pub bary: Vec<[T; 3]>,
    /// View depth of the front surface (`+inf` where no triangle).
    pub depth: Vec<T>,
}

impl<T: Real> Raster<T> {
    /// Coverage mask: 1 where a triangle covers the pixel centre, else 0.
    pub fn coverage(&self) -> Vec<T> {
        self.triangle
            .iter()
            .map(|&t| {
                if t == NO_TRIANGLE {
                    T::zero()
                } else {
                    T::one()
                }
            })
            .collect()
    }
}

/// Validates screen vertices and triangles at the entry of every kernel.
pub(crate) fn check_mesh<T: Real>(
    screen: &ScreenVertices<T>,
    triangles: &[[u32; 3]],
) -> Result<()> {
    if screen.width == 0 || screen.height == 0 {
        return Err(Error::input(format!(
            "image is {}x{} pixels; both sides must be at least 1",
            screen.width, screen.height
        )));
    }
    if let Some(i) = screen
        .xyz
        .iter()
        .position(|v| v.iter().any(|c| !c.is_finite()))
    {
        return Err(Error::input(format!(
            "screen vertex {i} has a NaN or infinite coordinate"
        )));
    }
    let n = screen.xyz.len() as u64;
    if let Some(t) = triangles
        .iter()
        .position(|tri| tri.iter().any(|&v| v as u64 >= n))
    {
        return Err(Error::input(format!(
            "triangle {t} refers to vertex {:?}, but there are only {n} screen vertices",
            triangles[t]
        )));
    }
    Ok(())
}

/// Edge function `E(a, b, p)`: twice the signed area of `(a, b, p)`.
#[inline(always)]
fn edge<T: Real>(a: [T; 3], b: [T; 3], px: T, py: T) -> T {
    (b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0])
}

/// A triangle ready to rasterise: corners and the pixel range its bounding
/// box covers (inclusive pixel indices, clipped to the image).
#[derive(Clone, Copy)]
struct Setup<T> {
    v: [[T; 3]; 3],
    inv_area: T,
    inv_z: [T; 3],
    positive: bool,
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
}

fn setup<T: Real>(screen: &ScreenVertices<T>, tri: [u32; 3]) -> Option<Setup<T>> {
    let v = tri.map(|i| screen.xyz[i as usize]);
    if v.iter().any(|c| c[2] <= screen.near) {
        return None;
    }
    let area = edge(v[0], v[1], v[2][0], v[2][1]);
    if area == T::zero() {
        return None;
    }
    let half = T::of(0.5);
    let lo_x = v[0][0].min(v[1][0]).min(v[2][0]) - half;
    let hi_x = v[0][0].max(v[1][0]).max(v[2][0]) - half;
    let lo_y = v[0][1].min(v[1][1]).min(v[2][1]) - half;
    let hi_y = v[0][1].max(v[1][1]).max(v[2][1]) - half;
    let (w, h) = (screen.width as f64, screen.height as f64);
    // Pixel i's centre is i + 0.5: it lies in the box when lo <= i <= hi.
    let x0 = lo_x.to64().ceil().max(0.0);
    let x1 = hi_x.to64().floor().min(w - 1.0);
    let y0 = lo_y.to64().ceil().max(0.0);
    let y1 = hi_y.to64().floor().min(h - 1.0);
    if x0 > x1 || y0 > y1 {
        return None;
    }
    Some(Setup {
        v,
        inv_area: T::one() / area,
        inv_z: v.map(|c| T::one() / c[2]),
        positive: area > T::zero(),
        x0: x0 as usize,
        x1: x1 as usize,
        y0: y0 as usize,
        y1: y1 as usize,
    })
}

/// Barycentrics and depth of triangle `v` at pixel `(ix, iy)`, or `None`
/// when the pixel centre is outside. The one evaluation both rasterisers use.
#[inline(always)]
fn eval_pixel<T: Real>(
    s: &Setup<T>,
    ix: usize,
    iy: usize,
    perspective: bool,
) -> Option<([T; 3], T)> {
    let v = &s.v;
    let half = T::of(0.5);
    let px = T::of(ix as f64) + half;
    let py = T::of(iy as f64) + half;
    let e = [
        edge(v[1], v[2], px, py),
        edge(v[2], v[0], px, py),
        edge(v[0], v[1], px, py),
    ];
    let inside = if s.positive {
        e[0] >= T::zero() && e[1] >= T::zero() && e[2] >= T::zero()
    } else {
        e[0] <= T::zero() && e[1] <= T::zero() && e[2] <= T::zero()
    };
    if !inside {
        return None;
    }
    let l = e.map(|x| x * s.inv_area);
    if perspective {
        let q = [l[0] * s.inv_z[0], l[1] * s.inv_z[1], l[2] * s.inv_z[2]];
        let inv_s = T::one() / (q[0] + q[1] + q[2]);
        let b = q.map(|x| x * inv_s);
        Some((b, b[0] * v[0][2] + b[1] * v[1][2] + b[2] * v[2][2]))
    } else {
        Some((l, l[0] * v[0][2] + l[1] * v[1][2] + l[2] * v[2][2]))
    }
}

fn empty_raster<T: Real>(screen: &ScreenVertices<T>) -> Raster<T> {
    let n = screen.width * screen.height;
    Raster {
        width: screen.width,
        height: screen.height,
        perspective: screen.perspective,
        triangle: vec![NO_TRIANGLE; n],
        bary: vec![[T::zero(); 3]; n],
        depth: vec![T::infinity(); n],
    }
}

/// Tile-binned rasterisation (see the module doc for the coverage and
/// barycentric rules). Deterministic on any thread count: each band of tile
/// rows is written by one task, triangles are visited in index order.
pub fn rasterize<T: Real>(screen: &ScreenVertices<T>, triangles: &[[u32; 3]]) -> Result<Raster<T>> {
    check_mesh(screen, triangles)?;
    let (w, h) = (screen.width, screen.height);
    let tiles_x = w.div_ceil(TILE_SIZE);
    let tiles_y = h.div_ceil(TILE_SIZE);
    let setups: Vec<Option<Setup<T>>> = triangles
        .par_iter()
        .with_min_len(1024)
        .map(|&t| setup(screen, t))
        .collect();
    // Triangles are binned in index order, which fixes the depth-tie rule.
    let spans: Vec<Option<[usize; 4]>> = setups
        .iter()
        .map(|s| {
            s.as_ref().map(|s| {
                [
                    s.x0 / TILE_SIZE,
                    s.x1 / TILE_SIZE,
                    s.y0 / TILE_SIZE,
                    s.y1 / TILE_SIZE,
                ]
            })
        })
        .collect();
    let bins = super::bins::TileBins::build(&spans, 0..setups.len(), tiles_x, tiles_y);
    let mut out = empty_raster(screen);
    let band = TILE_SIZE * w;
    out.triangle
        .par_chunks_mut(band)
        .zip(out.bary.par_chunks_mut(band))
        .zip(out.depth.par_chunks_mut(band))
        .enumerate()
        .for_each(|(ty, ((tri_band, bary_band), depth_band))| {
            for tx in 0..tiles_x {
                let tile = ty * tiles_x + tx;
                let (tile_x0, tile_y0) = (tx * TILE_SIZE, ty * TILE_SIZE);
                let tile_x1 = (tile_x0 + TILE_SIZE).min(w) - 1;
                let tile_y1 = (tile_y0 + TILE_SIZE).min(h) - 1;
                for &t in bins.items(tile) {
                    let Some(s) = setups[t as usize] else {
                        continue;
                    };
                    for iy in s.y0.max(tile_y0)..=s.y1.min(tile_y1) {
                        let row = (iy - tile_y0) * w;
                        for ix in s.x0.max(tile_x0)..=s.x1.min(tile_x1) {
                            if let Some((b, z)) = eval_pixel(&s, ix, iy, screen.perspective) {
                                let k = row + ix;
                                if z < depth_band[k] {
                                    depth_band[k] = z;
                                    bary_band[k] = b;
                                    tri_band[k] = t;
                                }
                            }
                        }
                    }
                }
            }
        });
    Ok(out)
}

/// Brute-force twin of [`rasterize`]: every pixel tests every triangle in
/// index order. Slow; exists to prove the binned rasteriser right.
pub fn rasterize_reference<T: Real>(
    screen: &ScreenVertices<T>,
    triangles: &[[u32; 3]],
) -> Result<Raster<T>> {
    check_mesh(screen, triangles)?;
    let setups: Vec<Option<Setup<T>>> = triangles.iter().map(|&t| setup(screen, t)).collect();
    let mut out = empty_raster(screen);
    for iy in 0..screen.height {
        for ix in 0..screen.width {
            let k = iy * screen.width + ix;
            for (t, s) in setups.iter().enumerate() {
                let Some(s) = s else { continue };
                if let Some((b, z)) = eval_pixel(s, ix, iy, screen.perspective) {
                    if z < out.depth[k] {
                        out.depth[k] = z;
                        out.bary[k] = b;
                        out.triangle[k] = t as u32;
                    }
                }
            }
        }
    }
    Ok(out)
}

/// Gradient of one pixel's barycentrics with respect to its triangle's
/// corners, contracted with `db`: returns `d corner[k][c]` flattened as
/// `[k * 3 + c]`. Differentiates `l_k = E_k / A`, `q_k = l_k / z_k`,
/// `b_k = q_k / sum q` (module doc) by hand.
#[inline(always)]
fn bary_backward_pixel<T: Real>(
    v: &[[T; 3]; 3],
    ix: usize,
    iy: usize,
    perspective: bool,
    db: [T; 3],
) -> [T; 9] {
    let half = T::of(0.5);
    let px = T::of(ix as f64) + half;
    let py = T::of(iy as f64) + half;
    let area = edge(v[0], v[1], v[2][0], v[2][1]);
    let inv_area = T::one() / area;
    let e = [
        edge(v[1], v[2], px, py),
        edge(v[2], v[0], px, py),
        edge(v[0], v[1], px, py),
    ];
    let l = e.map(|x| x * inv_area);
    let mut g = [T::zero(); 9];
    let dl = if perspective {
        let q = [l[0] / v[0][2], l[1] / v[1][2], l[2] / v[2][2]];
        let s = q[0] + q[1] + q[2];
        let b = q.map(|x| x / s);
        // d q_k = (db_k - sum_j db_j b_j) / s
        let dot = db[0] * b[0] + db[1] * b[1] + db[2] * b[2];
        let dq = db.map(|x| (x - dot) / s);
        let mut dl = [T::zero(); 3];
        for k in 0..3 {
            dl[k] = dq[k] / v[k][2];
            g[k * 3 + 2] = -dq[k] * q[k] / v[k][2];
        }
        dl
    } else {
        db
    };
    // l_k = e_k / A: d e_k = dl_k / A, d A = -sum_k dl_k l_k / A.
    let de = dl.map(|x| x * inv_area);
    let da = -(dl[0] * l[0] + dl[1] * l[1] + dl[2] * l[2]) * inv_area;
    // E(a, b, p) partials: dE/da = (b.y - p.y, p.x - b.x),
    // dE/db = (p.y - a.y, a.x - p.x). E_0 = E(v1, v2, p), E_1 = E(v2, v0, p),
    // E_2 = E(v0, v1, p); A = E(v0, v1, v2).
    let mut add_edge = |a: usize, b: usize, qx: T, qy: T, w: T| {
        g[a * 3] += w * (v[b][1] - qy);
        g[a * 3 + 1] += w * (qx - v[b][0]);
        g[b * 3] += w * (qy - v[a][1]);
        g[b * 3 + 1] += w * (v[a][0] - qx);
    };
    add_edge(1, 2, px, py, de[0]);
    add_edge(2, 0, px, py, de[1]);
    add_edge(0, 1, px, py, de[2]);
    // A = E(v0, v1, v2) also depends on its third argument, v2.
    add_edge(0, 1, v[2][0], v[2][1], da);
    g[6] += da * -(v[1][1] - v[0][1]);
    g[7] += da * (v[1][0] - v[0][0]);
    g
}

fn check_backward<T: Real>(
    raster: &Raster<T>,
    screen: &ScreenVertices<T>,
    triangles: &[[u32; 3]],
    d_bary: &[[T; 3]],
) -> Result<()> {
    check_mesh(screen, triangles)?;
    if d_bary.len() != raster.triangle.len()
        || raster.width != screen.width
        || raster.height != screen.height
    {
        return Err(Error::input(format!(
            "barycentric gradient has {} pixels, raster {}x{}, screen {}x{}; they must match",
            d_bary.len(),
            raster.width,
            raster.height,
            screen.width,
            screen.height
        )));
    }
    if let Some(p) = raster
        .triangle
        .iter()
        .position(|&t| t != NO_TRIANGLE && t as usize >= triangles.len())
    {
        return Err(Error::input(format!(
            "raster pixel {p} names a triangle the mesh does not have; rasterise this mesh again"
        )));
    }
    Ok(())
}

/// Backward of [`rasterize`]: maps per-pixel gradients of the barycentrics
/// to gradients of the screen vertices `(x, y, depth)`. Per-pixel terms are
/// computed in parallel, then added in row-major pixel order, so the result
/// is bit-identical to [`rasterize_backward_reference`] on any thread count.
pub fn rasterize_backward<T: Real>(
    raster: &Raster<T>,
    screen: &ScreenVertices<T>,
    triangles: &[[u32; 3]],
    d_bary: &[[T; 3]],
) -> Result<Vec<[T; 3]>> {
    check_backward(raster, screen, triangles, d_bary)?;
    let w = raster.width;
    // Terms of covered pixels only, row by row, in pixel order.
    let rows: Vec<Vec<[T; 9]>> = (0..raster.height)
        .into_par_iter()
        .map(|iy| {
            let mut out = Vec::new();
            for ix in 0..w {
                let k = iy * w + ix;
                let t = raster.triangle[k];
                if t != NO_TRIANGLE {
                    let v = triangles[t as usize].map(|i| screen.xyz[i as usize]);
                    out.push(bary_backward_pixel(
                        &v,
                        ix,
                        iy,
                        raster.perspective,
                        d_bary[k],
                    ));
                }
            }
            out
        })
        .collect();
    let mut d_screen = vec![[T::zero(); 3]; screen.xyz.len()];
    for (iy, row) in rows.iter().enumerate() {
        let covered = raster.triangle[iy * w..(iy + 1) * w]
            .iter()
            .filter(|&&t| t != NO_TRIANGLE);
        for (&t, g) in covered.zip(row) {
            for (c, &vi) in triangles[t as usize].iter().enumerate() {
                let d = &mut d_screen[vi as usize];
                d[0] += g[c * 3];
                d[1] += g[c * 3 + 1];
                d[2] += g[c * 3 + 2];
            }
        }
    }
    Ok(d_screen)
}

/// Sequential twin of [`rasterize_backward`].
pub fn rasterize_backward_reference<T: Real>(
    raster: &Raster<T>,
    screen: &ScreenVertices<T>,
    triangles: &[[u32; 3]],
    d_bary: &[[T; 3]],
) -> Result<Vec<[T; 3]>> {
    check_backward(raster, screen, triangles, d_bary)?;
    let mut d_screen = vec![[T::zero(); 3]; screen.xyz.len()];
    for iy in 0..raster.height {
        for ix in 0..raster.width {
            let k = iy * raster.width + ix;
            let t = raster.triangle[k];
            if t == NO_TRIANGLE {
                continue;
            }
            let tri = triangles[t as usize];
            let v = tri.map(|i| screen.xyz[i as usize]);
            let g = bary_backward_pixel(&v, ix, iy, raster.perspective, d_bary[k]);
            for (c, &vi) in tri.iter().enumerate() {
                let d = &mut d_screen[vi as usize];
                d[0] += g[c * 3];
                d[1] += g[c * 3 + 1];
                d[2] += g[c * 3 + 2];
            }
        }
    }
    Ok(d_screen)
}

#[cfg(test)]
#[allow(clippy::needless_range_loop, clippy::type_complexity)]
pub(crate) mod tests {
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Random triangle soup in a `w x h` image, depths in [2, 5].
    pub(crate) fn random_soup(
        n_tri: usize,
        w: usize,
        h: usize,
        seed: u64,
        perspective: bool,
    ) -> (ScreenVertices<f64>, Vec<[u32; 3]>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut xyz = Vec::new();
        let mut tris = Vec::new();
        for t in 0..n_tri {
            let cx = rng.random_range(-2.0..w as f64 + 2.0);
            let cy = rng.random_range(-2.0..h as f64 + 2.0);
            let r = rng.random_range(1.0..(w.min(h) as f64 * 0.4));
            for _ in 0..3 {
                xyz.push([
                    cx + rng.random_range(-r..r),
                    cy + rng.random_range(-r..r),
                    rng.random_range(2.0..5.0),
                ]);
            }
            tris.push([3 * t as u32, 3 * t as u32 + 1, 3 * t as u32 + 2]);
        }
        (
            ScreenVertices {
                width: w,
                height: h,
                perspective,
                near: 0.1,
                xyz,
            },
            tris,
        )
    }

    #[test]
    fn binned_matches_brute_force_exactly() {
        for (seed, persp, w, h) in [(1, true, 37, 29), (2, false, 40, 16), (3, true, 64, 50)] {
            let (screen, tris) = random_soup(60, w, h, seed, persp);
            let fast = rasterize(&screen, &tris).unwrap();
            let slow = rasterize_reference(&screen, &tris).unwrap();
            assert_eq!(fast, slow);
            assert!(fast.triangle.iter().filter(|&&t| t != NO_TRIANGLE).count() > w * h / 5);
            let mut rng = ChaCha8Rng::seed_from_u64(seed + 10);
            let db: Vec<[f64; 3]> = (0..w * h)
                .map(|_| [rng.random(), rng.random(), rng.random()])
                .collect();
            let g_fast = rasterize_backward(&fast, &screen, &tris, &db).unwrap();
            let g_slow = rasterize_backward_reference(&slow, &screen, &tris, &db).unwrap();
            assert_eq!(g_fast, g_slow);
            // f32 too: binning decisions are made in the kernel's own type.
            let s32 = ScreenVertices {
                width: w,
                height: h,
                perspective: persp,
                near: 0.1f32,
                xyz: screen.xyz.iter().map(|v| v.map(|c| c as f32)).collect(),
            };
            assert_eq!(
                rasterize(&s32, &tris).unwrap(),
                rasterize_reference(&s32, &tris).unwrap()
            );
        }
    }

    #[test]
    fn deterministic_across_thread_counts() {
        let (screen, tris) = random_soup(200, 70, 45, 7, true);
        let db: Vec<[f64; 3]> = (0..70 * 45)
            .map(|i| [(i % 7) as f64, 1.0, -(i % 3) as f64])
            .collect();
        let run = |n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap()
                .install(|| {
                    let r = rasterize(&screen, &tris).unwrap();
                    let g = rasterize_backward(&r, &screen, &tris, &db).unwrap();
                    (r, g)
                })
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn covers_the_expected_pixels_and_interpolates_depth() {
        // Right triangle with legs along the axes: pixel centres strictly
        // under the hypotenuse x + y < 8 are covered.
        let screen = ScreenVertices {
            width: 10,
            height: 10,
            perspective: false,
            near: 0.0,
            xyz: vec![[0.0, 0.0, 1.0], [8.0, 0.0, 2.0], [0.0, 8.0, 3.0]],
        };
        let r = rasterize(&screen, &[[0, 1, 2]]).unwrap();
        for iy in 0..10 {
            for ix in 0..10 {
                let (px, py) = (ix as f64 + 0.5, iy as f64 + 0.5);
                let k = iy * 10 + ix;
                assert_eq!(r.triangle[k] == 0, px + py <= 8.0, "pixel {ix},{iy}");
                if r.triangle[k] == 0 {
                    assert!((r.depth[k] - (1.0 + px / 8.0 + 2.0 * py / 8.0)).abs() < 1e-12);
                }
            }
        }
        // A nearer triangle wins the depth test.
        let mut s2 = screen.clone();
        s2.xyz
            .extend([[0.0, 0.0, 0.5], [8.0, 0.0, 0.5], [0.0, 8.0, 0.5]]);
        let r = rasterize(&s2, &[[0, 1, 2], [3, 4, 5]]).unwrap();
        assert_eq!(r.triangle[0], 1);
    }

    #[test]
    fn perspective_barycentrics_are_hyperbolic() {
        // A quad's diagonal split: the perspective-correct barycentrics
        // reproduce a world-space linear attribute. Points on a plane
        // z = 2 + x (camera space), projected with f = 10, centre (8, 8).
        let world = [[-0.5, -0.5], [0.5, -0.5], [-0.3, 0.6]];
        let xyz: Vec<[f64; 3]> = world
            .iter()
            .map(|&[x, y]| {
                let d = 2.0 + x;
                [8.0 + 10.0 * x / d, 8.0 - 10.0 * y / d, d]
            })
            .collect();
        let screen = ScreenVertices {
            width: 16,
            height: 16,
            perspective: true,
            near: 0.1,
            xyz,
        };
        let r = rasterize(&screen, &[[0, 1, 2]]).unwrap();
        let mut checked = 0;
        for k in 0..256 {
            if r.triangle[k] == 0 {
                let b = r.bary[k];
                let x: f64 = (0..3).map(|i| b[i] * world[i][0]).sum();
                let y: f64 = (0..3).map(|i| b[i] * world[i][1]).sum();
                let d = 2.0 + x;
                let (px, py) = ((k % 16) as f64 + 0.5, (k / 16) as f64 + 0.5);
                assert!(
                    (8.0 + 10.0 * x / d - px).abs() < 1e-9
                        && (8.0 - 10.0 * y / d - py).abs() < 1e-9
                );
                assert!((r.depth[k] - d).abs() < 1e-9);
                checked += 1;
            }
        }
        assert!(checked > 10);
    }

    #[test]
    fn backward_matches_central_differences() {
        for persp in [true, false] {
            let (screen, tris) = random_soup(6, 20, 18, 11, persp);
            let r = rasterize(&screen, &tris).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let db: Vec<[f64; 3]> = (0..20 * 18)
                .map(|_| [rng.random(), rng.random(), rng.random()])
                .collect();
            let analytic = rasterize_backward(&r, &screen, &tris, &db).unwrap();
            // Keep the pixel-to-triangle assignment fixed while probing:
            // evaluate the same pixels' barycentrics from moved vertices.
            let x0: Vec<f64> = screen.xyz.iter().flatten().copied().collect();
            let numeric = numeric_gradient(
                &mut |x| {
                    let mut s = screen.clone();
                    for (i, v) in s.xyz.iter_mut().enumerate() {
                        *v = [x[3 * i], x[3 * i + 1], x[3 * i + 2]];
                    }
                    let mut f = 0.0;
                    for k in 0..r.triangle.len() {
                        let t = r.triangle[k];
                        if t != NO_TRIANGLE {
                            let v = tris[t as usize].map(|i| s.xyz[i as usize]);
                            let (ix, iy) = (k % 20, k / 20);
                            // Same formula as eval_pixel, without the inside test.
                            let (px, py) = (ix as f64 + 0.5, iy as f64 + 0.5);
                            let a = edge(v[0], v[1], v[2][0], v[2][1]);
                            let l = [
                                edge(v[1], v[2], px, py) / a,
                                edge(v[2], v[0], px, py) / a,
                                edge(v[0], v[1], px, py) / a,
                            ];
                            let b = if persp {
                                let q = [l[0] / v[0][2], l[1] / v[1][2], l[2] / v[2][2]];
                                let s = q[0] + q[1] + q[2];
                                q.map(|x| x / s)
                            } else {
                                l
                            };
                            f += (0..3).map(|j| b[j] * db[k][j]).sum::<f64>();
                        }
                    }
                    f
                },
                &x0,
                1e-6,
            );
            let flat: Vec<f64> = analytic.iter().flatten().copied().collect();
            let err = max_relative_error(&flat, &numeric);
            assert!(err < 1e-6, "perspective {persp}: {err}");
        }
    }

    #[test]
    fn rejects_bad_input() {
        let screen = ScreenVertices {
            width: 4,
            height: 4,
            perspective: false,
            near: 0.0,
            xyz: vec![[0.0, 0.0, 1.0]; 3],
        };
        assert!(rasterize(&screen, &[[0, 1, 3]])
            .unwrap_err()
            .to_string()
            .contains("triangle 0"));
        let mut nan = screen.clone();
        nan.xyz[1][0] = f64::NAN;
        assert!(rasterize(&nan, &[[0, 1, 2]])
            .unwrap_err()
            .to_string()
            .contains("vertex 1"));
        let mut empty = screen;
        empty.width = 0;
        assert!(rasterize(&empty, &[[0, 1, 2]]).is_err());
    }
}
