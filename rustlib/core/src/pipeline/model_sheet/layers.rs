//! The layered render of a coloured model-sheet mesh (paper 003, Sec. 6.3):
//! a flat colour layer, a line layer (silhouettes, contours and palette
//! boundaries, drawn only where visible) and a decal layer (points splatted
//! as small discs, each visible where its triangle is), composited in the
//! paper's order: colour, then lines, then decals. Warps are not applied
//! (the paper: they only compensate the drawings' distortions).

use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::colouring::{check_mesh, rasterize_view, ViewRaster};
use super::decals::DecalCloud;
use crate::error::{Error, Result};
use crate::image::Image;
use crate::mesh::{Topology, TriMesh};
use crate::render::{Camera, NO_TRIANGLE};

/// Settings of [`render_layers`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LayerConfig {
    /// Stroke width in pixels (our choice: 2 px reads as an ink line at the
    /// 1024 px renders of the paper's figures).
    pub line_width_px: f32,
    /// Stroke colour, sRGB (black ink, our choice).
    pub line_colour: [f32; 3],
    /// Draw the edges between differently labelled faces (Sec. 6.3: "edges
    /// at color boundaries additionally rendered as lines").
    pub boundary_lines: bool,
    /// A line sample is visible when its depth is within this many
    /// pixel-widths of the front surface around it (our choice: 1.5 px
    /// absorbs the depth slope between the edge and the neighbouring pixel
    /// centres).
    pub line_depth_tolerance_px: f64,
    /// Radius of a decal point's disc in pixels (decal points come one per
    /// drawing pixel; 0.75 px closes the gaps between neighbours at equal
    /// resolution, our choice).
    pub decal_radius_px: f32,
    /// A decal point whose triangle is not the front one at its pixel is
    /// still visible when it is within this many pixel-widths of the front
    /// depth (our choice, as for lines).
    pub decal_depth_tolerance_px: f64,
}

impl Default for LayerConfig {
    fn default() -> Self {
        Self {
            line_width_px: 2.0,
            line_colour: [0.0, 0.0, 0.0],
            boundary_lines: true,
            line_depth_tolerance_px: 1.5,
            decal_radius_px: 0.75,
            decal_depth_tolerance_px: 2.0,
        }
    }
}

/// The rendered layers, all sRGB with straight alpha, the camera's size.
#[derive(Debug, Clone, PartialEq)]
pub struct Layers {
    /// Flat face colours, alpha 1 on the mesh and 0 elsewhere.
    pub colour: Image,
    /// Line colour, alpha = stroke coverage.
    pub lines: Image,
    /// Decal colours, alpha = disc coverage.
    pub decals: Image,
    /// `decals over (lines over colour)`.
    pub composite: Image,
}

/// Which kind of feature line an edge is, for the line layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Feature {
    /// Open mesh border (one face).
    Border,
    /// Between a front- and a back-facing face (includes the silhouette of
    /// a closed mesh).
    Contour,
    /// Between faces of different palette labels.
    LabelBoundary,
}

/// Feature edges of the mesh in this view: `(edge index, kind)`.
fn feature_edges(
    mesh: &TriMesh,
    topo: &Topology,
    face_labels: &[u32],
    toward_camera: Vec3,
    boundary_lines: bool,
) -> Vec<(usize, Feature)> {
    // Facing of each face: +1 front, -1 back, 0 degenerate (never a contour).
    let facing: Vec<i8> = mesh
        .triangles
        .iter()
        .map(|&[a, b, c]| {
            let p = |i: u32| mesh.positions[i as usize];
            let n = (p(b) - p(a)).cross(p(c) - p(a));
            let d = n.dot(toward_camera);
            if n.length_squared() == 0.0 || d == 0.0 {
                0
            } else if d > 0.0 {
                1
            } else {
                -1
            }
        })
        .collect();
    let mut out = Vec::new();
    for e in 0..topo.edges.len() {
        let faces = topo.faces_of_edge(e);
        if faces.len() == 1 {
            out.push((e, Feature::Border));
            continue;
        }
        let f = |i: usize| faces[i] as usize;
        let front = (0..faces.len()).any(|i| facing[f(i)] > 0);
        let back = (0..faces.len()).any(|i| facing[f(i)] < 0);
        if front && back {
            out.push((e, Feature::Contour));
        } else if boundary_lines && (1..faces.len()).any(|i| face_labels[f(i)] != face_labels[f(0)])
        {
            out.push((e, Feature::LabelBoundary));
        }
    }
    out
}

