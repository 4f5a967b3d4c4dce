//! `camera.json`: a camera crossing files in Blender's own terms
//! (DESIGN.md section 3). The render module owns the camera model; this is
//! the plain file form, validated on read and write.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Blender camera type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CameraType {
    #[serde(rename = "PERSP")]
    Perspective,
    #[serde(rename = "ORTHO")]
    Orthographic,
}

/// Blender's `sensor_fit`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum SensorFit {
    #[default]
    #[serde(rename = "AUTO")]
    Auto,
    #[serde(rename = "HORIZONTAL")]
    Horizontal,
    #[serde(rename = "VERTICAL")]
    Vertical,
}

/// The contents of `camera.json`. `world_from_camera` is the camera object's
/// `matrix_world`, rows first, in Blender's Z-up world; the camera looks down
/// its own -Z with +Y up. Pixel centres sit at i + 0.5; image row 0 is the top.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraFile {
    #[serde(rename = "type")]
    pub camera_type: CameraType,
    #[serde(default = "default_lens")]
    pub lens_mm: f64,
    #[serde(default = "default_sensor")]
    pub sensor_width_mm: f64,
    #[serde(default)]
    pub sensor_fit: SensorFit,
    /// Width of the view in metres; required for ORTHO.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ortho_scale: Option<f64>,
    /// Image size in pixels, [width, height].
    pub resolution: [u32; 2],
    pub world_from_camera: [[f64; 4]; 4],
    /// Frame rate of a video; frame k is time k / fps.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
}

fn default_lens() -> f64 {
    50.0
}

fn default_sensor() -> f64 {
    36.0
}

impl CameraFile {
    /// Checks the values make a usable camera; [`Error::Input`] otherwise.
    pub fn validate(&self) -> Result<()> {
        if self.resolution[0] == 0 || self.resolution[1] == 0 {
            return Err(Error::input(format!(
                "camera resolution {:?} has a zero side",
                self.resolution
            )));
        }
        if !(self.lens_mm.is_finite()
            && self.lens_mm > 0.0
            && self.sensor_width_mm.is_finite()
            && self.sensor_width_mm > 0.0)
        {
            return Err(Error::input(
                "camera lens_mm and sensor_width_mm must be positive numbers",
            ));
        }
        if self.camera_type == CameraType::Orthographic {
            match self.ortho_scale {
                Some(s) if s.is_finite() && s > 0.0 => {}
                _ => {
                    return Err(Error::input(
                        "an ORTHO camera needs a positive ortho_scale (view width in metres)",
                    ))
                }
            }
        }
        if let Some(fps) = self.fps {
            if !(fps.is_finite() && fps > 0.0) {
                return Err(Error::input(format!("camera fps {fps} must be positive")));
            }
        }
        let m = &self.world_from_camera;
        if m.iter().flatten().any(|x| !x.is_finite()) {
            return Err(Error::input(
                "camera world_from_camera holds NaN or infinite values",
            ));
        }
        if m[3] != [0.0, 0.0, 0.0, 1.0] {
            return Err(Error::input(format!(
                "camera world_from_camera's last row is {:?}; it must be [0, 0, 0, 1] (rows first)",
                m[3]
            )));
        }
        Ok(())
    }
}

/// Reads and validates a `camera.json`. Io / Format / Input errors name the file.
pub fn read_camera(path: &Path) -> Result<CameraFile> {
    let cam: CameraFile = super::read_json(path)?;
    cam.validate()
        .map_err(|e| Error::input(format!("{}: {e}", path.display())))?;
    Ok(cam)
}

/// Validates and writes a `camera.json` atomically.
pub fn write_camera(path: &Path, camera: &CameraFile) -> Result<()> {
    camera.validate()?;
    super::write_json(path, camera)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> CameraFile {
        CameraFile {
            camera_type: CameraType::Orthographic,
            lens_mm: 50.0,
            sensor_width_mm: 36.0,
            sensor_fit: SensorFit::Auto,
            ortho_scale: Some(2.5),
            resolution: [512, 256],
            world_from_camera: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 0.0, -1.0, -5.0],
                [0.0, 1.0, 0.0, 1.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
            fps: Some(24.0),
        }
    }

    #[test]
    fn camera_json_round_trips_with_blender_names() {
        let dir = std::env::temp_dir().join(format!("limber-cam-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("camera.json");
        write_camera(&path, &cam()).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.contains("\"type\": \"ORTHO\"") && text.contains("\"sensor_fit\": \"AUTO\""),
            "{text}"
        );
        assert_eq!(read_camera(&path).unwrap(), cam());
        std::fs::write(
            &path,
            r#"{"type": "PERSP", "resolution": [640, 480],
            "world_from_camera": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#,
        )
        .unwrap();
        let p = read_camera(&path).unwrap();
        assert_eq!(
            (p.lens_mm, p.sensor_width_mm, p.ortho_scale),
            (50.0, 36.0, None)
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bad_cameras_are_rejected() {
        let mut c = cam();
        c.ortho_scale = None;
        assert!(matches!(c.validate(), Err(Error::Input(m)) if m.contains("ortho_scale")));
        let mut c = cam();
        c.resolution = [0, 10];
        assert!(c.validate().is_err());
        let mut c = cam();
        c.world_from_camera[3] = [0.0, 0.0, 1.0, 1.0];
        assert!(matches!(c.validate(), Err(Error::Input(m)) if m.contains("last row")));
    }
}
