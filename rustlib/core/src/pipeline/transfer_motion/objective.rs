//! MorphGS's objective (appendix A.1, Eq. 1-5) on the model of
//! [`super::model`], with its gradients.
//!
//! Per rendered frame `t` (Eq. 1 without L_mv and L_keyp, whose providers
//! are absent by default):
//! - `L_render`: the Gaussians EWA-projected ([`crate::render::ewa`]) and
//!   splatted ([`crate::render::splat`]); mean absolute error of the
//!   premultiplied colour against `mask * rgb` plus `mask_weight` times
//!   that of the alpha against the mask (3DGS's L1);
//! - `L_chamf` (Eq. 3): the L1 Chamfer distance in pixels between points on
//!   the posed skeleton's bones, projected, and the mask's thinned skeleton
//!   (Zhang-Suen, [`crate::image::thin`]);
//! - `L_arap` (Eq. 5): `log(1 + | |v̄_k - v̄_n| - |x_k - x_n| |)` over
//!   canonical neighbours, distances in target diagonals;
//! - `L_keyp` (Eq. 1, with a correspondence provider): the mean L1 pixel
//!   distance between each corresponding target vertex, posed and
//!   projected, and the source pixel it was matched to;
//!
//! and over all frames (Eq. 2 and 4, means over frames):
//! - `L_smooth = mean_t (Σ_j |θ_j^t - θ_j^{t-1}|_1 + |δ^t - δ^{t-1}|_1)`,
//!   plus the same L1 differences of the per-frame alignment `(ω_t, τ_t)`:
//!   with the video's camera fixed and the target standing in its world,
//!   the alignment carries the root's travel, and left free per frame it
//!   shook the joints (jitter 10x the truth's on the procedural pairs);
//! - `L_trans = mean_t (|δ^t|_1 + Σ_j |α_j^t|) / J`, `α = |θ|`.

use rayon::prelude::*;
use serde::Serialize;

use super::model::{Canonical, CanonicalGrads, Frame, Model, Params, PoseGrads, Poses};
use crate::error::Result;
use crate::image::{thin::thin_zhang, Mask};
use crate::loss::image::chamfer_l1_2d;
use crate::render::{
    project_ewa_factored, project_ewa_factored_backward, splat_covariance,
    splat_covariance_backward, CameraView, FactoredGaussians, Splat,
};
use crate::skel::rot::{mtv, V3};

/// Unweighted terms (means over the frames they cover).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LossTerms {
    pub render: f64,
    pub chamfer: f64,
    pub arap: f64,
    pub keyp: f64,
    pub smooth: f64,
    pub trans: f64,
    /// Eq. 1's weighted total.
    pub total: f64,
}

/// The weights of Eq. 1-5.
#[derive(Debug, Clone, Copy)]
pub struct Weights {
    pub render: f64,
    pub keyp: f64,
    pub mask: f64,
    pub chamf: f64,
    pub arap: f64,
    pub smooth: f64,
    pub trans: f64,
}

/// Per-frame targets.
pub struct Targets<'a> {
    pub view: &'a CameraView,
    pub rgb: &'a [Vec<f32>],
    pub masks: &'a [Vec<f32>],
    /// Thinned mask skeleton points per frame (pixel centres).
    pub skeleton_points: &'a [Vec<[f64; 2]>],
    /// `(parent, child)` bones whose segments carry Chamfer points.
    pub segments: &'a [(usize, usize)],
    pub points_per_bone: usize,
    pub pairs: &'a [[u32; 2]],
    /// Per frame `(target vertex, source pixel)` matches for L_keyp (empty
    /// without a correspondence provider).
    pub correspondences: &'a [Vec<super::Correspondence>],
}

/// The thinned skeleton of a mask (`> 0.5`) as pixel centres, every n-th
/// in scan order so that at most `max_points` remain. An empty skeleton
/// (a mask of isolated pixels) falls back to the mask's own pixels.
pub fn mask_skeleton_points(
    mask: &[f32],
    width: usize,
    height: usize,
    max_points: usize,
) -> Result<Vec<[f64; 2]>> {
    let binary = Mask::new(
        width,
        height,
        mask.iter().map(|&v| u8::from(v > 0.5)).collect(),
    )?;
    let thin = thin_zhang(&binary)?;
    let mut points: Vec<[f64; 2]> = Vec::new();
    let source = if thin.data.contains(&1) {
        &thin
    } else {
        &binary
    };
    for (i, &v) in source.data.iter().enumerate() {
        if v == 1 {
            points.push([(i % width) as f64 + 0.5, (i / width) as f64 + 0.5]);
        }
    }
    let stride = points.len().div_ceil(max_points.max(1)).max(1);
    Ok(points.into_iter().step_by(stride).collect())
}

