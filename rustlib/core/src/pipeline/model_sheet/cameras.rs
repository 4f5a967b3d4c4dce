//! Initial camera setup (paper 003 Sec. 5.1, Eq. 4-5): one orthographic view
//! per drawing, rotation `R_k` from the user's yaw, per-view scale `s_k` and
//! image-plane translation `t_k` fitted by differentiable rendering of the
//! fixed base mesh against the drawing's mask and flat colour layer.
//!
//! Also home of the Eq. 5 per-view loss ([`eq5_view_loss`]) that the mesh
//! deformation of Sec. 5.2 reuses, the working-resolution targets it
//! compares against ([`ViewTarget`]), and [`render_view`], the plain
//! "render this mesh in view k" that later stages need.
//!
//! Parameterisation. For a view with yaw `theta` the camera axes are
//! `x = (cos, sin, 0)`, `y = +Z`, `z = (sin, -cos, 0)` (DESIGN.md section 3,
//! [`Camera::model_sheet`]). With `c0` the base mesh's bounding-box centre,
//! a point projects to full-resolution pixels
//!
//! ```text
//! x_px = t_x + s (x . (p - c0)),     y_px = t_y - s (y . (p - c0))
//! ```
//!
//! which is Eq. 4's `[s_k R_k | t_k]` with `s` in pixels per metre and `t`
//! in pixels. The optimiser works on `(ln s, t_x, t_y)` (a log keeps `s`
//! positive and makes its step relative). The result is written back as a
//! Blender orthographic camera: `ortho_scale = max(w, h) / s` and a camera
//! position whose image-plane offset reproduces `t`.
//!
//! Silhouette gradients (DESIGN.md section 2): a first phase uses the soft
//! silhouette ([`crate::render::soft_silhouette`]) on the mask term alone,
//! whose wide basin pulls the initial box-fit guess even where the rendered
//! and drawn silhouettes barely overlap; the second phase uses point-sampled
//! rasterisation plus the antialias pass, which is exact at the silhouette
//! (so the fit converges to sub-pixel precision) and carries the colour term.

use std::time::Instant;

use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::types::FittedView;
use crate::error::{Error, Result};
use crate::image::{Image, Mask};
use crate::job::Job;
use crate::mesh::TriMesh;
use crate::optim::{Adam, ParamGroupConfig, Schedule};
use crate::real::Real;
use crate::render::{
    antialias, antialias_backward, antialias_events, interpolate, interpolate_backward, rasterize,
    rasterize_backward, soft_silhouette, soft_silhouette_backward, Camera, EdgeTopology,
    ScreenVertices, NO_TRIANGLE,
};

/// Settings of the camera fit. The paper gives none of these numbers (its
/// supplement is not available); each default is our choice, explained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Longest side, in pixels, of the working images the losses are
    /// rendered at; drawings are box-filtered down by an integer factor so
    /// that the longest side is at most this (choice: 256. Seven numbers per
    /// view do not need more: the antialiased silhouette localises edges to
    /// a fraction of a working pixel, and on the synthetic sheets 256 and
    /// 512 give the same IoU while 512 costs four times as much per step).
    pub working_max_side: usize,
    /// Longest side of the soft phase's images (choice: 64). The soft
    /// silhouette visits every triangle within its reach of a pixel, so its
    /// cost is pixels x (reach / image side)^2 x faces; a coarse image keeps
    /// that affordable on a 20k-face mesh, and the soft phase only has to
    /// bring the guess into the antialias phase's basin.
    pub soft_max_side: usize,
    /// Adam steps of the soft-silhouette phase (choice: 0 by default. The
    /// bounding-box initialisation already lands inside the antialias
    /// phase's basin on model sheets, whose drawings frame the whole
    /// character: on the synthetic sheets the soft phase changed no fitted
    /// camera (every view kept its antialias optimum) and cost 80 % of the
    /// stage. Set it to about 40 for drawings whose masks are cluttered or
    /// cropped, where the box fit starts far off; 40 steps move the guess by
    /// up to about 20 % of the silhouette.)
    pub soft_iterations: usize,
    /// Sharpness of the soft silhouette in squared soft-phase pixels
    /// (choice: 1.5 px^2 reaches about 3.7 px, 6 % of a 64 px image, beyond
    /// the silhouette; see `render::soft`).
    pub soft_sigma_px2: f64,
    /// Adam steps of the antialias phase (choice: 150 reach 0.1 px in our
    /// tests).
    pub antialias_iterations: usize,
    /// Adam learning rate of `ln s` (choice: 1 % per step at the start).
    pub lr_log_scale: f64,
    /// Adam learning rate of `t`, in working pixels per step (choice: 0.5).
    pub lr_translation_px: f64,
    /// Each phase decays its rates linearly to this fraction (choice: 0.02,
    /// so the last steps move by hundredths of a pixel).
    pub final_lr_fraction: f64,
    /// Weight of Eq. 5's mask term (paper: 1, the two terms are summed).
    pub mask_weight: f64,
    /// Weight of Eq. 5's colour term (paper: 1). Used only when the base
    /// mesh has vertex colours and colour layers are given.
    pub colour_weight: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            working_max_side: 256,
            soft_max_side: 64,
            soft_iterations: 0,
            soft_sigma_px2: 1.5,
            antialias_iterations: 150,
            lr_log_scale: 0.01,
            lr_translation_px: 0.5,
            final_lr_fraction: 0.02,
            mask_weight: 1.0,
            colour_weight: 1.0,
        }
    }
}

impl CameraConfig {
    pub(crate) fn validate(&self) -> Result<()> {
        if self.working_max_side < 8 || self.soft_max_side < 8 {
            return Err(Error::input(format!(
                "cameras: working_max_side is {} and soft_max_side {}; use at least 8 pixels (defaults 256 and 64)",
                self.working_max_side, self.soft_max_side
            )));
        }
        check_positive("cameras: soft_sigma_px2", self.soft_sigma_px2)?;
        check_positive("cameras: lr_log_scale", self.lr_log_scale)?;
        check_positive("cameras: lr_translation_px", self.lr_translation_px)?;
        check_positive("cameras: final_lr_fraction", self.final_lr_fraction)?;
        check_non_negative("cameras: mask_weight", self.mask_weight)?;
        check_non_negative("cameras: colour_weight", self.colour_weight)?;
        if self.mask_weight == 0.0 && self.colour_weight == 0.0 {
            return Err(Error::input(
                "cameras: mask_weight and colour_weight are both 0; nothing would be fitted",
            ));
        }
        Ok(())
    }
}

