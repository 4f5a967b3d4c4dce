//! Two-manifold repair of the base mesh (paper 003 Sec. 5.2: "we preprocess
//! the base mesh to guarantee two-manifold topology before deformation").
//!
//! The Jacobian-field solve needs a mesh whose faces are proper triangles
//! and whose vertex neighbourhoods are single fans; generator meshes often
//! have duplicated faces, zero-area slivers, fins (three or more faces on
//! one edge) and bow-tie vertices. [`make_two_manifold`]:
//!
//! 1. drops degenerate triangles (a repeated corner, or twice the area below
//!    `1e-10` times the longest edge squared: a sliver the Poisson system's
//!    gradient operator cannot represent);
//! 2. drops duplicate triangles (the same three vertices in any order or
//!    orientation; the first one is kept);
//! 3. splits vertices into fans: at each vertex, two incident faces belong
//!    to the same fan when they share an edge through the vertex that has
//!    exactly two faces. Every fan after the first becomes a new vertex (a
//!    copy at the same position). An edge with more than two faces thereby
//!    falls apart: at a vertex every face has two edges through it, so the
//!    fan graph has degree at most 2 and the faces of a cut edge (degree at
//!    most 1 there) are ends of paths; a path has two ends, so at most two
//!    faces of the old edge stay together, and every output edge has one or
//!    two faces, every output vertex one fan.
//!
//! The output keeps every input vertex at its index (copies are appended),
//! so a clean mesh passes through unchanged, and [`ManifoldMap`] brings
//! results back to the input vertex order (the shape key written on the
//! user's mesh), averaging a split vertex's copies. Several connected
//! components are fine. Unreferenced input vertices stay where they are.

use glam::Vec3;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::mesh::{Topology, TriMesh};

/// Relative area below which a triangle counts as degenerate (see module).
const DEGENERATE_RELATIVE_AREA: f64 = 1e-10;

/// How the repaired mesh relates to the input.
#[derive(Debug, Clone, PartialEq)]
pub struct ManifoldMap {
    /// For each output vertex, the input vertex it copies. The first
    /// `input_vertex_count` entries are the identity.
    pub output_to_input: Vec<u32>,
    /// For each output triangle, the input triangle it comes from.
    pub triangle_to_input: Vec<u32>,
    /// Number of input vertices.
    pub input_vertex_count: usize,
}

impl ManifoldMap {
    /// Per-output-vertex values from per-input-vertex ones (e.g. vertex
    /// colours of the base mesh for the repaired mesh).
    pub fn gather<T: Copy>(&self, per_input: &[T]) -> Result<Vec<T>> {
        if per_input.len() != self.input_vertex_count {
            return Err(Error::input(format!(
                "manifold map: {} values for {} input vertices",
                per_input.len(),
                self.input_vertex_count
            )));
        }
        Ok(self
            .output_to_input
            .iter()
            .map(|&i| per_input[i as usize])
            .collect())
    }

    /// Output positions brought back to the input vertex order: each input
    /// vertex gets the mean of its copies (a vertex split into fans that
    /// moved apart lands between them).
    pub fn to_input_order(&self, output_positions: &[[f32; 3]]) -> Result<Vec<[f32; 3]>> {
        if output_positions.len() != self.output_to_input.len() {
            return Err(Error::input(format!(
                "manifold map: {} positions for {} output vertices",
                output_positions.len(),
                self.output_to_input.len()
            )));
        }
        let mut sum = vec![[0.0f64; 3]; self.input_vertex_count];
        let mut count = vec![0u32; self.input_vertex_count];
        for (p, &i) in output_positions.iter().zip(&self.output_to_input) {
            for c in 0..3 {
                sum[i as usize][c] += p[c] as f64;
            }
            count[i as usize] += 1;
        }
        // Every input vertex is output vertex `i` itself, so count >= 1.
        Ok(sum
            .iter()
            .zip(&count)
            .map(|(s, &n)| s.map(|v| (v / n as f64) as f32))
            .collect())
    }
}

/// What the repair did, for the report.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct ManifoldReport {
    pub degenerate_triangles_removed: usize,
    pub duplicate_triangles_removed: usize,
    /// Edges with more than two faces after removals (before splitting).
    pub non_manifold_edges: usize,
    /// Input vertices whose faces formed more than one fan.
    pub vertices_split: usize,
    /// Copies appended to the vertex list.
    pub vertices_added: usize,
    /// Input vertices no kept triangle uses (left in place, undeformed).
    pub unreferenced_vertices: usize,
}

