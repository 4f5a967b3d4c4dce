//! Face and vertex normals, triangle areas, and area-weighted barycentric
//! surface anchors (SFG paper, Eq. 10-11).

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::TriMesh;
use crate::error::{Error, Result};
use crate::real::Real;

/// Twice the vector area of triangle `t`: `(b - a) x (c - a)`, whose length
/// is twice the area and whose direction is the counter-clockwise normal.
fn doubled_vector_area(mesh: &TriMesh, t: usize) -> Vec3 {
    let [a, b, c] = mesh.corners(t);
    (b - a).cross(c - a)
}

/// Unit normal of every triangle (counter-clockwise winding faces the
/// viewer); zero for degenerate (zero-area) triangles.
pub fn face_normals(mesh: &TriMesh) -> Vec<Vec3> {
    (0..mesh.triangles.len())
        .map(|t| doubled_vector_area(mesh, t).normalize_or_zero())
        .collect()
}

/// Area of every triangle, `|(b - a) x (c - a)| / 2`.
pub fn triangle_areas(mesh: &TriMesh) -> Vec<f32> {
    (0..mesh.triangles.len())
        .map(|t| 0.5 * doubled_vector_area(mesh, t).length())
        .collect()
}

/// Area-weighted unit vertex normals: the normalised sum of the vector areas
/// of the triangles around each vertex (so large faces count more and
/// degenerate faces not at all). Vertices used by no face, or whose faces
/// cancel, get zero. Accumulates in f64 in triangle order (deterministic).
pub fn vertex_normals(mesh: &TriMesh) -> Vec<Vec3> {
    let mut sum = vec![glam::DVec3::ZERO; mesh.positions.len()];
    for (t, tri) in mesh.triangles.iter().enumerate() {
        let n = doubled_vector_area(mesh, t).as_dvec3();
        for &v in tri {
            sum[v as usize] += n;
        }
    }
    sum.into_iter()
        .map(|n| n.normalize_or_zero().as_vec3())
        .collect()
}

/// Fixed points on a mesh surface: for anchor `n`, a triangle and its
/// barycentric coordinates. Sampled once on the static mesh and reused
/// every optimisation step, so the same material points are tracked as the
/// mesh deforms (SFG "consistent surface sampling", Eq. 10-11).
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceAnchors {
    /// Triangle of each anchor.
    pub triangle: Vec<u32>,
    /// Barycentric coordinates of each anchor (sum to 1), weights of the
    /// triangle's corners in `vertices` order.
    pub barycentric: Vec<[f32; 3]>,
    /// The triangle's corner vertex indices (the paper's alpha_n), so
    /// [`SurfaceAnchors::positions`] needs only the vertex positions.
    pub vertices: Vec<[u32; 3]>,
    /// Vertex count of the mesh the anchors were sampled on.
    pub vertex_count: usize,
}