pub(crate) fn check_positive(what: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Error::input(format!(
            "{what} is {v}; it must be a positive number"
        )))
    }
}

pub(crate) fn check_non_negative(what: &str, v: f64) -> Result<()> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(Error::input(format!(
            "{what} is {v}; it must be finite and >= 0"
        )))
    }
}

/// The fit of one view, for the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraViewLog {
    pub yaw_deg: f64,
    /// `s_k` of the box-fit initial guess, full-resolution pixels per metre.
    pub initial_scale_px_per_m: f64,
    /// Fitted `s_k`, full-resolution pixels per metre.
    pub scale_px_per_m: f64,
    /// Fitted `t_k`: full-resolution pixel where the mesh's bounding-box
    /// centre projects.
    pub translation_px: [f64; 2],
    /// Eq. 5 loss of this view (antialiased render) at the initial guess,
    /// after the soft phase, and at the end.
    pub loss_initial: f64,
    pub loss_after_soft: f64,
    pub loss_final: f64,
    /// Whether the soft phase lowered the antialiased loss (else the view
    /// went on from its box-fit start).
    pub soft_phase_kept: bool,
}

/// Report of [`fit_cameras`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraLog {
    /// Working-resolution downsampling factor of each view.
    pub working_factor: Vec<usize>,
    /// Downsampling factor of each view in the soft phase.
    pub soft_factor: Vec<usize>,
    /// Whether Eq. 5's colour term was used.
    pub colour_term: bool,
    pub views: Vec<CameraViewLog>,
    pub seconds: f64,
}

/// Integer box-filter factor that brings `width x height` to at most
/// `max_side` pixels on the longer side.
pub fn working_factor(width: usize, height: usize, max_side: usize) -> usize {
    width.max(height).div_ceil(max_side.max(1)).max(1)
}

/// One drawing at working resolution: `factor x factor` blocks of the
/// drawing averaged into one pixel (blocks past the drawing's edge count
/// the missing pixels as background).
#[derive(Debug, Clone, PartialEq)]
pub struct ViewTarget<T> {
    pub width: usize,
    pub height: usize,
    pub factor: usize,
    /// `M_in^k`: mask coverage per working pixel, in [0, 1].
    pub mask: Vec<T>,
    /// `I_in^k`: colour premultiplied by the mask (background black),
    /// 3 values per working pixel; `None` when no colour layer is given.
    pub colour: Option<Vec<T>>,
}

impl<T: Real> ViewTarget<T> {
    /// Box-filters `mask` (and `colour`, premultiplied by the mask) down by
    /// `factor`. Errors if the colour layer's size differs from the mask's.
    pub fn from_drawing(mask: &Mask, colour: Option<&Image>, factor: usize) -> Result<Self> {
        if factor == 0 {
            return Err(Error::input(
                "view target: downsampling factor must be >= 1",
            ));
        }
        if mask.width == 0 || mask.height == 0 || mask.data.len() != mask.width * mask.height {
            return Err(Error::input(format!(
                "view target: mask of {}x{} pixels holds {} values",
                mask.width,
                mask.height,
                mask.data.len()
            )));
        }
        if let Some(img) = colour {
            if img.width != mask.width
                || img.height != mask.height
                || img.data.len() != mask.data.len()
            {
                return Err(Error::input(format!(
                    "view target: colour layer is {}x{} but the mask is {}x{}; give both at the drawing's size",
                    img.width, img.height, mask.width, mask.height
                )));
            }
        }
        let (w, h) = (mask.width.div_ceil(factor), mask.height.div_ceil(factor));
        let mut m = vec![0.0f64; w * h];
        let mut c = colour.map(|_| vec![0.0f64; w * h * 3]);
        for y in 0..mask.height {
            for x in 0..mask.width {
                let i = x + mask.width * y;
                if mask.data[i] == 0 {
                    continue;
                }
                let o = x / factor + w * (y / factor);
                m[o] += 1.0;
                if let (Some(c), Some(img)) = (c.as_mut(), colour) {
                    let p = img.data[i];
                    for k in 0..3 {
                        c[o * 3 + k] += p[k] as f64;
                    }
                }
            }
        }
        let inv = 1.0 / (factor * factor) as f64;
        Ok(Self {
            width: w,
            height: h,
            factor,
            mask: m.iter().map(|&v| T::of(v * inv)).collect(),
            colour: c.map(|c| c.iter().map(|&v| T::of(v * inv)).collect()),
        })
    }
}

/// Which silhouette the Eq. 5 loss renders (DESIGN.md section 2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Silhouette<T> {
    /// SoftRas silhouette of sharpness `sigma` (squared working pixels);
    /// mask term only (it has no colour).
    Soft { sigma: T },
    /// Point-sampled raster + antialias pass; mask and colour terms.
    Antialias,
}

/// The two terms of Eq. 5 for one view and the gradient of their weighted
/// sum with respect to the screen vertices.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewLoss<T> {
    /// `mean_p (R_mask - M_in)^2` over working pixels.
    pub mask: T,
    /// `mean_p sum_c (R_col - I_in)^2` (premultiplied, background black);
    /// zero when the colour term is off.
    pub colour: T,
    /// `mask_weight * mask + colour_weight * colour`.
    pub total: T,
    /// d total / d screen vertex `(x, y, depth)`, working pixels.
    pub d_screen: Vec<[T; 3]>,
}

