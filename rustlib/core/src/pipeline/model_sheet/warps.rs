//! Deformable per-pixel camera rays (paper 003, Sec. 5.3, Eq. 6-13).
//!
//! Each view k gets a cubic B-spline displacement field `D^k` (Eq. 6,
//! [`BsplineGrid`]) over its rendered image: a mesh point that the fitted
//! orthographic camera renders at pixel `p` is seen in drawing k at
//! `p + D^k(p)`, and a drawing is pulled onto the render by the inverse warp
//! `W^k(I)(p) = I(p + D^k(p))` (Eq. 7). [`fit_warps`] optimises every
//! view's control points with Adam on Eq. 13,
//! `L_camera = L_img + lambda_cons L_cons + lambda_reg L_reg`, holding the
//! mesh and the cameras fixed, so the renders, the soft label masks and the
//! visibility of the surface points are computed once and the warps only
//! move where those are sampled.
//!
//! Choices where the paper (or its unavailable supplement) is silent:
//! - **Image loss (Eq. 8)** compares, per working pixel, the warped
//!   `[r m, g m, b m, m]` of the drawing (`I_col` premultiplied by its mask
//!   `m`) with the render's `[r c, g c, b c, c]` (vertex colours times
//!   coverage `c`). The mask channel (weight [`WarpConfig::mask_weight`])
//!   is always included: it aligns silhouettes even where neighbouring
//!   regions share a colour. A mesh without vertex colours uses the mask
//!   channel alone. The loss is the sum over views of the mean over the
//!   drawing's mask pixels, so its scale does not depend on resolution.
//! - **Coarse to fine**: flat-colour drawings give the image loss a basin of
//!   about one pixel, so it is first minimised with both sides blurred by a
//!   Gaussian ([`WarpConfig::blur_sigmas`], working pixels), the steps split
//!   evenly over the blur levels, ending sharp.
//! - **Consistency (Eq. 9-12)**: surface points are sampled by area
//!   (seeded, [`crate::mesh::SurfaceAnchors`]); view pairs are the adjacent
//!   views by yaw, the last closing the loop with the first, keeping pairs
//!   less than 180 degrees apart (see `problem::view_pairs`); a point counts
//!   in a view when the depth buffer at its pixel shows its own triangle or
//!   a surface no nearer than two working pixels of depth. Points visible in
//!   no pair are left out of `|S|`. Soft masks use palette labels only (the
//!   background is not a label; silhouettes are the mask channel's job).
//! - **Regulariser (Eq. 13)**: per view, `mean_ij ||C_ij||^2 +
//!   mean_p ||dD/dp(p)||_F^2`, control points in working pixels, the
//!   Jacobian per pixel (dimensionless): the first keeps unconstrained
//!   control points (outside the drawing) at zero, the second keeps the
//!   field smooth and the warp invertible; a translation costs only the first.
//! - **Working resolution**: everything runs with the long side at most
//!   [`WarpConfig::working_resolution`] pixels; working pixel coordinates are
//!   full-resolution ones times the size ratio, and the returned grids are
//!   built for the full size with control points scaled back, which is exact
//!   because the spline's knots scale with the image (`D_full(x) = D_work(x
//!   s) / s` per axis).

mod objective;
mod problem;
#[cfg(test)]
mod tests;

use std::time::Instant;

use serde::{Deserialize, Serialize};

pub use objective::LossTerms;
use objective::{displacement_at, ImagePair, Objective, PairTerm};
use problem::{WorkingSize, WorkingView};

use crate::error::{Error, Result};
use crate::image::{BsplineGrid, Image, Mask};
use crate::job::Job;
use crate::optim::{Adam, ParamGroupConfig, Schedule};
use crate::pipeline::model_sheet::types::BACKGROUND;
use crate::real::Real;
use crate::render::{Camera, CameraKind};

