//! k-nearest-neighbour queries on point sets: a balanced kd-tree (median
//! splits on the widest axis, implicit pre-order layout) and its
//! brute-force twin.
//!
//! Neighbours are ordered by `(squared distance, index)`, so ties resolve
//! to the lower index and the tree and the brute force give identical lists.

use glam::Vec3;
use rayon::prelude::*;

use crate::error::{Error, Result};

/// Points per leaf: small enough to prune well, large enough that a leaf
/// scan beats another level of traversal.
const LEAF: usize = 12;
/// Subtrees larger than this are built on two rayon tasks.
const PARALLEL_BUILD: usize = 1 << 15;

#[derive(Debug, Clone, Copy, PartialEq)]
struct KdNode {
    split: f32,
    axis: u8,
    /// Number of inner nodes in the left subtree: the right child is at
    /// `self + 1 + left_inner`.
    left_inner: u32,
}

/// A kd-tree over a point set. Immutable after [`KdTree::build`].
#[derive(Debug, Clone)]
pub struct KdTree {
    /// Points in tree order.
    points: Vec<Vec3>,
    /// Original index of each point in tree order.
    ids: Vec<u32>,
    /// Split of every inner node, pre-order; leaves have no entry. A node
    /// over `n > LEAF` points has its left child (over `n / 2`) right after
    /// it and its right child after the left subtree.
    nodes: Vec<KdNode>,
}

/// kNN results for many queries, row-major: query `i`'s neighbours are
/// `indices[i * k..(i + 1) * k]`, nearest first.
#[derive(Debug, Clone, PartialEq)]
pub struct Neighbours {
    /// Neighbours per query.
    pub k: usize,
    /// Original point indices.
    pub indices: Vec<u32>,
    /// Squared Euclidean distances, same layout as `indices`.
    pub distances_sq: Vec<f32>,
}

impl Neighbours {
    /// The neighbour indices of query `i`.
    pub fn of(&self, i: usize) -> &[u32] {
        &self.indices[i * self.k..(i + 1) * self.k]
    }
    /// Number of queries.
    pub fn query_count(&self) -> usize {
        self.indices.len().checked_div(self.k).unwrap_or(0)
    }
}

/// Number of inner nodes of a subtree over `n` points.
fn inner_nodes(n: usize) -> usize {
    if n <= LEAF {
        0
    } else {
        1 + inner_nodes(n / 2) + inner_nodes(n - n / 2)
    }
}

fn check_points(points: &[Vec3], what: &str) -> Result<()> {
    if let Some(i) = points.iter().position(|p| !p.is_finite()) {
        return Err(Error::input(format!(
            "{what} {i} is not finite: {:?}",
            points[i]
        )));
    }
    Ok(())
}

