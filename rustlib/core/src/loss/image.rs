//! Image losses with their gradients: masked L1 / L2 on colour or
//! silhouette images, soft IoU on silhouettes, and the 2D Chamfer distance
//! under L1 between point sets (MorphGS appendix Eq. 3).
//!
//! Each function returns the value and the gradient with respect to its
//! prediction (fused value-and-gradient; the losses are cheap and the
//! gradient reuses the forward's terms). Sums accumulate in f64 in a fixed
//! order, so values are deterministic.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::real::Real;

fn check_images<T: Real>(
    pred: &[T],
    target: &[T],
    channels: usize,
    mask: Option<&[T]>,
) -> Result<usize> {
    if channels == 0 {
        return Err(Error::input(
            "image channel count is 0; give at least one channel",
        ));
    }
    if pred.is_empty() {
        return Err(Error::input(
            "predicted image is empty; render at least one pixel",
        ));
    }
    if pred.len() != target.len() || pred.len() % channels != 0 {
        return Err(Error::input(format!(
            "predicted image has {} values and target {}; both must be the same pixels x {channels} channels",
            pred.len(),
            target.len()
        )));
    }
    let pixels = pred.len() / channels;
    if let Some(m) = mask {
        if m.len() != pixels {
            return Err(Error::input(format!(
                "mask has {} values; the images have {pixels} pixels",
                m.len()
            )));
        }
        if let Some(i) = m.iter().position(|w| !w.is_finite() || *w < T::zero()) {
            return Err(Error::input(format!(
                "mask value {i} is {:?}; mask weights must be finite and >= 0",
                m[i]
            )));
        }
    }
    if let Some(i) = pred.iter().chain(target).position(|v| !v.is_finite()) {
        let which = if i < pred.len() {
            "predicted"
        } else {
            "target"
        };
        return Err(Error::input(format!(
            "{which} image value {} is NaN or infinite",
            i % pred.len()
        )));
    }
    Ok(pixels)
}

/// Shared body of [`l1`] and [`l2`]: `L = sum_p m_p sum_c f(x - y) / (C
/// sum_p m_p)` with `m = 1` without a mask.
fn masked_mean<T: Real>(
    pred: &[T],
    target: &[T],
    channels: usize,
    mask: Option<&[T]>,
    f: impl Fn(f64) -> (f64, f64),
) -> Result<(T, Vec<T>)> {
    let pixels = check_images(pred, target, channels, mask)?;
    let weight_sum = mask.map_or(pixels as f64, |m| m.iter().map(|w| w.to64()).sum::<f64>());
    let total = weight_sum * channels as f64;
    if total <= 0.0 {
        return Err(Error::input(
            "mask is all zero, so the loss has no pixels; check the mask",
        ));
    }
    let inv_total = 1.0 / total;
    let mut value = 0.0;
    let mut grad = vec![T::zero(); pred.len()];
    for (p, ((g, x), y)) in grad
        .chunks_mut(channels)
        .zip(pred.chunks(channels))
        .zip(target.chunks(channels))
        .enumerate()
    {
        let w = mask.map_or(inv_total, |m| m[p].to64() * inv_total);
        for ((g, x), y) in g.iter_mut().zip(x).zip(y) {
            let (v, d) = f(x.to64() - y.to64());
            value += w * v;
            *g = T::of(w * d);
        }
    }
    Ok((T::of(value), grad))
}

/// Masked mean absolute error and its gradient with respect to `pred`.
/// `mask` holds one non-negative weight per pixel (e.g. the target's alpha);
/// the gradient of `|0|` is taken as 0.
pub fn l1<T: Real>(
    pred: &[T],
    target: &[T],
    channels: usize,
    mask: Option<&[T]>,
) -> Result<(T, Vec<T>)> {
    masked_mean(pred, target, channels, mask, |d| {
        (
            d.abs(),
            if d > 0.0 {
                1.0
            } else if d < 0.0 {
                -1.0
            } else {
                0.0
            },
        )
    })
}

