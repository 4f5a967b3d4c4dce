//! Splatting of screen-space 2D Gaussians with front-to-back alpha
//! compositing (the 3D Gaussian Splatting image formation that RfM
//! supplement A and MorphGS render with), with a hand-written backward to
//! the Gaussians' means, scales, rotations, colours and opacities.
//!
//! Gaussian `i` has a mean `mu` (pixels), a view depth (sort key only),
//! standard deviations `s = (s1, s2)` in pixels along its axes rotated by
//! `theta` (isotropic when `s1 = s2`), an RGB colour and an opacity `o`.
//! At pixel centre `p`, with `u = R(theta)^T (p - mu)`:
//!
//! ```text
//! alpha_i = min(0.99, o_i exp(-(u1^2 / s1^2 + u2^2 / s2^2) / 2))
//! C = sum_i c_i alpha_i T_i,   T_i = prod_{j<i} (1 - alpha_j),   A = 1 - T_end
//! ```
//!
//! over the Gaussians sorted front to back (depth, then index). As in 3DGS,
//! contributions with `alpha < 1/255` are skipped and a pixel stops once its
//! transmittance would fall below `1e-4`. Surface-attached Gaussians
//! (RfM's centres sampled on the mesh) get `mu` and depth from
//! [`super::camera::CameraView::project`], whose backward carries the mean
//! gradients to the 3D centres; an isotropic world radius `r` at depth `z`
//! has `s = r * px_per_unit / z` under perspective.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::real::Real;

use super::camera::{CameraView, Projection};
use super::raster::TILE_SIZE;

const ALPHA_MAX: f64 = 0.99;
const ALPHA_MIN: f64 = 1.0 / 255.0;
const T_MIN: f64 = 1e-4;
/// Gaussians are binned to tiles within this many standard deviations.
const EXTENT_SIGMAS: f64 = 3.0;

/// Screen-space Gaussians, one entry per Gaussian in every array.
#[derive(Debug, Clone, PartialEq)]
pub struct ScreenGaussians<T> {
    pub mean: Vec<[T; 2]>,
    pub depth: Vec<T>,
    pub scale: Vec<[T; 2]>,
    pub rotation: Vec<T>,
    pub colour: Vec<[T; 3]>,
    pub opacity: Vec<T>,
}

impl<T: Real> ScreenGaussians<T> {
    fn validate(&self) -> Result<usize> {
        let n = self.mean.len();
        if [
            self.depth.len(),
            self.scale.len(),
            self.rotation.len(),
            self.colour.len(),
            self.opacity.len(),
        ]
        .iter()
        .any(|&m| m != n)
        {
            return Err(Error::input(format!(
                "Gaussian arrays disagree: {n} means, {} depths, {} scales, {} rotations, {} colours, {} opacities",
                self.depth.len(),
                self.scale.len(),
                self.rotation.len(),
                self.colour.len(),
                self.opacity.len()
            )));
        }
        for i in 0..n {
            let finite = self.mean[i]
                .iter()
                .chain(&self.scale[i])
                .chain(&self.colour[i])
                .all(|v| v.is_finite())
                && self.depth[i].is_finite()
                && self.rotation[i].is_finite()
                && self.opacity[i].is_finite();
            if !finite {
                return Err(Error::input(format!(
                    "Gaussian {i} has a NaN or infinite attribute"
                )));
            }
            if self.scale[i].iter().any(|&s| s <= T::zero()) {
                return Err(Error::input(format!(
                    "Gaussian {i} has scale {:?}; scales must be positive",
                    self.scale[i]
                )));
            }
            if self.opacity[i] < T::zero() || self.opacity[i] > T::one() {
                return Err(Error::input(format!(
                    "Gaussian {i} has opacity {:?}; it must lie in [0, 1]",
                    self.opacity[i]
                )));
            }
        }
        Ok(n)
    }
}

/// Gradients of the splatted image with respect to every Gaussian attribute
/// (depth gets none: it only orders the Gaussians).
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianGradients<T> {
    pub mean: Vec<[T; 2]>,
    pub scale: Vec<[T; 2]>,
    pub rotation: Vec<T>,
    pub colour: Vec<[T; 3]>,
    pub opacity: Vec<T>,
}

