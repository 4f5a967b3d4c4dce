//! Eq. 12's objective over the animation model's frames:
//!
//! ```text
//! L = w_shape L_shape + L_recon + lambda_reg (w_joint L_joint + w_arap L_arap + w_nc L_nc)
//! L_recon = w_sil mean_p (S_p - M_p)^2 + w_col mean_p,c (C_pc - M_p I_pc)^2 / 3
//! ```
//!
//! - `L_recon` (Sec. 4.2, "for global motion"): the render's silhouette
//!   `S` against the mask `M`, and its premultiplied colour `C` against the
//!   frame's colour `I` over the mask ([`super::render`]); averaged over
//!   frames.
//! - `L_shape` (Eq. 9): bidirectional point-to-mesh distance between the
//!   deformed mesh's barycentric anchors in ROOT space (Eq. 10-11) and the
//!   frame's guidance mesh ([`crate::loss::geometry::point_mesh_forward`]),
//!   divided by the squared mesh diagonal.
//! - `L_joint`: the mean squared second difference over frames of the
//!   joint transformations ("abrupt changes in joint transformations",
//!   Sec. 4.2), taken as four points fixed to each bone's frame
//!   ([`super::model::frame_points`]: its head and an arm along each axis),
//!   over the squared diagonal ([`joint_acceleration`]): it penalises
//!   abrupt changes of joint motion while leaving steady motion free. Heads
//!   alone (an earlier version) left leaf bones' turns and every bone's
//!   twist unsmoothed: the quadruped's 24-frame walk shook at 13x the
//!   truth's jitter, 3.8x with the frame points. Squared, not RfM Eq. 8's norm: the norm's gradient has unit size
//!   however small the acceleration, so Adam keeps the joints trembling
//!   around the optimum (measured: jitter 3.7x the truth's with the norm).
//! - `L_arap`: the edge-length ARAP of ref. [43]
//!   ([`crate::loss::geometry::arap_edge_lengths`]) between the rest mesh
//!   and each frame's root-space mesh, over the squared diagonal.
//! - `L_nc`: normal consistency of each frame's root-space mesh
//!   ([`crate::loss::geometry::normal_consistency`]).

use glam::Vec3;
use rayon::prelude::*;
use serde::Serialize;

use super::model::{OutputGrads, Tape};
use super::render::{render, Look, Silhouette};
use crate::error::Result;
use crate::loss::geometry::{
    arap_edge_lengths, normal_consistency, point_mesh_backward, point_mesh_forward,
};
use crate::mesh::SurfaceAnchors;
use crate::render::CameraView;
use crate::skel::V3;

/// Eq. 12's terms, unweighted, averaged over frames.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LossTerms {
    pub silhouette: f64,
    pub colour: f64,
    pub shape: f64,
    pub joint: f64,
    pub arap: f64,
    pub normal: f64,
    /// The weighted total.
    pub total: f64,
}

/// The weights of Eq. 12 (from [`super::Config`]).
#[derive(Debug, Clone, Copy)]
pub struct Weights {
    pub silhouette: f32,
    pub colour: f32,
    pub shape: f32,
    pub lambda_reg: f32,
    pub joint: f32,
    pub arap: f32,
    pub normal: f32,
}

/// One frame's guidance: the mesh and its fixed surface samples.
#[derive(Debug, Clone)]
pub struct GuidanceFrame {
    pub positions: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    pub samples: SurfaceAnchors,
}

/// What the objective compares against.
pub struct Targets<'a> {
    pub view: &'a CameraView,
    pub look: &'a Look,
    /// Per frame linear RGB, 3 per pixel.
    pub rgb: &'a [Vec<f32>],
    /// Per frame mask, 1 per pixel.
    pub masks: &'a [Vec<f32>],
    /// Per frame guidance (`None`: `L_shape` off).
    pub guidance: Option<&'a [GuidanceFrame]>,
    /// Barycentric anchors on the static mesh (Eq. 10).
    pub anchors: &'a SurfaceAnchors,
    pub rest: &'a [V3<f32>],
    pub edges: &'a [[u32; 2]],
    pub face_pairs: &'a [[u32; 2]],
    /// The rest mesh's bounding-box diagonal.
    pub diagonal: f32,
}

fn to_vec3(v: &[V3<f32>]) -> Vec<Vec3> {
    v.iter().map(|p| Vec3::from_array(*p)).collect()
}

