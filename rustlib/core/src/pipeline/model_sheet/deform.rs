//! Mesh deformation for multi-view consistency (paper 003 Sec. 5.2): the
//! base mesh is deformed through a Jacobian field (Aigerman et al. 2022,
//! "Neural Jacobian Fields") so that its renders match every drawing's mask
//! and flat colour layer, with the cameras of Sec. 5.1 held fixed.
//!
//! Unknowns are the per-face 3x3 Jacobians `J_f`, initialised to the base
//! mesh's own (so the first solve reproduces it). Every step recovers the
//! vertices by the Poisson solve `V = argmin sum_f A_f ||grad_f V - J_f||^2`
//! ([`PoissonSystem`], factored once), renders Eq. 5's mask and colour terms
//! in every view ([`super::cameras::eq5_view_loss`], antialiased
//! silhouette: the cameras are already aligned, so the exact silhouette
//! gradient is the right one and the soft basin is not needed), and takes
//! an Adam step on the Jacobians with the gradient brought back through the
//! Poisson adjoint ([`PoissonSystem::jacobians_gradient`]).
//!
//! Translation: the Poisson energy does not see it; `PoissonSystem` pins
//! each connected component's vertex centroid to where the base mesh has it
//! (the camera fit owns the placement), so a part cannot drift away but
//! also cannot be moved as a whole by this stage.
//!
//! Our choices where the paper (whose supplement is unavailable) is silent:
//! losses are rendered at a working resolution (drawings box-filtered down
//! to at most [`DeformConfig::working_max_side`] pixels), which keeps a
//! step's cost at a few raster passes of 256^2 whatever the drawing size;
//! and a small area-weighted pull of the Jacobians toward their initial
//! values ([`DeformConfig::jacobian_regulariser`]) keeps faces that no view
//! constrains (hidden, or inside the silhouette) from wandering.

use std::time::Instant;

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::cameras::{
    check_non_negative, check_positive, check_views, eq5_view_loss, flat_colours, working_factor,
    Silhouette, ViewTarget,
};
use super::types::FittedView;
use crate::error::{Error, Result};
use crate::image::{Image, Mask};
use crate::job::Job;
use crate::mesh::TriMesh;
use crate::optim::{Adam, ParamGroupConfig, Schedule};
use crate::render::{CameraView, EdgeTopology, ScreenVertices};
use crate::solve::poisson::{Jacobian, PoissonSystem};

/// Settings of the deformation. The paper gives no numbers for this stage;
/// every default is our choice, explained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DeformConfig {
    /// Longest side, in pixels, of the working images the losses are
    /// rendered at (choice: 256; 8 views x 256^2 keep a step to tens of
    /// milliseconds on a 20k-face mesh).
    pub working_max_side: usize,
    /// Adam steps (choice: 150 converge our 15 %-stretch tests).
    pub iterations: usize,
    /// Adam learning rate of the Jacobian entries, which are dimensionless
    /// (choice: 0.005, half a percent of a unit stretch per step).
    pub lr: f64,
    /// The rate decays linearly to this fraction over the run (choice: 0.1).
    pub final_lr_fraction: f64,
    /// Weight of Eq. 5's mask term (paper: 1).
    pub mask_weight: f64,
    /// Weight of Eq. 5's colour term (paper: 1); used only when the mesh
    /// has vertex colours and colour layers are given.
    pub colour_weight: f64,
    /// Weight of `sum_f (A_f / A) ||J_f - J_f^0||_F^2` (choice, not in the
    /// paper: 1e-3, a light pull that only decides what no view sees).
    pub jacobian_regulariser: f64,
}

impl Default for DeformConfig {
    fn default() -> Self {
        Self {
            working_max_side: 256,
            iterations: 150,
            lr: 0.005,
            final_lr_fraction: 0.1,
            mask_weight: 1.0,
            colour_weight: 1.0,
            jacobian_regulariser: 1e-3,
        }
    }
}

