//! Cameras with Blender's conventions, and projection of points with their
//! Jacobians.
//!
//! A [`Camera`] is the serde form of `camera.json` (DESIGN.md section 3). It
//! is validated once into a [`CameraView`], which projects world points to
//! screen coordinates `(x_px, y_px, depth)`: `x_px` grows to the right from
//! the image's left edge, `y_px` grows downwards from its top edge (row 0 at
//! the top, pixel centres at `i + 0.5`), `depth` is the distance in front of
//! the camera along its viewing axis (its own -Z), in metres.
//!
//! The intrinsics follow Blender's `BKE_camera_params_compute_viewplane`:
//! the fitted sensor dimension (or `ortho_scale`) spans `resolution[0]`
//! pixels for a horizontal fit and `resolution[1]` for a vertical one; the
//! `AUTO` fit is horizontal when `width >= height`, and then (as in Blender)
//! uses `sensor_width_mm` for whichever image side is longer. Square pixels,
//! no lens shift.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::real::Real;

/// Blender's `Camera.type`, restricted to the two Limber renders.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CameraKind {
    /// Perspective (`PERSP`).
    #[serde(rename = "PERSP")]
    Perspective,
    /// Orthographic (`ORTHO`).
    #[serde(rename = "ORTHO")]
    Orthographic,
}

/// Blender's `Camera.sensor_fit`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum SensorFit {
    /// The sensor width spans the longer image side.
    #[default]
    #[serde(rename = "AUTO")]
    Auto,
    /// The sensor width spans the image width.
    #[serde(rename = "HORIZONTAL")]
    Horizontal,
    /// The sensor height spans the image height.
    #[serde(rename = "VERTICAL")]
    Vertical,
}

fn default_lens_mm() -> f64 {
    50.0
}
fn default_sensor_width_mm() -> f64 {
    36.0
}
fn default_sensor_height_mm() -> f64 {
    24.0
}
fn default_clip_start() -> f64 {
    0.1
}

/// A camera as it crosses files (`camera.json`), in Blender's own terms.
///
/// Fields beyond DESIGN.md's list are optional and take Blender's defaults:
/// `sensor_height_mm` (24, used only by a `VERTICAL` fit, as in Blender) and
/// `clip_start` (0.1 m: triangles with a corner nearer than this are not
/// rasterised).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    #[serde(rename = "type")]
    pub kind: CameraKind,
    #[serde(default = "default_lens_mm")]
    pub lens_mm: f64,
    #[serde(default = "default_sensor_width_mm")]
    pub sensor_width_mm: f64,
    #[serde(default = "default_sensor_height_mm")]
    pub sensor_height_mm: f64,
    #[serde(default)]
    pub sensor_fit: SensorFit,
    /// Width (or height, by the fit) of the view in metres; ORTHO only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ortho_scale: Option<f64>,
    /// Image size in pixels, `[width, height]`.
    pub resolution: [u32; 2],
    /// The camera object's `matrix_world`, rows first. Scale is removed
    /// (Blender normalises the camera matrix before building the view).
    pub world_from_camera: [[f64; 4]; 4],
    #[serde(default = "default_clip_start")]
    pub clip_start: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
}

impl Camera {
    /// Parses `camera.json` text and validates it.
    pub fn from_json(text: &str) -> Result<Self> {
        let cam: Camera = serde_json::from_str(text)
            .map_err(|e| Error::format(format!("camera.json is malformed: {e}")))?;
        cam.view()?;
        Ok(cam)
    }