fn is_degenerate(mesh: &TriMesh, tri: [u32; 3]) -> bool {
    if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] {
        return true;
    }
    let [a, b, c] = tri.map(|v| mesh.positions[v as usize].as_dvec3());
    let twice_area = (b - a).cross(c - a).length();
    let longest = (b - a)
        .length_squared()
        .max((c - a).length_squared())
        .max((c - b).length_squared());
    !(twice_area > DEGENERATE_RELATIVE_AREA * longest)
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let up = parent[parent[x as usize] as usize];
        parent[x as usize] = up;
        x = up;
    }
    x
}

fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        // The smaller root wins, so roots do not depend on visit order.
        parent[ra.max(rb) as usize] = ra.min(rb);
    }
}

/// Repairs `mesh` into a two-manifold mesh (module doc): every edge has one
/// or two faces, every vertex a single fan, no degenerate or duplicate
/// triangles. Errors when no triangle survives the clean-up.
pub fn make_two_manifold(mesh: &TriMesh) -> Result<(TriMesh, ManifoldMap, ManifoldReport)> {
    let n_in = mesh.vertex_count();
    if let Some(t) = mesh
        .triangles
        .iter()
        .position(|tri| tri.iter().any(|&v| v as usize >= n_in))
    {
        return Err(Error::input(format!(
            "two-manifold repair: triangle {t} refers to a vertex >= {n_in}"
        )));
    }
    if let Some(i) = mesh.positions.iter().position(|p| !p.is_finite()) {
        return Err(Error::input(format!(
            "two-manifold repair: vertex {i} has a non-finite coordinate"
        )));
    }
    let mut report = ManifoldReport::default();
    // 1-2. Degenerate and duplicate triangles.
    let mut kept: Vec<(u32, [u32; 3])> = Vec::with_capacity(mesh.triangles.len());
    let mut keys: Vec<([u32; 3], u32)> = Vec::with_capacity(mesh.triangles.len());
    for (t, &tri) in mesh.triangles.iter().enumerate() {
        if is_degenerate(mesh, tri) {
            report.degenerate_triangles_removed += 1;
            continue;
        }
        let mut key = tri;
        key.sort_unstable();
        keys.push((key, t as u32));
    }
    // Sorting by (vertex set, index) puts duplicates together, first one first.
    keys.sort_unstable();
    let mut survivor = vec![false; mesh.triangles.len()];
    for (i, (key, t)) in keys.iter().enumerate() {
        if i > 0 && keys[i - 1].0 == *key {
            report.duplicate_triangles_removed += 1;
        } else {
            survivor[*t as usize] = true;
        }
    }
    for (t, &tri) in mesh.triangles.iter().enumerate() {
        if survivor[t] {
            kept.push((t as u32, tri));
        }
    }
    if kept.is_empty() {
        return Err(Error::input(
            "two-manifold repair: every triangle is degenerate or a duplicate; the mesh has no surface",
        ));
    }
    let cleaned = TriMesh {
        positions: mesh.positions.clone(),
        triangles: kept.iter().map(|&(_, tri)| tri).collect(),
    };
    let topo = Topology::build(&cleaned);
    report.non_manifold_edges = topo.non_manifold_edges().len();
    // 3. Fans: union the corners of two faces at each shared vertex of an
    // edge with exactly two faces.
    let corner = |t: u32, v: u32, tri: &[u32; 3]| -> u32 {
        let k = tri.iter().position(|&x| x == v).unwrap_or(0);
        3 * t + k as u32
    };
    let n_corners = cleaned.triangles.len() * 3;
    let mut parent: Vec<u32> = (0..n_corners as u32).collect();
    for (e, edge) in topo.edges.iter().enumerate() {
        let faces = topo.faces_of_edge(e);
        if faces.len() != 2 {
            continue;
        }
        let (f, g) = (faces[0], faces[1]);
        let (tf, tg) = (cleaned.triangles[f as usize], cleaned.triangles[g as usize]);
        for &v in edge {
            union(&mut parent, corner(f, v, &tf), corner(g, v, &tg));
        }
    }
    // Number the fans: a vertex's first fan (the one holding its lowest
    // corner) keeps the vertex's index, the others are appended in corner
    // order.
    let mut output_to_input: Vec<u32> = (0..n_in as u32).collect();
    let mut root_vertex = vec![u32::MAX; n_corners];
    let mut first_root = vec![u32::MAX; n_in];
    let mut split = vec![false; n_in];
    let mut triangles = cleaned.triangles.clone();
    for (t, tri) in triangles.iter_mut().enumerate() {
        for (k, v) in tri.iter_mut().enumerate() {
            let root = find(&mut parent, (3 * t + k) as u32) as usize;
            if root_vertex[root] == u32::MAX {
                let input = *v as usize;
                root_vertex[root] = if first_root[input] == u32::MAX {
                    first_root[input] = root as u32;
                    *v
                } else {
                    split[input] = true;
                    output_to_input.push(*v);
                    (output_to_input.len() - 1) as u32
                };
            }
            *v = root_vertex[root];
        }
    }
    report.vertices_split = split.iter().filter(|&&s| s).count();
    report.vertices_added = output_to_input.len() - n_in;
    report.unreferenced_vertices = first_root.iter().filter(|&&r| r == u32::MAX).count();
    let positions: Vec<Vec3> = output_to_input
        .iter()
        .map(|&i| mesh.positions[i as usize])
        .collect();
    let out = TriMesh::new(positions, triangles)?;
    Ok((
        out,
        ManifoldMap {
            output_to_input,
            triangle_to_input: kept.iter().map(|&(t, _)| t).collect(),
            input_vertex_count: n_in,
        },
        report,
    ))
}

