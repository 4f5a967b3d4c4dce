//! Decal point clouds (paper 003, Sec. 6.2): every kept decal pixel is lifted
//! to a coloured 3D point on (or just in front of) the mesh, using the depth
//! map of the mesh in the decal's view, extended into the background by
//! nearest-neighbour filling so that pixels just outside the silhouette get
//! the depth of the nearest surface pixel.
//!
//! Correspondence (Eq. 7): a mesh point rendering at pixel `p` is seen in the
//! drawing at `q = p + D(p)`. A decal pixel centre `q` is mapped back to the
//! rendered pixel `p` solving `p + D(p) = q` by fixed-point iteration.

use serde::{Deserialize, Serialize};

use super::colouring::{check_mesh, check_warp, rasterize_view, ViewRaster};
use super::types::DecalLayer;
use crate::error::{Error, Result};
use crate::image::{distance_transform, BsplineGrid, Mask};
use crate::job::Job;
use crate::render::{Camera, NO_TRIANGLE};

/// Settings of [`lift_decals`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DecalConfig {
    /// Most fixed-point iterations `p <- q - D(p)` when inverting the warp
    /// (it contracts with rate `|dD/dp|`, far below 1 for the smooth fields
    /// of Sec. 5.3; 30 is our cap).
    pub warp_inversion_iterations: usize,
    /// Stop once `|p + D(p) - q|` is below this many pixels (our choice:
    /// far below the pixel the answer is rounded to).
    pub warp_inversion_tolerance_px: f64,
    /// Points are moved this many pixel-widths toward the camera so that a
    /// renderer drawing them with a depth test does not z-fight with the
    /// surface they lie on (our choice: a quarter pixel is invisible in the
    /// view yet clears f32 depth noise).
    pub camera_offset_px: f64,
}

impl Default for DecalConfig {
    fn default() -> Self {
        Self {
            warp_inversion_iterations: 30,
            warp_inversion_tolerance_px: 1e-3,
            camera_offset_px: 0.25,
        }
    }
}

/// Lifted decal points, one per kept decal pixel, in input order (decal by
/// decal, pixel by pixel).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DecalCloud {
    /// World positions (Blender space).
    pub points: Vec<[f32; 3]>,
    /// sRGB colour of each point (the decal pixel's).
    pub colours: Vec<[f32; 3]>,
    /// The view each point was drawn in.
    pub views: Vec<u32>,
    /// The mesh triangle each point lies on (or, outside the silhouette,
    /// the triangle of the nearest surface pixel): its visibility decides
    /// the point's in the layered render (Sec. 6.3).
    pub nearest_face: Vec<u32>,
}

/// What [`lift_decals`] did, for the run report.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct DecalLog {
    pub decals: usize,
    pub points: usize,
    /// Points whose rendered pixel was background, lifted with the
    /// nearest-neighbour extended depth.
    pub extended_points: usize,
    /// Largest `|p + D(p) - q|` left after the warp inversion, in pixels.
    pub max_inversion_residual_px: f64,
    /// Points whose inversion did not reach the tolerance (also warned).
    pub unconverged_points: usize,
    pub seconds: f64,
}

/// The displacement field of one view at pixel centres, sampled bilinearly
/// (edge values held beyond the outer centres).
struct Field {
    width: usize,
    height: usize,
    disp: Vec<[f32; 2]>,
}

impl Field {
    fn at(&self, x: f64, y: f64) -> [f64; 2] {
        let axis = |c: f64, size: usize| -> (usize, usize, f64) {
            let f = (c - 0.5).clamp(0.0, (size - 1) as f64);
            let i0 = (f.floor() as usize).min(size - 1);
            (i0, (i0 + 1).min(size - 1), f - i0 as f64)
        };
        let (x0, x1, tx) = axis(x, self.width);
        let (y0, y1, ty) = axis(y, self.height);
        let d = |ix: usize, iy: usize| self.disp[ix + self.width * iy];
        let mut out = [0f64; 2];
        for (ix, iy, w) in [
            (x0, y0, (1.0 - tx) * (1.0 - ty)),
            (x1, y0, tx * (1.0 - ty)),
            (x0, y1, (1.0 - tx) * ty),
            (x1, y1, tx * ty),
        ] {
            let v = d(ix, iy);
            out[0] += w * v[0] as f64;
            out[1] += w * v[1] as f64;
        }
        out
    }
}