/// Points per side over which the Jacobian regulariser is averaged: 64
/// resolves splines of up to ~20 knots per side at a sixteenth of a 256 px
/// image's cost.
const REG_LATTICE: usize = 64;

/// Settings of [`fit_warps`]. The paper's values live in its unavailable
/// supplement; each default says where it comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WarpConfig {
    /// Control points per side, `n` of Eq. 6 (at least 4). Our choice: 12
    /// gives knots about 28 px apart at 256 px, smooth like the fields of
    /// Fig. 13 yet local enough for one limb.
    pub grid_size: usize,
    /// Adam steps in all (split over the blur levels). Our choice: 200
    /// converges on the synthetic sheets in the tests.
    pub steps: usize,
    /// Adam step size at the start, in working pixels per step. Our
    /// choice: 0.1 moves a few pixels within the first blur level.
    pub learning_rate: f64,
    /// Step size at the last step (linear decay), for a precise finish.
    /// Our choice: 0.01.
    pub final_learning_rate: f64,
    /// Weight of `L_img` (1 in Eq. 13; 0 gives Fig. 11's consistency-only
    /// ablation).
    pub lambda_img: f64,
    /// `lambda_cons` of Eq. 13. Our choice: 0.05, so that at the optimum the
    /// consistency term sharpens label boundaries without overriding the
    /// render (Fig. 11).
    pub lambda_cons: f64,
    /// `lambda_reg` of Eq. 13. Our choice: 1e-4 (a 3 px warp then costs
    /// about 1e-3, small next to the image loss it removes).
    pub lambda_reg: f64,
    /// Weight of the mask channel in `L_img` (see the module docs). Our
    /// choice: 1, like a colour channel.
    pub mask_weight: f64,
    /// `tau` of Eq. 11 in working pixels. Our choice: 6 (24 px at 1024),
    /// wider than the residual misalignments this stage corrects.
    pub tau: f64,
    /// Number of sampled surface points `|S|` of Eq. 9. Our choice: 4000.
    pub surface_points: usize,
    /// Long side of the working images in pixels (never upsampled). Our
    /// choice: 256, so 8 views at 1024 px fit in a few seconds.
    pub working_resolution: usize,
    /// Gaussian blur sigmas (working pixels) of the coarse-to-fine image
    /// loss, coarse first. Our choice: 2, 1, 0.
    pub blur_sigmas: Vec<f64>,
    /// Seed of the surface-point sampling.
    pub seed: u64,
}

impl Default for WarpConfig {
    fn default() -> Self {
        Self {
            grid_size: 12,
            steps: 200,
            learning_rate: 0.1,
            final_learning_rate: 0.01,
            lambda_img: 1.0,
            lambda_cons: 0.05,
            lambda_reg: 1e-4,
            mask_weight: 1.0,
            tau: 6.0,
            surface_points: 4000,
            working_resolution: 256,
            blur_sigmas: vec![2.0, 1.0, 0.0],
            seed: 0,
        }
    }
}

impl WarpConfig {
    pub(crate) fn validate(&self) -> Result<()> {
        if self.grid_size < 4 {
            return Err(Error::input(format!(
                "warp grid_size is {}; a cubic B-spline grid needs at least 4 control points per side",
                self.grid_size
            )));
        }
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::input(format!(
                    "warp {name} is {v}; it must be a positive number"
                )))
            }
        };
        let non_negative = |name: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(Error::input(format!(
                    "warp {name} is {v}; it must be finite and >= 0"
                )))
            }
        };
        positive("learning_rate", self.learning_rate)?;
        non_negative("final_learning_rate", self.final_learning_rate)?;
        non_negative("lambda_img", self.lambda_img)?;
        non_negative("lambda_cons", self.lambda_cons)?;
        non_negative("lambda_reg", self.lambda_reg)?;
        non_negative("mask_weight", self.mask_weight)?;
        positive("tau", self.tau)?;
        if self.lambda_img == 0.0 && self.lambda_cons == 0.0 {
            return Err(Error::input(
                "warp lambda_img and lambda_cons are both 0; at least one data term is needed",
            ));
        }
        if self.lambda_cons > 0.0 && self.surface_points == 0 {
            return Err(Error::input(
                "warp surface_points is 0 but lambda_cons > 0; sample at least one point or set lambda_cons to 0",
            ));
        }
        if self.working_resolution < 16 {
            return Err(Error::input(format!(
                "warp working_resolution is {}; use at least 16 pixels",
                self.working_resolution
            )));
        }
        if self.blur_sigmas.is_empty() {
            return Err(Error::input(
                "warp blur_sigmas is empty; give at least one level (0 = no blur)",
            ));
        }
        for &s in &self.blur_sigmas {
            non_negative("blur sigma", s)?;
        }
        Ok(())
    }
}

