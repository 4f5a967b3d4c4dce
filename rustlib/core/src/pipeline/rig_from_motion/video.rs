//! The video source (issue source (b)): an image sequence with masks from
//! one fixed camera, fitted by a silhouette term and an Eq. S1 normal-grey
//! shading term on renders of the posed mesh.
//!
//! Per rendered frame `f` with target mask `M` and render silhouette `S`:
//!
//! ```text
//! L_sil   = mean_p (S_p - M_p)^2
//! L_shade = mean_p M_p (G_p - g_p)^2        (only when the video has grey)
//! L_video = w_sil L_sil + w_shade L_shade,   averaged over the step's frames
//! ```
//!
//! `G` is the render's Eq. S1 grey, `g` the frame's grey in display
//! (sRGB-encoded) values. The shading term only makes sense when the frames
//! are normal-grey renders themselves (e.g. from this renderer or Blender's
//! viewport with the same shading); for footage of real objects give masks
//! only and the term is skipped. `S` is the soft silhouette for the first
//! part of warm-up (wide basin while the fit is far off) and the
//! antialiased coverage after, whose gradient lives on the exact
//! silhouette edge.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::dense::NormalisedFrame;
use super::model::{ImageTerm, PosedSamples};
use super::render_view::{render, render_frames, CameraSpace, MeshLook, SilhouetteMode};
use crate::error::{Error, Result};
use crate::render::CameraView;
use crate::skel::V3;

/// One video motion inside the model.
pub struct VideoTerm<'a> {
    /// First model sample of the motion and its frame count.
    pub first: usize,
    pub view: CameraView,
    /// The camera's world relative to the normalised units.
    pub space: CameraSpace,
    pub look: &'a MeshLook,
    /// Per frame, `width * height` mask values in [0, 1].
    pub masks: &'a [Vec<f32>],
    /// Per frame grey in [0, 1] (display values), when the video has it.
    pub grey: Option<&'a [Vec<f32>]>,
    pub w_silhouette: f32,
    pub w_shading: f32,
    pub soft_sigma: f32,
    /// Frames rendered per step (0: all).
    pub frames_per_step: usize,
}

impl VideoTerm<'_> {
    /// The frames rendered this step: all, or a sorted seeded subset.
    fn frames_for(&self, seed: u64) -> Vec<usize> {
        let n = self.masks.len();
        if self.frames_per_step == 0 || self.frames_per_step >= n {
            return (0..n).collect();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut ids: Vec<usize> = (0..n).collect();
        for i in 0..self.frames_per_step {
            let j = rng.random_range(i..n);
            ids.swap(i, j);
        }
        ids.truncate(self.frames_per_step);
        ids.sort_unstable();
        ids
    }
}

