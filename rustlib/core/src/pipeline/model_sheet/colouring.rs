//! Palette-based mesh colouring (paper 003, Sec. 6.1): initial triangle
//! colours from the warped flat colour layers (Eq. 14), a palette label per
//! triangle by graph cut over face adjacency (Eq. 15), and boundary
//! refinement (majority-vote label propagation, removal of islands under 20
//! triangles, Taubin-smoothed boundary polylines projected back onto the
//! surface).
//!
//! Correspondence (types note, Eq. 7): a mesh point rendering at pixel `p` of
//! view `k` (fitted orthographic camera) is seen in drawing `k` at
//! `p + D^k(p)`, with `D^k` the view's B-spline displacement field.

use std::time::Instant;

use glam::Vec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::types::BACKGROUND;
use crate::error::{Error, Result};
use crate::graph::{alpha_expansion, PottsEdge};
use crate::image::{srgb_to_lab, BsplineGrid, Image};
use crate::job::Job;
use crate::mesh::{face_normals, Bvh, Topology, TriMesh};
use crate::render::{rasterize, Camera, CameraView, Raster, NO_TRIANGLE};

/// Settings of [`colour_mesh`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ColouringConfig {
    /// `lambda` of Eq. 15, in squared CIELAB units per mean-length edge.
    /// The paper gives no value; 400 makes cutting one average edge cost as
    /// much as a Delta-E 20 colour error on one face, so single faces that
    /// disagree with all three neighbours by less than Delta-E ~35 follow
    /// them, while any region whose colour is clearly another palette entry
    /// keeps it (our choice).
    pub lambda: f64,
    /// How much cheaper a cut is along a crease: `w = (l / l_mean) * (1 -
    /// crease_discount * (1 - cos theta) / 2)` with `theta` the dihedral
    /// angle between the faces' normals (the paper's `w_{t,t'}` is in its
    /// supplement, which we do not have; 0.9 makes a cut along a right-angle
    /// crease cost 55 % of a flat one, our choice).
    pub crease_discount: f64,
    /// Most alpha-expansion passes over the labels (Boykov et al. 2001
    /// converge in a few; 5 is our cap).
    pub max_cycles: usize,
    /// A triangle covering no pixel centre in a view is sampled at its
    /// projected centroid when the centroid's depth is within this many
    /// pixel-widths of the rasterised depth there (visible); our choice: 2
    /// pixels of depth absorb the slope of the visible neighbour.
    pub centroid_depth_tolerance_px: f64,
    /// Majority-vote passes (Sec. 6.1 "graph-based label propagation"): a
    /// face takes the label that a strict majority of the faces sharing a
    /// vertex with it hold (see `majority_vote`). The paper gives no count;
    /// 3 passes is ours (they stop early once nothing changes).
    pub majority_iterations: usize,
    /// Same-label face components smaller than this are relabelled to their
    /// dominant neighbour label (paper Sec. 6.1: "fewer than 20 triangles").
    pub min_island_faces: usize,
    /// Taubin lambda|mu iterations of the boundary polylines (paper: "a small
    /// number of iterations" of [Tau95]; 5 is ours). 0 disables smoothing.
    pub boundary_smoothing_iterations: usize,
    /// Taubin's shrinking step (Taubin 1995 uses 0.33-0.5; 0.5 is ours).
    pub taubin_lambda: f64,
    /// Taubin's inflating step, `mu < -lambda` (Taubin 1995: pass band
    /// `1/lambda + 1/mu ~ 0.1`; with lambda 0.5, mu = -0.53).
    pub taubin_mu: f64,
}

impl Default for ColouringConfig {
    fn default() -> Self {
        Self {
            lambda: 400.0,
            crease_discount: 0.9,
            max_cycles: 5,
            centroid_depth_tolerance_px: 2.0,
            majority_iterations: 3,
            min_island_faces: 20,
            boundary_smoothing_iterations: 5,
            taubin_lambda: 0.5,
            taubin_mu: -0.53,
        }
    }
}

/// The coloured mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshColouring {
    /// Palette index of every triangle (always `< palette.len()`).
    pub face_labels: Vec<u32>,
    /// The sRGB palette colour of every triangle, `palette[face_labels[t]]`.
    pub face_colours: Vec<[f32; 3]>,
    /// `a_t` of Eq. 14, sRGB; `[0, 0, 0]` where `seen[t]` is false.
    pub initial_colours: Vec<[f32; 3]>,
    /// Whether any view saw the triangle (it has at least one sample).
    pub seen: Vec<bool>,
    /// Vertex positions after boundary smoothing (only vertices on label
    /// boundaries move; each stays on the input surface).
    pub positions: Vec<[f32; 3]>,
    /// Mesh edges `[a, b]` (`a < b`, sorted) between faces of different
    /// labels: the palette-boundary lines of the layered render.
    pub boundary_edges: Vec<[u32; 2]>,
}

/// What [`colour_mesh`] did, for the run report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ColouringLog {
    pub faces: usize,
    pub views: usize,
    /// Faces with at least one sample (Eq. 14's `Omega_t^k` non-empty in
    /// some view, or a visible centroid).
    pub seen_faces: usize,
    /// Faces sampled only through their projected centroid.
    pub centroid_only_faces: usize,
    /// Eq. 15's energy at the cheapest-unary start and after the cut.
    pub energy_initial: f64,
    pub energy_final: f64,
    pub cut_cycles: usize,
    /// Faces changed by the majority vote, over all passes.
    pub majority_changed: usize,
    /// Islands (same-label components under `min_island_faces`) removed and
    /// the faces they held.
    pub islands_removed: usize,
    pub island_faces_relabelled: usize,
    /// Vertices on smoothable boundary chains (not junctions or borders).
    pub boundary_vertices_smoothed: usize,
    /// Total length of the palette boundary before and after smoothing (m).
    pub boundary_length_before: f64,
    pub boundary_length_after: f64,
    /// Per view: fraction of the view's face pixels whose drawing label at
    /// the warped pixel equals the final face label (view consistency).
    pub view_label_agreement: Vec<f64>,
    pub sampling_s: f64,
    pub cut_s: f64,
    pub refine_s: f64,
}