/// The loss terms at one step of the fit.
#[derive(Debug, Clone, Serialize)]
pub struct WarpLogStep {
    pub step: usize,
    /// Blur sigma (working pixels) in force at this step.
    pub blur_sigma: f64,
    pub loss: LossTerms,
}

/// What [`fit_warps`] reports.
#[derive(Debug, Clone, Serialize)]
pub struct WarpLog {
    /// Working image size per view, `[width, height]`.
    pub working_size: Vec<[usize; 2]>,
    /// The view pairs of Eq. 9 (view indices, lower first).
    pub view_pairs: Vec<[usize; 2]>,
    /// Surface points visible in at least one pair (`|S|` of Eq. 9).
    pub consistency_points: usize,
    /// (point, pair) terms of Eq. 9.
    pub consistency_terms: usize,
    /// Eq. 13 with zero warps, at the sharp (last) blur level.
    pub initial: LossTerms,
    /// Eq. 13 with the fitted warps, at the sharp (last) blur level.
    #[serde(rename = "final")]
    pub final_loss: LossTerms,
    /// Every 10th step and the last.
    pub history: Vec<WarpLogStep>,
    /// Fraction of consistency terms whose point lands on the same palette
    /// label in both views (nearest pixel of `Y^k` at `p + D^k(p)`), with
    /// zero warps and with the fitted ones.
    pub label_agreement_before: f64,
    pub label_agreement_after: f64,
    /// Per view, mean and largest `|D(p)|` over the drawing's mask, in
    /// full-resolution pixels.
    pub mean_displacement_px: Vec<f64>,
    pub max_displacement_px: Vec<f64>,
    /// Per view, the largest Frobenius norm of `dD/dp`; below 1 the warp
    /// is invertible and [`unwarp_point`] converges.
    pub max_jacobian_norm: Vec<f64>,
    pub setup_seconds: f64,
    pub optimise_seconds: f64,
}

/// `p + D(p)`: where the drawing shows what the render shows at `p` (Eq. 7's
/// sampling position), `D` evaluated at the continuous position `p` (held
/// constant beyond the image border).
pub fn warp_point(grid: &BsplineGrid<f32>, p: [f32; 2]) -> [f32; 2] {
    let (d, _) = displacement_at(grid, p);
    [p[0] + d[0], p[1] + d[1]]
}

/// The inverse of [`warp_point`]: the rendered-image position `p` with
/// `p + D(p) = q`, by the fixed-point iteration `p <- q - D(p)` from `p = q`
/// (at most 100 iterations, stopping below 1e-4 px of change). It converges
/// whenever `||dD/dp|| < 1` everywhere ([`WarpLog::max_jacobian_norm`]);
/// for a folding warp the inverse is not unique and the iterate with the
/// smallest residual `|p + D(p) - q|` is returned.
pub fn unwarp_point(grid: &BsplineGrid<f32>, q: [f32; 2]) -> [f32; 2] {
    let mut p = q;
    let mut best = (f32::INFINITY, q);
    for _ in 0..100 {
        let (d, _) = displacement_at(grid, p);
        let r = ((p[0] + d[0] - q[0]).powi(2) + (p[1] + d[1] - q[1]).powi(2)).sqrt();
        if r < best.0 {
            best = (r, p);
        }
        let next = [q[0] - d[0], q[1] - d[1]];
        let step = ((next[0] - p[0]).abs()).max((next[1] - p[1]).abs());
        p = next;
        if step < 1e-4 {
            let (d, _) = displacement_at(grid, p);
            let r = ((p[0] + d[0] - q[0]).powi(2) + (p[1] + d[1] - q[1]).powi(2)).sqrt();
            if r <= best.0 {
                best = (r, p);
            }
            break;
        }
    }
    best.1
}

