//! Soft silhouette (SoftRas, Liu et al. 2019): a smooth coverage with a
//! wide basin for the start of an optimisation, when the rendered and target
//! silhouettes may not overlap and the antialias pass (whose gradients live
//! on the silhouette edge) sees nothing to pull.
//!
//! For pixel centre `p` and triangle `j`, with `d_j` the screen distance
//! from `p` to the triangle's boundary (pixels) and `delta_j = +1` inside,
//! `-1` outside:
//!
//! ```text
//! D_j = sigmoid(delta_j d_j^2 / sigma),    S = 1 - prod_j (1 - D_j)
//! ```
//!
//! Only triangles within `sqrt(sigma ln(1/eps - 1))` pixels contribute
//! (`eps = 1e-4`, so a dropped triangle changes `S` by under `1e-4`); they
//! are found by binning expanded bounding boxes into tiles. Depth is
//! ignored, as in SoftRas's silhouette. Backward goes to screen `x, y`.

use rayon::prelude::*;

use super::raster::{check_mesh, ScreenVertices, TILE_SIZE};
use crate::error::{Error, Result};
use crate::real::Real;

const EPS: f64 = 1e-4;

/// The soft silhouette image and its tile bins (for the backward).
#[derive(Debug, Clone, PartialEq)]
pub struct SoftSilhouette<T> {
    pub width: usize,
    pub height: usize,
    pub sigma: T,
    /// `S` per pixel, row-major.
    pub image: Vec<T>,
    bins: super::bins::TileBins,
}

/// Squared distance from `p` to segment `(a, b)` and the segment parameter
/// of the closest point.
#[inline(always)]
fn segment_distance2<T: Real>(a: [T; 3], b: [T; 3], px: T, py: T) -> (T, T) {
    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
    let len2 = ex * ex + ey * ey;
    let t = if len2 > T::zero() {
        (((px - a[0]) * ex + (py - a[1]) * ey) / len2)
            .max(T::zero())
            .min(T::one())
    } else {
        T::zero()
    };
    let (dx, dy) = (px - (a[0] + t * ex), py - (a[1] + t * ey));
    (dx * dx + dy * dy, t)
}

/// `(D, signed x, nearest edge, its t)` of triangle `v` at `(px, py)`.
#[inline(always)]
fn probability<T: Real>(v: &[[T; 3]; 3], px: T, py: T, sigma: T) -> (T, T, usize, T) {
    let e = |a: [T; 3], b: [T; 3]| (b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0]);
    let area =
        (v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[1][1] - v[0][1]) * (v[2][0] - v[0][0]);
    let ee = [e(v[1], v[2]), e(v[2], v[0]), e(v[0], v[1])];
    let inside = if area > T::zero() {
        ee.iter().all(|&x| x >= T::zero())
    } else {
        ee.iter().all(|&x| x <= T::zero())
    };
    let mut best = (T::infinity(), 0usize, T::zero());
    for k in 0..3 {
        let (d2, t) = segment_distance2(v[k], v[(k + 1) % 3], px, py);
        if d2 < best.0 {
            best = (d2, k, t);
        }
    }
    let x = if inside {
        best.0 / sigma
    } else {
        -best.0 / sigma
    };
    let d = T::one() / (T::one() + (-x).exp());
    (d, x, best.1, best.2)
}

fn usable<T: Real>(screen: &ScreenVertices<T>, v: &[[T; 3]; 3]) -> bool {
    let area =
        (v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[1][1] - v[0][1]) * (v[2][0] - v[0][0]);
    area != T::zero() && v.iter().all(|c| c[2] > screen.near)
}

