//! The fixed data of the warp fit, built once at working resolution: the
//! downsampled drawings, the renders of the (fixed) mesh, the soft label
//! masks of Eq. 11, the adjacent view pairs and the visible surface-point
//! terms of Eq. 9. None of it depends on the warps, which only move where
//! it is sampled.

use glam::Vec3;

use super::objective::PairTerm;
use crate::error::{Error, Result};
use crate::image::{distance_transform, Image, Mask, Raster};
use crate::mesh::{SurfaceAnchors, TriMesh};
use crate::pipeline::model_sheet::types::BACKGROUND;
use crate::real::Real;
use crate::render::{self, CameraView, NO_TRIANGLE};

/// The working image size of one view and its ratio to the full size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct WorkingSize {
    pub width: usize,
    pub height: usize,
    /// `[width / full width, height / full height]`: working pixel
    /// coordinates are full-resolution ones times this.
    pub scale: [f64; 2],
}

impl WorkingSize {
    /// The full size scaled so its long side is at most `long_side`
    /// (never upsampled).
    pub fn new(full_width: usize, full_height: usize, long_side: usize) -> Self {
        let long = full_width.max(full_height);
        let (width, height) = if long <= long_side {
            (full_width, full_height)
        } else {
            let r = long_side as f64 / long as f64;
            (
                ((full_width as f64 * r).round() as usize).max(1),
                ((full_height as f64 * r).round() as usize).max(1),
            )
        };
        Self {
            width,
            height,
            scale: [
                width as f64 / full_width as f64,
                height as f64 / full_height as f64,
            ],
        }
    }

    /// The working pixel holding the centre of full-resolution pixel (x, y).
    fn bin_of(&self, x: usize, y: usize) -> usize {
        let bx = (((x as f64 + 0.5) * self.scale[0]) as usize).min(self.width - 1);
        let by = (((y as f64 + 0.5) * self.scale[1]) as usize).min(self.height - 1);
        bx + self.width * by
    }
}

/// The drawing side of Eq. 8 at working resolution: the box average (over
/// the full-resolution pixels whose centres fall in each working pixel) of
/// `[r m, g m, b m, m]` with `m` the drawing's mask, or of `[m]` alone when
/// `with_colour` is false. Premultiplying keeps background colour out of
/// the silhouette's averaged pixels. Returns the raster and the number of
/// working pixels the mask touches.
pub(crate) fn drawing_raster<T: Real>(
    colour: &Image,
    mask: &Mask,
    ws: &WorkingSize,
    with_colour: bool,
) -> (Raster<T>, usize) {
    let c = if with_colour { 4 } else { 1 };
    let n = ws.width * ws.height;
    let mut sum = vec![0f64; n * c];
    let mut count = vec![0u32; n];
    for y in 0..mask.height {
        for x in 0..mask.width {
            let b = ws.bin_of(x, y);
            count[b] += 1;
            let m = mask.data[x + mask.width * y] as f64;
            if with_colour {
                let p = colour.data[x + colour.width * y];
                for ch in 0..3 {
                    sum[b * 4 + ch] += p[ch] as f64 * m;
                }
                sum[b * 4 + 3] += m;
            } else {
                sum[b] += m;
            }
        }
    }
    let mut drawn = 0usize;
    let data = (0..n * c)
        .map(|i| {
            let k = count[i / c].max(1) as f64;
            T::of(sum[i] / k)
        })
        .collect();
    for b in 0..n {
        if sum[b * c + c - 1] > 0.0 {
            drawn += 1;
        }
    }
    (
        Raster {
            width: ws.width,
            height: ws.height,
            channels: c,
            data,
        },
        drawn,
    )
}

/// `Y^k` at working resolution: the label of the full-resolution pixel
/// under each working pixel's centre (labels are categorical, so they are
/// picked, not averaged).
pub(crate) fn working_labels(
    labels: &[u32],
    full_width: usize,
    full_height: usize,
    ws: &WorkingSize,
) -> Vec<u32> {
    let mut out = Vec::with_capacity(ws.width * ws.height);
    for y in 0..ws.height {
        let fy = (((y as f64 + 0.5) / ws.scale[1]) as usize).min(full_height - 1);
        for x in 0..ws.width {
            let fx = (((x as f64 + 0.5) / ws.scale[0]) as usize).min(full_width - 1);
            out.push(labels[fx + full_width * fy]);
        }
    }
    out
}

/// The camera of one view rendering at working resolution.
pub(crate) struct WorkingView {
    pub view: CameraView,
    pub size: WorkingSize,
}

impl WorkingView {
    /// A world point's working-resolution pixel position and view depth:
    /// the camera's full-resolution projection scaled by the size ratio
    /// (exact for continuous coordinates, whatever the rounding of sizes).
    pub fn project(&self, p: [f64; 3]) -> [f64; 3] {
        let s = self.view.project_point(p);
        [s[0] * self.size.scale[0], s[1] * self.size.scale[1], s[2]]
    }

