//! The video-diffusion score source (issue source (c)): the SDS path of RfM
//! Eq. 1 and supplement Eq. S2 through a [`ScoreProvider`].
//!
//! Each step renders the motion's frames (supplement G: 20 frames at
//! 256x256) from `views_per_step` cameras (G: three) placed on a sphere
//! around the character: azimuth uniform in [0, 360) degrees, elevation
//! uniform in [-20, 5] degrees, 45 degrees field of view, distance uniform
//! in [3, 4] normalised units, each camera fixed for the whole clip ("each
//! camera remains fixed relative to the character throughout the video").
//! Frames are the Eq. S1 normal-grey render over a checkerboard ground with
//! a dark sky (Sec. 4.2, after Li et al. 2025). Per camera the provider gets
//! the clip, the prompt, the negative prompt (G), a diffusion time `t`
//! uniform in [0.02, 0.98] (G: "the middle 96% of the noise schedule") and
//! the guidance scale (G: 100), and returns d loss / d frames, i.e. Eq. 1's
//! `w(t) (z - z_hat)` with Eq. S2's `z_hat` pulled back through its encoder.
//! The pipeline never differentiates through the provider: the returned
//! gradient is scaled by `w_sds / views` and back-propagated through the
//! renderer into the rig ([`super::render_view::ViewRender::backward`]).
//!
//! SDS has no loss value of its own; the value logged is the surrogate
//! `w_sds / views * sum <g, x>` whose gradient (with `g` held fixed) is the
//! SDS gradient.
//!
//! Simplifications, documented: the ground is a background image only (a
//! ray-plane test per pixel at the rest mesh's lowest height), it never
//! occludes the mesh and casts no shadow; the sky is a constant dark grey.

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::model::{ImageTerm, PosedSamples};
use super::render_view::{render_frames, CameraSpace, MeshLook, SilhouetteMode, ViewRender};
use crate::error::{Error, Result};
use crate::image::Image;
use crate::provider::ScoreProvider;
use crate::render::{Camera, CameraKind, CameraView, SensorFit};
use crate::skel::V3;

/// Grey of the dark sky.
pub const SKY_GREY: f32 = 0.05;
/// Greys of the two checker squares.
pub const CHECKER_GREYS: [f32; 2] = [0.25, 0.55];
/// Side of a checker square, normalised units (the character spans 2).
pub const CHECKER_SIZE: f64 = 0.5;

/// Where SDS cameras are placed (supplement G).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraRig {
    pub views: usize,
    pub resolution: u32,
    pub fov_deg: f64,
    pub elevation_deg: [f64; 2],
    pub distance: [f64; 2],
}

/// A perspective camera at `(azimuth, elevation, distance)` around the
/// normalised origin, looking at it with image up towards +Z. Azimuth 0 is
/// in front of the character (on -Y, DESIGN.md section 3), growing
/// counter-clockwise seen from above.
pub fn orbit_camera(
    azimuth_deg: f64,
    elevation_deg: f64,
    distance: f64,
    fov_deg: f64,
    resolution: u32,
) -> Camera {
    let (sa, ca) = azimuth_deg.to_radians().sin_cos();
    let (se, ce) = elevation_deg.to_radians().sin_cos();
    let eye = [distance * ce * sa, -distance * ce * ca, distance * se];
    // Camera -Z looks at the origin: its +Z axis points at the eye.
    let z = eye.map(|v| v / distance);
    let x = {
        // cross(world Z, z), normalised (z is never vertical here: |el| < 90).
        let c = [-z[1], z[0], 0.0];
        let n = (c[0] * c[0] + c[1] * c[1]).sqrt().max(1e-12);
        [c[0] / n, c[1] / n, 0.0]
    };
    let y = [
        z[1] * x[2] - z[2] * x[1],
        z[2] * x[0] - z[0] * x[2],
        z[0] * x[1] - z[1] * x[0],
    ];
    let mut m = [[0.0; 4]; 4];
    for r in 0..3 {
        m[r] = [x[r], y[r], z[r], eye[r]];
    }
    m[3] = [0.0, 0.0, 0.0, 1.0];
    let sensor = 36.0;
    Camera {
        kind: CameraKind::Perspective,
        lens_mm: sensor * 0.5 / (fov_deg.to_radians() * 0.5).tan(),
        sensor_width_mm: sensor,
        sensor_height_mm: sensor,
        sensor_fit: SensorFit::Auto,
        ortho_scale: None,
        resolution: [resolution, resolution],
        world_from_camera: m,
        clip_start: 0.1,
        fps: None,
    }
}

