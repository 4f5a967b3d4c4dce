//! Attribute interpolation over rasterised triangles (vertex colours,
//! normals, UVs, depth): `out[p] = sum_k b_k(p) attr[tri(p)[k]]`, with a
//! backward to the attributes and to the barycentrics (which
//! [`super::raster::rasterize_backward`] carries on to vertex positions).

use rayon::prelude::*;

use super::raster::{Raster, NO_TRIANGLE};
use crate::error::{Error, Result};
use crate::real::Real;

fn check<T: Real>(
    raster: &Raster<T>,
    triangles: &[[u32; 3]],
    attrs: &[T],
    channels: usize,
) -> Result<usize> {
    if channels == 0 {
        return Err(Error::input(
            "attribute channel count is 0; give at least one channel",
        ));
    }
    if attrs.len() % channels != 0 {
        return Err(Error::input(format!(
            "attribute array has {} values, not a multiple of its {channels} channels",
            attrs.len()
        )));
    }
    let n_vert = attrs.len() / channels;
    if let Some(t) = triangles
        .iter()
        .position(|tri| tri.iter().any(|&v| v as usize >= n_vert))
    {
        return Err(Error::input(format!(
            "triangle {t} refers to vertex {:?}, but attributes exist for only {n_vert} vertices",
            triangles[t]
        )));
    }
    if let Some(p) = raster
        .triangle
        .iter()
        .position(|&t| t != NO_TRIANGLE && t as usize >= triangles.len())
    {
        return Err(Error::input(format!(
            "raster pixel {p} names a triangle the mesh does not have; rasterise this mesh again"
        )));
    }
    if let Some(i) = attrs.iter().position(|a| !a.is_finite()) {
        return Err(Error::input(format!(
            "attribute value {i} (vertex {}) is NaN or infinite",
            i / channels
        )));
    }
    Ok(n_vert)
}

/// Interpolates per-vertex attributes (`channels` values per vertex) into a
/// `width * height * channels` image; pixels without a triangle get 0.
pub fn interpolate<T: Real>(
    raster: &Raster<T>,
    triangles: &[[u32; 3]],
    attrs: &[T],
    channels: usize,
) -> Result<Vec<T>> {
    check(raster, triangles, attrs, channels)?;
    let mut out = vec![T::zero(); raster.triangle.len() * channels];
    out.par_chunks_mut(channels * raster.width.max(1))
        .enumerate()
        .for_each(|(iy, row)| {
            for (ix, px) in row.chunks_mut(channels).enumerate() {
                let k = iy * raster.width + ix;
                let t = raster.triangle[k];
                if t == NO_TRIANGLE {
                    continue;
                }
                let b = raster.bary[k];
                let tri = triangles[t as usize];
                for (c, o) in px.iter_mut().enumerate() {
                    *o = b[0] * attrs[tri[0] as usize * channels + c]
                        + b[1] * attrs[tri[1] as usize * channels + c]
                        + b[2] * attrs[tri[2] as usize * channels + c];
                }
            }
        });
    Ok(out)
}

