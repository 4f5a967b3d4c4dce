//! Cubic B-spline free-form displacement fields and inverse warping (paper
//! 003, Sec. 5.3): Eq. 6, `D(u, v) = sum_ij B_i(u) B_j(v) C_ij`, and Eq. 7,
//! `[W(I)](p) = I(p + D(p))`, each with a hand-written backward, plus the
//! field's Jacobian `dD / d(u, v)` for the regulariser of Eq. 13.
//!
//! Grid-to-pixel mapping (the paper leaves it open): `(u, v)` are
//! continuous pixel coordinates (pixel centres at `i + 0.5`, row 0 at the
//! top) and `D` is in pixels. An `n x n` grid (n >= 4) places uniform
//! cubic B-spline control points with spacing `h_u = width / (n - 3)`,
//! `h_v = height / (n - 3)`; control point `(i, j)` sits at `((i - 1) h_u,
//! (j - 1) h_v)`, so the `n - 3` spline segments per axis tile exactly
//! `[0, width] x [0, height]` and one control row or column lies beyond
//! each border (the usual free-form-deformation layout, Rueckert et al.
//! 1999). With `t = u / h_u`, segment `s = min(floor(t), n - 4)` and
//! `f = t - s`, the four non-zero bases are
//! `B_s = (1 - f)^3 / 6`, `B_{s+1} = (3f^3 - 6f^2 + 4) / 6`,
//! `B_{s+2} = (-3f^3 + 3f^2 + 3f + 1) / 6` and `B_{s+3} = f^3 / 6`;
//! they sum to 1, so equal control points give a constant shift. Control
//! points are stored row-major, `control[i + n * j]`, with `i` along `u`
//! (x) and `j` along `v` (y).
//!
//! Everything is evaluated at pixel centres. `D` and `dD/d(u, v)` are
//! linear in the control points, so their backwards are the transposed
//! maps; both are separable and computed row by row in parallel with a
//! fixed-order reduction over rows, so results do not depend on threads.

use rayon::prelude::*;

use super::sample::{locate, Sample};
use super::Raster;
use crate::error::{Error, Result};
use crate::real::Real;

/// One axis of the spline at one pixel centre: first control index and the
/// four basis values and derivatives (per pixel, i.e. already divided by h).
#[derive(Debug, Clone, Copy)]
struct Basis<T> {
    first: usize,
    value: [T; 4],
    slope: [T; 4],
}

fn axis_bases<T: Real>(size: usize, n: usize) -> Vec<Basis<T>> {
    let h = T::of(size as f64 / (n - 3) as f64);
    let sixth = T::of(1.0 / 6.0);
    let half = T::of(0.5);
    let (one, two, three, four) = (T::one(), T::of(2.0), T::of(3.0), T::of(4.0));
    (0..size)
        .map(|p| {
            let t = T::of(p as f64 + 0.5) / h;
            let s = (t.floor().to64() as usize).min(n - 4);
            let f = t - T::of(s as f64);
            let g = one - f;
            Basis {
                first: s,
                value: [
                    g * g * g * sixth,
                    (three * f * f * f - T::of(6.0) * f * f + four) * sixth,
                    (-three * f * f * f + three * f * f + three * f + one) * sixth,
                    f * f * f * sixth,
                ],
                slope: [
                    -g * g * half / h,
                    (three * f * f - four * f) * half / h,
                    (-three * f * f + two * f + one) * half / h,
                    f * f * half / h,
                ],
            }
        })
        .collect()
}

/// Which basis each axis uses in a separable evaluation.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    Value,
    Slope,
}

/// A per-view displacement field: an `n x n` grid of 2D control points over
/// a `width x height` image (Eq. 6; see the module docs for the layout).
#[derive(Debug, Clone, PartialEq)]
pub struct BsplineGrid<T> {
    pub n: usize,
    pub width: usize,
    pub height: usize,
    /// Control displacements in pixels, `control[i + n * j]`.
    pub control: Vec<[T; 2]>,
}