impl SurfaceAnchors {
    /// Samples `count` anchors uniformly by area: triangle `t` with
    /// probability `area_t / total`, barycentrics
    /// `(1 - sqrt(u), sqrt(u) (1 - v), sqrt(u) v)` with `u, v ~ U(0, 1)`
    /// (SFG Eq. 10; the paper's `sqrt(uv)` in the last slot is a typo for
    /// `sqrt(u) v`, the form that is uniform over the triangle and sums to 1).
    /// Deterministic for a given `seed` (ChaCha8).
    ///
    /// Errors if `count` is 0 or the mesh has no area.
    pub fn sample(mesh: &TriMesh, count: usize, seed: u64) -> Result<Self> {
        if count == 0 {
            return Err(Error::input("surface anchor count must be at least 1"));
        }
        let areas = triangle_areas(mesh);
        let mut cumulative = Vec::with_capacity(areas.len());
        let mut total = 0f64;
        for &a in &areas {
            total += a as f64;
            cumulative.push(total);
        }
        if !(total > 0.0 && total.is_finite()) {
            return Err(Error::input(
                "cannot sample surface anchors: every triangle has zero area (the mesh is degenerate)",
            ));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut triangle = Vec::with_capacity(count);
        let mut barycentric = Vec::with_capacity(count);
        let mut vertices = Vec::with_capacity(count);
        for _ in 0..count {
            let r = rng.random::<f64>() * total;
            // First triangle whose cumulative area exceeds r; zero-area
            // triangles have empty intervals and are never chosen.
            let t = cumulative.partition_point(|&c| c <= r).min(areas.len() - 1);
            let (u, v): (f32, f32) = (rng.random(), rng.random());
            let su = u.sqrt();
            triangle.push(t as u32);
            barycentric.push([1.0 - su, su * (1.0 - v), su * v]);
            vertices.push(mesh.triangles[t]);
        }
        Ok(Self {
            triangle,
            barycentric,
            vertices,
            vertex_count: mesh.positions.len(),
        })
    }

    /// Number of anchors.
    pub fn len(&self) -> usize {
        self.triangle.len()
    }

    /// True if there are no anchors.
    pub fn is_empty(&self) -> bool {
        self.triangle.is_empty()
    }

    /// Checks that `vertex_count` matches the mesh the anchors were sampled on.
    pub fn check_vertex_count(&self, vertex_count: usize) -> Result<()> {
        if vertex_count != self.vertex_count {
            return Err(Error::input(format!(
                "surface anchors were sampled on a mesh of {} vertices but positions for {vertex_count} were given; \
                 pass the deformed positions of the same mesh",
                self.vertex_count
            )));
        }
        Ok(())
    }

    /// Anchor positions on the (deformed) mesh, SFG Eq. 11:
    /// `p_n = sum_j beta_n^j v_{alpha_n^j}`. `mesh_positions` must be the
    /// positions of the sampled mesh (see [`Self::check_vertex_count`]);
    /// an anchor whose vertex is missing comes out NaN rather than panicking.
    pub fn positions(&self, mesh_positions: &[Vec3]) -> Vec<Vec3> {
        self.vertices
            .iter()
            .zip(&self.barycentric)
            .map(|(vs, b)| {
                let mut p = Vec3::ZERO;
                for j in 0..3 {
                    p += b[j]
                        * mesh_positions
                            .get(vs[j] as usize)
                            .copied()
                            .unwrap_or(Vec3::NAN);
                }
                p
            })
            .collect()
    }

    /// Backward of [`Self::positions`]: scatters `d_anchor` (d loss / d anchor
    /// position) to d loss / d vertex position, `d v_j += beta_n^j d p_n`.
    /// Accumulates serially in anchor order (deterministic). Errors if the
    /// gradient length differs from the anchor count.
    pub fn backward(&self, d_anchor: &[Vec3], vertex_count: usize) -> Result<Vec<Vec3>> {
        self.check_vertex_count(vertex_count)?;
        if d_anchor.len() != self.len() {
            return Err(Error::input(format!(
                "anchor gradient has {} entries but there are {} anchors",
                d_anchor.len(),
                self.len()
            )));
        }
        let mut d_vertex = vec![Vec3::ZERO; vertex_count];
        for ((vs, b), g) in self.vertices.iter().zip(&self.barycentric).zip(d_anchor) {
            for j in 0..3 {
                d_vertex[vs[j] as usize] += b[j] * *g;
            }
        }
        Ok(d_vertex)
    }

    /// [`Self::positions`] for any [`Real`] scalar (f64 gradient checks).
    pub fn positions_real<T: Real>(&self, mesh_positions: &[[T; 3]]) -> Vec<[T; 3]> {
        self.vertices
            .iter()
            .zip(&self.barycentric)
            .map(|(vs, b)| {
                let mut p = [T::zero(); 3];
                for j in 0..3 {
                    let v = mesh_positions
                        .get(vs[j] as usize)
                        .copied()
                        .unwrap_or([T::nan(); 3]);
                    for k in 0..3 {
                        p[k] += T::of(b[j] as f64) * v[k];
                    }
                }
                p
            })
            .collect()
    }

    /// [`Self::backward`] for any [`Real`] scalar, accumulating into
    /// `d_vertex` (length must be the vertex count).
    pub fn backward_real<T: Real>(
        &self,
        d_anchor: &[[T; 3]],
        d_vertex: &mut [[T; 3]],
    ) -> Result<()> {
        self.check_vertex_count(d_vertex.len())?;
        if d_anchor.len() != self.len() {
            return Err(Error::input(format!(
                "anchor gradient has {} entries but there are {} anchors",
                d_anchor.len(),
                self.len()
            )));
        }
        for ((vs, b), g) in self.vertices.iter().zip(&self.barycentric).zip(d_anchor) {
            for j in 0..3 {
                for k in 0..3 {
                    d_vertex[vs[j] as usize][k] += T::of(b[j] as f64) * g[k];
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::shapes::{cube, uv_sphere};
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};

    #[test]
    fn normals_and_areas_of_a_cube() {
        let m = cube(Vec3::ZERO, 1.0, false);
        for (t, n) in face_normals(&m).iter().enumerate() {
            let [a, b, c] = m.corners(t);
            let centroid = (a + b + c) / 3.0;
            // Outward: the normal points along the centroid's dominant axis.
            assert!((n.length() - 1.0).abs() < 1e-6);
            assert!(n.dot(centroid) > 0.3, "face {t} normal {n} points inward");
        }
        assert!(triangle_areas(&m).iter().all(|&a| (a - 2.0).abs() < 1e-6));
        for (v, n) in vertex_normals(&m).iter().enumerate() {
            // Cube corners: area weighting over the 3 quads gives the diagonal
            // direction up to the split of each quad into 2 triangles.
            assert!(n.dot(m.positions[v].normalize()) > 0.9);
        }
        // Degenerate face: zero normal, zero area.
        let d = TriMesh::new(vec![Vec3::ZERO, Vec3::X, Vec3::X * 2.0], vec![[0, 1, 2]]).unwrap();
        assert_eq!(face_normals(&d), vec![Vec3::ZERO]);
        assert_eq!(triangle_areas(&d), vec![0.0]);
        assert_eq!(vertex_normals(&d), vec![Vec3::ZERO; 3]);
    }

    #[test]
    fn sphere_vertex_normals_are_radial() {
        let m = uv_sphere(Vec3::ZERO, 2.0, 48, 24);
        for (p, n) in m.positions.iter().zip(vertex_normals(&m)) {
            assert!(n.dot(p.normalize()) > 0.999, "{p} {n}");
        }
    }

    #[test]
    fn anchors_are_area_proportional_uniform_and_deterministic() {
        // Two triangles, the second (area 3) with 6x the area of the first.
        let m = TriMesh::new(
            vec![
                Vec3::ZERO,
                Vec3::X,
                Vec3::Y,
                Vec3::new(10.0, 0.0, 0.0),
                Vec3::new(13.0, 0.0, 0.0),
                Vec3::new(10.0, 2.0, 0.0),
            ],
            vec![[0, 1, 2], [3, 4, 5]],
        )
        .unwrap();
        let n = 40_000;
        let a = SurfaceAnchors::sample(&m, n, 7).unwrap();
        assert_eq!(a, SurfaceAnchors::sample(&m, n, 7).unwrap());
        assert_ne!(a, SurfaceAnchors::sample(&m, n, 8).unwrap());
        let second = a.triangle.iter().filter(|&&t| t == 1).count() as f64 / n as f64;
        assert!((second - 6.0 / 7.0).abs() < 0.01, "{second}");
        for b in &a.barycentric {
            assert!(b.iter().all(|&x| (0.0..=1.0).contains(&x)));
            assert!((b.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        }
        // Uniform over the unit right triangle: E[x] = E[y] = 1/3 and
        // a quarter of the samples fall in the corner sub-triangle x+y < 1/2.
        let pts = a.positions(&m.positions);
        let first: Vec<Vec3> = pts
            .iter()
            .zip(&a.triangle)
            .filter(|(_, &t)| t == 0)
            .map(|(p, _)| *p)
            .collect();
        let k = first.len() as f32;
        let mean = first.iter().fold(Vec3::ZERO, |s, p| s + *p) / k;
        assert!(
            (mean.x - 1.0 / 3.0).abs() < 0.01 && (mean.y - 1.0 / 3.0).abs() < 0.01,
            "{mean}"
        );
        let corner = first.iter().filter(|p| p.x + p.y < 0.5).count() as f32 / k;
        assert!((corner - 0.25).abs() < 0.015, "{corner}");
        assert!(SurfaceAnchors::sample(&m, 0, 1).is_err());
    }

    #[test]
    fn anchor_backward_matches_central_differences() {
        let m = uv_sphere(Vec3::ZERO, 1.0, 6, 4);
        let a = SurfaceAnchors::sample(&m, 25, 3).unwrap();
        let x0: Vec<f64> = m
            .positions
            .iter()
            .flat_map(|p| [p.x as f64, p.y as f64, p.z as f64])
            .collect();
        // Loss = sum_n w_n . p_n with fixed random-ish weights.
        let w: Vec<[f64; 3]> = (0..a.len())
            .map(|i| [(i as f64).sin(), (i as f64 * 0.7).cos(), 0.3])
            .collect();
        let as_points =
            |x: &[f64]| -> Vec<[f64; 3]> { x.chunks(3).map(|c| [c[0], c[1], c[2]]).collect() };
        let mut loss = |x: &[f64]| -> f64 {
            a.positions_real(&as_points(x))
                .iter()
                .zip(&w)
                .map(|(p, w)| p[0] * w[0] + p[1] * w[1] + p[2] * w[2])
                .sum()
        };
        let numeric = numeric_gradient(&mut loss, &x0, 1e-6);
        let mut grad = vec![[0f64; 3]; m.positions.len()];
        a.backward_real(&w, &mut grad).unwrap();
        let analytic: Vec<f64> = grad.iter().flatten().copied().collect();
        assert!(max_relative_error(&analytic, &numeric) < 1e-7);
        // f32 path agrees with the generic one.
        let w32: Vec<Vec3> = w
            .iter()
            .map(|w| Vec3::new(w[0] as f32, w[1] as f32, w[2] as f32))
            .collect();
        let g32 = a.backward(&w32, m.positions.len()).unwrap();
        for (g, h) in g32.iter().zip(&grad) {
            assert!((g.x as f64 - h[0]).abs() < 1e-4 && (g.z as f64 - h[2]).abs() < 1e-4);
        }
        assert!(a.backward(&w32, 3).is_err());
    }
}