/// The splatted image and what the backward needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Splat<T> {
    pub width: usize,
    pub height: usize,
    /// RGB, `width * height * 3`.
    pub colour: Vec<T>,
    /// Accumulated opacity `A = 1 - T_end`, `width * height`.
    pub alpha: Vec<T>,
    final_transmittance: Vec<T>,
    /// Per pixel, how many entries of its tile's list were consumed.
    consumed: Vec<u32>,
    bins: super::bins::TileBins,
}

/// `(alpha, clamped, G, u1, u2)` of Gaussian `i` at pixel centre `(px, py)`.
#[inline(always)]
fn eval<T: Real>(g: &ScreenGaussians<T>, i: usize, px: T, py: T) -> (T, bool, T, T, T) {
    let (dx, dy) = (px - g.mean[i][0], py - g.mean[i][1]);
    let (s, c) = g.rotation[i].sin_cos();
    let u1 = c * dx + s * dy;
    let u2 = -s * dx + c * dy;
    let [s1, s2] = g.scale[i];
    let power = -T::of(0.5) * (u1 * u1 / (s1 * s1) + u2 * u2 / (s2 * s2));
    let gauss = power.exp();
    let a = g.opacity[i] * gauss;
    let max = T::of(ALPHA_MAX);
    if a > max {
        (max, true, gauss, u1, u2)
    } else {
        (a, false, gauss, u1, u2)
    }
}

/// Splats the Gaussians into a `width x height` image (module doc).
/// Deterministic: the depth sort is total (ties by index) and each tile is
/// composited by one task.
pub fn splat<T: Real>(g: &ScreenGaussians<T>, width: usize, height: usize) -> Result<Splat<T>> {
    let n = g.validate()?;
    if width == 0 || height == 0 {
        return Err(Error::input(format!(
            "splat image is {width}x{height}; both sides must be at least 1"
        )));
    }
    let mut order: Vec<u32> = (0..n as u32).collect();
    order.sort_by(|&a, &b| {
        g.depth[a as usize]
            .partial_cmp(&g.depth[b as usize])
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(a.cmp(&b))
    });
    let tiles_x = width.div_ceil(TILE_SIZE);
    let tiles_y = height.div_ceil(TILE_SIZE);
    // Tile range of each Gaussian's 3-sigma box of pixel centres.
    let span = |i: usize| -> Option<[usize; 4]> {
        let r = T::of(EXTENT_SIGMAS) * g.scale[i][0].max(g.scale[i][1]);
        let lo_x = (g.mean[i][0] - r - T::of(0.5)).to64().ceil().max(0.0);
        let hi_x = (g.mean[i][0] + r - T::of(0.5))
            .to64()
            .floor()
            .min(width as f64 - 1.0);
        let lo_y = (g.mean[i][1] - r - T::of(0.5)).to64().ceil().max(0.0);
        let hi_y = (g.mean[i][1] + r - T::of(0.5))
            .to64()
            .floor()
            .min(height as f64 - 1.0);
        if lo_x > hi_x || lo_y > hi_y {
            return None;
        }
        Some([
            lo_x as usize / TILE_SIZE,
            hi_x as usize / TILE_SIZE,
            lo_y as usize / TILE_SIZE,
            hi_y as usize / TILE_SIZE,
        ])
    };
    let spans: Vec<Option<[usize; 4]>> = (0..n).map(span).collect();
    let bins =
        super::bins::TileBins::build(&spans, order.iter().map(|&i| i as usize), tiles_x, tiles_y);
    let np = width * height;
    let mut colour = vec![T::zero(); np * 3];
    let mut alpha = vec![T::zero(); np];
    let mut final_t = vec![T::one(); np];
    let mut consumed = vec![0u32; np];
    let band = TILE_SIZE * width;
    colour
        .par_chunks_mut(band * 3)
        .zip(alpha.par_chunks_mut(band))
        .zip(final_t.par_chunks_mut(band))
        .zip(consumed.par_chunks_mut(band))
        .enumerate()
        .for_each(|(ty, (((col, alp), fin), cons))| {
            let rows = alp.len() / width;
            for ly in 0..rows {
                let iy = ty * TILE_SIZE + ly;
                for ix in 0..width {
                    let tile = ty * tiles_x + ix / TILE_SIZE;
                    let list = bins.items(tile);
                    let (px, py) = (T::of(ix as f64 + 0.5), T::of(iy as f64 + 0.5));
                    let mut t = T::one();
                    let mut acc = [T::zero(); 3];
                    let mut used = 0u32;
                    for (j, &gi) in list.iter().enumerate() {
                        let (a, ..) = eval(g, gi as usize, px, py);
                        if a < T::of(ALPHA_MIN) {
                            used = j as u32 + 1;
                            continue;
                        }
                        let next_t = t * (T::one() - a);
                        if next_t < T::of(T_MIN) {
                            break;
                        }
                        for (acc_c, &col_c) in acc.iter_mut().zip(&g.colour[gi as usize]) {
                            *acc_c += col_c * a * t;
                        }
                        t = next_t;
                        used = j as u32 + 1;
                    }
                    let k = ly * width + ix;
                    col[k * 3..k * 3 + 3].copy_from_slice(&acc);
                    alp[k] = T::one() - t;
                    fin[k] = t;
                    cons[k] = used;
                }
            }
        });
    Ok(Splat {
        width,
        height,
        colour,
        alpha,
        final_transmittance: final_t,
        consumed,
        bins,
    })
}