/// The cameras of one step drawn from `seed` (same seed, same cameras).
pub fn draw_cameras(rig: &CameraRig, seed: u64) -> Vec<Camera> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..rig.views)
        .map(|_| {
            let az = rng.random_range(0.0..360.0);
            let el = rng.random_range(rig.elevation_deg[0]..=rig.elevation_deg[1]);
            let d = rng.random_range(rig.distance[0]..=rig.distance[1]);
            orbit_camera(az, el, d, rig.fov_deg, rig.resolution)
        })
        .collect()
}

/// The background of a view in normalised units: the checkerboard ground
/// plane `z = ground_z` where a pixel's ray meets it in front of the
/// camera, the dark sky elsewhere.
pub fn background(view: &CameraView, ground_z: f32) -> Vec<f32> {
    let (w, h) = (view.width, view.height);
    let r = view.camera_from_world_rot;
    let k = view.px_per_unit;
    let mut out = vec![SKY_GREY; w * h];
    for iy in 0..h {
        for ix in 0..w {
            // Camera-space ray through the pixel centre (perspective).
            let xc = (ix as f64 + 0.5 - w as f64 * 0.5) / k;
            let yc = -(iy as f64 + 0.5 - h as f64 * 0.5) / k;
            let dc = [xc, yc, -1.0];
            let dir: [f64; 3] =
                std::array::from_fn(|i| r[0][i] * dc[0] + r[1][i] * dc[1] + r[2][i] * dc[2]);
            if dir[2].abs() < 1e-9 {
                continue;
            }
            let t = (ground_z as f64 - view.eye[2]) / dir[2];
            if t <= 0.0 {
                continue;
            }
            let gx = view.eye[0] + t * dir[0];
            let gy = view.eye[1] + t * dir[1];
            let cell = (gx / CHECKER_SIZE).floor() as i64 + (gy / CHECKER_SIZE).floor() as i64;
            out[iy * w + ix] = CHECKER_GREYS[cell.rem_euclid(2) as usize];
        }
    }
    out
}

/// Renders one SDS clip: the frames (normalised units) through `view` over
/// the checkerboard-and-sky background, antialiased.
pub fn render_clip(
    view: &CameraView,
    frames: &[&[V3<f32>]],
    look: &MeshLook,
    ground_z: f32,
) -> Result<Vec<ViewRender>> {
    let bg = background(view, ground_z);
    render_frames(
        view,
        CameraSpace::Normalised,
        frames,
        look,
        Some(&bg),
        SilhouetteMode::Antialiased,
    )
}

/// The frames a provider sees: the renders' grey as RGB, alpha 1.
pub fn clip_images(renders: &[ViewRender]) -> Result<Vec<Image>> {
    renders
        .iter()
        .map(|r| {
            Image::new(
                r.width,
                r.height,
                r.grey.iter().map(|&g| [g, g, g, 1.0]).collect(),
            )
        })
        .collect()
}

/// Seed of a score motion's fixed cameras (`sds_resample_cameras` off).
pub fn motion_camera_seed(config_seed: u64, motion_index: usize) -> u64 {
    config_seed ^ (motion_index as u64).wrapping_mul(0x9E37_79B9)
}

/// The cameras of the motion starting at model sample `first` for `seed`
/// (motions sharing a step seed still get different views).
pub fn motion_cameras(rig: &CameraRig, seed: u64, first: usize) -> Vec<Camera> {
    draw_cameras(rig, seed ^ 0xCA3E_7A00 ^ first as u64)
}

