//! Prim's minimum spanning tree (Prim 1957), as RfM Sec. 4.1 builds its dense
//! skeleton over voxel-centre joints, and rooting a tree at a chosen joint.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, VecDeque};

use glam::Vec3;
use rayon::prelude::*;

use crate::error::{Error, Result};

/// An undirected tree edge `(a, b)` with its weight; in Prim's output `b` is
/// the vertex the edge brought into the tree.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TreeEdge {
    pub a: usize,
    pub b: usize,
    pub weight: f64,
}

/// Below this many vertices the dense Prim loop runs on one thread.
const PARALLEL_MIN: usize = 2048;
/// Fixed chunk of the parallel relaxation / arg-min.
const CHUNK: usize = 1024;

/// Prim's algorithm on the complete graph over `n` vertices with edge weights
/// `weight(i, j)` (symmetric, finite), in O(n^2) time and O(n) memory without
/// building edges. Starts at vertex 0; among equal candidate weights the
/// lowest vertex index wins, so the tree is deterministic. Returns `n - 1`
/// edges in the order Prim adds them.
pub fn mst_dense<F>(n: usize, weight: F) -> Result<Vec<TreeEdge>>
where
    F: Fn(usize, usize) -> f64 + Sync,
{
    if n == 0 {
        return Ok(Vec::new());
    }
    let mut in_tree = vec![false; n];
    let mut best = vec![f64::INFINITY; n];
    let mut from = vec![0usize; n];
    let mut edges = Vec::with_capacity(n - 1);
    let mut current = 0usize;
    in_tree[0] = true;
    for _ in 1..n {
        // Relax every outside vertex against the vertex just added, and find
        // the outside vertex with the smallest (weight, index).
        let relax = |start: usize, best: &mut [f64], from: &mut [usize], in_tree: &[bool]| {
            let mut arg = (f64::INFINITY, usize::MAX);
            for k in 0..best.len() {
                let v = start + k;
                if in_tree[k] {
                    continue;
                }
                let w = weight(current, v);
                if w < best[k] {
                    best[k] = w;
                    from[k] = current;
                }
                if best[k] < arg.0 || (best[k] == arg.0 && v < arg.1) || arg.1 == usize::MAX {
                    arg = (best[k], v);
                }
            }
            arg
        };
        let arg = if n < PARALLEL_MIN {
            relax(0, &mut best, &mut from, &in_tree)
        } else {
            best.par_chunks_mut(CHUNK)
                .zip(from.par_chunks_mut(CHUNK))
                .zip(in_tree.par_chunks(CHUNK))
                .enumerate()
                .map(|(c, ((b, f), t))| relax(c * CHUNK, b, f, t))
                .collect::<Vec<_>>()
                .into_iter()
                .fold((f64::INFINITY, usize::MAX), |acc, x| {
                    if x.1 != usize::MAX
                        && (acc.1 == usize::MAX || x.0 < acc.0 || (x.0 == acc.0 && x.1 < acc.1))
                    {
                        x
                    } else {
                        acc
                    }
                })
        };
        let (w, v) = arg;
        if v == usize::MAX || !w.is_finite() {
            return Err(Error::numerical(format!(
                "minimum spanning tree: vertex {v} has a non-finite edge weight {w}; check the input for NaN"
            )));
        }
        in_tree[v] = true;
        edges.push(TreeEdge {
            a: from[v],
            b: v,
            weight: w,
        });
        current = v;
    }
    Ok(edges)
}

/// Prim's minimum spanning tree of the complete Euclidean graph over
/// `points` (RfM Sec. 4.1: joints at voxel centres). Errors on non-finite
/// points. Deterministic (see [`mst_dense`]).
pub fn mst_points(points: &[Vec3]) -> Result<Vec<TreeEdge>> {
    if let Some(i) = points.iter().position(|p| !p.is_finite()) {
        return Err(Error::input(format!(
            "minimum spanning tree: point {i} is not finite ({:?})",
            points[i]
        )));
    }
    mst_dense(points.len(), |i, j| {
        points[i].as_dvec3().distance(points[j].as_dvec3())
    })
}

