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
//!
//! Anisotropic 3D Gaussians (MorphGS, 3DGS) reach the screen as a mean and
//! a 2D covariance `Sigma'` from [`super::ewa::project_ewa`] and are splatted
//! by [`splat_covariance`] as [`CovarianceGaussians`], whose footprint is
//! `exp(-(p - mu)^T Sigma'^-1 (p - mu) / 2)` evaluated through the conic
//! (inverse covariance): no eigendecomposition into `(s1, s2, theta)`,
//! whose gradient is singular where `s1 = s2`. Both kinds share the tile
//! binning, the compositing and its backward.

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

/// What the compositing pass needs of one kind of screen Gaussian: its
/// mean, depth, colour, opacity, a binning box and the exponent of its
/// footprint with its backward. Gradient slots per Gaussian are
/// `[mean x, mean y, shape 0, shape 1, shape 2, colour r, g, b, opacity]`.
trait Footprint<T: Real>: Sync {
    fn count(&self) -> usize;
    fn mean(&self, i: usize) -> [T; 2];
    fn depth(&self, i: usize) -> T;
    fn colour(&self, i: usize) -> [T; 3];
    fn opacity(&self, i: usize) -> T;
    /// Half-widths `[rx, ry]` (pixels) of a box around the mean outside of
    /// which the Gaussian is not drawn; `None`: drawn nowhere.
    fn half_extent(&self, i: usize) -> Option<[T; 2]>;
    /// The exponent `power <= 0` at offset `(dx, dy) = p - mean`.
    fn power(&self, i: usize, dx: T, dy: T) -> T;
    /// Adds `d_power * d power / d (mean, shape)` to `slot[0..5]`.
    fn power_backward(&self, i: usize, dx: T, dy: T, d_power: T, slot: &mut [T]);
}

/// Gradient slots per Gaussian (see [`Footprint`]).
const K: usize = 9;

impl<T: Real> Footprint<T> for ScreenGaussians<T> {
    fn count(&self) -> usize {
        self.mean.len()
    }
    fn mean(&self, i: usize) -> [T; 2] {
        self.mean[i]
    }
    fn depth(&self, i: usize) -> T {
        self.depth[i]
    }
    fn colour(&self, i: usize) -> [T; 3] {
        self.colour[i]
    }
    fn opacity(&self, i: usize) -> T {
        self.opacity[i]
    }
    fn half_extent(&self, i: usize) -> Option<[T; 2]> {
        let r = T::of(EXTENT_SIGMAS) * self.scale[i][0].max(self.scale[i][1]);
        Some([r, r])
    }
    #[inline(always)]
    fn power(&self, i: usize, dx: T, dy: T) -> T {
        let (s, c) = self.rotation[i].sin_cos();
        let u1 = c * dx + s * dy;
        let u2 = -s * dx + c * dy;
        let [s1, s2] = self.scale[i];
        -T::of(0.5) * (u1 * u1 / (s1 * s1) + u2 * u2 / (s2 * s2))
    }
    #[inline(always)]
    fn power_backward(&self, i: usize, dx: T, dy: T, d_power: T, slot: &mut [T]) {
        let (sn, cs) = self.rotation[i].sin_cos();
        // u1 = c dx + s dy, u2 = -s dx + c dy, d = p - mu.
        let u1 = cs * dx + sn * dy;
        let u2 = -sn * dx + cs * dy;
        let [s1, s2] = self.scale[i];
        let (inv1, inv2) = (T::one() / (s1 * s1), T::one() / (s2 * s2));
        let (d_u1, d_u2) = (-u1 * inv1 * d_power, -u2 * inv2 * d_power);
        slot[0] += -(cs * d_u1 - sn * d_u2);
        slot[1] += -(sn * d_u1 + cs * d_u2);
        slot[2] += d_power * u1 * u1 * inv1 / s1;
        slot[3] += d_power * u2 * u2 * inv2 / s2;
        slot[4] += d_power * u1 * u2 * (inv2 - inv1);
    }
}

