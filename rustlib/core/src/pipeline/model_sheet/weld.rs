//! The base mesh as exporters write it: welded for the deformation and the
//! labels, split again on output (issue 17 item 7).
//!
//! glTF stores one vertex per distinct (position, normal, UV, colour, ...),
//! so Blender's exporter writes a vertex on a UV seam, a hard edge or a
//! material boundary as several copies at one position. Left split, the
//! copies are separate boundary vertices of the Jacobian-field solve
//! (Sec. 5.2: each side of a seam gets its own Poisson boundary) and of the
//! colouring's boundary smoothing (Sec. 6.1), and the seams tear.
//!
//! [`prepare_base`] therefore runs, once, before every stage:
//! 1. [`weld_base`]: vertices closer than [`WELD_RELATIVE_TOLERANCE`] times
//!    the bounding-box diagonal become one vertex
//!    ([`crate::mesh::weld_by_position`]: visited in index order, each joins
//!    the nearest earlier representative and takes its position; welded
//!    vertices are numbered in order of first appearance, so a mesh without
//!    coincident vertices passes through unchanged). Triangles keep their
//!    count and order; one whose corners weld together is left degenerate
//!    for step 2 to drop.
//! 2. [`super::manifold::make_two_manifold`] on the welded mesh (a weld can
//!    join sheets that only touched, making fins or bow ties; the repair
//!    splits those into fans again).
//!
//! [`BaseMap`] composes the two maps. Per-vertex results return to the input
//! order as "each input vertex takes its welded vertex's value" (a welded
//! vertex the repair split into fans takes the mean of its fans, as
//! [`super::manifold::ManifoldMap::to_input_order`] does), so copies that
//! came in at one position leave at one position, bit for bit, while the
//! output file keeps each copy with its own UV, normal and other attributes
//! (`gltf_io` writes the input's vertices, in order). Per-triangle results
//! (labels, decal faces) index the input triangles directly, since the weld
//! keeps the triangle order.

use glam::Vec3;
use serde::Serialize;

use super::manifold::{make_two_manifold, ManifoldMap, ManifoldReport};
use crate::error::{Error, Result};
use crate::mesh::{weld_by_position, TriMesh};

/// Weld tolerance as a fraction of the base mesh's bounding-box diagonal
/// (our choice: 1e-6, about 2 micrometres on a 2 m character). Exporters
/// write a seam's copies from the same float, so they are bit-identical and
/// any tolerance finds them; 1e-6 also absorbs the round-off of a
/// transform or a quantised attribute, and stays far below any feature a
/// model has (two distinct vertices that close would be a degenerate
/// triangle's corners). The same value welds seams for the voxeliser
/// (`crate::mesh::voxel`).
pub const WELD_RELATIVE_TOLERANCE: f32 = 1e-6;

/// What the weld did, for the report.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct WeldReport {
    /// Vertices of the base mesh as given.
    pub input_vertices: usize,
    /// Vertices after welding (before the two-manifold repair).
    pub welded_vertices: usize,
    /// Input vertices merged into an earlier one (`input - welded`).
    pub vertices_merged: usize,
    /// Triangles two of whose corners welded together (dropped by the
    /// repair as degenerate).
    pub triangles_collapsed: usize,
    /// The absolute tolerance used, metres.
    pub tolerance: f64,
}

/// The welded base mesh and, per input vertex, its welded vertex.
#[derive(Debug, Clone, PartialEq)]
pub struct BaseWeld {
    /// Welded vertex of each input vertex.
    pub input_to_welded: Vec<u32>,
    /// Number of welded vertices.
    pub welded_vertex_count: usize,
}

/// Welds `mesh`'s coincident vertices (module doc, step 1). The welded mesh
/// has the input's triangles, in order, renumbered.
pub fn weld_base(mesh: &TriMesh) -> Result<(TriMesh, BaseWeld, WeldReport)> {
    let (lo, hi) = mesh.bounds();
    let diagonal = (hi - lo).length();
    let tolerance = WELD_RELATIVE_TOLERANCE * diagonal;
    let map = weld_by_position(&mesh.positions, tolerance)?;
    let positions: Vec<Vec3> = map
        .representative
        .iter()
        .map(|&r| mesh.positions[r as usize])
        .collect();
    let n = mesh.vertex_count();
    let mut triangles = Vec::with_capacity(mesh.triangles.len());
    for (t, tri) in mesh.triangles.iter().enumerate() {
        let mut w = [0u32; 3];
        for (slot, &v) in w.iter_mut().zip(tri) {
            *slot = *map.remap.get(v as usize).ok_or_else(|| {
                Error::input(format!(
                    "base mesh: triangle {t} refers to vertex {v}, but the mesh has only {n} vertices"
                ))
            })?;
        }
        triangles.push(w);
    }
    let triangles_collapsed = triangles
        .iter()
        .filter(|w| w[0] == w[1] || w[1] == w[2] || w[2] == w[0])
        .count();
    let report = WeldReport {
        input_vertices: n,
        welded_vertices: map.welded_count(),
        vertices_merged: n - map.welded_count(),
        triangles_collapsed,
        tolerance: tolerance as f64,
    };
    let welded = TriMesh::new(positions, triangles)?;
    Ok((
        welded,
        BaseWeld {
            welded_vertex_count: map.welded_count(),
            input_to_welded: map.remap,
        },
        report,
    ))
}

