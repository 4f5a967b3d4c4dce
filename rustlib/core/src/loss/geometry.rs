//! Geometric losses on vertex positions, each with its gradient, generic
//! over [`Real`] so gradient checks run in f64.
//!
//! Points are `[T; 3]` in the mesh's space. Matching steps (nearest
//! neighbours, closest points) run on an f32 copy through the `mesh`
//! module's kd-tree and BVH; distances and gradients are then evaluated in
//! `T` with the matches held fixed, which is the exact gradient wherever the
//! matches are unique (envelope theorem: each match minimises the distance).
//! Sums accumulate in f64 in a fixed order (deterministic).

use glam::Vec3;

use crate::error::{Error, Result};
use crate::mesh::{Bvh, KdTree, Neighbours, SurfaceAnchors, TriMesh};
use crate::real::Real;

type P<T> = [T; 3];

#[inline]
fn sub<T: Real>(a: P<T>, b: P<T>) -> P<T> {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
fn dot<T: Real>(a: P<T>, b: P<T>) -> T {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
fn cross<T: Real>(a: P<T>, b: P<T>) -> P<T> {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
fn scale<T: Real>(a: P<T>, s: T) -> P<T> {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
fn add_to<T: Real>(acc: &mut P<T>, v: P<T>) {
    acc[0] += v[0];
    acc[1] += v[1];
    acc[2] += v[2];
}
fn to_vec3<T: Real>(p: &[P<T>]) -> Vec<Vec3> {
    p.iter()
        .map(|q| Vec3::new(q[0].to64() as f32, q[1].to64() as f32, q[2].to64() as f32))
        .collect()
}
fn check_finite<T: Real>(p: &[P<T>], what: &str) -> Result<()> {
    if let Some(i) = p.iter().position(|q| q.iter().any(|c| !c.is_finite())) {
        return Err(Error::input(format!(
            "{what} {i} has a non-finite coordinate"
        )));
    }
    Ok(())
}
fn check_nonempty<T>(p: &[T], what: &str) -> Result<()> {
    if p.is_empty() {
        return Err(Error::input(format!(
            "{what} is empty; the loss needs at least one point"
        )));
    }
    Ok(())
}

/// Nearest-neighbour matches of a symmetric Chamfer distance.
#[derive(Debug, Clone, PartialEq)]
pub struct ChamferMatch {
    /// For each point of `a`, its nearest point in `b`.
    pub a_to_b: Vec<u32>,
    /// For each point of `b`, its nearest point in `a`.
    pub b_to_a: Vec<u32>,
}

/// 3D Chamfer distance, squared and symmetric-mean:
/// `1/|A| sum_a min_b |a - b|^2 + 1/|B| sum_b min_a |a - b|^2`.
/// Returns the value and the matches [`chamfer_backward`] needs.
pub fn chamfer_forward<T: Real>(a: &[P<T>], b: &[P<T>]) -> Result<(T, ChamferMatch)> {
    check_nonempty(a, "point set a")?;
    check_nonempty(b, "point set b")?;
    check_finite(a, "point a")?;
    check_finite(b, "point b")?;
    let (a32, b32) = (to_vec3(a), to_vec3(b));
    let a_to_b = KdTree::build(&b32)?.knn(&a32, 1)?.indices;
    let b_to_a = KdTree::build(&a32)?.knn(&b32, 1)?.indices;
    let mut sa = 0f64;
    for (p, &j) in a.iter().zip(&a_to_b) {
        let d = sub(*p, b[j as usize]);
        sa += dot(d, d).to64();
    }
    let mut sb = 0f64;
    for (q, &i) in b.iter().zip(&b_to_a) {
        let d = sub(*q, a[i as usize]);
        sb += dot(d, d).to64();
    }
    let value = T::of(sa / a.len() as f64 + sb / b.len() as f64);
    Ok((value, ChamferMatch { a_to_b, b_to_a }))
}

/// Backward of [`chamfer_forward`]: `(d/da, d/db)` scaled by `d_value`.
pub fn chamfer_backward<T: Real>(
    a: &[P<T>],
    b: &[P<T>],
    m: &ChamferMatch,
    d_value: T,
) -> Result<(Vec<P<T>>, Vec<P<T>>)> {
    if m.a_to_b.len() != a.len() || m.b_to_a.len() != b.len() {
        return Err(Error::input(
            "Chamfer matches do not fit these point sets; rerun chamfer_forward on them",
        ));
    }
    let mut ga = vec![[T::zero(); 3]; a.len()];
    let mut gb = vec![[T::zero(); 3]; b.len()];
    let wa = d_value * T::of(2.0 / a.len() as f64);
    for (i, &j) in m.a_to_b.iter().enumerate() {
        let g = scale(sub(a[i], b[j as usize]), wa);
        add_to(&mut ga[i], g);
        add_to(&mut gb[j as usize], scale(g, -T::one()));
    }
    let wb = d_value * T::of(2.0 / b.len() as f64);
    for (j, &i) in m.b_to_a.iter().enumerate() {
        let g = scale(sub(b[j], a[i as usize]), wb);
        add_to(&mut gb[j], g);
        add_to(&mut ga[i as usize], scale(g, -T::one()));
    }
    Ok((ga, gb))
}

/// Matches of the bidirectional point-to-mesh distance.
#[derive(Debug, Clone, PartialEq)]
pub struct PointMeshMatch {
    /// For each point, the closest triangle of the mesh...
    pub triangle: Vec<u32>,
    /// ...and the barycentrics of the closest point on it (held fixed),
    /// computed in the loss's scalar type.
    pub barycentric: Vec<[f64; 3]>,
    /// For each mesh surface sample, its nearest point.
    pub sample_to_point: Vec<u32>,
}

/// Bidirectional point-to-mesh distance, SFG Eq. 9:
/// `1/N sum_p min_f d^2(p, f) + 1/M sum_s min_p |s - p|^2`, where the first
/// term takes each point to its closest point on the mesh and the second
/// (the paper's mesh-to-point term, sum over faces) takes fixed
/// area-weighted surface samples `s` of the mesh ([`SurfaceAnchors`],
/// Eq. 10-11) to their nearest point. `mesh_positions` are the current
/// vertices of `triangles`; `samples` must be sampled on that mesh.
pub fn point_mesh_forward<T: Real>(
    points: &[P<T>],
    mesh_positions: &[P<T>],
    triangles: &[[u32; 3]],
    samples: &SurfaceAnchors,
) -> Result<(T, PointMeshMatch)> {
    check_nonempty(points, "point set")?;
    check_finite(points, "point")?;
    check_finite(mesh_positions, "mesh vertex")?;
    samples.check_vertex_count(mesh_positions.len())?;
    if samples.is_empty() {
        return Err(Error::input(
            "point-to-mesh distance needs at least one surface sample",
        ));
    }
    let mesh = TriMesh::new(to_vec3(mesh_positions), triangles.to_vec())?;
    let hits = Bvh::build(&mesh).closest_points(&to_vec3(points))?;
    let mut triangle = Vec::with_capacity(points.len());
    let mut barycentric = Vec::with_capacity(points.len());
    let mut s1 = 0f64;
    for (p, h) in points.iter().zip(&hits) {
        // The BVH picks the triangle in f32; the closest point on it is
        // recomputed in T so the value is exact to T's precision.
        let tri = triangles[h.triangle as usize];
        let b = closest_barycentric(*p, tri.map(|v| mesh_positions[v as usize]));
        let c = closest_point(mesh_positions, tri, b);
        let d = sub(*p, c);
        s1 += dot(d, d).to64();
        triangle.push(h.triangle);
        barycentric.push(b);
    }
    let sample_pos = samples.positions_real(mesh_positions);
    let sample_to_point = KdTree::build(&to_vec3(points))?
        .knn(&to_vec3(&sample_pos), 1)?
        .indices;
    let mut s2 = 0f64;
    for (s, &i) in sample_pos.iter().zip(&sample_to_point) {
        let d = sub(*s, points[i as usize]);
        s2 += dot(d, d).to64();
    }
    let value = T::of(s1 / points.len() as f64 + s2 / samples.len() as f64);
    Ok((
        value,
        PointMeshMatch {
            triangle,
            barycentric,
            sample_to_point,
        },
    ))
}

/// Barycentrics of the closest point on triangle `t` to `p`, in T (Ericson,
/// Real-Time Collision Detection 5.1.5; the f32 twin is in `mesh::bvh`).
fn closest_barycentric<T: Real>(p: P<T>, t: [P<T>; 3]) -> [f64; 3] {
    let (z, o) = (T::zero(), T::one());
    let (a, b, c) = (t[0], t[1], t[2]);
    let (ab, ac, ap) = (sub(b, a), sub(c, a), sub(p, a));
    let (d1, d2) = (dot(ab, ap), dot(ac, ap));
    if d1 <= z && d2 <= z {
        return [1.0, 0.0, 0.0];
    }
    let bp = sub(p, b);
    let (d3, d4) = (dot(ab, bp), dot(ac, bp));
    if d3 >= z && d4 <= d3 {
        return [0.0, 1.0, 0.0];
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= z && d1 >= z && d3 <= z {
        let v = if d1 - d3 > z { d1 / (d1 - d3) } else { z };
        return [(o - v).to64(), v.to64(), 0.0];
    }
    let cp = sub(p, c);
    let (d5, d6) = (dot(ab, cp), dot(ac, cp));
    if d6 >= z && d5 <= d6 {
        return [0.0, 0.0, 1.0];
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= z && d2 >= z && d6 <= z {
        let w = if d2 - d6 > z { d2 / (d2 - d6) } else { z };
        return [(o - w).to64(), 0.0, w.to64()];
    }
    let va = d3 * d6 - d5 * d4;
    if va <= z && d4 - d3 >= z && d5 - d6 >= z {
        let den = (d4 - d3) + (d5 - d6);
        let w = if den > z { (d4 - d3) / den } else { z };
        return [0.0, (o - w).to64(), w.to64()];
    }
    let sum = va + vb + vc;
    if !(sum > z) {
        return [1.0, 0.0, 0.0];
    }
    let (v, w) = (vb / sum, vc / sum);
    [(o - v - w).to64(), v.to64(), w.to64()]
}

fn closest_point<T: Real>(pos: &[P<T>], tri: [u32; 3], b: [f64; 3]) -> P<T> {
    let mut c = [T::zero(); 3];
    for k in 0..3 {
        add_to(&mut c, scale(pos[tri[k] as usize], T::of(b[k])));
    }
    c
}

/// Backward of [`point_mesh_forward`] with the matches (closest triangles,
/// their barycentrics, nearest points) held fixed: returns
/// `(d/d points, d/d mesh vertices)` scaled by `d_value`.
pub fn point_mesh_backward<T: Real>(
    points: &[P<T>],
    mesh_positions: &[P<T>],
    triangles: &[[u32; 3]],
    samples: &SurfaceAnchors,
    m: &PointMeshMatch,
    d_value: T,
) -> Result<(Vec<P<T>>, Vec<P<T>>)> {
    if m.triangle.len() != points.len() || m.sample_to_point.len() != samples.len() {
        return Err(Error::input(
            "point-to-mesh matches do not fit these inputs; rerun point_mesh_forward",
        ));
    }
    let mut gp = vec![[T::zero(); 3]; points.len()];
    let mut gv = vec![[T::zero(); 3]; mesh_positions.len()];
    let w1 = d_value * T::of(2.0 / points.len() as f64);
    for (i, p) in points.iter().enumerate() {
        let tri = *triangles.get(m.triangle[i] as usize).ok_or_else(|| {
            Error::input("point-to-mesh match names a triangle the mesh does not have")
        })?;
        let b = m.barycentric[i];
        let g = scale(sub(*p, closest_point(mesh_positions, tri, b)), w1);
        add_to(&mut gp[i], g);
        for k in 0..3 {
            add_to(&mut gv[tri[k] as usize], scale(g, -T::of(b[k])));
        }
    }
    let sample_pos = samples.positions_real(mesh_positions);
    let w2 = d_value * T::of(2.0 / samples.len() as f64);
    let mut g_samples = vec![[T::zero(); 3]; samples.len()];
    for (n, &i) in m.sample_to_point.iter().enumerate() {
        let g = scale(sub(sample_pos[n], points[i as usize]), w2);
        g_samples[n] = g;
        add_to(&mut gp[i as usize], scale(g, -T::one()));
    }
    samples.backward_real(&g_samples, &mut gv)?;
    Ok((gp, gv))
}

fn check_same_len<T>(a: &[T], b: &[T]) -> Result<()> {
    if a.len() != b.len() {
        return Err(Error::input(format!(
            "rest and current positions differ in length ({} vs {}); pass the same mesh's vertices",
            a.len(),
            b.len()
        )));
    }
    Ok(())
}

fn check_index(i: u32, n: usize, what: &str) -> Result<usize> {
    if (i as usize) < n {
        Ok(i as usize)
    } else {
        Err(Error::input(format!(
            "{what} refers to vertex {i}, but there are only {n}"
        )))
    }
}

/// ARAP in the rotation-free edge-length form (the "classic edge form" of
/// issue 3; SFG's L_arap, ref. [43]):
/// `1/|E| sum_{(i,j) in E} (|v_i - v_j| - |r_i - r_j|)^2`, with `r` the rest
/// positions. Value and gradient w.r.t. `current`. Zero-length current
/// edges contribute their value but no gradient (the direction is undefined).
pub fn arap_edge_lengths<T: Real>(
    rest: &[P<T>],
    current: &[P<T>],
    edges: &[[u32; 2]],
) -> Result<(T, Vec<P<T>>)> {
    check_same_len(rest, current)?;
    check_nonempty(edges, "edge list")?;
    let n = current.len();
    let mut grad = vec![[T::zero(); 3]; n];
    let mut sum = 0f64;
    let w = T::of(1.0 / edges.len() as f64);
    for e in edges {
        let (i, j) = (check_index(e[0], n, "edge")?, check_index(e[1], n, "edge")?);
        let r = sub(rest[i], rest[j]);
        let d = sub(current[i], current[j]);
        let (l0, l) = (dot(r, r).sqrt(), dot(d, d).sqrt());
        let diff = l - l0;
        sum += (diff * diff).to64();
        if l > T::zero() {
            let g = scale(d, T::of(2.0) * diff * w / l);
            add_to(&mut grad[i], g);
            add_to(&mut grad[j], scale(g, -T::one()));
        }
    }
    Ok((T::of(sum / edges.len() as f64), grad))
}

/// MorphGS's ARAP on canonical nearest-neighbour pairs (appendix Eq. 5,
/// without its weight lambda_arap, which the caller applies):
/// `1/K sum_k 1/|N(k)| sum_{n in N(k)} log(1 + | |c_k - c_n| - |v_k - v_n| |)`,
/// with `N(k)` from [`KdTree::self_neighbourhoods`] on the canonical
/// centres `c`. The log form caps large discrepancies. Value and gradient
/// w.r.t. `posed`; at an exact zero discrepancy the subgradient 0 is used.
pub fn arap_log_knn<T: Real>(
    canonical: &[P<T>],
    posed: &[P<T>],
    neighbours: &Neighbours,
) -> Result<(T, Vec<P<T>>)> {
    check_same_len(canonical, posed)?;
    check_nonempty(posed, "posed point set")?;
    let (n, k) = (posed.len(), neighbours.k);
    if k == 0 || neighbours.indices.len() != n * k {
        return Err(Error::input(format!(
            "neighbourhoods cover {} entries, expected {n} points x k = {k}; build them on these canonical points",
            neighbours.indices.len()
        )));
    }
    let mut grad = vec![[T::zero(); 3]; n];
    let mut sum = 0f64;
    let w = T::of(1.0 / (n * k) as f64);
    for p in 0..n {
        for &q in neighbours.of(p) {
            let q = check_index(q, n, "neighbourhood")?;
            let r = sub(canonical[p], canonical[q]);
            let d = sub(posed[p], posed[q]);
            let (l0, l) = (dot(r, r).sqrt(), dot(d, d).sqrt());
            let x = l0 - l;
            sum += (T::one() + x.abs()).ln().to64();
            if l > T::zero() && x != T::zero() {
                // d/dl log(1 + |l0 - l|) = -sign(l0 - l) / (1 + |l0 - l|)
                let dl = -x.signum() / (T::one() + x.abs());
                let g = scale(d, dl * w / l);
                add_to(&mut grad[p], g);
                add_to(&mut grad[q], scale(g, -T::one()));
            }
        }
    }
    Ok((T::of(sum / (n * k) as f64), grad))
}

/// Normal consistency: `1/|P| sum_{(f,g) in P} (1 - n_f . n_g)` over pairs of
/// faces sharing a manifold edge ([`crate::mesh::Topology::interior_face_pairs`]),
/// with `n` the unit face normals. Value and gradient w.r.t. `positions`;
/// faces of zero area contribute their value but no gradient.
pub fn normal_consistency<T: Real>(
    positions: &[P<T>],
    triangles: &[[u32; 3]],
    face_pairs: &[[u32; 2]],
) -> Result<(T, Vec<P<T>>)> {
    check_nonempty(face_pairs, "face pair list")?;
    let nv = positions.len();
    for t in triangles {
        for &v in t {
            check_index(v, nv, "triangle")?;
        }
    }
    // Unnormalised normals c = (b - a) x (c - a) and their lengths.
    let raw: Vec<P<T>> = triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|v| positions[v as usize]);
            cross(sub(b, a), sub(c, a))
        })
        .collect();
    let len: Vec<T> = raw.iter().map(|c| dot(*c, *c).sqrt()).collect();
    let unit: Vec<P<T>> = raw
        .iter()
        .zip(&len)
        .map(|(c, &l)| {
            if l > T::zero() {
                scale(*c, T::one() / l)
            } else {
                [T::zero(); 3]
            }
        })
        .collect();
    let mut d_raw = vec![[T::zero(); 3]; triangles.len()];
    let mut sum = 0f64;
    let w = T::of(1.0 / face_pairs.len() as f64);
    for pair in face_pairs {
        let (f, g) = (pair[0] as usize, pair[1] as usize);
        if f >= triangles.len() || g >= triangles.len() {
            return Err(Error::input(format!(
                "face pair {pair:?} refers to a face the mesh does not have"
            )));
        }
        let cos = dot(unit[f], unit[g]);
        sum += (T::one() - cos).to64();
        // d cos / d c_f = (n_g - cos n_f) / |c_f|, and symmetrically.
        for (a, b) in [(f, g), (g, f)] {
            if len[a] > T::zero() {
                let gdir = sub(unit[b], scale(unit[a], cos));
                add_to(&mut d_raw[a], scale(gdir, -w / len[a]));
            }
        }
    }
    let mut grad = vec![[T::zero(); 3]; nv];
    for (t, tri) in triangles.iter().enumerate() {
        let [a, b, c] = tri.map(|v| positions[v as usize]);
        let (e1, e2) = (sub(b, a), sub(c, a));
        let g = d_raw[t];
        // c = e1 x e2: dL/de1 = e2 x g, dL/de2 = g x e1.
        let g1 = cross(e2, g);
        let g2 = cross(g, e1);
        add_to(&mut grad[tri[1] as usize], g1);
        add_to(&mut grad[tri[2] as usize], g2);
        add_to(
            &mut grad[tri[0] as usize],
            scale([g1[0] + g2[0], g1[1] + g2[1], g1[2] + g2[2]], -T::one()),
        );
    }
    Ok((T::of(sum / face_pairs.len() as f64), grad))
}

/// Uniform-Laplacian smoothness: `1/V sum_i |v_i - mean_{j in N(i)} v_j|^2`
/// over vertices with a non-empty one-ring, given as CSR `(offsets,
/// neighbours)` ([`crate::mesh::Topology::one_rings`]). Value and gradient.
pub fn laplacian_smoothness<T: Real>(
    positions: &[P<T>],
    ring_offsets: &[u32],
    ring_neighbours: &[u32],
) -> Result<(T, Vec<P<T>>)> {
    let n = positions.len();
    check_nonempty(positions, "vertex set")?;
    if ring_offsets.len() != n + 1
        || ring_offsets.last().copied().unwrap_or(0) as usize != ring_neighbours.len()
    {
        return Err(Error::input(
            "one-ring offsets do not fit the vertex count; build them with Topology on this mesh",
        ));
    }
    let mut grad = vec![[T::zero(); 3]; n];
    let mut sum = 0f64;
    let w = T::of(1.0 / n as f64);
    for i in 0..n {
        let (s, e) = (ring_offsets[i] as usize, ring_offsets[i + 1] as usize);
        if s >= e || e > ring_neighbours.len() {
            continue;
        }
        let inv = T::of(1.0 / (e - s) as f64);
        let mut mean = [T::zero(); 3];
        for &j in &ring_neighbours[s..e] {
            add_to(
                &mut mean,
                scale(positions[check_index(j, n, "one-ring")?], inv),
            );
        }
        let delta = sub(positions[i], mean);
        sum += dot(delta, delta).to64();
        let g = scale(delta, T::of(2.0) * w);
        add_to(&mut grad[i], g);
        for &j in &ring_neighbours[s..e] {
            add_to(&mut grad[j as usize], scale(g, -inv));
        }
    }
    Ok((T::of(sum / n as f64), grad))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::shapes::uv_sphere;
    use crate::mesh::Topology;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_points(n: usize, seed: u64, spread: f64) -> Vec<[f64; 3]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                [
                    rng.random_range(-spread..spread),
                    rng.random_range(-spread..spread),
                    rng.random_range(-spread..spread),
                ]
            })
            .collect()
    }
    fn flat(p: &[[f64; 3]]) -> Vec<f64> {
        p.iter().flatten().copied().collect()
    }
    fn unflat(x: &[f64]) -> Vec<[f64; 3]> {
        x.chunks(3).map(|c| [c[0], c[1], c[2]]).collect()
    }
    fn jittered_sphere(seed: u64) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let s = uv_sphere(Vec3::ZERO, 1.0, 8, 5);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let p = s
            .positions
            .iter()
            .map(|v| {
                [
                    v.x as f64 + rng.random_range(-0.05..0.05),
                    v.y as f64 + rng.random_range(-0.05..0.05),
                    v.z as f64 + rng.random_range(-0.05..0.05),
                ]
            })
            .collect();
        (p, s.triangles)
    }

    #[test]
    fn chamfer_value_and_gradient() {
        let a = random_points(30, 1, 1.0);
        let b = random_points(20, 2, 1.0);
        let (v, m) = chamfer_forward(&a, &b).unwrap();
        // Value against an all-pairs minimum.
        let min_sq = |p: &[f64; 3], set: &[[f64; 3]]| {
            set.iter()
                .map(|q| dot(sub(*p, *q), sub(*p, *q)))
                .fold(f64::INFINITY, f64::min)
        };
        let expect = a.iter().map(|p| min_sq(p, &b)).sum::<f64>() / 30.0
            + b.iter().map(|q| min_sq(q, &a)).sum::<f64>() / 20.0;
        assert!((v - expect).abs() < 1e-12);
        let (ga, gb) = chamfer_backward(&a, &b, &m, 1.0).unwrap();
        let mut x = flat(&a);
        x.extend(flat(&b));
        let numeric = numeric_gradient(
            &mut |x| {
                chamfer_forward(&unflat(&x[..90]), &unflat(&x[90..]))
                    .unwrap()
                    .0
            },
            &x,
            1e-6,
        );
        let mut analytic = flat(&ga);
        analytic.extend(flat(&gb));
        assert!(max_relative_error(&analytic, &numeric) < 1e-6);
        assert_eq!(chamfer_forward(&a, &a).unwrap().0, 0.0);
        assert!(chamfer_forward::<f64>(&a, &[]).is_err());
    }

    #[test]
    fn point_mesh_value_and_gradient_to_points_and_vertices() {
        let (verts, tris) = jittered_sphere(3);
        let mesh32 = TriMesh::new(to_vec3(&verts), tris.clone()).unwrap();
        let samples = SurfaceAnchors::sample(&mesh32, 40, 5).unwrap();
        let points = random_points(25, 4, 1.3);
        let (v, m) = point_mesh_forward(&points, &verts, &tris, &samples).unwrap();
        assert!(v > 0.0);
        let (gp, gv) = point_mesh_backward(&points, &verts, &tris, &samples, &m, 1.0).unwrap();
        let np = points.len() * 3;
        let mut x = flat(&points);
        x.extend(flat(&verts));
        let numeric = numeric_gradient(
            &mut |x| {
                point_mesh_forward(&unflat(&x[..np]), &unflat(&x[np..]), &tris, &samples)
                    .unwrap()
                    .0
            },
            &x,
            1e-6,
        );
        let mut analytic = flat(&gp);
        analytic.extend(flat(&gv));
        let worst = (0..analytic.len())
            .max_by(|&i, &j| {
                (analytic[i] - numeric[i])
                    .abs()
                    .total_cmp(&(analytic[j] - numeric[j]).abs())
            })
            .unwrap();
        assert!(
            max_relative_error(&analytic, &numeric) < 1e-5,
            "{} at {worst} of {np}: {} vs {}",
            max_relative_error(&analytic, &numeric),
            analytic[worst],
            numeric[worst]
        );
        // Points on the surface itself give a (near) zero first term.
        let on = samples.positions_real(&verts);
        let (v0, _) = point_mesh_forward(&on, &verts, &tris, &samples).unwrap();
        assert!(v0 < 1e-10, "{v0}");
    }

    #[test]
    fn arap_forms_value_and_gradient() {
        let (rest, tris) = jittered_sphere(6);
        let mesh32 = TriMesh::new(to_vec3(&rest), tris).unwrap();
        let edges = Topology::build(&mesh32).edges;
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let cur: Vec<[f64; 3]> = rest
            .iter()
            .map(|p| {
                [
                    p[0] * 1.1 + rng.random_range(-0.1..0.1),
                    p[1] + rng.random_range(-0.1..0.1),
                    p[2] * 0.9,
                ]
            })
            .collect();
        let (v, g) = arap_edge_lengths(&rest, &cur, &edges).unwrap();
        assert!(v > 0.0);
        let numeric = numeric_gradient(
            &mut |x| arap_edge_lengths(&rest, &unflat(x), &edges).unwrap().0,
            &flat(&cur),
            1e-6,
        );
        assert!(max_relative_error(&flat(&g), &numeric) < 1e-6);
        // Rigid motion costs nothing.
        let rigid: Vec<[f64; 3]> = rest
            .iter()
            .map(|p| [-p[1] + 3.0, p[0], p[2] - 1.0])
            .collect();
        assert!(arap_edge_lengths(&rest, &rigid, &edges).unwrap().0 < 1e-20);

        let nb = KdTree::build(&to_vec3(&rest))
            .unwrap()
            .self_neighbourhoods(5)
            .unwrap();
        let (v, g) = arap_log_knn(&rest, &cur, &nb).unwrap();
        assert!(v > 0.0);
        let numeric = numeric_gradient(
            &mut |x| arap_log_knn(&rest, &unflat(x), &nb).unwrap().0,
            &flat(&cur),
            1e-7,
        );
        assert!(max_relative_error(&flat(&g), &numeric) < 1e-6);
        assert!(arap_log_knn(&rest, &rigid, &nb).unwrap().0 < 1e-12);
        // log(1 + |d|) grows slower than d^2 for a large discrepancy.
        let far: Vec<[f64; 3]> = rest
            .iter()
            .map(|p| [p[0] * 10.0, p[1] * 10.0, p[2] * 10.0])
            .collect();
        let (vl, _) = arap_log_knn(&rest, &far, &nb).unwrap();
        let (ve, _) = arap_edge_lengths(&rest, &far, &edges).unwrap();
        assert!(vl < ve);
    }

    #[test]
    fn normal_consistency_and_laplacian_value_and_gradient() {
        let (p, tris) = jittered_sphere(8);
        let mesh32 = TriMesh::new(to_vec3(&p), tris.clone()).unwrap();
        let topo = Topology::build(&mesh32);
        let pairs = topo.interior_face_pairs();
        let (v, g) = normal_consistency(&p, &tris, &pairs).unwrap();
        assert!(v > 0.0);
        let numeric = numeric_gradient(
            &mut |x| normal_consistency(&unflat(x), &tris, &pairs).unwrap().0,
            &flat(&p),
            1e-6,
        );
        assert!(max_relative_error(&flat(&g), &numeric) < 1e-6);
        // A flat fan has zero normal-consistency cost.
        let plane: Vec<[f64; 3]> = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
        ];
        assert!(
            normal_consistency(&plane, &[[0, 1, 2], [0, 2, 3]], &[[0, 1]])
                .unwrap()
                .0
                .abs()
                < 1e-15
        );

        let (off, nbr) = topo.one_rings();
        let (v, g) = laplacian_smoothness(&p, off, nbr).unwrap();
        assert!(v > 0.0);
        let numeric = numeric_gradient(
            &mut |x| laplacian_smoothness(&unflat(x), off, nbr).unwrap().0,
            &flat(&p),
            1e-6,
        );
        assert!(max_relative_error(&flat(&g), &numeric) < 1e-6);
        assert!(laplacian_smoothness(&p, &off[1..], nbr).is_err());
    }

    #[test]
    fn f32_and_f64_agree() {
        let (p, tris) = jittered_sphere(9);
        let p32: Vec<[f32; 3]> = p.iter().map(|q| q.map(|c| c as f32)).collect();
        let topo = Topology::build(&TriMesh::new(to_vec3(&p), tris.clone()).unwrap());
        let pairs = topo.interior_face_pairs();
        let (v64, _) = normal_consistency(&p, &tris, &pairs).unwrap();
        let (v32, _) = normal_consistency(&p32, &tris, &pairs).unwrap();
        assert!((v64 - v32 as f64).abs() < 1e-5);
    }
}
