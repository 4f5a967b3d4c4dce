//! `camera.json` files (DESIGN.md section 3). The camera model and its
//! serde form live in [`crate::render::Camera`]; this module only moves it
//! to and from disk, validated both ways.

use std::path::Path;

use crate::error::{Error, Result};
use crate::render::Camera;

/// Reads and validates a `camera.json`. Errors name the file.
pub fn read_camera(path: &Path) -> Result<Camera> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    Camera::from_json(&text).map_err(|e| match e {
        Error::Format(m) => Error::Format(format!("{}: {m}", path.display())),
        Error::Input(m) => Error::Input(format!("{}: {m}", path.display())),
        other => other,
    })
}

/// Validates and writes a `camera.json` atomically.
pub fn write_camera(path: &Path, camera: &Camera) -> Result<()> {
    camera.view()?;
    super::write_json(path, camera)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_files_round_trip_and_bad_files_are_named() {
        let dir = std::env::temp_dir().join(format!("limber_cam_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cam = Camera::model_sheet(90.0, [0.0, 0.0, 1.0], 5.0, 2.5, [256, 256]);
        let path = dir.join("camera.json");
        write_camera(&path, &cam).unwrap();
        assert_eq!(read_camera(&path).unwrap(), cam);
        std::fs::write(&path, "{\"type\": \"PERSP\"").unwrap();
        let e = read_camera(&path).unwrap_err();
        assert!(
            matches!(&e, Error::Format(m) if m.contains("camera.json")),
            "{e}"
        );
        assert!(matches!(
            read_camera(&dir.join("missing.json")),
            Err(Error::Io(_))
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
