//! Bilinear texture lookup with backward to the texture and to the UVs.
//!
//! UVs follow Blender: `u` to the right, `v` up, `(0, 0)` the bottom-left
//! corner of the image. Texture rows are stored top row first (like every
//! image here), so `v = 1` is row 0. Texel `(i, j)`'s centre is at
//! `u = (i + 0.5) / W`, `v = 1 - (j + 0.5) / H`; lookups clamp to the edge.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::real::Real;

/// A row-major `width x height x channels` texture.
#[derive(Debug, Clone, PartialEq)]
pub struct Texture<T> {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data: Vec<T>,
}

impl<T: Real> Texture<T> {
    /// Validates sizes and values.
    pub fn new(width: usize, height: usize, channels: usize, data: Vec<T>) -> Result<Self> {
        if width == 0 || height == 0 || channels == 0 {
            return Err(Error::input(format!(
                "texture is {width}x{height}x{channels}; every size must be at least 1"
            )));
        }
        if data.len() != width * height * channels {
            return Err(Error::input(format!(
                "texture data has {} values; {width}x{height}x{channels} needs {}",
                data.len(),
                width * height * channels
            )));
        }
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(Error::input(format!(
                "texture value {i} is NaN or infinite"
            )));
        }
        Ok(Self {
            width,
            height,
            channels,
            data,
        })
    }
}

/// The four texels and weights of a lookup, plus d(x, y)/d(u, v) factors.
struct Taps<T> {
    idx: [usize; 4],
    fx: T,
    fy: T,
}

#[inline(always)]
fn taps<T: Real>(tex: &Texture<T>, uv: [T; 2]) -> Taps<T> {
    let half = T::of(0.5);
    let x = uv[0] * T::of(tex.width as f64) - half;
    let y = (T::one() - uv[1]) * T::of(tex.height as f64) - half;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let clamp = |v: T, n: usize| v.to64().clamp(0.0, n as f64 - 1.0) as usize;
    let (xa, xb) = (clamp(x0, tex.width), clamp(x0 + T::one(), tex.width));
    let (ya, yb) = (clamp(y0, tex.height), clamp(y0 + T::one(), tex.height));
    let w = tex.width;
    Taps {
        idx: [ya * w + xa, ya * w + xb, yb * w + xa, yb * w + xb],
        fx,
        fy,
    }
}

fn check_uv<T: Real>(uv: &[[T; 2]]) -> Result<()> {
    if let Some(i) = uv.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
        return Err(Error::input(format!("uv {i} is NaN or infinite")));
    }
    Ok(())
}

/// Samples `tex` bilinearly at each UV; returns `uv.len() * channels` values.
pub fn sample_bilinear<T: Real>(tex: &Texture<T>, uv: &[[T; 2]]) -> Result<Vec<T>> {
    check_uv(uv)?;
    let ch = tex.channels;
    let mut out = vec![T::zero(); uv.len() * ch];
    out.par_chunks_mut(ch)
        .zip(uv.par_iter())
        .with_min_len(256)
        .for_each(|(o, &p)| {
            let t = taps(tex, p);
            let w = [
                (T::one() - t.fx) * (T::one() - t.fy),
                t.fx * (T::one() - t.fy),
                (T::one() - t.fx) * t.fy,
                t.fx * t.fy,
            ];
            for (c, v) in o.iter_mut().enumerate() {
                *v = (0..4).fold(T::zero(), |s, i| s + w[i] * tex.data[t.idx[i] * ch + c]);
            }
        });
    Ok(out)
}

