//! HDBSCAN (Campello, Moulavi & Sander 2013), with sample weights meaning
//! multiplicity, for the model-sheet palette (paper 003 Sec. 4, Eq. 1: unique
//! quantised CIELAB colours weighted by their pixel counts).
//!
//! Steps, as in the paper and scikit-learn's `HDBSCAN` (alpha = 1, EOM,
//! `allow_single_cluster = False`, `cluster_selection_epsilon = 0`):
//! 1. core distance of a point: the distance to its `min_samples`-th nearest
//!    point, the point itself counted (weights: the smallest distance at
//!    which the cumulative weight of the point and its neighbours reaches
//!    `min_samples`);
//! 2. mutual reachability `max(core_a, core_b, d(a, b))` and its minimum
//!    spanning tree (Prim, dense);
//! 3. the single-linkage hierarchy from the tree's edges sorted by weight;
//! 4. the condensed tree with `min_cluster_size` (sizes are summed weights);
//! 5. cluster stabilities `sum (lambda_p - lambda_birth)` over member mass
//!    and excess-of-mass selection of non-root clusters;
//! 6. every point labelled with its nearest selected ancestor, else noise.
//!
//! Multiplicity: a point of weight w stands for w identical copies. Copies
//! are joined to each other at the point's core distance, never later than
//! to any other point, so the point enters the hierarchy as one leaf of size
//! w that "dies" (its copies fall out of whatever cluster holds them) at
//! lambda = 1 / core distance. This gives the expanded data set's clustering
//! (tested), at the cost of the unique points only.

use super::mst::mst_dense;
use super::point_rows;
use crate::error::{Error, Result};

/// HDBSCAN settings (scikit-learn's names and defaults).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HdbscanConfig {
    /// Smallest total weight a cluster may have (>= 2).
    pub min_cluster_size: usize,
    /// Neighbourhood weight of a core point; `None` means `min_cluster_size`.
    pub min_samples: Option<usize>,
}

impl Default for HdbscanConfig {
    fn default() -> Self {
        Self {
            min_cluster_size: 5,
            min_samples: None,
        }
    }
}

/// One row of the condensed tree: `child` is a cluster id (>= n) or a point
/// (< n), leaving / being born at `lambda` with `size` (weight).
#[derive(Debug, Clone, Copy)]
struct Condensed {
    parent: usize,
    child: usize,
    lambda: f64,
    size: f64,
}

fn lambda_of(distance: f64) -> f64 {
    if distance > 0.0 {
        1.0 / distance
    } else {
        f64::INFINITY
    }
}

