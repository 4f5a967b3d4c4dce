//! Jacobian-field deformation (paper 003 Sec. 5.2, after Aigerman et al.
//! 2022, "Neural Jacobian Fields"): vertices from per-face Jacobians by the
//! Poisson solve
//!
//! `V* = argmin_V sum_f A_f || grad_f(V) - J_f ||_F^2`,
//!
//! whose normal equations are `L V = B J` with the cotangent Laplacian
//! `L = sum_f A_f G_f^T G_f` (the same for x, y and z) and
//! `(B J)_i = sum_{f ∋ i} A_f J_f g_{f,i}`. The energy does not see
//! translations, so one vertex per connected component is pinned and each
//! component is then translated so that its vertex centroid stays where the
//! reference mesh had it (the "centroid pinned" option; the camera fit of
//! Sec. 5.1 owns the placement). `L` restricted to the free vertices is
//! factored once ([`super::SparseCholesky`]) and reused by every solve and
//! by the adjoint, which is the same symmetric system.

use glam::DVec3;

use super::cholesky::SparseCholesky;
use super::sparse::CooMatrix;
use crate::error::{Error, Result};
use crate::mesh::TriMesh;

/// A 3x3 Jacobian, rows first: `J[c]` is the gradient of output coordinate c.
pub type Jacobian = [[f64; 3]; 3];

/// Per-face gradients of the three hat functions and the face areas:
/// `g_i = n x e_i / (2 A)` with `e_i` the edge opposite corner i, taken
/// counter-clockwise (so `sum_i g_i = 0` and `grad f = sum_i f_i g_i`).
/// Errors on a degenerate (zero-area) triangle, naming it.
pub fn face_gradients(
    positions: &[DVec3],
    triangles: &[[u32; 3]],
) -> Result<(Vec<[DVec3; 3]>, Vec<f64>)> {
    let mut grads = Vec::with_capacity(triangles.len());
    let mut areas = Vec::with_capacity(triangles.len());
    for (t, tri) in triangles.iter().enumerate() {
        if tri.iter().any(|&v| v as usize >= positions.len()) {
            return Err(Error::input(format!(
                "triangle {t} refers to a vertex >= {}",
                positions.len()
            )));
        }
        let [a, b, c] = tri.map(|v| positions[v as usize]);
        let cross = (b - a).cross(c - a);
        let twice_area = cross.length();
        let scale = (b - a)
            .length_squared()
            .max((c - a).length_squared())
            .max((c - b).length_squared());
        if !(twice_area > 1e-12 * scale) || !twice_area.is_finite() {
            return Err(Error::input(format!(
                "triangle {t} is degenerate (area {:.3e}); remove or repair it before the Jacobian-field solve",
                0.5 * twice_area
            )));
        }
        let n = cross / twice_area;
        let inv = 1.0 / twice_area;
        grads.push([
            n.cross(c - b) * inv,
            n.cross(a - c) * inv,
            n.cross(b - a) * inv,
        ]);
        areas.push(0.5 * twice_area);
    }
    Ok((grads, areas))
}

/// `J_f = sum_i v_i g_{f,i}^T` for every face: the gradient operator applied
/// to vertex positions `positions` with the hat gradients `grads` (from
/// [`face_gradients`] of the reference mesh).
pub fn face_jacobians(
    grads: &[[DVec3; 3]],
    triangles: &[[u32; 3]],
    positions: &[DVec3],
) -> Result<Vec<Jacobian>> {
    if grads.len() != triangles.len() {
        return Err(Error::input(
            "face Jacobians: one gradient triple per triangle is needed",
        ));
    }
    triangles
        .iter()
        .zip(grads)
        .enumerate()
        .map(|(t, (tri, g))| {
            let mut j = [[0.0; 3]; 3];
            for k in 0..3 {
                let v = *positions.get(tri[k] as usize).ok_or_else(|| {
                    Error::input(format!(
                        "triangle {t} refers to a missing vertex {}",
                        tri[k]
                    ))
                })?;
                for c in 0..3 {
                    for d in 0..3 {
                        j[c][d] += v[c] * g[k][d];
                    }
                }
            }
            Ok(j)
        })
        .collect()
}