/// The plain inputs of the stage, checked once.
struct Inputs<'a> {
    positions: &'a [[f32; 3]],
    triangles: &'a [[u32; 3]],
    vertex_colours: Option<&'a [[f32; 3]]>,
    cameras: &'a [Camera],
    yaws: &'a [f64],
    masks: &'a [Mask],
    colours: &'a [Image],
    labels: &'a [Vec<u32>],
    label_count: usize,
}

impl Inputs<'_> {
    fn validate(&self) -> Result<()> {
        let k = self.cameras.len();
        if k == 0 {
            return Err(Error::input("fit_warps needs at least one view"));
        }
        for (what, n) in [
            ("yaws", self.yaws.len()),
            ("masks", self.masks.len()),
            ("colour layers", self.colours.len()),
            ("label images", self.labels.len()),
        ] {
            if n != k {
                return Err(Error::input(format!(
                    "fit_warps got {k} cameras but {n} {what}; give one per view"
                )));
            }
        }
        if self.positions.is_empty() || self.triangles.is_empty() {
            return Err(Error::input(
                "fit_warps needs a mesh with vertices and triangles",
            ));
        }
        if let Some(i) = self
            .positions
            .iter()
            .position(|p| p.iter().any(|v| !v.is_finite()))
        {
            return Err(Error::input(format!(
                "mesh vertex {i} has a NaN or infinite coordinate"
            )));
        }
        let nv = self.positions.len();
        if let Some(t) = self
            .triangles
            .iter()
            .position(|t| t.iter().any(|&v| v as usize >= nv))
        {
            return Err(Error::input(format!(
                "triangle {t} refers to vertex {:?}, but the mesh has only {nv} vertices",
                self.triangles[t]
            )));
        }
        if let Some(c) = self.vertex_colours {
            if c.len() != nv {
                return Err(Error::input(format!(
                    "{} vertex colours for {nv} vertices; give one sRGB colour per vertex",
                    c.len()
                )));
            }
            if let Some(i) = c.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
                return Err(Error::input(format!(
                    "vertex colour {i} is NaN or infinite"
                )));
            }
        }
        if self.label_count == 0 {
            return Err(Error::input(
                "label_count is 0; pass the palette size (at least 1)",
            ));
        }
        for v in 0..k {
            let cam = &self.cameras[v];
            if cam.kind != CameraKind::Orthographic {
                return Err(Error::input(format!(
                    "view {v}: deformable camera rays assume an orthographic camera (Sec. 5.3); camera {v} is perspective"
                )));
            }
            cam.view()?;
            let m = &self.masks[v];
            if [m.width as u32, m.height as u32] != cam.resolution {
                return Err(Error::input(format!(
                    "view {v}: the mask is {}x{} but the camera renders {}x{}; give the camera the drawing's resolution",
                    m.width, m.height, cam.resolution[0], cam.resolution[1]
                )));
            }
            let c = &self.colours[v];
            if c.width != m.width || c.height != m.height {
                return Err(Error::input(format!(
                    "view {v}: the colour layer is {}x{} but the mask is {}x{}",
                    c.width, c.height, m.width, m.height
                )));
            }
            if self.labels[v].len() != m.width * m.height {
                return Err(Error::input(format!(
                    "view {v}: the label image has {} values for a {}x{} drawing",
                    self.labels[v].len(),
                    m.width,
                    m.height
                )));
            }
            problem::check_labels(&self.labels[v], self.label_count, v, m.width)?;
            if !self.yaws[v].is_finite() {
                return Err(Error::input(format!("view {v}: yaw is not finite")));
            }
        }
        Ok(())
    }
}