/// The L1 norm's derivative, 0 at 0.
fn sign(d: f64) -> f64 {
    if d > 0.0 {
        1.0
    } else if d < 0.0 {
        -1.0
    } else {
        0.0
    }
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// The frame's Gaussians splatted: the render and what its backward needs.
pub struct Rendered {
    pub gaussians: FactoredGaussians<f32>,
    pub appearance: crate::render::splat::CovarianceGaussians<f32>,
    pub image: Splat<f32>,
}

/// Renders a posed frame through `view`.
pub fn render(model: &Model, p: &Params, frame: &Frame, view: &CameraView) -> Result<Rendered> {
    let centres = model.world_centres(frame);
    let gaussians = FactoredGaussians {
        centre: centres.iter().map(|c| c.map(|v| v as f32)).collect(),
        factor: frame
            .factors
            .iter()
            .map(|f| f.map(|r| r.map(|v| v as f32)))
            .collect(),
    };
    let proj = project_ewa_factored(view, &gaussians)?;
    let n = centres.len();
    let colour: Vec<[f32; 3]> = (0..n)
        .map(|k| [0, 1, 2].map(|a| p.colour[3 * k + a].clamp(0.0, 1.0) as f32))
        .collect();
    let opacity: Vec<f32> = p
        .opacity_logit
        .iter()
        .map(|&x| sigmoid(x).min(0.99) as f32)
        .collect();
    let appearance = proj.with_appearance(colour, opacity);
    let image = splat_covariance(&appearance, view.width, view.height)?;
    Ok(Rendered {
        gaussians,
        appearance,
        image,
    })
}

/// Silhouette IoU of a render (alpha above 0.5) against a mask.
pub fn iou(alpha: &[f32], mask: &[f32]) -> f64 {
    let (mut i, mut u) = (0usize, 0usize);
    for (&a, &m) in alpha.iter().zip(mask) {
        let (a, m) = (a > 0.5, m > 0.5);
        i += usize::from(a && m);
        u += usize::from(a || m);
    }
    if u == 0 {
        1.0
    } else {
        i as f64 / u as f64
    }
}

/// Per-frame terms of one rendered frame, adding their gradients (scaled
/// by `share`, the frame's weight in the step) into the model's
/// accumulators. Returns `(render, chamfer, arap, keyp)` unweighted.
#[allow(clippy::too_many_arguments)]
pub fn frame_terms(
    model: &Model,
    p: &Params,
    c: &Canonical,
    frame: &Frame,
    targets: &Targets,
    w: &Weights,
    share: f64,
    cg: &mut CanonicalGrads,
    pg: &mut PoseGrads,
    grads: &mut Params,
) -> Result<(f64, f64, f64, f64)> {
    let t = frame.frame;
    let view = targets.view;
    let px = view.width * view.height;
    let r = render(model, p, frame, view)?;
    let (rgb, mask) = (&targets.rgb[t], &targets.masks[t]);
    // L_render: L1 colour (premultiplied target) + L1 mask.
    let (mut colour_loss, mut mask_loss) = (0.0f64, 0.0f64);
    let kc = w.render / (3 * px) as f64 * share;
    let km = w.render * w.mask / px as f64 * share;
    let mut d_colour = vec![0f32; 3 * px];
    let mut d_alpha = vec![0f32; px];
    for i in 0..px {
        let m = f64::from(mask[i]);
        for a in 0..3 {
            let e = f64::from(r.image.colour[3 * i + a]) - m * f64::from(rgb[3 * i + a]);
            colour_loss += e.abs();
            d_colour[3 * i + a] = (kc * sign(e)) as f32;
        }
        let e = f64::from(r.image.alpha[i]) - m;
        mask_loss += e.abs();
        d_alpha[i] = (km * sign(e)) as f32;
    }
    let render_loss = colour_loss / (3 * px) as f64 + w.mask * mask_loss / px as f64;
    let sg = splat_covariance_backward(&r.appearance, &r.image, &d_colour, &d_alpha)?;
    let eg = project_ewa_factored_backward(view, &r.gaussians, &sg.mean, &sg.cov)?;
    let n = model.gaussians.len();
    let w_lin = model.world_from_object.m;
    let mut d_centres: Vec<V3<f64>> = eg
        .centre
        .iter()
        .map(|g| mtv(&w_lin, g.map(f64::from)))
        .collect();
    let d_factors: Vec<[[f64; 3]; 3]> = eg
        .factor
        .iter()
        .map(|f| f.map(|r| r.map(f64::from)))
        .collect();
    for k in 0..n {
        let op = sigmoid(p.opacity_logit[k]);
        // The 0.99 cap has no gradient above it.
        if op < 0.99 {
            grads.opacity_logit[k] += f64::from(sg.opacity[k]) * op * (1.0 - op);
        }
        for a in 0..3 {
            let v = p.colour[3 * k + a];
            if (0.0..=1.0).contains(&v) {
                grads.colour[3 * k + a] += f64::from(sg.colour[k][a]);
            }
        }
    }

    // L_chamf (Eq. 3) on the posed skeleton's bone segments.
    let nb = model.bones();
    let mut d_heads = vec![[0.0f64; 3]; nb];
    let mut chamfer = 0.0;
    if !targets.segments.is_empty() && w.chamf > 0.0 {
        let m = targets.points_per_bone;
        let mut world = Vec::with_capacity(targets.segments.len() * m);
        let mut owners = Vec::with_capacity(world.capacity());
        for &(pa, ch) in targets.segments {
            for i in 0..m {
                let f = (i as f64 + 0.5) / m as f64;
                let a = frame.heads[pa];
                let b = frame.heads[ch];
                let x = [0, 1, 2].map(|c| (1.0 - f) * a[c] + f * b[c]);
                world.push(model.world_from_object.apply(x));
                owners.push((pa, ch, f));
            }
        }
        let proj = view.project(&world)?;
        let screen: Vec<[f64; 2]> = proj.screen.xyz.iter().map(|s| [s[0], s[1]]).collect();
        let (value, _, d_screen) = chamfer_l1_2d(&targets.skeleton_points[t], &screen)?;
        chamfer = value;
        let k = w.chamf * share;
        for (i, ds) in d_screen.iter().enumerate() {
            let j = proj.jacobian[i];
            let gw = [0, 1, 2].map(|c| k * (j[0][c] * ds[0] + j[1][c] * ds[1]));
            let go = mtv(&w_lin, gw);
            let (pa, ch, f) = owners[i];
            for c in 0..3 {
                d_heads[pa][c] += (1.0 - f) * go[c];
                d_heads[ch][c] += f * go[c];
            }
        }
    }

    // L_arap (Eq. 5).
    let inv_d = 1.0 / model.diag;
    let pairs = targets.pairs;
    let canon = &c.morph.canonical;
    let x = &frame.centres;
    let terms: Vec<(f64, V3<f64>, V3<f64>)> = pairs
        .par_iter()
        .with_min_len(1024)
        .map(|&[a, b]| {
            let (a, b) = (a as usize, b as usize);
            let dc = [0, 1, 2].map(|i| canon[a][i] - canon[b][i]);
            let dp = [0, 1, 2].map(|i| x[a][i] - x[b][i]);
            let lc = (dc[0] * dc[0] + dc[1] * dc[1] + dc[2] * dc[2]).sqrt();
            let lp = (dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2]).sqrt();
            let e = (lc - lp) * inv_d;
            let g = sign(e) / (1.0 + e.abs()) * inv_d;
            let gc = if lc > 0.0 {
                dc.map(|v| g * v / lc)
            } else {
                [0.0; 3]
            };
            let gp = if lp > 0.0 {
                dp.map(|v| -g * v / lp)
            } else {
                [0.0; 3]
            };
            (e.abs().ln_1p(), gc, gp)
        })
        .collect();
    let k = w.arap * share / pairs.len().max(1) as f64;
    let mut arap = 0.0;
    for (&[a, b], (v, gc, gp)) in pairs.iter().zip(&terms) {
        arap += v;
        let (a, b) = (a as usize, b as usize);
        for i in 0..3 {
            cg.canonical[a][i] += k * gc[i];
            cg.canonical[b][i] -= k * gc[i];
            d_centres[a][i] += k * gp[i];
            d_centres[b][i] -= k * gp[i];
        }
    }
    arap /= pairs.len().max(1) as f64;

    // L_keyp: matched vertices, posed and projected, against their pixels.
    let mut keyp = 0.0;
    let matches = targets
        .correspondences
        .get(t)
        .map_or(&[][..], Vec::as_slice);
    if !matches.is_empty() && w.keyp > 0.0 {
        let world: Vec<[f64; 3]> = matches
            .iter()
            .map(|m| {
                model
                    .world_from_object
                    .apply(frame.centres[m.vertex as usize])
            })
            .collect();
        let proj = view.project(&world)?;
        let k = w.keyp * share / matches.len() as f64;
        for (i, m) in matches.iter().enumerate() {
            let s = proj.screen.xyz[i];
            let e = [s[0] - m.pixel[0], s[1] - m.pixel[1]];
            keyp += e[0].abs() + e[1].abs();
            let j = proj.jacobian[i];
            let gw = [0, 1, 2].map(|c| k * (j[0][c] * sign(e[0]) + j[1][c] * sign(e[1])));
            let go = mtv(&w_lin, gw);
            let v = m.vertex as usize;
            for c in 0..3 {
                d_centres[v][c] += go[c];
            }
        }
        keyp /= matches.len() as f64;
    }
    model.frame_backward(c, frame, &d_centres, &d_factors, &d_heads, cg, pg, grads)?;
    Ok((render_loss, chamfer, arap, keyp))
}

