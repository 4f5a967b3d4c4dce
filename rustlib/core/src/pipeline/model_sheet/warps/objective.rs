//! The objective of Eq. 13, `L_camera = L_img + lambda_cons L_cons +
//! lambda_reg L_reg`, and its gradient with respect to every view's control
//! points, evaluated on precomputed working-resolution data (see
//! [`super::problem`]). Generic over [`Real`] so the gradient check runs in
//! f64; production runs in f32 with f64 sums.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::image::{
    distance_transform, sample_bilinear, sample_bilinear_backward, BsplineGrid, Mask, Raster,
};
use crate::real::Real;

/// One axis of the cubic B-spline at a continuous coordinate: the first of
/// the four control indices it touches and their basis weights. The same
/// basis and layout as [`BsplineGrid`] (see `image::warp`), evaluated at any
/// point instead of at pixel centres; the coordinate is clamped to
/// `[0, size]`, so `D` is held constant beyond the image border.
fn axis_weights<T: Real>(coord: T, size: usize, n: usize) -> (usize, [T; 4]) {
    let h = T::of(size as f64 / (n - 3) as f64);
    let u = if coord.is_nan() {
        T::zero()
    } else {
        coord.max(T::zero()).min(T::of(size as f64))
    };
    let t = u / h;
    let s = (t.floor().to64().max(0.0) as usize).min(n - 4);
    let f = t - T::of(s as f64);
    let g = T::one() - f;
    let sixth = T::of(1.0 / 6.0);
    let three = T::of(3.0);
    (
        s,
        [
            g * g * g * sixth,
            (three * f * f * f - T::of(6.0) * f * f + T::of(4.0)) * sixth,
            (-three * f * f * f + three * f * f + three * f + T::one()) * sixth,
            f * f * f * sixth,
        ],
    )
}

/// The 16 control points and weights that give `D(p)` at one point.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PointBasis<T> {
    first: [usize; 2],
    wu: [T; 4],
    wv: [T; 4],
}

/// Eq. 6 at a continuous pixel position `p` (not only at pixel centres):
/// `D(p) = sum_ij B_i(u) B_j(v) C_ij`, and the basis for the backward.
pub(crate) fn displacement_at<T: Real>(
    grid: &BsplineGrid<T>,
    p: [T; 2],
) -> ([T; 2], PointBasis<T>) {
    let n = grid.n;
    let (fu, wu) = axis_weights(p[0], grid.width, n);
    let (fv, wv) = axis_weights(p[1], grid.height, n);
    let mut d = [T::zero(); 2];
    for (b, &v) in wv.iter().enumerate() {
        for (a, &u) in wu.iter().enumerate() {
            let c = grid.control[(fu + a) + n * (fv + b)];
            let w = u * v;
            d[0] += w * c[0];
            d[1] += w * c[1];
        }
    }
    (
        d,
        PointBasis {
            first: [fu, fv],
            wu,
            wv,
        },
    )
}

/// Backward of [`displacement_at`]: adds `d loss / d C` for `g = d loss /
/// d D(p)` into `grad` (one entry per control point).
fn displacement_at_backward<T: Real>(
    n: usize,
    basis: &PointBasis<T>,
    g: [T; 2],
    grad: &mut [[T; 2]],
) {
    for (b, &v) in basis.wv.iter().enumerate() {
        for (a, &u) in basis.wu.iter().enumerate() {
            let w = u * v;
            let k = (basis.first[0] + a) + n * (basis.first[1] + b);
            grad[k][0] += w * g[0];
            grad[k][1] += w * g[1];
        }
    }
}

/// The image-loss operands of one view (Eq. 8), at working resolution.
#[derive(Debug, Clone)]
pub(crate) struct ImagePair<T> {
    /// What is warped: `I_col` premultiplied by the drawing's mask, plus
    /// the mask itself as the last channel (or the mask alone when the mesh
    /// has no colours).
    pub source: Raster<T>,
    /// The render `R_col` in the same layout: vertex colours times
    /// coverage, plus coverage.
    pub target: Raster<T>,
    /// Per pixel, the distance (pixels) to the nearest pixel where the
    /// source is non-zero: a pixel farther than `max |D| + sqrt 2` whose
    /// target is zero samples only zeros, so it adds nothing to the loss or
    /// the gradient and is skipped.
    source_reach: Vec<f32>,
}

