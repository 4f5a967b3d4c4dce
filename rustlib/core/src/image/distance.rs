//! Exact Euclidean distance transform of a [`Mask`]: for every pixel, the
//! distance to the nearest set pixel and which pixel that is (the feature
//! transform, used to extend decals into the background by nearest-neighbour
//! filling, paper 003 Sec. 6.2). Felzenszwalb and Huttenlocher, "Distance
//! Transforms of Sampled Functions" (Theory of Computing 8, 2012): the
//! squared distance is separable, `D(x, y) = min_x' ((x - x')^2 + min_y'
//! ((y - y')^2 + f(x', y')))` with `f = 0` on set pixels and infinite
//! elsewhere, and each 1D minimisation is the lower envelope of parabolas,
//! computed in linear time. Columns and then rows run in parallel; each line
//! is independent, so results do not depend on threads.

use rayon::prelude::*;

use super::Mask;

/// Distances and nearest set pixels, row-major like the mask.
#[derive(Debug, Clone, PartialEq)]
pub struct DistanceMap {
    pub width: usize,
    pub height: usize,
    /// Euclidean distance in pixels to the nearest set pixel (0 on set
    /// pixels; `f32::INFINITY` everywhere when the mask has no set pixel).
    pub distance: Vec<f32>,
    /// Linear index `x + width * y` of a nearest set pixel (`u32::MAX` when
    /// there is none). Ties go to whichever the envelope keeps.
    pub nearest: Vec<u32>,
}

/// 1D lower envelope: for every q, `min_p (q - p)^2 + f[p]` and its argmin,
/// over the p with finite `f[p]` (Felzenszwalb-Huttenlocher, Algorithm 1).
/// `v` and `z` are scratch buffers reused across lines.
fn envelope(f: &[f64], out: &mut [f64], arg: &mut [u32], v: &mut Vec<usize>, z: &mut Vec<f64>) {
    v.clear();
    z.clear();
    for (q, &fq) in f.iter().enumerate() {
        if !fq.is_finite() {
            continue;
        }
        let qf = q as f64;
        loop {
            match v.last() {
                None => {
                    v.push(q);
                    z.push(f64::NEG_INFINITY);
                    break;
                }
                Some(&p) => {
                    let pf = p as f64;
                    let s = ((fq + qf * qf) - (f[p] + pf * pf)) / (2.0 * qf - 2.0 * pf);
                    if s <= z[z.len() - 1] {
                        v.pop();
                        z.pop();
                    } else {
                        v.push(q);
                        z.push(s);
                        break;
                    }
                }
            }
        }
    }
    if v.is_empty() {
        out.fill(f64::INFINITY);
        arg.fill(u32::MAX);
        return;
    }
    let mut k = 0;
    for q in 0..f.len() {
        let qf = q as f64;
        while k + 1 < v.len() && z[k + 1] < qf {
            k += 1;
        }
        let p = v[k];
        out[q] = (qf - p as f64).powi(2) + f[p];
        arg[q] = p as u32;
    }
}

/// Exact Euclidean distance transform of `mask` to its nearest set pixel
/// (see the module docs). Cost `O(width * height)`.
pub fn distance_transform(mask: &Mask) -> DistanceMap {
    let (w, h) = (mask.width, mask.height);
    // Column pass, stored column-major: col_d[x * h + y], col_arg = nearest y.
    let mut col_d = vec![0f64; w * h];
    let mut col_arg = vec![0u32; w * h];
    col_d
        .par_chunks_mut(h)
        .zip(col_arg.par_chunks_mut(h))
        .enumerate()
        .for_each_init(
            || (vec![0f64; h], Vec::new(), Vec::new()),
            |(f, v, z), (x, (d, a))| {
                for (y, fy) in f.iter_mut().enumerate() {
                    *fy = if mask.data[x + w * y] != 0 {
                        0.0
                    } else {
                        f64::INFINITY
                    };
                }
                envelope(f, d, a, v, z);
            },
        );
    let mut distance = vec![0f32; w * h];
    let mut nearest = vec![0u32; w * h];
    distance
        .par_chunks_mut(w)
        .zip(nearest.par_chunks_mut(w))
        .enumerate()
        .for_each_init(
            || {
                (
                    vec![0f64; w],
                    vec![0f64; w],
                    vec![0u32; w],
                    Vec::new(),
                    Vec::new(),
                )
            },
            |(f, d, a, v, z), (y, (dist_row, near_row))| {
                for (x, fx) in f.iter_mut().enumerate() {
                    *fx = col_d[x * h + y];
                }
                envelope(f, d, a, v, z);
                for x in 0..w {
                    if d[x].is_finite() {
                        let xs = a[x] as usize;
                        let ys = col_arg[xs * h + y] as usize;
                        dist_row[x] = d[x].sqrt() as f32;
                        near_row[x] = (xs + w * ys) as u32;
                    } else {
                        dist_row[x] = f32::INFINITY;
                        near_row[x] = u32::MAX;
                    }
                }
            },
        );
    DistanceMap {
        width: w,
        height: h,
        distance,
        nearest,
    }
}