/// Size of one pixel in metres at `depth` (the depth tolerance unit).
fn pixel_metres(vr: &ViewRaster, depth: f64) -> f64 {
    if vr.view.perspective {
        depth.max(0.0) / vr.view.px_per_unit
    } else {
        1.0 / vr.view.px_per_unit
    }
}

/// Whether a line sample at screen `(x, y, depth)` on an edge with faces
/// `faces` is visible: some pixel of the 3x3 block around it is background,
/// shows one of the edge's faces, or has front depth no nearer than the
/// sample's minus the tolerance.
fn line_sample_visible(vr: &ViewRaster, s: [f64; 3], faces: &[u32], tol_px: f64) -> bool {
    let (w, h) = (vr.raster.width as i64, vr.raster.height as i64);
    let (cx, cy) = (s[0].floor() as i64, s[1].floor() as i64);
    if cx < 0 || cy < 0 || cx >= w || cy >= h {
        return false;
    }
    let tol = tol_px * pixel_metres(vr, s[2]);
    for y in (cy - 1).max(0)..=(cy + 1).min(h - 1) {
        for x in (cx - 1).max(0)..=(cx + 1).min(w - 1) {
            let i = (x + w * y) as usize;
            let t = vr.raster.triangle[i];
            if t == NO_TRIANGLE || faces.contains(&t) || s[2] <= vr.raster.depth[i] as f64 + tol {
                return true;
            }
        }
    }
    false
}

/// Antialiased coverage of a disc or capsule of radius `r` at distance `d`.
#[inline]
fn coverage(r: f64, d: f64) -> f32 {
    (r + 0.5 - d).clamp(0.0, 1.0) as f32
}