impl<T: Real> ImagePair<T> {
    /// Pairs a source with its target and precomputes the source's reach.
    pub fn new(source: Raster<T>, target: Raster<T>) -> Result<Self> {
        let c = source.channels;
        let support: Vec<u8> = source
            .data
            .chunks(c)
            .map(|p| p.iter().any(|&v| v != T::zero()) as u8)
            .collect();
        let source_reach =
            distance_transform(&Mask::new(source.width, source.height, support)?).distance;
        Ok(Self {
            source,
            target,
            source_reach,
        })
    }
}

/// One term of Eq. 9: surface point `x` seen at rendered-image positions
/// `pa = Pi_a(x)` and `pb = Pi_b(x)` of the adjacent views `a`, `b`, with
/// weight `1 / (|S| |V(x)|)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PairTerm {
    pub a: usize,
    pub b: usize,
    pub pa: [f64; 2],
    pub pb: [f64; 2],
    pub weight: f64,
}

/// Everything Eq. 13 needs besides the control points.
#[derive(Debug, Clone)]
pub(crate) struct Objective<T> {
    /// Per view: the image-loss operands (at the current blur level).
    pub images: Vec<ImagePair<T>>,
    /// Per channel of the image loss: its weight (colour channels 1, the
    /// mask channel `mask_weight`).
    pub channel_weight: Vec<f64>,
    /// Per view: `1 / (mask pixels)`, so `L_img` is a mean per drawn pixel.
    pub image_norm: Vec<f64>,
    /// Per view: the soft label masks of Eq. 11, one channel per label.
    pub soft: Vec<Raster<T>>,
    /// The consistency terms of Eq. 9.
    pub pairs: Vec<PairTerm>,
    pub lambda_img: f64,
    pub lambda_cons: f64,
    pub lambda_reg: f64,
    /// Points per side of the lattice the Jacobian regulariser is averaged
    /// over (see `regulariser_term`).
    pub reg_lattice: usize,
}

/// The value of each term of Eq. 13 (unweighted) and the weighted total.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct LossTerms {
    /// `L_img` of Eq. 8 (sum over views of the mean per drawn pixel).
    pub image: f64,
    /// `L_cons` of Eq. 9.
    pub consistency: f64,
    /// `L_reg` (see the stage docs for its form).
    pub regulariser: f64,
    /// `lambda_img L_img + lambda_cons L_cons + lambda_reg L_reg`.
    pub total: f64,
}

/// Eq. 8 for one view and its gradient with respect to the per-pixel
/// displacement: `sum_p sum_c w_c (W(source)(p)_c - target(p)_c)^2 * norm`.
/// Rows run in parallel, row sums are added in row order (deterministic).
/// `D(p)` is a convex combination of the control points (the bases are
/// non-negative and sum to 1), so `|D| <= max |C|` bounds how far any
/// sample moves; pixels that provably sample only zeros against a zero
/// target are skipped (exactly: they contribute 0 to value and gradient).
fn image_term<T: Real>(
    pair: &ImagePair<T>,
    grid: &BsplineGrid<T>,
    channel_weight: &[f64],
    norm: f64,
    disp: &[[T; 2]],
    want_grad: bool,
) -> (f64, Vec<[T; 2]>) {
    let (w, c) = (pair.source.width, pair.source.channels);
    let max_c = grid
        .control
        .iter()
        .map(|p| (p[0].to64().powi(2) + p[1].to64().powi(2)).sqrt())
        .fold(0f64, f64::max);
    let reach = (max_c + 1.5) as f32;
    let mut grad = vec![[T::zero(); 2]; if want_grad { disp.len() } else { 0 }];
    let row_loss: Vec<f64> = if want_grad {
        grad.par_chunks_mut(w)
            .zip(disp.par_chunks(w))
            .enumerate()
            .map(|(y, (g_row, d_row))| {
                image_row(pair, channel_weight, norm, reach, y, d_row, Some(g_row), c)
            })
            .collect()
    } else {
        disp.par_chunks(w)
            .enumerate()
            .map(|(y, d_row)| image_row(pair, channel_weight, norm, reach, y, d_row, None, c))
            .collect()
    };
    (row_loss.iter().sum::<f64>() * norm, grad)
}