    /// An orthographic model-sheet view (DESIGN.md section 3): the camera
    /// starts in front of the character, on -Y looking along +Y with image up
    /// = +Z, and is turned by `yaw_deg` about +Z (counter-clockwise seen from
    /// above) around `target`. Yaw 90 looks at the character's left side from
    /// +X, yaw 180 at its back. `distance` is how far the camera sits from
    /// `target`; `ortho_scale` is the view's width (or height if taller).
    pub fn model_sheet(
        yaw_deg: f64,
        target: [f64; 3],
        distance: f64,
        ortho_scale: f64,
        resolution: [u32; 2],
    ) -> Self {
        let (s, c) = yaw_deg.to_radians().sin_cos();
        // Camera axes in world for yaw 0: x = +X, y = +Z, z = -Y (looks +Y);
        // rotating about +Z by yaw maps (x, y, 0) to (c x - s y, s x + c y, 0).
        let x_axis = [c, s, 0.0];
        let y_axis = [0.0, 0.0, 1.0];
        let z_axis = [s, -c, 0.0];
        let eye = [
            target[0] + distance * s,
            target[1] - distance * c,
            target[2],
        ];
        let mut m = [[0.0; 4]; 4];
        for r in 0..3 {
            m[r] = [x_axis[r], y_axis[r], z_axis[r], eye[r]];
        }
        m[3] = [0.0, 0.0, 0.0, 1.0];
        Camera {
            kind: CameraKind::Orthographic,
            lens_mm: default_lens_mm(),
            sensor_width_mm: default_sensor_width_mm(),
            sensor_height_mm: default_sensor_height_mm(),
            sensor_fit: SensorFit::Auto,
            ortho_scale: Some(ortho_scale),
            resolution,
            world_from_camera: m,
            clip_start: default_clip_start().min(distance * 0.5),
            fps: None,
        }
    }

    /// Validates the camera and precomputes its view. Errors say which field
    /// is wrong and what a valid value looks like.
    pub fn view(&self) -> Result<CameraView> {
        let [w, h] = self.resolution;
        if w == 0 || h == 0 {
            return Err(Error::input(format!(
                "camera resolution is {w}x{h}; both sides must be at least 1 pixel"
            )));
        }
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::input(format!(
                    "camera {name} is {v}; it must be a positive number"
                )))
            }
        };
        let m = &self.world_from_camera;
        if m.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::input(
                "camera world_from_camera has a NaN or infinite entry",
            ));
        }
        if m[3] != [0.0, 0.0, 0.0, 1.0] {
            return Err(Error::input(format!(
                "camera world_from_camera's last row is {:?}; a rigid camera matrix ends in [0, 0, 0, 1] (rows first)",
                m[3]
            )));
        }
        // Blender normalises the camera matrix: drop per-axis scale.
        let mut axes = [[0.0f64; 3]; 3];
        for (c, axis) in axes.iter_mut().enumerate() {
            let col = [m[0][c], m[1][c], m[2][c]];
            let len = (col[0] * col[0] + col[1] * col[1] + col[2] * col[2]).sqrt();
            if len < 1e-12 {
                return Err(Error::input(format!(
                    "camera world_from_camera column {c} is zero; the camera matrix must be invertible"
                )));
            }
            *axis = [col[0] / len, col[1] / len, col[2] / len];
        }
        let det = dot(cross(axes[0], axes[1]), axes[2]);
        if (det - 1.0).abs() > 1e-3 || dot(axes[0], axes[1]).abs() > 1e-3 {
            return Err(Error::input(format!(
                "camera world_from_camera is not a rotation (det {det:.4} after removing scale); use the camera object's matrix_world"
            )));
        }
        positive("clip_start", self.clip_start)?;
        let (wf, hf) = (w as f64, h as f64);
        let horizontal = match self.sensor_fit {
            SensorFit::Auto => wf >= hf,
            SensorFit::Horizontal => true,
            SensorFit::Vertical => false,
        };
        let viewfac = if horizontal { wf } else { hf };
        let (perspective, px_per_unit) = match self.kind {
            CameraKind::Perspective => {
                positive("lens_mm", self.lens_mm)?;
                let sensor = if self.sensor_fit == SensorFit::Vertical {
                    positive("sensor_height_mm", self.sensor_height_mm)?;
                    self.sensor_height_mm
                } else {
                    positive("sensor_width_mm", self.sensor_width_mm)?;
                    self.sensor_width_mm
                };
                (true, self.lens_mm / sensor * viewfac)
            }
            CameraKind::Orthographic => {
                let scale = self.ortho_scale.ok_or_else(|| {
                    Error::input("camera type is ORTHO but ortho_scale is missing; give the view width in metres")
                })?;
                positive("ortho_scale", scale)?;
                (false, viewfac / scale)
            }
        };
        let eye = [m[0][3], m[1][3], m[2][3]];
        Ok(CameraView {
            width: w as usize,
            height: h as usize,
            perspective,
            px_per_unit,
            camera_from_world_rot: axes,
            eye,
            clip_start: self.clip_start,
        })
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// A validated camera ready to project: rotation rows are the camera's axes
/// in world space, so `p_in_camera = R (p_world - eye)`.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraView {
    pub width: usize,
    pub height: usize,
    pub perspective: bool,
    /// Focal length in pixels (perspective) or pixels per metre (ortho).
    pub px_per_unit: f64,
    /// Rows: camera x, y, z axes in world space.
    pub camera_from_world_rot: [[f64; 3]; 3],
    /// Camera position in world space.
    pub eye: [f64; 3],
    pub clip_start: f64,
}