impl<T: Real> BsplineGrid<T> {
    /// Validates and builds a grid: `n >= 4`, image at least 1x1, `n * n`
    /// finite control points.
    pub fn new(n: usize, width: usize, height: usize, control: Vec<[T; 2]>) -> Result<Self> {
        if n < 4 {
            return Err(Error::input(format!(
                "a cubic B-spline grid needs n >= 4 control points per side, got {n}"
            )));
        }
        if width == 0 || height == 0 {
            return Err(Error::input(format!(
                "B-spline grid image size must be at least 1x1, got {width}x{height}"
            )));
        }
        if control.len() != n * n {
            return Err(Error::input(format!(
                "an {n}x{n} grid needs {} control points, got {}",
                n * n,
                control.len()
            )));
        }
        if let Some(k) = control
            .iter()
            .position(|c| !(c[0].is_finite() && c[1].is_finite()))
        {
            return Err(Error::input(format!(
                "control point ({}, {}) is not finite",
                k % n,
                k / n
            )));
        }
        Ok(Self {
            n,
            width,
            height,
            control,
        })
    }

    /// The identity warp (all control points zero).
    pub fn zeros(n: usize, width: usize, height: usize) -> Result<Self> {
        Self::new(n, width, height, vec![[T::zero(); 2]; n.saturating_mul(n)])
    }

    /// `sum_ij A_i(u) B_j(v) C_ij` at every pixel centre, A and B each the
    /// basis values or slopes.
    fn eval(&self, along_u: Kind, along_v: Kind) -> Vec<[T; 2]> {
        let n = self.n;
        let bu = axis_bases::<T>(self.width, n);
        let bv = axis_bases::<T>(self.height, n);
        let mut out = vec![[T::zero(); 2]; self.width * self.height];
        out.par_chunks_mut(self.width)
            .zip(bv.par_iter())
            .for_each(|(row, b)| {
                let wv = if along_v == Kind::Value {
                    b.value
                } else {
                    b.slope
                };
                // Blend the four control rows this image row sees.
                let mut blended = vec![[T::zero(); 2]; n];
                for (k, &w) in wv.iter().enumerate() {
                    let cr = &self.control[(b.first + k) * n..(b.first + k + 1) * n];
                    for (acc, c) in blended.iter_mut().zip(cr) {
                        acc[0] += w * c[0];
                        acc[1] += w * c[1];
                    }
                }
                for (o, a) in row.iter_mut().zip(&bu) {
                    let wu = if along_u == Kind::Value {
                        a.value
                    } else {
                        a.slope
                    };
                    let mut d = [T::zero(); 2];
                    for (k, &w) in wu.iter().enumerate() {
                        d[0] += w * blended[a.first + k][0];
                        d[1] += w * blended[a.first + k][1];
                    }
                    *o = d;
                }
            });
        out
    }

    /// Transpose of [`Self::eval`]: `d loss / d C` from `d loss / d (field)`.
    fn eval_transpose(&self, grad: &[[T; 2]], along_u: Kind, along_v: Kind) -> Result<Vec<[T; 2]>> {
        let n = self.n;
        if grad.len() != self.width * self.height {
            return Err(Error::input(format!(
                "field gradient has {} pixels, the {}x{} image has {}",
                grad.len(),
                self.width,
                self.height,
                self.width * self.height
            )));
        }
        let bu = axis_bases::<T>(self.width, n);
        let bv = axis_bases::<T>(self.height, n);
        // Per image row: the gradient pulled back onto the n control columns.
        let rows: Vec<Vec<[T; 2]>> = grad
            .par_chunks(self.width)
            .map(|g_row| {
                let mut acc = vec![[T::zero(); 2]; n];
                for (g, a) in g_row.iter().zip(&bu) {
                    let wu = if along_u == Kind::Value {
                        a.value
                    } else {
                        a.slope
                    };
                    for (k, &w) in wu.iter().enumerate() {
                        acc[a.first + k][0] += w * g[0];
                        acc[a.first + k][1] += w * g[1];
                    }
                }
                acc
            })
            .collect();
        // Rows are reduced in image order: the sum order is fixed.
        let mut out = vec![[T::zero(); 2]; n * n];
        for (acc, b) in rows.iter().zip(&bv) {
            let wv = if along_v == Kind::Value {
                b.value
            } else {
                b.slope
            };
            for (k, &w) in wv.iter().enumerate() {
                let row = &mut out[(b.first + k) * n..(b.first + k + 1) * n];
                for (o, a) in row.iter_mut().zip(acc) {
                    o[0] += w * a[0];
                    o[1] += w * a[1];
                }
            }
        }
        Ok(out)
    }