/// `(alpha, clamped, G)` of Gaussian `i` at pixel centre `(px, py)`, with
/// `G = exp(power)` and `alpha = min(0.99, o G)`.
#[inline(always)]
fn eval<T: Real, F: Footprint<T>>(g: &F, i: usize, px: T, py: T) -> (T, bool, T) {
    let [mx, my] = g.mean(i);
    let gauss = g.power(i, px - mx, py - my).exp();
    let a = g.opacity(i) * gauss;
    let max = T::of(ALPHA_MAX);
    if a > max {
        (max, true, gauss)
    } else {
        (a, false, gauss)
    }
}

/// Front-to-back order: depth, then index (a total order, so the result
/// does not depend on the sort's stability or the thread count).
fn depth_order<T: Real, F: Footprint<T>>(g: &F) -> Vec<u32> {
    let mut order: Vec<u32> = (0..g.count() as u32).collect();
    order.sort_by(|&a, &b| {
        g.depth(a as usize)
            .partial_cmp(&g.depth(b as usize))
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(a.cmp(&b))
    });
    order
}

fn check_size(width: usize, height: usize) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(Error::input(format!(
            "splat image is {width}x{height}; both sides must be at least 1"
        )));
    }
    Ok(())
}

/// The compositing pass shared by every Gaussian kind (module doc).
fn composite<T: Real, F: Footprint<T>>(g: &F, width: usize, height: usize) -> Splat<T> {
    let n = g.count();
    let order = depth_order(g);
    let tiles_x = width.div_ceil(TILE_SIZE);
    let tiles_y = height.div_ceil(TILE_SIZE);
    // Tile range of each Gaussian's box of pixel centres.
    let span = |i: usize| -> Option<[usize; 4]> {
        let [rx, ry] = g.half_extent(i)?;
        let [mx, my] = g.mean(i);
        let lo_x = (mx - rx - T::of(0.5)).to64().ceil().max(0.0);
        let hi_x = (mx + rx - T::of(0.5))
            .to64()
            .floor()
            .min(width as f64 - 1.0);
        let lo_y = (my - ry - T::of(0.5)).to64().ceil().max(0.0);
        let hi_y = (my + ry - T::of(0.5))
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
                        for (acc_c, &col_c) in acc.iter_mut().zip(&g.colour(gi as usize)) {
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
    Splat {
        width,
        height,
        colour,
        alpha,
        final_transmittance: final_t,
        consumed,
        bins,
    }
}

fn check_image_gradients<T: Real>(
    n: usize,
    out: &Splat<T>,
    d_colour: &[T],
    d_alpha: &[T],
) -> Result<()> {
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
    Ok(())
}

/// The backward of [`composite`]: per Gaussian, the `K` gradient slots
/// (see [`Footprint`]). Tiles are differentiated in parallel into
/// tile-local buffers and merged in tile order (deterministic).
fn composite_backward<T: Real, F: Footprint<T>>(
    g: &F,
    out: &Splat<T>,
    d_colour: &[T],
    d_alpha: &[T],
) -> Vec<[T; K]> {
    let n = g.count();
    let tiles_x = out.width.div_ceil(TILE_SIZE);
    let tiles_y = out.height.div_ceil(TILE_SIZE);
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
                        let (a, clamped, gauss) = eval(g, gi, px, py);
                        if a < T::of(ALPHA_MIN) {
                            continue;
                        }
                        let one_minus = T::one() - a;
                        let t_before = t_after / one_minus;
                        let col = g.colour(gi);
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
                        let d_power = d_a * g.opacity(gi) * gauss;
                        let [mx, my] = g.mean(gi);
                        g.power_backward(gi, px - mx, py - my, d_power, slot);
                    }
                }
            }
            acc
        })
        .collect();
    let mut grads = vec![[T::zero(); K]; n];
    for (tile, acc) in local.iter().enumerate() {
        let list = out.bins.items(tile);
        for (j, &gi) in list.iter().enumerate() {
            for (g, &s) in grads[gi as usize].iter_mut().zip(&acc[j * K..(j + 1) * K]) {
                *g += s;
            }
        }
    }
    grads
}

