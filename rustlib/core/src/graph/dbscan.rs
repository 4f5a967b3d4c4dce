//! DBSCAN (Ester, Kriegel, Sander & Xu 1996), as RfM's post-process merges
//! nearby junction joints, with scikit-learn's exact semantics.

use rayon::prelude::*;

use super::{point_rows, row_distance};
use crate::error::{Error, Result};

/// Rows per parallel chunk of the neighbourhood search.
const CHUNK: usize = 64;

/// DBSCAN labels of `points` (`rows x dim`, rows first): `-1` for noise,
/// clusters numbered `0, 1, ...` in the order of their lowest core point.
///
/// Semantics follow scikit-learn's `DBSCAN(eps, min_samples)`: the
/// neighbourhood of a point includes the point itself and every point at
/// Euclidean distance `<= eps`; a point is core when its neighbourhood holds
/// at least `min_samples` points; clusters grow from core points in index
/// order, and a border point reachable from several clusters joins the first.
/// Hence labels equal scikit-learn's. O(n^2) distance evaluations, in
/// parallel over fixed chunks (deterministic).
pub fn dbscan(points: &[f64], dim: usize, eps: f64, min_samples: usize) -> Result<Vec<i32>> {
    let n = point_rows(points, dim, "DBSCAN")?;
    if !(eps.is_finite() && eps > 0.0) {
        return Err(Error::input(format!(
            "DBSCAN: eps {eps} must be finite and > 0"
        )));
    }
    if min_samples == 0 {
        return Err(Error::input("DBSCAN: min_samples must be at least 1"));
    }
    if n > i32::MAX as usize {
        return Err(Error::input("DBSCAN: too many points for i32 labels"));
    }
    let neighbours: Vec<Vec<u32>> = (0..n)
        .into_par_iter()
        .with_min_len(CHUNK)
        .map(|i| {
            (0..n)
                .filter(|&j| row_distance(points, dim, i, j) <= eps)
                .map(|j| j as u32)
                .collect()
        })
        .collect();
    let core: Vec<bool> = neighbours
        .iter()
        .map(|nb| nb.len() >= min_samples)
        .collect();
    let mut labels = vec![-1i32; n];
    let mut next = 0i32;
    let mut stack = Vec::new();
    for seed in 0..n {
        if labels[seed] != -1 || !core[seed] {
            continue;
        }
        stack.push(seed);
        while let Some(p) = stack.pop() {
            if labels[p] != -1 {
                continue;
            }
            labels[p] = next;
            if core[p] {
                stack.extend(
                    neighbours[p]
                        .iter()
                        .map(|&q| q as usize)
                        .filter(|&q| labels[q] == -1),
                );
            }
        }
        next += 1;
    }
    Ok(labels)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_blobs_a_bridge_and_noise() {
        // Blob A around 0, blob B around 10, a far point, a border point.
        let mut p = Vec::new();
        for i in 0..5 {
            p.extend([i as f64 * 0.1, 0.0]);
        }
        for i in 0..5 {
            p.extend([10.0 + i as f64 * 0.1, 0.0]);
        }
        p.extend([50.0, 50.0]);
        p.extend([0.4 + 0.25, 0.0]); // within 0.3 of A's last point only
        let l = dbscan(&p, 2, 0.3, 3).unwrap();
        assert_eq!(l, vec![0, 0, 0, 0, 0, 1, 1, 1, 1, 1, -1, 0]);
        assert!(dbscan(&p, 2, 0.0, 3).is_err());
        assert!(dbscan(&p, 2, 0.3, 0).is_err());
        assert!(dbscan(&p[..3], 2, 0.3, 1).is_err());
        assert!(dbscan(&[f64::NAN, 0.0], 2, 0.3, 1).is_err());
    }
}