/// Validates mesh arrays at a stage's entry.
pub(crate) fn check_mesh(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Result<()> {
    if positions.is_empty() || triangles.is_empty() {
        return Err(Error::input(format!(
            "the mesh has {} vertices and {} triangles; both must be at least 1",
            positions.len(),
            triangles.len()
        )));
    }
    if let Some(i) = positions
        .iter()
        .position(|p| p.iter().any(|c| !c.is_finite()))
    {
        return Err(Error::input(format!(
            "mesh vertex {i} has a NaN or infinite coordinate {:?}",
            positions[i]
        )));
    }
    let n = positions.len() as u64;
    if let Some(t) = triangles
        .iter()
        .position(|tri| tri.iter().any(|&v| v as u64 >= n))
    {
        return Err(Error::input(format!(
            "triangle {t} refers to vertex {:?}, but the mesh has only {n} vertices",
            triangles[t]
        )));
    }
    Ok(())
}

/// Checks that view `k`'s warp covers its camera's image.
pub(crate) fn check_warp(k: usize, camera: &Camera, warp: &BsplineGrid<f32>) -> Result<()> {
    let [w, h] = camera.resolution;
    if warp.width != w as usize || warp.height != h as usize {
        return Err(Error::input(format!(
            "view {k}: the warp grid covers {}x{} pixels but the camera renders {w}x{h}; build the warp for the camera's resolution",
            warp.width, warp.height
        )));
    }
    Ok(())
}

/// One view rasterised: the validated camera, the screen-space vertices
/// `(x_px, y_px, depth)` and the per-pixel front triangle and depth.
pub(crate) struct ViewRaster {
    pub view: CameraView,
    pub screen: Vec<[f32; 3]>,
    pub raster: Raster<f32>,
}

/// Projects and rasterises the mesh in one view (both faces, nearest wins).
pub(crate) fn rasterize_view(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    camera: &Camera,
) -> Result<ViewRaster> {
    let view = camera.view()?;
    let proj = view.project::<f32>(positions)?;
    let raster = rasterize(&proj.screen, triangles)?;
    Ok(ViewRaster {
        view,
        screen: proj.screen.xyz,
        raster,
    })
}

/// Bilinear sample of an sRGB image with alpha as weight (so pixels outside
/// the mask do not bleed in), clamped to the image's edge pixels. `None`
/// when less than half of the bilinear weight falls on character pixels.
fn sample_weighted(image: &Image, x: f64, y: f64) -> Option<[f64; 3]> {
    let (w, h) = (image.width, image.height);
    let axis = |c: f64, size: usize| -> (usize, usize, f64) {
        let f = (c - 0.5).clamp(0.0, (size - 1) as f64);
        let i0 = (f.floor() as usize).min(size - 1);
        let i1 = (i0 + 1).min(size - 1);
        (i0, i1, f - i0 as f64)
    };
    let (x0, x1, tx) = axis(x, w);
    let (y0, y1, ty) = axis(y, h);
    let taps = [
        (x0, y0, (1.0 - tx) * (1.0 - ty)),
        (x1, y0, tx * (1.0 - ty)),
        (x0, y1, (1.0 - tx) * ty),
        (x1, y1, tx * ty),
    ];
    let mut rgb = [0f64; 3];
    let mut wsum = 0f64;
    for (px, py, wt) in taps {
        let p = image.data[px + w * py];
        let a = wt * p[3].clamp(0.0, 1.0) as f64;
        wsum += a;
        for c in 0..3 {
            rgb[c] += a * p[c] as f64;
        }
    }
    if wsum < 0.5 {
        return None;
    }
    Some(rgb.map(|v| v / wsum))
}

/// Per-view sums of Eq. 14 for every face: colour sum and pixel count, and
/// whether the face's only sample was its centroid; plus the drawing label
/// at each face pixel's warped position (for the agreement statistic).
struct ViewSamples {
    sum: Vec<[f64; 3]>,
    count: Vec<u32>,
    centroid: Vec<bool>,
    /// (face, drawing label) of every face pixel with a valid sample.
    pixel_labels: Vec<(u32, u32)>,
}

#[allow(clippy::too_many_arguments)]
fn sample_view(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    camera: &Camera,
    warp: &BsplineGrid<f32>,
    colour: &Image,
    labels: &[u32],
    tolerance_px: f64,
    job: &Job,
) -> Result<ViewSamples> {
    let vr = rasterize_view(positions, triangles, camera)?;
    job.checkpoint()?;
    let (w, h) = (vr.raster.width, vr.raster.height);
    let disp = warp.displacement();
    let nf = triangles.len();
    let mut sum = vec![[0f64; 3]; nf];
    let mut count = vec![0u32; nf];
    let mut pixel_labels = Vec::new();
    let label_at = |x: f64, y: f64| -> Option<u32> {
        let (ix, iy) = (x.floor(), y.floor());
        if ix < 0.0 || iy < 0.0 || ix >= w as f64 || iy >= h as f64 {
            return None;
        }
        labels.get(ix as usize + w * iy as usize).copied()
    };
    for iy in 0..h {
        for ix in 0..w {
            let i = ix + w * iy;
            let t = vr.raster.triangle[i];
            if t == NO_TRIANGLE {
                continue;
            }
            let d = disp[i];
            let qx = ix as f64 + 0.5 + d[0] as f64;
            let qy = iy as f64 + 0.5 + d[1] as f64;
            if qx < 0.0 || qy < 0.0 || qx > w as f64 || qy > h as f64 {
                continue;
            }
            if let Some(c) = sample_weighted(colour, qx, qy) {
                let s = &mut sum[t as usize];
                for ch in 0..3 {
                    s[ch] += c[ch];
                }
                count[t as usize] += 1;
                if let Some(l) = label_at(qx, qy) {
                    pixel_labels.push((t, l));
                }
            }
        }
    }
    // Triangles too small to cover a pixel centre: sample their projected
    // centroid when it is not hidden (depth within the tolerance).
    let tol = tolerance_px / vr.view.px_per_unit;
    let mut centroid = vec![false; nf];
    for (t, tri) in triangles.iter().enumerate() {
        if count[t] > 0 {
            continue;
        }
        let v = tri.map(|i| vr.screen[i as usize]);
        let c = [0, 1, 2].map(|a| (v[0][a] as f64 + v[1][a] as f64 + v[2][a] as f64) / 3.0);
        if !(c[0] >= 0.0 && c[1] >= 0.0 && c[0] < w as f64 && c[1] < h as f64) {
            continue;
        }
        let i = c[0] as usize + w * c[1] as usize;
        if vr.raster.triangle[i] == NO_TRIANGLE || c[2] > vr.raster.depth[i] as f64 + tol {
            continue;
        }
        let d = disp[i];
        let (qx, qy) = (c[0] + d[0] as f64, c[1] + d[1] as f64);
        if qx < 0.0 || qy < 0.0 || qx > w as f64 || qy > h as f64 {
            continue;
        }
        if let Some(col) = sample_weighted(colour, qx, qy) {
            sum[t] = col;
            count[t] = 1;
            centroid[t] = true;
        }
    }
    Ok(ViewSamples {
        sum,
        count,
        centroid,
        pixel_labels,
    })
}

/// Colours the mesh with palette labels (Sec. 6.1).
///
/// Eq. 14: `a_t = 1/|K_t| sum_{k in K_t} 1/|Omega_t^k| sum_{p in Omega_t^k}
/// I_col^k(p + D^k(p))`, where `Omega_t^k` are the pixel centres at which
/// `t` is the front triangle of view `k`, and `K_t` the views with a
/// non-empty `Omega_t^k`: the paper's `1/|K|` is normalised over the views
/// that see `t`, so a face seen by one view gets that view's colour rather
/// than a darkened one. `I_col` is sampled bilinearly with its alpha as
/// weight. A triangle that covers no pixel centre in a view is sampled once
/// at its projected centroid when that point is visible
/// ([`ColouringConfig::centroid_depth_tolerance_px`]).
///
/// Eq. 15: `E = sum_t U(t, q_t) + lambda sum_{(t,t')} w_{t,t'} [q_t != q_t']`
/// over faces sharing an edge, minimised by alpha-expansion. `U(t, q) =
/// ||Lab(a_t) - Lab(c_q)||^2` in CIELAB (perceptually uniform, so one
/// `lambda` means the same for dark and light palettes); unseen faces have
/// `U = 0` and take their neighbours' labels through the pairwise term.
/// `w` is edge length over mean edge length times a crease discount (see
/// [`ColouringConfig::crease_discount`]).
///
/// Refinement: majority vote over vertex one-rings, island removal and boundary smoothing (see
/// [`ColouringConfig`]); smoothing moves only boundary-chain vertices
/// (boundary-edge degree 2, fewer than 3 labels around, not on an open mesh
/// border) by Taubin lambda|mu steps toward the mean of their two chain
/// neighbours, each step followed by projection onto the input surface.
///
/// Inputs per view `k`: `cameras[k]`, `warps[k]` (same resolution as the
/// camera), `colours[k]` (`I_col^k`, sRGB, alpha = mask, camera-sized) and
/// `labels[k]` (`Y^k`, palette index or [`BACKGROUND`] per pixel; used for
/// [`ColouringLog::view_label_agreement`] and validated).
#[allow(clippy::too_many_arguments)]
pub fn colour_mesh(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    cameras: &[Camera],
    warps: &[BsplineGrid<f32>],
    colours: &[Image],
    labels: &[Vec<u32>],
    palette: &[[f32; 3]],
    cfg: &ColouringConfig,
    job: &Job,
) -> Result<(MeshColouring, ColouringLog)> {
    check_mesh(positions, triangles)?;
    check_inputs(cameras, warps, colours, labels, palette, cfg)?;
    let nf = triangles.len();
    let t0 = Instant::now();

    // --- Eq. 14 ---
    let per_view: Vec<Result<ViewSamples>> = (0..cameras.len())
        .into_par_iter()
        .map(|k| {
            sample_view(
                positions,
                triangles,
                &cameras[k],
                &warps[k],
                &colours[k],
                &labels[k],
                cfg.centroid_depth_tolerance_px,
                job,
            )
        })
        .collect();
    let per_view: Vec<ViewSamples> = per_view.into_iter().collect::<Result<_>>()?;
    let mut initial = vec![[0f32; 3]; nf];
    let mut seen = vec![false; nf];
    let mut centroid_only = 0;
    for t in 0..nf {
        let mut acc = [0f64; 3];
        let mut views = 0u32;
        let mut only_centroid = true;
        for s in &per_view {
            if s.count[t] > 0 {
                let n = s.count[t] as f64;
                for c in 0..3 {
                    acc[c] += s.sum[t][c] / n;
                }
                views += 1;
                only_centroid &= s.centroid[t];
            }
        }
        if views > 0 {
            seen[t] = true;
            initial[t] = acc.map(|v| (v / views as f64) as f32);
            centroid_only += only_centroid as usize;
        }
    }
    let sampling_s = t0.elapsed().as_secs_f64();
    job.checkpoint()?;

    // --- Eq. 15 ---
    let t1 = Instant::now();
    let mesh = TriMesh::new(
        positions.iter().map(|&p| Vec3::from(p)).collect(),
        triangles.to_vec(),
    )?;
    let topo = Topology::build(&mesh);
    let edges = potts_edges(&mesh, &topo, cfg);
    let nl = palette.len();
    let palette_lab: Vec<[f32; 3]> = palette.iter().map(|&c| srgb_to_lab(c)).collect();
    let mut unary = vec![0f64; nf * nl];
    for t in 0..nf {
        if !seen[t] {
            continue;
        }
        let a = srgb_to_lab(initial[t]);
        for (q, c) in palette_lab.iter().enumerate() {
            unary[t * nl + q] = (0..3).map(|i| ((a[i] - c[i]) as f64).powi(2)).sum();
        }
    }
    let cut = alpha_expansion(&unary, nl, &edges, None, cfg.max_cycles, job)?;
    let mut face_labels = cut.labels;
    let cut_s = t1.elapsed().as_secs_f64();

    // --- Boundary refinement ---
    let t2 = Instant::now();
    let (adj_off, adj) = topo.face_adjacency();
    let (ring_off, ring) = vertex_ring_faces(triangles, positions.len());
    let majority_changed = majority_vote(
        &mut face_labels,
        &ring_off,
        &ring,
        cfg.majority_iterations,
        nl,
    );
    job.checkpoint()?;
    let (islands_removed, island_faces) =
        remove_islands(&mut face_labels, &adj_off, &adj, cfg.min_island_faces);
    job.checkpoint()?;
    let boundary = label_boundary_edges(&topo, &face_labels);
    let length = |pos: &[[f32; 3]]| -> f64 {
        boundary
            .iter()
            .map(|&[a, b]| {
                (Vec3::from(pos[a as usize]) - Vec3::from(pos[b as usize])).length() as f64
            })
            .sum()
    };
    let boundary_length_before = length(positions);
    let (smoothed, smoothed_count) =
        smooth_boundaries(&mesh, &topo, &face_labels, &boundary, cfg, job)?;
    let boundary_length_after = length(&smoothed);
    let refine_s = t2.elapsed().as_secs_f64();

    let view_label_agreement = per_view
        .iter()
        .map(|s| {
            if s.pixel_labels.is_empty() {
                0.0
            } else {
                let agree = s
                    .pixel_labels
                    .iter()
                    .filter(|&&(t, l)| face_labels[t as usize] == l)
                    .count();
                agree as f64 / s.pixel_labels.len() as f64
            }
        })
        .collect();
    let face_colours = face_labels.iter().map(|&l| palette[l as usize]).collect();
    let log = ColouringLog {
        faces: nf,
        views: cameras.len(),
        seen_faces: seen.iter().filter(|&&s| s).count(),
        centroid_only_faces: centroid_only,
        energy_initial: cut.history.first().copied().unwrap_or(cut.energy),
        energy_final: cut.energy,
        cut_cycles: cut.cycles,
        majority_changed,
        islands_removed,
        island_faces_relabelled: island_faces,
        boundary_vertices_smoothed: smoothed_count,
        boundary_length_before,
        boundary_length_after,
        view_label_agreement,
        sampling_s,
        cut_s,
        refine_s,
    };
    Ok((
        MeshColouring {
            face_labels,
            face_colours,
            initial_colours: initial,
            seen,
            positions: smoothed,
            boundary_edges: boundary,
        },
        log,
    ))
}

fn check_inputs(
    cameras: &[Camera],
    warps: &[BsplineGrid<f32>],
    colours: &[Image],
    labels: &[Vec<u32>],
    palette: &[[f32; 3]],
    cfg: &ColouringConfig,
) -> Result<()> {
    if cameras.is_empty() {
        return Err(Error::input("colouring needs at least one view (camera)"));
    }
    let k = cameras.len();
    if warps.len() != k || colours.len() != k || labels.len() != k {
        return Err(Error::input(format!(
            "colouring got {k} cameras, {} warps, {} colour layers and {} label images; give one of each per view",
            warps.len(),
            colours.len(),
            labels.len()
        )));
    }
    if palette.is_empty() {
        return Err(Error::input(
            "the palette is empty; it needs at least one colour",
        ));
    }
    if let Some(i) = palette
        .iter()
        .position(|c| c.iter().any(|v| !v.is_finite()))
    {
        return Err(Error::input(format!("palette colour {i} is not finite")));
    }
    for v in 0..k {
        let cam = &cameras[v];
        cam.view()?;
        check_warp(v, cam, &warps[v])?;
        let [w, h] = cam.resolution;
        let (w, h) = (w as usize, h as usize);
        if colours[v].width != w || colours[v].height != h {
            return Err(Error::input(format!(
                "view {v}: the colour layer is {}x{} but the camera renders {w}x{h}",
                colours[v].width, colours[v].height
            )));
        }
        if labels[v].len() != w * h {
            return Err(Error::input(format!(
                "view {v}: the label image has {} pixels, the camera renders {w}x{h}",
                labels[v].len()
            )));
        }
        if let Some(i) = labels[v]
            .iter()
            .position(|&l| l != BACKGROUND && l as usize >= palette.len())
        {
            return Err(Error::input(format!(
                "view {v}: pixel ({}, {}) has label {} but the palette has {} colours",
                i % w,
                i / w,
                labels[v][i],
                palette.len()
            )));
        }
    }
    let finite_nonneg = |name: &str, v: f64| {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(Error::input(format!(
                "colouring {name} is {v}; it must be a finite number >= 0"
            )))
        }
    };
    finite_nonneg("lambda", cfg.lambda)?;
    finite_nonneg(
        "centroid_depth_tolerance_px",
        cfg.centroid_depth_tolerance_px,
    )?;
    if !(0.0..=1.0).contains(&cfg.crease_discount) {
        return Err(Error::input(format!(
            "colouring crease_discount is {}; it must lie in [0, 1]",
            cfg.crease_discount
        )));
    }
    if !(cfg.taubin_lambda > 0.0
        && cfg.taubin_lambda <= 1.0
        && cfg.taubin_mu <= 0.0
        && cfg.taubin_mu >= -1.0)
    {
        return Err(Error::input(format!(
            "colouring taubin_lambda {} must lie in (0, 1] and taubin_mu {} in [-1, 0]",
            cfg.taubin_lambda, cfg.taubin_mu
        )));
    }
    Ok(())
}