/// How the mesh every stage works on (welded, then repaired) relates to the
/// input base mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct BaseMap {
    pub weld: BaseWeld,
    /// The two-manifold repair of the welded mesh.
    pub manifold: ManifoldMap,
}

impl BaseMap {
    /// For each working triangle, the input triangle it comes from.
    pub fn triangle_to_input(&self) -> &[u32] {
        &self.manifold.triangle_to_input
    }

    /// Per-working-vertex colours from per-input-vertex ones: a welded
    /// vertex takes the mean of its copies' colours (copies split at a
    /// colour boundary meet halfway), a repaired vertex its welded vertex's.
    pub fn gather_colours(&self, per_input: &[[f32; 3]]) -> Result<Vec<[f32; 3]>> {
        let map = &self.weld.input_to_welded;
        if per_input.len() != map.len() {
            return Err(Error::input(format!(
                "base map: {} colours for {} input vertices",
                per_input.len(),
                map.len()
            )));
        }
        let mut sum = vec![[0.0f64; 3]; self.weld.welded_vertex_count];
        let mut count = vec![0u32; self.weld.welded_vertex_count];
        for (c, &w) in per_input.iter().zip(map) {
            for k in 0..3 {
                sum[w as usize][k] += c[k] as f64;
            }
            count[w as usize] += 1;
        }
        // Every welded vertex is some input vertex's, so count >= 1.
        let welded: Vec<[f32; 3]> = sum
            .iter()
            .zip(&count)
            .map(|(s, &n)| s.map(|v| (v / n.max(1) as f64) as f32))
            .collect();
        self.manifold.gather(&welded)
    }

    /// Working-mesh positions brought back to the input vertex order: every
    /// input vertex takes its welded vertex's position, so coincident input
    /// vertices stay coincident.
    pub fn to_input_order(&self, working: &[[f32; 3]]) -> Result<Vec<[f32; 3]>> {
        let welded = self.manifold.to_input_order(working)?;
        self.weld
            .input_to_welded
            .iter()
            .map(|&w| {
                welded.get(w as usize).copied().ok_or_else(|| {
                    Error::input(format!(
                        "base map: welded vertex {w} past the {} welded positions",
                        welded.len()
                    ))
                })
            })
            .collect()
    }

    /// The input triangles with welded vertex indices (same count and
    /// order): the input's connectivity across its seams.
    pub fn welded_triangles(&self, input_triangles: &[[u32; 3]]) -> Vec<[u32; 3]> {
        input_triangles
            .iter()
            .map(|tri| {
                tri.map(|v| {
                    self.weld
                        .input_to_welded
                        .get(v as usize)
                        .copied()
                        .unwrap_or(v)
                })
            })
            .collect()
    }

    /// Working-mesh edges as input edges: every edge of an input triangle
    /// whose ends weld to the working edge's ends (both sides of a seam
    /// when the edge lies on one). Sorted, each `[low, high]`, no repeats;
    /// an edge whose ends weld together is dropped.
    pub fn edges_to_input(
        &self,
        input_triangles: &[[u32; 3]],
        working_edges: &[[u32; 2]],
    ) -> Vec<[u32; 2]> {
        let welded_of = |v: u32| self.weld.input_to_welded.get(v as usize).copied();
        let mut by_welded: Vec<([u32; 2], [u32; 2])> = Vec::with_capacity(3 * input_triangles.len());
        for tri in input_triangles {
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                if let (Some(wa), Some(wb)) = (welded_of(a), welded_of(b)) {
                    if wa != wb {
                        by_welded.push(([wa.min(wb), wa.max(wb)], [a.min(b), a.max(b)]));
                    }
                }
            }
        }
        by_welded.sort_unstable();
        by_welded.dedup();
        let mut out = Vec::new();
        for &[a, b] in working_edges {
            let (Some(&wa), Some(&wb)) = (
                self.manifold.output_to_input.get(a as usize),
                self.manifold.output_to_input.get(b as usize),
            ) else {
                continue;
            };
            if wa == wb {
                continue;
            }
            let key = [wa.min(wb), wa.max(wb)];
            let start = by_welded.partition_point(|(k, _)| *k < key);
            out.extend(
                by_welded[start..]
                    .iter()
                    .take_while(|(k, _)| *k == key)
                    .map(|&(_, e)| e),
            );
        }
        out.sort_unstable();
        out.dedup();
        out
    }
}

/// Welds then repairs the base mesh (module doc): the mesh every stage
/// works on, its map back to the input, and both steps' reports.
pub fn prepare_base(mesh: &TriMesh) -> Result<(TriMesh, BaseMap, WeldReport, ManifoldReport)> {
    let (welded, weld, weld_report) = weld_base(mesh)?;
    let (working, manifold, manifold_report) = make_two_manifold(&welded)?;
    Ok((
        working,
        BaseMap { weld, manifold },
        weld_report,
        manifold_report,
    ))
}