/// Splats the Gaussians into a `width x height` image (module doc).
/// Deterministic: the depth sort is total (ties by index) and each tile is
/// composited by one task.
pub fn splat<T: Real>(g: &ScreenGaussians<T>, width: usize, height: usize) -> Result<Splat<T>> {
    g.validate()?;
    check_size(width, height)?;
    Ok(composite(g, width, height))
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
    check_image_gradients(n, out, d_colour, d_alpha)?;
    let slots = composite_backward(g, out, d_colour, d_alpha);
    Ok(GaussianGradients {
        mean: slots.iter().map(|s| [s[0], s[1]]).collect(),
        scale: slots.iter().map(|s| [s[2], s[3]]).collect(),
        rotation: slots.iter().map(|s| s[4]).collect(),
        colour: slots.iter().map(|s| [s[5], s[6], s[7]]).collect(),
        opacity: slots.iter().map(|s| s[8]).collect(),
    })
}

/// Screen-space Gaussians given by their 2D covariance, one entry per
/// Gaussian in every array: the output of EWA projection
/// ([`super::ewa::project_ewa`]), splatted by [`splat_covariance`] through
/// the inverse covariance (the conic), so no eigendecomposition is needed
/// (its gradient is singular for isotropic Gaussians).
#[derive(Debug, Clone, PartialEq)]
pub struct CovarianceGaussians<T> {
    pub mean: Vec<[T; 2]>,
    /// Sort key only (front to back).
    pub depth: Vec<T>,
    /// Screen covariance packed as `[xx, xy, yy]`, pixels^2, positive
    /// definite.
    pub cov: Vec<[T; 3]>,
    pub colour: Vec<[T; 3]>,
    pub opacity: Vec<T>,
}

/// Gradients of the splatted image with respect to every attribute of
/// [`CovarianceGaussians`] (depth gets none). `cov` is with respect to the
/// packed `[xx, xy, yy]`, the `xy` entry standing for both off-diagonals, as
/// [`super::ewa::project_ewa_backward`] takes it.
#[derive(Debug, Clone, PartialEq)]
pub struct CovarianceGradients<T> {
    pub mean: Vec<[T; 2]>,
    pub cov: Vec<[T; 3]>,
    pub colour: Vec<[T; 3]>,
    pub opacity: Vec<T>,
}