/// The pairwise terms of Eq. 15: one Potts edge per pair of faces sharing a
/// mesh edge, weight `lambda * (l / l_mean) * (1 - crease_discount * (1 -
/// n_t . n_t') / 2)`.
fn potts_edges(mesh: &TriMesh, topo: &Topology, cfg: &ColouringConfig) -> Vec<PottsEdge> {
    let normals = face_normals(mesh);
    let lens: Vec<f64> = topo
        .edges
        .iter()
        .map(|&[a, b]| (mesh.positions[a as usize] - mesh.positions[b as usize]).length() as f64)
        .collect();
    let mean_len = {
        let s: f64 = lens.iter().sum();
        let m = s / lens.len().max(1) as f64;
        if m > 0.0 {
            m
        } else {
            1.0
        }
    };
    let mut out = Vec::with_capacity(topo.edges.len());
    for (e, &len) in lens.iter().enumerate() {
        let faces = topo.faces_of_edge(e);
        for (i, &f) in faces.iter().enumerate() {
            for &g in &faces[i + 1..] {
                let cos = normals[f as usize]
                    .dot(normals[g as usize])
                    .clamp(-1.0, 1.0) as f64;
                let crease = (1.0 - cos) * 0.5;
                let w = len / mean_len * (1.0 - cfg.crease_discount * crease);
                out.push(PottsEdge {
                    a: f,
                    b: g,
                    weight: cfg.lambda * w,
                });
            }
        }
    }
    out
}

