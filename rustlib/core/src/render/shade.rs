//! Shading helpers: RfM's normal-grey colours (supplement Eq. S1) and depth
//! as an interpolable attribute.

use super::raster::ScreenVertices;
use crate::error::{Error, Result};
use crate::real::Real;

/// RfM supplement Eq. S1 for one normal: `s = (nx + ny + nz) / 3`, grey
/// `c = 0.5 s + 0.5`. For a unit normal `c` lies in
/// `[0.5 - sqrt(3)/6, 0.5 + sqrt(3)/6]`. The one place the equation is
/// written: the rendered grey ([`normal_grey`]) and the round-trip
/// fixture's colour attribute both call it.
pub fn eq_s1_grey<T: Real>(n: [T; 3]) -> T {
    let half = T::of(0.5);
    half * (n[0] + n[1] + n[2]) * T::of(1.0 / 3.0) + half
}

/// RfM supplement Eq. S1 ([`eq_s1_grey`]) for every normal, as the grey
/// colour `c (1, 1, 1)`: 3 values per normal. Normals are used as given
/// (the paper's are unit length).
pub fn normal_grey<T: Real>(normals: &[[T; 3]]) -> Result<Vec<T>> {
    if let Some(i) = normals
        .iter()
        .position(|n| n.iter().any(|c| !c.is_finite()))
    {
        return Err(Error::input(format!("normal {i} is NaN or infinite")));
    }
    Ok(normals
        .iter()
        .flat_map(|&n| {
            let c = eq_s1_grey(n);
            [c, c, c]
        })
        .collect())
}

/// Backward of [`normal_grey`]: `d n_j = sum_c d c_c / 6` for each axis `j`.
pub fn normal_grey_backward<T: Real>(d_colour: &[T]) -> Result<Vec<[T; 3]>> {
    if d_colour.len() % 3 != 0 {
        return Err(Error::input(format!(
            "colour gradient has {} values, not 3 per normal",
            d_colour.len()
        )));
    }
    let sixth = T::of(1.0 / 6.0);
    Ok(d_colour
        .chunks(3)
        .map(|g| {
            let d = (g[0] + g[1] + g[2]) * sixth;
            [d, d, d]
        })
        .collect())
}

/// View depth per vertex as a one-channel attribute: interpolating it with
/// [`super::interp::interpolate`] gives the differentiable depth map (equal
/// to [`super::raster::Raster::depth`] on covered pixels), and its attribute
/// gradient is the gradient of the screen vertices' third coordinate (see
/// [`depth_attribute_backward`]).
pub fn depth_attribute<T: Real>(screen: &ScreenVertices<T>) -> Vec<T> {
    screen.xyz.iter().map(|v| v[2]).collect()
}

/// Adds the gradient of [`depth_attribute`]'s output into `d_screen`.
pub fn depth_attribute_backward<T: Real>(d_depth: &[T], d_screen: &mut [[T; 3]]) -> Result<()> {
    if d_depth.len() != d_screen.len() {
        return Err(Error::input(format!(
            "depth gradient has {} vertices, screen gradient {}",
            d_depth.len(),
            d_screen.len()
        )));
    }
    for (d, g) in d_screen.iter_mut().zip(d_depth) {
        d[2] += *g;
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::needless_range_loop, clippy::type_complexity)]
mod tests {
    use super::super::interp::{interpolate, interpolate_backward};
    use super::super::raster::{rasterize, rasterize_backward, tests::random_soup};
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};

    #[test]
    fn normal_grey_follows_eq_s1() {
        let s3 = 1.0 / 3f64.sqrt();
        let c = normal_grey(&[[0.0, 0.0, 1.0], [s3, s3, s3], [-s3, -s3, -s3]]).unwrap();
        assert!((c[0] - (0.5 / 3.0 + 0.5)).abs() < 1e-15);
        assert!((c[3] - (0.5 * 3f64.sqrt() / 3.0 + 0.5)).abs() < 1e-15);
        assert!((c[6] - (0.5 - 0.5 * 3f64.sqrt() / 3.0)).abs() < 1e-15);
        assert_eq!(c[6], c[8]);
        let n = [0.3, -0.2, 0.9, 0.1, 0.5, -0.4];
        let w = [0.7, -1.0, 0.2, 0.4, 0.3, -0.6];
        let f = |x: &[f64]| -> f64 {
            let c = normal_grey(&[[x[0], x[1], x[2]], [x[3], x[4], x[5]]]).unwrap();
            c.iter().zip(&w).map(|(a, b)| a * b).sum()
        };
        let g: Vec<f64> = normal_grey_backward(&w)
            .unwrap()
            .into_iter()
            .flatten()
            .collect();
        assert!(max_relative_error(&g, &numeric_gradient(&mut |x| f(x), &n, 1e-6)) < 1e-9);
    }

    #[test]
    fn depth_map_matches_raster_depth_and_has_exact_gradient() {
        let (screen, tris) = random_soup(6, 16, 14, 4, true);
        let r = rasterize(&screen, &tris).unwrap();
        let z = depth_attribute(&screen);
        let d = interpolate(&r, &tris, &z, 1).unwrap();
        for k in 0..d.len() {
            if r.triangle[k] != super::super::raster::NO_TRIANGLE {
                assert!((d[k] - r.depth[k]).abs() < 1e-12);
            }
        }
        let w: Vec<f64> = (0..d.len()).map(|k| ((k * 7) % 5) as f64 - 2.0).collect();
        let (d_attr, d_bary) = interpolate_backward(&r, &tris, &z, 1, &w).unwrap();
        let mut d_screen = rasterize_backward(&r, &screen, &tris, &d_bary).unwrap();
        depth_attribute_backward(&d_attr, &mut d_screen).unwrap();
        let x0: Vec<f64> = screen.xyz.iter().flatten().copied().collect();
        let num = numeric_gradient(
            &mut |x| {
                let mut s = screen.clone();
                for (i, v) in s.xyz.iter_mut().enumerate() {
                    *v = [x[3 * i], x[3 * i + 1], x[3 * i + 2]];
                }
                let r2 = rasterize(&s, &tris).unwrap();
                let d2 = interpolate(&r2, &tris, &depth_attribute(&s), 1).unwrap();
                d2.iter().zip(&w).map(|(a, b)| a * b).sum()
            },
            &x0,
            1e-7,
        );
        let flat: Vec<f64> = d_screen.iter().flatten().copied().collect();
        assert!(max_relative_error(&flat, &num) < 1e-5);
    }
}