/// Backward of [`sample_bilinear`]: `(d_texture, d_uv)`. The texture
/// gradient is accumulated in sample order (deterministic).
pub fn sample_bilinear_backward<T: Real>(
    tex: &Texture<T>,
    uv: &[[T; 2]],
    d_out: &[T],
) -> Result<(Vec<T>, Vec<[T; 2]>)> {
    check_uv(uv)?;
    let ch = tex.channels;
    if d_out.len() != uv.len() * ch {
        return Err(Error::input(format!(
            "sample gradient has {} values; expected {} samples x {ch} channels",
            d_out.len(),
            uv.len()
        )));
    }
    let (sw, sh) = (T::of(tex.width as f64), T::of(tex.height as f64));
    let d_uv: Vec<[T; 2]> = uv
        .par_iter()
        .zip(d_out.par_chunks(ch))
        .with_min_len(256)
        .map(|(&p, g)| {
            let t = taps(tex, p);
            let (mut dx, mut dy) = (T::zero(), T::zero());
            for (c, &gc) in g.iter().enumerate() {
                let v = t.idx.map(|i| tex.data[i * ch + c]);
                dx += gc * ((T::one() - t.fy) * (v[1] - v[0]) + t.fy * (v[3] - v[2]));
                dy += gc * ((T::one() - t.fx) * (v[2] - v[0]) + t.fx * (v[3] - v[1]));
            }
            // x = u W - 1/2, y = (1 - v) H - 1/2.
            [dx * sw, -dy * sh]
        })
        .collect();
    let mut d_tex = vec![T::zero(); tex.data.len()];
    for (&p, g) in uv.iter().zip(d_out.chunks(ch)) {
        let t = taps(tex, p);
        let w = [
            (T::one() - t.fx) * (T::one() - t.fy),
            t.fx * (T::one() - t.fy),
            (T::one() - t.fx) * t.fy,
            t.fx * t.fy,
        ];
        for i in 0..4 {
            for (c, &gc) in g.iter().enumerate() {
                d_tex[t.idx[i] * ch + c] += w[i] * gc;
            }
        }
    }
    Ok((d_tex, d_uv))
}

#[cfg(test)]
mod tests {
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn texel_centres_reproduce_texels() {
        let tex = Texture::new(3, 2, 1, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
        // Texel (2, 0) (top row, right) at u = 2.5/3, v = 1 - 0.5/2.
        let s = sample_bilinear(
            &tex,
            &[
                [2.5 / 3.0, 0.75],
                [0.5 / 3.0, 0.25],
                [0.5, 0.5],
                [-1.0, 2.0],
            ],
        )
        .unwrap();
        assert!((s[0] - 3.0f64).abs() < 1e-12 && (s[1] - 4.0f64).abs() < 1e-12);
        assert!((s[2] - 3.5f64).abs() < 1e-12, "{}", s[2]);
        assert!(
            (s[3] - 1.0f64).abs() < 1e-12,
            "clamped to the top-left texel"
        );
    }

    #[test]
    fn backward_matches_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (w, h, ch) = (5, 4, 2);
        let data: Vec<f64> = (0..w * h * ch)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let tex = Texture::new(w, h, ch, data.clone()).unwrap();
        let uv: Vec<[f64; 2]> = (0..12)
            .map(|_| [rng.random_range(-0.1..1.1), rng.random_range(-0.1..1.1)])
            .collect();
        let g: Vec<f64> = (0..12 * ch).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (d_tex, d_uv) = sample_bilinear_backward(&tex, &uv, &g).unwrap();
        let loss = |t: &Texture<f64>, u: &[[f64; 2]]| -> f64 {
            sample_bilinear(t, u)
                .unwrap()
                .iter()
                .zip(&g)
                .map(|(a, b)| a * b)
                .sum()
        };
        let num_t = numeric_gradient(
            &mut |d| loss(&Texture::new(w, h, ch, d.to_vec()).unwrap(), &uv),
            &data,
            1e-6,
        );
        assert!(max_relative_error(&d_tex, &num_t) < 1e-8);
        let flat: Vec<f64> = uv.iter().flatten().copied().collect();
        let num_u = numeric_gradient(
            &mut |x| loss(&tex, &x.chunks(2).map(|c| [c[0], c[1]]).collect::<Vec<_>>()),
            &flat,
            1e-7,
        );
        let an: Vec<f64> = d_uv.iter().flatten().copied().collect();
        assert!(max_relative_error(&an, &num_u) < 1e-5);
    }
}