/// Screen-space vertices plus the Jacobian of each with respect to its world
/// position, `jacobian[i][r][c] = d screen[i][r] / d p_world[i][c]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Projection<T> {
    pub screen: super::raster::ScreenVertices<T>,
    pub jacobian: Vec<[[T; 3]; 3]>,
}

impl CameraView {
    /// Projects one world point to `(x_px, y_px, depth)` in f64.
    ///
    /// Perspective: `x = w/2 + f x_c / d`, `y = h/2 - f y_c / d` with
    /// `d = -z_c`; orthographic: `x = w/2 + k x_c`, `y = h/2 - k y_c`, where
    /// `(x_c, y_c, z_c)` is the point in camera space and `f`, `k` are
    /// [`CameraView::px_per_unit`].
    pub fn project_point(&self, p_world: [f64; 3]) -> [f64; 3] {
        let (s, _) = self.project_one::<f64>(p_world);
        s
    }

    fn project_one<T: Real>(&self, p: [T; 3]) -> ([T; 3], [[T; 3]; 3]) {
        let r = self.camera_from_world_rot.map(|row| row.map(T::of));
        let d = [
            p[0] - T::of(self.eye[0]),
            p[1] - T::of(self.eye[1]),
            p[2] - T::of(self.eye[2]),
        ];
        let pc = [
            r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2],
            r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2],
            r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2],
        ];
        let half_w = T::of(self.width as f64 * 0.5);
        let half_h = T::of(self.height as f64 * 0.5);
        let k = T::of(self.px_per_unit);
        let depth = -pc[2];
        // Jacobian with respect to the camera-space point, rows x, y, depth.
        let (screen, j_cam) = if self.perspective {
            let inv = T::one() / depth;
            let x = half_w + k * pc[0] * inv;
            let y = half_h - k * pc[1] * inv;
            let jx = [k * inv, T::zero(), k * pc[0] * inv * inv];
            let jy = [T::zero(), -k * inv, -k * pc[1] * inv * inv];
            ([x, y, depth], [jx, jy, [T::zero(), T::zero(), -T::one()]])
        } else {
            let x = half_w + k * pc[0];
            let y = half_h - k * pc[1];
            (
                [x, y, depth],
                [
                    [k, T::zero(), T::zero()],
                    [T::zero(), -k, T::zero()],
                    [T::zero(), T::zero(), -T::one()],
                ],
            )
        };
        let mut j = [[T::zero(); 3]; 3];
        for (row, jc) in j.iter_mut().zip(&j_cam) {
            for (c, out) in row.iter_mut().enumerate() {
                *out = jc[0] * r[0][c] + jc[1] * r[1][c] + jc[2] * r[2][c];
            }
        }
        (screen, j)
    }

    /// Projects world points to screen vertices with their Jacobians.
    /// Errors on a non-finite point (naming it).
    pub fn project<T: Real>(&self, p_world: &[[T; 3]]) -> Result<Projection<T>> {
        if let Some(i) = p_world
            .iter()
            .position(|p| p.iter().any(|v| !v.is_finite()))
        {
            return Err(Error::input(format!(
                "point {i} to project has a NaN or infinite coordinate"
            )));
        }
        let (xyz, jacobian): (Vec<_>, Vec<_>) =
            p_world.iter().map(|&p| self.project_one(p)).unzip();
        Ok(Projection {
            screen: super::raster::ScreenVertices {
                width: self.width,
                height: self.height,
                perspective: self.perspective,
                near: T::of(self.clip_start),
                xyz,
            },
            jacobian,
        })
    }

    /// Backward of [`CameraView::project`]: maps the gradient with respect
    /// to screen vertices to the gradient with respect to world points,
    /// `d p_world[i] = J[i]^T d screen[i]`.
    pub fn project_backward<T: Real>(
        &self,
        proj: &Projection<T>,
        d_screen: &[[T; 3]],
    ) -> Result<Vec<[T; 3]>> {
        if d_screen.len() != proj.jacobian.len() {
            return Err(Error::input(format!(
                "screen gradient has {} vertices but the projection has {}",
                d_screen.len(),
                proj.jacobian.len()
            )));
        }
        Ok(proj
            .jacobian
            .iter()
            .zip(d_screen)
            .map(|(j, g)| {
                let mut out = [T::zero(); 3];
                for (c, o) in out.iter_mut().enumerate() {
                    *o = j[0][c] * g[0] + j[1][c] * g[1] + j[2][c] * g[2];
                }
                out
            })
            .collect())
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop, clippy::type_complexity)]
mod tests {
    use super::*;
    use limber_testkit::gradient::{max_relative_error, numeric_gradient};