impl KdTree {
    /// Builds the tree in O(n log n). Errors on an empty set, a non-finite
    /// point, or more than `u32::MAX` points. Deterministic on any thread
    /// count (each subtree owns its own slices).
    pub fn build(points: &[Vec3]) -> Result<Self> {
        if points.is_empty() {
            return Err(Error::input(
                "cannot build a kd-tree over an empty point set",
            ));
        }
        if points.len() > u32::MAX as usize {
            return Err(Error::input("kd-tree supports at most 2^32 - 1 points"));
        }
        check_points(points, "point")?;
        let mut items: Vec<(Vec3, u32)> = points
            .iter()
            .enumerate()
            .map(|(i, &p)| (p, i as u32))
            .collect();
        let mut nodes = vec![
            KdNode {
                split: 0.0,
                axis: 0,
                left_inner: 0
            };
            inner_nodes(points.len())
        ];
        build_rec(&mut items, &mut nodes);
        let (points, ids) = items.into_iter().unzip();
        Ok(Self { points, ids, nodes })
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Always false: a tree has at least one point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The `out_index.len()` nearest points to `q` (which must be at most
    /// [`Self::len`]), written nearest first with squared distances.
    pub fn knn_into(&self, q: Vec3, out_index: &mut [u32], out_d2: &mut [f32]) {
        let k = out_index.len().min(out_d2.len()).min(self.points.len());
        if k == 0 {
            return;
        }
        for d in out_d2[..k].iter_mut() {
            *d = f32::INFINITY;
        }
        for i in out_index[..k].iter_mut() {
            *i = u32::MAX;
        }
        let mut heap = KBest {
            idx: &mut out_index[..k],
            d2: &mut out_d2[..k],
        };
        self.search(0, 0, self.points.len(), q, &mut heap);
    }

    fn search(&self, node: usize, lo: usize, hi: usize, q: Vec3, best: &mut KBest) {
        let n = hi - lo;
        if n <= LEAF {
            for i in lo..hi {
                let d2 = (self.points[i] - q).length_squared();
                best.offer(d2, self.ids[i]);
            }
            return;
        }
        let KdNode {
            split,
            axis,
            left_inner,
        } = self.nodes[node];
        let mid = lo + n / 2;
        let left = node + 1;
        let right = node + 1 + left_inner as usize;
        let diff = q[axis as usize] - split;
        let (near, far) = if diff < 0.0 {
            ((left, lo, mid), (right, mid, hi))
        } else {
            ((right, mid, hi), (left, lo, mid))
        };
        self.search(near.0, near.1, near.2, q, best);
        // `<=`: a point on the far side at exactly the worst distance may
        // still win the tie on index.
        if diff * diff <= best.worst() {
            self.search(far.0, far.1, far.2, q, best);
        }
    }

    /// The nearest point to `q`: (original index, squared distance).
    pub fn nearest(&self, q: Vec3) -> (u32, f32) {
        let (mut i, mut d) = ([0u32], [0f32]);
        self.knn_into(q, &mut i, &mut d);
        (i[0], d[0])
    }

    /// `k` nearest neighbours of every query, in parallel (rayon, fixed
    /// chunks; identical output on any thread count). Errors if `k` is 0 or
    /// exceeds the point count, or a query is not finite.
    pub fn knn(&self, queries: &[Vec3], k: usize) -> Result<Neighbours> {
        check_k(k, self.points.len())?;
        check_points(queries, "query point")?;
        let mut indices = vec![0u32; queries.len() * k];
        let mut distances_sq = vec![0f32; queries.len() * k];
        const CHUNK: usize = 256;
        indices
            .par_chunks_mut(CHUNK * k)
            .zip(distances_sq.par_chunks_mut(CHUNK * k))
            .zip(queries.par_chunks(CHUNK))
            .for_each(|((idx, d2), qs)| {
                for (j, &q) in qs.iter().enumerate() {
                    self.knn_into(q, &mut idx[j * k..(j + 1) * k], &mut d2[j * k..(j + 1) * k]);
                }
            });
        Ok(Neighbours {
            k,
            indices,
            distances_sq,
        })
    }

    /// `k` nearest *other* points of every point of the tree's own set (the
    /// point itself excluded), in original order: the canonical
    /// neighbourhoods `N(k)` of MorphGS's ARAP term (appendix Eq. 5).
    /// Errors unless `1 <= k < len`.
    pub fn self_neighbourhoods(&self, k: usize) -> Result<Neighbours> {
        check_k(k + 1, self.points.len()).map_err(|_| {
            Error::input(format!(
                "need 1 <= k < point count for neighbourhoods, got k = {k} with {} points",
                self.points.len()
            ))
        })?;
        if k == 0 {
            return Err(Error::input("neighbourhood size k must be at least 1"));
        }
        let mut original = vec![Vec3::ZERO; self.points.len()];
        for (p, &id) in self.points.iter().zip(&self.ids) {
            original[id as usize] = *p;
        }
        let with_self = self.knn(&original, k + 1)?;
        let mut indices = Vec::with_capacity(original.len() * k);
        let mut distances_sq = Vec::with_capacity(original.len() * k);
        for i in 0..original.len() {
            let row = &with_self.indices[i * (k + 1)..(i + 1) * (k + 1)];
            let drow = &with_self.distances_sq[i * (k + 1)..(i + 1) * (k + 1)];
            // Drop the point itself; if duplicates crowd it out, drop the last.
            let skip = row.iter().position(|&j| j as usize == i).unwrap_or(k);
            for j in 0..=k {
                if j != skip {
                    indices.push(row[j]);
                    distances_sq.push(drow[j]);
                }
            }
        }
        Ok(Neighbours {
            k,
            indices,
            distances_sq,
        })
    }
}

fn check_k(k: usize, n: usize) -> Result<()> {
    if k == 0 || k > n {
        return Err(Error::input(format!(
            "k must be between 1 and the point count {n}, got {k}"
        )));
    }
    Ok(())
}

fn build_rec(items: &mut [(Vec3, u32)], nodes: &mut [KdNode]) {
    let n = items.len();
    if n <= LEAF {
        return;
    }
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for (p, _) in items.iter() {
        lo = lo.min(*p);
        hi = hi.max(*p);
    }
    let ext = hi - lo;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    let mid = n / 2;
    items.select_nth_unstable_by(mid, |a, b| {
        a.0[axis].total_cmp(&b.0[axis]).then(a.1.cmp(&b.1))
    });
    let left_inner = inner_nodes(mid);
    nodes[0] = KdNode {
        split: items[mid].0[axis],
        axis: axis as u8,
        left_inner: left_inner as u32,
    };
    let (left_items, right_items) = items.split_at_mut(mid);
    let (_, rest) = nodes.split_at_mut(1);
    let (left_nodes, right_nodes) = rest.split_at_mut(left_inner);
    if n > PARALLEL_BUILD {
        rayon::join(
            || build_rec(left_items, left_nodes),
            || build_rec(right_items, right_nodes),
        );
    } else {
        build_rec(left_items, left_nodes);
        build_rec(right_items, right_nodes);
    }
}

/// The k best (squared distance, index) pairs so far, sorted ascending.
struct KBest<'a> {
    idx: &'a mut [u32],
    d2: &'a mut [f32],
}

impl KBest<'_> {
    #[inline]
    fn worst(&self) -> f32 {
        self.d2[self.d2.len() - 1]
    }