/// Backward of [`splat`]: gradients of every Gaussian attribute from the
/// gradients of the colour image (`width * height * 3`) and of the alpha
/// image (`width * height`). Tiles are differentiated in parallel into
/// tile-local buffers and merged in tile order (deterministic).
pub fn splat_backward<T: Real>(
    g: &ScreenGaussians<T>,
    out: &Splat<T>,
    d_colour: &[T],
    d_alpha: &[T],
) -> Result<GaussianGradients<T>> {
    let n = g.validate()?;
    let np = out.width * out.height;
    if d_colour.len() != np * 3 || d_alpha.len() != np {
        return Err(Error::input(format!(
            "splat gradients have {} colour and {} alpha values; expected {} and {np}",
            d_colour.len(),
            d_alpha.len(),
            np * 3
        )));
    }
    if let Some(&i) = out.bins.list.iter().find(|&&i| i as usize >= n) {
        return Err(Error::input(format!(
            "splat refers to Gaussian {i} but only {n} were given; splat these Gaussians"
        )));
    }
    let tiles_x = out.width.div_ceil(TILE_SIZE);
    let tiles_y = out.height.div_ceil(TILE_SIZE);
    const K: usize = 9;
    let local: Vec<Vec<T>> = (0..tiles_x * tiles_y)
        .into_par_iter()
        .map(|tile| {
            let list = out.bins.items(tile);
            let mut acc = vec![T::zero(); list.len() * K];
            let (tx, ty) = (tile % tiles_x, tile / tiles_x);
            for iy in ty * TILE_SIZE..((ty + 1) * TILE_SIZE).min(out.height) {
                for ix in tx * TILE_SIZE..((tx + 1) * TILE_SIZE).min(out.width) {
                    let k = iy * out.width + ix;
                    let (px, py) = (T::of(ix as f64 + 0.5), T::of(iy as f64 + 0.5));
                    let gc = &d_colour[k * 3..k * 3 + 3];
                    let t_end = out.final_transmittance[k];
                    let ga = d_alpha[k];
                    let mut t_after = t_end;
                    let mut behind = [T::zero(); 3];
                    for j in (0..out.consumed[k] as usize).rev() {
                        let gi = list[j] as usize;
                        let (a, clamped, gauss, u1, u2) = eval(g, gi, px, py);
                        if a < T::of(ALPHA_MIN) {
                            continue;
                        }
                        let one_minus = T::one() - a;
                        let t_before = t_after / one_minus;
                        let col = g.colour[gi];
                        let slot = &mut acc[j * K..(j + 1) * K];
                        let mut d_a = ga * t_end / one_minus;
                        for c in 0..3 {
                            slot[5 + c] += a * t_before * gc[c];
                            d_a += gc[c] * t_before * (col[c] - behind[c]);
                            behind[c] = a * col[c] + one_minus * behind[c];
                        }
                        t_after = t_before;
                        if clamped {
                            continue;
                        }
                        slot[8] += d_a * gauss;
                        let d_power = d_a * g.opacity[gi] * gauss;
                        let [s1, s2] = g.scale[gi];
                        let (inv1, inv2) = (T::one() / (s1 * s1), T::one() / (s2 * s2));
                        let (d_u1, d_u2) = (-u1 * inv1 * d_power, -u2 * inv2 * d_power);
                        let (sn, cs) = g.rotation[gi].sin_cos();
                        // u1 = c dx + s dy, u2 = -s dx + c dy, d = p - mu.
                        slot[0] += -(cs * d_u1 - sn * d_u2);
                        slot[1] += -(sn * d_u1 + cs * d_u2);
                        slot[2] += d_power * u1 * u1 * inv1 / s1;
                        slot[3] += d_power * u2 * u2 * inv2 / s2;
                        slot[4] += d_power * u1 * u2 * (inv2 - inv1);
                    }
                }
            }
            acc
        })
        .collect();
    let mut grads = GaussianGradients {
        mean: vec![[T::zero(); 2]; n],
        scale: vec![[T::zero(); 2]; n],
        rotation: vec![T::zero(); n],
        colour: vec![[T::zero(); 3]; n],
        opacity: vec![T::zero(); n],
    };
    for (tile, acc) in local.iter().enumerate() {
        let list = out.bins.items(tile);
        for (j, &gi) in list.iter().enumerate() {
            let s = &acc[j * K..(j + 1) * K];
            let gi = gi as usize;
            grads.mean[gi][0] += s[0];
            grads.mean[gi][1] += s[1];
            grads.scale[gi][0] += s[2];
            grads.scale[gi][1] += s[3];
            grads.rotation[gi] += s[4];
            for c in 0..3 {
                grads.colour[gi][c] += s[5 + c];
            }
            grads.opacity[gi] += s[8];
        }
    }
    Ok(grads)
}