/// Solves `p + D(p) = q` by `p <- q - D(p)` from `p = q`; returns `p` and
/// the residual in pixels.
fn invert_warp(field: &Field, q: [f64; 2], iterations: usize, tol: f64) -> ([f64; 2], f64) {
    let mut p = q;
    let residual = |p: [f64; 2]| {
        let d = field.at(p[0], p[1]);
        ((p[0] + d[0] - q[0]).powi(2) + (p[1] + d[1] - q[1]).powi(2)).sqrt()
    };
    for _ in 0..iterations {
        if residual(p) <= tol {
            break;
        }
        let d = field.at(p[0], p[1]);
        p = [q[0] - d[0], q[1] - d[1]];
    }
    (p, residual(p))
}

/// A view's depth map and its nearest-neighbour extension.
struct ExtendedDepth {
    vr: ViewRaster,
    /// For every pixel, the covered pixel nearest to it (itself if covered).
    nearest: Vec<u32>,
    field: Field,
}

fn extended_depth(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    camera: &Camera,
    warp: &BsplineGrid<f32>,
) -> Result<ExtendedDepth> {
    let vr = rasterize_view(positions, triangles, camera)?;
    let (w, h) = (vr.raster.width, vr.raster.height);
    let covered: Vec<u8> = vr
        .raster
        .triangle
        .iter()
        .map(|&t| (t != NO_TRIANGLE) as u8)
        .collect();
    let nearest = distance_transform(&Mask::new(w, h, covered)?).nearest;
    Ok(ExtendedDepth {
        field: Field {
            width: w,
            height: h,
            disp: warp.displacement(),
        },
        vr,
        nearest,
    })
}