/// Eq. 2 (with the alignment, module doc) and Eq. 4 over all frames, their
/// weighted gradients added into `pg` and `grads`. Returns
/// `(smooth, trans)` unweighted.
pub fn motion_terms(
    poses: &Poses,
    p: &Params,
    w: &Weights,
    pg: &mut PoseGrads,
    grads: &mut Params,
) -> (f64, f64) {
    let f = poses.delta.len();
    let j = poses.theta.first().map_or(0, Vec::len).max(1) as f64;
    let mut smooth = 0.0;
    if f > 1 {
        let k = w.smooth / (f - 1) as f64;
        for t in 1..f {
            for a in 0..3 {
                let e = poses.delta[t][a] - poses.delta[t - 1][a];
                smooth += e.abs();
                pg.delta[t][a] += k * sign(e);
                pg.delta[t - 1][a] -= k * sign(e);
            }
            for b in 0..poses.theta[t].len() {
                for a in 0..3 {
                    let e = poses.theta[t][b][a] - poses.theta[t - 1][b][a];
                    smooth += e.abs();
                    pg.theta[t][b][a] += k * sign(e);
                    pg.theta[t - 1][b][a] -= k * sign(e);
                }
            }
            for (values, g) in [
                (&p.align_rotation, &mut grads.align_rotation),
                (&p.align_translation, &mut grads.align_translation),
            ] {
                for a in 0..3 {
                    let e = values[3 * t + a] - values[3 * (t - 1) + a];
                    smooth += e.abs();
                    g[3 * t + a] += k * sign(e);
                    g[3 * (t - 1) + a] -= k * sign(e);
                }
            }
        }
        smooth /= (f - 1) as f64;
    }
    let mut trans = 0.0;
    let k = w.trans / (f as f64 * j);
    for t in 0..f {
        for a in 0..3 {
            trans += poses.delta[t][a].abs();
            pg.delta[t][a] += k * sign(poses.delta[t][a]);
        }
        for b in 0..poses.theta[t].len() {
            let th = poses.theta[t][b];
            let alpha = (th[0] * th[0] + th[1] * th[1] + th[2] * th[2]).sqrt();
            trans += alpha;
            if alpha > 0.0 {
                for a in 0..3 {
                    pg.theta[t][b][a] += k * th[a] / alpha;
                }
            }
        }
    }
    trans /= f as f64 * j;
    (smooth, trans)
}

