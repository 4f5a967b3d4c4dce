//! Mesh topology: unique edges, edge -> faces, face adjacency, vertex
//! one-rings, connected components, boundary / non-manifold edges, and seam
//! welding by position.
//!
//! Every list is built in a deterministic order (sorted by vertex or face
//! index), so results never depend on hashing or thread count.

use std::collections::HashMap;

use glam::Vec3;

use super::TriMesh;
use crate::error::{Error, Result};

/// Marks a triangle side that is not an edge (its two corners are the same
/// vertex, a degenerate triangle).
pub const NO_EDGE: u32 = u32::MAX;

/// Edge and adjacency structure of a [`TriMesh`], stored as compressed rows
/// (CSR: `offsets[i]..offsets[i + 1]` indexes the flat list).
#[derive(Debug, Clone, PartialEq)]
pub struct Topology {
    /// Unique undirected edges `[a, b]` with `a < b`, sorted lexicographically.
    pub edges: Vec<[u32; 2]>,
    /// For triangle `t`, the edge index of its sides (v0,v1), (v1,v2), (v2,v0),
    /// or [`NO_EDGE`] where the side is degenerate (repeated vertex).
    pub face_edges: Vec<[u32; 3]>,
    edge_face_offsets: Vec<u32>,
    edge_face_list: Vec<u32>,
    ring_offsets: Vec<u32>,
    ring_list: Vec<u32>,
}

impl Topology {
    /// Builds the topology of `mesh`. O(F log F); never fails on a validated
    /// mesh (degenerate sides are skipped and marked [`NO_EDGE`]).
    pub fn build(mesh: &TriMesh) -> Self {
        // (a, b, face, side) for every non-degenerate side, sorted: equal
        // edges become adjacent runs, in face order within a run.
        let mut sides: Vec<(u32, u32, u32, u8)> = Vec::with_capacity(mesh.triangles.len() * 3);
        for (t, tri) in mesh.triangles.iter().enumerate() {
            for s in 0..3 {
                let (a, b) = (tri[s], tri[(s + 1) % 3]);
                if a != b {
                    sides.push((a.min(b), a.max(b), t as u32, s as u8));
                }
            }
        }
        sides.sort_unstable();
        let mut edges = Vec::new();
        let mut face_edges = vec![[NO_EDGE; 3]; mesh.triangles.len()];
        let mut edge_face_offsets = vec![0u32];
        let mut edge_face_list = Vec::with_capacity(sides.len());
        let mut i = 0;
        while i < sides.len() {
            let (a, b) = (sides[i].0, sides[i].1);
            let e = edges.len() as u32;
            edges.push([a, b]);
            let run_start = edge_face_list.len();
            while i < sides.len() && sides[i].0 == a && sides[i].1 == b {
                let (_, _, t, s) = sides[i];
                face_edges[t as usize][s as usize] = e;
                // A degenerate face such as [a, b, a] lists one edge twice;
                // keep one entry per face (runs are sorted by face).
                if edge_face_list.len() == run_start || edge_face_list.last() != Some(&t) {
                    edge_face_list.push(t);
                }
                i += 1;
            }
            edge_face_offsets.push(edge_face_list.len() as u32);
        }
        let (ring_offsets, ring_list) = one_rings(mesh.positions.len(), &edges);
        Self {
            edges,
            face_edges,
            edge_face_offsets,
            edge_face_list,
            ring_offsets,
            ring_list,
        }
    }

    /// Triangles that contain edge `e` (sorted ascending). One face: boundary;
    /// two: manifold interior; more: non-manifold.
    pub fn faces_of_edge(&self, e: usize) -> &[u32] {
        &self.edge_face_list
            [self.edge_face_offsets[e] as usize..self.edge_face_offsets[e + 1] as usize]
    }

