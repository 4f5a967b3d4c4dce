//! File formats: glTF read/write (the only place Y-up meets Z-up), image
//! sequences, cameras and JSON reports.
//!
//! Every writer here is atomic: bytes go to a temporary file in the target's
//! directory, are flushed to disk, then renamed over the target, so a crash or
//! a full disk never leaves a partial file where a good one was expected.

mod accessor;
pub mod camera;
pub mod gltf;
pub mod gltf_edit;
mod gltf_read;
#[cfg(test)]
mod gltf_tests;
mod gltf_write;
pub mod images;
pub mod scene;
pub mod uri;

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::error::{Error, Result};

/// Distinguishes temporary files of concurrent writers in one process.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Checks that `path` can take an output, before any work is done: its
/// folder exists and is writable (a probe file is created there and removed
/// at once), and whatever is at `path` now is a regular file (or nothing).
///
/// Refused, with an [`Error::Io`] naming the path: a folder, a device, a
/// FIFO, a socket, and a symlink. A symlink is refused rather than written
/// through: writing through it would replace a file somewhere else (a link
/// planted in a shared output folder could point anywhere), and replacing
/// the link would break what the user made; give the target's own path.
pub fn check_output_path(path: &Path) -> Result<()> {
    let dir = parent_dir(path)?;
    match fs::symlink_metadata(path) {
        Ok(meta) => {
            let kind = meta.file_type();
            if kind.is_symlink() {
                return Err(Error::io(
                    path,
                    "is a symlink; Limber writes outputs only over regular files (give the path it points to instead)",
                ));
            }
            if kind.is_dir() {
                return Err(Error::io(
                    path,
                    "is a folder; give a file path for the output",
                ));
            }
            if !kind.is_file() {
                return Err(Error::io(
                    path,
                    "is a device, FIFO or socket; Limber writes outputs only over regular files",
                ));
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(Error::io(path, e)),
    }
    if !dir.is_dir() {
        return Err(Error::io(
            path,
            "the directory does not exist; create it first",
        ));
    }
    let probe = temp_name(&dir, path);
    fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)
        .map_err(|e| Error::io(path, format!("the folder is not writable: {e}")))?;
    let _ = fs::remove_file(&probe);
    Ok(())
}

/// The folder an output path lands in.
fn parent_dir(path: &Path) -> Result<PathBuf> {
    if path.file_name().is_none() {
        return Err(Error::Io(format!(
            "{}: not a file path (no file name)",
            path.display()
        )));
    }
    Ok(match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    })
}

fn temp_name(dir: &Path, path: &Path) -> PathBuf {
    dir.join(format!(
        ".{}.tmp-{}-{}",
        path.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ))
}

/// Writes `bytes` to `path` atomically.
///
/// Contract: on `Ok`, `path` holds exactly `bytes`; on `Err` (an
/// [`Error::Io`] naming the path), `path` is untouched and no temporary file
/// is left behind. The parent directory must exist, and `path` must pass
/// [`check_output_path`] (nothing but a regular file is ever replaced).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_all_atomic(&[(path, bytes)])
}

/// Writes several files together: every path is checked and every
/// temporary file written and flushed before the first is renamed into
/// place, so a failure while writing (a full disk, a refused path) leaves
/// none of them changed. Used for an output and its report.
pub fn write_all_atomic(files: &[(&Path, &[u8])]) -> Result<()> {
    for (path, _) in files {
        check_output_path(path)?;
    }
    let mut temps: Vec<PathBuf> = Vec::with_capacity(files.len());
    let cleanup = |temps: &[PathBuf]| {
        for t in temps {
            // Best effort: a temporary file must not outlive a failed write.
            let _ = fs::remove_file(t);
        }
    };
    for (path, bytes) in files {
        let dir = parent_dir(path)?;
        let tmp = temp_name(&dir, path);
        let written = (|| -> std::io::Result<()> {
            let mut file = fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&tmp)?;
            file.write_all(bytes)?;
            file.sync_all()
        })();
        temps.push(tmp);
        if let Err(e) = written {
            cleanup(&temps);
            return Err(Error::io(path, e));
        }
    }
    for (k, ((path, _), tmp)) in files.iter().zip(&temps).enumerate() {
        if let Err(e) = fs::rename(tmp, path) {
            // Undo the renames already done so the outputs stay together.
            for (earlier, _) in files.iter().take(k) {
                let _ = fs::remove_file(earlier);
            }
            cleanup(&temps[k..]);
            return Err(Error::io(path, e));
        }
    }
    Ok(())
}

/// Pretty JSON bytes of `value` (with a final newline), as [`write_json`]
/// writes them.
pub fn json_bytes<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<Vec<u8>> {
    let mut text = serde_json::to_string_pretty(value)
        .map_err(|e| Error::input(format!("cannot serialise {} as JSON: {e}", path.display())))?;
    text.push('\n');
    Ok(text.into_bytes())
}

/// Serialises `value` as pretty JSON and writes it atomically (see
/// [`write_atomic`]). Used for reports, manifests and `camera.json`.
pub fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    write_atomic(path, &json_bytes(path, value)?)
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
    fn outputs_go_only_over_regular_files() {
        let dir = temp_dir("special");
        let file = dir.join("a.glb");
        fs::write(&file, b"old").unwrap();
        check_output_path(&file).unwrap();
        check_output_path(&dir.join("new.glb")).unwrap();
        let err = |p: &Path| match check_output_path(p) {
            Err(Error::Io(m)) => m,
            other => panic!("{}: {other:?}", p.display()),
        };
        assert!(err(&dir).contains("folder"));
        #[cfg(unix)]
        {
            let link = dir.join("link.glb");
            std::os::unix::fs::symlink(&file, &link).unwrap();
            assert!(err(&link).contains("symlink"));
            assert!(write_atomic(&link, b"x").is_err());
            assert!(fs::symlink_metadata(&link)
                .unwrap()
                .file_type()
                .is_symlink());
            assert_eq!(fs::read(&file).unwrap(), b"old");
            assert!(err(Path::new("/dev/null")).contains("device"));
            let fifo = dir.join("fifo");
            let made = std::process::Command::new("mkfifo").arg(&fifo).status();
            if made.is_ok_and(|s| s.success()) {
                assert!(err(&fifo).contains("FIFO"));
            }
        }
        // Nothing is left behind by the checks.
        let mut names: Vec<_> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        names.sort();
        assert!(
            names.iter().all(|n| !n.to_string_lossy().contains(".tmp-")),
            "{names:?}"
        );
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn files_written_together_or_not_at_all() {
        let dir = temp_dir("together");
        let a = dir.join("a.glb");
        let b = dir.join("sub").join("b.json");
        assert!(write_all_atomic(&[(&a, b"a"), (&b, b"b")]).is_err());
        assert!(
            !a.exists(),
            "the first file must not be written when the second cannot be"
        );
        fs::create_dir_all(dir.join("sub")).unwrap();
        write_all_atomic(&[(&a, b"a"), (&b, b"b")]).unwrap();
        assert_eq!(fs::read(&a).unwrap(), b"a");
        assert_eq!(fs::read(&b).unwrap(), b"b");
        fs::remove_dir_all(&dir).unwrap();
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