/// Faces sharing at least one vertex with each face (its vertex
/// one-ring), CSR `(offsets, neighbours)`, sorted, without the face itself.
fn vertex_ring_faces(triangles: &[[u32; 3]], vertex_count: usize) -> (Vec<u32>, Vec<u32>) {
    let mut by_vertex: Vec<Vec<u32>> = vec![Vec::new(); vertex_count];
    for (t, tri) in triangles.iter().enumerate() {
        for &v in tri {
            by_vertex[v as usize].push(t as u32);
        }
    }
    let mut off = vec![0u32];
    let mut list = Vec::new();
    let mut ring = Vec::new();
    for (t, tri) in triangles.iter().enumerate() {
        ring.clear();
        for &v in tri {
            ring.extend(
                by_vertex[v as usize]
                    .iter()
                    .copied()
                    .filter(|&g| g as usize != t),
            );
        }
        ring.sort_unstable();
        ring.dedup();
        list.extend_from_slice(&ring);
        off.push(list.len() as u32);
    }
    (off, list)
}

/// Majority vote over each face's vertex one-ring (the faces sharing a
/// vertex with it, about 12 on a regular mesh): a face takes the label held
/// by a strict majority of them. Updates are synchronous (every face reads
/// the previous pass), so the result does not depend on face order. The
/// vertex ring rather than the 3 edge neighbours is our choice: with 3
/// neighbours "2 of 3" holds for every face of a straight staircase, and
/// the vote would march the boundary across the mesh; over the vertex
/// ring a face on a straight boundary sees no majority and only teeth and
/// specks flip. Returns the number of changes.
fn majority_vote(
    labels: &mut [u32],
    off: &[u32],
    ring: &[u32],
    iterations: usize,
    label_count: usize,
) -> usize {
    let mut changed_total = 0;
    let mut counts = vec![0u32; label_count];
    for _ in 0..iterations {
        let mut next = labels.to_vec();
        for (t, out) in next.iter_mut().enumerate() {
            let nb = &ring[off[t] as usize..off[t + 1] as usize];
            if nb.is_empty() {
                continue;
            }
            for &g in nb {
                counts[labels[g as usize] as usize] += 1;
            }
            let (best, n) =
                counts.iter().enumerate().fold(
                    (0usize, 0u32),
                    |b, (l, &c)| if c > b.1 { (l, c) } else { b },
                );
            for &g in nb {
                counts[labels[g as usize] as usize] = 0;
            }
            if 2 * n as usize > nb.len() && best as u32 != labels[t] {
                *out = best as u32;
            }
        }
        let changed = next
            .iter()
            .zip(labels.iter())
            .filter(|(a, b)| a != b)
            .count();
        labels.copy_from_slice(&next);
        changed_total += changed;
        if changed == 0 {
            break;
        }
    }
    changed_total
}

