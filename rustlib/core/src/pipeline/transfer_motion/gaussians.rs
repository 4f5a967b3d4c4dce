//! The target's 3D Gaussians at rest (issue 15 item 2): one on every mesh
//! vertex, so that each vertex's offset `o_k` is its shape-key delta, plus
//! surface samples uniform by area up to the requested count, bound to the
//! skeleton through the skin (a sample's weights are its triangle corners'
//! weights blended by its barycentrics, top 4 kept) and coloured from the
//! vertex colours the same way.
//!
//! Attributes start as surface-aligned discs (as surfel-style splatting,
//! 2DGS and SuGaR, lay Gaussians on a known surface): the two tangential
//! standard deviations half the root mean square distance to the three
//! nearest neighbours (3DGS's isotropic initial scale), the normal one a
//! tenth of that, rotated so that the local z axis is the surface normal
//! (the vertex normal, or the sampled triangle's). Measured on the
//! procedural quadruped posed exactly as its video, at 384 px: silhouette
//! IoU 0.88-0.90 per frame against 0.72-0.76 for 3DGS's isotropic
//! initialisation, whose Gaussians stick out of the silhouette by their
//! radius (the optimiser then shrank the global scale to 0.8 to pay for
//! it). Opacity starts at 0.9, not 3DGS's 0.1:
//! 3DGS grows its cloud by densification from a sparse start, ours is the
//! target's surface at its final count, so the silhouette must be there
//! from the first step.

use glam::Vec3;

use crate::error::{Error, Result};
use crate::mesh::{face_normals, vertex_normals, KdTree, SurfaceAnchors, TriMesh};
use crate::skel::SparseWeights;

/// Initial opacity (module doc).
pub const INITIAL_OPACITY: f64 = 0.9;
/// Tangential standard deviation over the neighbour spacing (module doc).
pub const TANGENT_SCALE: f64 = 0.5;
/// Normal standard deviation over the tangential one (module doc).
pub const FLATNESS: f64 = 0.1;

/// The Gaussians at rest, in the target's object space.
#[derive(Debug, Clone)]
pub struct RestGaussians {
    /// Rest centres; the first `vertex_count` are the mesh's vertices.
    pub rest: Vec<[f64; 3]>,
    pub weights: SparseWeights<f64>,
    pub colour: Vec<[f64; 3]>,
    pub log_scale: Vec<[f64; 3]>,
    /// Quaternions `(w, x, y, z)`.
    pub rotation: Vec<[f64; 4]>,
    /// Opacity logits.
    pub opacity_logit: Vec<f64>,
    pub vertex_count: usize,
}

impl RestGaussians {
    pub fn len(&self) -> usize {
        self.rest.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rest.is_empty()
    }