/// The objective's value, its terms and its gradient with respect to the
/// model's outputs.
pub fn evaluate(
    tape: &Tape<f32>,
    targets: &Targets<'_>,
    w: &Weights,
    silhouette: Silhouette,
) -> Result<(LossTerms, OutputGrads<f32>)> {
    let frames = tape.object.len();
    let per_frame = 1.0 / frames as f64;
    let pixels = (targets.view.width * targets.view.height) as f64;
    // L_recon, per frame in parallel.
    let recon: Vec<(f64, f64, Vec<V3<f32>>)> = (0..frames)
        .into_par_iter()
        .map(|l| {
            let r = render(
                targets.view,
                targets.look,
                &to_vec3(&tape.object[l]),
                silhouette,
            )?;
            let mask = &targets.masks[l];
            let rgb = &targets.rgb[l];
            let s_sil = (w.silhouette as f64 * per_frame / pixels) as f32;
            let s_col = (w.colour as f64 * per_frame / (3.0 * pixels)) as f32;
            let mut sil = 0f64;
            let d_sil: Vec<f32> = r
                .silhouette
                .iter()
                .zip(mask)
                .map(|(&a, &m)| {
                    let d = a - m;
                    sil += (d * d) as f64;
                    2.0 * s_sil * d
                })
                .collect();
            let mut col = 0f64;
            let d_col: Vec<f32> = r
                .colour
                .iter()
                .enumerate()
                .map(|(i, &c)| {
                    let d = c - mask[i / 3] * rgb[i];
                    col += (d * d) as f64;
                    2.0 * s_col * d
                })
                .collect();
            let colour_grad = (w.colour > 0.0).then_some(d_col.as_slice());
            let g = r.backward(targets.view, targets.look, Some(&d_sil), colour_grad)?;
            Ok((
                sil / pixels,
                col / (3.0 * pixels),
                g.into_iter().map(|v| v.to_array()).collect(),
            ))
        })
        .collect::<Result<_>>()?;
    let d2 = (targets.diagonal as f64).powi(2);
    // Root-space terms per frame: shape, ARAP, normal consistency.
    let local: Vec<(f64, f64, f64, Vec<V3<f32>>)> = (0..frames)
        .into_par_iter()
        .map(|l| {
            let r = &tape.root_space[l];
            let n = r.len();
            let mut grad = vec![[0f32; 3]; n];
            let mut add = |g: &[V3<f32>], s: f32| {
                for (a, b) in grad.iter_mut().zip(g) {
                    for k in 0..3 {
                        a[k] += s * b[k];
                    }
                }
            };
            let (arap, g_arap) = arap_edge_lengths(targets.rest, r, targets.edges)?;
            add(
                &g_arap,
                w.lambda_reg * w.arap / d2 as f32 * per_frame as f32,
            );
            let (nc, g_nc) = if targets.face_pairs.is_empty() {
                (0.0, vec![[0.0; 3]; n])
            } else {
                normal_consistency(r, &targets.look.triangles, targets.face_pairs)?
            };
            add(&g_nc, w.lambda_reg * w.normal * per_frame as f32);
            let mut shape = 0f64;
            if let Some(guidance) = targets.guidance {
                let g = &guidance[l];
                let points = targets.anchors.positions_real(r);
                let (value, m) =
                    point_mesh_forward(&points, &g.positions, &g.triangles, &g.samples)?;
                let scale = (w.shape as f64 * per_frame / d2) as f32;
                let (d_points, _) = point_mesh_backward(
                    &points,
                    &g.positions,
                    &g.triangles,
                    &g.samples,
                    &m,
                    scale,
                )?;
                let mut d_vertex = vec![[0f32; 3]; n];
                targets.anchors.backward_real(&d_points, &mut d_vertex)?;
                add(&d_vertex, 1.0);
                shape = value as f64 / d2;
            }
            Ok((shape, arap as f64 / d2, nc as f64, grad))
        })
        .collect::<Result<_>>()?;
    // L_joint over the whole clip.
    let bones = tape.joints.first().map_or(0, Vec::len);
    let mut d_joints = vec![vec![[0f32; 3]; bones]; frames];
    let mut joint = 0f64;
    if frames >= 3 && bones > 0 {
        let (value, g) = joint_acceleration(&tape.joints, targets.diagonal);
        joint = value;
        let s = w.lambda_reg * w.joint;
        for (dj, gl) in d_joints.iter_mut().zip(&g) {
            for (d, x) in dj.iter_mut().zip(gl) {
                *d = [s * x[0], s * x[1], s * x[2]];
            }
        }
    }
    let mut terms = LossTerms {
        joint,
        ..LossTerms::default()
    };
    let mut object = Vec::with_capacity(frames);
    for (s, c, g) in recon {
        terms.silhouette += s * per_frame;
        terms.colour += c * per_frame;
        object.push(g);
    }
    let mut root_space = Vec::with_capacity(frames);
    for (shape, arap, nc, g) in local {
        terms.shape += shape * per_frame;
        terms.arap += arap * per_frame;
        terms.normal += nc * per_frame;
        root_space.push(g);
    }
    terms.total = w.silhouette as f64 * terms.silhouette
        + w.colour as f64 * terms.colour
        + w.shape as f64 * terms.shape
        + w.lambda_reg as f64
            * (w.joint as f64 * terms.joint
                + w.arap as f64 * terms.arap
                + w.normal as f64 * terms.normal);
    Ok((
        terms,
        OutputGrads {
            object,
            root_space,
            joints: d_joints,
        },
    ))
}

/// `1/((F-2) J) sum_{l=1}^{F-2} sum_j |x_{l+1,j} - 2 x_{l,j} + x_{l-1,j}|^2 / diag^2`
/// and its gradient with respect to every `x_{l,j}`.
pub fn joint_acceleration(joints: &[Vec<V3<f32>>], diagonal: f32) -> (f64, Vec<Vec<V3<f32>>>) {
    let frames = joints.len();
    let bones = joints.first().map_or(0, Vec::len);
    let mut grad = vec![vec![[0f32; 3]; bones]; frames];
    if frames < 3 || bones == 0 {
        return (0.0, grad);
    }
    let count = ((frames - 2) * bones) as f64;
    let scale = 1.0 / (count * (diagonal as f64).powi(2));
    let mut value = 0f64;
    for l in 1..frames - 1 {
        for j in 0..bones {
            for k in 0..3 {
                let a = joints[l + 1][j][k] as f64 - 2.0 * joints[l][j][k] as f64
                    + joints[l - 1][j][k] as f64;
                value += a * a * scale;
                let g = (2.0 * a * scale) as f32;
                grad[l + 1][j][k] += g;
                grad[l][j][k] -= 2.0 * g;
                grad[l - 1][j][k] += g;
            }
        }
    }
    (value, grad)
}