#[derive(PartialEq)]
struct HeapItem {
    weight: f64,
    vertex: usize,
    from: usize,
}
impl Eq for HeapItem {}
impl Ord for HeapItem {
    // Reversed: BinaryHeap is a max-heap; smallest (weight, vertex) first.
    fn cmp(&self, o: &Self) -> Ordering {
        o.weight
            .total_cmp(&self.weight)
            .then(o.vertex.cmp(&self.vertex))
            .then(o.from.cmp(&self.from))
    }
}
impl PartialOrd for HeapItem {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

/// Prim's minimum spanning forest of a sparse weighted graph over `n`
/// vertices (e.g. RfM's 26-neighbour voxel graph). `edges` are undirected
/// `(a, b, weight)` with finite, non-negative weights; duplicates and
/// self-loops are allowed (the lighter duplicate wins, loops are ignored).
/// A disconnected graph gives one tree per component, each grown from its
/// lowest vertex, so the result has `n - components` edges.
pub fn mst_graph(n: usize, edges: &[(usize, usize, f64)]) -> Result<Vec<TreeEdge>> {
    let mut adj: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
    for (k, &(a, b, w)) in edges.iter().enumerate() {
        if a >= n || b >= n {
            return Err(Error::input(format!(
                "graph edge {k} ({a}, {b}) refers to a vertex >= {n}"
            )));
        }
        if !(w.is_finite() && w >= 0.0) {
            return Err(Error::input(format!(
                "graph edge {k} has weight {w}; weights must be finite and >= 0"
            )));
        }
        if a != b {
            adj[a].push((b, w));
            adj[b].push((a, w));
        }
    }
    let mut in_tree = vec![false; n];
    let mut out = Vec::with_capacity(n.saturating_sub(1));
    let mut heap = BinaryHeap::new();
    for start in 0..n {
        if in_tree[start] {
            continue;
        }
        in_tree[start] = true;
        for &(v, w) in &adj[start] {
            heap.push(HeapItem {
                weight: w,
                vertex: v,
                from: start,
            });
        }
        while let Some(HeapItem {
            weight,
            vertex,
            from,
        }) = heap.pop()
        {
            if in_tree[vertex] {
                continue;
            }
            in_tree[vertex] = true;
            out.push(TreeEdge {
                a: from,
                b: vertex,
                weight,
            });
            for &(v, w) in &adj[vertex] {
                if !in_tree[v] {
                    heap.push(HeapItem {
                        weight: w,
                        vertex: v,
                        from: vertex,
                    });
                }
            }
        }
    }
    Ok(out)
}

/// A tree rooted at one vertex: `parent[v]` is `None` only for the root,
/// `order` lists vertices parents first (breadth-first from the root, children
/// in edge order), as [`crate::skel::Skeleton`] wants its bones.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RootedTree {
    pub root: usize,
    pub parent: Vec<Option<usize>>,
    pub order: Vec<usize>,
}