/// Backward of [`interpolate`]: returns `(d_attrs, d_bary)`. `d_attrs` is
/// accumulated in row-major pixel order (deterministic); `d_bary[p][k] =
/// sum_c d_out[p][c] attr[tri(p)[k]][c]`, zero where no triangle.
pub fn interpolate_backward<T: Real>(
    raster: &Raster<T>,
    triangles: &[[u32; 3]],
    attrs: &[T],
    channels: usize,
    d_out: &[T],
) -> Result<(Vec<T>, Vec<[T; 3]>)> {
    check(raster, triangles, attrs, channels)?;
    if d_out.len() != raster.triangle.len() * channels {
        return Err(Error::input(format!(
            "output gradient has {} values; expected {} pixels x {channels} channels",
            d_out.len(),
            raster.triangle.len()
        )));
    }
    let mut d_bary = vec![[T::zero(); 3]; raster.triangle.len()];
    d_bary
        .par_chunks_mut(raster.width.max(1))
        .enumerate()
        .for_each(|(iy, row)| {
            for (ix, db) in row.iter_mut().enumerate() {
                let k = iy * raster.width + ix;
                let t = raster.triangle[k];
                if t == NO_TRIANGLE {
                    continue;
                }
                let tri = triangles[t as usize];
                let g = &d_out[k * channels..(k + 1) * channels];
                for (j, out) in db.iter_mut().enumerate() {
                    let a = &attrs[tri[j] as usize * channels..(tri[j] as usize + 1) * channels];
                    *out = g.iter().zip(a).fold(T::zero(), |s, (&x, &y)| s + x * y);
                }
            }
        });
    let mut d_attrs = vec![T::zero(); attrs.len()];
    for (k, &t) in raster.triangle.iter().enumerate() {
        if t == NO_TRIANGLE {
            continue;
        }
        let b = raster.bary[k];
        let g = &d_out[k * channels..(k + 1) * channels];
        for (j, &v) in triangles[t as usize].iter().enumerate() {
            let dst = &mut d_attrs[v as usize * channels..(v as usize + 1) * channels];
            for (d, &x) in dst.iter_mut().zip(g) {
                *d += b[j] * x;
            }
        }
    }
    Ok((d_attrs, d_bary))
}

#[cfg(test)]
mod tests {
    use super::super::raster::{rasterize, rasterize_backward, tests::random_soup};
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn gradients_to_attributes_and_positions_match_central_differences() {
        let (w, h, ch) = (18, 15, 2);
        for persp in [true, false] {
            let (screen, tris) = random_soup(5, w, h, 21, persp);
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let attrs: Vec<f64> = (0..screen.xyz.len() * ch)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let weights: Vec<f64> = (0..w * h * ch)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let r = rasterize(&screen, &tris).unwrap();
            let (d_attr, d_bary) = interpolate_backward(&r, &tris, &attrs, ch, &weights).unwrap();
            let d_screen = rasterize_backward(&r, &screen, &tris, &d_bary).unwrap();
            let loss = |s: &super::super::raster::ScreenVertices<f64>, a: &[f64]| {
                let r2 = rasterize(s, &tris).unwrap();
                // Probes must not change which triangle covers a pixel.
                assert_eq!(r2.triangle, r.triangle);
                let img = interpolate(&r2, &tris, a, ch).unwrap();
                img.iter().zip(&weights).map(|(x, y)| x * y).sum::<f64>()
            };
            let num_a = numeric_gradient(&mut |a| loss(&screen, a), &attrs, 1e-6);
            assert!(max_relative_error(&d_attr, &num_a) < 1e-7);
            let x0: Vec<f64> = screen.xyz.iter().flatten().copied().collect();
            let num_x = numeric_gradient(
                &mut |x| {
                    let mut s = screen.clone();
                    for (i, v) in s.xyz.iter_mut().enumerate() {
                        *v = [x[3 * i], x[3 * i + 1], x[3 * i + 2]];
                    }
                    loss(&s, &attrs)
                },
                &x0,
                1e-7,
            );
            let flat: Vec<f64> = d_screen.iter().flatten().copied().collect();
            let err = max_relative_error(&flat, &num_x);
            assert!(err < 1e-5, "perspective {persp}: {err}");
        }
    }

    #[test]
    fn rejects_mismatched_attributes() {
        let (screen, tris) = random_soup(2, 8, 8, 1, false);
        let r = rasterize(&screen, &tris).unwrap();
        assert!(interpolate(&r, &tris, &[0.0; 5], 2).is_err());
        assert!(interpolate(&r, &tris, &[0.0; 6], 2)
            .unwrap_err()
            .to_string()
            .contains("triangle"));
        assert!(interpolate(&r, &tris, &[0.0; 6], 0).is_err());
    }
}