/// Same-label connected components of faces (edge adjacency): component id
/// per face and the faces of each component, ids in order of first face.
fn label_components(labels: &[u32], off: &[u32], adj: &[u32]) -> (Vec<u32>, Vec<Vec<u32>>) {
    let n = labels.len();
    let mut comp = vec![u32::MAX; n];
    let mut members = Vec::new();
    let mut stack = Vec::new();
    for s in 0..n {
        if comp[s] != u32::MAX {
            continue;
        }
        let id = members.len() as u32;
        let mut list = vec![s as u32];
        comp[s] = id;
        stack.push(s as u32);
        while let Some(f) = stack.pop() {
            for &g in &adj[off[f as usize] as usize..off[f as usize + 1] as usize] {
                if comp[g as usize] == u32::MAX && labels[g as usize] == labels[s] {
                    comp[g as usize] = id;
                    list.push(g);
                    stack.push(g);
                }
            }
        }
        members.push(list);
    }
    (comp, members)
}

/// Relabels every same-label component with fewer than `min_faces` faces to
/// the label it shares the most face adjacencies with (ties to the lower
/// label), smallest islands first, repeating until none is left (or a
/// component has no differently labelled neighbour, e.g. a whole shell).
/// Returns (islands removed, faces relabelled).
fn remove_islands(
    labels: &mut [u32],
    off: &[u32],
    adj: &[u32],
    min_faces: usize,
) -> (usize, usize) {
    let (mut removed, mut faces) = (0, 0);
    // Each pass removes at least one island or stops; the bound is a guard.
    for _ in 0..64 {
        let (_, members) = label_components(labels, off, adj);
        let mut small: Vec<&Vec<u32>> = members.iter().filter(|m| m.len() < min_faces).collect();
        small.sort_by_key(|m| (m.len(), m.iter().min().copied().unwrap_or(0)));
        let mut any = false;
        for island in small {
            let own = labels[island[0] as usize];
            // Still an island of `own`? (an earlier merge may have changed it)
            if island.iter().any(|&f| labels[f as usize] != own) {
                continue;
            }
            let mut votes: Vec<(u32, usize)> = Vec::new();
            for &f in island {
                for &g in &adj[off[f as usize] as usize..off[f as usize + 1] as usize] {
                    let l = labels[g as usize];
                    if l != own {
                        match votes.iter_mut().find(|v| v.0 == l) {
                            Some(v) => v.1 += 1,
                            None => votes.push((l, 1)),
                        }
                    }
                }
            }
            let Some(&(target, _)) = votes
                .iter()
                .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))
            else {
                continue;
            };
            for &f in island {
                labels[f as usize] = target;
            }
            removed += 1;
            faces += island.len();
            any = true;
        }
        if !any {
            break;
        }
    }
    (removed, faces)
}

/// Mesh edges whose faces carry more than one label, `[a, b]` with `a < b`
/// in the topology's sorted order.
fn label_boundary_edges(topo: &Topology, labels: &[u32]) -> Vec<[u32; 2]> {
    (0..topo.edges.len())
        .filter(|&e| {
            let f = topo.faces_of_edge(e);
            f.iter()
                .any(|&g| labels[g as usize] != labels[f[0] as usize])
        })
        .map(|e| topo.edges[e])
        .collect()
}

/// Taubin lambda|mu smoothing of the boundary chains (see [`colour_mesh`]),
/// each step projected onto the input surface. Returns all positions and
/// the number of smoothable chain vertices.
fn smooth_boundaries(
    mesh: &TriMesh,
    topo: &Topology,
    labels: &[u32],
    boundary: &[[u32; 2]],
    cfg: &ColouringConfig,
    job: &Job,
) -> Result<(Vec<[f32; 3]>, usize)> {
    let nv = mesh.positions.len();
    let mut chain: Vec<Vec<u32>> = vec![Vec::new(); nv];
    for &[a, b] in boundary {
        chain[a as usize].push(b);
        chain[b as usize].push(a);
    }
    // Vertices that must stay: open-border vertices and junctions.
    let mut fixed = vec![false; nv];
    for e in topo.boundary_edges() {
        let [a, b] = topo.edges[e as usize];
        fixed[a as usize] = true;
        fixed[b as usize] = true;
    }
    let mut vertex_labels: Vec<Vec<u32>> = vec![Vec::new(); nv];
    for (t, tri) in mesh.triangles.iter().enumerate() {
        for &v in tri {
            let l = &mut vertex_labels[v as usize];
            if !l.contains(&labels[t]) {
                l.push(labels[t]);
            }
        }
    }
    let movable: Vec<u32> = (0..nv)
        .filter(|&v| chain[v].len() == 2 && !fixed[v] && vertex_labels[v].len() < 3)
        .map(|v| v as u32)
        .collect();
    let mut pos: Vec<Vec3> = mesh.positions.clone();
    if movable.is_empty() || cfg.boundary_smoothing_iterations == 0 {
        return Ok((pos.iter().map(|p| p.to_array()).collect(), movable.len()));
    }
    let bvh = Bvh::build(mesh);
    for it in 0..cfg.boundary_smoothing_iterations {
        job.step(it, cfg.boundary_smoothing_iterations)?;
        for step in [cfg.taubin_lambda, cfg.taubin_mu] {
            let moved: Vec<Vec3> = movable
                .iter()
                .map(|&v| {
                    let c = &chain[v as usize];
                    let p = pos[v as usize];
                    let mean = (pos[c[0] as usize] + pos[c[1] as usize]) * 0.5;
                    p + (mean - p) * step as f32
                })
                .collect();
            let hits = bvh.closest_points(&moved)?;
            for (&v, h) in movable.iter().zip(&hits) {
                pos[v as usize] = h.point;
            }
        }
    }
    Ok((pos.iter().map(|p| p.to_array()).collect(), movable.len()))
}

/// A synthetic coloured sphere seen by model-sheet views, shared by the
/// tests of colouring, decals and layers.
#[cfg(test)]
pub(crate) mod fixture {
    use glam::Vec3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use crate::image::{BsplineGrid, Image};
    use crate::mesh::{shapes::uv_sphere, TriMesh};
    use crate::pipeline::model_sheet::types::BACKGROUND;
    use crate::render::{Camera, NO_TRIANGLE};

    pub const CENTRE: [f32; 3] = [0.0, 0.0, 1.0];

    pub const PALETTE: [[f32; 3]; 4] = [
        [0.85, 0.2, 0.2],
        [0.95, 0.85, 0.7],
        [0.2, 0.3, 0.8],
        [0.1, 0.65, 0.2],
    ];

    pub fn sphere(segments: usize, rings: usize) -> TriMesh {
        uv_sphere(Vec3::from(CENTRE), 1.0, segments, rings)
    }

    pub fn centroid(mesh: &TriMesh, t: usize) -> Vec3 {
        let c = mesh.corners(t);
        (c[0] + c[1] + c[2]) / 3.0 - Vec3::from(CENTRE)
    }