/// The factored Poisson system of one reference mesh.
#[derive(Debug, Clone)]
pub struct PoissonSystem {
    triangles: Vec<[u32; 3]>,
    grads: Vec<[DVec3; 3]>,
    areas: Vec<f64>,
    /// Index of each vertex among the free ones, or `usize::MAX` if pinned.
    free_index: Vec<usize>,
    component: Vec<usize>,
    component_size: Vec<usize>,
    /// Vertex centroid of each component in the reference mesh.
    centroid: Vec<DVec3>,
    factor: Option<SparseCholesky>,
}

impl PoissonSystem {
    /// Builds and factors the system for `mesh` (its positions are the
    /// reference). Errors on degenerate triangles.
    pub fn new(mesh: &TriMesh) -> Result<Self> {
        let positions: Vec<DVec3> = mesh.positions.iter().map(|p| p.as_dvec3()).collect();
        let (grads, areas) = face_gradients(&positions, &mesh.triangles)?;
        let n = positions.len();
        // Components by union-find over triangle corners.
        let mut uf: Vec<usize> = (0..n).collect();
        fn find(uf: &mut [usize], mut x: usize) -> usize {
            while uf[x] != x {
                uf[x] = uf[uf[x]];
                x = uf[x];
            }
            x
        }
        for tri in &mesh.triangles {
            for k in 1..3 {
                let (a, b) = (
                    find(&mut uf, tri[0] as usize),
                    find(&mut uf, tri[k] as usize),
                );
                if a != b {
                    uf[a.max(b)] = a.min(b);
                }
            }
        }
        let mut component = vec![0usize; n];
        let mut comp_of_root = vec![usize::MAX; n];
        let mut component_size = Vec::new();
        let mut centroid = Vec::new();
        let mut free_index = vec![usize::MAX; n];
        let mut free = 0;
        for v in 0..n {
            let r = find(&mut uf, v);
            if comp_of_root[r] == usize::MAX {
                // The first vertex of each component is its pin.
                comp_of_root[r] = component_size.len();
                component_size.push(0);
                centroid.push(DVec3::ZERO);
            } else {
                free_index[v] = free;
                free += 1;
            }
            let c = comp_of_root[r];
            component[v] = c;
            component_size[c] += 1;
            centroid[c] += positions[v];
        }
        for (c, s) in centroid.iter_mut().zip(&component_size) {
            *c /= *s as f64;
        }
        let mut lap = CooMatrix::new(free, free);
        for ((tri, g), &area) in mesh.triangles.iter().zip(&grads).zip(&areas) {
            for a in 0..3 {
                let i = free_index[tri[a] as usize];
                if i == usize::MAX {
                    continue;
                }
                for b in 0..3 {
                    let j = free_index[tri[b] as usize];
                    if j != usize::MAX {
                        lap.push(i, j, area * g[a].dot(g[b]));
                    }
                }
            }
        }
        let factor = if free > 0 {
            Some(SparseCholesky::factor(&lap.to_csr()?)?)
        } else {
            None
        };
        Ok(Self {
            triangles: mesh.triangles.clone(),
            grads,
            areas,
            free_index,
            component,
            component_size,
            centroid,
            factor,
        })
    }

    /// Hat-function gradients of the reference mesh, per face.
    pub fn gradients(&self) -> &[[DVec3; 3]] {
        &self.grads
    }

    /// Face areas of the reference mesh.
    pub fn areas(&self) -> &[f64] {
        &self.areas
    }

    /// The reference gradient operator applied to `positions` (see
    /// [`face_jacobians`]); the reference mesh's own positions give the
    /// Jacobians that reproduce it.
    pub fn jacobians_of(&self, positions: &[DVec3]) -> Result<Vec<Jacobian>> {
        if positions.len() != self.free_index.len() {
            return Err(Error::input(format!(
                "Jacobians: {} positions for a mesh of {}",
                positions.len(),
                self.free_index.len()
            )));
        }
        face_jacobians(&self.grads, &self.triangles, positions)
    }