/// One score motion inside the model.
pub struct ScoreTerm<'a> {
    pub first: usize,
    pub frames: usize,
    pub look: &'a MeshLook,
    pub provider: Arc<dyn ScoreProvider>,
    pub prompt: String,
    pub negative_prompt: String,
    pub guidance: f32,
    pub t_range: [f32; 2],
    pub rig: CameraRig,
    /// Draw new cameras every step (the paper); otherwise the cameras of
    /// `camera_seed` are used at every step.
    pub resample_cameras: bool,
    pub camera_seed: u64,
    pub ground_z: f32,
    pub w_sds: f32,
}

impl ScoreTerm<'_> {
    /// The cameras drawn from `seed` for this motion.
    pub fn cameras_for(&self, seed: u64) -> Vec<Camera> {
        motion_cameras(&self.rig, seed, self.first)
    }

    /// The cameras and diffusion times of a step.
    pub fn step_draws(&self, step_seed: u64) -> (Vec<Camera>, Vec<f32>) {
        let cam_seed = if self.resample_cameras {
            step_seed
        } else {
            self.camera_seed
        };
        let cams = self.cameras_for(cam_seed);
        let mut rng = ChaCha8Rng::seed_from_u64(step_seed ^ 0x7133_0000 ^ self.first as u64);
        let ts = (0..cams.len())
            .map(|_| rng.random_range(self.t_range[0]..=self.t_range[1]))
            .collect();
        (cams, ts)
    }
}

impl ImageTerm for ScoreTerm<'_> {
    fn value_and_grad(
        &self,
        posed: &PosedSamples<'_>,
        step_seed: u64,
        _soft: bool,
    ) -> Result<(f64, Vec<(usize, Vec<V3<f32>>)>)> {
        let (cams, ts) = self.step_draws(step_seed);
        let frames: Vec<&[V3<f32>]> = (0..self.frames)
            .map(|f| posed.sample(self.first + f))
            .collect::<Result<_>>()?;
        let nv = posed.vertices;
        let mut grads = vec![vec![[0.0f32; 3]; nv]; self.frames];
        let mut value = 0.0f64;
        let scale = self.w_sds / cams.len().max(1) as f32;
        for (cam, &t) in cams.iter().zip(&ts) {
            let view = cam.view()?;
            let renders = render_clip(&view, &frames, self.look, self.ground_z)?;
            let images = clip_images(&renders)?;
            let d_frames = self.provider.score(
                &images,
                &self.prompt,
                &self.negative_prompt,
                t,
                self.guidance,
            )?;
            let px = view.width * view.height;
            let expected = self.frames * px * 3;
            if d_frames.len() != expected {
                return Err(Error::Provider(format!(
                    "score provider {:?} returned {} values; expected {} ({} frames x {}x{} pixels x 3 channels)",
                    self.provider.name(),
                    d_frames.len(),
                    expected,
                    self.frames,
                    view.width,
                    view.height
                )));
            }
            if let Some(i) = d_frames.iter().position(|v| !v.is_finite()) {
                return Err(Error::Provider(format!(
                    "score provider {:?} returned a non-finite gradient at value {i} (frame {})",
                    self.provider.name(),
                    i / (px * 3)
                )));
            }
            for (f, r) in renders.iter().enumerate() {
                // Frames are grey (R = G = B), so d grey = sum of the channels.
                let chunk = &d_frames[f * px * 3..(f + 1) * px * 3];
                let d_grey: Vec<f32> = chunk
                    .chunks(3)
                    .map(|c| scale * (c[0] + c[1] + c[2]))
                    .collect();
                value += d_grey
                    .iter()
                    .zip(&r.grey)
                    .map(|(&g, &x)| (g * x) as f64)
                    .sum::<f64>();
                let g = r.backward(&view, self.look, None, Some(&d_grey))?;
                for (acc, gi) in grads[f].iter_mut().zip(g) {
                    for c in 0..3 {
                        acc[c] += gi[c];
                    }
                }
            }
        }
        Ok((
            value,
            grads
                .into_iter()
                .enumerate()
                .map(|(f, g)| (self.first + f, g))
                .collect(),
        ))
    }
}