/// HDBSCAN labels of `points` (`rows x dim`, rows first) with optional
/// integer `weights` (multiplicities, each >= 1; `None` means all 1): `-1`
/// for noise, clusters `0, 1, ...` in the order of their condensed-tree ids
/// (scikit-learn's order). O(n^2) time over the unique points.
pub fn hdbscan(
    points: &[f64],
    dim: usize,
    weights: Option<&[u32]>,
    config: &HdbscanConfig,
) -> Result<Vec<i32>> {
    let n = point_rows(points, dim, "HDBSCAN")?;
    if config.min_cluster_size < 2 {
        return Err(Error::input("HDBSCAN: min_cluster_size must be at least 2"));
    }
    let min_samples = config.min_samples.unwrap_or(config.min_cluster_size);
    if min_samples == 0 {
        return Err(Error::input("HDBSCAN: min_samples must be at least 1"));
    }
    let w: Vec<f64> = match weights {
        Some(ws) => {
            if ws.len() != n {
                return Err(Error::input(format!(
                    "HDBSCAN: {} weights for {n} points",
                    ws.len()
                )));
            }
            if let Some(i) = ws.iter().position(|&x| x == 0) {
                return Err(Error::input(format!(
                    "HDBSCAN: weight of point {i} is 0; drop the point instead"
                )));
            }
            ws.iter().map(|&x| x as f64).collect()
        }
        None => vec![1.0; n],
    };
    let total: f64 = w.iter().sum();
    if total < min_samples as f64 {
        return Err(Error::input(format!(
            "HDBSCAN: total weight {total} is below min_samples {min_samples}; give more points or lower min_samples"
        )));
    }
    if n == 0 {
        return Ok(Vec::new());
    }
    let dist = |i: usize, j: usize| super::row_distance(points, dim, i, j);

    // 1. Weighted core distances.
    let core: Vec<f64> = {
        use rayon::prelude::*;
        (0..n)
            .into_par_iter()
            .with_min_len(32)
            .map(|i| {
                let mut d: Vec<(f64, f64)> = (0..n)
                    .map(|j| (if i == j { 0.0 } else { dist(i, j) }, w[j]))
                    .collect();
                // Every weight is >= 1, so the first min_samples nearest
                // points always reach the threshold: sort only those.
                let m = min_samples.min(n);
                if m < n {
                    d.select_nth_unstable_by(m - 1, |a, b| a.0.total_cmp(&b.0));
                    d.truncate(m);
                }
                d.sort_by(|a, b| a.0.total_cmp(&b.0));
                let mut acc = 0.0;
                for (dj, wj) in d {
                    acc += wj;
                    if acc >= min_samples as f64 {
                        return dj;
                    }
                }
                f64::INFINITY
            })
            .collect()
    };

    // 2. Minimum spanning tree of the mutual reachability graph.
    let mut edges = mst_dense(n, |i, j| core[i].max(core[j]).max(dist(i, j)))?;
    // 3. Single linkage: stable sort keeps Prim's order among equal weights.
    edges.sort_by(|a, b| a.weight.total_cmp(&b.weight));
    // Hierarchy nodes: 0..n leaves, n..2n-1 merges (left, right, distance).
    let node_count = 2 * n - 1;
    let mut left = vec![usize::MAX; node_count];
    let mut right = vec![usize::MAX; node_count];
    let mut height = vec![0.0f64; node_count];
    let mut size = vec![0.0f64; node_count];
    size[..n].copy_from_slice(&w);
    height[..n].copy_from_slice(&core);
    let mut uf: Vec<usize> = (0..node_count).collect();
    fn find(uf: &mut [usize], mut x: usize) -> usize {
        let mut root = x;
        while uf[root] != root {
            root = uf[root];
        }
        while uf[x] != root {
            let next = uf[x];
            uf[x] = root;
            x = next;
        }
        root
    }
    for (k, e) in edges.iter().enumerate() {
        let node = n + k;
        let (ra, rb) = (find(&mut uf, e.a), find(&mut uf, e.b));
        left[node] = ra;
        right[node] = rb;
        height[node] = e.weight;
        size[node] = size[ra] + size[rb];
        uf[ra] = node;
        uf[rb] = node;
    }
    let root = node_count - 1;

    // 4. Condensed tree. Cluster ids start at n (the root).
    let mcs = config.min_cluster_size as f64;
    let mut relabel = vec![usize::MAX; node_count];
    relabel[root] = n;
    let mut next_label = n + 1;
    let mut tree: Vec<Condensed> = Vec::new();
    let leaves_under = |node: usize, out: &mut Vec<usize>| {
        let mut stack = vec![node];
        while let Some(x) = stack.pop() {
            if x < n {
                out.push(x);
            } else {
                stack.push(right[x]);
                stack.push(left[x]);
            }
        }
    };
    let mut stack = vec![root];
    let mut fallen = Vec::new();
    while let Some(node) = stack.pop() {
        let cluster = relabel[node];
        if node < n {
            // A leaf that is itself a cluster (weight >= min_cluster_size):
            // its copies leave at its core distance.
            tree.push(Condensed {
                parent: cluster,
                child: node,
                lambda: lambda_of(core[node]),
                size: w[node],
            });
            continue;
        }
        let (l, r) = (left[node], right[node]);
        let lambda = lambda_of(height[node]);
        let (big_l, big_r) = (size[l] >= mcs, size[r] >= mcs);
        if big_l && big_r {
            for c in [l, r] {
                relabel[c] = next_label;
                tree.push(Condensed {
                    parent: cluster,
                    child: next_label,
                    lambda,
                    size: size[c],
                });
                next_label += 1;
            }
            stack.push(r);
            stack.push(l);
        } else {
            for (c, big) in [(l, big_l), (r, big_r)] {
                if big {
                    relabel[c] = cluster;
                    stack.push(c);
                } else {
                    fallen.clear();
                    leaves_under(c, &mut fallen);
                    for &p in &fallen {
                        tree.push(Condensed {
                            parent: cluster,
                            child: p,
                            lambda,
                            size: w[p],
                        });
                    }
                }
            }
        }
    }

    // 5. Stabilities and excess-of-mass selection.
    let cluster_count = next_label - n;
    let mut birth = vec![0.0f64; cluster_count];
    for row in tree.iter().filter(|r| r.child >= n) {
        birth[row.child - n] = row.lambda;
    }
    let mut stability = vec![0.0f64; cluster_count];
    for row in &tree {
        let b = birth[row.parent - n];
        // A cluster born at lambda = inf (split at distance 0) has no extent.
        if b.is_finite() {
            stability[row.parent - n] += (row.lambda - b) * row.size;
        }
    }
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); cluster_count];
    let mut parent_of = vec![usize::MAX; cluster_count];
    for row in tree.iter().filter(|r| r.child >= n) {
        children[row.parent - n].push(row.child - n);
        parent_of[row.child - n] = row.parent - n;
    }
    let mut selected = vec![false; cluster_count];
    // Children have larger ids than parents: visit in descending order, so
    // every subtree is settled before its parent; the root is never chosen.
    for c in (1..cluster_count).rev() {
        let sub: f64 = children[c].iter().map(|&k| stability[k]).sum();
        if sub > stability[c] {
            stability[c] = sub;
        } else {
            selected[c] = true;
            let mut st = children[c].clone();
            while let Some(k) = st.pop() {
                selected[k] = false;
                st.extend_from_slice(&children[k]);
            }
        }
    }
    let mut label_of_cluster = vec![-1i32; cluster_count];
    let mut next = 0;
    for c in 0..cluster_count {
        if selected[c] {
            label_of_cluster[c] = next;
            next += 1;
        }
    }

    // 6. Labels: the nearest selected ancestor of the cluster a point left.
    let mut labels = vec![-1i32; n];
    for row in tree.iter().filter(|r| r.child < n) {
        let mut c = row.parent - n;
        loop {
            if selected[c] {
                labels[row.child] = label_of_cluster[c];
                break;
            }
            if parent_of[c] == usize::MAX {
                break;
            }
            c = parent_of[c];
        }
    }
    Ok(labels)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn blobs(seed: u64, per: usize) -> (Vec<f64>, Vec<i32>) {
        let centres = [[0.0, 0.0], [6.0, 0.0], [0.0, 6.0]];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut p = Vec::new();
        let mut truth = Vec::new();
        for (k, c) in centres.iter().enumerate() {
            for _ in 0..per {
                p.push(c[0] + rng.random_range(-1.0..1.0));
                p.push(c[1] + rng.random_range(-1.0..1.0));
                truth.push(k as i32);
            }
        }
        (p, truth)
    }

    fn same_partition(a: &[i32], b: &[i32]) -> bool {
        let mut map = std::collections::HashMap::new();
        let mut inv = std::collections::HashMap::new();
        a.iter().zip(b).all(|(&x, &y)| {
            (x == -1) == (y == -1)
                && *map.entry(x).or_insert(y) == y
                && *inv.entry(y).or_insert(x) == x
        })
    }

    #[test]
    fn separates_blobs() {
        let (p, truth) = blobs(1, 40);
        let l = hdbscan(&p, 2, None, &HdbscanConfig::default()).unwrap();
        let clustered = l.iter().filter(|&&x| x >= 0).count();
        assert!(clustered >= 110, "{clustered} of 120 clustered");
        let (a, b): (Vec<i32>, Vec<i32>) = l
            .iter()
            .zip(&truth)
            .filter(|(x, _)| **x >= 0)
            .map(|(x, y)| (*x, *y))
            .unzip();
        assert!(same_partition(&a, &b));
        assert_eq!(l.iter().max(), Some(&2));
    }

    #[test]
    fn weights_equal_expanded_copies() {
        let (mut p, _) = blobs(2, 12);
        p.extend([3.0, 3.0]); // a lone point between blobs
        let n = p.len() / 2;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let w: Vec<u32> = (0..n).map(|_| rng.random_range(1..4)).collect();
        let mut expanded = Vec::new();
        let mut owner = Vec::new();
        for i in 0..n {
            for _ in 0..w[i] {
                expanded.extend_from_slice(&p[2 * i..2 * i + 2]);
                owner.push(i);
            }
        }
        for cfg in [
            HdbscanConfig {
                min_cluster_size: 6,
                min_samples: None,
            },
            HdbscanConfig {
                min_cluster_size: 8,
                min_samples: Some(4),
            },
        ] {
            let lw = hdbscan(&p, 2, Some(&w), &cfg).unwrap();
            let le = hdbscan(&expanded, 2, None, &cfg).unwrap();
            let lw_expanded: Vec<i32> = owner.iter().map(|&i| lw[i]).collect();
            assert!(same_partition(&lw_expanded, &le), "{lw_expanded:?}\n{le:?}");
        }
        assert!(hdbscan(&p, 2, Some(&w[1..]), &HdbscanConfig::default()).is_err());
        assert!(hdbscan(
            &p,
            2,
            None,
            &HdbscanConfig {
                min_cluster_size: 1,
                min_samples: None
            }
        )
        .is_err());
    }
}