    fn solve_free(&self, rhs: &[Vec<f64>; 3]) -> Result<[Vec<f64>; 3]> {
        match &self.factor {
            Some(f) => Ok([f.solve(&rhs[0])?, f.solve(&rhs[1])?, f.solve(&rhs[2])?]),
            None => Ok([Vec::new(), Vec::new(), Vec::new()]),
        }
    }

    /// The Poisson solve: vertex positions whose per-face gradients best
    /// match `jacobians` in the area-weighted least-squares sense, each
    /// component translated to its reference centroid.
    pub fn vertices_from_jacobians(&self, jacobians: &[Jacobian]) -> Result<Vec<DVec3>> {
        if jacobians.len() != self.triangles.len() {
            return Err(Error::input(format!(
                "Poisson solve: {} Jacobians for {} triangles",
                jacobians.len(),
                self.triangles.len()
            )));
        }
        if let Some(f) = jacobians
            .iter()
            .position(|j| j.iter().flatten().any(|v| !v.is_finite()))
        {
            return Err(Error::input(format!(
                "Poisson solve: Jacobian of face {f} is not finite"
            )));
        }
        let free = self.factor.as_ref().map_or(0, |f| f.size());
        let mut rhs = [vec![0.0; free], vec![0.0; free], vec![0.0; free]];
        for ((tri, g), (&area, j)) in self
            .triangles
            .iter()
            .zip(&self.grads)
            .zip(self.areas.iter().zip(jacobians))
        {
            for k in 0..3 {
                let i = self.free_index[tri[k] as usize];
                if i == usize::MAX {
                    continue;
                }
                for c in 0..3 {
                    rhs[c][i] += area * (j[c][0] * g[k].x + j[c][1] * g[k].y + j[c][2] * g[k].z);
                }
            }
        }
        let sol = self.solve_free(&rhs)?;
        let mut out: Vec<DVec3> = self
            .free_index
            .iter()
            .map(|&i| {
                if i == usize::MAX {
                    DVec3::ZERO
                } else {
                    DVec3::new(sol[0][i], sol[1][i], sol[2][i])
                }
            })
            .collect();
        let mut mean = vec![DVec3::ZERO; self.centroid.len()];
        for (v, &c) in out.iter().zip(&self.component) {
            mean[c] += *v;
        }
        for (m, &s) in mean.iter_mut().zip(&self.component_size) {
            *m /= s as f64;
        }
        for (v, &c) in out.iter_mut().zip(&self.component) {
            *v += self.centroid[c] - mean[c];
        }
        Ok(out)
    }

