//! File formats: glTF read/write (the only place Y-up meets Z-up), image
//! sequences, cameras and JSON reports.
//!
//! Every writer here is atomic: bytes go to a temporary file in the target's
//! directory, are flushed to disk, then renamed over the target, so a crash or
//! a full disk never leaves a partial file where a good one was expected.

mod accessor;
pub mod camera;
pub mod gltf;
mod gltf_read;
#[cfg(test)]
mod gltf_tests;
mod gltf_write;
pub mod images;
pub mod scene;

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::error::{Error, Result};

/// Distinguishes temporary files of concurrent writers in one process.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes `bytes` to `path` atomically.
///
/// Contract: on `Ok`, `path` holds exactly `bytes`; on `Err` (an
/// [`Error::Io`] naming the path), `path` is untouched and no temporary file
/// is left behind. The parent directory must exist.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let file_name = path.file_name().ok_or_else(|| {
        Error::Io(format!(
            "{}: not a file path (no file name)",
            path.display()
        ))
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !dir.is_dir() {
        return Err(Error::io(
            path,
            "the directory does not exist; create it first",
        ));
    }
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        file_name.to_string_lossy(),
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| -> std::io::Result<()> {
        let mut file = fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        drop(file);
        fs::rename(&tmp, path)
    })();
    match result {
        Ok(()) => Ok(()),
        Err(e) => {
            // Best effort: the temporary file must not outlive a failed write.
            let _ = fs::remove_file(&tmp);
            Err(Error::io(path, e))
        }
    }
}

/// Serialises `value` as pretty JSON and writes it atomically (see
/// [`write_atomic`]). Used for reports, manifests and `camera.json`.
pub fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value)
        .map_err(|e| Error::input(format!("cannot serialise {} as JSON: {e}", path.display())))?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// Reads a JSON file into a serde type. A missing or unreadable file is an
/// [`Error::Io`]; malformed JSON or a shape that does not match `T` is an
/// [`Error::Format`] giving the line and column.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| {
        Error::format(format!(
            "{}: not valid JSON for this file: {e}",
            path.display()
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("limber-io-{tag}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temporary() {
        let dir = temp_dir("atomic");
        let path = dir.join("a.bin");
        write_atomic(&path, b"first").unwrap();
        write_atomic(&path, b"second").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"second");
        let names: Vec<_> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn atomic_write_into_missing_directory_is_io_error() {
        let path = std::env::temp_dir()
            .join("limber-no-such-dir-xyz")
            .join("a.bin");
        match write_atomic(&path, b"x") {
            Err(Error::Io(msg)) => assert!(msg.contains("does not exist"), "{msg}"),
            other => panic!("expected Io error, got {other:?}"),
        }
    }

    #[test]
    fn json_round_trip_and_errors() {
        let dir = temp_dir("json");
        let path = dir.join("r.json");
        let value = serde_json::json!({"joints": 19, "rmse": 0.25});
        write_json(&path, &value).unwrap();
        let back: serde_json::Value = read_json(&path).unwrap();
        assert_eq!(back, value);
        fs::write(&path, "{not json").unwrap();
        assert!(matches!(
            read_json::<serde_json::Value>(&path),
            Err(Error::Format(_))
        ));
        assert!(matches!(
            read_json::<serde_json::Value>(&dir.join("missing.json")),
            Err(Error::Io(_))
        ));
        fs::remove_dir_all(&dir).unwrap();
    }
}