    /// The Gaussians of `mesh` (module doc): its vertices, then surface
    /// samples until there are `count` (none when the mesh has as many
    /// vertices already). Deterministic for a given `seed`.
    pub fn sample(
        mesh: &TriMesh,
        weights: &SparseWeights<f32>,
        colours: &[[f32; 3]],
        count: usize,
        seed: u64,
    ) -> Result<Self> {
        let n = mesh.vertex_count();
        if weights.vertex_count() != n || colours.len() != n {
            return Err(Error::input(format!(
                "{} skin rows and {} colours for {n} vertices",
                weights.vertex_count(),
                colours.len()
            )));
        }
        let extra = count.saturating_sub(n);
        let mut rest: Vec<[f64; 3]> = mesh
            .positions
            .iter()
            .map(|p| p.as_dvec3().to_array())
            .collect();
        let mut colour: Vec<[f64; 3]> = colours.iter().map(|c| c.map(f64::from)).collect();
        let mut normal: Vec<Vec3> = vertex_normals(mesh);
        let k = 4usize;
        let bones = weights.bone_count;
        let mut indices: Vec<u32> = Vec::with_capacity((n + extra) * k);
        let mut values: Vec<f64> = Vec::with_capacity((n + extra) * k);
        let row = |v: usize| -> Vec<(u32, f64)> {
            (0..weights.k)
                .map(|i| {
                    (
                        weights.indices[v * weights.k + i],
                        f64::from(weights.values[v * weights.k + i]),
                    )
                })
                .filter(|(_, w)| *w > 0.0)
                .collect()
        };
        let mut push_row = |mut r: Vec<(u32, f64)>| {
            r.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            r.truncate(k);
            let sum: f64 = r.iter().map(|x| x.1).sum();
            for i in 0..k {
                match r.get(i) {
                    Some(&(b, w)) if sum > 0.0 => {
                        indices.push(b);
                        values.push(w / sum);
                    }
                    _ => {
                        indices.push(0);
                        values.push(0.0);
                    }
                }
            }
        };
        for v in 0..n {
            push_row(row(v));
        }
        if extra > 0 {
            let faces = face_normals(mesh);
            let anchors = SurfaceAnchors::sample(mesh, extra, seed ^ 0x6a55)?;
            for a in 0..anchors.len() {
                let corners = anchors.vertices[a];
                let bary = anchors.barycentric[a];
                let mut p = [0f64; 3];
                let mut c = [0f64; 3];
                let mut blended: Vec<(u32, f64)> = Vec::new();
                for (&v, &b) in corners.iter().zip(&bary) {
                    let (v, b) = (v as usize, f64::from(b));
                    for i in 0..3 {
                        p[i] += b * f64::from(mesh.positions[v][i]);
                        c[i] += b * f64::from(colours[v][i]);
                    }
                    for (bone, w) in row(v) {
                        match blended.iter_mut().find(|x| x.0 == bone) {
                            Some(x) => x.1 += b * w,
                            None => blended.push((bone, b * w)),
                        }
                    }
                }
                rest.push(p);
                colour.push(c);
                normal.push(faces[anchors.triangle[a] as usize]);
                push_row(blended);
            }
        }
        let weights = SparseWeights::new(k, bones, indices, values)?;
        let points: Vec<Vec3> = rest
            .iter()
            .map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32))
            .collect();
        let tree = KdTree::build(&points)?;
        let nn = tree.self_neighbourhoods(3.min(points.len().saturating_sub(1)).max(1))?;
        let (lo, hi) = mesh.bounds();
        let floor = 1e-4 * f64::from((hi - lo).length()).max(1e-9);
        let log_scale = (0..points.len())
            .map(|i| {
                let d = nn.distances_sq[i * nn.k..(i + 1) * nn.k]
                    .iter()
                    .map(|&d| f64::from(d))
                    .sum::<f64>()
                    / nn.k as f64;
                let t = (TANGENT_SCALE * d.sqrt()).max(floor);
                [t.ln(), t.ln(), (FLATNESS * t).max(floor).ln()]
            })
            .collect();
        let rotation = normal
            .iter()
            .map(|n| {
                let q = match n.try_normalize() {
                    Some(n) => glam::DQuat::from_rotation_arc(glam::DVec3::Z, n.as_dvec3()),
                    None => glam::DQuat::IDENTITY,
                };
                [q.w, q.x, q.y, q.z]
            })
            .collect();
        let logit = (INITIAL_OPACITY / (1.0 - INITIAL_OPACITY)).ln();
        let total = rest.len();
        Ok(Self {
            rest,
            weights,
            colour,
            log_scale,
            rotation,
            opacity_logit: vec![logit; total],
            vertex_count: n,
        })
    }

    /// Canonical neighbourhoods of Eq. 5: each Gaussian's `k` nearest
    /// others at rest, as directed `(k, n)` pairs, `k` in order (every
    /// `N(k)` has the same size, so Eq. 5's double mean is the mean over
    /// these pairs).
    pub fn neighbour_pairs(&self, k: usize) -> Result<Vec<[u32; 2]>> {
        let points: Vec<Vec3> = self
            .rest
            .iter()
            .map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32))
            .collect();
        let k = k.min(points.len().saturating_sub(1)).max(1);
        let tree = KdTree::build(&points)?;
        let nn = tree.self_neighbourhoods(k)?;
        let mut pairs: Vec<[u32; 2]> = Vec::with_capacity(points.len() * k);
        for i in 0..points.len() {
            for &j in nn.of(i) {
                pairs.push([i as u32, j]);
            }
        }
        Ok(pairs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::shapes;

    #[test]
    fn vertices_come_first_and_samples_blend_their_corners() {
        let mesh = shapes::uv_sphere(Vec3::ZERO, 1.0, 8, 6);
        let n = mesh.vertex_count();
        // Bone 0 below z = 0, bone 1 above, hard.
        let dense: Vec<f32> = mesh
            .positions
            .iter()
            .flat_map(|p| if p.z < 0.0 { [1.0, 0.0] } else { [0.0, 1.0] })
            .collect();
        let w = SparseWeights::from_dense(&dense, 2, 2).unwrap();
        let colours: Vec<[f32; 3]> = mesh.positions.iter().map(|p| [p.x, p.y, p.z]).collect();
        let g = RestGaussians::sample(&mesh, &w, &colours, n + 200, 3).unwrap();
        assert_eq!(g.len(), n + 200);
        for v in 0..n {
            assert_eq!(g.rest[v], mesh.positions[v].as_dvec3().to_array());
        }
        for i in 0..g.len() {
            let row = &g.weights.values[i * 4..i * 4 + 4];
            assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-9);
            // A colour equal to the position interpolates like it.
            for c in 0..3 {
                assert!((g.colour[i][c] - g.rest[i][c]).abs() < 1e-5);
            }
        }
        let again = RestGaussians::sample(&mesh, &w, &colours, n + 200, 3).unwrap();
        assert_eq!(g.rest, again.rest);
        let pairs = g.neighbour_pairs(6).unwrap();
        assert!(pairs.iter().all(|[a, b]| a != b));
        assert_eq!(pairs.len(), g.len() * 6);
    }
}