/// Everything built once before the optimisation, generic so the gradient
/// check can build it in f64.
struct Prepared<T> {
    sizes: Vec<WorkingSize>,
    /// Sharp image-loss operands per view.
    images: Vec<ImagePair<T>>,
    objective: Objective<T>,
    labels: Vec<Vec<u32>>,
    pairs: Vec<(usize, usize)>,
    points_used: usize,
}

fn prepare<T: Real>(inputs: &Inputs, cfg: &WarpConfig) -> Result<Prepared<T>> {
    let k = inputs.cameras.len();
    let mut sizes = Vec::with_capacity(k);
    let mut views = Vec::with_capacity(k);
    let mut rasters = Vec::with_capacity(k);
    let mut images = Vec::with_capacity(k);
    let mut image_norm = Vec::with_capacity(k);
    let mut labels = Vec::with_capacity(k);
    let mut soft = Vec::with_capacity(k);
    let with_colour = inputs.vertex_colours.is_some();
    for v in 0..k {
        let m = &inputs.masks[v];
        let size = WorkingSize::new(m.width, m.height, cfg.working_resolution);
        let view = WorkingView {
            view: inputs.cameras[v].view()?,
            size,
        };
        let raster = view.rasterize(inputs.positions, inputs.triangles)?;
        let (source, drawn) =
            problem::drawing_raster::<T>(&inputs.colours[v], m, &size, with_colour);
        let target = problem::render_raster::<T>(&raster, inputs.triangles, inputs.vertex_colours)?;
        images.push(ImagePair::new(source, target)?);
        image_norm.push(1.0 / drawn.max(1) as f64);
        let y = problem::working_labels(&inputs.labels[v], m.width, m.height, &size);
        soft.push(problem::soft_label_masks::<T>(
            &y,
            size.width,
            size.height,
            inputs.label_count,
            cfg.tau,
        )?);
        labels.push(y);
        sizes.push(size);
        views.push(view);
        rasters.push(raster);
    }
    let pairs = problem::view_pairs(inputs.yaws);
    let (terms, points_used) = if cfg.lambda_cons > 0.0 {
        problem::pair_terms(
            inputs.positions,
            inputs.triangles,
            &views,
            &rasters,
            &pairs,
            cfg.surface_points,
            cfg.seed,
        )?
    } else {
        (Vec::new(), 0)
    };
    let mut channel_weight = vec![1.0; images[0].source.channels];
    if let Some(last) = channel_weight.last_mut() {
        *last = cfg.mask_weight;
    }
    let objective = Objective {
        images: images.clone(),
        channel_weight,
        image_norm,
        soft,
        pairs: terms,
        lambda_img: cfg.lambda_img,
        lambda_cons: cfg.lambda_cons,
        lambda_reg: cfg.lambda_reg,
        reg_lattice: REG_LATTICE,
    };
    Ok(Prepared {
        sizes,
        images,
        objective,
        labels,
        pairs,
        points_used,
    })
}