/// Eq. 5 for one view: renders the mesh's mask (and, when `vertex_colours`
/// is given and the target has colour, its interpolated vertex colours,
/// premultiplied by coverage) at the target's working resolution, and
/// returns both terms with the gradient of the weighted sum. Terms are
/// means over working pixels (the paper's sums divided by the pixel count,
/// so weights do not depend on resolution). `vertex_colours` holds 3 values
/// per vertex; `screen` must be at the target's size.
#[allow(clippy::too_many_arguments)]
pub fn eq5_view_loss<T: Real>(
    screen: &ScreenVertices<T>,
    triangles: &[[u32; 3]],
    topo: &EdgeTopology,
    vertex_colours: Option<&[T]>,
    target: &ViewTarget<T>,
    silhouette: Silhouette<T>,
    mask_weight: T,
    colour_weight: T,
) -> Result<ViewLoss<T>> {
    if screen.width != target.width || screen.height != target.height {
        return Err(Error::input(format!(
            "Eq. 5 loss: screen is {}x{} but the target is {}x{}",
            screen.width, screen.height, target.width, target.height
        )));
    }
    let n = target.width * target.height;
    let inv_n = T::one() / T::of(n as f64);
    match silhouette {
        Silhouette::Soft { sigma } => {
            let soft = soft_silhouette(screen, triangles, sigma)?;
            let mut mask = T::zero();
            let d_image: Vec<T> = soft
                .image
                .iter()
                .zip(&target.mask)
                .map(|(&r, &m)| {
                    mask += (r - m) * (r - m);
                    T::of(2.0) * mask_weight * (r - m) * inv_n
                })
                .collect();
            let d_screen = soft_silhouette_backward(screen, triangles, &soft, &d_image)?;
            let mask = mask * inv_n;
            Ok(ViewLoss {
                mask,
                colour: T::zero(),
                total: mask_weight * mask,
                d_screen,
            })
        }
        Silhouette::Antialias => {
            let colours = match (vertex_colours, &target.colour) {
                (Some(vc), Some(tc)) => {
                    if vc.len() != screen.xyz.len() * 3 {
                        return Err(Error::input(format!(
                            "Eq. 5 loss: {} vertex colour values for {} vertices (3 per vertex)",
                            vc.len(),
                            screen.xyz.len()
                        )));
                    }
                    Some((vc, tc))
                }
                _ => None,
            };
            let channels = if colours.is_some() { 4 } else { 1 };
            // Channel 0 is coverage (attribute 1 everywhere), 1..4 colour.
            let mut attrs = Vec::with_capacity(screen.xyz.len() * channels);
            for v in 0..screen.xyz.len() {
                attrs.push(T::one());
                if let Some((vc, _)) = colours {
                    attrs.extend_from_slice(&vc[v * 3..v * 3 + 3]);
                }
            }
            let raster = rasterize(screen, triangles)?;
            let shaded = interpolate(&raster, triangles, &attrs, channels)?;
            let events = antialias_events(&raster, screen, triangles, topo)?;
            let out = antialias(&shaded, channels, &events)?;
            let mut mask = T::zero();
            let mut colour = T::zero();
            let mut d_out = vec![T::zero(); out.len()];
            for p in 0..n {
                let r = out[p * channels] - target.mask[p];
                mask += r * r;
                d_out[p * channels] = T::of(2.0) * mask_weight * r * inv_n;
                if let Some((_, tc)) = colours {
                    for c in 0..3 {
                        let r = out[p * channels + 1 + c] - tc[p * 3 + c];
                        colour += r * r;
                        d_out[p * channels + 1 + c] = T::of(2.0) * colour_weight * r * inv_n;
                    }
                }
            }
            let (d_shaded, mut d_screen) =
                antialias_backward(&shaded, channels, &events, screen, triangles, &d_out)?;
            let (_, d_bary) =
                interpolate_backward(&raster, triangles, &attrs, channels, &d_shaded)?;
            let d_bary_screen = rasterize_backward(&raster, screen, triangles, &d_bary)?;
            for (d, e) in d_screen.iter_mut().zip(&d_bary_screen) {
                for c in 0..3 {
                    d[c] += e[c];
                }
            }
            let (mask, colour) = (mask * inv_n, colour * inv_n);
            Ok(ViewLoss {
                mask,
                colour,
                total: mask_weight * mask + colour_weight * colour,
                d_screen,
            })
        }
    }
}

/// Camera axes (x, y = +Z, z) of a model-sheet view of yaw `yaw_deg`.
fn view_axes(yaw_deg: f64) -> [[f64; 3]; 3] {
    let (s, c) = yaw_deg.to_radians().sin_cos();
    [[c, s, 0.0], [0.0, 0.0, 1.0], [s, -c, 0.0]]
}