    /// Ground-truth parts: 0 = cap above a tilted plane (a boundary that
    /// cuts across the mesh rings, so it is jagged), 2 = bottom, 1 = middle
    /// band; plus a spot of label 3 on the front (an island of < 20 faces)
    /// when `spot`.
    pub fn truth_labels(mesh: &TriMesh, spot: bool) -> Vec<u32> {
        let n = Vec3::new(0.35, 0.0, 1.0).normalize();
        let spot_at = Vec3::new(0.25, -1.0, 0.05).normalize();
        (0..mesh.triangles.len())
            .map(|t| {
                let c = centroid(mesh, t);
                if spot && (c - spot_at).length() < 0.1 {
                    3
                } else if c.dot(n) > 0.3 {
                    0
                } else if c.z < -0.35 {
                    2
                } else {
                    1
                }
            })
            .collect()
    }

    /// Four views (yaw 0, 90, 180, 270) framing z in [0.25, 2.65], so faces
    /// below about z = 0.25 (the sphere's bottom) are never seen.
    pub fn cameras(res: u32) -> Vec<Camera> {
        [0.0, 90.0, 180.0, 270.0]
            .iter()
            .map(|&yaw| Camera::model_sheet(yaw, [0.0, 0.0, 1.45], 5.0, 2.4, [res, res]))
            .collect()
    }

    /// A smooth random warp with control points in `[-amp, amp]` pixels.
    pub fn warp(res: usize, amp: f32, seed: u64) -> BsplineGrid<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = 6;
        let control = (0..n * n)
            .map(|_| [rng.random_range(-amp..amp), rng.random_range(-amp..amp)])
            .collect();
        BsplineGrid::new(n, res, res, control).unwrap()
    }

    /// Bilinear displacement between pixel centres.
    pub fn disp_at(disp: &[[f32; 2]], w: usize, x: f64, y: f64) -> [f64; 2] {
        let h = disp.len() / w;
        let f = |c: f64, s: usize| {
            let f = (c - 0.5).clamp(0.0, (s - 1) as f64);
            let i = (f.floor() as usize).min(s - 1);
            (i, (i + 1).min(s - 1), f - i as f64)
        };
        let (x0, x1, tx) = f(x, w);
        let (y0, y1, ty) = f(y, h);
        let mut o = [0f64; 2];
        for (ix, iy, wt) in [
            (x0, y0, (1.0 - tx) * (1.0 - ty)),
            (x1, y0, tx * (1.0 - ty)),
            (x0, y1, (1.0 - tx) * ty),
            (x1, y1, tx * ty),
        ] {
            let d = disp[ix + w * iy];
            o[0] += wt * d[0] as f64;
            o[1] += wt * d[1] as f64;
        }
        o
    }

    /// The drawing of one view: for each drawing pixel q the rendered pixel
    /// p with p + D(p) = q (fixed point), its face's truth label, and the
    /// palette colour plus uniform noise of `noise`.
    pub fn drawing(
        mesh: &TriMesh,
        labels: &[u32],
        camera: &Camera,
        warp: &BsplineGrid<f32>,
        noise: f32,
        seed: u64,
    ) -> (Image, Vec<u32>) {
        let pos: Vec<[f32; 3]> = mesh.positions.iter().map(|p| p.to_array()).collect();
        let vr = super::rasterize_view(&pos, &mesh.triangles, camera).unwrap();
        let (w, h) = (vr.raster.width, vr.raster.height);
        let disp = warp.displacement();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut img = vec![[0f32; 4]; w * h];
        let mut lab = vec![BACKGROUND; w * h];
        for y in 0..h {
            for x in 0..w {
                let q = [x as f64 + 0.5, y as f64 + 0.5];
                let mut p = q;
                for _ in 0..50 {
                    let d = disp_at(&disp, w, p[0], p[1]);
                    p = [q[0] - d[0], q[1] - d[1]];
                }
                let (px, py) = (p[0].floor(), p[1].floor());
                if px < 0.0 || py < 0.0 || px >= w as f64 || py >= h as f64 {
                    continue;
                }
                let t = vr.raster.triangle[px as usize + w * py as usize];
                if t == NO_TRIANGLE {
                    continue;
                }
                let l = labels[t as usize];
                let c = PALETTE[l as usize];
                let mut n = || rng.random_range(-noise..=noise);
                img[x + w * y] = [
                    (c[0] + n()).clamp(0.0, 1.0),
                    (c[1] + n()).clamp(0.0, 1.0),
                    (c[2] + n()).clamp(0.0, 1.0),
                    1.0,
                ];
                lab[x + w * y] = l;
            }
        }
        (Image::new(w, h, img).unwrap(), lab)
    }
}

#[cfg(test)]
mod tests {
    use super::fixture::*;
    use super::*;
    use crate::mesh::Bvh;

    struct Scene {
        mesh: TriMesh,
        pos: Vec<[f32; 3]>,
        truth: Vec<u32>,
        cameras: Vec<Camera>,
        warps: Vec<BsplineGrid<f32>>,
        colours: Vec<Image>,
        labels: Vec<Vec<u32>>,
    }

    fn scene(segments: usize, rings: usize, res: u32, amp: f32) -> Scene {
        let mesh = sphere(segments, rings);
        let truth = truth_labels(&mesh, true);
        let cameras = cameras(res);
        let warps: Vec<_> = (0..cameras.len())
            .map(|k| fixture::warp(res as usize, amp, 10 + k as u64))
            .collect();
        let (colours, labels) = cameras
            .iter()
            .zip(&warps)
            .enumerate()
            .map(|(k, (c, w))| drawing(&mesh, &truth, c, w, 0.04, 100 + k as u64))
            .unzip();
        let pos = mesh.positions.iter().map(|p| p.to_array()).collect();
        Scene {
            mesh,
            pos,
            truth,
            cameras,
            warps,
            colours,
            labels,
        }
    }

    fn run(
        s: &Scene,
        warps: &[BsplineGrid<f32>],
        cfg: &ColouringConfig,
    ) -> (MeshColouring, ColouringLog) {
        colour_mesh(
            &s.pos,
            &s.mesh.triangles,
            &s.cameras,
            warps,
            &s.colours,
            &s.labels,
            &PALETTE,
            cfg,
            &Job::new(),
        )
        .unwrap()
    }