    #[inline]
    fn offer(&mut self, d2: f32, id: u32) {
        let k = self.d2.len();
        let (wd, wi) = (self.d2[k - 1], self.idx[k - 1]);
        if d2 > wd || (d2 == wd && id >= wi) {
            return;
        }
        // Insertion sort from the back (k is small).
        let mut j = k - 1;
        while j > 0 && (self.d2[j - 1] > d2 || (self.d2[j - 1] == d2 && self.idx[j - 1] > id)) {
            self.d2[j] = self.d2[j - 1];
            self.idx[j] = self.idx[j - 1];
            j -= 1;
        }
        self.d2[j] = d2;
        self.idx[j] = id;
    }
}

/// Slow twin of [`KdTree::knn`]: sorts all points by `(distance², index)`
/// for every query. Same errors.
pub fn knn_brute_force(points: &[Vec3], queries: &[Vec3], k: usize) -> Result<Neighbours> {
    check_k(k, points.len())?;
    check_points(points, "point")?;
    check_points(queries, "query point")?;
    let mut indices = Vec::with_capacity(queries.len() * k);
    let mut distances_sq = Vec::with_capacity(queries.len() * k);
    let mut all: Vec<(f32, u32)> = Vec::with_capacity(points.len());
    for &q in queries {
        all.clear();
        all.extend(
            points
                .iter()
                .enumerate()
                .map(|(i, p)| ((*p - q).length_squared(), i as u32)),
        );
        all.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for &(d, i) in &all[..k] {
            indices.push(i);
            distances_sq.push(d);
        }
    }
    Ok(Neighbours {
        k,
        indices,
        distances_sq,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn cloud(n: usize, seed: u64) -> Vec<Vec3> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                Vec3::new(
                    rng.random(),
                    rng.random::<f32>() * 0.5,
                    rng.random::<f32>() * 2.0,
                )
            })
            .collect()
    }

    #[test]
    fn kd_tree_matches_brute_force_exactly() {
        for (n, k) in [(1, 1), (5, 3), (13, 13), (1000, 8), (3000, 1)] {
            let pts = cloud(n, n as u64);
            let tree = KdTree::build(&pts).unwrap();
            let mut qs = cloud(200, 99);
            qs.extend_from_slice(&pts[..pts.len().min(50)]);
            let fast = tree.knn(&qs, k).unwrap();
            let slow = knn_brute_force(&pts, &qs, k).unwrap();
            assert_eq!(fast, slow, "n={n} k={k}");
        }
    }

    #[test]
    fn ties_on_a_lattice_resolve_to_lower_index() {
        // Integer lattice: many exactly equal distances.
        let mut pts = Vec::new();
        for x in 0..10 {
            for y in 0..10 {
                for z in 0..10 {
                    pts.push(Vec3::new(x as f32, y as f32, z as f32));
                }
            }
        }
        pts.push(Vec3::new(4.0, 4.0, 4.0)); // a duplicate
        let tree = KdTree::build(&pts).unwrap();
        let qs: Vec<Vec3> = pts
            .iter()
            .step_by(7)
            .copied()
            .chain([Vec3::splat(4.5)])
            .collect();
        assert_eq!(
            tree.knn(&qs, 7).unwrap(),
            knn_brute_force(&pts, &qs, 7).unwrap()
        );
        // Self-neighbourhoods exclude the point itself but keep its duplicate.
        let nb = tree.self_neighbourhoods(6).unwrap();
        let i = 4 * 100 + 4 * 10 + 4;
        assert!(!nb.of(i).contains(&(i as u32)));
        assert_eq!(nb.of(i)[0], 1000);
        assert_eq!(nb.distances_sq[i * 6], 0.0);
        assert!(nb.of(0).iter().all(|&j| j != 0));
        assert_eq!(nb.query_count(), pts.len());
    }

    #[test]
    fn errors_and_thread_count_independence() {
        let pts = cloud(100, 1);
        let tree = KdTree::build(&pts).unwrap();
        assert!(KdTree::build(&[]).is_err());
        assert!(KdTree::build(&[Vec3::NAN]).is_err());
        assert!(tree.knn(&pts, 0).is_err());
        assert!(tree.knn(&pts, 101).is_err());
        assert!(tree.self_neighbourhoods(100).is_err());
        let big = cloud(70_000, 3);
        let q = cloud(300, 4);
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| KdTree::build(&big).unwrap().knn(&q, 8).unwrap())
        };
        let one = run(1);
        assert_eq!(one, run(2));
        assert_eq!(one, knn_brute_force(&big, &q, 8).unwrap());
    }
}