/// Brute-force twin of [`distance_transform`]: every pixel against every
/// set pixel, `O((width * height)^2)`; first minimum in raster order.
pub fn distance_transform_reference(mask: &Mask) -> DistanceMap {
    let (w, h) = (mask.width, mask.height);
    let set: Vec<usize> = (0..w * h).filter(|&i| mask.data[i] != 0).collect();
    let mut distance = vec![f32::INFINITY; w * h];
    let mut nearest = vec![u32::MAX; w * h];
    for i in 0..w * h {
        let (x, y) = ((i % w) as i64, (i / w) as i64);
        let mut best = i64::MAX;
        for &s in &set {
            let (sx, sy) = ((s % w) as i64, (s / w) as i64);
            let d = (x - sx).pow(2) + (y - sy).pow(2);
            if d < best {
                best = d;
                nearest[i] = s as u32;
            }
        }
        if best != i64::MAX {
            distance[i] = (best as f64).sqrt() as f32;
        }
    }
    DistanceMap {
        width: w,
        height: h,
        distance,
        nearest,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn matches_brute_force_on_random_masks() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for &(w, h, p) in &[
            (17usize, 13usize, 0.05),
            (9, 21, 0.3),
            (30, 1, 0.1),
            (1, 12, 0.2),
            (25, 25, 0.002),
        ] {
            let m =
                Mask::new(w, h, (0..w * h).map(|_| rng.random_bool(p) as u8).collect()).unwrap();
            let fast = distance_transform(&m);
            let slow = distance_transform_reference(&m);
            assert_eq!(fast.distance, slow.distance, "{w}x{h}");
            for i in 0..w * h {
                if fast.nearest[i] == u32::MAX {
                    assert_eq!(slow.nearest[i], u32::MAX);
                    continue;
                }
                let s = fast.nearest[i] as usize;
                assert_eq!(m.data[s], 1);
                let d = (((i % w) as f64 - (s % w) as f64).powi(2)
                    + ((i / w) as f64 - (s / w) as f64).powi(2))
                .sqrt();
                assert_eq!(d as f32, fast.distance[i]);
            }
        }
    }

    #[test]
    fn single_point_and_empty_mask() {
        let mut m = Mask::empty(5, 4).unwrap();
        let e = distance_transform(&m);
        assert!(e.distance.iter().all(|d| d.is_infinite()));
        assert!(e.nearest.iter().all(|&n| n == u32::MAX));
        m.data[1 + 5 * 2] = 1;
        let d = distance_transform(&m);
        assert_eq!(d.distance[4], (13f32).sqrt());
        assert_eq!(d.distance[1 + 5 * 2], 0.0);
        assert!(d.nearest.iter().all(|&n| n == 11));
    }

    #[test]
    fn deterministic_across_thread_counts() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let m = Mask::new(
            64,
            48,
            (0..64 * 48).map(|_| rng.random_bool(0.01) as u8).collect(),
        )
        .unwrap();
        let run = |t| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| distance_transform(&m))
        };
        assert_eq!(run(1), run(2));
    }
}