fn dot3(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The fixed geometry of one view: mesh points in the view's axes relative
/// to the mesh centre `c0`, `(x . (p - c0), y . (p - c0), depth)`.
struct ViewPoints {
    uvd: Vec<[f64; 3]>,
}

impl ViewPoints {
    fn new(positions: &[Vec3], centre: [f64; 3], yaw_deg: f64, distance: f64) -> Self {
        let ax = view_axes(yaw_deg);
        let uvd = positions
            .iter()
            .map(|p| {
                let d = [
                    p.x as f64 - centre[0],
                    p.y as f64 - centre[1],
                    p.z as f64 - centre[2],
                ];
                [dot3(ax[0], d), dot3(ax[1], d), distance - dot3(ax[2], d)]
            })
            .collect();
        Self { uvd }
    }

    /// Working-resolution screen vertices of Eq. 4 for `(ln s, t_x, t_y)`
    /// (full-resolution units) and downsampling `factor`.
    fn screen<T: Real>(&self, params: [T; 3], target: &ViewTarget<T>) -> ScreenVertices<T> {
        let s = params[0].exp();
        let inv_f = T::one() / T::of(target.factor as f64);
        ScreenVertices {
            width: target.width,
            height: target.height,
            perspective: false,
            near: T::of(1e-3),
            xyz: self
                .uvd
                .iter()
                .map(|q| {
                    [
                        (params[1] + s * T::of(q[0])) * inv_f,
                        (params[2] - s * T::of(q[1])) * inv_f,
                        T::of(q[2]),
                    ]
                })
                .collect(),
        }
    }

    /// Chain rule from working screen gradients to `(ln s, t_x, t_y)`.
    fn params_gradient<T: Real>(
        &self,
        params: [T; 3],
        target: &ViewTarget<T>,
        d_screen: &[[T; 3]],
    ) -> [T; 3] {
        let s = params[0].exp();
        let inv_f = T::one() / T::of(target.factor as f64);
        let mut g = [T::zero(); 3];
        for (q, d) in self.uvd.iter().zip(d_screen) {
            g[0] += (d[0] * T::of(q[0]) - d[1] * T::of(q[1])) * s * inv_f;
            g[1] += d[0] * inv_f;
            g[2] += d[1] * inv_f;
        }
        g
    }
}

/// Eq. 5 loss of one view and its gradient with respect to Eq. 4's
/// `(ln s, t_x, t_y)` (full-resolution pixels) for the fixed mesh whose
/// points are given in the view's axes. Exposed for the gradient check.
#[allow(clippy::too_many_arguments)]
fn view_loss_of_params<T: Real>(
    points: &ViewPoints,
    triangles: &[[u32; 3]],
    topo: &EdgeTopology,
    colours: Option<&[T]>,
    target: &ViewTarget<T>,
    silhouette: Silhouette<T>,
    weights: [T; 2],
    params: [T; 3],
) -> Result<(ViewLoss<T>, [T; 3])> {
    let screen = points.screen(params, target);
    let loss = eq5_view_loss(
        &screen, triangles, topo, colours, target, silhouette, weights[0], weights[1],
    )?;
    let g = points.params_gradient(params, target, &loss.d_screen);
    Ok((loss, g))
}

/// Bounding box of a mask's set pixels in continuous pixel coordinates,
/// `[x0, y0, x1, y1]`, or `None` when the mask is empty.
fn mask_box(mask: &Mask) -> Option<[f64; 4]> {
    let mut b: Option<[usize; 4]> = None;
    for y in 0..mask.height {
        for x in 0..mask.width {
            if mask.data[x + mask.width * y] != 0 {
                b = Some(match b {
                    None => [x, y, x, y],
                    Some([x0, y0, x1, y1]) => [x0.min(x), y0.min(y), x1.max(x), y1.max(y)],
                });
            }
        }
    }
    b.map(|[x0, y0, x1, y1]| [x0 as f64, y0 as f64, x1 as f64 + 1.0, y1 as f64 + 1.0])
}

/// Box-fit initial guess of `(ln s, t_x, t_y)`: the scale that maps the
/// mesh's projected bounding box onto the mask's (geometric mean of the
/// width and height ratios, or the one that is defined), and the
/// translation that puts the two boxes' centres together.
fn initial_params(points: &ViewPoints, mask: &Mask, view: usize) -> Result<[f64; 3]> {
    let mb = mask_box(mask).ok_or_else(|| {
        Error::input(format!(
            "cameras: the mask of view {view} is empty; every drawing needs the character's silhouette"
        ))
    })?;
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for q in &points.uvd {
        for k in 0..2 {
            lo[k] = lo[k].min(q[k]);
            hi[k] = hi[k].max(q[k]);
        }
    }
    let (mw, mh) = (mb[2] - mb[0], mb[3] - mb[1]);
    let (ew, eh) = (hi[0] - lo[0], hi[1] - lo[1]);
    let scale = match (ew > 1e-12, eh > 1e-12) {
        (true, true) => ((mw / ew) * (mh / eh)).sqrt(),
        (true, false) => mw / ew,
        (false, true) => mh / eh,
        (false, false) => {
            return Err(Error::input(
                "cameras: the mesh projects to a single point; give a mesh with extent",
            ))
        }
    };
    let tx = 0.5 * (mb[0] + mb[2]) - scale * 0.5 * (lo[0] + hi[0]);
    let ty = 0.5 * (mb[1] + mb[3]) + scale * 0.5 * (lo[1] + hi[1]);
    Ok([scale.ln(), tx, ty])
}

/// The Blender orthographic camera of fitted `(ln s, t_x, t_y)`.
fn camera_of_params(
    params: [f64; 3],
    yaw_deg: f64,
    centre: [f64; 3],
    distance: f64,
    resolution: [u32; 2],
) -> Camera {
    let s = params[0].exp();
    let (w, h) = (resolution[0] as f64, resolution[1] as f64);
    let ax = view_axes(yaw_deg);
    // x_px = w/2 + s x.(p - eye) = t_x + s x.(p - c0) when the eye sits
    // (w/2 - t_x)/s along x and (t_y - h/2)/s along y from c0.
    let a = (0.5 * w - params[1]) / s;
    let b = (params[2] - 0.5 * h) / s;
    let target = [
        centre[0] + a * ax[0][0] + b * ax[1][0],
        centre[1] + a * ax[0][1] + b * ax[1][1],
        centre[2] + a * ax[0][2] + b * ax[1][2],
    ];
    Camera::model_sheet(yaw_deg, target, distance, w.max(h) / s, resolution)
}

fn centre_and_radius(mesh: &TriMesh) -> ([f64; 3], f64) {
    let (lo, hi) = mesh.bounds();
    let c = ((lo + hi) * 0.5).as_dvec3();
    let r = mesh
        .positions
        .iter()
        .map(|p| (p.as_dvec3() - c).length())
        .fold(0.0, f64::max);
    ([c.x, c.y, c.z], r)
}

/// Checks the per-view inputs shared by the camera fit and the deformation.
pub(crate) fn check_views(
    stage: &str,
    mesh: &TriMesh,
    vertex_colours: Option<&[[f32; 3]]>,
    masks: &[Mask],
    colours: Option<&[Image]>,
) -> Result<()> {
    if masks.is_empty() {
        return Err(Error::input(format!(
            "{stage}: no views given; give at least one drawing"
        )));
    }
    if let Some(vc) = vertex_colours {
        if vc.len() != mesh.vertex_count() {
            return Err(Error::input(format!(
                "{stage}: {} vertex colours for a mesh of {} vertices",
                vc.len(),
                mesh.vertex_count()
            )));
        }
        if let Some(i) = vc.iter().position(|c| c.iter().any(|v| !v.is_finite())) {
            return Err(Error::input(format!(
                "{stage}: vertex colour {i} is not finite"
            )));
        }
    }
    if let Some(cs) = colours {
        if cs.len() != masks.len() {
            return Err(Error::input(format!(
                "{stage}: {} colour layers for {} masks; give one per view",
                cs.len(),
                masks.len()
            )));
        }
    }
    for (k, m) in masks.iter().enumerate() {
        if m.width == 0 || m.height == 0 || m.data.len() != m.width * m.height {
            return Err(Error::input(format!(
                "{stage}: mask of view {k} is malformed"
            )));
        }
        if let Some(c) = colours.and_then(|cs| cs.get(k)) {
            if c.width != m.width || c.height != m.height {
                return Err(Error::input(format!(
                    "{stage}: view {k}'s colour layer is {}x{} but its mask is {}x{}",
                    c.width, c.height, m.width, m.height
                )));
            }
        }
    }
    Ok(())
}

/// Flat `3 * n` colour values of the mesh, when the colour term is on.
pub(crate) fn flat_colours(vertex_colours: Option<&[[f32; 3]]>) -> Option<Vec<f64>> {
    vertex_colours.map(|vc| vc.iter().flat_map(|c| c.map(|v| v as f64)).collect())
}

/// The fixed data of a camera fit: the mesh seen in each view and the
/// working-resolution targets.
struct FitProblem<'a> {
    triangles: &'a [[u32; 3]],
    topo: &'a EdgeTopology,
    colours: Option<&'a [f64]>,
    points: &'a [ViewPoints],
    /// Antialias-phase targets (working resolution).
    targets: &'a [ViewTarget<f64>],
    /// Soft-phase targets (mask only, coarser).
    soft_targets: &'a [ViewTarget<f64>],
    weights: [f64; 2],
}

