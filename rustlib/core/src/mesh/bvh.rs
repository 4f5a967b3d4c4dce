//! Bounding-volume hierarchy over a mesh's triangles (binned SAH build,
//! flattened nodes) with closest-point-on-mesh queries.
//!
//! [`closest_point_brute_force`] is the slow twin every fast query is
//! tested against.

use glam::Vec3;
use rayon::prelude::*;

use super::TriMesh;
use crate::error::{Error, Result};

/// Largest number of triangles in a leaf; SAH may stop earlier.
const MAX_LEAF: usize = 4;
/// Depth at which the build makes a leaf whatever its size, so query stacks
/// of fixed size never overflow.
const MAX_DEPTH: usize = 40;
const BINS: usize = 16;

/// A flattened BVH node: a box and either a leaf range of `count > 0`
/// triangles starting at `start` (in [`Bvh`]'s leaf order) or, with
/// `count == 0`, two children at `start` and `start + 1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Node {
    pub(crate) lo: Vec3,
    pub(crate) hi: Vec3,
    pub(crate) start: u32,
    pub(crate) count: u32,
}

/// The closest point of a mesh to a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosestHit {
    /// Index of the triangle (in the mesh's triangle order).
    pub triangle: u32,
    /// Barycentric weights of the triangle's corners (sum to 1); the point
    /// is `sum_j barycentric[j] * corner_j`.
    pub barycentric: [f32; 3],
    /// The closest point, in the mesh's space.
    pub point: Vec3,
    /// Euclidean distance from the query to `point`.
    pub distance: f32,
}

/// BVH over the triangles of one mesh. Holds its own copy of the corner
/// positions in leaf order (cache-friendly queries); rebuild it after the
/// mesh moves.
#[derive(Debug, Clone)]
pub struct Bvh {
    pub(crate) nodes: Vec<Node>,
    /// Mesh triangle index of each leaf slot.
    pub(crate) order: Vec<u32>,
    /// Corners of each leaf slot's triangle.
    pub(crate) corners: Vec<[Vec3; 3]>,
}

impl Bvh {
    /// Builds the hierarchy with a 16-bin surface-area heuristic on
    /// triangle centroids; O(F log F), serial, deterministic.
    pub fn build(mesh: &TriMesh) -> Self {
        let n = mesh.triangles.len();
        let corners_of: Vec<[Vec3; 3]> = (0..n).map(|t| mesh.corners(t)).collect();
        let centroid: Vec<Vec3> = corners_of
            .iter()
            .map(|c| (c[0] + c[1] + c[2]) / 3.0)
            .collect();
        let mut order: Vec<u32> = (0..n as u32).collect();
        let mut nodes = vec![Node {
            lo: Vec3::ZERO,
            hi: Vec3::ZERO,
            start: 0,
            count: 0,
        }];
        // (node index, range start, range end, depth)
        let mut work = vec![(0usize, 0usize, n, 0usize)];
        while let Some((ni, s, e, depth)) = work.pop() {
            let (lo, hi) = bounds_of(&order[s..e], &corners_of);
            nodes[ni].lo = lo;
            nodes[ni].hi = hi;
            let count = e - s;
            let split = if count <= MAX_LEAF.min(2) || depth >= MAX_DEPTH {
                None
            } else {
                sah_split(&mut order[s..e], &corners_of, &centroid, count <= MAX_LEAF)
            };
            match split {
                Some(m) => {
                    let left = nodes.len();
                    nodes.push(Node {
                        lo: Vec3::ZERO,
                        hi: Vec3::ZERO,
                        start: 0,
                        count: 0,
                    });
                    nodes.push(Node {
                        lo: Vec3::ZERO,
                        hi: Vec3::ZERO,
                        start: 0,
                        count: 0,
                    });
                    nodes[ni].start = left as u32;
                    nodes[ni].count = 0;
                    work.push((left + 1, s + m, e, depth + 1));
                    work.push((left, s, s + m, depth + 1));
                }
                None => {
                    nodes[ni].start = s as u32;
                    nodes[ni].count = count as u32;
                }
            }
        }
        let corners = order.iter().map(|&t| corners_of[t as usize]).collect();
        Self {
            nodes,
            order,
            corners,
        }
    }

