//! A score provider whose answer is known in closed form, for testing the
//! SDS path (DESIGN.md section 5): it is the gradient of
//! `0.5 * ||frames - target||^2`, so optimising with it must reproduce the
//! target frames (and, when they were rendered from a known motion, that
//! motion).
//!
//! Contract: the provider holds one target clip per camera view. Call `k`
//! (counting from 0 over the provider's life) is answered against target
//! `k mod N`. The RfM pipeline calls once per view, in view order, every
//! step; with fixed cameras (`sds_resample_cameras = false`) and `N` equal
//! to `sds_views_per_step`, call `k` is therefore view `k mod N`. The prompt,
//! negative prompt, time and guidance scale are ignored (a quadratic has no
//! text condition or noise level). A clip of the wrong length or size is an
//! [`Error::Provider`], so a mismatched set-up fails instead of optimising
//! towards the wrong picture.

use std::sync::atomic::{AtomicUsize, Ordering};

use super::ScoreProvider;
use crate::error::{Error, Result};
use crate::image::Image;

/// `d/d frames 0.5 ||frames - targets[k mod N]||^2 = frames - target`
/// (RGB, `[frame][pixel][channel]`), times `scale`.
#[derive(Debug)]
pub struct QuadraticScore {
    targets: Vec<Vec<Image>>,
    scale: f32,
    calls: AtomicUsize,
}

impl QuadraticScore {
    /// One target clip per view; `scale` multiplies the gradient. Errors on
    /// no targets, an empty clip, or clips whose frames differ in size.
    pub fn new(targets: Vec<Vec<Image>>, scale: f32) -> Result<Self> {
        if targets.is_empty() || targets.iter().any(|c| c.is_empty()) {
            return Err(Error::input(
                "the quadratic score needs at least one non-empty target clip",
            ));
        }
        let (w, h) = (targets[0][0].width, targets[0][0].height);
        if targets
            .iter()
            .flatten()
            .any(|f| f.width != w || f.height != h)
        {
            return Err(Error::input(
                "every target frame of the quadratic score must have the same size",
            ));
        }
        if !scale.is_finite() {
            return Err(Error::input("the quadratic score's scale must be finite"));
        }
        Ok(Self {
            targets,
            scale,
            calls: AtomicUsize::new(0),
        })
    }

    /// How many times [`ScoreProvider::score`] was called.
    pub fn calls(&self) -> usize {
        self.calls.load(Ordering::SeqCst)
    }
}

impl ScoreProvider for QuadraticScore {
    fn name(&self) -> &str {
        "quadratic-test"
    }

    fn score(
        &self,
        frames: &[Image],
        _prompt: &str,
        _negative_prompt: &str,
        _t: f32,
        _guidance_scale: f32,
    ) -> Result<Vec<f32>> {
        let k = self.calls.fetch_add(1, Ordering::SeqCst);
        let target = &self.targets[k % self.targets.len()];
        if frames.len() != target.len() {
            return Err(Error::Provider(format!(
                "quadratic score: got {} frames, its target clip has {}",
                frames.len(),
                target.len()
            )));
        }
        let mut out = Vec::with_capacity(frames.len() * frames[0].data.len() * 3);
        for (f, (x, y)) in frames.iter().zip(target).enumerate() {
            if x.width != y.width || x.height != y.height {
                return Err(Error::Provider(format!(
                    "quadratic score: frame {f} is {}x{}, its target {}x{}",
                    x.width, x.height, y.width, y.height
                )));
            }
            for (a, b) in x.data.iter().zip(&y.data) {
                for c in 0..3 {
                    out.push(self.scale * (a[c] - b[c]));
                }
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradient_is_the_quadratics_and_cycles_over_views() {
        let a = Image::filled(2, 1, [0.2, 0.4, 0.6, 1.0]).unwrap();
        let b = Image::filled(2, 1, [0.5, 0.5, 0.5, 1.0]).unwrap();
        let q = QuadraticScore::new(vec![vec![a.clone()], vec![b.clone()]], 2.0).unwrap();
        let x = Image::filled(2, 1, [0.5, 0.5, 0.5, 1.0]).unwrap();
        // Central differences of 0.5 * scale * ||x - a||^2 on one value.
        let f = |v: f32| 0.5 * 2.0 * (v - 0.2f32).powi(2);
        let h = 1e-3;
        let numeric = (f(0.5 + h) - f(0.5 - h)) / (2.0 * h);
        let g0 = q
            .score(std::slice::from_ref(&x), "", "", 0.5, 100.0)
            .unwrap();
        assert!((g0[0] - numeric).abs() < 1e-3, "{} vs {numeric}", g0[0]);
        assert_eq!(g0.len(), 6);
        // The second call is answered against the second view's target.
        let g1 = q
            .score(std::slice::from_ref(&x), "", "", 0.5, 100.0)
            .unwrap();
        assert!(g1.iter().all(|&v| v == 0.0));
        assert_eq!(q.calls(), 2);
        // A wrong clip length is a provider error.
        assert!(matches!(
            q.score(&[x.clone(), x], "", "", 0.5, 100.0),
            Err(Error::Provider(_))
        ));
    }
}