    /// Rasterises the mesh at working resolution (front triangle, its
    /// barycentrics and depth per pixel).
    pub fn rasterize(
        &self,
        positions: &[[f32; 3]],
        triangles: &[[u32; 3]],
    ) -> Result<render::Raster<f32>> {
        let proj = self.view.project::<f32>(positions)?;
        let mut screen = proj.screen;
        let (sx, sy) = (self.size.scale[0] as f32, self.size.scale[1] as f32);
        for v in screen.xyz.iter_mut() {
            v[0] *= sx;
            v[1] *= sy;
        }
        screen.width = self.size.width;
        screen.height = self.size.height;
        render::rasterize(&screen, triangles)
    }
}

/// `R_col` of Eq. 8 in the layout of [`drawing_raster`]: `[r, g, b, 1]`
/// times coverage from the interpolated vertex colours, or `[coverage]`
/// without colours.
pub(crate) fn render_raster<T: Real>(
    raster: &render::Raster<f32>,
    triangles: &[[u32; 3]],
    vertex_colours: Option<&[[f32; 3]]>,
) -> Result<Raster<T>> {
    let coverage = raster.coverage();
    let (w, h) = (raster.width, raster.height);
    let Some(colours) = vertex_colours else {
        return Ok(Raster {
            width: w,
            height: h,
            channels: 1,
            data: coverage.iter().map(|&c| T::of(c as f64)).collect(),
        });
    };
    let flat: Vec<f32> = colours.iter().flatten().copied().collect();
    let rgb = render::interpolate(raster, triangles, &flat, 3)?;
    let mut data = Vec::with_capacity(w * h * 4);
    for (i, &c) in coverage.iter().enumerate() {
        for ch in 0..3 {
            data.push(T::of((rgb[i * 3 + ch] * c) as f64));
        }
        data.push(T::of(c as f64));
    }
    Ok(Raster {
        width: w,
        height: h,
        channels: 4,
        data,
    })
}

/// Eq. 10-11 for every label: channel `l` holds `max(0, 1 - d_l(p) / tau)`
/// with `d_l` the exact Euclidean distance (working pixels) to the nearest
/// pixel labelled `l`; labels absent from the view give a zero channel.
pub(crate) fn soft_label_masks<T: Real>(
    labels: &[u32],
    width: usize,
    height: usize,
    label_count: usize,
    tau: f64,
) -> Result<Raster<T>> {
    let mut data = vec![T::zero(); width * height * label_count];
    for l in 0..label_count {
        let indicator: Vec<u8> = labels.iter().map(|&y| (y as usize == l) as u8).collect();
        if !indicator.contains(&1) {
            continue;
        }
        let d = distance_transform(&Mask::new(width, height, indicator)?);
        for (i, &di) in d.distance.iter().enumerate() {
            data[i * label_count + l] = T::of((1.0 - di as f64 / tau).max(0.0));
        }
    }
    Ok(Raster {
        width,
        height,
        channels: label_count,
        data,
    })
}

/// The view pairs `V` of Eq. 9: views sorted by yaw (mod 360, ties by
/// index), each with the next one around the circle, the last closing the
/// loop with the first. A pair is kept only when its yaw gap is under 180
/// degrees: orthographic views 180 or more degrees apart share only their
/// silhouette rims, where the labels are least reliable. So 0/90/180/270
/// gives four pairs (the loop closes), 0/90/180 gives two (180 -> 0 is a
/// 180-degree gap), and two views give one pair at most.
pub(crate) fn view_pairs(yaws: &[f64]) -> Vec<(usize, usize)> {
    let k = yaws.len();
    if k < 2 {
        return Vec::new();
    }
    let mut order: Vec<usize> = (0..k).collect();
    let yaw = |i: usize| yaws[i].rem_euclid(360.0);
    order.sort_by(|&a, &b| yaw(a).total_cmp(&yaw(b)).then(a.cmp(&b)));
    let mut pairs = Vec::new();
    for i in 0..k {
        let (a, b) = (order[i], order[(i + 1) % k]);
        let gap = if i + 1 < k {
            yaw(b) - yaw(a)
        } else {
            360.0 - (yaw(a) - yaw(b))
        };
        if gap >= 180.0 {
            continue;
        }
        let pair = (a.min(b), a.max(b));
        if !pairs.contains(&pair) {
            pairs.push(pair);
        }
    }
    pairs
}

/// Depth-test visibility of a surface point on triangle `tri` projected to
/// `s = (x, y, depth)` in a view: the pixel under it must be covered, and
/// either by the point's own triangle or by a surface no nearer than the
/// point by more than `tolerance` metres.
fn visible(raster: &render::Raster<f32>, s: [f64; 3], tri: u32, tolerance: f64) -> bool {
    if !(s[0] >= 0.0 && s[1] >= 0.0) {
        return false;
    }
    let (x, y) = (s[0] as usize, s[1] as usize);
    if x >= raster.width || y >= raster.height {
        return false;
    }
    let i = x + raster.width * y;
    let front = raster.triangle[i];
    front != NO_TRIANGLE && (front == tri || s[2] <= raster.depth[i] as f64 + tolerance)
}