/// Fraction of consistency terms whose two projections, each moved by its
/// view's warp, land on the same palette label (nearest working pixel).
fn label_agreement(
    terms: &[PairTerm],
    labels: &[Vec<u32>],
    sizes: &[WorkingSize],
    grids: &[BsplineGrid<f32>],
) -> f64 {
    if terms.is_empty() {
        return 0.0;
    }
    let label_at = |k: usize, p: [f64; 2]| -> u32 {
        let q = warp_point(&grids[k], [p[0] as f32, p[1] as f32]);
        let s = &sizes[k];
        if !(q[0] >= 0.0 && q[1] >= 0.0) {
            return BACKGROUND;
        }
        let (x, y) = (q[0] as usize, q[1] as usize);
        if x >= s.width || y >= s.height {
            return BACKGROUND;
        }
        labels[k][x + s.width * y]
    };
    let agree = terms
        .iter()
        .filter(|t| {
            let la = label_at(t.a, t.pa);
            la != BACKGROUND && la == label_at(t.b, t.pb)
        })
        .count();
    agree as f64 / terms.len() as f64
}

fn flatten(grids: &[BsplineGrid<f32>]) -> Vec<f32> {
    grids
        .iter()
        .flat_map(|g| g.control.iter().flatten().copied())
        .collect()
}