/// Max-combines a capsule from `a` to `b` (screen x, y) of radius `r` into
/// `alpha`.
fn stamp_capsule(alpha: &mut [f32], w: usize, h: usize, a: [f64; 2], b: [f64; 2], r: f64) {
    let pad = r + 1.0;
    let x0 = (a[0].min(b[0]) - pad).floor().max(0.0) as usize;
    let y0 = (a[1].min(b[1]) - pad).floor().max(0.0) as usize;
    let x1 = ((a[0].max(b[0]) + pad).ceil().max(0.0) as usize).min(w);
    let y1 = ((a[1].max(b[1]) + pad).ceil().max(0.0) as usize).min(h);
    let ab = [b[0] - a[0], b[1] - a[1]];
    let len2 = ab[0] * ab[0] + ab[1] * ab[1];
    for y in y0..y1 {
        for x in x0..x1 {
            let p = [x as f64 + 0.5, y as f64 + 0.5];
            let t = if len2 > 0.0 {
                (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let d = ((p[0] - a[0] - t * ab[0]).powi(2) + (p[1] - a[1] - t * ab[1]).powi(2)).sqrt();
            let c = coverage(r, d);
            let o = &mut alpha[x + w * y];
            if c > *o {
                *o = c;
            }
        }
    }
}

/// `src over dst`, straight alpha.
fn over(src: [f32; 4], dst: [f32; 4]) -> [f32; 4] {
    let a = src[3] + dst[3] * (1.0 - src[3]);
    if a <= 0.0 {
        return [0.0; 4];
    }
    let mut out = [0.0, 0.0, 0.0, a];
    for c in 0..3 {
        out[c] = (src[c] * src[3] + dst[c] * dst[3] * (1.0 - src[3])) / a;
    }
    out
}

/// Renders the three layers of Sec. 6.3 and their composite in `camera`.
///
/// - colour: each pixel centre covered by the mesh gets its front face's
///   `face_colours` entry, unshaded;
/// - lines: open borders, contours (edges between a front- and a back-facing
///   face, so the silhouette of a closed mesh) and, if
///   [`LayerConfig::boundary_lines`], palette boundaries (edges between
///   faces of different `face_labels`). Each edge is cut into half-pixel
///   pieces; a piece is drawn as a `line_width_px` wide capsule when its
///   midpoint passes the visibility test (a 3x3 pixel block around it holds
///   background, one of the edge's faces, or a front depth within
///   `line_depth_tolerance_px`), the Freestyle approach of deciding
///   visibility on the 3D edge and stroking in 2D;
/// - decals: each point is a disc of `decal_radius_px`, visible when its
///   `nearest_face` is the front face at its pixel, or its depth is within
///   `decal_depth_tolerance_px` of the front depth there, or its pixel is
///   background but its face is front-facing and shows somewhere in the
///   view (points lifted just outside the silhouette); at each pixel the
///   disc with the largest coverage wins (ties: nearest, then first);
/// - composite: colour, then lines over it, then decals over both (the
///   paper's "compositing the color, line, and decal layers in sequence").
///
/// Face winding is taken as outward (counter-clockwise seen from outside).
#[allow(clippy::too_many_arguments)]
pub fn render_layers(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    face_colours: &[[f32; 3]],
    face_labels: &[u32],
    decals: &DecalCloud,
    camera: &Camera,
    cfg: &LayerConfig,
) -> Result<Layers> {
    check_mesh(positions, triangles)?;
    let nf = triangles.len();
    if face_colours.len() != nf || face_labels.len() != nf {
        return Err(Error::input(format!(
            "layers got {} face colours and {} face labels for {nf} triangles; give one of each per triangle",
            face_colours.len(),
            face_labels.len()
        )));
    }
    if let Some(t) = face_colours
        .iter()
        .position(|c| c.iter().any(|v| !v.is_finite()))
    {
        return Err(Error::input(format!("face colour {t} is not finite")));
    }
    let np = decals.points.len();
    if decals.colours.len() != np || decals.nearest_face.len() != np {
        return Err(Error::input(format!(
            "the decal cloud has {np} points, {} colours and {} nearest faces; they must match",
            decals.colours.len(),
            decals.nearest_face.len()
        )));
    }
    if let Some(i) = decals.nearest_face.iter().position(|&f| f as usize >= nf) {
        return Err(Error::input(format!(
            "decal point {i} names triangle {} but the mesh has {nf}; lift decals on this mesh",
            decals.nearest_face[i]
        )));
    }
    if let Some(i) = (0..np).find(|&i| {
        decals.points[i].iter().any(|v| !v.is_finite())
            || decals.colours[i].iter().any(|v| !v.is_finite())
    }) {
        return Err(Error::input(format!(
            "decal point {i} has a non-finite position or colour"
        )));
    }
    let positive = |name: &str, v: f64| {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(Error::input(format!(
                "layers {name} is {v}; it must be a positive number"
            )))
        }
    };
    positive("line_width_px", cfg.line_width_px as f64)?;
    positive("decal_radius_px", cfg.decal_radius_px as f64)?;
    positive("line_depth_tolerance_px", cfg.line_depth_tolerance_px)?;
    positive("decal_depth_tolerance_px", cfg.decal_depth_tolerance_px)?;
    if cfg.line_colour.iter().any(|v| !v.is_finite()) {
        return Err(Error::input("layers line_colour is not finite"));
    }

    let vr = rasterize_view(positions, triangles, camera)?;
    let (w, h) = (vr.raster.width, vr.raster.height);
    let colour: Vec<[f32; 4]> = vr
        .raster
        .triangle
        .iter()
        .map(|&t| match face_colours.get(t as usize) {
            Some(c) if t != NO_TRIANGLE => [c[0], c[1], c[2], 1.0],
            _ => [0.0; 4],
        })
        .collect();

    // --- Lines ---
    let mesh = TriMesh::new(
        positions.iter().map(|&p| Vec3::from(p)).collect(),
        triangles.to_vec(),
    )?;
    let topo = Topology::build(&mesh);
    let rot = vr.view.camera_from_world_rot;
    let toward_camera = Vec3::new(rot[2][0] as f32, rot[2][1] as f32, rot[2][2] as f32);
    let features = feature_edges(&mesh, &topo, face_labels, toward_camera, cfg.boundary_lines);
    let mut line_alpha = vec![0f32; w * h];
    let r = cfg.line_width_px as f64 * 0.5;
    for &(e, _kind) in &features {
        let [a, b] = topo.edges[e];
        let sa = vr.screen[a as usize].map(|c| c as f64);
        let sb = vr.screen[b as usize].map(|c| c as f64);
        if sa[2] <= vr.view.clip_start || sb[2] <= vr.view.clip_start {
            continue;
        }
        let len = ((sb[0] - sa[0]).powi(2) + (sb[1] - sa[1]).powi(2)).sqrt();
        let pieces = ((len / 0.5).ceil() as usize).max(1);
        let faces = topo.faces_of_edge(e);
        let at = |t: f64| [0, 1, 2].map(|c| sa[c] + (sb[c] - sa[c]) * t);
        for j in 0..pieces {
            let (t0, t1) = (j as f64 / pieces as f64, (j + 1) as f64 / pieces as f64);
            let mid = at(0.5 * (t0 + t1));
            if line_sample_visible(&vr, mid, faces, cfg.line_depth_tolerance_px) {
                let (p0, p1) = (at(t0), at(t1));
                stamp_capsule(&mut line_alpha, w, h, [p0[0], p0[1]], [p1[0], p1[1]], r);
            }
        }
    }
    let lc = cfg.line_colour;
    let lines: Vec<[f32; 4]> = line_alpha
        .iter()
        .map(|&a| {
            if a > 0.0 {
                [lc[0], lc[1], lc[2], a]
            } else {
                [0.0; 4]
            }
        })
        .collect();

    // --- Decals ---
    let mut face_shown = vec![false; nf];
    for &t in &vr.raster.triangle {
        if let Some(s) = face_shown.get_mut(t as usize) {
            *s = true;
        }
    }
    let front_facing = |t: usize| -> bool {
        let [a, b, c] = triangles[t];
        let p = |i: u32| Vec3::from(positions[i as usize]);
        (p(b) - p(a)).cross(p(c) - p(a)).dot(toward_camera) > 0.0
    };
    let proj = vr.view.project::<f32>(&decals.points)?;
    // Per pixel: (coverage, depth, point) of the winning disc.
    let mut best: Vec<(f32, f32, u32)> = vec![(0.0, f32::INFINITY, u32::MAX); w * h];
    let dr = cfg.decal_radius_px as f64;
    for (i, s) in proj.screen.xyz.iter().enumerate() {
        let s = s.map(|c| c as f64);
        if s[2] <= vr.view.clip_start {
            continue;
        }
        let face = decals.nearest_face[i];
        let (cx, cy) = (s[0].floor(), s[1].floor());
        if cx < 0.0 || cy < 0.0 || cx >= w as f64 || cy >= h as f64 {
            continue;
        }
        let pix = cx as usize + w * cy as usize;
        let front = vr.raster.triangle[pix];
        let visible = if front == NO_TRIANGLE {
            face_shown[face as usize] && front_facing(face as usize)
        } else {
            front == face
                || s[2]
                    <= vr.raster.depth[pix] as f64
                        + cfg.decal_depth_tolerance_px * pixel_metres(&vr, s[2])
        };
        if !visible {
            continue;
        }
        let x0 = (s[0] - dr - 1.0).floor().max(0.0) as usize;
        let y0 = (s[1] - dr - 1.0).floor().max(0.0) as usize;
        let x1 = ((s[0] + dr + 1.0).ceil() as usize).min(w);
        let y1 = ((s[1] + dr + 1.0).ceil() as usize).min(h);
        for y in y0..y1 {
            for x in x0..x1 {
                let d = ((x as f64 + 0.5 - s[0]).powi(2) + (y as f64 + 0.5 - s[1]).powi(2)).sqrt();
                let c = coverage(dr, d);
                if c <= 0.0 {
                    continue;
                }
                let b = &mut best[x + w * y];
                let z = s[2] as f32;
                if c > b.0 || (c == b.0 && z < b.1) {
                    *b = (c, z, i as u32);
                }
            }
        }
    }
    let decal_px: Vec<[f32; 4]> = best
        .iter()
        .map(|&(c, _, i)| match decals.colours.get(i as usize) {
            Some(col) => [col[0], col[1], col[2], c],
            None => [0.0; 4],
        })
        .collect();

    let composite: Vec<[f32; 4]> = (0..w * h)
        .map(|i| over(decal_px[i], over(lines[i], colour[i])))
        .collect();
    Ok(Layers {
        colour: Image::new(w, h, colour)?,
        lines: Image::new(w, h, lines)?,
        decals: Image::new(w, h, decal_px)?,
        composite: Image::new(w, h, composite)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{distance_transform, Mask};
    use crate::pipeline::model_sheet::colouring::fixture::{self, sphere, PALETTE};

    struct Setup {
        pos: Vec<[f32; 3]>,
        tris: Vec<[u32; 3]>,
        labels: Vec<u32>,
        colours: Vec<[f32; 3]>,
    }

    fn setup() -> Setup {
        let mesh = sphere(64, 32);
        let labels = fixture::truth_labels(&mesh, false);
        let colours = labels.iter().map(|&l| PALETTE[l as usize]).collect();
        Setup {
            pos: mesh.positions.iter().map(|p| p.to_array()).collect(),
            tris: mesh.triangles,
            labels,
            colours,
        }
    }

    #[test]
    fn lines_on_silhouette_and_label_boundaries_not_in_flat_interiors() {
        let s = setup();
        let res = 128usize;
        let cam = Camera::model_sheet(0.0, [0.0, 0.0, 1.0], 5.0, 2.4, [res as u32; 2]);
        let cfg = LayerConfig::default();
        let layers = render_layers(
            &s.pos,
            &s.tris,
            &s.colours,
            &s.labels,
            &DecalCloud::default(),
            &cam,
            &cfg,
        )
        .unwrap();
        let vr = rasterize_view(&s.pos, &s.tris, &cam).unwrap();
        let tri = &vr.raster.triangle;
        // Image-space truth: silhouette pixels (covered, with an uncovered
        // 4-neighbour) and label-boundary pixels (a 4-neighbour of another
        // label).
        let mut sil = vec![0u8; res * res];
        let mut bnd = vec![0u8; res * res];
        for y in 1..res - 1 {
            for x in 1..res - 1 {
                let i = x + res * y;
                if tri[i] == NO_TRIANGLE {
                    continue;
                }
                for j in [i - 1, i + 1, i - res, i + res] {
                    if tri[j] == NO_TRIANGLE {
                        sil[i] = 1;
                    } else if s.labels[tri[j] as usize] != s.labels[tri[i] as usize] {
                        bnd[i] = 1;
                    }
                }
            }
        }
        let alpha = |i: usize| layers.lines.data[i][3];
        let frac = |m: &[u8]| {
            let on: Vec<usize> = (0..m.len()).filter(|&i| m[i] == 1).collect();
            on.iter().filter(|&&i| alpha(i) > 0.5).count() as f64 / on.len() as f64
        };
        let (fs, fb) = (frac(&sil), frac(&bnd));
        println!("line coverage: silhouette {fs:.3}, label boundaries {fb:.3}");
        assert!(fs > 0.95 && fb > 0.95);
        let any: Vec<u8> = sil.iter().zip(&bnd).map(|(a, b)| a | b).collect();
        let dist = distance_transform(&Mask::new(res, res, any).unwrap());
        let interior: Vec<usize> = (0..res * res)
            .filter(|&i| tri[i] != NO_TRIANGLE && dist.distance[i] > cfg.line_width_px + 1.5)
            .collect();
        assert!(interior.len() > 1000);
        assert!(interior.iter().all(|&i| alpha(i) == 0.0));
        // The colour layer is the flat face colour; the composite shows the
        // ink on lines and the flat colour inside.
        for &i in &interior {
            let c = s.colours[tri[i] as usize];
            assert_eq!(layers.colour.data[i], [c[0], c[1], c[2], 1.0]);
            assert_eq!(layers.composite.data[i], [c[0], c[1], c[2], 1.0]);
        }
        // No boundary lines when switched off: label-boundary pixels away
        // from the silhouette lose their ink.
        let off = LayerConfig {
            boundary_lines: false,
            ..cfg.clone()
        };
        let plain = render_layers(
            &s.pos,
            &s.tris,
            &s.colours,
            &s.labels,
            &DecalCloud::default(),
            &cam,
            &off,
        )
        .unwrap();
        let sil_dist = distance_transform(&Mask::new(res, res, sil.clone()).unwrap());
        let inner_bnd: Vec<usize> = (0..res * res)
            .filter(|&i| bnd[i] == 1 && sil_dist.distance[i] > 4.0)
            .collect();
        assert!(!inner_bnd.is_empty());
        assert!(inner_bnd.iter().all(|&i| plain.lines.data[i][3] == 0.0));
    }

    #[test]
    fn hidden_back_edges_draw_no_lines() {
        // Two parallel squares, the back one smaller and fully hidden: its
        // border must not show through the front one.
        let pos = vec![
            [-1.0, 0.0, -1.0],
            [1.0, 0.0, -1.0],
            [1.0, 0.0, 1.0],
            [-1.0, 0.0, 1.0],
            [-0.5, 1.0, -0.5],
            [0.5, 1.0, -0.5],
            [0.5, 1.0, 0.5],
            [-0.5, 1.0, 0.5],
        ];
        let tris = vec![[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]];
        let cam = Camera::model_sheet(0.0, [0.0, 0.0, 0.0], 5.0, 3.0, [64, 64]);
        let colours = vec![[1.0, 1.0, 1.0]; 4];
        let layers = render_layers(
            &pos,
            &tris,
            &colours,
            &[0; 4],
            &DecalCloud::default(),
            &cam,
            &LayerConfig::default(),
        )
        .unwrap();
        let a = |x: usize, y: usize| layers.lines.data[x + 64 * y][3];
        // Front border at x = +-1 m -> pixel 32 +- 21.3; back border at
        // +-0.5 m -> 32 +- 10.7 (hidden).
        assert!(a(53, 32) > 0.5 && a(10, 32) > 0.5);
        assert_eq!(a(43, 32), 0.0);
        assert_eq!(a(21, 32), 0.0);
        // Seen from behind, the small square's border is in front.
        let back = Camera::model_sheet(180.0, [0.0, 0.0, 0.0], 5.0, 3.0, [64, 64]);
        let layers = render_layers(
            &pos,
            &tris,
            &colours,
            &[0; 4],
            &DecalCloud::default(),
            &back,
            &LayerConfig::default(),
        )
        .unwrap();
        assert!(
            layers.lines.data[43 + 64 * 32][3] > 0.5 || layers.lines.data[42 + 64 * 32][3] > 0.5
        );
    }

    #[test]
    fn back_side_decals_are_hidden_in_the_front_view() {
        let s = setup();
        let mesh = sphere(64, 32);
        // Decal points on the face centroids nearest the front (-Y) and back
        // (+Y) poles of the equator.
        let pick = |dir: glam::Vec3| {
            (0..s.tris.len())
                .max_by(|&a, &b| {
                    let da = fixture::centroid(&mesh, a).normalize().dot(dir);
                    let db = fixture::centroid(&mesh, b).normalize().dot(dir);
                    da.partial_cmp(&db).unwrap()
                })
                .unwrap()
        };
        let (f, b) = (pick(glam::Vec3::NEG_Y), pick(glam::Vec3::Y));
        let c =
            |t: usize| (fixture::centroid(&mesh, t) + glam::Vec3::from(fixture::CENTRE)).to_array();
        let cloud = DecalCloud {
            points: vec![c(f), c(b)],
            colours: vec![[0.0, 1.0, 0.0], [1.0, 0.0, 1.0]],
            views: vec![0, 2],
            nearest_face: vec![f as u32, b as u32],
        };
        let res = 128u32;
        let front = Camera::model_sheet(0.0, [0.0, 0.0, 1.0], 5.0, 2.4, [res; 2]);
        let back = Camera::model_sheet(180.0, [0.0, 0.0, 1.0], 5.0, 2.4, [res; 2]);
        let at = |cam: &Camera, p: [f32; 3]| {
            let s = cam.view().unwrap().project_point(p.map(|v| v as f64));
            s[0].floor() as usize + res as usize * s[1].floor() as usize
        };
        let cfg = LayerConfig::default();
        let lf =
            render_layers(&s.pos, &s.tris, &s.colours, &s.labels, &cloud, &front, &cfg).unwrap();
        let lb =
            render_layers(&s.pos, &s.tris, &s.colours, &s.labels, &cloud, &back, &cfg).unwrap();
        let (pf, pb) = (at(&front, cloud.points[0]), at(&front, cloud.points[1]));
        // The back point projects onto the mesh in the front view: hidden,
        // not off the silhouette.
        let vr = rasterize_view(&s.pos, &s.tris, &front).unwrap();
        assert_ne!(vr.raster.triangle[pb], NO_TRIANGLE);
        let d = lf.decals.data[pf];
        assert!(d[3] > 0.5 && d[..3] == [0.0, 1.0, 0.0], "{d:?}");
        // The composite mixes the decal over the flat colour by its alpha.
        let under = lf.colour.data[pf];
        let comp = lf.composite.data[pf];
        assert!((comp[1] - (d[3] + under[1] * (1.0 - d[3]))).abs() < 1e-5);
        let qb = at(&back, cloud.points[1]);
        let d = lb.decals.data[qb];
        assert!(d[3] > 0.5 && d[..3] == [1.0, 0.0, 1.0], "{d:?}");
        // Nowhere in the front view is the back decal's colour.
        assert!(lf.decals.data.iter().all(|p| p[3] == 0.0 || p[1] == 1.0));
        assert!(lb.decals.data.iter().all(|p| p[3] == 0.0 || p[0] == 1.0));
    }

    #[test]
    fn mismatched_inputs_are_rejected() {
        let s = setup();
        let cam = Camera::model_sheet(0.0, [0.0, 0.0, 1.0], 5.0, 2.4, [32, 32]);
        let cfg = LayerConfig::default();
        let e = render_layers(
            &s.pos,
            &s.tris,
            &s.colours[1..],
            &s.labels,
            &DecalCloud::default(),
            &cam,
            &cfg,
        )
        .unwrap_err();
        assert!(e.to_string().contains("face colours"), "{e}");
        let cloud = DecalCloud {
            points: vec![[0.0; 3]],
            colours: vec![[0.0; 3]],
            views: vec![0],
            nearest_face: vec![u32::MAX - 1],
        };
        let e =
            render_layers(&s.pos, &s.tris, &s.colours, &s.labels, &cloud, &cam, &cfg).unwrap_err();
        assert!(e.to_string().contains("decal point 0"), "{e}");
        let bad = LayerConfig {
            line_width_px: 0.0,
            ..cfg
        };
        assert!(render_layers(
            &s.pos,
            &s.tris,
            &s.colours,
            &s.labels,
            &DecalCloud::default(),
            &cam,
            &bad
        )
        .is_err());
    }
}