#[cfg(test)]
mod tests {
    use super::super::model::tests::{fixture, flatten, unflatten};
    use super::*;
    use crate::render::{Camera, CameraKind, SensorFit};
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};

    fn view() -> CameraView {
        Camera {
            kind: CameraKind::Perspective,
            lens_mm: 35.0,
            sensor_width_mm: 36.0,
            sensor_height_mm: 24.0,
            sensor_fit: SensorFit::Auto,
            ortho_scale: None,
            resolution: [40, 40],
            world_from_camera: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 0.0, -1.0, -6.0],
                [0.0, 1.0, 0.0, 0.3],
                [0.0, 0.0, 0.0, 1.0],
            ],
            clip_start: 0.1,
            fps: None,
        }
        .view()
        .unwrap()
    }

    /// Eq. 1-5's keypoint, Chamfer, ARAP, smoothness and transformation terms (the
    /// render term's kernels have their own checks) against central
    /// differences.
    #[test]
    fn regulariser_gradients_match_central_differences() {
        let (model, p) = fixture(false);
        let v = view();
        let px = v.width * v.height;
        let frames = 3;
        let rgb = vec![vec![0.5f32; 3 * px]; frames];
        let masks = vec![vec![0.0f32; px]; frames];
        let skeleton_points: Vec<Vec<[f64; 2]>> = (0..frames)
            .map(|f| {
                (0..7)
                    .map(|i| [5.0 + 4.0 * i as f64 + f as f64, 12.0 + 2.5 * i as f64])
                    .collect()
            })
            .collect();
        let nb = model.bones();
        let segments: Vec<(usize, usize)> = (0..nb)
            .filter_map(|b| model.rig.parents[b].map(|p| (p, b)))
            .filter(|&(_, b)| model.rig.rest_lengths[b] > 0.0)
            .collect();
        let pairs = model.gaussians.neighbour_pairs(4).unwrap();
        let correspondences: Vec<Vec<super::super::Correspondence>> = (0..frames)
            .map(|f| {
                (0..5)
                    .map(|i| super::super::Correspondence {
                        vertex: (3 * i + f) as u32,
                        pixel: [7.0 + 5.0 * i as f64, 30.0 - 3.0 * i as f64],
                    })
                    .collect()
            })
            .collect();
        let targets = Targets {
            view: &v,
            rgb: &rgb,
            masks: &masks,
            skeleton_points: &skeleton_points,
            segments: &segments,
            points_per_bone: 3,
            pairs: &pairs,
            correspondences: &correspondences,
        };
        let w = Weights {
            render: 0.0,
            keyp: 0.05,
            mask: 1.0,
            chamf: 0.01,
            arap: 1.0,
            smooth: 0.3,
            trans: 0.2,
        };
        let total = |p: &Params, grads: Option<&mut Params>| -> f64 {
            let poses = model.poses(p).unwrap();
            let c = model.canonical(p).unwrap();
            let mut g = p.zeros_like();
            let mut cg = super::super::model::CanonicalGrads::zeros(model.gaussians.len(), nb);
            let mut pg = super::super::model::PoseGrads::zeros(frames, nb);
            let f = model.frame(p, &c, &poses, 1).unwrap();
            let (_, ch, ar, kp) = frame_terms(
                &model, p, &c, &f, &targets, &w, 1.0, &mut cg, &mut pg, &mut g,
            )
            .unwrap();
            let (sm, tr) = motion_terms(&poses, p, &w, &mut pg, &mut g);
            model.canonical_backward(p, &c, &cg, &mut g).unwrap();
            model.poses_backward(&poses, &pg, &mut g).unwrap();
            if let Some(out) = grads {
                *out = g;
            }
            w.chamf * ch + w.arap * ar + w.keyp * kp + w.smooth * sm + w.trans * tr
        };
        let mut grads = p.zeros_like();
        total(&p, Some(&mut grads));
        let x = flatten(&p);
        let numeric = numeric_gradient(&mut |x: &[f64]| total(&unflatten(&p, x), None), &x, 1e-6);
        let err = max_relative_error(&flatten(&grads), &numeric);
        assert!(err < 1e-5, "relative error {err}");
    }
}