    /// Indices of edges with exactly one adjacent face (holes, open borders).
    pub fn boundary_edges(&self) -> Vec<u32> {
        (0..self.edges.len())
            .filter(|&e| self.faces_of_edge(e).len() == 1)
            .map(|e| e as u32)
            .collect()
    }

    /// Indices of edges shared by more than two faces.
    pub fn non_manifold_edges(&self) -> Vec<u32> {
        (0..self.edges.len())
            .filter(|&e| self.faces_of_edge(e).len() > 2)
            .map(|e| e as u32)
            .collect()
    }

    /// Pairs of faces `[f, g]` (`f < g`) sharing a manifold interior edge
    /// (an edge with exactly two faces), in edge order. This is the domain of
    /// the normal-consistency loss.
    pub fn interior_face_pairs(&self) -> Vec<[u32; 2]> {
        (0..self.edges.len())
            .filter_map(|e| match self.faces_of_edge(e) {
                [f, g] => Some([*f, *g]),
                _ => None,
            })
            .collect()
    }

    /// Face adjacency across shared edges as CSR `(offsets, neighbours)`:
    /// neighbours of face `t` are `neighbours[offsets[t]..offsets[t+1]]`,
    /// sorted and unique. Non-manifold edges make every pair of their faces
    /// adjacent.
    pub fn face_adjacency(&self) -> (Vec<u32>, Vec<u32>) {
        let n_faces = self.face_edges.len();
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); n_faces];
        for e in 0..self.edges.len() {
            let faces = self.faces_of_edge(e);
            for &f in faces {
                for &g in faces {
                    if f != g {
                        lists[f as usize].push(g);
                    }
                }
            }
        }
        to_csr(lists)
    }

    /// The one-ring of vertex `v`: its edge neighbours, sorted ascending.
    pub fn one_ring(&self, v: usize) -> &[u32] {
        &self.ring_list[self.ring_offsets[v] as usize..self.ring_offsets[v + 1] as usize]
    }

    /// All one-rings as CSR `(offsets, neighbours)`, for losses that walk
    /// every vertex (uniform Laplacian).
    pub fn one_rings(&self) -> (&[u32], &[u32]) {
        (&self.ring_offsets, &self.ring_list)
    }
}

fn one_rings(n_vertices: usize, edges: &[[u32; 2]]) -> (Vec<u32>, Vec<u32>) {
    let mut lists: Vec<Vec<u32>> = vec![Vec::new(); n_vertices];
    for &[a, b] in edges {
        lists[a as usize].push(b);
        lists[b as usize].push(a);
    }
    to_csr(lists)
}

fn to_csr(mut lists: Vec<Vec<u32>>) -> (Vec<u32>, Vec<u32>) {
    let mut offsets = Vec::with_capacity(lists.len() + 1);
    let mut flat = Vec::new();
    offsets.push(0u32);
    for l in lists.iter_mut() {
        l.sort_unstable();
        l.dedup();
        flat.extend_from_slice(l);
        offsets.push(flat.len() as u32);
    }
    (offsets, flat)
}

/// Connected components of a mesh (vertices joined by triangles).
#[derive(Debug, Clone, PartialEq)]
pub struct Components {
    /// Number of components.
    pub count: usize,
    /// Component of each vertex. Labels are numbered in order of each
    /// component's lowest vertex index, so they are deterministic.
    /// A vertex used by no triangle forms its own component.
    pub vertex_label: Vec<u32>,
    /// Component of each triangle (that of its corners).
    pub face_label: Vec<u32>,
}