/// Whether every edge of `mesh` has one or two faces and every vertex's
/// faces form a single fan (connected through its two-face edges).
pub fn is_two_manifold(mesh: &TriMesh) -> bool {
    let topo = Topology::build(mesh);
    if topo
        .face_edges
        .iter()
        .flatten()
        .any(|&e| e == crate::mesh::topology::NO_EDGE)
    {
        return false;
    }
    if !topo.non_manifold_edges().is_empty() {
        return false;
    }
    let n_corners = mesh.triangles.len() * 3;
    let mut parent: Vec<u32> = (0..n_corners as u32).collect();
    for (e, edge) in topo.edges.iter().enumerate() {
        let faces = topo.faces_of_edge(e);
        if faces.len() == 2 {
            let (tf, tg) = (
                mesh.triangles[faces[0] as usize],
                mesh.triangles[faces[1] as usize],
            );
            for &v in edge {
                let kf = tf.iter().position(|&x| x == v).unwrap_or(0) as u32;
                let kg = tg.iter().position(|&x| x == v).unwrap_or(0) as u32;
                union(&mut parent, 3 * faces[0] + kf, 3 * faces[1] + kg);
            }
        }
    }
    let mut root_of_vertex = vec![u32::MAX; mesh.vertex_count()];
    for (t, tri) in mesh.triangles.iter().enumerate() {
        for (k, &v) in tri.iter().enumerate() {
            let r = find(&mut parent, (3 * t + k) as u32);
            let slot = &mut root_of_vertex[v as usize];
            if *slot == u32::MAX {
                *slot = r;
            } else if *slot != r {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::shapes::{cube, uv_sphere};

    fn mesh(p: &[[f32; 3]], t: &[[u32; 3]]) -> TriMesh {
        TriMesh::new(p.iter().map(|&v| Vec3::from(v)).collect(), t.to_vec()).unwrap()
    }

    #[test]
    fn clean_meshes_pass_unchanged() {
        for m in [
            cube(Vec3::ZERO, 0.5, false),
            uv_sphere(Vec3::ONE, 0.7, 12, 6),
        ] {
            assert!(is_two_manifold(&m));
            let (out, map, report) = make_two_manifold(&m).unwrap();
            assert_eq!(out, m);
            assert_eq!(report, ManifoldReport::default());
            assert_eq!(
                map.triangle_to_input,
                (0..m.triangle_count() as u32).collect::<Vec<_>>()
            );
            let back = map
                .to_input_order(
                    &out.positions
                        .iter()
                        .map(|p| p.to_array())
                        .collect::<Vec<_>>(),
                )
                .unwrap();
            assert!(back
                .iter()
                .zip(&m.positions)
                .all(|(a, b)| *a == b.to_array()));
        }
    }

    #[test]
    fn bow_tie_vertex_is_split_and_mapped_back() {
        // Two triangles touching at vertex 0 only.
        let m = mesh(
            &[
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [-1.0, 0.0, 0.0],
                [-1.0, -1.0, 0.0],
            ],
            &[[0, 1, 2], [0, 3, 4]],
        );
        assert!(!is_two_manifold(&m));
        let (out, map, report) = make_two_manifold(&m).unwrap();
        assert!(is_two_manifold(&out));
        assert_eq!(report.vertices_split, 1);
        assert_eq!(report.vertices_added, 1);
        assert_eq!(out.vertex_count(), 6);
        assert_eq!(map.output_to_input[5], 0);
        assert_eq!(out.triangles, vec![[0, 1, 2], [5, 3, 4]]);
        // Copies moved apart come back as their mean.
        let mut moved: Vec<[f32; 3]> = out.positions.iter().map(|p| p.to_array()).collect();
        moved[0] = [0.2, 0.0, 0.0];
        moved[5] = [-0.4, 0.0, 1.0];
        let back = map.to_input_order(&moved).unwrap();
        assert_eq!(back.len(), 5);
        assert!((back[0][0] + 0.1).abs() < 1e-6 && (back[0][2] - 0.5).abs() < 1e-6);
        assert_eq!(
            map.gather(&[1, 2, 3, 4, 5]).unwrap(),
            vec![1, 2, 3, 4, 5, 1]
        );
    }

    #[test]
    fn fin_edge_with_three_faces_is_cut() {
        // Closed cube plus a fin face hanging off one of its edges.
        let c = cube(Vec3::ZERO, 0.5, false);
        let e = {
            let t = Topology::build(&c);
            t.edges[0]
        };
        let mut p = c.positions.clone();
        p.push(Vec3::new(2.0, 2.0, 2.0));
        let mut tris = c.triangles.clone();
        tris.push([e[0], e[1], (p.len() - 1) as u32]);
        let m = TriMesh::new(p, tris).unwrap();
        assert!(!is_two_manifold(&m));
        let (out, map, report) = make_two_manifold(&m).unwrap();
        assert!(is_two_manifold(&out));
        assert_eq!(report.non_manifold_edges, 1);
        assert_eq!(report.vertices_split, 2);
        assert_eq!(out.triangle_count(), m.triangle_count());
        // The cube keeps its vertices; the fin gets copies of the edge's ends.
        assert_eq!(&out.triangles[..12], &c.triangles[..]);
        let fin = out.triangles[12];
        assert_eq!(map.output_to_input[fin[0] as usize], e[0]);
        assert_eq!(map.output_to_input[fin[1] as usize], e[1]);
        assert!(fin[0] as usize >= m.vertex_count() && fin[1] as usize >= m.vertex_count());

        // Four sheets on one edge (a "book"): at most two stay together.
        let mut p = vec![Vec3::ZERO, Vec3::Z];
        let mut tris = Vec::new();
        for k in 0..4 {
            let a = k as f32 * 1.3;
            p.push(Vec3::new(a.cos(), a.sin(), 0.5));
            tris.push([0, 1, (p.len() - 1) as u32]);
        }
        let book = TriMesh::new(p, tris).unwrap();
        let (out, _, report) = make_two_manifold(&book).unwrap();
        assert!(is_two_manifold(&out));
        assert_eq!(report.non_manifold_edges, 1);
        assert_eq!(out.vertex_count(), 6 + 6);
    }

    #[test]
    fn duplicate_and_degenerate_faces_are_removed() {
        let c = cube(Vec3::ZERO, 0.5, false);
        let mut tris = c.triangles.clone();
        let t0 = tris[0];
        tris.push([t0[1], t0[2], t0[0]]); // same face, rotated
        tris.push([t0[0], t0[2], t0[1]]); // same face, flipped
        tris.push([0, 0, 1]); // repeated corner
        let mut p = c.positions.clone();
        // A zero-area sliver: three collinear points.
        p.extend([
            Vec3::new(3.0, 0.0, 0.0),
            Vec3::new(4.0, 0.0, 0.0),
            Vec3::new(5.0, 0.0, 0.0),
        ]);
        tris.insert(3, [8, 9, 10]);
        let m = TriMesh::new(p, tris).unwrap();
        let (out, map, report) = make_two_manifold(&m).unwrap();
        assert_eq!(report.degenerate_triangles_removed, 2);
        assert_eq!(report.duplicate_triangles_removed, 2);
        assert_eq!(report.unreferenced_vertices, 3);
        assert_eq!(out.triangle_count(), 12);
        assert!(is_two_manifold(&out));
        assert_eq!(
            map.triangle_to_input,
            vec![0, 1, 2, 4, 5, 6, 7, 8, 9, 10, 11, 12]
        );
        // The sliver's vertices stay, unreferenced, at their index.
        assert_eq!(out.vertex_count(), m.vertex_count());

        let only_bad = mesh(&[[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], &[[0, 1, 2]]);
        assert!(make_two_manifold(&only_bad).is_err());
    }
}
