//! The per-frame source-target alignment (A.3's root SE(3) per frame) as a
//! smooth function of time.
//!
//! Free per frame, as A.3 writes it, the alignment is a second root: with
//! only a few frames rendered per step it absorbs each frame's residual and
//! shakes (bench/RESULTS.md, "Motion transfer quality"). Here it may instead
//! be piecewise linear in time over `K` evenly spaced knots:
//!
//! ```text
//! a_t = a⁰_t + Σ_k φ_k(t) c_k,
//! ```
//!
//! with `φ_k` the hat functions on the knots (a partition of unity), so the
//! per-frame values and their gradients map linearly both ways: the
//! coefficients' gradient is `∂L/∂c_k = Σ_t φ_k(t) ∂L/∂a_t`. The pipeline
//! starts the coefficients at the least-squares fit ([`AlignmentBasis::fit`])
//! of the masks' per-frame placement, with `a⁰ = 0`.

use crate::error::{Error, Result};

/// Hat functions of `knots` evenly spaced knots over frames `0..frames`.
#[derive(Debug, Clone, PartialEq)]
pub struct AlignmentBasis {
    frames: usize,
    knots: usize,
}

impl AlignmentBasis {
    /// Errors: fewer than 2 knots or no frames.
    pub fn new(frames: usize, knots: usize) -> Result<Self> {
        if knots < 2 || frames == 0 {
            return Err(Error::input(format!(
                "a smooth alignment needs at least 2 knots and 1 frame (got {knots} knots, {frames} frames)"
            )));
        }
        Ok(Self { frames, knots })
    }

    /// The knots.
    pub fn knots(&self) -> usize {
        self.knots
    }

    /// The two knots around frame `t` and their weights (summing to one).
    fn hats(&self, t: usize) -> [(usize, f64); 2] {
        if self.frames < 2 {
            return [(0, 1.0), (1, 0.0)];
        }
        let x = t as f64 * (self.knots - 1) as f64 / (self.frames - 1) as f64;
        let k = (x.floor() as usize).min(self.knots - 2);
        let w = x - k as f64;
        [(k, 1.0 - w), (k + 1, w)]
    }

    /// Per-frame values `a_t = start_t + Σ_k φ_k(t) c_k` for `dims` values
    /// per frame (`start`: frames x dims, `coef`: knots x dims).
    pub fn expand(&self, start: &[f64], coef: &[f64], dims: usize) -> Vec<f64> {
        let mut out = start.to_vec();
        for t in 0..self.frames {
            for (k, w) in self.hats(t) {
                for d in 0..dims {
                    out[t * dims + d] += w * coef[k * dims + d];
                }
            }
        }
        out
    }

    /// The coefficients whose expansion is nearest to `per_frame` (least
    /// squares: `(BᵀB) c = Bᵀ a`, a small banded system solved densely).
    pub fn fit(&self, per_frame: &[f64], dims: usize) -> Vec<f64> {
        let k = self.knots;
        let mut normal = vec![0.0; k * k];
        for t in 0..self.frames {
            let h = self.hats(t);
            for (i, wi) in h {
                for (j, wj) in h {
                    normal[i * k + j] += wi * wj;
                }
            }
        }
        // A knot no frame reaches (more knots than frames) stays at zero.
        for i in 0..k {
            normal[i * k + i] += 1e-9;
        }
        let rhs = self.project(per_frame, dims);
        let mut out = vec![0.0; k * dims];
        for d in 0..dims {
            let b: Vec<f64> = (0..k).map(|i| rhs[i * dims + d]).collect();
            let x = solve_spd(&normal, &b, k);
            for i in 0..k {
                out[i * dims + d] = x[i];
            }
        }
        out
    }

    /// The coefficients' gradient from the per-frame one (the transpose of
    /// [`AlignmentBasis::expand`]'s linear part).
    pub fn project(&self, per_frame: &[f64], dims: usize) -> Vec<f64> {
        let mut out = vec![0.0; self.knots * dims];
        for t in 0..self.frames {
            for (k, w) in self.hats(t) {
                for d in 0..dims {
                    out[k * dims + d] += w * per_frame[t * dims + d];
                }
            }
        }
        out
    }
}