/// Masked mean squared error and its gradient with respect to `pred`.
pub fn l2<T: Real>(
    pred: &[T],
    target: &[T],
    channels: usize,
    mask: Option<&[T]>,
) -> Result<(T, Vec<T>)> {
    masked_mean(pred, target, channels, mask, |d| (d * d, 2.0 * d))
}

/// Soft IoU loss between silhouettes in [0, 1]: `L = 1 - I / U` with
/// `I = sum p t` and `U = sum (p + t - p t)`; returns the value and
/// `dL/dp = -(t U - I (1 - t)) / U^2`.
pub fn soft_iou<T: Real>(pred: &[T], target: &[T]) -> Result<(T, Vec<T>)> {
    check_images(pred, target, 1, None)?;
    let (mut inter, mut union) = (0.0f64, 0.0f64);
    for (&p, &t) in pred.iter().zip(target) {
        let (p, t) = (p.to64(), t.to64());
        inter += p * t;
        union += p + t - p * t;
    }
    if union <= 0.0 {
        return Err(Error::input(
            "both silhouettes are empty, so IoU is undefined; check the masks",
        ));
    }
    let grad = target
        .iter()
        .map(|&t| {
            let t = t.to64();
            T::of(-(t * union - inter * (1.0 - t)) / (union * union))
        })
        .collect();
    Ok((T::of(1.0 - inter / union), grad))
}

/// `(value, d/dA, d/dB)` of a loss between two 2D point sets.
pub type PointSetLoss<T> = (T, Vec<[T; 2]>, Vec<[T; 2]>);