    /// Eq. 6 at every pixel centre: displacement `(du, dv)` in pixels,
    /// row-major.
    pub fn displacement(&self) -> Vec<[T; 2]> {
        self.eval(Kind::Value, Kind::Value)
    }

    /// Backward of [`Self::displacement`]: `d loss / d C` (length `n * n`)
    /// from `d loss / d D` per pixel.
    pub fn displacement_backward(&self, grad_displacement: &[[T; 2]]) -> Result<Vec<[T; 2]>> {
        self.eval_transpose(grad_displacement, Kind::Value, Kind::Value)
    }

    /// The field's Jacobian at every pixel centre, `[dD/du, dD/dv]` (each a
    /// 2-vector `(d du, d dv)`; per pixel, dimensionless). The warp
    /// `p -> p + D(p)` has Jacobian `I + [dD/du dD/dv]`; Eq. 13's
    /// regulariser penalises its deviation from the identity.
    pub fn jacobian(&self) -> Vec<[[T; 2]; 2]> {
        let du = self.eval(Kind::Slope, Kind::Value);
        let dv = self.eval(Kind::Value, Kind::Slope);
        du.into_iter().zip(dv).map(|(a, b)| [a, b]).collect()
    }

    /// Backward of [`Self::jacobian`]: `d loss / d C` from `d loss / d J`.
    pub fn jacobian_backward(&self, grad_jacobian: &[[[T; 2]; 2]]) -> Result<Vec<[T; 2]>> {
        let gu: Vec<[T; 2]> = grad_jacobian.iter().map(|g| g[0]).collect();
        let gv: Vec<[T; 2]> = grad_jacobian.iter().map(|g| g[1]).collect();
        let a = self.eval_transpose(&gu, Kind::Slope, Kind::Value)?;
        let b = self.eval_transpose(&gv, Kind::Value, Kind::Slope)?;
        Ok(a.into_iter()
            .zip(b)
            .map(|(x, y)| [x[0] + y[0], x[1] + y[1]])
            .collect())
    }
}

/// What [`warp_image_backward`] needs from the forward pass.
#[derive(Debug, Clone)]
pub struct WarpSaved<T> {
    /// The bilinear sample taken at every output pixel.
    pub samples: Vec<Sample<T>>,
}

fn check_same_size<T>(image: &Raster<T>, grid: &BsplineGrid<T>) -> Result<()> {
    if image.width != grid.width || image.height != grid.height {
        return Err(Error::input(format!(
            "the image is {}x{} but its displacement grid was built for {}x{}",
            image.width, image.height, grid.width, grid.height
        )));
    }
    Ok(())
}

/// Eq. 7, inverse warping: `out(p) = I(p + D(p))` at every pixel centre
/// `p`, with `D` from `grid` (Eq. 6) and `I` sampled bilinearly, clamped at
/// the border (see [`super::sample`]). Returns the warped raster and what
/// the backward needs.
pub fn warp_image<T: Real>(
    image: &Raster<T>,
    grid: &BsplineGrid<T>,
) -> Result<(Raster<T>, WarpSaved<T>)> {
    check_same_size(image, grid)?;
    let (w, c) = (image.width, image.channels);
    let disp = grid.displacement();
    let samples: Vec<Sample<T>> = disp
        .par_iter()
        .enumerate()
        .map(|(i, d)| {
            let x = T::of((i % w) as f64 + 0.5) + d[0];
            let y = T::of((i / w) as f64 + 0.5) + d[1];
            locate(image, x, y)
        })
        .collect();
    let mut out = vec![T::zero(); image.data.len()];
    out.par_chunks_mut(c)
        .zip(samples.par_iter())
        .for_each(|(o, s)| {
            for (ch, v) in o.iter_mut().enumerate() {
                *v = (0..4)
                    .map(|k| s.weight[k] * image.data[s.taps[k] * c + ch])
                    .sum();
            }
        });
    Ok((
        Raster {
            width: w,
            height: image.height,
            channels: c,
            data: out,
        },
        WarpSaved { samples },
    ))
}