    /// Adjoint of [`PoissonSystem::vertices_from_jacobians`]: maps
    /// d loss / d vertices to d loss / d Jacobians. The centring's adjoint
    /// removes each component's mean gradient, then the same factorisation
    /// solves `L y = g` (L is symmetric) and `dJ_f[c] = sum_i A_f y_i[c] g_{f,i}`.
    pub fn jacobians_gradient(&self, d_vertices: &[DVec3]) -> Result<Vec<Jacobian>> {
        if d_vertices.len() != self.free_index.len() {
            return Err(Error::input(format!(
                "Poisson adjoint: {} vertex gradients for a mesh of {}",
                d_vertices.len(),
                self.free_index.len()
            )));
        }
        if let Some(i) = d_vertices.iter().position(|g| !g.is_finite()) {
            return Err(Error::input(format!(
                "Poisson adjoint: gradient of vertex {i} is not finite"
            )));
        }
        let mut mean = vec![DVec3::ZERO; self.centroid.len()];
        for (g, &c) in d_vertices.iter().zip(&self.component) {
            mean[c] += *g;
        }
        for (m, &s) in mean.iter_mut().zip(&self.component_size) {
            *m /= s as f64;
        }
        let free = self.factor.as_ref().map_or(0, |f| f.size());
        let mut rhs = [vec![0.0; free], vec![0.0; free], vec![0.0; free]];
        for (v, &i) in self.free_index.iter().enumerate() {
            if i != usize::MAX {
                let g = d_vertices[v] - mean[self.component[v]];
                rhs[0][i] = g.x;
                rhs[1][i] = g.y;
                rhs[2][i] = g.z;
            }
        }
        let y = self.solve_free(&rhs)?;
        Ok(self
            .triangles
            .iter()
            .zip(&self.grads)
            .zip(&self.areas)
            .map(|((tri, g), &area)| {
                let mut dj = [[0.0; 3]; 3];
                for k in 0..3 {
                    let i = self.free_index[tri[k] as usize];
                    if i == usize::MAX {
                        continue;
                    }
                    for c in 0..3 {
                        let s = area * y[c][i];
                        dj[c][0] += s * g[k].x;
                        dj[c][1] += s * g[k].y;
                        dj[c][2] += s * g[k].z;
                    }
                }
                dj
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solve::{conjugate_gradient, CsrMatrix};
    use glam::{DMat3, Vec3};
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};

    /// A bumpy `k x k` height-field patch plus a separate tetrahedron.
    fn test_mesh(k: usize) -> TriMesh {
        let mut p = Vec::new();
        let mut t = Vec::new();
        for y in 0..k {
            for x in 0..k {
                let (fx, fy) = (x as f32 / (k - 1) as f32, y as f32 / (k - 1) as f32);
                p.push(Vec3::new(fx, fy, 0.2 * (3.0 * fx).sin() * (2.0 * fy).cos()));
            }
        }
        for y in 0..k - 1 {
            for x in 0..k - 1 {
                let i = (y * k + x) as u32;
                let k = k as u32;
                t.push([i, i + 1, i + k + 1]);
                t.push([i, i + k + 1, i + k]);
            }
        }
        let o = p.len() as u32;
        p.extend([
            Vec3::new(3.0, 0.0, 0.0),
            Vec3::new(4.0, 0.0, 0.0),
            Vec3::new(3.0, 1.0, 0.0),
            Vec3::new(3.2, 0.3, 1.0),
        ]);
        t.extend([
            [o, o + 2, o + 1],
            [o, o + 1, o + 3],
            [o + 1, o + 2, o + 3],
            [o, o + 3, o + 2],
        ]);
        TriMesh::new(p, t).unwrap()
    }

    #[test]
    fn hat_gradients_reproduce_linear_functions() {
        let m = test_mesh(4);
        let pos: Vec<DVec3> = m.positions.iter().map(|p| p.as_dvec3()).collect();
        let (g, _) = face_gradients(&pos, &m.triangles).unwrap();
        let dir = DVec3::new(0.3, -1.2, 0.7);
        for (tri, gf) in m.triangles.iter().zip(&g) {
            let grad: DVec3 = (0..3).map(|k| gf[k] * pos[tri[k] as usize].dot(dir)).sum();
            let [a, b, c] = tri.map(|v| pos[v as usize]);
            let n = (b - a).cross(c - a).normalize();
            let tangential = dir - n * n.dot(dir);
            assert!((grad - tangential).length() < 1e-9);
        }
        let bad = [DVec3::ZERO, DVec3::X, DVec3::X * 2.0];
        assert!(face_gradients(&bad, &[[0, 1, 2]]).is_err());
    }

    #[test]
    fn reconstructs_the_mesh_from_its_own_jacobians_and_linear_maps() {
        let m = test_mesh(9);
        let sys = PoissonSystem::new(&m).unwrap();
        let pos: Vec<DVec3> = m.positions.iter().map(|p| p.as_dvec3()).collect();
        let j = sys.jacobians_of(&pos).unwrap();
        let back = sys.vertices_from_jacobians(&j).unwrap();
        let err = back
            .iter()
            .zip(&pos)
            .map(|(a, b)| (*a - *b).length())
            .fold(0.0, f64::max);
        assert!(err < 1e-9, "{err}");
        // A linear map of every Jacobian gives the mapped mesh (each part
        // re-centred on its reference centroid).
        let map = DMat3::from_cols_array(&[1.2, 0.1, 0.0, -0.2, 0.9, 0.3, 0.0, 0.1, 1.5]);
        let mapped: Vec<DVec3> = pos.iter().map(|p| map * *p).collect();
        let jm = sys.jacobians_of(&mapped).unwrap();
        let out = sys.vertices_from_jacobians(&jm).unwrap();
        let patch = 81;
        let shift = |v: &[DVec3]| v.iter().sum::<DVec3>() / v.len() as f64;
        for range in [0..patch, patch..patch + 4] {
            let (a, b) = (&out[range.clone()], &mapped[range]);
            let (ca, cb) = (shift(a), shift(b));
            let e = a
                .iter()
                .zip(b)
                .map(|(x, y)| ((*x - ca) - (*y - cb)).length())
                .fold(0.0, f64::max);
            assert!(e < 1e-9, "{e}");
        }
        assert!(sys.vertices_from_jacobians(&j[1..]).is_err());
    }

    #[test]
    fn adjoint_matches_central_differences() {
        let m = test_mesh(3);
        let sys = PoissonSystem::new(&m).unwrap();
        let pos: Vec<DVec3> = m.positions.iter().map(|p| p.as_dvec3()).collect();
        let mut j = sys.jacobians_of(&pos).unwrap();
        // Perturb away from the consistent field so the solve does real work.
        for (f, jf) in j.iter_mut().enumerate() {
            jf[f % 3][(f / 3) % 3] += 0.1 * (f as f64).sin();
        }
        let weights: Vec<DVec3> = (0..pos.len())
            .map(|i| DVec3::new((i as f64).sin(), (i as f64 * 0.5).cos(), 0.3 * i as f64))
            .collect();
        let flat: Vec<f64> = j.iter().flatten().flatten().copied().collect();
        let loss = |x: &[f64]| {
            let jj: Vec<Jacobian> = x
                .chunks_exact(9)
                .map(|c| [[c[0], c[1], c[2]], [c[3], c[4], c[5]], [c[6], c[7], c[8]]])
                .collect();
            let v = sys.vertices_from_jacobians(&jj).unwrap();
            v.iter()
                .zip(&weights)
                .map(|(a, b)| a.dot(*b) + 0.5 * a.length_squared())
                .sum::<f64>()
        };
        let v = sys.vertices_from_jacobians(&j).unwrap();
        let d_v: Vec<DVec3> = v.iter().zip(&weights).map(|(a, b)| *b + *a).collect();
        let analytic: Vec<f64> = sys
            .jacobians_gradient(&d_v)
            .unwrap()
            .iter()
            .flatten()
            .flatten()
            .copied()
            .collect();
        let numeric = numeric_gradient(&mut |x| loss(x), &flat, 1e-6);
        assert!(max_relative_error(&analytic, &numeric) < 1e-6);
    }

    #[test]
    fn cholesky_and_cg_agree_on_the_laplacian() {
        let m = test_mesh(12);
        let pos: Vec<DVec3> = m.positions.iter().map(|p| p.as_dvec3()).collect();
        let (g, a) = face_gradients(&pos, &m.triangles).unwrap();
        // Laplacian plus a small mass term: SPD without pinning.
        let n = pos.len();
        let mut coo = CooMatrix::new(n, n);
        for ((tri, gf), &area) in m.triangles.iter().zip(&g).zip(&a) {
            for x in 0..3 {
                coo.push(tri[x] as usize, tri[x] as usize, area / 3.0 * 0.01);
                for y in 0..3 {
                    coo.push(tri[x] as usize, tri[y] as usize, area * gf[x].dot(gf[y]));
                }
            }
        }
        let lap: CsrMatrix = coo.to_csr().unwrap();
        let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
        let x = SparseCholesky::factor(&lap).unwrap().solve(&b).unwrap();
        let cg = conjugate_gradient(&lap, &b, 1e-12, 5000).unwrap();
        let diff = x
            .iter()
            .zip(&cg.x)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max);
        let scale = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(diff < 1e-8 * scale, "{diff} vs {scale}");
        let r = lap.mul_vec(&x).unwrap();
        assert!(r.iter().zip(&b).all(|(p, q)| (p - q).abs() < 1e-10));
        assert!(cg.relative_residual <= 1e-12);
    }
}