#[allow(clippy::too_many_arguments)]
fn image_row<T: Real>(
    pair: &ImagePair<T>,
    channel_weight: &[f64],
    norm: f64,
    reach: f32,
    y: usize,
    d_row: &[[T; 2]],
    mut g_row: Option<&mut [[T; 2]]>,
    c: usize,
) -> f64 {
    let w = pair.source.width;
    let mut value = vec![T::zero(); c];
    let mut g_out = vec![T::zero(); c];
    let mut sum = 0f64;
    for (x, d) in d_row.iter().enumerate() {
        let t = &pair.target.data[(x + w * y) * c..(x + w * y + 1) * c];
        if pair.source_reach[x + w * y] > reach && t.iter().all(|&v| v == T::zero()) {
            continue;
        }
        let px = T::of(x as f64 + 0.5) + d[0];
        let py = T::of(y as f64 + 0.5) + d[1];
        let s = sample_bilinear(&pair.source, px, py, &mut value);
        for ch in 0..c {
            let r = value[ch] - t[ch];
            let wc = channel_weight[ch];
            sum += wc * r.to64() * r.to64();
            g_out[ch] = T::of(2.0 * wc * norm) * r;
        }
        if let Some(g) = g_row.as_deref_mut() {
            let (gx, gy) = sample_bilinear_backward(&pair.source, &s, &g_out, None);
            g[x] = [gx, gy];
        }
    }
    sum
}

/// `L_reg` for one view: `mean_ij ||C_ij||^2 + mean_p ||dD/dp (p)||_F^2`
/// (control points in working pixels, the Jacobian per pixel), and its
/// gradient with respect to the control points. The Jacobian mean is taken
/// over the pixel centres of a lattice of at most `lattice` points per side
/// spread over the image (a quadrature of the same integral: the spline
/// has far fewer knots than that, and the image-sized sum would cost as
/// much as the image loss). A lattice of `w' x h'` points is the grid with
/// the same control points over a `w' x h'` image, whose per-pixel
/// derivatives are the true ones times `w / w'` and `h / h'`.
fn regulariser_term<T: Real>(
    grid: &BsplineGrid<T>,
    lattice: usize,
    want_grad: bool,
) -> Result<(f64, Vec<[T; 2]>)> {
    let nc = grid.control.len() as f64;
    let ctrl: f64 = grid
        .control
        .iter()
        .map(|c| c[0].to64() * c[0].to64() + c[1].to64() * c[1].to64())
        .sum::<f64>()
        / nc;
    let coarse = BsplineGrid {
        n: grid.n,
        width: grid.width.min(lattice).max(1),
        height: grid.height.min(lattice).max(1),
        control: grid.control.clone(),
    };
    // d/du of the true field = (w' / w) d/du' of the lattice's field.
    let a = [
        coarse.width as f64 / grid.width as f64,
        coarse.height as f64 / grid.height as f64,
    ];
    let jac = coarse.jacobian();
    let np = jac.len() as f64;
    let jac_sum: f64 = jac
        .iter()
        .map(|j| {
            (0..2)
                .map(|axis| {
                    a[axis] * a[axis] * (j[axis][0].to64().powi(2) + j[axis][1].to64().powi(2))
                })
                .sum::<f64>()
        })
        .sum::<f64>()
        / np;
    if !want_grad {
        return Ok((ctrl + jac_sum, Vec::new()));
    }
    let scale = [T::of(2.0 * a[0] * a[0] / np), T::of(2.0 * a[1] * a[1] / np)];
    let g_jac: Vec<[[T; 2]; 2]> = jac
        .iter()
        .map(|j| [j[0].map(|v| v * scale[0]), j[1].map(|v| v * scale[1])])
        .collect();
    let mut grad = coarse.jacobian_backward(&g_jac)?;
    let s = T::of(2.0 / nc);
    for (g, c) in grad.iter_mut().zip(&grid.control) {
        g[0] += s * c[0];
        g[1] += s * c[1];
    }
    Ok((ctrl + jac_sum, grad))
}

impl<T: Real> Objective<T> {
    /// Checks that the grids match the views (count and working size).
    fn check(&self, grids: &[BsplineGrid<T>]) -> Result<()> {
        if grids.len() != self.images.len() {
            return Err(Error::input(format!(
                "{} warp grids given for {} views",
                grids.len(),
                self.images.len()
            )));
        }
        for (k, (g, im)) in grids.iter().zip(&self.images).enumerate() {
            if g.width != im.source.width || g.height != im.source.height {
                return Err(Error::input(format!(
                    "warp grid {k} is {}x{} but view {k} works at {}x{}",
                    g.width, g.height, im.source.width, im.source.height
                )));
            }
        }
        Ok(())
    }