impl DeformConfig {
    pub(crate) fn validate(&self) -> Result<()> {
        if self.working_max_side < 8 {
            return Err(Error::input(format!(
                "deform: working_max_side is {}; use at least 8 pixels (default 256)",
                self.working_max_side
            )));
        }
        check_positive("deform: lr", self.lr)?;
        check_positive("deform: final_lr_fraction", self.final_lr_fraction)?;
        check_non_negative("deform: mask_weight", self.mask_weight)?;
        check_non_negative("deform: colour_weight", self.colour_weight)?;
        check_non_negative("deform: jacobian_regulariser", self.jacobian_regulariser)?;
        Ok(())
    }
}

/// Report of [`deform`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DeformLog {
    pub iterations: usize,
    /// Eq. 5 (weighted, summed over views) before and after.
    pub loss_initial: f64,
    pub loss_final: f64,
    /// Loss after every step (Eq. 5 + regulariser).
    pub loss_history: Vec<f64>,
    /// Point-sampled silhouette IoU per view at the working resolution,
    /// before and after.
    pub iou_initial: Vec<f64>,
    pub iou_final: Vec<f64>,
    /// Largest vertex displacement, metres.
    pub max_displacement: f64,
    /// Faces whose normal turned by more than 90 degrees.
    pub flipped_faces: usize,
    pub colour_term: bool,
    pub seconds: f64,
}

/// The fixed data of one deformation: the Poisson system, the views and
/// their working-resolution targets.
struct DeformProblem<'a> {
    mesh: &'a TriMesh,
    poisson: PoissonSystem,
    topo: EdgeTopology,
    views: Vec<CameraView>,
    targets: Vec<ViewTarget<f64>>,
    colours: Option<Vec<f64>>,
    initial: Vec<Jacobian>,
    /// `A_f / sum A` per face.
    area_weight: Vec<f64>,
    cfg: &'a DeformConfig,
}

/// Loss of one evaluation.
struct Evaluation {
    /// Eq. 5 summed over views.
    eq5: f64,
    /// Eq. 5 + regulariser.
    total: f64,
    d_jacobians: Vec<Jacobian>,
    iou: Vec<f64>,
}

impl<'a> DeformProblem<'a> {
    /// Validated views, targets and the factored Poisson system.
    fn new(
        mesh: &'a TriMesh,
        vertex_colours: Option<&[[f32; 3]]>,
        masks: &[Mask],
        colours: Option<&[Image]>,
        cameras: &[FittedView],
        cfg: &'a DeformConfig,
    ) -> Result<Self> {
        let use_colour = vertex_colours.is_some() && colours.is_some() && cfg.colour_weight > 0.0;
        let mut views = Vec::with_capacity(cameras.len());
        let mut targets = Vec::with_capacity(cameras.len());
        for (k, (fv, mask)) in cameras.iter().zip(masks).enumerate() {
            let view = fv.camera.view()?;
            if view.perspective {
                return Err(Error::input(format!(
                    "deform: camera {k} is perspective; model-sheet views are orthographic (fit them with cameras::fit_cameras)"
                )));
            }
            if view.width != mask.width || view.height != mask.height {
                return Err(Error::input(format!(
                    "deform: camera {k} renders {}x{} but its mask is {}x{}",
                    view.width, view.height, mask.width, mask.height
                )));
            }
            let f = working_factor(mask.width, mask.height, cfg.working_max_side);
            let colour = if use_colour {
                colours.and_then(|c| c.get(k))
            } else {
                None
            };
            targets.push(ViewTarget::from_drawing(mask, colour, f)?);
            views.push(view);
        }
        let poisson = PoissonSystem::new(mesh)?;
        let positions: Vec<DVec3> = mesh.positions.iter().map(|p| p.as_dvec3()).collect();
        let initial = poisson.jacobians_of(&positions)?;
        let total_area: f64 = poisson.areas().iter().sum();
        Ok(DeformProblem {
            mesh,
            topo: EdgeTopology::new(&mesh.triangles, mesh.vertex_count())?,
            area_weight: poisson.areas().iter().map(|a| a / total_area).collect(),
            poisson,
            views,
            targets,
            colours: if use_colour {
                flat_colours(vertex_colours)
            } else {
                None
            },
            initial,
            cfg,
        })
    }
}