/// `A x = b` for a small symmetric positive definite `A` (n x n, row
/// major), by Cholesky.
fn solve_spd(a: &[f64], b: &[f64], n: usize) -> Vec<f64> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum();
            l[i * n + j] = if i == j {
                (a[i * n + i] - s).max(1e-300).sqrt()
            } else {
                (a[i * n + j] - s) / l[j * n + j]
            };
        }
    }
    let mut y = vec![0.0; n];
    for i in 0..n {
        let s: f64 = (0..i).map(|k| l[i * n + k] * y[k]).sum();
        y[i] = (b[i] - s) / l[i * n + i];
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        let s: f64 = (i + 1..n).map(|k| l[k * n + i] * x[k]).sum();
        x[i] = (y[i] - s) / l[i * n + i];
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hats_interpolate_the_knots_and_sum_to_one() {
        let b = AlignmentBasis::new(9, 3).unwrap();
        let coef = [0.0, 10.0, 20.0];
        let a = b.expand(&[0.0; 9], &coef, 1);
        // Knots at frames 0, 4 and 8: linear in between.
        for (t, v) in a.iter().enumerate() {
            assert!((v - 2.5 * t as f64).abs() < 1e-12, "{a:?}");
        }
        let ones = b.expand(&[1.0; 9], &[1.0; 3], 1);
        assert!(ones.iter().all(|&v| (v - 2.0).abs() < 1e-12));
    }

    /// `project` is the transpose of `expand`: <expand(c), g> = <c, project(g)>.
    #[test]
    fn project_is_the_adjoint_of_expand() {
        let b = AlignmentBasis::new(7, 4).unwrap();
        let dims = 3;
        let coef: Vec<f64> = (0..12).map(|i| (i as f64 * 0.7).sin()).collect();
        let g: Vec<f64> = (0..21).map(|i| (i as f64 * 1.3).cos()).collect();
        let a = b.expand(&[0.0; 21], &coef, dims);
        let lhs: f64 = a.iter().zip(&g).map(|(x, y)| x * y).sum();
        let pg = b.project(&g, dims);
        let rhs: f64 = coef.iter().zip(&pg).map(|(x, y)| x * y).sum();
        assert!((lhs - rhs).abs() < 1e-12, "{lhs} vs {rhs}");
    }

    /// A path the basis can express is fitted exactly; a shaking one is
    /// smoothed to its trend.
    #[test]
    fn fit_recovers_a_piecewise_linear_path_and_smooths_a_shaking_one() {
        let b = AlignmentBasis::new(13, 4).unwrap();
        let coef: Vec<f64> = (0..8).map(|i| (i as f64).powi(2) * 0.1).collect();
        let path = b.expand(&[0.0; 26], &coef, 2);
        let back = b.fit(&path, 2);
        for (x, y) in coef.iter().zip(&back) {
            assert!((x - y).abs() < 1e-6, "{coef:?} vs {back:?}");
        }
        let shaking: Vec<f64> = (0..13)
            .map(|t| t as f64 + if t % 2 == 0 { 0.5 } else { -0.5 })
            .collect();
        let smooth = b.expand(&[0.0; 13], &b.fit(&shaking, 1), 1);
        let step = |a: &[f64]| a.windows(2).map(|w| (w[1] - w[0] - 1.0).abs()).sum::<f64>();
        assert!(step(&smooth) < 0.1 * step(&shaking), "{smooth:?}");
    }

    #[test]
    fn the_default_puts_a_knot_every_four_frames() {
        use crate::pipeline::transfer_motion::config::Config;
        let c = Config::default();
        assert_eq!(c.alignment_knots(12), Some(4));
        assert_eq!(c.alignment_knots(32), Some(9));
        assert_eq!(c.alignment_knots(2), Some(2));
        assert_eq!(c.alignment_knots(1), Some(2));
        let free = Config {
            alignment_frames_per_knot: 0,
            ..c
        };
        assert_eq!(free.alignment_knots(12), None);
    }

    #[test]
    fn too_few_knots_are_refused() {
        assert!(AlignmentBasis::new(10, 1).is_err());
        assert!(AlignmentBasis::new(0, 3).is_err());
        // One frame: the first knot alone.
        let b = AlignmentBasis::new(1, 2).unwrap();
        assert_eq!(b.expand(&[1.0], &[2.0, 5.0], 1), vec![3.0]);
    }
}