impl FitProblem<'_> {
    /// Eq. 5 loss of every view and the gradient of their sum with respect
    /// to the flat `(ln s, t_x, t_y)` of all views.
    fn evaluate(
        &self,
        params: &[f64],
        silhouette: Silhouette<f64>,
    ) -> Result<(Vec<f64>, Vec<f64>)> {
        let mut losses = Vec::with_capacity(self.targets.len());
        let mut grad = vec![0.0; params.len()];
        let targets = match silhouette {
            Silhouette::Soft { .. } => self.soft_targets,
            Silhouette::Antialias => self.targets,
        };
        for (k, (points, target)) in self.points.iter().zip(targets).enumerate() {
            let p = [params[3 * k], params[3 * k + 1], params[3 * k + 2]];
            let (loss, g) = view_loss_of_params(
                points,
                self.triangles,
                self.topo,
                self.colours,
                target,
                silhouette,
                self.weights,
                p,
            )?;
            losses.push(loss.total);
            grad[3 * k..3 * k + 3].copy_from_slice(&g);
        }
        Ok((losses, grad))
    }

    /// Adam on Eq. 5 from `params` (soft phase, then antialias phase; see
    /// the module doc). Views are independent, so each view keeps, per
    /// phase, the parameters with the lowest antialiased loss: the soft
    /// phase's blurred optimum is biased (its silhouette is dilated by the
    /// front and back layers near the rim), so a view whose start already
    /// sits in the antialias basin keeps its start. Returns the per-view
    /// antialiased loss after the soft phase and whether each view kept the
    /// soft phase's result.
    fn optimise(
        &self,
        params: &mut [f64],
        cfg: &CameraConfig,
        job: &Job,
    ) -> Result<(Vec<f64>, Vec<bool>)> {
        let k_views = self.targets.len();
        let (mut best_loss, _) = self.evaluate(params, Silhouette::Antialias)?;
        let mut best = params.to_vec();
        let mut soft_kept = vec![false; k_views];
        let total_steps = cfg.soft_iterations + cfg.antialias_iterations;
        let mut step = 0usize;
        let mut loss_after_soft = best_loss.clone();
        for (phase, iterations) in [(0, cfg.soft_iterations), (1, cfg.antialias_iterations)] {
            if iterations == 0 {
                continue;
            }
            // Adam's step is about lr whatever the gradient's size, so the
            // translation is optimised in units of `lr_translation_px`
            // pixels of the phase's images (full pixels times the factor).
            let phase_targets = if phase == 0 {
                self.soft_targets
            } else {
                self.targets
            };
            let unit: Vec<f64> = phase_targets
                .iter()
                .map(|t| cfg.lr_translation_px * t.factor as f64)
                .collect();
            let decay = |lr: f64| Schedule::Linear {
                final_lr: lr * cfg.final_lr_fraction,
                steps: iterations as u64,
            };
            let mut adam = Adam::new(vec![
                ParamGroupConfig::new("camera ln scale", cfg.lr_log_scale)
                    .with_schedule(decay(cfg.lr_log_scale)),
                ParamGroupConfig::new("camera translation", 1.0).with_schedule(decay(1.0)),
            ])?;
            let silhouette = if phase == 0 {
                Silhouette::Soft {
                    sigma: cfg.soft_sigma_px2,
                }
            } else {
                Silhouette::Antialias
            };
            let mut log_scale: Vec<f64> = params.chunks(3).map(|p| p[0]).collect();
            let mut t_units: Vec<f64> = params
                .chunks(3)
                .zip(&unit)
                .flat_map(|(p, u)| [p[1] / u, p[2] / u])
                .collect();
            for _ in 0..iterations {
                job.step(step, total_steps)?;
                step += 1;
                let (losses, grad) = self.evaluate(params, silhouette)?;
                if phase == 1 {
                    self.keep_best(params, &losses, &mut best, &mut best_loss);
                }
                let g_scale: Vec<f64> = grad.chunks(3).map(|g| g[0]).collect();
                let g_t: Vec<f64> = grad
                    .chunks(3)
                    .zip(&unit)
                    .flat_map(|(g, u)| [g[1] * u, g[2] * u])
                    .collect();
                adam.step(0, &mut log_scale, &g_scale)?;
                adam.step(1, &mut t_units, &g_t)?;
                for k in 0..k_views {
                    params[3 * k] = log_scale[k];
                    params[3 * k + 1] = t_units[2 * k] * unit[k];
                    params[3 * k + 2] = t_units[2 * k + 1] * unit[k];
                }
            }
            let (losses, _) = self.evaluate(params, Silhouette::Antialias)?;
            if phase == 0 {
                for (k, kept) in soft_kept.iter_mut().enumerate() {
                    *kept = losses[k] < best_loss[k];
                }
            }
            self.keep_best(params, &losses, &mut best, &mut best_loss);
            // Each phase starts from the best parameters so far.
            params.copy_from_slice(&best);
            if phase == 0 {
                loss_after_soft = best_loss.clone();
            }
        }
        Ok((loss_after_soft, soft_kept))
    }

    /// Records, per view, `params` as the best so far where `losses` is
    /// lower than the best loss.
    fn keep_best(&self, params: &[f64], losses: &[f64], best: &mut [f64], best_loss: &mut [f64]) {
        for (k, (&l, b)) in losses.iter().zip(best_loss.iter_mut()).enumerate() {
            if l < *b {
                *b = l;
                best[3 * k..3 * k + 3].copy_from_slice(&params[3 * k..3 * k + 3]);
            }
        }
    }
}