    fn identity_cam(kind: CameraKind, fit: SensorFit, res: [u32; 2]) -> Camera {
        Camera {
            kind,
            lens_mm: 50.0,
            sensor_width_mm: 36.0,
            sensor_height_mm: 24.0,
            sensor_fit: fit,
            ortho_scale: Some(4.0),
            resolution: res,
            world_from_camera: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
            clip_start: 0.1,
            fps: None,
        }
    }

    fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() <= tol)
    }

    #[test]
    fn hand_computed_blender_pixels() {
        // Camera at the origin looking down -Z; point 10 m in front, 1 m
        // right, 0.5 m up.
        let p = [1.0, 0.5, -10.0];
        // 1920x1080, AUTO -> horizontal: f = 50/36*1920 = 2666.667 px;
        // x = 960 + f*0.1, y = 540 - f*0.05.
        let v = identity_cam(CameraKind::Perspective, SensorFit::Auto, [1920, 1080])
            .view()
            .unwrap();
        let f = 50.0 / 36.0 * 1920.0;
        assert!(close(
            v.project_point(p),
            [960.0 + f * 0.1, 540.0 - f * 0.05, 10.0],
            1e-9
        ));
        // Portrait 1080x1920, AUTO -> vertical fit, but Blender still uses
        // the sensor WIDTH for the longer (vertical) side: f = 50/36*1920.
        let v = identity_cam(CameraKind::Perspective, SensorFit::Auto, [1080, 1920])
            .view()
            .unwrap();
        assert!(close(
            v.project_point(p),
            [540.0 + f * 0.1, 960.0 - f * 0.05, 10.0],
            1e-9
        ));
        // Portrait with HORIZONTAL fit: sensor width spans 1080 px.
        let v = identity_cam(CameraKind::Perspective, SensorFit::Horizontal, [1080, 1920])
            .view()
            .unwrap();
        let f = 50.0 / 36.0 * 1080.0;
        assert!(close(
            v.project_point(p),
            [540.0 + f * 0.1, 960.0 - f * 0.05, 10.0],
            1e-9
        ));
        // VERTICAL fit uses the sensor HEIGHT (24 mm) over the image height.
        let v = identity_cam(CameraKind::Perspective, SensorFit::Vertical, [1920, 1080])
            .view()
            .unwrap();
        let f = 50.0 / 24.0 * 1080.0;
        assert!(close(
            v.project_point(p),
            [960.0 + f * 0.1, 540.0 - f * 0.05, 10.0],
            1e-9
        ));
        // ORTHO, ortho_scale 4 m over the longer side: 1920/4 = 480 px/m.
        let v = identity_cam(CameraKind::Orthographic, SensorFit::Auto, [1920, 1080])
            .view()
            .unwrap();
        assert!(close(
            v.project_point(p),
            [960.0 + 480.0, 540.0 - 240.0, 10.0],
            1e-9
        ));
        let v = identity_cam(CameraKind::Orthographic, SensorFit::Auto, [1080, 1920])
            .view()
            .unwrap();
        assert!(close(
            v.project_point(p),
            [540.0 + 480.0, 960.0 - 240.0, 10.0],
            1e-9
        ));
        let v = identity_cam(CameraKind::Orthographic, SensorFit::Vertical, [1920, 1080])
            .view()
            .unwrap();
        assert!(close(
            v.project_point(p),
            [960.0 + 270.0, 540.0 - 135.0, 10.0],
            1e-9
        ));
    }

    #[test]
    fn matches_bpy_world_to_camera_view() {
        // Reference pixels from Blender 5.0.1 (bpy): camera at (1, -6, 2),
        // rotation_euler (1.3, 0.1, 0.2), lens 35, sensor 36 x 20, ortho
        // scale 5; pixel = (ndc.x * w, (1 - ndc.y) * h), depth = ndc.z.
        // bpy computes in f32, hence the 2e-3 px tolerance.
        let m = [
            [
                0.9751703143119812,
                0.041133981198072433,
                0.2176024615764618,
                1.0,
            ],
            [
                0.19767680764198303,
                0.28127777576446533,
                -0.9390456080436707,
                -6.0,
            ],
            [
                -0.0998334214091301,
                0.9587444067001343,
                0.2661624848842621,
                2.0,
            ],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let pts = [[0.3, 0.2, 1.5], [-0.7, 1.1, 0.4], [1.2, -0.5, 2.5]];
        let cases: [(CameraKind, SensorFit, [u32; 2], [[f64; 3]; 3]); 6] = [
            (
                CameraKind::Perspective,
                SensorFit::Auto,
                [640, 480],
                [
                    [380.403213501, 114.102859497, 6.107484818],
                    [312.116909027, 207.22117424, 7.463006973],
                    [473.722229004, -13.799571991, 4.988148212],
                ],
            ),
            (
                CameraKind::Perspective,
                SensorFit::Auto,
                [480, 640],
                [
                    [300.403203964, 194.102859497, 6.107484818],
                    [232.116923332, 287.22114563, 7.463006973],
                    [393.722219467, 66.200447083, 4.988148212],
                ],
            ),
            (
                CameraKind::Perspective,
                SensorFit::Horizontal,
                [480, 640],
                [
                    [285.302410126, 225.577163696, 6.107484818],
                    [234.08768177, 295.415878296, 7.463006973],
                    [355.291671753, 129.650344849, 4.988148212],
                ],
            ),
            (
                CameraKind::Perspective,
                SensorFit::Vertical,
                [640, 480],
                [
                    [401.544342041, 70.038871765, 6.107484818],
                    [309.357833862, 195.748558044, 7.463006973],
                    [527.524986267, -102.629413605, 4.988148212],
                ],
            ),
            (
                CameraKind::Orthographic,
                SensorFit::Auto,
                [480, 640],
                [
                    [315.890407562, 161.823234558, 6.107484818],
                    [227.897515297, 269.676361084, 7.463006973],
                    [397.739496231, 59.5677948, 4.988148212],
                ],
            ),
            (
                CameraKind::Orthographic,
                SensorFit::Vertical,
                [640, 480],
                [
                    [376.917800903, 121.367425919, 6.107484818],
                    [310.923137665, 202.257270813, 7.463006973],
                    [438.304634094, 44.6758461, 4.988148212],
                ],
            ),
        ];
        for (kind, fit, res, expected) in cases {
            let cam = Camera {
                kind,
                lens_mm: 35.0,
                sensor_width_mm: 36.0,
                sensor_height_mm: 20.0,
                sensor_fit: fit,
                ortho_scale: Some(5.0),
                resolution: res,
                world_from_camera: m,
                clip_start: 0.1,
                fps: None,
            };
            let v = cam.view().unwrap();
            for (p, e) in pts.iter().zip(&expected) {
                let got = v.project_point(*p);
                assert!(
                    close(got, *e, 2e-3),
                    "{kind:?} {fit:?} {res:?}: {got:?} vs {e:?}"
                );
            }
        }
    }

    #[test]
    fn json_round_trip_and_validation() {
        let text = r#"{"type": "PERSP", "lens_mm": 35, "sensor_width_mm": 36, "sensor_fit": "AUTO",
            "resolution": [64, 48], "fps": 24,
            "world_from_camera": [[1,0,0,0],[0,1,0,0],[0,0,1,5],[0,0,0,1]]}"#;
        let cam = Camera::from_json(text).unwrap();
        assert_eq!(cam.kind, CameraKind::Perspective);
        assert_eq!(cam.fps, Some(24.0));
        let again = Camera::from_json(&serde_json::to_string(&cam).unwrap()).unwrap();
        assert_eq!(cam, again);
        let bad = text.replace("[64, 48]", "[0, 48]");
        assert!(Camera::from_json(&bad)
            .unwrap_err()
            .to_string()
            .contains("resolution"));
        let ortho = text.replace("PERSP", "ORTHO");
        assert!(Camera::from_json(&ortho)
            .unwrap_err()
            .to_string()
            .contains("ortho_scale"));
        let skew = text.replace("[1,0,0,0],[0,1,0,0]", "[1,1,0,0],[0,1,0,0]");
        assert!(Camera::from_json(&skew).is_err());
    }

    #[test]
    fn model_sheet_yaw_conventions() {
        // Yaw 0: camera on -Y looking +Y, image up = +Z, character's left
        // (+X) on the image's right.
        let v = Camera::model_sheet(0.0, [0.0, 0.0, 1.0], 5.0, 2.0, [100, 100])
            .view()
            .unwrap();
        assert!(close(v.eye, [0.0, -5.0, 1.0], 1e-12));
        assert!(close(
            v.project_point([0.0, 0.0, 1.0]),
            [50.0, 50.0, 5.0],
            1e-9
        ));
        let s = v.project_point([0.5, 0.0, 1.5]);
        assert!(close(s, [75.0, 25.0, 5.0], 1e-9), "{s:?}");
        // Yaw 90: from +X looking at the left side; +Y (character's back)
        // appears on the image's right, depth shrinks towards +X.
        let v = Camera::model_sheet(90.0, [0.0, 0.0, 1.0], 5.0, 2.0, [100, 100])
            .view()
            .unwrap();
        assert!(close(v.eye, [5.0, 0.0, 1.0], 1e-12));
        let s = v.project_point([1.0, 0.5, 1.0]);
        assert!(close(s, [75.0, 50.0, 4.0], 1e-9), "{s:?}");
        // Yaw 180: from +Y, the character's left (+X) is on the image's left.
        let v = Camera::model_sheet(180.0, [0.0, 0.0, 1.0], 5.0, 2.0, [100, 100])
            .view()
            .unwrap();
        let s = v.project_point([0.5, 0.0, 1.0]);
        assert!(close(s, [25.0, 50.0, 5.0], 1e-9), "{s:?}");
    }

    #[test]
    fn projection_jacobian_matches_central_differences() {
        let m = [
            [0.8, -0.6, 0.0, 0.3],
            [0.0, 0.0, -1.0, -4.0],
            [0.6, 0.8, 0.0, 1.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        for kind in [CameraKind::Perspective, CameraKind::Orthographic] {
            let mut cam = identity_cam(kind, SensorFit::Auto, [64, 48]);
            cam.world_from_camera = m;
            let v = cam.view().unwrap();
            let p = [0.2, 0.7, -0.3];
            let proj = v.project::<f64>(&[p]).unwrap();
            for r in 0..3 {
                let analytic = proj.jacobian[0][r].to_vec();
                let numeric =
                    numeric_gradient(&mut |x| v.project_point([x[0], x[1], x[2]])[r], &p, 1e-6);
                assert!(
                    max_relative_error(&analytic, &numeric) < 1e-7,
                    "{kind:?} row {r}"
                );
            }
            let back = v.project_backward(&proj, &[[1.0, 2.0, 3.0]]).unwrap();
            let numeric = numeric_gradient(
                &mut |x| {
                    let s = v.project_point([x[0], x[1], x[2]]);
                    s[0] + 2.0 * s[1] + 3.0 * s[2]
                },
                &p,
                1e-6,
            );
            assert!(max_relative_error(&back[0], &numeric) < 1e-7);
        }
    }
}