/// Renders the soft silhouette with sharpness `sigma` (squared pixels;
/// larger is blurrier and reaches further).
pub fn soft_silhouette<T: Real>(
    screen: &ScreenVertices<T>,
    triangles: &[[u32; 3]],
    sigma: T,
) -> Result<SoftSilhouette<T>> {
    check_mesh(screen, triangles)?;
    if !(sigma.is_finite() && sigma > T::zero()) {
        return Err(Error::input(format!(
            "soft silhouette sigma is {sigma:?}; it must be a positive number of squared pixels"
        )));
    }
    let (w, h) = (screen.width, screen.height);
    let reach = (sigma.to64() * (1.0 / EPS - 1.0).ln()).sqrt();
    let tiles_x = w.div_ceil(TILE_SIZE);
    let tiles_y = h.div_ceil(TILE_SIZE);
    let spans: Vec<Option<[usize; 4]>> = triangles
        .iter()
        .map(|tri| {
            let v = tri.map(|i| screen.xyz[i as usize]);
            if !usable(screen, &v) {
                return None;
            }
            let xs = v.map(|c| c[0].to64());
            let ys = v.map(|c| c[1].to64());
            let lo_x = (xs[0].min(xs[1]).min(xs[2]) - reach - 0.5).ceil().max(0.0);
            let hi_x = (xs[0].max(xs[1]).max(xs[2]) + reach - 0.5)
                .floor()
                .min(w as f64 - 1.0);
            let lo_y = (ys[0].min(ys[1]).min(ys[2]) - reach - 0.5).ceil().max(0.0);
            let hi_y = (ys[0].max(ys[1]).max(ys[2]) + reach - 0.5)
                .floor()
                .min(h as f64 - 1.0);
            if lo_x > hi_x || lo_y > hi_y {
                return None;
            }
            Some([
                lo_x as usize / TILE_SIZE,
                hi_x as usize / TILE_SIZE,
                lo_y as usize / TILE_SIZE,
                hi_y as usize / TILE_SIZE,
            ])
        })
        .collect();
    let bins = super::bins::TileBins::build(&spans, 0..spans.len(), tiles_x, tiles_y);
    let mut image = vec![T::zero(); w * h];
    image.par_chunks_mut(w).enumerate().for_each(|(iy, row)| {
        let py = T::of(iy as f64 + 0.5);
        for (ix, out) in row.iter_mut().enumerate() {
            let tile = (iy / TILE_SIZE) * tiles_x + ix / TILE_SIZE;
            let px = T::of(ix as f64 + 0.5);
            let mut keep = T::one();
            for &t in bins.items(tile) {
                let v = triangles[t as usize].map(|i| screen.xyz[i as usize]);
                keep *= T::one() - probability(&v, px, py, sigma).0;
            }
            *out = T::one() - keep;
        }
    });
    Ok(SoftSilhouette {
        width: w,
        height: h,
        sigma,
        image,
        bins,
    })
}

/// Backward of [`soft_silhouette`]: gradient of the screen vertices (`x`,
/// `y`; depth gets 0) from the image gradient. Tiles are differentiated in
/// parallel into tile-local buffers and merged in tile order.
pub fn soft_silhouette_backward<T: Real>(
    screen: &ScreenVertices<T>,
    triangles: &[[u32; 3]],
    soft: &SoftSilhouette<T>,
    d_image: &[T],
) -> Result<Vec<[T; 3]>> {
    check_mesh(screen, triangles)?;
    if d_image.len() != soft.image.len()
        || soft.width != screen.width
        || soft.height != screen.height
    {
        return Err(Error::input(format!(
            "soft silhouette gradient has {} pixels; the image has {}x{}",
            d_image.len(),
            soft.width,
            soft.height
        )));
    }
    if let Some(&t) = soft
        .bins
        .list
        .iter()
        .find(|&&t| t as usize >= triangles.len())
    {
        return Err(Error::input(format!(
            "soft silhouette names triangle {t}, which the mesh does not have"
        )));
    }
    let (w, h) = (soft.width, soft.height);
    let tiles_x = w.div_ceil(TILE_SIZE);
    let tiles_y = h.div_ceil(TILE_SIZE);
    let sigma = soft.sigma;
    let local: Vec<Vec<T>> = (0..tiles_x * tiles_y)
        .into_par_iter()
        .map(|tile| {
            let list = soft.bins.items(tile);
            let mut acc = vec![T::zero(); list.len() * 6];
            let mut probs: Vec<(T, T, usize, T)> = Vec::with_capacity(list.len());
            let mut suffix: Vec<T> = Vec::with_capacity(list.len() + 1);
            let (tx, ty) = (tile % tiles_x, tile / tiles_x);
            for iy in ty * TILE_SIZE..((ty + 1) * TILE_SIZE).min(h) {
                for ix in tx * TILE_SIZE..((tx + 1) * TILE_SIZE).min(w) {
                    let g = d_image[iy * w + ix];
                    if g == T::zero() {
                        continue;
                    }
                    let (px, py) = (T::of(ix as f64 + 0.5), T::of(iy as f64 + 0.5));
                    probs.clear();
                    for &t in list {
                        let v = triangles[t as usize].map(|i| screen.xyz[i as usize]);
                        probs.push(probability(&v, px, py, sigma));
                    }
                    // dS/dD_j = prod_{k != j} (1 - D_k), from prefix and
                    // suffix products (no division by 1 - D_j, which may be 0).
                    suffix.clear();
                    suffix.resize(list.len() + 1, T::one());
                    for j in (0..list.len()).rev() {
                        suffix[j] = suffix[j + 1] * (T::one() - probs[j].0);
                    }
                    let mut prefix = T::one();
                    for (j, &t) in list.iter().enumerate() {
                        let (d, x, k, s) = probs[j];
                        let d_d = g * prefix * suffix[j + 1];
                        prefix *= T::one() - d;
                        // D = sigmoid(x), x = +-d2 / sigma.
                        let v = triangles[t as usize].map(|i| screen.xyz[i as usize]);
                        let d_d2 = d_d * d * (T::one() - d) * x.signum() / sigma;
                        let (a, b) = (v[k], v[(k + 1) % 3]);
                        let (cx, cy) = (a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]));
                        // d2 = |p - c|^2, c = a + s (b - a): dd2/da = -2 (p - c)(1 - s),
                        // dd2/db = -2 (p - c) s (s held at its optimum or clamp).
                        let (rx, ry) = (px - cx, py - cy);
                        let slot = &mut acc[j * 6..j * 6 + 6];
                        let two = T::of(2.0);
                        slot[k * 2] -= d_d2 * two * rx * (T::one() - s);
                        slot[k * 2 + 1] -= d_d2 * two * ry * (T::one() - s);
                        let kb = (k + 1) % 3;
                        slot[kb * 2] -= d_d2 * two * rx * s;
                        slot[kb * 2 + 1] -= d_d2 * two * ry * s;
                    }
                }
            }
            acc
        })
        .collect();
    let mut d_screen = vec![[T::zero(); 3]; screen.xyz.len()];
    for (tile, acc) in local.iter().enumerate() {
        let list = soft.bins.items(tile);
        for (j, &t) in list.iter().enumerate() {
            for (c, &vi) in triangles[t as usize].iter().enumerate() {
                d_screen[vi as usize][0] += acc[j * 6 + c * 2];
                d_screen[vi as usize][1] += acc[j * 6 + c * 2 + 1];
            }
        }
    }
    Ok(d_screen)
}