    #[test]
    fn recovers_parts_fills_unseen_removes_islands_and_smooths_on_surface() {
        let s = scene(64, 32, 160, 2.5);
        let (c, log) = run(&s, &s.warps, &ColouringConfig::default());
        println!("{log:?}");
        let nf = s.mesh.triangles.len();
        let truth_no_spot = truth_labels(&s.mesh, false);
        let seen: Vec<usize> = (0..nf).filter(|&t| c.seen[t]).collect();
        let correct = seen
            .iter()
            .filter(|&&t| c.face_labels[t] == truth_no_spot[t])
            .count();
        let acc = correct as f64 / seen.len() as f64;
        println!(
            "faces {nf}, seen {}, accuracy on seen faces {acc:.4}",
            seen.len()
        );
        assert!(acc > 0.97, "accuracy {acc}");

        // The bottom below the frames is never seen, nor are the sliver
        // triangles at the top pole (on the silhouette of every horizontal
        // view); both take their neighbours' label (bottom part 2, cap 0).
        let unseen: Vec<usize> = (0..nf).filter(|&t| !c.seen[t]).collect();
        let bottom: Vec<usize> = unseen
            .iter()
            .copied()
            .filter(|&t| centroid(&s.mesh, t).z < -0.5)
            .collect();
        println!(
            "{} unseen faces, {} of them at the bottom",
            unseen.len(),
            bottom.len()
        );
        assert!(bottom.len() > 100, "{} unseen bottom faces", bottom.len());
        for &t in &unseen {
            let z = centroid(&s.mesh, t).z;
            assert!(!(-0.5..=0.95).contains(&z), "unseen face {t} at z {z}");
            assert_eq!(
                c.face_labels[t],
                if z < 0.0 { 2 } else { 0 },
                "unseen face {t}"
            );
        }

        // The drawn spot (an island of < 20 faces) is gone, and no
        // same-label component under 20 faces is left.
        let spot = (0..nf).filter(|&t| s.truth[t] == 3).count();
        assert!(spot > 0 && spot < 20, "spot has {spot} faces");
        assert!(c.face_labels.iter().all(|&l| l != 3));
        let topo = Topology::build(&s.mesh);
        let (off, adj) = topo.face_adjacency();
        let (_, members) = label_components(&c.face_labels, &off, &adj);
        assert!(
            members.iter().all(|m| m.len() >= 20),
            "{:?}",
            members.iter().map(|m| m.len()).collect::<Vec<_>>()
        );

        // Smoothing keeps boundary vertices on the input surface and
        // shortens the jagged tilted-plane boundary.
        let bvh = Bvh::build(&s.mesh);
        let moved: Vec<Vec3> = c.positions.iter().map(|&p| Vec3::from(p)).collect();
        let worst = bvh
            .closest_points(&moved)
            .unwrap()
            .iter()
            .map(|h| h.distance)
            .fold(0f32, f32::max);
        let n_moved = moved
            .iter()
            .zip(&s.mesh.positions)
            .filter(|(a, b)| (**a - **b).length() > 1e-6)
            .count();
        println!(
            "boundary length {:.4} -> {:.4} m, {n_moved} vertices moved, max distance to surface {worst:e}",
            log.boundary_length_before, log.boundary_length_after
        );
        assert!(worst < 1e-4, "{worst}");
        assert!(n_moved > 20);
        assert!(log.boundary_length_after < log.boundary_length_before);
        // The tilted cap boundary (labels 0 | 1) is a staircase of mesh
        // edges; its true curve is a circle of radius sqrt(1 - 0.3^2).
        let cap_length = |pos: &[[f32; 3]]| -> f64 {
            (0..topo.edges.len())
                .filter(|&e| {
                    let f = topo.faces_of_edge(e);
                    f.len() == 2 && {
                        let (a, b) = (c.face_labels[f[0] as usize], c.face_labels[f[1] as usize]);
                        a.min(b) == 0 && a.max(b) == 1
                    }
                })
                .map(|e| {
                    let [a, b] = topo.edges[e];
                    (Vec3::from(pos[a as usize]) - Vec3::from(pos[b as usize])).length() as f64
                })
                .sum()
        };
        let truth_len = 2.0 * std::f64::consts::PI * (1.0f64 - 0.09).sqrt();
        let (before, after) = (cap_length(&s.pos), cap_length(&c.positions));
        println!("cap boundary length {before:.4} -> {after:.4} m (circle {truth_len:.4} m)");
        assert!(after - truth_len < 0.6 * (before - truth_len));
        assert!(c.boundary_edges.iter().all(|&[a, b]| a < b));
        assert!(c
            .face_colours
            .iter()
            .zip(&c.face_labels)
            .all(|(col, &l)| *col == PALETTE[l as usize]));
        assert!(
            log.view_label_agreement.iter().all(|&a| a > 0.9),
            "{:?}",
            log.view_label_agreement
        );

        // Without the warps the drawings disagree with the mesh: the
        // initial colours a_t (Eq. 14) are further from the truth.
        let zero: Vec<_> = (0..4)
            .map(|_| BsplineGrid::zeros(6, 160, 160).unwrap())
            .collect();
        let (c0, _) = run(&s, &zero, &ColouringConfig::default());
        let acc0 = seen
            .iter()
            .filter(|&&t| c0.face_labels[t] == truth_no_spot[t])
            .count() as f64
            / seen.len() as f64;
        let mean_de = |m: &MeshColouring| {
            seen.iter()
                .map(|&t| {
                    crate::image::delta_e76(
                        srgb_to_lab(m.initial_colours[t]),
                        srgb_to_lab(PALETTE[s.truth[t] as usize]),
                    ) as f64
                })
                .sum::<f64>()
                / seen.len() as f64
        };
        let (de, de0) = (mean_de(&c), mean_de(&c0));
        println!("without warps: accuracy {acc0:.4}; mean Delta-E of a_t to the truth {de:.2} with warps, {de0:.2} without");
        assert!(de < de0);
    }

    #[test]
    fn deterministic_and_the_cut_lowers_the_energy() {
        let s = scene(32, 16, 96, 1.5);
        let cfg = ColouringConfig {
            majority_iterations: 0,
            min_island_faces: 0,
            boundary_smoothing_iterations: 0,
            ..ColouringConfig::default()
        };
        let (a, la) = run(&s, &s.warps, &cfg);
        let (b, _) = run(&s, &s.warps, &cfg);
        assert_eq!(a, b);
        assert!(la.energy_final <= la.energy_initial);
        // No smoothing iterations: no vertex moves.
        assert!(a.positions == s.pos);
    }

    #[test]
    fn islands_under_the_threshold_take_their_dominant_neighbour_label() {
        let mesh = sphere(32, 16);
        let nf = mesh.triangles.len();
        // Label 1: the 12 faces nearest one point; label 2: the 40 nearest
        // another; label 0 elsewhere.
        let nearest = |dir: Vec3, n: usize| {
            let mut order: Vec<usize> = (0..nf).collect();
            order.sort_by(|&a, &b| {
                let da = (centroid(&mesh, a).normalize() - dir).length();
                let db = (centroid(&mesh, b).normalize() - dir).length();
                da.partial_cmp(&db).unwrap()
            });
            order.truncate(n);
            order
        };
        let mut labels = vec![0u32; nf];
        let small = nearest(Vec3::new(1.0, 0.0, 0.0), 12);
        let big = nearest(Vec3::new(-1.0, 0.0, 0.0), 40);
        small.iter().for_each(|&t| labels[t] = 1);
        big.iter().for_each(|&t| labels[t] = 2);
        let topo = Topology::build(&mesh);
        let (off, adj) = topo.face_adjacency();
        let (removed, faces) = remove_islands(&mut labels, &off, &adj, 20);
        assert_eq!((removed, faces), (1, 12));
        assert!(small.iter().all(|&t| labels[t] == 0));
        assert!(big.iter().all(|&t| labels[t] == 2));
    }

