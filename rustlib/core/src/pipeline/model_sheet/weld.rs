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
        let mut by_welded: Vec<([u32; 2], [u32; 2])> =
            Vec::with_capacity(3 * input_triangles.len());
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::job::Job;
    use crate::mesh::shapes::{concat, cube, uv_sphere};
    use crate::pipeline::model_sheet::cameras::{render_view, MeshColours};
    use crate::pipeline::model_sheet::deform::{deform, DeformConfig};
    use crate::pipeline::model_sheet::manifold::is_two_manifold;
    use crate::pipeline::model_sheet::types::FittedView;
    use crate::render::Camera;

    /// `mesh` with its vertices renumbered in order of first use by the
    /// triangles (the order a weld of its split copy produces).
    fn renumber_by_first_use(mesh: &TriMesh) -> TriMesh {
        let mut new_index = vec![u32::MAX; mesh.vertex_count()];
        let mut positions = Vec::new();
        let triangles = mesh
            .triangles
            .iter()
            .map(|tri| {
                tri.map(|v| {
                    if new_index[v as usize] == u32::MAX {
                        new_index[v as usize] = positions.len() as u32;
                        positions.push(mesh.positions[v as usize]);
                    }
                    new_index[v as usize]
                })
            })
            .collect();
        TriMesh::new(positions, triangles).unwrap()
    }

    /// Splits `mesh` as an exporter does: each (vertex, `corner_key(t, v)`)
    /// pair becomes its own vertex (bit-identical position), numbered in
    /// order of first use. Returns the split mesh and, per split vertex, the
    /// vertex of `mesh` it copies.
    fn split_like_exporter(
        mesh: &TriMesh,
        corner_key: impl Fn(usize, u32) -> u64,
    ) -> (TriMesh, Vec<u32>) {
        let mut index: std::collections::HashMap<(u32, u64), u32> = Default::default();
        let mut source = Vec::new();
        let triangles = mesh
            .triangles
            .iter()
            .enumerate()
            .map(|(t, tri)| {
                tri.map(|v| {
                    *index.entry((v, corner_key(t, v))).or_insert_with(|| {
                        source.push(v);
                        (source.len() - 1) as u32
                    })
                })
            })
            .collect();
        let positions = source.iter().map(|&v| mesh.positions[v as usize]).collect();
        (TriMesh::new(positions, triangles).unwrap(), source)
    }

    /// A UV sphere's seams as Blender's exporter writes them: the meridian
    /// at azimuth 0 (x > 0, y = 0) split between its two columns of faces,
    /// and each pole split per face (every pole triangle has its own UV).
    fn uv_seam_key(mesh: &TriMesh) -> impl Fn(usize, u32) -> u64 + '_ {
        move |t, v| {
            let p = mesh.positions[v as usize];
            let c = mesh.corners(t);
            let centroid = (c[0] + c[1] + c[2]) / 3.0;
            let axis = |q: Vec3| q.x.abs() < 1e-6 && q.y.abs() < 1e-6;
            // The parts are spheres about their own centres; test in the
            // part's frame via the face's centroid direction.
            let centre = mesh_part_centre(mesh, t);
            let (pl, cl) = (p - centre, centroid - centre);
            if axis(pl) {
                t as u64 + 2
            } else if pl.y.abs() < 1e-6 && pl.x > 0.0 {
                (cl.y < 0.0) as u64
            } else {
                0
            }
        }
    }

    /// Centre of the sphere part triangle `t` belongs to (parts are
    /// consecutive blocks of equal size in [`body`]).
    fn mesh_part_centre(mesh: &TriMesh, t: usize) -> Vec3 {
        let per_part = mesh.triangle_count() / PARTS.len();
        PARTS[(t / per_part).min(PARTS.len() - 1)].1
    }

    /// (scale, centre) of the three ellipsoids of [`body`].
    const PARTS: [(Vec3, Vec3); 3] = [
        (Vec3::new(0.5, 0.35, 0.8), Vec3::ZERO),
        (Vec3::new(0.3, 0.3, 0.3), Vec3::new(0.1, -0.05, 1.15)),
        (Vec3::new(0.35, 0.12, 0.12), Vec3::new(0.72, 0.0, 0.2)),
    ];

    /// A three-ellipsoid "character" (body, head, arm), `stretch` scaling
    /// the body's height and the head's size (the base of the deformation
    /// tests: 1 is the truth the views are drawn from).
    fn body(seg: usize, rings: usize, stretch: f32) -> TriMesh {
        let parts: Vec<TriMesh> = PARTS
            .iter()
            .enumerate()
            .map(|(k, &(scale, centre))| {
                let s = match k {
                    0 => Vec3::new(1.0, 1.0, stretch),
                    1 => Vec3::splat(stretch),
                    _ => Vec3::ONE,
                };
                let m = uv_sphere(Vec3::ZERO, 1.0, seg, rings);
                TriMesh {
                    positions: m
                        .positions
                        .iter()
                        .map(|&p| p * scale * s + centre)
                        .collect(),
                    triangles: m.triangles,
                }
            })
            .collect();
        renumber_by_first_use(&concat(&parts))
    }

    fn diagonal(mesh: &TriMesh) -> f32 {
        let (lo, hi) = mesh.bounds();
        (hi - lo).length()
    }

    /// Largest distance between copies of one source vertex, and how many
    /// sources with more than one copy have copies further apart than
    /// `1e-6 * diagonal`.
    fn seam_gap(positions: &[[f32; 3]], source: &[u32], diagonal: f32) -> (f32, usize, usize) {
        let mut first: std::collections::HashMap<u32, Vec3> = Default::default();
        let mut worst: std::collections::HashMap<u32, f32> = Default::default();
        for (p, &s) in positions.iter().zip(source) {
            let p = Vec3::from(*p);
            match first.get(&s) {
                None => {
                    first.insert(s, p);
                }
                Some(&q) => {
                    let g = worst.entry(s).or_insert(0.0);
                    *g = g.max((p - q).length());
                }
            }
        }
        let max = worst.values().copied().fold(0.0f32, f32::max);
        let apart = worst.values().filter(|&&g| g > 1e-6 * diagonal).count();
        (max / diagonal, apart, worst.len())
    }

    #[test]
    fn meshes_without_coincident_vertices_pass_unchanged() {
        for m in [cube(Vec3::ZERO, 0.5, false), body(12, 6, 1.0)] {
            let (welded, weld, report) = weld_base(&m).unwrap();
            assert_eq!(welded, m);
            assert_eq!(
                weld.input_to_welded,
                (0..m.vertex_count() as u32).collect::<Vec<_>>()
            );
            assert_eq!(report.vertices_merged, 0);
            assert_eq!(report.triangles_collapsed, 0);
            let (working, map, _, manifold) = prepare_base(&m).unwrap();
            assert_eq!(working, m);
            assert_eq!(manifold, ManifoldReport::default());
            let p: Vec<[f32; 3]> = m.positions.iter().map(|p| p.to_array()).collect();
            assert_eq!(map.to_input_order(&p).unwrap(), p);
        }
    }

    #[test]
    fn seams_and_hard_edges_weld_to_the_unsplit_mesh() {
        let (seg, rings) = (12, 6);
        let m = body(seg, rings, 1.0);
        let per_sphere = seg * (rings - 1) + 2;
        assert_eq!(m.vertex_count(), 3 * per_sphere);
        // UV seams: the meridian's rings - 1 vertices doubled, each pole
        // split into `seg` copies.
        let (split, source) = split_like_exporter(&m, uv_seam_key(&m));
        assert_eq!(
            split.vertex_count(),
            3 * (per_sphere + (rings - 1) + 2 * (seg - 1))
        );
        // Hard edges everywhere (flat shading): every triangle its own
        // three vertices.
        let (soup, soup_source) = split_like_exporter(&m, |t, _| t as u64);
        assert_eq!(soup.vertex_count(), 3 * m.triangle_count());

        for (s, src) in [(&split, &source), (&soup, &soup_source)] {
            let (welded, weld, report) = weld_base(s).unwrap();
            // The weld gives back the unsplit mesh exactly, in its order.
            assert_eq!(welded, m);
            assert_eq!(report.welded_vertices, m.vertex_count());
            assert_eq!(report.vertices_merged, s.vertex_count() - m.vertex_count());
            assert_eq!(report.triangles_collapsed, 0);
            assert_eq!(&weld.input_to_welded, src);
            let (working, map, _, manifold) = prepare_base(s).unwrap();
            assert!(is_two_manifold(&working));
            assert_eq!(manifold, ManifoldReport::default());
            assert_eq!(map.welded_triangles(&s.triangles), m.triangles);
            // Colours: copies' mean.
            let colours: Vec<[f32; 3]> = (0..s.vertex_count())
                .map(|i| [i as f32, 0.0, 1.0])
                .collect();
            let gathered = map.gather_colours(&colours).unwrap();
            assert_eq!(gathered.len(), m.vertex_count());
            for (w, g) in gathered.iter().enumerate() {
                let copies: Vec<usize> = (0..s.vertex_count())
                    .filter(|&i| src[i] as usize == w)
                    .collect();
                let mean = copies.iter().sum::<usize>() as f32 / copies.len() as f32;
                assert!((g[0] - mean).abs() < 1e-3, "{w}");
            }
            // Edges: a working edge comes back as every input edge on it.
            let seam_edge = m.triangles[0];
            let edges = map.edges_to_input(&s.triangles, &[[seam_edge[0], seam_edge[1]]]);
            assert!(!edges.is_empty());
            for e in &edges {
                let w = e.map(|v| src[v as usize]);
                assert!(w == [seam_edge[0], seam_edge[1]] || w == [seam_edge[1], seam_edge[0]]);
            }
        }
        // A seam edge (on the meridian) has two input edges, one per side.
        let meridian: Vec<[u32; 2]> = {
            let topo = crate::mesh::Topology::build(&split);
            topo.boundary_edges()
                .iter()
                .map(|&e| topo.edges[e as usize])
                .collect()
        };
        assert!(!meridian.is_empty());
        let (_, map, _, _) = prepare_base(&split).unwrap();
        let [a, b] = meridian[0].map(|v| source[v as usize]);
        let back = map.edges_to_input(&split.triangles, &[[a, b]]);
        assert_eq!(back.len(), 2, "{back:?}");
    }

    #[test]
    fn a_tolerance_weld_merges_near_copies_and_collapses_slivers() {
        // Copies within 1e-7 of the diagonal weld; 1e-5 apart they do not.
        let c = cube(Vec3::ZERO, 0.5, false);
        let d = diagonal(&c);
        let (mut soup, _) = split_like_exporter(&c, |t, _| t as u64);
        soup.positions[1] += Vec3::X * (1e-7 * d);
        assert_eq!(weld_base(&soup).unwrap().2.welded_vertices, 8);
        soup.positions[1] += Vec3::X * (1e-5 * d);
        assert_eq!(weld_base(&soup).unwrap().2.welded_vertices, 9);
        // A sliver whose two corners weld is dropped by the repair.
        let mut p = c.positions.clone();
        p.push(c.positions[0] + Vec3::Z * (1e-8 * d));
        let mut t = c.triangles.clone();
        t.push([0, 8, 1]);
        let sliver = TriMesh::new(p, t).unwrap();
        let (working, map, weld, manifold) = prepare_base(&sliver).unwrap();
        assert_eq!(weld.triangles_collapsed, 1);
        assert_eq!(manifold.degenerate_triangles_removed, 1);
        assert_eq!(working.triangle_count(), 12);
        assert_eq!(map.triangle_to_input(), &(0..12).collect::<Vec<u32>>()[..]);
        let back = map
            .to_input_order(
                &working
                    .positions
                    .iter()
                    .map(|p| p.to_array())
                    .collect::<Vec<_>>(),
            )
            .unwrap();
        assert_eq!(back.len(), 9);
        assert_eq!(back[8], back[0]);
    }

    fn views(
        truth: &TriMesh,
        colours: &[[f32; 3]],
        res: u32,
    ) -> (
        Vec<FittedView>,
        Vec<crate::image::Mask>,
        Vec<crate::image::Image>,
    ) {
        let cams: Vec<FittedView> = [0.0, 60.0, 120.0, 250.0]
            .iter()
            .map(|&y| FittedView {
                camera: Camera::model_sheet(y, [0.0, 0.0, 0.3], 5.0, 3.0, [res, res]),
            })
            .collect();
        let p: Vec<[f32; 3]> = truth.positions.iter().map(|p| p.to_array()).collect();
        let (masks, images) = cams
            .iter()
            .map(|c| {
                let r = render_view(
                    &p,
                    &truth.triangles,
                    Some(MeshColours::Vertex(colours)),
                    &c.camera,
                )
                .unwrap();
                (r.mask, r.colour.unwrap())
            })
            .unzip();
        (cams, masks, images)
    }

    /// The deformation of a split base, through the weld (as `run` does)
    /// and, for comparison, through the repair alone (before the weld):
    /// returns the deformed positions per input vertex.
    fn deform_split(
        base: &TriMesh,
        colours: &[[f32; 3]],
        cams: &[FittedView],
        masks: &[crate::image::Mask],
        images: &[crate::image::Image],
        weld: bool,
    ) -> Vec<[f32; 3]> {
        let cfg = DeformConfig {
            iterations: 60,
            working_max_side: 64,
            lr: 0.01,
            ..DeformConfig::default()
        };
        if weld {
            let (working, map, _, _) = prepare_base(base).unwrap();
            let c = map.gather_colours(colours).unwrap();
            let (p, _) = deform(
                &working,
                Some(&c),
                masks,
                Some(images),
                cams,
                &cfg,
                &Job::new(),
            )
            .unwrap();
            map.to_input_order(&p).unwrap()
        } else {
            let (working, map, _) = make_two_manifold(base).unwrap();
            let c = map.gather(colours).unwrap();
            let (p, _) = deform(
                &working,
                Some(&c),
                masks,
                Some(images),
                cams,
                &cfg,
                &Job::new(),
            )
            .unwrap();
            map.to_input_order(&p).unwrap()
        }
    }

    #[test]
    fn a_split_base_deforms_without_tears_and_as_the_welded_one() {
        let (seg, rings) = (16, 8);
        let truth = body(seg, rings, 1.0);
        let base = body(seg, rings, 1.15);
        let colour_of = |p: Vec3| [0.5 + 0.4 * p.x, 0.4 + 0.25 * p.z, 0.6 - 0.3 * p.y];
        let truth_colours: Vec<[f32; 3]> = truth.positions.iter().map(|&p| colour_of(p)).collect();
        let (cams, masks, images) = views(&truth, &truth_colours, 64);
        let (split, source) = split_like_exporter(&base, uv_seam_key(&base));
        let colours: Vec<[f32; 3]> = split.positions.iter().map(|&p| colour_of(p)).collect();
        let d = diagonal(&split);

        let welded_out = deform_split(&split, &colours, &cams, &masks, &images, true);
        let unwelded_out = deform_split(&split, &colours, &cams, &masks, &images, false);
        assert_eq!(welded_out.len(), split.vertex_count());
        let (gap_before, apart_before, groups) = seam_gap(&unwelded_out, &source, d);
        let (gap_after, apart_after, _) = seam_gap(&welded_out, &source, d);
        eprintln!(
            "seam groups {groups}: without the weld {apart_before} come apart by up to {:.3} % of the diagonal; welded {apart_after}, max gap {gap_after:e}",
            100.0 * gap_before
        );
        assert!(apart_before > groups / 2, "the unwelded base should tear");
        assert_eq!(gap_after, 0.0, "welded copies move together, bit for bit");
        // The deformation did something.
        let moved = welded_out
            .iter()
            .zip(&split.positions)
            .map(|(a, b)| (Vec3::from(*a) - *b).length())
            .fold(0.0f32, f32::max);
        assert!(moved > 0.01 * d, "{moved}");

        // The pre-welded base gives the same positions, bit for bit.
        let base_colours = BaseMap {
            weld: weld_base(&split).unwrap().1,
            manifold: make_two_manifold(&base).unwrap().1,
        }
        .gather_colours(&colours)
        .unwrap();
        let pre = deform_split(&base, &base_colours, &cams, &masks, &images, true);
        for (i, p) in welded_out.iter().enumerate() {
            assert_eq!(*p, pre[source[i] as usize], "vertex {i}");
        }
    }
}