/// Lifts every decal pixel to a 3D point (Sec. 6.2).
///
/// For a decal pixel `(x, y)` of view `k` the drawing point is its centre
/// `q = (x + 0.5, y + 0.5)`; the rendered point `p` solves `p + D^k(p) = q`
/// (fixed-point iteration, `D^k` bilinear between pixel centres). If `p`'s
/// pixel is covered, the depth is the plane at `p` of the front triangle
/// that contains `p` (the pixel's, or one shown in the 3x3 pixels around
/// it; exact on the mesh), or the pixel's rasterised depth if none does
/// (a sliver); if it is background, the depth and triangle of the nearest covered pixel (the
/// paper's nearest-neighbour extended depth map, via the exact feature
/// transform of [`distance_transform`]). The point is unprojected with the
/// orthographic camera at that depth less
/// [`DecalConfig::camera_offset_px`] pixel-widths.
///
/// Errors on non-orthographic cameras, a decal naming a missing view, a
/// pixel outside its view or a non-finite colour.
pub fn lift_decals(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    cameras: &[Camera],
    warps: &[BsplineGrid<f32>],
    decals: &[DecalLayer],
    cfg: &DecalConfig,
    job: &Job,
) -> Result<(DecalCloud, DecalLog)> {
    let start = std::time::Instant::now();
    check_mesh(positions, triangles)?;
    if warps.len() != cameras.len() {
        return Err(Error::input(format!(
            "decals got {} cameras and {} warps; give one warp per view",
            cameras.len(),
            warps.len()
        )));
    }
    if !(cfg.warp_inversion_tolerance_px.is_finite() && cfg.warp_inversion_tolerance_px > 0.0) {
        return Err(Error::input(format!(
            "decal warp_inversion_tolerance_px is {}; it must be a positive number",
            cfg.warp_inversion_tolerance_px
        )));
    }
    if !(cfg.camera_offset_px.is_finite() && cfg.camera_offset_px >= 0.0) {
        return Err(Error::input(format!(
            "decal camera_offset_px is {}; it must be a finite number >= 0",
            cfg.camera_offset_px
        )));
    }
    for (d, decal) in decals.iter().enumerate() {
        let cam = cameras.get(decal.view).ok_or_else(|| {
            Error::input(format!(
                "decal {d} belongs to view {} but there are only {} views",
                decal.view,
                cameras.len()
            ))
        })?;
        let view = cam.view()?;
        if view.perspective {
            return Err(Error::input(format!(
                "decal {d}: view {} has a perspective camera; model-sheet decals are lifted with orthographic cameras",
                decal.view
            )));
        }
        check_warp(decal.view, cam, &warps[decal.view])?;
        let [w, h] = cam.resolution;
        for (i, (xy, c)) in decal.pixels.iter().enumerate() {
            if xy[0] >= w || xy[1] >= h {
                return Err(Error::input(format!(
                    "decal {d} pixel {i} at ({}, {}) lies outside view {}'s {w}x{h} image",
                    xy[0], xy[1], decal.view
                )));
            }
            if c.iter().any(|v| !v.is_finite()) {
                return Err(Error::input(format!(
                    "decal {d} pixel {i} has a non-finite colour {c:?}"
                )));
            }
        }
    }

    let mut maps: Vec<Option<ExtendedDepth>> = (0..cameras.len()).map(|_| None).collect();
    let mut cloud = DecalCloud::default();
    let mut log = DecalLog {
        decals: decals.len(),
        ..DecalLog::default()
    };
    for (d, decal) in decals.iter().enumerate() {
        job.step(d, decals.len())?;
        let v = decal.view;
        if maps[v].is_none() {
            maps[v] = Some(extended_depth(
                positions,
                triangles,
                &cameras[v],
                &warps[v],
            )?);
        }
        let Some(map) = maps[v].as_ref() else {
            continue;
        };
        let vr = &map.vr;
        let (w, h) = (vr.raster.width, vr.raster.height);
        let k = vr.view.px_per_unit;
        let rot = vr.view.camera_from_world_rot;
        let offset = cfg.camera_offset_px / k;
        for &(xy, colour) in &decal.pixels {
            let q = [xy[0] as f64 + 0.5, xy[1] as f64 + 0.5];
            let (p, res) = invert_warp(
                &map.field,
                q,
                cfg.warp_inversion_iterations,
                cfg.warp_inversion_tolerance_px,
            );
            log.max_inversion_residual_px = log.max_inversion_residual_px.max(res);
            if res > cfg.warp_inversion_tolerance_px {
                log.unconverged_points += 1;
            }
            let ix = (p[0].floor().max(0.0) as usize).min(w - 1);
            let iy = (p[1].floor().max(0.0) as usize).min(h - 1);
            let i = ix + w * iy;
            let (face, depth) = if vr.raster.triangle[i] != NO_TRIANGLE {
                // `p` is off its pixel's centre: the triangle containing it
                // is the pixel's or one shown in the 3x3 block around it.
                let (x0, x1) = (ix.saturating_sub(1), (ix + 1).min(w - 1));
                let (y0, y1) = (iy.saturating_sub(1), (iy + 1).min(h - 1));
                let block = std::iter::once(i)
                    .chain((y0..=y1).flat_map(|y| (x0..=x1).map(move |x| x + w * y)));
                block
                    .filter_map(|j| {
                        let t = vr.raster.triangle[j];
                        (t != NO_TRIANGLE)
                            .then(|| plane_depth(vr, triangles, t, p).map(|d| (t, d)))
                            .flatten()
                    })
                    .next()
                    .unwrap_or((vr.raster.triangle[i], vr.raster.depth[i] as f64))
            } else {
                let n = map.nearest[i] as usize;
                if n >= vr.raster.triangle.len() {
                    return Err(Error::input(format!(
                        "decal {d}: view {v} shows no part of the mesh, so its decal cannot be lifted; check the view's camera"
                    )));
                }
                log.extended_points += 1;
                (vr.raster.triangle[n], vr.raster.depth[n] as f64)
            };
            // Camera space (x right, y up, z toward the viewer), then world.
            let pc = [
                (p[0] - w as f64 * 0.5) / k,
                -(p[1] - h as f64 * 0.5) / k,
                -(depth - offset),
            ];
            let e = vr.view.eye;
            let world = [0, 1, 2]
                .map(|a| (e[a] + rot[0][a] * pc[0] + rot[1][a] * pc[1] + rot[2][a] * pc[2]) as f32);
            cloud.points.push(world);
            cloud.colours.push(colour);
            cloud.views.push(v as u32);
            cloud.nearest_face.push(face);
        }
    }
    if log.unconverged_points > 0 {
        job.warn(format!(
            "decals: the warp inversion left {} points above {} px (worst {:.3} px); the warp may fold",
            log.unconverged_points, cfg.warp_inversion_tolerance_px, log.max_inversion_residual_px
        ));
    }
    log.points = cloud.points.len();
    log.seconds = start.elapsed().as_secs_f64();
    Ok((cloud, log))
}