    #[test]
    fn small_triangles_are_sampled_at_their_centroid() {
        // A 2-face quad far smaller than a pixel in front of a big one.
        let pos = vec![
            [-1.0, 0.0, -1.0],
            [1.0, 0.0, -1.0],
            [1.0, 0.0, 1.0],
            [-1.0, 0.0, 1.0],
            [0.001, -0.1, 0.001],
            [0.002, -0.1, 0.001],
            [0.001, -0.1, 0.002],
        ];
        let tris = vec![[0, 1, 2], [0, 2, 3], [4, 5, 6]];
        let cam = Camera::model_sheet(0.0, [0.0, 0.0, 0.0], 5.0, 3.0, [32, 32]);
        let img = Image::filled(32, 32, [0.2, 0.3, 0.8, 1.0]).unwrap();
        let (c, log) = colour_mesh(
            &pos,
            &tris,
            &[cam],
            &[BsplineGrid::zeros(4, 32, 32).unwrap()],
            &[img],
            &[vec![1; 32 * 32]],
            &[[0.9, 0.1, 0.1], [0.2, 0.3, 0.8]],
            &ColouringConfig::default(),
            &Job::new(),
        )
        .unwrap();
        assert_eq!(c.seen, vec![true, true, true]);
        assert_eq!(log.centroid_only_faces, 1);
        assert_eq!(c.face_labels, vec![1, 1, 1]);
        assert!((c.initial_colours[2][2] - 0.8).abs() < 1e-5);
    }

    #[test]
    fn bad_inputs_are_rejected_with_named_culprits() {
        let s = scene(16, 8, 32, 0.5);
        let job = Job::new();
        let cfg = ColouringConfig::default();
        let e = colour_mesh(
            &s.pos,
            &s.mesh.triangles,
            &s.cameras,
            &s.warps[..2],
            &s.colours,
            &s.labels,
            &PALETTE,
            &cfg,
            &job,
        )
        .unwrap_err();
        assert!(e.to_string().contains("warps"), "{e}");
        let mut labels = s.labels.clone();
        labels[1][5] = 9;
        let e = colour_mesh(
            &s.pos,
            &s.mesh.triangles,
            &s.cameras,
            &s.warps,
            &s.colours,
            &labels,
            &PALETTE,
            &cfg,
            &job,
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("view 1") && e.to_string().contains("label 9"),
            "{e}"
        );
        let bad = [[0u32, 1, 99999]];
        assert!(colour_mesh(
            &s.pos, &bad, &s.cameras, &s.warps, &s.colours, &s.labels, &PALETTE, &cfg, &job
        )
        .is_err());
        let warps: Vec<_> = (0..4)
            .map(|_| BsplineGrid::zeros(4, 16, 32).unwrap())
            .collect();
        let e = colour_mesh(
            &s.pos,
            &s.mesh.triangles,
            &s.cameras,
            &warps,
            &s.colours,
            &s.labels,
            &PALETTE,
            &cfg,
            &job,
        )
        .unwrap_err();
        assert!(e.to_string().contains("resolution"), "{e}");
        job.cancel();
        assert_eq!(
            colour_mesh(
                &s.pos,
                &s.mesh.triangles,
                &s.cameras,
                &s.warps,
                &s.colours,
                &s.labels,
                &PALETTE,
                &cfg,
                &job
            )
            .unwrap_err(),
            Error::Cancelled
        );
    }

    /// Timing at the pipeline's target size: a 20k-face mesh, 8 views at
    /// 1024^2, then the decals and one layered render. Run by hand:
    /// `cargo test -p limber-core --lib colouring::tests::timing -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn timing_20k_faces_8_views_1024() {
        use crate::pipeline::model_sheet::decals::{lift_decals, DecalConfig};
        use crate::pipeline::model_sheet::layers::{render_layers, LayerConfig};
        use crate::pipeline::model_sheet::types::DecalLayer;
        let mesh = sphere(100, 101);
        assert_eq!(mesh.triangles.len(), 20000);
        let truth = truth_labels(&mesh, true);
        let res = 1024u32;
        let cameras: Vec<Camera> = (0..8)
            .map(|k| Camera::model_sheet(45.0 * k as f64, [0.0, 0.0, 1.45], 5.0, 2.4, [res, res]))
            .collect();
        let warps: Vec<_> = (0..8).map(|k| fixture::warp(1024, 6.0, k)).collect();
        let (colours, labels): (Vec<_>, Vec<_>) = cameras
            .iter()
            .zip(&warps)
            .enumerate()
            .map(|(k, (c, w))| drawing(&mesh, &truth, c, w, 0.04, k as u64))
            .unzip();
        let pos: Vec<[f32; 3]> = mesh.positions.iter().map(|p| p.to_array()).collect();
        let t = std::time::Instant::now();
        let (c, log) = colour_mesh(
            &pos,
            &mesh.triangles,
            &cameras,
            &warps,
            &colours,
            &labels,
            &PALETTE,
            &ColouringConfig::default(),
            &Job::new(),
        )
        .unwrap();
        let colour_s = t.elapsed().as_secs_f64();
        let truth_no_spot = truth_labels(&mesh, false);
        let seen: Vec<usize> = (0..mesh.triangles.len()).filter(|&t| c.seen[t]).collect();
        let acc = seen
            .iter()
            .filter(|&&t| c.face_labels[t] == truth_no_spot[t])
            .count() as f64
            / seen.len() as f64;
        println!("colour_mesh {colour_s:.2} s (sampling {:.2}, cut {:.2}, refine {:.2}), accuracy {acc:.4}, {log:?}", log.sampling_s, log.cut_s, log.refine_s);
        // One 40x40 decal per view.
        let decals: Vec<DecalLayer> = (0..8)
            .map(|k| DecalLayer {
                view: k,
                background_label: 1,
                pixels: (0..1600)
                    .map(|i| {
                        (
                            [492 + (i % 40) as u32, 400 + (i / 40) as u32],
                            [0.0, 0.0, 0.0],
                        )
                    })
                    .collect(),
            })
            .collect();
        let t = std::time::Instant::now();
        let (cloud, dlog) = lift_decals(
            &c.positions,
            &mesh.triangles,
            &cameras,
            &warps,
            &decals,
            &DecalConfig::default(),
            &Job::new(),
        )
        .unwrap();
        println!(
            "lift_decals {:.2} s for {} points",
            t.elapsed().as_secs_f64(),
            dlog.points
        );
        let t = std::time::Instant::now();
        let layers = render_layers(
            &c.positions,
            &mesh.triangles,
            &c.face_colours,
            &c.face_labels,
            &cloud,
            &cameras[0],
            &LayerConfig::default(),
        )
        .unwrap();
        println!(
            "render_layers {:.2} s per 1024^2 view",
            t.elapsed().as_secs_f64()
        );
        assert!(acc > 0.97);
        assert!(layers.lines.data.iter().any(|p| p[3] > 0.0));
    }
}