    /// Number of triangles indexed.
    pub fn triangle_count(&self) -> usize {
        self.order.len()
    }

    /// The closest point on the mesh to `p`. Ties between triangles at the
    /// same distance go to the first found in the deterministic traversal.
    pub fn closest_point(&self, p: Vec3) -> ClosestHit {
        let mut best_d2 = f32::INFINITY;
        let mut best = (0usize, [1.0f32, 0.0, 0.0], self.corners[0][0]);
        let mut stack = [0u32; 2 * MAX_DEPTH + 4];
        let mut top = 1usize;
        stack[0] = 0;
        while top > 0 {
            top -= 1;
            let node = self.nodes[stack[top] as usize];
            if box_distance_sq(p, node.lo, node.hi) >= best_d2 {
                continue;
            }
            if node.count > 0 {
                let s = node.start as usize;
                for slot in s..s + node.count as usize {
                    let (q, bary) = closest_on_triangle(p, &self.corners[slot]);
                    let d2 = (p - q).length_squared();
                    if d2 < best_d2 {
                        best_d2 = d2;
                        best = (slot, bary, q);
                    }
                }
            } else {
                let (l, r) = (node.start as usize, node.start as usize + 1);
                let dl = box_distance_sq(p, self.nodes[l].lo, self.nodes[l].hi);
                let dr = box_distance_sq(p, self.nodes[r].lo, self.nodes[r].hi);
                // Push the farther child first so the nearer one is visited
                // first and tightens the bound early.
                let (near, far, dn, df) = if dl <= dr {
                    (l, r, dl, dr)
                } else {
                    (r, l, dr, dl)
                };
                if df < best_d2 {
                    stack[top] = far as u32;
                    top += 1;
                }
                if dn < best_d2 {
                    stack[top] = near as u32;
                    top += 1;
                }
            }
        }
        ClosestHit {
            triangle: self.order[best.0],
            barycentric: best.1,
            point: best.2,
            distance: best_d2.sqrt(),
        }
    }

    /// [`Self::closest_point`] for every point, in parallel (rayon, fixed
    /// chunks; each result depends only on its own point, so the output is
    /// identical on any thread count). Errors on a non-finite point.
    pub fn closest_points(&self, points: &[Vec3]) -> Result<Vec<ClosestHit>> {
        if let Some(i) = points.iter().position(|p| !p.is_finite()) {
            return Err(Error::input(format!(
                "query point {i} is not finite: {:?}",
                points[i]
            )));
        }
        let mut out = vec![
            ClosestHit {
                triangle: 0,
                barycentric: [0.0; 3],
                point: Vec3::ZERO,
                distance: 0.0
            };
            points.len()
        ];
        out.par_chunks_mut(512)
            .zip(points.par_chunks(512))
            .for_each(|(o, p)| {
                for (o, &p) in o.iter_mut().zip(p) {
                    *o = self.closest_point(p);
                }
            });
        Ok(out)
    }
}

/// Slow twin of [`Bvh::closest_point`]: tests every triangle in order.
pub fn closest_point_brute_force(mesh: &TriMesh, p: Vec3) -> ClosestHit {
    let mut best = ClosestHit {
        triangle: 0,
        barycentric: [1.0, 0.0, 0.0],
        point: mesh.positions[0],
        distance: f32::INFINITY,
    };
    let mut best_d2 = f32::INFINITY;
    for t in 0..mesh.triangles.len() {
        let (q, bary) = closest_on_triangle(p, &mesh.corners(t));
        let d2 = (p - q).length_squared();
        if d2 < best_d2 {
            best_d2 = d2;
            best = ClosestHit {
                triangle: t as u32,
                barycentric: bary,
                point: q,
                distance: 0.0,
            };
        }
    }
    best.distance = best_d2.sqrt();
    best
}