/// Connected components by shared vertex index (union-find, O(F α(V))).
/// Weld seams first ([`weld_by_position`]) to join components that touch
/// only through duplicated vertices.
pub fn connected_components(mesh: &TriMesh) -> Components {
    let n = mesh.positions.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            let up = parent[parent[x as usize] as usize];
            parent[x as usize] = up;
            x = up;
        }
        x
    }
    for tri in &mesh.triangles {
        for s in 1..3 {
            let (ra, rb) = (find(&mut parent, tri[0]), find(&mut parent, tri[s]));
            if ra != rb {
                // Lower index becomes the root, so roots are component minima.
                let (lo, hi) = (ra.min(rb), ra.max(rb));
                parent[hi as usize] = lo;
            }
        }
    }
    let mut label_of_root = vec![u32::MAX; n];
    let mut vertex_label = vec![0u32; n];
    let mut count = 0usize;
    for v in 0..n {
        let r = find(&mut parent, v as u32) as usize;
        if label_of_root[r] == u32::MAX {
            label_of_root[r] = count as u32;
            count += 1;
        }
        vertex_label[v] = label_of_root[r];
    }
    let face_label = mesh
        .triangles
        .iter()
        .map(|t| vertex_label[t[0] as usize])
        .collect();
    Components {
        count,
        vertex_label,
        face_label,
    }
}

/// Result of [`weld_by_position`]: original vertex `i` becomes welded
/// vertex `remap[i]`; welded vertices are numbered in order of first
/// appearance, so callers keep the original order of surviving vertices.
#[derive(Debug, Clone, PartialEq)]
pub struct WeldMap {
    /// Welded index of every original vertex.
    pub remap: Vec<u32>,
    /// For every welded vertex, the original vertex that represents it (the
    /// first one seen, whose position the welded vertex keeps).
    pub representative: Vec<u32>,
}

impl WeldMap {
    /// Number of vertices after welding.
    pub fn welded_count(&self) -> usize {
        self.representative.len()
    }
}

/// Welds vertices closer than `tolerance` (Euclidean, metres), as seams split
/// by UVs or normals. Vertices are visited in index order; each joins the
/// nearest earlier representative within `tolerance` (ties: lowest index) or
/// becomes a representative itself. Welding is therefore not transitive:
/// a chain of points each `0.9 * tolerance` apart does not collapse into one.
/// Uses a hash grid of cell `tolerance`, O(V) expected.
///
/// Errors if `tolerance` is negative or not finite.
pub fn weld_by_position(positions: &[Vec3], tolerance: f32) -> Result<WeldMap> {
    if !(tolerance.is_finite() && tolerance >= 0.0) {
        return Err(Error::input(format!(
            "weld tolerance must be a finite distance >= 0 in metres, got {tolerance}"
        )));
    }
    if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
        return Err(Error::input(format!(
            "vertex {i} has a non-finite position {:?}",
            positions[i]
        )));
    }
    // Zero tolerance welds exact duplicates only: any cell size finds them, as
    // equal points share a cell. Keys saturate for huge coordinates.
    let cell = if tolerance > 0.0 { tolerance } else { 1.0 };
    let key = |p: Vec3| -> (i64, i64, i64) {
        let q = p / cell;
        (q.x.floor() as i64, q.y.floor() as i64, q.z.floor() as i64)
    };
    let tol2 = tolerance * tolerance;
    let mut grid: HashMap<(i64, i64, i64), Vec<u32>> = HashMap::new();
    let mut remap = Vec::with_capacity(positions.len());
    let mut representative: Vec<u32> = Vec::new();
    for (i, &p) in positions.iter().enumerate() {
        let (kx, ky, kz) = key(p);
        let mut best: Option<(f32, u32)> = None;
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if let Some(list) = grid.get(&(
                        kx.saturating_add(dx),
                        ky.saturating_add(dy),
                        kz.saturating_add(dz),
                    )) {
                        for &w in list {
                            let q = positions[representative[w as usize] as usize];
                            let d2 = (p - q).length_squared();
                            let better = match best {
                                None => true,
                                Some((bd, bw)) => d2 < bd || (d2 == bd && w < bw),
                            };
                            if d2 <= tol2 && better {
                                best = Some((d2, w));
                            }
                        }
                    }
                }
            }
        }
        match best {
            Some((_, w)) => remap.push(w),
            None => {
                let w = representative.len() as u32;
                representative.push(i as u32);
                grid.entry((kx, ky, kz)).or_default().push(w);
                remap.push(w);
            }
        }
    }
    Ok(WeldMap {
        remap,
        representative,
    })
}