impl DeformProblem<'_> {
    /// Vertices from Jacobians, Eq. 5 in every view, the regulariser, and
    /// the gradient of their sum with respect to the Jacobians.
    fn evaluate(&self, jacobians: &[Jacobian], with_iou: bool) -> Result<(Evaluation, Vec<DVec3>)> {
        let verts = self.poisson.vertices_from_jacobians(jacobians)?;
        let p64: Vec<[f64; 3]> = verts.iter().map(|v| v.to_array()).collect();
        let mut d_vertices = vec![DVec3::ZERO; verts.len()];
        let mut eq5 = 0.0;
        let mut iou = Vec::with_capacity(self.views.len());
        for (view, target) in self.views.iter().zip(&self.targets) {
            let proj = view.project(&p64)?;
            let inv_f = 1.0 / target.factor as f64;
            let screen = ScreenVertices {
                width: target.width,
                height: target.height,
                perspective: false,
                near: proj.screen.near,
                xyz: proj
                    .screen
                    .xyz
                    .iter()
                    .map(|s| [s[0] * inv_f, s[1] * inv_f, s[2]])
                    .collect(),
            };
            let loss = eq5_view_loss(
                &screen,
                &self.mesh.triangles,
                &self.topo,
                self.colours.as_deref(),
                target,
                Silhouette::Antialias,
                self.cfg.mask_weight,
                self.cfg.colour_weight,
            )?;
            eq5 += loss.total;
            if with_iou {
                iou.push(working_iou(&screen, &self.mesh.triangles, target)?);
            }
            let d_full: Vec<[f64; 3]> = loss
                .d_screen
                .iter()
                .map(|d| [d[0] * inv_f, d[1] * inv_f, d[2]])
                .collect();
            let d_world = view.project_backward(&proj, &d_full)?;
            for (acc, d) in d_vertices.iter_mut().zip(&d_world) {
                *acc += DVec3::from_array(*d);
            }
        }
        let mut d_jacobians = self.poisson.jacobians_gradient(&d_vertices)?;
        let lambda = self.cfg.jacobian_regulariser;
        let mut reg = 0.0;
        for (((dj, j), j0), &w) in d_jacobians
            .iter_mut()
            .zip(jacobians)
            .zip(&self.initial)
            .zip(&self.area_weight)
        {
            for r in 0..3 {
                for c in 0..3 {
                    let diff = j[r][c] - j0[r][c];
                    reg += w * diff * diff;
                    dj[r][c] += 2.0 * lambda * w * diff;
                }
            }
        }
        Ok((
            Evaluation {
                eq5,
                total: eq5 + lambda * reg,
                d_jacobians,
                iou,
            },
            verts,
        ))
    }
}

/// Point-sampled IoU between the render and the target mask (> 0.5) at the
/// working resolution.
fn working_iou(
    screen: &ScreenVertices<f64>,
    triangles: &[[u32; 3]],
    target: &ViewTarget<f64>,
) -> Result<f64> {
    let raster = crate::render::rasterize(screen, triangles)?;
    let (mut inter, mut uni) = (0usize, 0usize);
    for (&t, &m) in raster.triangle.iter().zip(&target.mask) {
        let (a, b) = (t != crate::render::NO_TRIANGLE, m > 0.5);
        inter += (a && b) as usize;
        uni += (a || b) as usize;
    }
    Ok(if uni == 0 {
        1.0
    } else {
        inter as f64 / uni as f64
    })
}