fn bounds_of(tris: &[u32], corners: &[[Vec3; 3]]) -> (Vec3, Vec3) {
    let mut lo = Vec3::splat(f32::INFINITY);
    let mut hi = Vec3::splat(f32::NEG_INFINITY);
    for &t in tris {
        for c in corners[t as usize] {
            lo = lo.min(c);
            hi = hi.max(c);
        }
    }
    (lo, hi)
}

fn half_area(lo: Vec3, hi: Vec3) -> f32 {
    let d = (hi - lo).max(Vec3::ZERO);
    d.x * d.y + d.y * d.z + d.z * d.x
}

/// Chooses a split of `tris` by binned SAH over centroid bounds and
/// partitions `tris` in place; returns the size of the left part, or None to
/// make a leaf (only allowed when `may_leaf`, i.e. small enough).
fn sah_split(
    tris: &mut [u32],
    corners: &[[Vec3; 3]],
    centroid: &[Vec3],
    may_leaf: bool,
) -> Option<usize> {
    let n = tris.len();
    let (mut clo, mut chi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for &t in tris.iter() {
        clo = clo.min(centroid[t as usize]);
        chi = chi.max(centroid[t as usize]);
    }
    let extent = chi - clo;
    let mut best: Option<(f32, usize, usize)> = None; // (cost, axis, bin boundary)
    for axis in 0..3 {
        if extent[axis] <= 0.0 {
            continue;
        }
        let scale = BINS as f32 / extent[axis];
        let bin_of =
            |t: u32| (((centroid[t as usize][axis] - clo[axis]) * scale) as usize).min(BINS - 1);
        let mut count = [0usize; BINS];
        let mut blo = [Vec3::splat(f32::INFINITY); BINS];
        let mut bhi = [Vec3::splat(f32::NEG_INFINITY); BINS];
        for &t in tris.iter() {
            let b = bin_of(t);
            count[b] += 1;
            for c in corners[t as usize] {
                blo[b] = blo[b].min(c);
                bhi[b] = bhi[b].max(c);
            }
        }
        // Sweep: cost of splitting after bin i = A_left N_left + A_right N_right.
        let mut right_area = [0f32; BINS];
        let (mut lo, mut hi, mut c) = (
            Vec3::splat(f32::INFINITY),
            Vec3::splat(f32::NEG_INFINITY),
            0usize,
        );
        let mut right_count = [0usize; BINS];
        for i in (1..BINS).rev() {
            lo = lo.min(blo[i]);
            hi = hi.max(bhi[i]);
            c += count[i];
            right_area[i] = half_area(lo, hi);
            right_count[i] = c;
        }
        let (mut lo, mut hi, mut c) = (
            Vec3::splat(f32::INFINITY),
            Vec3::splat(f32::NEG_INFINITY),
            0usize,
        );
        for i in 0..BINS - 1 {
            lo = lo.min(blo[i]);
            hi = hi.max(bhi[i]);
            c += count[i];
            if c == 0 || right_count[i + 1] == 0 {
                continue;
            }
            let cost = half_area(lo, hi) * c as f32 + right_area[i + 1] * right_count[i + 1] as f32;
            if best.is_none_or(|(bc, _, _)| cost < bc) {
                best = Some((cost, axis, i + 1));
            }
        }
    }
    let (pl, ph) = bounds_of(tris, corners);
    let leaf_cost = half_area(pl, ph) * n as f32;
    match best {
        Some((cost, axis, boundary)) => {
            // Traversal cost of one extra node ~ one triangle test.
            if may_leaf && cost + half_area(pl, ph) >= leaf_cost {
                return None;
            }
            let scale = BINS as f32 / extent[axis];
            let mut m = 0;
            for i in 0..n {
                let t = tris[i];
                let b = (((centroid[t as usize][axis] - clo[axis]) * scale) as usize).min(BINS - 1);
                if b < boundary {
                    tris.swap(i, m);
                    m += 1;
                }
            }
            Some(m)
        }
        // All centroids coincide: split by position in the list so the
        // tree still terminates with small leaves.
        None if n > MAX_LEAF => Some(n / 2),
        None => None,
    }
}

/// Squared distance from `p` to the box `[lo, hi]` (0 inside).
#[inline]
pub(crate) fn box_distance_sq(p: Vec3, lo: Vec3, hi: Vec3) -> f32 {
    let d = (lo - p).max(p - hi).max(Vec3::ZERO);
    d.length_squared()
}

/// Closest point on triangle `[a, b, c]` to `p` and its barycentrics, by
/// Voronoi regions (Ericson, Real-Time Collision Detection, 5.1.5).
/// Degenerate triangles fall into the vertex and edge regions, so the
/// division in the face region only happens for positive area.
#[inline]
pub(crate) fn closest_on_triangle(p: Vec3, tri: &[Vec3; 3]) -> (Vec3, [f32; 3]) {
    let [a, b, c] = *tri;
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, [1.0, 0.0, 0.0]);
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, [0.0, 1.0, 0.0]);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let denom = d1 - d3;
        let v = if denom > 0.0 { d1 / denom } else { 0.0 };
        return (a + v * ab, [1.0 - v, v, 0.0]);
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (c, [0.0, 0.0, 1.0]);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let denom = d2 - d6;
        let w = if denom > 0.0 { d2 / denom } else { 0.0 };
        return (a + w * ac, [1.0 - w, 0.0, w]);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let denom = (d4 - d3) + (d5 - d6);
        let w = if denom > 0.0 { (d4 - d3) / denom } else { 0.0 };
        return (b + w * (c - b), [0.0, 1.0 - w, w]);
    }
    let sum = va + vb + vc;
    if !(sum > 0.0) {
        // Degenerate (collinear) triangle that slipped past the edge tests
        // through rounding: take the best of its three edges.
        return closest_on_edges(p, tri);
    }
    let denom = 1.0 / sum;
    let v = vb * denom;
    let w = vc * denom;
    (a + ab * v + ac * w, [1.0 - v - w, v, w])
}