    /// Eq. 13 and, if `want_grad`, its gradient with respect to every
    /// view's control points (one `Vec` per view, empty otherwise).
    pub fn evaluate(
        &self,
        grids: &[BsplineGrid<T>],
        want_grad: bool,
    ) -> Result<(LossTerms, Vec<Vec<[T; 2]>>)> {
        self.check(grids)?;
        let mut grads: Vec<Vec<[T; 2]>> = grids
            .iter()
            .map(|g| vec![[T::zero(); 2]; if want_grad { g.control.len() } else { 0 }])
            .collect();
        let mut terms = LossTerms::default();
        for (k, grid) in grids.iter().enumerate() {
            // Eq. 8: the warped drawing against the fixed render.
            if self.lambda_img > 0.0 {
                let disp = grid.displacement();
                let (v, g_disp) = image_term(
                    &self.images[k],
                    grid,
                    &self.channel_weight,
                    self.image_norm[k],
                    &disp,
                    want_grad,
                );
                terms.image += v;
                if want_grad {
                    let gc = grid.displacement_backward(&g_disp)?;
                    let li = T::of(self.lambda_img);
                    for (a, b) in grads[k].iter_mut().zip(gc) {
                        a[0] += li * b[0];
                        a[1] += li * b[1];
                    }
                }
            }
            if self.lambda_reg > 0.0 {
                let (v, gc) = regulariser_term(grid, self.reg_lattice, want_grad)?;
                terms.regulariser += v;
                if want_grad {
                    let lr = T::of(self.lambda_reg);
                    for (a, b) in grads[k].iter_mut().zip(gc) {
                        a[0] += lr * b[0];
                        a[1] += lr * b[1];
                    }
                }
            }
        }
        if self.lambda_cons > 0.0 {
            terms.consistency = self.consistency(grids, &mut grads, want_grad);
        }
        terms.total = self.lambda_img * terms.image
            + self.lambda_cons * terms.consistency
            + self.lambda_reg * terms.regulariser;
        Ok((terms, grads))
    }

    /// Eq. 9-12: `sum_terms weight * sum_l |W^a(soft^a_l)(pa) -
    /// W^b(soft^b_l)(pb)|`, where `W^k(soft)(p) = soft(p + D^k(p))` (Eq. 7)
    /// is read by bilinear sampling of the precomputed soft masks. The L1
    /// kink takes the subgradient 0 at equality. Sequential over terms
    /// (cheap next to the image term), so the sum order is fixed.
    fn consistency(
        &self,
        grids: &[BsplineGrid<T>],
        grads: &mut [Vec<[T; 2]>],
        want_grad: bool,
    ) -> f64 {
        let labels = self.soft.first().map_or(0, |s| s.channels);
        let mut va = vec![T::zero(); labels];
        let mut vb = vec![T::zero(); labels];
        let mut ga = vec![T::zero(); labels];
        let mut gb = vec![T::zero(); labels];
        let lc = T::of(self.lambda_cons);
        let mut total = 0f64;
        for t in &self.pairs {
            let pa = [T::of(t.pa[0]), T::of(t.pa[1])];
            let pb = [T::of(t.pb[0]), T::of(t.pb[1])];
            let (da, ba) = displacement_at(&grids[t.a], pa);
            let (db, bb) = displacement_at(&grids[t.b], pb);
            let sa = sample_bilinear(&self.soft[t.a], pa[0] + da[0], pa[1] + da[1], &mut va);
            let sb = sample_bilinear(&self.soft[t.b], pb[0] + db[0], pb[1] + db[1], &mut vb);
            let mut psi = 0f64;
            let w = T::of(t.weight);
            for l in 0..labels {
                let diff = va[l] - vb[l];
                psi += diff.to64().abs();
                let sign = if diff > T::zero() {
                    T::one()
                } else if diff < T::zero() {
                    -T::one()
                } else {
                    T::zero()
                };
                ga[l] = lc * w * sign;
                gb[l] = -ga[l];
            }
            total += t.weight * psi;
            if want_grad {
                let (gx, gy) = sample_bilinear_backward(&self.soft[t.a], &sa, &ga, None);
                displacement_at_backward(grids[t.a].n, &ba, [gx, gy], &mut grads[t.a]);
                let (gx, gy) = sample_bilinear_backward(&self.soft[t.b], &sb, &gb, None);
                displacement_at_backward(grids[t.b].n, &bb, [gx, gy], &mut grads[t.b]);
            }
        }
        total
    }
}