/// Roots the spanning tree `edges` over `n` vertices at `root` (RfM Sec. 4.1:
/// the joint nearest the centre of mass). Errors if `edges` is not a
/// spanning tree of the `n` vertices (wrong count, cycle, disconnected).
pub fn root_tree(n: usize, edges: &[TreeEdge], root: usize) -> Result<RootedTree> {
    if root >= n {
        return Err(Error::input(format!(
            "tree root {root} is not one of the {n} vertices"
        )));
    }
    if edges.len() + 1 != n {
        return Err(Error::input(format!(
            "a spanning tree of {n} vertices has {} edges, got {}; is the graph disconnected?",
            n - 1,
            edges.len()
        )));
    }
    let mut adj: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (k, e) in edges.iter().enumerate() {
        if e.a >= n || e.b >= n {
            return Err(Error::input(format!(
                "tree edge {k} ({}, {}) refers to a vertex >= {n}",
                e.a, e.b
            )));
        }
        adj[e.a].push(e.b);
        adj[e.b].push(e.a);
    }
    let mut parent = vec![None; n];
    let mut seen = vec![false; n];
    let mut order = Vec::with_capacity(n);
    let mut queue = VecDeque::from([root]);
    seen[root] = true;
    while let Some(v) = queue.pop_front() {
        order.push(v);
        for &c in &adj[v] {
            if !seen[c] {
                seen[c] = true;
                parent[c] = Some(v);
                queue.push_back(c);
            }
        }
    }
    if order.len() != n {
        return Err(Error::input(format!(
            "the edges do not span all {n} vertices from root {root} (reached {}); they contain a cycle or several components",
            order.len()
        )));
    }
    Ok(RootedTree {
        root,
        parent,
        order,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Kruskal with a union-find: the reference total weight.
    fn kruskal_weight(n: usize, edges: &[(usize, usize, f64)]) -> f64 {
        let mut e = edges.to_vec();
        e.sort_by(|a, b| a.2.total_cmp(&b.2));
        let mut p: Vec<usize> = (0..n).collect();
        fn find(p: &mut [usize], x: usize) -> usize {
            let mut r = x;
            while p[r] != r {
                r = p[r];
            }
            p[x] = r;
            r
        }
        let mut total = 0.0;
        for (a, b, w) in e {
            let (ra, rb) = (find(&mut p, a), find(&mut p, b));
            if ra != rb {
                p[ra] = rb;
                total += w;
            }
        }
        total
    }

    fn random_points(n: usize, seed: u64) -> Vec<Vec3> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| Vec3::new(rng.random(), rng.random(), rng.random()))
            .collect()
    }

    #[test]
    fn dense_and_sparse_prim_match_kruskal() {
        let pts = random_points(60, 1);
        let mut all = Vec::new();
        for i in 0..60 {
            for j in i + 1..60 {
                all.push((i, j, pts[i].as_dvec3().distance(pts[j].as_dvec3())));
            }
        }
        let want = kruskal_weight(60, &all);
        let dense: f64 = mst_points(&pts).unwrap().iter().map(|e| e.weight).sum();
        let sparse: f64 = mst_graph(60, &all).unwrap().iter().map(|e| e.weight).sum();
        assert!((dense - want).abs() < 1e-9 && (sparse - want).abs() < 1e-9);
        let tree = root_tree(60, &mst_points(&pts).unwrap(), 17).unwrap();
        assert_eq!(tree.parent[17], None);
        assert_eq!(tree.order[0], 17);
        let mut pos = vec![0; 60];
        for (k, &v) in tree.order.iter().enumerate() {
            pos[v] = k;
        }
        assert!((0..60).all(|v| tree.parent[v].is_none_or(|p| pos[p] < pos[v])));
    }

    #[test]
    fn parallel_dense_prim_is_deterministic() {
        let pts = random_points(PARALLEL_MIN + 300, 2);
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| mst_points(&pts).unwrap())
        };
        let a = run(1);
        assert_eq!(a, run(2));
        assert_eq!(a.len(), pts.len() - 1);
    }

    #[test]
    fn grid_graph_forest_and_errors() {
        // Two 3-vertex paths with no edge between them: a forest of 4 edges.
        let e = [
            (0, 1, 1.0),
            (1, 2, 2.0),
            (0, 2, 5.0),
            (3, 4, 1.0),
            (4, 5, 1.0),
        ];
        let f = mst_graph(6, &e).unwrap();
        assert_eq!(f.len(), 4);
        assert_eq!(f.iter().map(|e| e.weight).sum::<f64>(), 5.0);
        assert!(root_tree(6, &f, 0).is_err());
        assert!(mst_graph(3, &[(0, 3, 1.0)]).is_err());
        assert!(mst_graph(3, &[(0, 1, f64::NAN)]).is_err());
        assert!(mst_points(&[Vec3::ZERO, Vec3::NAN]).is_err());
        let cyc = [
            TreeEdge {
                a: 0,
                b: 1,
                weight: 1.0,
            },
            TreeEdge {
                a: 1,
                b: 0,
                weight: 1.0,
            },
        ];
        assert!(root_tree(3, &cyc, 0).is_err());
        // Equal weights: the lowest index is taken first.
        let sq = [Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(1.0, 1.0, 0.0)];
        let t = mst_points(&sq).unwrap();
        assert_eq!((t[0].a, t[0].b), (0, 1));
    }
}