/// Screen means, depths and scales of projected Gaussians.
pub type ProjectedGaussians<T> = (Vec<[T; 2]>, Vec<T>, Vec<[T; 2]>);

/// Screen means, depths and isotropic scales of surface-attached Gaussians
/// (RfM supplement A: centres on the mesh, one world radius each), from
/// the projection of their centres: `s = r * px_per_unit / depth` under
/// perspective, `s = r * px_per_unit` orthographic.
pub fn project_isotropic<T: Real>(
    view: &CameraView,
    proj: &Projection<T>,
    radius_world: &[T],
) -> Result<ProjectedGaussians<T>> {
    let xyz = &proj.screen.xyz;
    if radius_world.len() != xyz.len() {
        return Err(Error::input(format!(
            "{} radii for {} projected centres; give one radius per Gaussian",
            radius_world.len(),
            xyz.len()
        )));
    }
    if let Some(i) = radius_world
        .iter()
        .position(|r| !(r.is_finite() && *r > T::zero()))
    {
        return Err(Error::input(format!(
            "Gaussian {i} has radius {:?}; radii must be positive",
            radius_world[i]
        )));
    }
    if let Some(i) = xyz.iter().position(|v| v[2] <= proj.screen.near) {
        return Err(Error::input(format!(
            "Gaussian centre {i} is behind the camera's clip_start; move it in front of the camera"
        )));
    }
    let k = T::of(view.px_per_unit);
    let scale = xyz
        .iter()
        .zip(radius_world)
        .map(|(v, &r)| {
            let s = if view.perspective {
                r * k / v[2]
            } else {
                r * k
            };
            [s, s]
        })
        .collect();
    Ok((
        xyz.iter().map(|v| [v[0], v[1]]).collect(),
        xyz.iter().map(|v| v[2]).collect(),
        scale,
    ))
}