/// Fits one orthographic camera per drawing (Sec. 5.1): rotation from
/// `yaws` (degrees), scale `s_k` and translation `t_k` of Eq. 4 initialised
/// by a bounding-box fit and refined by Adam on Eq. 5 (soft silhouette
/// first, then antialiased mask + colour; module doc). The colour term is
/// used only when `vertex_colours` and `colours` (the flat colour layers
/// `I_col`, sRGB, same size as the masks) are both given. Cameras have the
/// masks' resolution and look at the mesh from `2 r + 1` metres (`r` its
/// radius about its bounding-box centre), so nothing is clipped.
pub fn fit_cameras(
    mesh: &TriMesh,
    vertex_colours: Option<&[[f32; 3]]>,
    masks: &[Mask],
    colours: Option<&[Image]>,
    yaws: &[f64],
    cfg: &CameraConfig,
    job: &Job,
) -> Result<(Vec<FittedView>, CameraLog)> {
    let start = Instant::now();
    cfg.validate()?;
    check_views("cameras", mesh, vertex_colours, masks, colours)?;
    if yaws.len() != masks.len() {
        return Err(Error::input(format!(
            "cameras: {} yaws for {} masks; give one yaw per view",
            yaws.len(),
            masks.len()
        )));
    }
    if let Some(k) = yaws.iter().position(|y| !y.is_finite()) {
        return Err(Error::input(format!(
            "cameras: yaw of view {k} is not finite"
        )));
    }
    job.stage("model sheet: cameras");
    let use_colour = vertex_colours.is_some() && colours.is_some() && cfg.colour_weight > 0.0;
    let flat = if use_colour {
        flat_colours(vertex_colours)
    } else {
        None
    };
    let topo = EdgeTopology::new(&mesh.triangles, mesh.vertex_count())?;
    let (centre, radius) = centre_and_radius(mesh);
    let distance = 2.0 * radius + 1.0;
    let mut targets = Vec::with_capacity(masks.len());
    let mut soft_targets = Vec::with_capacity(masks.len());
    let mut points = Vec::with_capacity(masks.len());
    let mut params = Vec::with_capacity(masks.len() * 3);
    for (k, (mask, &yaw)) in masks.iter().zip(yaws).enumerate() {
        let f = working_factor(mask.width, mask.height, cfg.working_max_side);
        let colour = if use_colour {
            colours.and_then(|c| c.get(k))
        } else {
            None
        };
        targets.push(ViewTarget::<f64>::from_drawing(mask, colour, f)?);
        let f_soft = working_factor(mask.width, mask.height, cfg.soft_max_side);
        soft_targets.push(ViewTarget::<f64>::from_drawing(mask, None, f_soft)?);
        let pts = ViewPoints::new(&mesh.positions, centre, yaw, distance);
        params.extend_from_slice(&initial_params(&pts, mask, k)?);
        points.push(pts);
    }
    let initial_scales: Vec<f64> = params.chunks(3).map(|p| p[0].exp()).collect();
    let problem = FitProblem {
        triangles: &mesh.triangles,
        topo: &topo,
        colours: flat.as_deref(),
        points: &points,
        targets: &targets,
        soft_targets: &soft_targets,
        weights: [cfg.mask_weight, cfg.colour_weight],
    };
    let k_views = masks.len();
    let loss_initial = problem.evaluate(&params, Silhouette::Antialias)?.0;
    let (loss_after_soft, soft_kept) = problem.optimise(&mut params, cfg, job)?;
    let loss_final = problem.evaluate(&params, Silhouette::Antialias)?.0;
    if let Some(k) = params.iter().position(|v| !v.is_finite()) {
        return Err(Error::numerical(format!(
            "cameras: the fit of view {} diverged; check that the masks show the character",
            k / 3
        )));
    }
    job.set_fraction(1.0);
    let mut views = Vec::with_capacity(k_views);
    let mut logs = Vec::with_capacity(k_views);
    for k in 0..k_views {
        let p = [params[3 * k], params[3 * k + 1], params[3 * k + 2]];
        let res = [masks[k].width as u32, masks[k].height as u32];
        views.push(FittedView {
            camera: camera_of_params(p, yaws[k], centre, distance, res),
        });
        logs.push(CameraViewLog {
            yaw_deg: yaws[k],
            initial_scale_px_per_m: initial_scales[k],
            scale_px_per_m: p[0].exp(),
            translation_px: [p[1], p[2]],
            loss_initial: loss_initial[k],
            loss_after_soft: loss_after_soft[k],
            loss_final: loss_final[k],
            soft_phase_kept: soft_kept[k],
        });
    }
    Ok((
        views,
        CameraLog {
            working_factor: targets.iter().map(|t| t.factor).collect(),
            soft_factor: soft_targets.iter().map(|t| t.factor).collect(),
            colour_term: use_colour,
            views: logs,
            seconds: start.elapsed().as_secs_f64(),
        },
    ))
}

/// Colours to render with [`render_view`].
#[derive(Debug, Clone, Copy)]
pub enum MeshColours<'a> {
    /// One sRGB colour per vertex, interpolated across faces.
    Vertex(&'a [[f32; 3]]),
    /// One sRGB colour per triangle, flat.
    Face(&'a [[f32; 3]]),
}

/// A plain (non-differentiable) render of a mesh in one view.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewRender {
    pub width: usize,
    pub height: usize,
    /// Front triangle per pixel (row-major), or [`NO_TRIANGLE`].
    pub triangle: Vec<u32>,
    /// Barycentrics of the front triangle at the pixel centre (0 where none).
    pub bary: Vec<[f32; 3]>,
    /// View depth in metres (`+inf` where no triangle).
    pub depth: Vec<f32>,
    /// Pixels whose centre a triangle covers.
    pub mask: Mask,
    /// sRGB colour with alpha = coverage, when colours were given.
    pub colour: Option<Image>,
}