/// The consistency terms of Eq. 9: `count` area-weighted surface points
/// (seeded), and for each the view pairs in which it is visible in both
/// views, weighted `1 / (|S'| |V(x)|)` where `S'` are the points with at
/// least one such pair (points seen by no pair have no term to average).
/// Returns the terms and `|S'|`.
pub(crate) fn pair_terms(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    views: &[WorkingView],
    rasters: &[render::Raster<f32>],
    pairs: &[(usize, usize)],
    count: usize,
    seed: u64,
) -> Result<(Vec<PairTerm>, usize)> {
    if pairs.is_empty() || count == 0 {
        return Ok((Vec::new(), 0));
    }
    let mesh = TriMesh::new(
        positions.iter().map(|p| Vec3::from_array(*p)).collect(),
        triangles.to_vec(),
    )?;
    let anchors = SurfaceAnchors::sample(&mesh, count, seed)?;
    let points = anchors.positions(&mesh.positions);
    // Two working pixels of depth slack, in metres, per view.
    let tolerance: Vec<f64> = views
        .iter()
        .map(|v| 2.0 / (v.view.px_per_unit * v.size.scale[0].min(v.size.scale[1])))
        .collect();
    let mut terms = Vec::new();
    let mut used = 0usize;
    let mut seen: Vec<Option<[f64; 3]>> = vec![None; views.len()];
    for (x, &tri) in points.iter().zip(&anchors.triangle) {
        let p = [x.x as f64, x.y as f64, x.z as f64];
        for (k, v) in views.iter().enumerate() {
            let s = v.project(p);
            seen[k] = visible(&rasters[k], s, tri, tolerance[k]).then_some(s);
        }
        let first = terms.len();
        for &(a, b) in pairs {
            if let (Some(sa), Some(sb)) = (seen[a], seen[b]) {
                terms.push(PairTerm {
                    a,
                    b,
                    pa: [sa[0], sa[1]],
                    pb: [sb[0], sb[1]],
                    weight: 1.0,
                });
            }
        }
        let m = terms.len() - first;
        if m > 0 {
            used += 1;
            for t in &mut terms[first..] {
                t.weight = 1.0 / m as f64;
            }
        }
    }
    if used == 0 {
        return Ok((terms, 0));
    }
    for t in &mut terms {
        t.weight /= used as f64;
    }
    Ok((terms, used))
}

/// Separable Gaussian blur of every channel (`sigma` in pixels, cut at 3
/// sigma, edges clamped), for the coarse-to-fine schedule of the image loss.
/// Sigma 0 returns the raster unchanged.
pub(crate) fn blur<T: Real>(raster: &Raster<T>, sigma: f64) -> Result<Raster<T>> {
    if sigma <= 0.0 {
        return Ok(raster.clone());
    }
    let kernel: Vec<f64> = crate::volume::gaussian_kernel(sigma as f32, 3.0)?
        .into_iter()
        .map(|w| w as f64)
        .collect();
    let r = (kernel.len() / 2) as i64;
    let (w, h, c) = (raster.width, raster.height, raster.channels);
    let pass = |src: &[T], horizontal: bool| -> Vec<T> {
        let mut out = vec![T::zero(); src.len()];
        for y in 0..h {
            for x in 0..w {
                for ch in 0..c {
                    let mut acc = 0f64;
                    for (k, &kw) in kernel.iter().enumerate() {
                        let o = k as i64 - r;
                        let (sx, sy) = if horizontal {
                            ((x as i64 + o).clamp(0, w as i64 - 1) as usize, y)
                        } else {
                            (x, (y as i64 + o).clamp(0, h as i64 - 1) as usize)
                        };
                        acc += kw * src[(sx + w * sy) * c + ch].to64();
                    }
                    out[(x + w * y) * c + ch] = T::of(acc);
                }
            }
        }
        out
    };
    let data = pass(&pass(&raster.data, true), false);
    Ok(Raster {
        width: w,
        height: h,
        channels: c,
        data,
    })
}

/// Errors unless every label is below `label_count` or [`BACKGROUND`].
pub(crate) fn check_labels(
    labels: &[u32],
    label_count: usize,
    view: usize,
    width: usize,
) -> Result<()> {
    if let Some(i) = labels
        .iter()
        .position(|&l| l != BACKGROUND && l as usize >= label_count)
    {
        return Err(Error::input(format!(
            "view {view}: label {} at pixel ({}, {}) is not below label_count {label_count} nor BACKGROUND; pass the palette size as label_count",
            labels[i],
            i % width,
            i / width
        )));
    }
    Ok(())
}