/// Backward of [`project_isotropic`] followed by the projection: maps the
/// gradients of the screen means and scales to the world centres.
pub fn project_isotropic_backward<T: Real>(
    view: &CameraView,
    proj: &Projection<T>,
    radius_world: &[T],
    d_mean: &[[T; 2]],
    d_scale: &[[T; 2]],
) -> Result<Vec<[T; 3]>> {
    let (_, _, scale) = project_isotropic(view, proj, radius_world)?;
    if d_mean.len() != scale.len() || d_scale.len() != scale.len() {
        return Err(Error::input(format!(
            "gradients for {} and {} Gaussians; expected {}",
            d_mean.len(),
            d_scale.len(),
            scale.len()
        )));
    }
    let d_screen: Vec<[T; 3]> = (0..scale.len())
        .map(|i| {
            // ds/dz = -s / z under perspective; the scale's two axes share s.
            let d_depth = if view.perspective {
                -(d_scale[i][0] + d_scale[i][1]) * scale[i][0] / proj.screen.xyz[i][2]
            } else {
                T::zero()
            };
            [d_mean[i][0], d_mean[i][1], d_depth]
        })
        .collect();
    view.project_backward(proj, &d_screen)
}

#[cfg(test)]
mod tests {
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_gaussians(n: usize, w: f64, h: f64, seed: u64) -> ScreenGaussians<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        ScreenGaussians {
            mean: (0..n)
                .map(|_| [rng.random_range(0.0..w), rng.random_range(0.0..h)])
                .collect(),
            depth: (0..n).map(|_| rng.random_range(1.0..3.0)).collect(),
            scale: (0..n)
                .map(|_| [rng.random_range(1.5..4.0), rng.random_range(1.5..4.0)])
                .collect(),
            rotation: (0..n).map(|_| rng.random_range(-3.0..3.0)).collect(),
            colour: (0..n)
                .map(|_| [rng.random(), rng.random(), rng.random()])
                .collect(),
            opacity: (0..n).map(|_| rng.random_range(0.2..0.8)).collect(),
        }
    }

    fn pack(g: &ScreenGaussians<f64>) -> Vec<f64> {
        let mut x = Vec::new();
        for i in 0..g.mean.len() {
            x.extend(g.mean[i]);
            x.extend(g.scale[i]);
            x.push(g.rotation[i]);
            x.extend(g.colour[i]);
            x.push(g.opacity[i]);
        }
        x
    }

    fn unpack(x: &[f64], like: &ScreenGaussians<f64>) -> ScreenGaussians<f64> {
        let mut g = like.clone();
        for (i, c) in x.chunks(9).enumerate() {
            g.mean[i] = [c[0], c[1]];
            g.scale[i] = [c[2], c[3]];
            g.rotation[i] = c[4];
            g.colour[i] = [c[5], c[6], c[7]];
            g.opacity[i] = c[8];
        }
        g
    }

    #[test]
    fn single_gaussian_composites_in_closed_form() {
        let g: ScreenGaussians<f64> = ScreenGaussians {
            mean: vec![[8.5, 8.5], [8.5, 8.5]],
            depth: vec![1.0, 2.0],
            scale: vec![[2.0, 2.0], [3.0, 3.0]],
            rotation: vec![0.0, 0.0],
            colour: vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            opacity: vec![0.5, 0.8],
        };
        let s = splat(&g, 17, 17).unwrap();
        // At the shared centre: front alpha 0.5, back alpha 0.8.
        let k = 8 * 17 + 8;
        assert!((s.colour[k * 3] - 0.5).abs() < 1e-12);
        assert!((s.colour[k * 3 + 1] - 0.5 * 0.8).abs() < 1e-12);
        assert!((s.alpha[k] - (1.0 - 0.5 * 0.2)).abs() < 1e-12);
        // One pixel right of the centre, the front Gaussian has
        // alpha 0.5 exp(-1/8).
        let a = 0.5 * (-1.0f64 / 8.0).exp();
        assert!((s.colour[(k + 1) * 3] - a).abs() < 1e-12);
    }

    #[test]
    fn backward_matches_central_differences() {
        let (w, h) = (20usize, 18usize);
        let g = random_gaussians(6, w as f64, h as f64, 3);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let wc: Vec<f64> = (0..w * h * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let wa: Vec<f64> = (0..w * h).map(|_| rng.random_range(-1.0..1.0)).collect();
        let s = splat(&g, w, h).unwrap();
        let grads = splat_backward(&g, &s, &wc, &wa).unwrap();
        let loss = |x: &[f64]| {
            let s = splat(&unpack(x, &g), w, h).unwrap();
            s.colour.iter().zip(&wc).map(|(a, b)| a * b).sum::<f64>()
                + s.alpha.iter().zip(&wa).map(|(a, b)| a * b).sum::<f64>()
        };
        let numeric = numeric_gradient(&mut |x| loss(x), &pack(&g), 1e-6);
        let mut analytic = Vec::new();
        for i in 0..6 {
            analytic.extend(grads.mean[i]);
            analytic.extend(grads.scale[i]);
            analytic.push(grads.rotation[i]);
            analytic.extend(grads.colour[i]);
            analytic.push(grads.opacity[i]);
        }
        // The 1/255 cut and the 3-sigma binning make the image slightly
        // discontinuous; away from them the gradient is exact.
        let err = max_relative_error(&analytic, &numeric);
        assert!(err < 1e-4, "{err}\n{analytic:?}\n{numeric:?}");
    }

    #[test]
    fn surface_gaussians_backward_reaches_world_centres() {
        use super::super::camera::Camera;
        let view = Camera::model_sheet(30.0, [0.0, 0.0, 1.0], 4.0, 2.0, [24, 20])
            .view()
            .unwrap();
        let mut persp = Camera::model_sheet(30.0, [0.0, 0.0, 1.0], 4.0, 2.0, [24, 20]);
        persp.kind = super::super::camera::CameraKind::Perspective;
        let persp = persp.view().unwrap();
        let centres = [[0.1, 0.0, 1.1], [-0.2, 0.1, 0.9], [0.0, -0.1, 1.3]];
        let radius = [0.08, 0.1, 0.12];
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let wc: Vec<f64> = (0..24 * 20 * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        for v in [&view, &persp] {
            let loss = |x: &[f64]| {
                let c: Vec<[f64; 3]> = x.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
                let proj = v.project(&c).unwrap();
                let (mean, depth, scale) = project_isotropic(v, &proj, &radius).unwrap();
                let g = ScreenGaussians {
                    mean,
                    depth,
                    scale,
                    rotation: vec![0.0; 3],
                    colour: vec![[0.2, 0.5, 0.9]; 3],
                    opacity: vec![0.7; 3],
                };
                let s = splat(&g, 24, 20).unwrap();
                (
                    s.colour.iter().zip(&wc).map(|(a, b)| a * b).sum::<f64>(),
                    g,
                    s,
                    proj,
                )
            };
            let x0: Vec<f64> = centres.iter().flatten().copied().collect();
            let (_, g, s, proj) = loss(&x0);
            let gr = splat_backward(&g, &s, &wc, &vec![0.0; 24 * 20]).unwrap();
            let d_c = project_isotropic_backward(v, &proj, &radius, &gr.mean, &gr.scale).unwrap();
            let num = numeric_gradient(&mut |x| loss(x).0, &x0, 1e-6);
            let flat: Vec<f64> = d_c.into_iter().flatten().collect();
            assert!(max_relative_error(&flat, &num) < 1e-4, "{flat:?} {num:?}");
        }
    }

    #[test]
    fn deterministic_across_thread_counts() {
        let g = random_gaussians(300, 70.0, 50.0, 5);
        let wc = vec![0.3; 70 * 50 * 3];
        let wa = vec![-0.2; 70 * 50];
        let run = |n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap()
                .install(|| {
                    let s = splat(&g, 70, 50).unwrap();
                    let gr = splat_backward(&g, &s, &wc, &wa).unwrap();
                    (s, gr)
                })
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn rejects_bad_gaussians() {
        let mut g = random_gaussians(3, 10.0, 10.0, 1);
        g.scale[1][0] = 0.0;
        assert!(splat(&g, 10, 10)
            .unwrap_err()
            .to_string()
            .contains("Gaussian 1"));
        let mut g = random_gaussians(3, 10.0, 10.0, 1);
        g.opacity.pop();
        assert!(splat(&g, 10, 10).is_err());
    }
}