/// Renders `positions` / `triangles` with `camera` at the camera's
/// resolution, point-sampled at pixel centres (the rasteriser's rules:
/// nearest triangle wins, no culling).
pub fn render_view(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    colours: Option<MeshColours<'_>>,
    camera: &Camera,
) -> Result<ViewRender> {
    let view = camera.view()?;
    match colours {
        Some(MeshColours::Vertex(c)) if c.len() != positions.len() => {
            return Err(Error::input(format!(
                "render_view: {} vertex colours for {} vertices",
                c.len(),
                positions.len()
            )))
        }
        Some(MeshColours::Face(c)) if c.len() != triangles.len() => {
            return Err(Error::input(format!(
                "render_view: {} face colours for {} triangles",
                c.len(),
                triangles.len()
            )))
        }
        _ => {}
    }
    let p64: Vec<[f64; 3]> = positions.iter().map(|p| p.map(|v| v as f64)).collect();
    let proj = view.project(&p64)?;
    let raster = rasterize(&proj.screen, triangles)?;
    let (w, h) = (raster.width, raster.height);
    let mask = Mask::new(
        w,
        h,
        raster
            .triangle
            .iter()
            .map(|&t| (t != NO_TRIANGLE) as u8)
            .collect(),
    )?;
    let colour = match colours {
        None => None,
        Some(mc) => {
            let data = raster
                .triangle
                .iter()
                .zip(&raster.bary)
                .map(|(&t, b)| {
                    if t == NO_TRIANGLE {
                        return [0.0; 4];
                    }
                    let tri = triangles[t as usize];
                    let rgb = match mc {
                        MeshColours::Face(fc) => fc[t as usize],
                        MeshColours::Vertex(vc) => {
                            let mut o = [0.0f32; 3];
                            for k in 0..3 {
                                for c in 0..3 {
                                    o[c] += b[k] as f32 * vc[tri[k] as usize][c];
                                }
                            }
                            o
                        }
                    };
                    [rgb[0], rgb[1], rgb[2], 1.0]
                })
                .collect();
            Some(Image::new(w, h, data)?)
        }
    };
    Ok(ViewRender {
        width: w,
        height: h,
        triangle: raster.triangle,
        bary: raster.bary.iter().map(|b| b.map(|v| v as f32)).collect(),
        depth: raster.depth.iter().map(|&d| d as f32).collect(),
        mask,
        colour,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::mesh::shapes::{concat, uv_sphere};
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};

    /// A small asymmetric "character": an ellipsoid body, a head off to one
    /// side and an arm, with smooth vertex colours.
    pub(crate) fn character(segments: usize, rings: usize) -> (TriMesh, Vec<[f32; 3]>) {
        let stretch = |m: TriMesh, s: Vec3, at: Vec3| TriMesh {
            positions: m.positions.iter().map(|&p| p * s + at).collect(),
            triangles: m.triangles,
        };
        let body = stretch(
            uv_sphere(Vec3::ZERO, 1.0, segments, rings),
            Vec3::new(0.5, 0.35, 0.8),
            Vec3::ZERO,
        );
        let head = stretch(
            uv_sphere(Vec3::ZERO, 0.35, segments, rings),
            Vec3::ONE,
            Vec3::new(0.15, -0.05, 1.05),
        );
        let arm = stretch(
            uv_sphere(Vec3::ZERO, 1.0, segments, rings),
            Vec3::new(0.4, 0.12, 0.12),
            Vec3::new(0.7, 0.0, 0.2),
        );
        let mesh = concat(&[body, head, arm]);
        let colours = mesh
            .positions
            .iter()
            .map(|p| [0.5 + 0.4 * p.x, 0.4 + 0.3 * p.z, 0.6 - 0.3 * p.y])
            .collect();
        (mesh, colours)
    }

    fn render_truth(mesh: &TriMesh, colours: &[[f32; 3]], cam: &Camera) -> (Mask, Image) {
        let pos: Vec<[f32; 3]> = mesh.positions.iter().map(|p| p.to_array()).collect();
        let r = render_view(
            &pos,
            &mesh.triangles,
            Some(MeshColours::Vertex(colours)),
            cam,
        )
        .unwrap();
        (r.mask, r.colour.unwrap())
    }

    /// Largest pixel distance between where two cameras project the mesh.
    fn projection_gap(mesh: &TriMesh, a: &Camera, b: &Camera) -> f64 {
        let (va, vb) = (a.view().unwrap(), b.view().unwrap());
        mesh.positions
            .iter()
            .map(|p| {
                let p = p.as_dvec3().to_array();
                let (x, y) = (va.project_point(p), vb.project_point(p));
                ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2)).sqrt()
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn recovers_scale_and_translation_from_a_perturbed_start() {
        let (mesh, colours) = character(16, 8);
        let res = 96usize;
        let yaws = [0.0, 90.0, 215.0];
        let (centre, radius) = centre_and_radius(&mesh);
        let distance = 2.0 * radius + 1.0;
        let truth: Vec<[f64; 3]> = vec![
            [(39.0f64).ln(), 46.3, 50.8],
            [(35.5f64).ln(), 49.2, 45.4],
            [(41.0f64).ln(), 47.7, 48.1],
        ];
        let cams: Vec<Camera> = truth
            .iter()
            .zip(&yaws)
            .map(|(p, &y)| camera_of_params(*p, y, centre, distance, [res as u32; 2]))
            .collect();
        let drawn: Vec<(Mask, Image)> = cams
            .iter()
            .map(|c| render_truth(&mesh, &colours, c))
            .collect();
        let topo = EdgeTopology::new(&mesh.triangles, mesh.vertex_count()).unwrap();
        let flat = flat_colours(Some(&colours));
        for use_colour in [false, true] {
            let targets: Vec<ViewTarget<f64>> = drawn
                .iter()
                .map(|(m, c)| ViewTarget::from_drawing(m, use_colour.then_some(c), 1).unwrap())
                .collect();
            let points: Vec<ViewPoints> = yaws
                .iter()
                .map(|&y| ViewPoints::new(&mesh.positions, centre, y, distance))
                .collect();
            let soft_targets: Vec<ViewTarget<f64>> = drawn
                .iter()
                .map(|(m, _)| ViewTarget::from_drawing(m, None, 2).unwrap())
                .collect();
            let problem = FitProblem {
                triangles: &mesh.triangles,
                topo: &topo,
                colours: if use_colour { flat.as_deref() } else { None },
                points: &points,
                targets: &targets,
                soft_targets: &soft_targets,
                weights: [1.0, 1.0],
            };
            // Scale off by +18 %, -12 %, +15 %; translation off by 10-20 %
            // of the silhouette's size (about 40-70 px tall).
            let factors = [1.18, 0.88, 1.15];
            let shifts = [[6.0, -7.0], [-5.5, 8.0], [7.0, 5.5]];
            let mut params: Vec<f64> = truth
                .iter()
                .zip(factors.iter().zip(&shifts))
                .flat_map(|(p, (f, s))| [p[0] + f64::ln(*f), p[1] + s[0], p[2] + s[1]])
                .collect();
            let cfg = CameraConfig::default();
            problem.optimise(&mut params, &cfg, &Job::new()).unwrap();
            for k in 0..3 {
                let s_err = (params[3 * k] - truth[k][0]).exp() - 1.0;
                let t_err = ((params[3 * k + 1] - truth[k][1]).powi(2)
                    + (params[3 * k + 2] - truth[k][2]).powi(2))
                .sqrt();
                let cam = camera_of_params(
                    [params[3 * k], params[3 * k + 1], params[3 * k + 2]],
                    yaws[k],
                    centre,
                    distance,
                    [res as u32; 2],
                );
                let rel_ortho = cam.ortho_scale.unwrap() / cams[k].ortho_scale.unwrap() - 1.0;
                eprintln!(
                    "colour {use_colour} view {k}: scale error {:.4} %, translation error {t_err:.3} px, ortho_scale error {:.4} %",
                    100.0 * s_err,
                    100.0 * rel_ortho
                );
                assert!(
                    s_err.abs() < 0.01 && rel_ortho.abs() < 0.01,
                    "view {k}: scale error {s_err}"
                );
                assert!(t_err < 0.5, "view {k}: translation error {t_err} px");
            }
        }
    }

    #[test]
    fn fit_cameras_reproduces_the_drawing_cameras() {
        let (mesh, colours) = character(14, 7);
        let yaws = [0.0, 45.0, 90.0, 180.0];
        let (centre, radius) = centre_and_radius(&mesh);
        let distance = 2.0 * radius + 1.0;
        let mut masks = Vec::new();
        let mut images = Vec::new();
        let mut cams = Vec::new();
        for (k, &yaw) in yaws.iter().enumerate() {
            // Non-square drawings and a working factor of 2 (max side 64).
            let cam = camera_of_params(
                [
                    (40.0 + 3.0 * k as f64).ln(),
                    50.0 + 2.0 * k as f64,
                    44.0 - k as f64,
                ],
                yaw,
                centre,
                distance,
                [112, 96],
            );
            let (m, c) = render_truth(&mesh, &colours, &cam);
            masks.push(m);
            images.push(c);
            cams.push(cam);
        }
        let cfg = CameraConfig {
            working_max_side: 64,
            ..CameraConfig::default()
        };
        let (views, log) = fit_cameras(
            &mesh,
            Some(&colours),
            &masks,
            Some(&images),
            &yaws,
            &cfg,
            &Job::new(),
        )
        .unwrap();
        assert_eq!(log.working_factor, vec![2; 4]);
        assert_eq!(log.soft_factor, vec![2; 4]);
        assert!(log.colour_term);
        for (k, (v, truth)) in views.iter().zip(&cams).enumerate() {
            let gap = projection_gap(&mesh, &v.camera, truth);
            let l = &log.views[k];
            eprintln!(
                "view {k}: loss {:.5} -> {:.5} (soft kept {}) -> {:.5}, max vertex gap {gap:.3} px",
                l.loss_initial, l.loss_after_soft, l.soft_phase_kept, l.loss_final
            );
            assert!(l.loss_final <= l.loss_initial && l.loss_after_soft <= l.loss_initial);
            // One working pixel is two drawing pixels here.
            assert!(gap < 1.0, "view {k}: fitted camera is {gap} px off");
            assert_eq!(v.camera.resolution, [112, 96]);
        }
    }

    #[test]
    fn loss_gradient_wrt_scale_and_translation_matches_central_differences() {
        let (mesh, colours) = character(10, 6);
        let (centre, radius) = centre_and_radius(&mesh);
        let distance = 2.0 * radius + 1.0;
        let truth = camera_of_params(
            [(14.0f64).ln(), 17.0, 18.0],
            30.0,
            centre,
            distance,
            [36, 36],
        );
        let (mask, image) = render_truth(&mesh, &colours, &truth);
        let target = ViewTarget::<f64>::from_drawing(&mask, Some(&image), 1).unwrap();
        let points = ViewPoints::new(&mesh.positions, centre, 30.0, distance);
        let topo = EdgeTopology::new(&mesh.triangles, mesh.vertex_count()).unwrap();
        let flat = flat_colours(Some(&colours)).unwrap();
        let x0 = [(15.1f64).ln(), 17.83, 17.41];
        for silhouette in [Silhouette::Soft { sigma: 3.0 }, Silhouette::Antialias] {
            let f = |x: &[f64]| {
                view_loss_of_params(
                    &points,
                    &mesh.triangles,
                    &topo,
                    Some(&flat),
                    &target,
                    silhouette,
                    [1.0, 0.7],
                    [x[0], x[1], x[2]],
                )
                .unwrap()
            };
            let (loss, analytic) = f(&x0);
            assert!(loss.total > 1e-4);
            if matches!(silhouette, Silhouette::Antialias) {
                assert!(loss.colour > 0.0);
            }
            let numeric = numeric_gradient(&mut |x| f(x).0.total, &x0, 1e-6);
            let err = max_relative_error(&analytic, &numeric);
            eprintln!("{silhouette:?}: analytic {analytic:?} numeric {numeric:?} err {err:.2e}");
            assert!(err < 1e-4, "{silhouette:?}: {analytic:?} vs {numeric:?}");
        }
    }

    #[test]
    fn bad_inputs_are_rejected_with_reasons() {
        let (mesh, _) = character(8, 4);
        let job = Job::new();
        let cfg = CameraConfig::default();
        let empty = Mask::empty(16, 16).unwrap();
        let e = fit_cameras(
            &mesh,
            None,
            std::slice::from_ref(&empty),
            None,
            &[0.0],
            &cfg,
            &job,
        )
        .unwrap_err();
        assert!(e.to_string().contains("empty"), "{e}");
        let e = fit_cameras(
            &mesh,
            None,
            std::slice::from_ref(&empty),
            None,
            &[0.0, 90.0],
            &cfg,
            &job,
        )
        .unwrap_err();
        assert!(e.to_string().contains("yaw"), "{e}");
        let e = fit_cameras(&mesh, None, &[], None, &[], &cfg, &job).unwrap_err();
        assert!(e.to_string().contains("no views"), "{e}");
        let bad = CameraConfig {
            lr_log_scale: -1.0,
            ..CameraConfig::default()
        };
        assert!(fit_cameras(&mesh, None, &[empty], None, &[0.0], &bad, &job).is_err());
    }
}