impl<T: Real> CovarianceGaussians<T> {
    fn validate(&self) -> Result<usize> {
        let n = self.mean.len();
        if [
            self.depth.len(),
            self.cov.len(),
            self.colour.len(),
            self.opacity.len(),
        ]
        .iter()
        .any(|&m| m != n)
        {
            return Err(Error::input(format!(
                "Gaussian arrays disagree: {n} means, {} depths, {} covariances, {} colours, {} opacities",
                self.depth.len(),
                self.cov.len(),
                self.colour.len(),
                self.opacity.len()
            )));
        }
        for i in 0..n {
            let finite = self.mean[i]
                .iter()
                .chain(&self.cov[i])
                .chain(&self.colour[i])
                .all(|v| v.is_finite())
                && self.depth[i].is_finite()
                && self.opacity[i].is_finite();
            if !finite {
                return Err(Error::input(format!(
                    "Gaussian {i} has a NaN or infinite attribute"
                )));
            }
            let [a, b, c] = self.cov[i];
            if !(a > T::zero() && c > T::zero() && a * c - b * b > T::zero()) {
                return Err(Error::input(format!(
                    "Gaussian {i} has covariance [xx, xy, yy] = {:?}, which is not positive definite; add the EWA dilation (project_ewa does)",
                    self.cov[i]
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

/// [`CovarianceGaussians`] with their conics `Q = Sigma'^-1` (packed
/// `[A, B, C]`) and binning boxes precomputed.
struct Conic<'a, T> {
    g: &'a CovarianceGaussians<T>,
    conic: Vec<[T; 3]>,
    extent: Vec<Option<[T; 2]>>,
}

impl<'a, T: Real> Conic<'a, T> {
    /// Expects validated Gaussians. The box is opacity-aware: outside the
    /// ellipse `d^T Q d = 2 ln(255 o)` alpha is below 1/255 and the pixel is
    /// skipped anyway, so the box (that ellipse's bounding box,
    /// `rx = sqrt(m^2 Sigma'_xx)`, with a small margin for rounding) never
    /// changes the image: binning is exact, and the fast splat equals its
    /// per-pixel reference.
    fn new(g: &'a CovarianceGaussians<T>) -> Self {
        let conic = g
            .cov
            .iter()
            .map(|&[a, b, c]| {
                let inv = T::one() / (a * c - b * b);
                [c * inv, -b * inv, a * inv]
            })
            .collect();
        let extent = g
            .cov
            .iter()
            .zip(&g.opacity)
            .map(|(&[a, _, c], &o)| {
                let o = o.to64();
                if o < ALPHA_MIN {
                    return None;
                }
                let m2 = (2.0 * (o / ALPHA_MIN).ln()).max(0.0);
                let r = |v: T| T::of((m2 * v.to64()).sqrt() * (1.0 + 1e-3) + 1e-3);
                Some([r(a), r(c)])
            })
            .collect();
        Self { g, conic, extent }
    }
}

impl<T: Real> Footprint<T> for Conic<'_, T> {
    fn count(&self) -> usize {
        self.g.mean.len()
    }
    fn mean(&self, i: usize) -> [T; 2] {
        self.g.mean[i]
    }
    fn depth(&self, i: usize) -> T {
        self.g.depth[i]
    }
    fn colour(&self, i: usize) -> [T; 3] {
        self.g.colour[i]
    }
    fn opacity(&self, i: usize) -> T {
        self.g.opacity[i]
    }
    fn half_extent(&self, i: usize) -> Option<[T; 2]> {
        self.extent[i]
    }
    #[inline(always)]
    fn power(&self, i: usize, dx: T, dy: T) -> T {
        let [a, b, c] = self.conic[i];
        -T::of(0.5) * (a * dx * dx + c * dy * dy) - b * dx * dy
    }
    #[inline(always)]
    fn power_backward(&self, i: usize, dx: T, dy: T, d_power: T, slot: &mut [T]) {
        let [a, b, c] = self.conic[i];
        let half = T::of(0.5);
        slot[0] += d_power * (a * dx + b * dy);
        slot[1] += d_power * (b * dx + c * dy);
        slot[2] -= half * dx * dx * d_power;
        slot[3] -= dx * dy * d_power;
        slot[4] -= half * dy * dy * d_power;
    }
}

/// Gradient with respect to the packed covariance from the gradient with
/// respect to the packed conic `Q = Sigma^-1`: `dSigma = -Q dQ Q` on the
/// symmetric matrices (off-diagonal gradients halved going in, the two
/// off-diagonal entries summed coming out).
fn conic_to_cov_gradient<T: Real>(q: [T; 3], d_q: [T; 3]) -> [T; 3] {
    let half = T::of(0.5);
    let qm = [[q[0], q[1]], [q[1], q[2]]];
    let gm = [[d_q[0], half * d_q[1]], [half * d_q[1], d_q[2]]];
    let qg = [0, 1].map(|r| [0, 1].map(|c| qm[r][0] * gm[0][c] + qm[r][1] * gm[1][c]));
    let s = [0, 1].map(|r| [0, 1].map(|c| -(qg[r][0] * qm[0][c] + qg[r][1] * qm[1][c])));
    [s[0][0], s[0][1] + s[1][0], s[1][1]]
}

/// Splats covariance-form Gaussians into a `width x height` image: the
/// image formation of the module doc with the footprint
/// `exp(-(p - mu)^T Sigma'^-1 (p - mu) / 2)` (3DGS Eq. 4 in screen space),
/// the same depth sort, 1/255 cut, 0.99 clamp and 1e-4 early stop, the
/// same tile binning (by an opacity-aware box that never changes the image,
/// see [`splat_covariance_reference`]) and the same deterministic
/// compositing as [`splat`].
///
/// Errors on mismatched arrays, non-finite values, a covariance that is
/// not positive definite, an opacity outside `[0, 1]` or an empty image.
pub fn splat_covariance<T: Real>(
    g: &CovarianceGaussians<T>,
    width: usize,
    height: usize,
) -> Result<Splat<T>> {
    g.validate()?;
    check_size(width, height)?;
    Ok(composite(&Conic::new(g), width, height))
}

/// Backward of [`splat_covariance`]: gradients of the means, packed
/// covariances, colours and opacities from the gradients of the colour
/// image (`width * height * 3`) and of the alpha image (`width * height`).
/// Deterministic (tile-local buffers merged in tile order).
pub fn splat_covariance_backward<T: Real>(
    g: &CovarianceGaussians<T>,
    out: &Splat<T>,
    d_colour: &[T],
    d_alpha: &[T],
) -> Result<CovarianceGradients<T>> {
    let n = g.validate()?;
    check_image_gradients(n, out, d_colour, d_alpha)?;
    let conic = Conic::new(g);
    let slots = composite_backward(&conic, out, d_colour, d_alpha);
    Ok(CovarianceGradients {
        mean: slots.iter().map(|s| [s[0], s[1]]).collect(),
        cov: slots
            .iter()
            .zip(&conic.conic)
            .map(|(s, &q)| conic_to_cov_gradient(q, [s[2], s[3], s[4]]))
            .collect(),
        colour: slots.iter().map(|s| [s[5], s[6], s[7]]).collect(),
        opacity: slots.iter().map(|s| s[8]).collect(),
    })
}

/// One Gaussian's contribution at one pixel in the reference twin.
struct Hit<T> {
    i: usize,
    alpha: T,
    clamped: bool,
    gauss: T,
    /// Transmittance in front of this Gaussian.
    t: T,
    d: [T; 2],
}

/// The contributions at pixel centre `(px, py)` in front-to-back order, by
/// the rules of the module doc, with every Gaussian visited (no tiles).
fn reference_hits<T: Real>(
    g: &CovarianceGaussians<T>,
    order: &[u32],
    px: T,
    py: T,
) -> (Vec<Hit<T>>, T) {
    let mut hits = Vec::new();
    let mut t = T::one();
    for &i in order {
        let i = i as usize;
        let [a, b, c] = g.cov[i];
        let det = a * c - b * b;
        let d = [px - g.mean[i][0], py - g.mean[i][1]];
        // d^T Sigma^-1 d with Sigma^-1 = [[c, -b], [-b, a]] / det.
        let maha = (c * d[0] * d[0] - T::of(2.0) * b * d[0] * d[1] + a * d[1] * d[1]) / det;
        let gauss = (-T::of(0.5) * maha).exp();
        let raw = g.opacity[i] * gauss;
        let clamped = raw > T::of(ALPHA_MAX);
        let alpha = if clamped { T::of(ALPHA_MAX) } else { raw };
        if alpha < T::of(ALPHA_MIN) {
            continue;
        }
        let next = t * (T::one() - alpha);
        if next < T::of(T_MIN) {
            break;
        }
        hits.push(Hit {
            i,
            alpha,
            clamped,
            gauss,
            t,
            d,
        });
        t = next;
    }
    (hits, t)
}

/// Slow reference twin of [`splat_covariance`]: every pixel visits every
/// Gaussian in depth order (no tiles, no binning), evaluating the
/// footprint from the covariance's closed-form inverse. Returns the colour
/// (`width * height * 3`) and alpha (`width * height`) images. For tests.
pub fn splat_covariance_reference<T: Real>(
    g: &CovarianceGaussians<T>,
    width: usize,
    height: usize,
) -> Result<(Vec<T>, Vec<T>)> {
    g.validate()?;
    check_size(width, height)?;
    let order = depth_order(&Conic::new(g));
    let mut colour = vec![T::zero(); width * height * 3];
    let mut alpha = vec![T::zero(); width * height];
    for iy in 0..height {
        for ix in 0..width {
            let k = iy * width + ix;
            let (hits, t_end) =
                reference_hits(g, &order, T::of(ix as f64 + 0.5), T::of(iy as f64 + 0.5));
            for h in &hits {
                for c in 0..3 {
                    colour[k * 3 + c] += g.colour[h.i][c] * h.alpha * h.t;
                }
            }
            alpha[k] = T::one() - t_end;
        }
    }
    Ok((colour, alpha))
}

/// Slow reference twin of [`splat_covariance_backward`], written from the
/// closed form rather than the recursion: with `C = sum_i c_i a_i T_i`,
/// `dC/da_i = c_i T_i - S_i / (1 - a_i)` where `S_i = sum_{j>i} c_j a_j T_j`,
/// `dA/da_i = T_end / (1 - a_i)`, and
/// `d power / d Sigma' = Q d d^T Q / 2` for `power = -d^T Q d / 2`. For tests.
pub fn splat_covariance_backward_reference<T: Real>(
    g: &CovarianceGaussians<T>,
    width: usize,
    height: usize,
    d_colour: &[T],
    d_alpha: &[T],
) -> Result<CovarianceGradients<T>> {
    let n = g.validate()?;
    check_size(width, height)?;
    if d_colour.len() != width * height * 3 || d_alpha.len() != width * height {
        return Err(Error::input(format!(
            "splat gradients have {} colour and {} alpha values; expected {} and {}",
            d_colour.len(),
            d_alpha.len(),
            width * height * 3,
            width * height
        )));
    }
    let order = depth_order(&Conic::new(g));
    let zero = T::zero();
    let mut grads = CovarianceGradients {
        mean: vec![[zero; 2]; n],
        cov: vec![[zero; 3]; n],
        colour: vec![[zero; 3]; n],
        opacity: vec![zero; n],
    };
    for iy in 0..height {
        for ix in 0..width {
            let k = iy * width + ix;
            let (hits, t_end) =
                reference_hits(g, &order, T::of(ix as f64 + 0.5), T::of(iy as f64 + 0.5));
            let contrib: Vec<[T; 3]> = hits
                .iter()
                .map(|h| g.colour[h.i].map(|c| c * h.alpha * h.t))
                .collect();
            for (m, h) in hits.iter().enumerate() {
                let one_minus = T::one() - h.alpha;
                let mut d_a = d_alpha[k] * t_end / one_minus;
                for c in 0..3 {
                    let behind: T = contrib[m + 1..].iter().map(|v| v[c]).sum();
                    let gc = d_colour[k * 3 + c];
                    d_a += gc * (g.colour[h.i][c] * h.t - behind / one_minus);
                    grads.colour[h.i][c] += gc * h.alpha * h.t;
                }
                if h.clamped {
                    continue;
                }
                grads.opacity[h.i] += d_a * h.gauss;
                let d_power = d_a * g.opacity[h.i] * h.gauss;
                let [a, b, c] = g.cov[h.i];
                let det = a * c - b * b;
                // Q d, Q = [[c, -b], [-b, a]] / det.
                let qd = [
                    (c * h.d[0] - b * h.d[1]) / det,
                    (-b * h.d[0] + a * h.d[1]) / det,
                ];
                // power = -d^T Q d / 2, d = p - mu: d power / d mu = Q d.
                grads.mean[h.i][0] += d_power * qd[0];
                grads.mean[h.i][1] += d_power * qd[1];
                let half = T::of(0.5);
                grads.cov[h.i][0] += d_power * half * qd[0] * qd[0];
                grads.cov[h.i][1] += d_power * qd[0] * qd[1];
                grads.cov[h.i][2] += d_power * half * qd[1] * qd[1];
            }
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
    fn random_covariance(n: usize, w: f64, h: f64, seed: u64) -> CovarianceGaussians<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        CovarianceGaussians {
            mean: (0..n)
                .map(|_| [rng.random_range(0.0..w), rng.random_range(0.0..h)])
                .collect(),
            depth: (0..n).map(|_| rng.random_range(1.0..3.0)).collect(),
            cov: (0..n)
                .map(|_| {
                    let (s1, s2): (f64, f64) =
                        (rng.random_range(1.0..4.0), rng.random_range(1.0..4.0));
                    let th: f64 = rng.random_range(-3.0..3.0);
                    let (sn, c) = th.sin_cos();
                    [
                        c * c * s1 * s1 + sn * sn * s2 * s2,
                        c * sn * (s1 * s1 - s2 * s2),
                        sn * sn * s1 * s1 + c * c * s2 * s2,
                    ]
                })
                .collect(),
            colour: (0..n)
                .map(|_| [rng.random(), rng.random(), rng.random()])
                .collect(),
            opacity: (0..n).map(|_| rng.random_range(0.2..0.8)).collect(),
        }
    }

    fn pack_cov(g: &CovarianceGaussians<f64>) -> Vec<f64> {
        let mut x = Vec::new();
        for i in 0..g.mean.len() {
            x.extend(g.mean[i]);
            x.extend(g.cov[i]);
            x.extend(g.colour[i]);
            x.push(g.opacity[i]);
        }
        x
    }

    fn unpack_cov(x: &[f64], like: &CovarianceGaussians<f64>) -> CovarianceGaussians<f64> {
        let mut g = like.clone();
        for (i, c) in x.chunks(9).enumerate() {
            g.mean[i] = [c[0], c[1]];
            g.cov[i] = [c[2], c[3], c[4]];
            g.colour[i] = [c[5], c[6], c[7]];
            g.opacity[i] = c[8];
        }
        g
    }

    fn flat_cov_grads(gr: &CovarianceGradients<f64>) -> Vec<f64> {
        let mut x = Vec::new();
        for i in 0..gr.mean.len() {
            x.extend(gr.mean[i]);
            x.extend(gr.cov[i]);
            x.extend(gr.colour[i]);
            x.push(gr.opacity[i]);
        }
        x
    }

    #[test]
    fn covariance_splat_matches_the_rotated_scale_splat() {
        // Same Gaussians in both forms, opacity below 1 / (255 exp(-4.5)) so
        // that neither binning box cuts anything.
        let mut g = random_gaussians(12, 40.0, 30.0, 8);
        g.opacity = vec![0.3; 12];
        let c = CovarianceGaussians {
            mean: g.mean.clone(),
            depth: g.depth.clone(),
            cov: (0..12)
                .map(|i| {
                    let [s1, s2] = g.scale[i];
                    let (sn, cs) = g.rotation[i].sin_cos();
                    [
                        cs * cs * s1 * s1 + sn * sn * s2 * s2,
                        cs * sn * (s1 * s1 - s2 * s2),
                        sn * sn * s1 * s1 + cs * cs * s2 * s2,
                    ]
                })
                .collect(),
            colour: g.colour.clone(),
            opacity: g.opacity.clone(),
        };
        let a = splat(&g, 40, 30).unwrap();
        let b = splat_covariance(&c, 40, 30).unwrap();
        for (x, y) in a
            .colour
            .iter()
            .zip(&b.colour)
            .chain(a.alpha.iter().zip(&b.alpha))
        {
            assert!((x - y).abs() < 1e-12, "{x} {y}");
        }
        let wc = vec![0.7; 40 * 30 * 3];
        let wa = vec![-0.4; 40 * 30];
        let ga = splat_backward(&g, &a, &wc, &wa).unwrap();
        let gb = splat_covariance_backward(&c, &b, &wc, &wa).unwrap();
        for i in 0..12 {
            for k in 0..2 {
                assert!((ga.mean[i][k] - gb.mean[i][k]).abs() < 1e-9);
            }
            assert!((ga.opacity[i] - gb.opacity[i]).abs() < 1e-9);
        }
    }

    #[test]
    fn covariance_splat_backward_matches_central_differences() {
        let (w, h) = (20usize, 18usize);
        let g = random_covariance(6, w as f64, h as f64, 3);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let wc: Vec<f64> = (0..w * h * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let wa: Vec<f64> = (0..w * h).map(|_| rng.random_range(-1.0..1.0)).collect();
        let s = splat_covariance(&g, w, h).unwrap();
        let grads = splat_covariance_backward(&g, &s, &wc, &wa).unwrap();
        let loss = |x: &[f64]| {
            let s = splat_covariance(&unpack_cov(x, &g), w, h).unwrap();
            s.colour.iter().zip(&wc).map(|(a, b)| a * b).sum::<f64>()
                + s.alpha.iter().zip(&wa).map(|(a, b)| a * b).sum::<f64>()
        };
        let numeric = numeric_gradient(&mut |x| loss(x), &pack_cov(&g), 1e-6);
        let analytic = flat_cov_grads(&grads);
        // Only the 1/255 cut makes the image discontinuous (the binning box
        // cuts nothing); away from it the gradient is exact.
        let err = max_relative_error(&analytic, &numeric);
        assert!(err < 1e-5, "{err}\n{analytic:?}\n{numeric:?}");
    }

    #[test]
    fn covariance_splat_matches_reference_twin() {
        // Not a multiple of the tile size; dense and opaque enough that
        // pixels stop early and some alphas clamp at 0.99.
        let (w, h) = (37usize, 29usize);
        let mut g = random_covariance(60, w as f64, h as f64, 13);
        for i in 0..60 {
            if i % 3 == 0 {
                g.opacity[i] = 1.0;
                g.cov[i] = [g.cov[i][0] * 9.0, g.cov[i][1] * 9.0, g.cov[i][2] * 9.0];
            }
        }
        // One with opacity below 1/255 (drawn nowhere), one far outside.
        g.opacity[1] = 0.003;
        g.mean[2] = [-40.0, 10.0];
        let fast = splat_covariance(&g, w, h).unwrap();
        let (colour, alpha) = splat_covariance_reference(&g, w, h).unwrap();
        let worst = fast
            .colour
            .iter()
            .zip(&colour)
            .chain(fast.alpha.iter().zip(&alpha))
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-12, "{worst}");
        assert!(fast.final_transmittance.iter().any(|&t| t < 1e-3));
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let wc: Vec<f64> = (0..w * h * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let wa: Vec<f64> = (0..w * h).map(|_| rng.random_range(-1.0..1.0)).collect();
        let a = flat_cov_grads(&splat_covariance_backward(&g, &fast, &wc, &wa).unwrap());
        let b = flat_cov_grads(&splat_covariance_backward_reference(&g, w, h, &wc, &wa).unwrap());
        let err = max_relative_error(&a, &b);
        assert!(err < 1e-9, "{err}");
        assert!(a.iter().any(|v| v.abs() > 1e-3));
    }

    #[test]
    fn covariance_splat_deterministic_across_thread_counts() {
        let g = random_covariance(300, 70.0, 50.0, 5);
        let wc = vec![0.3; 70 * 50 * 3];
        let wa = vec![-0.2; 70 * 50];
        let run = |n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap()
                .install(|| {
                    let s = splat_covariance(&g, 70, 50).unwrap();
                    let gr = splat_covariance_backward(&g, &s, &wc, &wa).unwrap();
                    (s, gr)
                })
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn covariance_splat_rejects_bad_input() {
        let msg =
            |g: &CovarianceGaussians<f64>| splat_covariance(g, 10, 10).unwrap_err().to_string();
        let mut g = random_covariance(3, 10.0, 10.0, 1);
        g.cov[1] = [1.0, 2.0, 1.0];
        assert!(msg(&g).contains("Gaussian 1") && msg(&g).contains("positive definite"));
        let mut g = random_covariance(3, 10.0, 10.0, 1);
        g.cov[0][0] = -1.0;
        assert!(msg(&g).contains("positive definite"));
        let mut g = random_covariance(3, 10.0, 10.0, 1);
        g.mean[2][0] = f64::NAN;
        assert!(msg(&g).contains("Gaussian 2 has a NaN"));
        let mut g = random_covariance(3, 10.0, 10.0, 1);
        g.opacity[0] = 1.5;
        assert!(msg(&g).contains("opacity"));
        let mut g = random_covariance(3, 10.0, 10.0, 1);
        g.cov.pop();
        assert!(msg(&g).contains("disagree"));
        let g = random_covariance(3, 10.0, 10.0, 1);
        assert!(splat_covariance(&g, 0, 10).is_err());
        let s = splat_covariance(&g, 10, 10).unwrap();
        assert!(splat_covariance_backward(&g, &s, &[0.0; 3], &[0.0; 100]).is_err());
        assert!(splat_covariance_reference(&g, 10, 0).is_err());
    }
}