/// Deforms `mesh` (two-manifold, see [`super::manifold`]) so that its
/// renders in the fixed `cameras` match `masks` and, where the mesh has
/// `vertex_colours` and `colours` (the flat colour layers) are given, the
/// colours (Sec. 5.2 with Eq. 5; module doc). Returns the deformed vertex
/// positions in the mesh's vertex order and a log. Masks must have their
/// camera's resolution.
pub fn deform(
    mesh: &TriMesh,
    vertex_colours: Option<&[[f32; 3]]>,
    masks: &[Mask],
    colours: Option<&[Image]>,
    cameras: &[FittedView],
    cfg: &DeformConfig,
    job: &Job,
) -> Result<(Vec<[f32; 3]>, DeformLog)> {
    let start = Instant::now();
    cfg.validate()?;
    check_views("deform", mesh, vertex_colours, masks, colours)?;
    if cameras.len() != masks.len() {
        return Err(Error::input(format!(
            "deform: {} cameras for {} masks; give one fitted view per drawing",
            cameras.len(),
            masks.len()
        )));
    }
    job.stage("model sheet: deform");
    let problem = DeformProblem::new(mesh, vertex_colours, masks, colours, cameras, cfg)?;
    let initial = problem.initial.clone();
    let positions: Vec<DVec3> = mesh.positions.iter().map(|p| p.as_dvec3()).collect();
    let use_colour = problem.colours.is_some();
    let mut adam = Adam::new(vec![ParamGroupConfig::new("face jacobians", cfg.lr)
        .with_schedule(Schedule::Linear {
            final_lr: cfg.lr * cfg.final_lr_fraction,
            steps: cfg.iterations as u64,
        })])?;
    let mut flat: Vec<f64> = initial.iter().flatten().flatten().copied().collect();
    let unflatten = |flat: &[f64]| -> Vec<Jacobian> {
        flat.chunks_exact(9)
            .map(|c| [[c[0], c[1], c[2]], [c[3], c[4], c[5]], [c[6], c[7], c[8]]])
            .collect()
    };
    let mut history = Vec::with_capacity(cfg.iterations);
    let mut first: Option<(f64, Vec<f64>)> = None;
    for it in 0..cfg.iterations {
        job.step(it, cfg.iterations)?;
        let (ev, _) = problem.evaluate(&unflatten(&flat), it == 0)?;
        if first.is_none() {
            first = Some((ev.eq5, ev.iou.clone()));
        }
        history.push(ev.total);
        let grad: Vec<f64> = ev.d_jacobians.iter().flatten().flatten().copied().collect();
        adam.step(0, &mut flat, &grad)?;
    }
    let (last, verts) = problem.evaluate(&unflatten(&flat), true)?;
    let (loss_initial, iou_initial) = first.unwrap_or((last.eq5, last.iou.clone()));
    if verts.iter().any(|v| !v.is_finite()) {
        return Err(Error::numerical(
            "deform: the Jacobian-field optimisation diverged; lower lr",
        ));
    }
    job.set_fraction(1.0);
    let max_displacement = verts
        .iter()
        .zip(&positions)
        .map(|(a, b)| (*a - *b).length())
        .fold(0.0, f64::max);
    let flipped_faces = mesh
        .triangles
        .iter()
        .filter(|t| {
            let n = |p: &[DVec3]| {
                let [a, b, c] = t.map(|v| p[v as usize]);
                (b - a).cross(c - a)
            };
            n(&verts).dot(n(&positions)) <= 0.0
        })
        .count();
    Ok((
        verts.iter().map(|v| v.as_vec3().to_array()).collect(),
        DeformLog {
            iterations: cfg.iterations,
            loss_initial,
            loss_final: last.eq5,
            loss_history: history,
            iou_initial,
            iou_final: last.iou,
            max_displacement,
            flipped_faces,
            colour_term: use_colour,
            seconds: start.elapsed().as_secs_f64(),
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::shapes::{concat, uv_sphere};
    use crate::pipeline::model_sheet::cameras::{render_view, MeshColours};
    use crate::render::Camera;
    use glam::Vec3;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn affine(m: TriMesh, scale: Vec3, at: Vec3) -> TriMesh {
        TriMesh {
            positions: m.positions.iter().map(|&p| p * scale + at).collect(),
            triangles: m.triangles,
        }
    }

    /// Truth and base "characters" with the same topology: the base has a
    /// body 15 % taller and a head 20 % larger (each about its own centre,
    /// so every part's centroid is where the truth has it).
    fn truth_and_base(seg: usize, rings: usize) -> (TriMesh, TriMesh, Vec<[f32; 3]>) {
        let sphere = || uv_sphere(Vec3::ZERO, 1.0, seg, rings);
        let build = |body_z: f32, head: f32| {
            concat(&[
                affine(sphere(), Vec3::new(0.5, 0.35, 0.8 * body_z), Vec3::ZERO),
                affine(
                    sphere(),
                    Vec3::splat(0.3 * head),
                    Vec3::new(0.1, -0.05, 1.15),
                ),
                affine(
                    sphere(),
                    Vec3::new(0.35, 0.12, 0.12),
                    Vec3::new(0.72, 0.0, 0.2),
                ),
            ])
        };
        let truth = build(1.0, 1.0);
        let base = build(1.15, 1.2);
        let colours = truth
            .positions
            .iter()
            .map(|p| [0.5 + 0.4 * p.x, 0.4 + 0.25 * p.z, 0.6 - 0.3 * p.y])
            .collect();
        (truth, base, colours)
    }

    fn cameras(yaws: &[f64], res: u32) -> Vec<FittedView> {
        yaws.iter()
            .map(|&y| FittedView {
                camera: Camera::model_sheet(y, [0.0, 0.0, 0.3], 5.0, 3.0, [res, res]),
            })
            .collect()
    }

    fn render(
        mesh_pos: &[[f32; 3]],
        tris: &[[u32; 3]],
        colours: &[[f32; 3]],
        cam: &Camera,
    ) -> (Mask, Image) {
        let r = render_view(mesh_pos, tris, Some(MeshColours::Vertex(colours)), cam).unwrap();
        (r.mask, r.colour.unwrap())
    }

    fn iou(a: &Mask, b: &Mask) -> f64 {
        let inter = a
            .data
            .iter()
            .zip(&b.data)
            .filter(|(x, y)| **x != 0 && **y != 0)
            .count();
        let uni = a
            .data
            .iter()
            .zip(&b.data)
            .filter(|(x, y)| **x != 0 || **y != 0)
            .count();
        inter as f64 / uni as f64
    }

    fn positions(m: &TriMesh) -> Vec<[f32; 3]> {
        m.positions.iter().map(|p| p.to_array()).collect()
    }

    #[test]
    fn deformation_recovers_the_drawn_proportions() {
        let (truth, base, colours) = truth_and_base(24, 12);
        let yaws = [0.0, 45.0, 90.0, 135.0];
        let cams = cameras(&yaws, 96);
        let (masks, images): (Vec<Mask>, Vec<Image>) = cams
            .iter()
            .map(|c| render(&positions(&truth), &truth.triangles, &colours, &c.camera))
            .unzip();
        let mean_iou = |pos: &[[f32; 3]]| {
            cams.iter()
                .zip(&masks)
                .map(|(c, m)| iou(&render(pos, &base.triangles, &colours, &c.camera).0, m))
                .sum::<f64>()
                / cams.len() as f64
        };
        let iou_before = mean_iou(&positions(&base));
        let cfg = DeformConfig::default();
        let (out, log) = deform(
            &base,
            Some(&colours),
            &masks,
            Some(&images),
            &cams,
            &cfg,
            &Job::new(),
        )
        .unwrap();
        let iou_after = mean_iou(&out);
        let err = |pos: &[[f32; 3]]| {
            pos.iter()
                .zip(&truth.positions)
                .map(|(p, t)| (Vec3::from(*p) - *t).length() as f64)
                .sum::<f64>()
                / pos.len() as f64
        };
        let (err_before, err_after) = (err(&positions(&base)), err(&out));
        eprintln!(
            "mean IoU {iou_before:.4} -> {iou_after:.4}; loss {:.5} -> {:.5}; mean vertex error {err_before:.4} -> {err_after:.4} m; flipped {}; {:.2} s",
            log.loss_initial, log.loss_final, log.flipped_faces, log.seconds
        );
        assert!(iou_before < 0.93, "{iou_before}");
        assert!(iou_after > 0.95, "{iou_after}");
        assert!(log.loss_final < 0.5 * log.loss_initial);
        assert_eq!(log.flipped_faces, 0);
        assert!(err_after < 0.6 * err_before, "{err_before} -> {err_after}");
        assert!(log.colour_term);
    }

    #[test]
    fn composed_loss_gradient_matches_central_differences() {
        let (truth, base, colours) = truth_and_base(8, 5);
        let cams = cameras(&[20.0, 110.0], 40);
        let (masks, images): (Vec<Mask>, Vec<Image>) = cams
            .iter()
            .map(|c| render(&positions(&truth), &truth.triangles, &colours, &c.camera))
            .unzip();
        let cfg = DeformConfig {
            jacobian_regulariser: 0.05,
            ..DeformConfig::default()
        };
        let problem =
            DeformProblem::new(&base, Some(&colours), &masks, Some(&images), &cams, &cfg).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut j = problem.initial.clone();
        for jf in j.iter_mut() {
            for r in jf.iter_mut() {
                for v in r.iter_mut() {
                    *v += rng.random_range(-0.02..0.02);
                }
            }
        }
        let (ev, _) = problem.evaluate(&j, false).unwrap();
        assert!(ev.eq5 > 1e-3);
        // A few entries of faces spread over the mesh.
        let picks: Vec<(usize, usize, usize)> = (0..8)
            .map(|_| {
                (
                    rng.random_range(0..j.len()),
                    rng.random_range(0..3),
                    rng.random_range(0..3),
                )
            })
            .collect();
        let analytic: Vec<f64> = picks
            .iter()
            .map(|&(f, r, c)| ev.d_jacobians[f][r][c])
            .collect();
        let x0: Vec<f64> = picks.iter().map(|&(f, r, c)| j[f][r][c]).collect();
        let numeric = numeric_gradient(
            &mut |x| {
                let mut jj = j.clone();
                for (&(f, r, c), &v) in picks.iter().zip(x) {
                    jj[f][r][c] = v;
                }
                problem.evaluate(&jj, false).unwrap().0.total
            },
            &x0,
            1e-6,
        );
        let err = max_relative_error(&analytic, &numeric);
        eprintln!("analytic {analytic:?}\nnumeric  {numeric:?}\nerr {err:.2e}");
        assert!(analytic.iter().any(|g| g.abs() > 1e-6));
        assert!(err < 1e-4, "{err}");
    }

    #[test]
    fn mismatched_inputs_are_rejected() {
        let (_, base, _) = truth_and_base(8, 5);
        let cams = cameras(&[0.0], 32);
        let job = Job::new();
        let cfg = DeformConfig::default();
        let wrong_size = Mask::empty(16, 16).unwrap();
        let e = deform(&base, None, &[wrong_size], None, &cams, &cfg, &job).unwrap_err();
        assert!(e.to_string().contains("32x32"), "{e}");
        let m = Mask::empty(32, 32).unwrap();
        let e = deform(&base, None, &[m.clone(), m], None, &cams, &cfg, &job).unwrap_err();
        assert!(e.to_string().contains("cameras"), "{e}");
    }
}