impl ImageTerm for VideoTerm<'_> {
    fn value_and_grad(
        &self,
        posed: &PosedSamples<'_>,
        step_seed: u64,
        soft: bool,
    ) -> Result<(f64, Vec<(usize, Vec<V3<f32>>)>)> {
        let frames = self.frames_for(step_seed ^ self.first as u64);
        let mode = if soft {
            SilhouetteMode::Soft(self.soft_sigma)
        } else {
            SilhouetteMode::Antialiased
        };
        let space = self.space;
        let pixels = (self.view.width * self.view.height) as f64;
        let per_frame = 1.0 / frames.len().max(1) as f64;
        let results: Vec<(f64, (usize, Vec<V3<f32>>))> = frames
            .par_iter()
            .map(|&f| {
                let s = self.first + f;
                let r = render(&self.view, space, posed.sample(s)?, self.look, None, mode)?;
                let mask = &self.masks[f];
                let scale = (per_frame / pixels) as f32;
                let mut value = 0.0f64;
                let d_sil: Vec<f32> = r
                    .silhouette
                    .iter()
                    .zip(mask)
                    .map(|(&a, &m)| {
                        let d = a - m;
                        value += self.w_silhouette as f64 * (d * d) as f64;
                        2.0 * self.w_silhouette * scale * d
                    })
                    .collect();
                let d_grey = match self.grey {
                    Some(grey) if self.w_shading > 0.0 => Some(
                        r.grey
                            .iter()
                            .zip(&grey[f])
                            .zip(mask)
                            .map(|((&a, &g), &m)| {
                                let d = a - g;
                                value += (self.w_shading * m * d * d) as f64;
                                2.0 * self.w_shading * scale * m * d
                            })
                            .collect::<Vec<f32>>(),
                    ),
                    _ => None,
                };
                let g = r.backward(&self.view, self.look, Some(&d_sil), d_grey.as_deref())?;
                Ok((value / pixels * per_frame, (s, g)))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut total = 0.0;
        let mut grads = Vec::with_capacity(results.len());
        for (v, g) in results {
            total += v;
            grads.push(g);
        }
        Ok((total, grads))
    }
}

/// Intersection over union of a render's silhouette (> 0.5) and a mask
/// (> 0.5).
pub fn iou(silhouette: &[f32], mask: &[f32]) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&a, &m) in silhouette.iter().zip(mask) {
        let (a, m) = (a > 0.5, m > 0.5);
        inter += (a && m) as usize;
        union += (a || m) as usize;
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// Mean IoU over a video's frames of the posed samples `posed[f]`.
pub fn mean_iou(
    view: &CameraView,
    space: CameraSpace,
    look: &MeshLook,
    posed: &[&[V3<f32>]],
    masks: &[Vec<f32>],
) -> Result<f64> {
    let renders = render_frames(view, space, posed, look, None, SilhouetteMode::Antialiased)?;
    let n = renders.len().max(1) as f64;
    Ok(renders
        .iter()
        .zip(masks)
        .map(|(r, m)| iou(&r.silhouette, m))
        .sum::<f64>()
        / n)
}

/// Centroid (pixels) and area (pixels) of a coverage image.
fn moments(values: &[f32], width: usize) -> Option<([f64; 2], f64)> {
    let (mut a, mut sx, mut sy) = (0.0f64, 0.0f64, 0.0f64);
    for (p, &v) in values.iter().enumerate() {
        if v > 0.5 {
            a += 1.0;
            sx += (p % width) as f64 + 0.5;
            sy += (p / width) as f64 + 0.5;
        }
    }
    (a > 0.0).then(|| ([sx / a, sy / a], a))
}

/// The root translation (normalised units) that places the rest mesh over
/// the first frame's mask: its rendered silhouette's centroid is moved onto
/// the mask's centroid, and (perspective cameras) its depth along the view
/// ray is scaled by `sqrt(area_render / area_mask)` so the apparent size
/// matches. The mesh keeps its own size (object units are world units);
/// an orthographic camera's apparent size does not change with depth, so
/// only the image-plane position is fitted there. Three fixed-point rounds,
/// since a silhouette's centroid is not the projection of one point.
pub fn fit_root_translation(
    view: &CameraView,
    frame: NormalisedFrame,
    world_from_object: glam::Mat4,
    look: &MeshLook,
    rest: &[V3<f32>],
    mask: &[f32],
) -> Result<[f32; 3]> {
    let (target_c, target_a) = moments(mask, view.width).ok_or_else(|| {
        Error::input("the first video frame's mask is empty; the character must be visible")
    })?;
    let rot = view.camera_from_world_rot;
    let mut t_norm = [0.0f32; 3];
    for _ in 0..3 {
        let posed: Vec<V3<f32>> = rest
            .iter()
            .map(|p| [p[0] + t_norm[0], p[1] + t_norm[1], p[2] + t_norm[2]])
            .collect();
        let r = render(
            view,
            CameraSpace::Object {
                frame,
                world_from_object,
            },
            &posed,
            look,
            None,
            SilhouetteMode::Antialiased,
        )?;
        let Some((c, a)) = moments(&r.silhouette, view.width) else {
            return Err(Error::input(
                "the rest mesh is outside the video camera's view; check camera.json against the mesh's placement",
            ));
        };
        // The mesh centre (normalised origin + t) in camera space.
        let centre =
            world_from_object.transform_point3(frame.from_norm(glam::Vec3::from_array(t_norm)));
        let d = [
            centre.x as f64 - view.eye[0],
            centre.y as f64 - view.eye[1],
            centre.z as f64 - view.eye[2],
        ];
        let pc: [f64; 3] =
            std::array::from_fn(|i| rot[i][0] * d[0] + rot[i][1] * d[1] + rot[i][2] * d[2]);
        let k = view.px_per_unit;
        let new_pc = if view.perspective {
            let depth = -pc[2];
            let new_depth = depth * (a / target_a).sqrt();
            // Shift the centre by the centroid offset, at the new depth.
            let sx = (pc[0] / depth * k + (target_c[0] - c[0])) / k;
            let sy = (pc[1] / depth * k - (target_c[1] - c[1])) / k;
            [sx * new_depth, sy * new_depth, -new_depth]
        } else {
            [
                pc[0] + (target_c[0] - c[0]) / k,
                pc[1] - (target_c[1] - c[1]) / k,
                pc[2],
            ]
        };
        // Back to world: p = eye + R^T pc.
        let world: [f64; 3] = std::array::from_fn(|i| {
            view.eye[i] + rot[0][i] * new_pc[0] + rot[1][i] * new_pc[1] + rot[2][i] * new_pc[2]
        });
        let object = world_from_object
            .inverse()
            .transform_point3(glam::Vec3::new(
                world[0] as f32,
                world[1] as f32,
                world[2] as f32,
            ));
        let n = frame.to_norm(object);
        t_norm = [n.x, n.y, n.z];
        if !t_norm.iter().all(|v| v.is_finite()) {
            return Err(Error::numerical(
                "the first-frame placement fit produced a non-finite translation",
            ));
        }
    }
    Ok(t_norm)
}