/// Backward of [`warp_image`]: from `grad_out = d loss / d out` returns
/// `(d loss / d image, d loss / d control points)`. The image gradient is
/// scattered in pixel order, sequentially, so it is bit-reproducible.
pub fn warp_image_backward<T: Real>(
    image: &Raster<T>,
    grid: &BsplineGrid<T>,
    saved: &WarpSaved<T>,
    grad_out: &Raster<T>,
) -> Result<(Raster<T>, Vec<[T; 2]>)> {
    check_same_size(image, grid)?;
    if grad_out.width != image.width
        || grad_out.height != image.height
        || grad_out.channels != image.channels
    {
        return Err(Error::input(
            "the output gradient must have the warped image's size and channels",
        ));
    }
    if saved.samples.len() != image.width * image.height {
        return Err(Error::input(
            "saved warp state does not belong to this image",
        ));
    }
    let c = image.channels;
    let grad_disp: Vec<[T; 2]> = saved
        .samples
        .par_iter()
        .zip(grad_out.data.par_chunks(c))
        .map(|(s, g)| {
            let (mut gx, mut gy) = (T::zero(), T::zero());
            for (ch, &gc) in g.iter().enumerate() {
                for k in 0..4 {
                    let v = image.data[s.taps[k] * c + ch];
                    gx += gc * s.d_weight_dx[k] * v;
                    gy += gc * s.d_weight_dy[k] * v;
                }
            }
            [gx, gy]
        })
        .collect();
    let grad_control = grid.displacement_backward(&grad_disp)?;
    let mut grad_image = vec![T::zero(); image.data.len()];
    for (s, g) in saved.samples.iter().zip(grad_out.data.chunks(c)) {
        for (ch, &gc) in g.iter().enumerate() {
            for k in 0..4 {
                grad_image[s.taps[k] * c + ch] += gc * s.weight[k];
            }
        }
    }
    Ok((
        Raster {
            width: image.width,
            height: image.height,
            channels: c,
            data: grad_image,
        },
        grad_control,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_grid(seed: u64, n: usize, w: usize, h: usize, scale: f64) -> BsplineGrid<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let c = (0..n * n)
            .map(|_| {
                [
                    scale * (rng.random::<f64>() - 0.5),
                    scale * (rng.random::<f64>() - 0.5),
                ]
            })
            .collect();
        BsplineGrid::new(n, w, h, c).unwrap()
    }

    fn flat(c: &[[f64; 2]]) -> Vec<f64> {
        c.iter().flat_map(|p| [p[0], p[1]]).collect()
    }

    fn unflat(v: &[f64]) -> Vec<[f64; 2]> {
        v.chunks(2).map(|p| [p[0], p[1]]).collect()
    }

    /// Direct evaluation of Eq. 6 from the basis formulas, per pixel.
    fn displacement_reference(g: &BsplineGrid<f64>) -> Vec<[f64; 2]> {
        let basis = |t: f64, n: usize| -> Vec<f64> {
            let s = (t.floor() as usize).min(n - 4);
            let f = t - s as f64;
            let mut b = vec![0.0; n];
            b[s] = (1.0 - f).powi(3) / 6.0;
            b[s + 1] = (3.0 * f.powi(3) - 6.0 * f * f + 4.0) / 6.0;
            b[s + 2] = (-3.0 * f.powi(3) + 3.0 * f * f + 3.0 * f + 1.0) / 6.0;
            b[s + 3] = f.powi(3) / 6.0;
            b
        };
        let n = g.n;
        let mut out = Vec::new();
        for y in 0..g.height {
            let bv = basis((y as f64 + 0.5) / (g.height as f64 / (n - 3) as f64), n);
            for x in 0..g.width {
                let bu = basis((x as f64 + 0.5) / (g.width as f64 / (n - 3) as f64), n);
                let mut d = [0.0; 2];
                for j in 0..n {
                    for i in 0..n {
                        d[0] += bu[i] * bv[j] * g.control[i + n * j][0];
                        d[1] += bu[i] * bv[j] * g.control[i + n * j][1];
                    }
                }
                out.push(d);
            }
        }
        out
    }

    #[test]
    fn separable_field_matches_direct_sum_and_partition_of_unity() {
        let g = random_grid(1, 6, 13, 9, 4.0);
        let fast = g.displacement();
        let slow = displacement_reference(&g);
        for (a, b) in fast.iter().zip(&slow) {
            assert!((a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12);
        }
        let shift = BsplineGrid::<f64>::new(4, 7, 5, vec![[1.5, -2.0]; 16]).unwrap();
        for d in shift.displacement() {
            assert!((d[0] - 1.5).abs() < 1e-12 && (d[1] + 2.0).abs() < 1e-12);
        }
        for j in shift.jacobian() {
            assert!(j.iter().flatten().all(|v: &f64| v.abs() < 1e-12));
        }
        assert!(BsplineGrid::<f64>::zeros(3, 4, 4).is_err());
        assert!(BsplineGrid::new(4, 4, 4, vec![[f64::NAN, 0.0]; 16]).is_err());
    }

    #[test]
    fn gradient_check_displacement_and_jacobian() {
        let g = random_grid(2, 5, 11, 8, 3.0);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let r: Vec<[f64; 2]> = (0..88)
            .map(|_| [rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5])
            .collect();
        let rj: Vec<[[f64; 2]; 2]> = (0..88)
            .map(|_| {
                [
                    [rng.random::<f64>(), -rng.random::<f64>()],
                    [rng.random::<f64>(), 0.3],
                ]
            })
            .collect();
        let x0 = flat(&g.control);
        let loss_d = |c: &[f64]| -> f64 {
            let gg = BsplineGrid {
                control: unflat(c),
                ..g.clone()
            };
            gg.displacement()
                .iter()
                .zip(&r)
                .map(|(d, r)| d[0] * r[0] + d[1] * r[1])
                .sum()
        };
        let num = numeric_gradient(&mut |c| loss_d(c), &x0, 1e-6);
        let ana = flat(&g.displacement_backward(&r).unwrap());
        assert!(max_relative_error(&ana, &num) < 1e-7);
        let loss_j = |c: &[f64]| -> f64 {
            let gg = BsplineGrid {
                control: unflat(c),
                ..g.clone()
            };
            gg.jacobian()
                .iter()
                .zip(&rj)
                .map(|(j, r)| {
                    (0..2)
                        .map(|a| j[a][0] * r[a][0] + j[a][1] * r[a][1])
                        .sum::<f64>()
                })
                .sum()
        };
        let num = numeric_gradient(&mut |c| loss_j(c), &x0, 1e-6);
        let ana = flat(&g.jacobian_backward(&rj).unwrap());
        assert!(max_relative_error(&ana, &num) < 1e-7);
        // The Jacobian is the derivative of the field: compare with central
        // differences of a finely evaluated field along u on a wide image.
        let wide = random_grid(4, 5, 400, 3, 30.0);
        let d = wide.displacement();
        let j = wide.jacobian();
        for x in [50usize, 123, 311] {
            let fd = (d[x + 1][0] - d[x - 1][0]) / 2.0;
            assert!((fd - j[x][0][0]).abs() < 1e-4, "{fd} vs {}", j[x][0][0]);
        }
    }

    #[test]
    fn gradient_check_warp_control_points_and_image() {
        let (w, h, ch) = (9, 7, 2);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let img = Raster::new(
            w,
            h,
            ch,
            (0..w * h * ch).map(|_| rng.random::<f64>()).collect(),
        )
        .unwrap();
        let g = random_grid(6, 4, w, h, 2.5);
        let r = Raster::new(
            w,
            h,
            ch,
            (0..w * h * ch).map(|_| rng.random::<f64>() - 0.5).collect(),
        )
        .unwrap();
        let loss = |img: &Raster<f64>, g: &BsplineGrid<f64>| -> f64 {
            let (o, _) = warp_image(img, g).unwrap();
            o.data.iter().zip(&r.data).map(|(a, b)| a * b).sum()
        };
        let (_, saved) = warp_image(&img, &g).unwrap();
        let (gi, gc) = warp_image_backward(&img, &g, &saved, &r).unwrap();
        let num_c = numeric_gradient(
            &mut |c| {
                loss(
                    &img,
                    &BsplineGrid {
                        control: unflat(c),
                        ..g.clone()
                    },
                )
            },
            &flat(&g.control),
            1e-6,
        );
        assert!(
            max_relative_error(&flat(&gc), &num_c) < 1e-5,
            "{:?}\n{:?}",
            flat(&gc),
            num_c
        );
        let num_i = numeric_gradient(
            &mut |d| {
                loss(
                    &Raster {
                        data: d.to_vec(),
                        ..img.clone()
                    },
                    &g,
                )
            },
            &img.data,
            1e-6,
        );
        assert!(max_relative_error(&gi.data, &num_i) < 1e-7);
    }

    #[test]
    fn identity_warp_is_exact_and_shift_moves_content() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let img = Raster::new(8, 6, 1, (0..48).map(|_| rng.random::<f64>()).collect()).unwrap();
        let (o, _) = warp_image(&img, &BsplineGrid::zeros(5, 8, 6).unwrap()).unwrap();
        assert_eq!(o, img);
        // D = (+1, 0) everywhere: out(x) = I(x + 1), the content moves left.
        let (o, _) = warp_image(
            &img,
            &BsplineGrid::new(4, 8, 6, vec![[1.0, 0.0]; 16]).unwrap(),
        )
        .unwrap();
        for y in 0..6 {
            for x in 0..7 {
                assert!((o.data[x + 8 * y] - img.data[x + 1 + 8 * y]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn gradient_descent_recovers_a_smooth_translation() {
        // Known answer: a target made by warping a smooth image with the
        // constant sub-pixel shift (0.6, -0.4) is matched again by
        // optimising the control points from 0 with plain gradient descent.
        // The image is textured everywhere so that every control point is
        // constrained.
        let (w, h) = (24, 24);
        let blob = |x: f64, y: f64| {
            0.5 + 0.25 * (x / 2.5).sin() * (y / 3.1).cos()
                + (-((x - 11.0).powi(2) + (y - 13.0).powi(2)) / 30.0).exp()
        };
        let img = Raster::new(
            w,
            h,
            1,
            (0..w * h)
                .map(|i| blob((i % w) as f64 + 0.5, (i / w) as f64 + 0.5))
                .collect(),
        )
        .unwrap();
        let truth = BsplineGrid::new(5, w, h, vec![[0.6, -0.4]; 25]).unwrap();
        let target = warp_image(&img, &truth).unwrap().0.data;
        let mut g = BsplineGrid::<f64>::zeros(5, w, h).unwrap();
        let mut first = f64::NAN;
        let mut last = f64::INFINITY;
        for step in 0..800 {
            let (o, saved) = warp_image(&img, &g).unwrap();
            let resid: Vec<f64> = o.data.iter().zip(&target).map(|(a, b)| a - b).collect();
            last = resid.iter().map(|r| r * r).sum::<f64>();
            if step == 0 {
                first = last;
            }
            let grad_out = Raster {
                data: resid.iter().map(|r| 2.0 * r).collect(),
                ..o.clone()
            };
            let (_, gc) = warp_image_backward(&img, &g, &saved, &grad_out).unwrap();
            for (c, d) in g.control.iter_mut().zip(&gc) {
                c[0] -= 0.8 * d[0];
                c[1] -= 0.8 * d[1];
            }
        }
        let d = g.displacement();
        let centre = d[12 + w * 12];
        assert!(
            last < 1e-3 * first,
            "loss {first} -> {last}, centre {centre:?}"
        );
        // Pixels whose samples clamp at the border barely constrain the
        // outermost control points, so only the interior is held to the truth.
        assert!(
            (centre[0] - 0.6).abs() < 0.01 && (centre[1] + 0.4).abs() < 0.01,
            "{centre:?}"
        );
    }

    #[test]
    fn deterministic_across_thread_counts() {
        let g = random_grid(9, 7, 64, 48, 5.0);
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        let img = Raster::new(
            64,
            48,
            3,
            (0..64 * 48 * 3).map(|_| rng.random::<f64>()).collect(),
        )
        .unwrap();
        let run = |t| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| {
                    let (o, saved) = warp_image(&img, &g).unwrap();
                    let (gi, gc) = warp_image_backward(&img, &g, &saved, &o).unwrap();
                    (o.data, gi.data, gc, g.jacobian())
                })
        };
        assert_eq!(run(1), run(2));
    }
}