/// Value and gradients of the 2D Chamfer distance under L1, MorphGS
/// appendix Eq. 3 (`CD_l1(S, S_hat)`):
///
/// `CD = 1/|A| sum_a min_b |a - b|_1 + 1/|B| sum_b min_a |a - b|_1`.
///
/// Returns `(value, d/dA, d/dB)`. Nearest neighbours are found by brute
/// force in parallel (ties go to the lower index), contributions are summed
/// in point order, so the result is deterministic.
pub fn chamfer_l1_2d<T: Real>(a: &[[T; 2]], b: &[[T; 2]]) -> Result<PointSetLoss<T>> {
    if a.is_empty() || b.is_empty() {
        return Err(Error::input(format!(
            "Chamfer distance needs two non-empty point sets; got {} and {} points",
            a.len(),
            b.len()
        )));
    }
    if let Some(i) = a
        .iter()
        .chain(b)
        .position(|p| p.iter().any(|c| !c.is_finite()))
    {
        return Err(Error::input(format!(
            "Chamfer point {i} (first set, then second) is NaN or infinite"
        )));
    }
    let nearest = |from: &[[T; 2]], to: &[[T; 2]]| -> Vec<(usize, f64)> {
        from.par_iter()
            .with_min_len(64)
            .map(|p| {
                let mut best = (0usize, f64::INFINITY);
                for (j, q) in to.iter().enumerate() {
                    let d = (p[0].to64() - q[0].to64()).abs() + (p[1].to64() - q[1].to64()).abs();
                    if d < best.1 {
                        best = (j, d);
                    }
                }
                best
            })
            .collect()
    };
    let sign = |x: f64| {
        if x > 0.0 {
            1.0
        } else if x < 0.0 {
            -1.0
        } else {
            0.0
        }
    };
    let mut grad_a = vec![[T::zero(); 2]; a.len()];
    let mut grad_b = vec![[T::zero(); 2]; b.len()];
    let mut value = 0.0;
    let (wa, wb) = (1.0 / a.len() as f64, 1.0 / b.len() as f64);
    for (i, (j, d)) in nearest(a, b).into_iter().enumerate() {
        value += wa * d;
        for c in 0..2 {
            let s = wa * sign(a[i][c].to64() - b[j][c].to64());
            grad_a[i][c] += T::of(s);
            grad_b[j][c] -= T::of(s);
        }
    }
    for (j, (i, d)) in nearest(b, a).into_iter().enumerate() {
        value += wb * d;
        for c in 0..2 {
            let s = wb * sign(b[j][c].to64() - a[i][c].to64());
            grad_b[j][c] += T::of(s);
            grad_a[i][c] -= T::of(s);
        }
    }
    Ok((T::of(value), grad_a, grad_b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| rng.random_range(0.0..1.0)).collect()
    }

    #[test]
    fn l1_l2_values_and_gradients() {
        let (pred, target, mask) = (random(24, 1), random(24, 2), random(8, 3));
        for f in [l1::<f64>, l2::<f64>] {
            for m in [None, Some(mask.as_slice())] {
                let (_, g) = f(&pred, &target, 3, m).unwrap();
                let num = numeric_gradient(&mut |x| f(x, &target, 3, m).unwrap().0, &pred, 1e-6);
                assert!(max_relative_error(&g, &num) < 1e-8);
            }
        }
        // Known values: a masked-out pixel does not count.
        let (v, _) = l1(&[1.0, 5.0], &[0.0, 0.0], 1, Some(&[1.0, 0.0])).unwrap();
        assert_eq!(v, 1.0);
        let (v, _) = l2(&[1.0, 3.0], &[0.0, 0.0], 1, None).unwrap();
        assert_eq!(v, 5.0);
        assert!(l1(&[1.0], &[0.0], 1, Some(&[0.0])).is_err());
        assert!(l2(&[1.0, 2.0], &[0.0], 1, None).is_err());
        assert!(l2(&[f64::NAN], &[0.0], 1, None).is_err());
    }

    #[test]
    fn soft_iou_value_and_gradient() {
        let (v, _): (f64, _) = soft_iou(&[1.0, 1.0, 0.0, 0.0], &[0.0, 1.0, 1.0, 0.0]).unwrap();
        assert!((v - (1.0 - 1.0 / 3.0)).abs() < 1e-15);
        let (pred, target) = (random(30, 4), random(30, 5));
        let (_, g) = soft_iou(&pred, &target).unwrap();
        let num = numeric_gradient(&mut |x| soft_iou(x, &target).unwrap().0, &pred, 1e-6);
        assert!(max_relative_error(&g, &num) < 1e-8);
        assert!(soft_iou(&[0.0, 0.0], &[0.0, 0.0]).is_err());
    }

    #[test]
    fn chamfer_value_and_gradient() {
        // A = {(0,0)}, B = {(1,2), (3,0)}: A->B min is 3 (both); B->A is
        // (3 + 3) / 2.
        let (v, _, _) = chamfer_l1_2d(&[[0.0, 0.0]], &[[1.0, 2.0], [3.0, 0.0]]).unwrap();
        assert_eq!(v, 6.0);
        let xa = random(20, 6);
        let xb = random(14, 7);
        let pts = |x: &[f64]| x.chunks(2).map(|c| [c[0], c[1]]).collect::<Vec<_>>();
        let (_, ga, gb) = chamfer_l1_2d(&pts(&xa), &pts(&xb)).unwrap();
        let na = numeric_gradient(
            &mut |x| chamfer_l1_2d(&pts(x), &pts(&xb)).unwrap().0,
            &xa,
            1e-7,
        );
        let nb = numeric_gradient(
            &mut |x| chamfer_l1_2d(&pts(&xa), &pts(x)).unwrap().0,
            &xb,
            1e-7,
        );
        let flat = |g: Vec<[f64; 2]>| g.into_iter().flatten().collect::<Vec<_>>();
        assert!(max_relative_error(&flat(ga), &na) < 1e-6);
        assert!(max_relative_error(&flat(gb), &nb) < 1e-6);
        assert!(chamfer_l1_2d::<f64>(&[], &[[0.0, 0.0]]).is_err());
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let big: Vec<[f64; 2]> = (0..500).map(|_| [rng.random(), rng.random()]).collect();
        let run = |n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap()
                .install(|| chamfer_l1_2d(&big[..300], &big[300..]).unwrap())
        };
        assert_eq!(run(1), run(2));
    }
}