#[cfg(test)]
mod tests {
    use super::super::raster::tests::random_soup;
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn soft_silhouette_of_one_triangle_is_a_sigmoid_of_distance() {
        let screen = ScreenVertices {
            width: 20,
            height: 20,
            perspective: false,
            near: 0.0,
            xyz: vec![[2.0, 2.0, 1.0], [18.0, 2.0, 1.0], [2.0, 18.0, 1.0]],
        };
        let s = soft_silhouette(&screen, &[[0, 1, 2]], 2.0).unwrap();
        // Pixel (5, 5): inside, 3.5 px from the two legs.
        let inside = 1.0 / (1.0 + (-3.5f64 * 3.5 / 2.0).exp());
        assert!((s.image[5 * 20 + 5] - inside).abs() < 1e-12);
        // Pixel (0, 5): outside, 1.5 px left of the vertical leg.
        let outside = 1.0 / (1.0 + (1.5f64 * 1.5 / 2.0).exp());
        assert!((s.image[5 * 20] - outside).abs() < 1e-12);
        assert!(soft_silhouette(&screen, &[[0, 1, 2]], 0.0).is_err());
    }

    #[test]
    fn backward_matches_central_differences_and_is_deterministic() {
        let (w, h) = (21, 17);
        let (screen, tris) = random_soup(5, w, h, 13, true);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let wts: Vec<f64> = (0..w * h).map(|_| rng.random_range(-1.0..1.0)).collect();
        let s = soft_silhouette(&screen, &tris, 3.0).unwrap();
        let g = soft_silhouette_backward(&screen, &tris, &s, &wts).unwrap();
        let x0: Vec<f64> = screen.xyz.iter().flatten().copied().collect();
        let num = numeric_gradient(
            &mut |x| {
                let mut sc = screen.clone();
                for (i, v) in sc.xyz.iter_mut().enumerate() {
                    *v = [x[3 * i], x[3 * i + 1], x[3 * i + 2]];
                }
                let s = soft_silhouette(&sc, &tris, 3.0).unwrap();
                s.image.iter().zip(&wts).map(|(a, b)| a * b).sum()
            },
            &x0,
            1e-6,
        );
        let flat: Vec<f64> = g.iter().flatten().copied().collect();
        let err = max_relative_error(&flat, &num);
        assert!(err < 1e-5, "{err}");
        let run = |n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap()
                .install(|| {
                    let s = soft_silhouette(&screen, &tris, 3.0).unwrap();
                    let g = soft_silhouette_backward(&screen, &tris, &s, &wts).unwrap();
                    (s, g)
                })
        };
        assert_eq!(run(1), run(2));
    }
}
