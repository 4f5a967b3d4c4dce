//! Bilinear sampling of a [`Raster`] at continuous pixel coordinates, with
//! the derivatives the warp backward needs. Pixel (i, j)'s centre is at
//! `(i + 0.5, j + 0.5)`; between centres values are bilinear; beyond the
//! outermost centres the edge value is held (clamp to edge), so the
//! derivative across the border is 0.

use super::Raster;
use crate::real::Real;

/// Where a sample read from and how: the four taps (linear pixel indices)
/// with their weights and the weights' derivatives in x and y. The sampled
/// value is `sum_k weight[k] * I[tap[k]]`, its x-derivative `sum_k
/// d_weight_dx[k] * I[tap[k]]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample<T> {
    pub taps: [usize; 4],
    pub weight: [T; 4],
    pub d_weight_dx: [T; 4],
    pub d_weight_dy: [T; 4],
}

/// Tap positions and interpolation parameter along one axis, clamped.
#[inline]
fn axis<T: Real>(coord: T, size: usize) -> (usize, usize, T, T) {
    let f = coord - T::of(0.5);
    let last = T::of((size - 1) as f64);
    if f.is_nan() || f <= T::zero() {
        return (0, 0, T::zero(), T::zero());
    }
    if f >= last {
        return (size - 1, size - 1, T::zero(), T::zero());
    }
    let i0 = f.floor();
    let t = f - i0;
    let i0 = i0.to64() as usize;
    (i0, (i0 + 1).min(size - 1), t, T::one())
}

/// Locates a bilinear sample of `raster` at pixel coordinates `(x, y)`.
/// Non-finite coordinates sample pixel (0, 0) with zero derivatives.
#[inline]
pub fn locate<T: Real>(raster: &Raster<T>, x: T, y: T) -> Sample<T> {
    let (x0, x1, tx, sx) = axis(x, raster.width);
    let (y0, y1, ty, sy) = axis(y, raster.height);
    let w = raster.width;
    let one = T::one();
    Sample {
        taps: [x0 + w * y0, x1 + w * y0, x0 + w * y1, x1 + w * y1],
        weight: [
            (one - tx) * (one - ty),
            tx * (one - ty),
            (one - tx) * ty,
            tx * ty,
        ],
        // sx, sy are 0 where the coordinate is clamped.
        d_weight_dx: [-(one - ty) * sx, (one - ty) * sx, -ty * sx, ty * sx],
        d_weight_dy: [-(one - tx) * sy, -tx * sy, (one - tx) * sy, tx * sy],
    }
}

/// Samples every channel of `raster` at `(x, y)` into `out` (length =
/// channels) and returns the sample for the backward pass.
pub fn sample_bilinear<T: Real>(raster: &Raster<T>, x: T, y: T, out: &mut [T]) -> Sample<T> {
    let s = locate(raster, x, y);
    let c = raster.channels;
    for (ch, o) in out.iter_mut().enumerate().take(c) {
        *o = (0..4)
            .map(|k| s.weight[k] * raster.data[s.taps[k] * c + ch])
            .sum();
    }
    s
}

/// Backward of [`sample_bilinear`]: adds `d loss / d raster` into
/// `grad_raster` (same layout as the raster) and returns `(d loss / dx,
/// d loss / dy)`, given `grad_out = d loss / d sample` per channel.
pub fn sample_bilinear_backward<T: Real>(
    raster: &Raster<T>,
    sample: &Sample<T>,
    grad_out: &[T],
    grad_raster: Option<&mut [T]>,
) -> (T, T) {
    let c = raster.channels;
    let (mut gx, mut gy) = (T::zero(), T::zero());
    for (ch, &g) in grad_out.iter().enumerate().take(c) {
        for k in 0..4 {
            let v = raster.data[sample.taps[k] * c + ch];
            gx += g * sample.d_weight_dx[k] * v;
            gy += g * sample.d_weight_dy[k] * v;
        }
    }
    if let Some(gr) = grad_raster {
        for (ch, &g) in grad_out.iter().enumerate().take(c) {
            for k in 0..4 {
                gr[sample.taps[k] * c + ch] += g * sample.weight[k];
            }
        }
    }
    (gx, gy)
}

#[cfg(test)]
mod tests {
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_raster(seed: u64, w: usize, h: usize, c: usize) -> Raster<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Raster::new(
            w,
            h,
            c,
            (0..w * h * c).map(|_| rng.random::<f64>()).collect(),
        )
        .unwrap()
    }

    #[test]
    fn interpolates_centres_and_clamps_edges() {
        let r = Raster::new(2, 2, 1, vec![0.0, 1.0, 2.0, 3.0]).unwrap();
        let mut v = [0.0];
        sample_bilinear(&r, 0.5, 0.5, &mut v);
        assert_eq!(v[0], 0.0);
        sample_bilinear(&r, 1.5, 1.5, &mut v);
        assert_eq!(v[0], 3.0);
        sample_bilinear(&r, 1.0, 1.0, &mut v);
        assert_eq!(v[0], 1.5);
        sample_bilinear(&r, -4.0, 1.0, &mut v);
        assert_eq!(v[0], 1.0);
        let s = sample_bilinear(&r, 9.0, 1.0, &mut v);
        assert_eq!(v[0], 2.0);
        assert_eq!(s.d_weight_dx, [0.0; 4]);
        sample_bilinear(&r, f64::NAN, 1.0, &mut v);
        assert!(v[0].is_finite());
    }

    #[test]
    fn gradient_check_position_and_image() {
        let r = random_raster(1, 5, 4, 3);
        let weights = [0.3, -1.2, 0.7];
        let loss = |r: &Raster<f64>, x: f64, y: f64| {
            let mut v = [0.0; 3];
            sample_bilinear(r, x, y, &mut v);
            v.iter().zip(&weights).map(|(a, b)| a * b).sum::<f64>()
        };
        for &(x, y) in &[(1.3, 2.2), (3.71, 0.9), (0.2, 3.8), (4.6, 1.4)] {
            let mut v = [0.0; 3];
            let s = sample_bilinear(&r, x, y, &mut v);
            let mut gr = vec![0.0; r.data.len()];
            let (gx, gy) = sample_bilinear_backward(&r, &s, &weights, Some(&mut gr));
            let num = numeric_gradient(&mut |p| loss(&r, p[0], p[1]), &[x, y], 1e-6);
            assert!(
                max_relative_error(&[gx, gy], &num) < 1e-6,
                "{x} {y}: {gx} {gy} vs {num:?}"
            );
            let num_img = numeric_gradient(
                &mut |d| {
                    loss(
                        &Raster {
                            data: d.to_vec(),
                            ..r.clone()
                        },
                        x,
                        y,
                    )
                },
                &r.data,
                1e-6,
            );
            assert!(max_relative_error(&gr, &num_img) < 1e-6);
        }
    }
}