/// Applies a [`WeldMap`]: positions of representatives, triangles remapped,
/// triangles that collapsed (two corners welded together) dropped. Returns
/// the welded mesh and, for each of its triangles, the original triangle index.
pub fn apply_weld(mesh: &TriMesh, map: &WeldMap) -> Result<(TriMesh, Vec<u32>)> {
    if map.remap.len() != mesh.positions.len() {
        return Err(Error::input(format!(
            "weld map covers {} vertices but the mesh has {}; build it from this mesh's positions",
            map.remap.len(),
            mesh.positions.len()
        )));
    }
    let positions: Vec<Vec3> = map
        .representative
        .iter()
        .map(|&r| mesh.positions[r as usize])
        .collect();
    let mut triangles = Vec::with_capacity(mesh.triangles.len());
    let mut source = Vec::with_capacity(mesh.triangles.len());
    for (t, tri) in mesh.triangles.iter().enumerate() {
        let w = tri.map(|v| map.remap[v as usize]);
        if w[0] != w[1] && w[1] != w[2] && w[2] != w[0] {
            triangles.push(w);
            source.push(t as u32);
        }
    }
    if triangles.is_empty() {
        return Err(Error::input(
            "welding collapsed every triangle; the weld tolerance is larger than the mesh's features, use a smaller one",
        ));
    }
    Ok((TriMesh::new(positions, triangles)?, source))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::shapes::{cube, open_box};

    #[test]
    fn closed_cube_has_euler_characteristic_two_and_no_boundary() {
        let m = cube(Vec3::ZERO, 1.0, false);
        let topo = Topology::build(&m);
        let (v, e, f) = (
            m.positions.len() as i64,
            topo.edges.len() as i64,
            m.triangles.len() as i64,
        );
        assert_eq!(v - e + f, 2);
        assert!(topo.boundary_edges().is_empty());
        assert!(topo.non_manifold_edges().is_empty());
        for e in 0..topo.edges.len() {
            assert_eq!(topo.faces_of_edge(e).len(), 2);
        }
        assert_eq!(topo.interior_face_pairs().len(), 18);
        let (off, adj) = topo.face_adjacency();
        for t in 0..m.triangles.len() {
            assert_eq!(
                off[t + 1] - off[t],
                3,
                "each cube triangle has 3 neighbours"
            );
            // Adjacency is symmetric.
            for &g in &adj[off[t] as usize..off[t + 1] as usize] {
                let gs = &adj[off[g as usize] as usize..off[g as usize + 1] as usize];
                assert!(gs.contains(&(t as u32)));
            }
        }
        // Every face side maps to an edge with the right vertices.
        for (t, tri) in m.triangles.iter().enumerate() {
            for s in 0..3 {
                let [a, b] = topo.edges[topo.face_edges[t][s] as usize];
                let (x, y) = (tri[s], tri[(s + 1) % 3]);
                assert_eq!([a, b], [x.min(y), x.max(y)]);
            }
        }
        // One-rings are symmetric and cover all edges.
        let total: usize = (0..m.positions.len()).map(|v| topo.one_ring(v).len()).sum();
        assert_eq!(total, 2 * topo.edges.len());
    }

    #[test]
    fn open_box_reports_its_hole_and_nonmanifold_fin() {
        let m = open_box(1.0);
        let topo = Topology::build(&m);
        // The missing bottom face leaves a square hole of 4 edges.
        assert_eq!(topo.boundary_edges().len(), 4);
        assert!(topo.non_manifold_edges().is_empty());
        // A fin: a third triangle on an existing edge makes it non-manifold.
        let mut tris = m.triangles.clone();
        let mut pos = m.positions.clone();
        let interior = (0..topo.edges.len())
            .find(|&e| topo.faces_of_edge(e).len() == 2)
            .unwrap();
        let e = topo.edges[interior];
        pos.push(Vec3::new(5.0, 5.0, 5.0));
        tris.push([e[0], e[1], (pos.len() - 1) as u32]);
        let fin = TriMesh::new(pos, tris).unwrap();
        let t2 = Topology::build(&fin);
        let nm = t2.non_manifold_edges();
        assert_eq!(nm.len(), 1);
        assert_eq!(t2.edges[nm[0] as usize], e);
        assert_eq!(
            t2.faces_of_edge(nm[0] as usize),
            &[
                topo.faces_of_edge(interior)[0],
                topo.faces_of_edge(interior)[1],
                10
            ]
        );
    }

    #[test]
    fn components_and_welding_keep_original_order() {
        // Two cubes with separate vertices, and a cube split along a seam.
        let a = cube(Vec3::ZERO, 1.0, false);
        let b = cube(Vec3::new(3.0, 0.0, 0.0), 1.0, false);
        let mut pos = a.positions.clone();
        let mut tris = a.triangles.clone();
        let off = pos.len() as u32;
        pos.extend(&b.positions);
        tris.extend(b.triangles.iter().map(|t| t.map(|v| v + off)));
        let two = TriMesh::new(pos.clone(), tris.clone()).unwrap();
        let c = connected_components(&two);
        assert_eq!(c.count, 2);
        assert!(c.vertex_label[..8].iter().all(|&l| l == 0));
        assert!(c.vertex_label[8..].iter().all(|&l| l == 1));
        assert!(c.face_label[..12].iter().all(|&l| l == 0));

        // Split: every triangle gets its own three vertices (a "triangle soup").
        let mut soup_pos = Vec::new();
        let mut soup_tris = Vec::new();
        for tri in &a.triangles {
            let base = soup_pos.len() as u32;
            for &v in tri {
                // Sub-tolerance jitter, as exporters leave on seams.
                soup_pos.push(a.positions[v as usize] + Vec3::splat(1e-6 * (v as f32)));
            }
            soup_tris.push([base, base + 1, base + 2]);
        }
        let soup = TriMesh::new(soup_pos.clone(), soup_tris).unwrap();
        assert_eq!(connected_components(&soup).count, 12);
        let map = weld_by_position(&soup.positions, 1e-4).unwrap();
        assert_eq!(map.welded_count(), 8);
        // Order of first appearance, and each original vertex maps to a
        // representative at (nearly) its own position.
        assert_eq!(map.remap[0], 0);
        for (i, &w) in map.remap.iter().enumerate() {
            assert!(w as usize <= i);
            let r = map.representative[w as usize] as usize;
            assert!((soup_pos[r] - soup_pos[i]).length() < 1e-4);
        }
        let (welded, src) = apply_weld(&soup, &map).unwrap();
        assert_eq!(src.len(), 12);
        assert_eq!(connected_components(&welded).count, 1);
        assert!(Topology::build(&welded).boundary_edges().is_empty());
        // Copies of one corner are bit-identical here: tolerance 0 welds them.
        assert_eq!(
            weld_by_position(&soup.positions, 0.0)
                .unwrap()
                .welded_count(),
            8
        );
        // Non-transitive: 0.9 tol steps join the first representative only.
        let chain = [Vec3::ZERO, Vec3::X * 0.9, Vec3::X * 1.8, Vec3::X * 0.1];
        let m = weld_by_position(&chain, 1.0).unwrap();
        assert_eq!(m.remap, vec![0, 0, 1, 0]);
        assert_eq!(m.representative, vec![0, 2]);
        assert!(
            weld_by_position(&[Vec3::splat(1e30), Vec3::splat(1e30)], 1e-30)
                .unwrap()
                .welded_count()
                == 1
        );
        assert!(weld_by_position(&soup.positions, -1.0).is_err());
    }
}