fn closest_on_edges(p: Vec3, tri: &[Vec3; 3]) -> (Vec3, [f32; 3]) {
    let mut best = (tri[0], [1.0, 0.0, 0.0]);
    let mut best_d2 = f32::INFINITY;
    for i in 0..3 {
        let (a, b) = (tri[i], tri[(i + 1) % 3]);
        let ab = b - a;
        let len2 = ab.length_squared();
        let s = if len2 > 0.0 {
            ((p - a).dot(ab) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = a + s * ab;
        let d2 = (p - q).length_squared();
        if d2 < best_d2 {
            let mut bary = [0.0; 3];
            bary[i] = 1.0 - s;
            bary[(i + 1) % 3] = s;
            best = (q, bary);
            best_d2 = d2;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::shapes::{concat, cube, uv_sphere};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_soup(n: usize, seed: u64) -> TriMesh {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        for t in 0..n {
            let c = Vec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            for _ in 0..3 {
                positions.push(
                    c + 0.2
                        * Vec3::new(
                            rng.random_range(-1.0..1.0),
                            rng.random_range(-1.0..1.0),
                            rng.random_range(-1.0..1.0),
                        ),
                );
            }
            let b = 3 * t as u32;
            triangles.push([b, b + 1, b + 2]);
        }
        TriMesh::new(positions, triangles).unwrap()
    }

    #[test]
    fn closest_on_triangle_regions_and_barycentrics() {
        let tri = [Vec3::ZERO, Vec3::X, Vec3::Y];
        let (q, b) = closest_on_triangle(Vec3::new(0.25, 0.25, 3.0), &tri);
        assert!((q - Vec3::new(0.25, 0.25, 0.0)).length() < 1e-6);
        assert!((b[0] - 0.5).abs() < 1e-6 && (b[1] - 0.25).abs() < 1e-6);
        assert_eq!(
            closest_on_triangle(Vec3::new(-1.0, -1.0, 0.0), &tri).1,
            [1.0, 0.0, 0.0]
        );
        let (q, _) = closest_on_triangle(Vec3::new(2.0, 2.0, 0.0), &tri);
        assert!((q - Vec3::new(0.5, 0.5, 0.0)).length() < 1e-6);
        // Degenerate triangles (a point, a segment) give finite answers.
        let (q, b) = closest_on_triangle(Vec3::ONE, &[Vec3::ZERO; 3]);
        assert_eq!(q, Vec3::ZERO);
        assert!((b.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        let (q, _) = closest_on_triangle(
            Vec3::new(0.5, 1.0, 0.0),
            &[Vec3::ZERO, Vec3::X, Vec3::X * 2.0],
        );
        assert!((q - Vec3::new(0.5, 0.0, 0.0)).length() < 1e-6);
        // Barycentrics reproduce the point.
        let t2 = [
            Vec3::new(0.1, 0.2, 0.3),
            Vec3::new(1.0, -0.5, 0.2),
            Vec3::new(0.3, 0.9, -0.4),
        ];
        for p in [
            Vec3::new(0.4, 0.1, 1.0),
            Vec3::new(-2.0, 0.0, 0.0),
            Vec3::new(0.7, 0.7, 0.0),
        ] {
            let (q, b) = closest_on_triangle(p, &t2);
            let r = b[0] * t2[0] + b[1] * t2[1] + b[2] * t2[2];
            assert!((q - r).length() < 1e-5);
        }
    }

    #[test]
    fn bvh_matches_brute_force_on_random_soups_and_shells() {
        let meshes = [
            random_soup(500, 1),
            concat(&[
                uv_sphere(Vec3::ZERO, 1.0, 24, 12),
                cube(Vec3::new(1.5, 0.0, 0.0), 0.5, false),
            ]),
            random_soup(3, 2),
        ];
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for m in &meshes {
            let bvh = Bvh::build(m);
            assert_eq!(bvh.triangle_count(), m.triangles.len());
            let queries: Vec<Vec3> = (0..400)
                .map(|_| {
                    Vec3::new(
                        rng.random_range(-2.0..2.0),
                        rng.random_range(-2.0..2.0),
                        rng.random_range(-2.0..2.0),
                    )
                })
                .collect();
            let fast = bvh.closest_points(&queries).unwrap();
            for (q, f) in queries.iter().zip(&fast) {
                let slow = closest_point_brute_force(m, *q);
                assert!(
                    (f.distance - slow.distance).abs() <= 1e-6 * (1.0 + slow.distance),
                    "{f:?} vs {slow:?}"
                );
                // Point, barycentrics and triangle agree with each other.
                let c = m.corners(f.triangle as usize);
                let r = f.barycentric[0] * c[0] + f.barycentric[1] * c[1] + f.barycentric[2] * c[2];
                assert!((r - f.point).length() < 1e-5);
                assert!(((*q - f.point).length() - f.distance).abs() < 1e-5);
                if f.triangle == slow.triangle {
                    assert!((f.point - slow.point).length() < 1e-6);
                }
            }
        }
        assert!(Bvh::build(&meshes[0]).closest_points(&[Vec3::NAN]).is_err());
    }

    #[test]
    fn batch_queries_are_identical_on_one_and_two_threads() {
        let m = random_soup(2000, 4);
        let bvh = Bvh::build(&m);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let q: Vec<Vec3> = (0..5000)
            .map(|_| Vec3::new(rng.random(), rng.random(), rng.random()))
            .collect();
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| bvh.closest_points(&q).unwrap())
        };
        assert_eq!(run(1), run(2));
    }
}