/// Depth of triangle `t`'s plane at screen point `p` when `p` lies inside
/// its screen projection (barycentrics >= -1e-6), else `None`.
fn plane_depth(vr: &ViewRaster, triangles: &[[u32; 3]], t: u32, p: [f64; 2]) -> Option<f64> {
    let tri = triangles.get(t as usize)?;
    let v = tri.map(|i| vr.screen[i as usize].map(|c| c as f64));
    let edge =
        |a: [f64; 3], b: [f64; 3]| (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
    let area =
        (v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[1][1] - v[0][1]) * (v[2][0] - v[0][0]);
    if area == 0.0 {
        return None;
    }
    let l = [
        edge(v[1], v[2]) / area,
        edge(v[2], v[0]) / area,
        edge(v[0], v[1]) / area,
    ];
    if l.iter().any(|&x| x < -1e-6) {
        return None;
    }
    Some(l[0] * v[0][2] + l[1] * v[1][2] + l[2] * v[2][2])
}

#[cfg(test)]
mod tests {
    use glam::Vec3;

    use super::*;
    use crate::mesh::{Bvh, TriMesh};
    use crate::pipeline::model_sheet::colouring::fixture::{self, disp_at, sphere};

    fn setup(res: u32) -> (TriMesh, Vec<[f32; 3]>, Vec<Camera>, Vec<BsplineGrid<f32>>) {
        let mesh = sphere(64, 32);
        let pos = mesh.positions.iter().map(|p| p.to_array()).collect();
        let cameras = fixture::cameras(res);
        let warps = (0..cameras.len())
            .map(|k| fixture::warp(res as usize, 3.0, 40 + k as u64))
            .collect();
        (mesh, pos, cameras, warps)
    }

    #[test]
    fn lifted_mark_lands_on_the_truth_through_the_warp() {
        let res = 160u32;
        let (mesh, pos, cameras, warps) = setup(res);
        let view = cameras[1].view().unwrap();
        let k = view.px_per_unit;
        let disp = warps[1].displacement();
        // The known 3D mark: centroids of faces facing view 1 (+X) within
        // 20 degrees, drawn where the warp sends them.
        let toward = Vec3::new(1.0, 0.0, 0.0);
        let marks: Vec<Vec3> = (0..mesh.triangles.len())
            .map(|t| fixture::centroid(&mesh, t))
            .filter(|c| c.normalize().dot(toward) > 20f32.to_radians().cos())
            .map(|c| c + Vec3::from(fixture::CENTRE))
            .collect();
        assert!(marks.len() > 20);
        let pixels: Vec<([u32; 2], [f32; 3])> = marks
            .iter()
            .map(|m| {
                let p = view.project_point(m.as_dvec3().to_array());
                let d = disp_at(&disp, res as usize, p[0], p[1]);
                (
                    [(p[0] + d[0]).floor() as u32, (p[1] + d[1]).floor() as u32],
                    [0.1, 0.1, 0.1],
                )
            })
            .collect();
        let decal = DecalLayer {
            view: 1,
            background_label: 0,
            pixels: pixels.clone(),
        };
        let (cloud, log) = lift_decals(
            &pos,
            &mesh.triangles,
            &cameras,
            &warps,
            &[decal],
            &DecalConfig::default(),
            &Job::new(),
        )
        .unwrap();
        println!("{log:?}");
        assert_eq!(cloud.points.len(), marks.len());
        assert_eq!(log.extended_points, 0);
        assert!(log.max_inversion_residual_px < 1e-3);
        let bvh = Bvh::build(&mesh);
        let offset = DecalConfig::default().camera_offset_px / k;
        let mut worst = 0f64;
        let mut worst_surface = 0f64;
        let toward = view.camera_from_world_rot[2];
        let back = Vec3::new(toward[0] as f32, toward[1] as f32, toward[2] as f32) * offset as f32;
        for (i, (pt, m)) in cloud.points.iter().zip(&marks).enumerate() {
            // Undo the documented offset toward the camera, then compare.
            let err = (Vec3::from(*pt) - back - *m).length() as f64 * k;
            worst = worst.max(err);
            let hit = bvh.closest_point(Vec3::from(*pt));
            worst_surface = worst_surface.max(hit.distance as f64);
            // The point is seen through the warp at its decal pixel centre.
            let p = view.project_point(Vec3::from(*pt).as_dvec3().to_array());
            let d = disp_at(&disp, res as usize, p[0], p[1]);
            let q = [pixels[i].0[0] as f64 + 0.5, pixels[i].0[1] as f64 + 0.5];
            assert!(((p[0] + d[0] - q[0]).powi(2) + (p[1] + d[1] - q[1]).powi(2)).sqrt() < 0.01);
            assert_eq!(cloud.views[i], 1);
            assert_eq!(cloud.colours[i], [0.1, 0.1, 0.1]);
        }
        println!("worst error {worst:.3} px-equivalents, worst surface distance {worst_surface:e} m (offset {offset:e})");
        assert!(worst < 1.0, "{worst}");
        assert!(worst_surface <= offset + 1e-4, "{worst_surface}");
    }

    #[test]
    fn pixels_outside_the_silhouette_take_the_nearest_depth() {
        let res = 128u32;
        let (mesh, pos, cameras, _) = setup(res);
        let zero: Vec<_> = (0..4)
            .map(|_| BsplineGrid::zeros(4, 128, 128).unwrap())
            .collect();
        let vr = rasterize_view(&pos, &mesh.triangles, &cameras[0]).unwrap();
        // Rightmost covered pixel of the row through the centre, then 2 px
        // beyond it.
        let y = 56usize;
        let x_edge = (0..128)
            .rev()
            .find(|&x| vr.raster.triangle[x + 128 * y] != NO_TRIANGLE)
            .unwrap();
        let decal = DecalLayer {
            view: 0,
            background_label: 0,
            pixels: vec![([x_edge as u32 + 2, y as u32], [1.0, 0.0, 0.0])],
        };
        let (cloud, log) = lift_decals(
            &pos,
            &mesh.triangles,
            &cameras,
            &zero,
            &[decal],
            &DecalConfig::default(),
            &Job::new(),
        )
        .unwrap();
        assert_eq!(log.extended_points, 1);
        let k = vr.view.px_per_unit;
        let d = Bvh::build(&mesh)
            .closest_point(Vec3::from(cloud.points[0]))
            .distance as f64
            * k;
        println!("extended point {d:.3} px-equivalents from the surface");
        // 2 px beyond the outline, at the depth of a silhouette pixel whose
        // centre lies up to 1 px inside it: on a 43 px radius circle that
        // point sits sqrt(2 * 43 * 1) ~ 9 px in front of the outline, so
        // about 3 px off the surface.
        assert!(d < 4.0, "{d}");
        // The face is shown by a covered pixel at most 2 px away (the
        // exact feature transform's nearest covered pixel).
        let f = cloud.nearest_face[0];
        let near = (0..128 * 128).any(|j| {
            let (jx, jy) = ((j % 128) as f64, (j / 128) as f64);
            vr.raster.triangle[j] == f
                && (jx - (x_edge + 2) as f64).powi(2) + (jy - y as f64).powi(2) <= 4.0
        });
        assert!(near);
    }

    #[test]
    fn bad_decals_are_rejected() {
        let (mesh, pos, cameras, warps) = setup(64);
        let job = Job::new();
        let cfg = DecalConfig::default();
        let d = |view, x| DecalLayer {
            view,
            background_label: 0,
            pixels: vec![([x, 0], [0.0; 3])],
        };
        let e = lift_decals(
            &pos,
            &mesh.triangles,
            &cameras,
            &warps,
            &[d(7, 0)],
            &cfg,
            &job,
        )
        .unwrap_err();
        assert!(e.to_string().contains("view 7"), "{e}");
        let e = lift_decals(
            &pos,
            &mesh.triangles,
            &cameras,
            &warps,
            &[d(0, 64)],
            &cfg,
            &job,
        )
        .unwrap_err();
        assert!(e.to_string().contains("outside"), "{e}");
        let mut persp = cameras.clone();
        persp[0].kind = crate::render::CameraKind::Perspective;
        let e = lift_decals(
            &pos,
            &mesh.triangles,
            &persp,
            &warps,
            &[d(0, 1)],
            &cfg,
            &job,
        )
        .unwrap_err();
        assert!(e.to_string().contains("orthographic"), "{e}");
    }
}