/// Sec. 5.3: fits one deformable-ray warp per view (Eq. 6-7) by minimising
/// Eq. 13 with Adam, the mesh and the orthographic cameras fixed.
///
/// `positions`/`triangles` are the (deformed) mesh; `vertex_colours` its
/// sRGB colours for `R_col` (None: the mask channel alone); `cameras[k]`
/// the fitted camera of view k at the drawing's resolution; `yaws[k]` its
/// yaw in degrees (orders the view pairs); `masks[k]`, `colours[k]`
/// (`I_col^k`, sRGB) and `labels[k]` (`Y^k`, palette index or
/// [`BACKGROUND`]) the decomposition of drawing k; `label_count` the palette
/// size. Returns per view the grid over the full-resolution image, with
/// control points in full-resolution pixels, and the log. Inputs are
/// checked before any work; cancellation is checked every step.
#[allow(clippy::too_many_arguments)]
pub fn fit_warps(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    vertex_colours: Option<&[[f32; 3]]>,
    cameras: &[Camera],
    yaws: &[f64],
    masks: &[Mask],
    colours: &[Image],
    labels: &[Vec<u32>],
    label_count: usize,
    cfg: &WarpConfig,
    job: &Job,
) -> Result<(Vec<BsplineGrid<f32>>, WarpLog)> {
    cfg.validate()?;
    let inputs = Inputs {
        positions,
        triangles,
        vertex_colours,
        cameras,
        yaws,
        masks,
        colours,
        labels,
        label_count,
    };
    inputs.validate()?;
    job.stage("model sheet: deformable camera rays");
    let start = Instant::now();
    let prep = prepare::<f32>(&inputs, cfg)?;
    let mut objective = prep.objective;
    let n = cfg.grid_size;
    let mut grids: Vec<BsplineGrid<f32>> = prep
        .sizes
        .iter()
        .map(|s| BsplineGrid::zeros(n, s.width, s.height))
        .collect::<Result<_>>()?;
    let sharp = cfg.blur_sigmas.last().copied().unwrap_or(0.0);
    let blurred = |sigma: f64| -> Result<Vec<ImagePair<f32>>> {
        prep.images
            .iter()
            .map(|im| {
                ImagePair::new(
                    problem::blur(&im.source, sigma)?,
                    problem::blur(&im.target, sigma)?,
                )
            })
            .collect()
    };
    objective.images = blurred(sharp)?;
    let (initial, _) = objective.evaluate(&grids, false)?;
    let agreement_before = label_agreement(&objective.pairs, &prep.labels, &prep.sizes, &grids);
    let setup_seconds = start.elapsed().as_secs_f64();

    let start = Instant::now();
    let mut adam = Adam::new(vec![ParamGroupConfig::new(
        "warp_control_points",
        cfg.learning_rate,
    )
    .with_schedule(Schedule::Linear {
        final_lr: cfg.final_learning_rate,
        steps: cfg.steps.max(1) as u64,
    })])?;
    let mut params = flatten(&grids);
    let mut history = Vec::new();
    let levels = cfg.blur_sigmas.len();
    let mut step = 0usize;
    for (level, &sigma) in cfg.blur_sigmas.iter().enumerate() {
        let end = cfg.steps * (level + 1) / levels;
        if step >= end {
            continue;
        }
        objective.images = blurred(sigma)?;
        while step < end {
            job.step(step, cfg.steps)?;
            let (loss, grads) = objective.evaluate(&grids, true)?;
            if !loss.total.is_finite() {
                return Err(Error::numerical(format!(
                    "warp objective became {} at step {step}; lower learning_rate",
                    loss.total
                )));
            }
            if step % 10 == 0 || step + 1 == cfg.steps {
                history.push(WarpLogStep {
                    step,
                    blur_sigma: sigma,
                    loss,
                });
            }
            let flat_grad: Vec<f32> = grads
                .iter()
                .flat_map(|g| g.iter().flatten().copied())
                .collect();
            adam.step(0, &mut params, &flat_grad)?;
            let per = n * n * 2;
            for (g, chunk) in grids.iter_mut().zip(params.chunks(per)) {
                for (c, v) in g.control.iter_mut().zip(chunk.chunks(2)) {
                    *c = [v[0], v[1]];
                }
            }
            step += 1;
        }
    }
    job.step(cfg.steps, cfg.steps)?;
    let optimise_seconds = start.elapsed().as_secs_f64();
    objective.images = blurred(sharp)?;
    let (final_loss, _) = objective.evaluate(&grids, false)?;
    let agreement_after = label_agreement(&objective.pairs, &prep.labels, &prep.sizes, &grids);

    // Back to full resolution: same knots, control points in full pixels.
    let mut out = Vec::with_capacity(grids.len());
    let mut mean_disp = Vec::with_capacity(grids.len());
    let mut max_disp = Vec::with_capacity(grids.len());
    let mut max_jac = Vec::with_capacity(grids.len());
    for (v, (g, s)) in grids.iter().zip(&prep.sizes).enumerate() {
        let m = &masks[v];
        let (ix, iy) = ((1.0 / s.scale[0]) as f32, (1.0 / s.scale[1]) as f32);
        let full = BsplineGrid::new(
            n,
            m.width,
            m.height,
            g.control.iter().map(|c| [c[0] * ix, c[1] * iy]).collect(),
        )?;
        let d = full.displacement();
        let (mut sum, mut count, mut max) = (0f64, 0usize, 0f64);
        for (dp, &inside) in d.iter().zip(&m.data) {
            if inside != 0 {
                let len = ((dp[0] as f64).powi(2) + (dp[1] as f64).powi(2)).sqrt();
                sum += len;
                count += 1;
                max = max.max(len);
            }
        }
        mean_disp.push(if count > 0 { sum / count as f64 } else { 0.0 });
        max_disp.push(max);
        // dD/dp is dimensionless: the working grid's equals the full one's.
        let jac = g
            .jacobian()
            .iter()
            .map(|j| {
                j.iter()
                    .flatten()
                    .map(|&x| (x as f64).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .fold(0f64, f64::max);
        if jac >= 1.0 {
            job.warn(format!(
                "view {v}: the fitted camera-ray warp folds (|dD/dp| up to {jac:.2}); raise lambda_reg"
            ));
        }
        max_jac.push(jac);
        out.push(full);
    }
    let log = WarpLog {
        working_size: prep.sizes.iter().map(|s| [s.width, s.height]).collect(),
        view_pairs: prep.pairs.iter().map(|&(a, b)| [a, b]).collect(),
        consistency_points: prep.points_used,
        consistency_terms: objective.pairs.len(),
        initial,
        final_loss,
        history,
        label_agreement_before: agreement_before,
        label_agreement_after: agreement_after,
        mean_displacement_px: mean_disp,
        max_displacement_px: max_disp,
        max_jacobian_norm: max_jac,
        setup_seconds,
        optimise_seconds,
    };
    Ok((out, log))
}
