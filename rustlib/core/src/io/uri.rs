//! Resolving a glTF file's buffer and image URIs, without reading anything
//! outside the asset.
//!
//! The rules (what an untrusted asset library may make Limber read):
//! - `data:` URIs (base64) are decoded in memory;
//! - any other scheme (`http:`, `file:`, ...) is refused: Limber never
//!   fetches from a network or another scheme;
//! - a relative path resolves inside the folder of the glTF file: absolute
//!   paths, a `..` that leaves the folder, and symlinks whose target lies
//!   outside it are refused (the check runs on the canonical path, so a
//!   symlinked folder counts by where it points);
//! - [`ReadOptions::allow_external_uris`] lifts the folder rule (absolute
//!   paths, `..`, symlinks out) for trusted libraries that keep textures in
//!   a shared folder; schemes other than `data:` stay refused;
//! - a referenced file larger than [`MAX_RESOURCE_BYTES`] (GLB's own 4 GiB
//!   limit) is refused before it is read.

use std::path::{Component, Path, PathBuf};

use crate::error::{Error, Result};

/// The largest buffer or image file a glTF may reference (GLB's 32-bit
/// length limit).
pub const MAX_RESOURCE_BYTES: u64 = u32::MAX as u64;

/// How a glTF file is read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReadOptions {
    /// Let buffer and image URIs name files outside the asset's folder
    /// (absolute paths, `..`, symlinks out). Off by default: an asset from
    /// an untrusted library cannot make Limber read other local files.
    pub allow_external_uris: bool,
}

/// Resolves the URIs of one glTF file.
#[derive(Debug, Clone)]
pub struct Resolver {
    /// The folder of the glTF file; `None` when read from memory.
    base: Option<PathBuf>,
    options: ReadOptions,
}

impl Resolver {
    pub fn new(base: Option<&Path>, options: ReadOptions) -> Self {
        Resolver {
            base: base.map(Path::to_path_buf),
            options,
        }
    }

    /// The bytes a URI names. `what` names the referring object in errors
    /// ("buffer 0", "image 2").
    pub fn load(&self, uri: &str, what: &str) -> Result<Vec<u8>> {
        if let Some(rest) = strip_scheme(uri, "data") {
            return decode_data_uri(rest).map_err(|m| Error::format(format!("{what}: {m}")));
        }
        if let Some(scheme) = scheme_of(uri) {
            return Err(Error::input(format!(
                "{what} has the URI {uri:?}: the '{scheme}:' scheme is not read (Limber reads only files inside the asset's folder and embedded data: URIs)"
            )));
        }
        let path = self.resolve_path(uri, what)?;
        let meta = std::fs::metadata(&path).map_err(|e| Error::io(&path, e))?;
        if !meta.is_file() {
            return Err(Error::io(&path, format!("{what} is not a regular file")));
        }
        if meta.len() > MAX_RESOURCE_BYTES {
            return Err(Error::input(format!(
                "{}: {what} is {} bytes, over the 4 GiB a glTF resource may hold",
                path.display(),
                meta.len()
            )));
        }
        std::fs::read(&path).map_err(|e| Error::io(&path, e))
    }

    /// The file a relative URI names, checked to lie inside the asset's
    /// folder (unless external URIs are allowed).
    fn resolve_path(&self, uri: &str, what: &str) -> Result<PathBuf> {
        let Some(base) = &self.base else {
            return Err(Error::input(format!(
                "{what} references the external file {uri:?}; read the glTF from its file (read_path) so that its folder is known"
            )));
        };
        // A relative reference's path ends at its query or fragment.
        let raw = uri.split(['?', '#']).next().unwrap_or("");
        let decoded = percent_decode(raw).ok_or_else(|| {
            Error::format(format!(
                "{what}: the URI {uri:?} is not valid percent-encoded UTF-8"
            ))
        })?;
        if decoded.is_empty() || decoded.contains('\0') {
            return Err(Error::format(format!(
                "{what} has an empty or invalid URI {uri:?}"
            )));
        }
        let rel = Path::new(&decoded);
        let outside = |why: &str| {
            Error::input(format!(
                "{what} has the URI {uri:?}, which {why}; Limber reads only files inside the asset's folder {} (pass --allow-external-uris / allow_external_uris for a trusted library)",
                base.display()
            ))
        };
        let absolute = rel.is_absolute()
            || rel.has_root()
            || decoded.starts_with(['/', '\\'])
            || has_drive_letter(&decoded);
        if absolute {
            if !self.options.allow_external_uris {
                return Err(outside("is an absolute path"));
            }
            return Ok(PathBuf::from(&decoded));
        }
        // Lexically, a `..` may not climb above the folder.
        let mut depth: i64 = 0;
        for c in rel.components() {
            match c {
                Component::ParentDir => depth -= 1,
                Component::Normal(_) => depth += 1,
                _ => {}
            }
            if depth < 0 && !self.options.allow_external_uris {
                return Err(outside("leaves the folder with '..'"));
            }
        }
        let joined = base.join(rel);
        if self.options.allow_external_uris {
            return Ok(joined);
        }
        // Symlinks: the canonical target must still lie inside the folder.
        let canonical_base = std::fs::canonicalize(base).map_err(|e| Error::io(base, e))?;
        let canonical = std::fs::canonicalize(&joined).map_err(|e| Error::io(&joined, e))?;
        if !canonical.starts_with(&canonical_base) {
            return Err(outside(&format!(
                "resolves through a symlink to {} outside it",
                canonical.display()
            )));
        }
        Ok(canonical)
    }
}

/// `C:` / `c:\`: a Windows drive, not a URI scheme.
fn has_drive_letter(s: &str) -> bool {
    let b = s.as_bytes();
    b.len() >= 2 && b[0].is_ascii_alphabetic() && b[1] == b':'
}

/// The URI's scheme (RFC 3986: ALPHA *( ALPHA / DIGIT / "+" / "-" / "." )
/// before a colon), if it has one; a single letter is a Windows drive.
fn scheme_of(uri: &str) -> Option<&str> {
    let colon = uri.find(':')?;
    let scheme = &uri[..colon];
    let mut chars = scheme.chars();
    let first = chars.next()?;
    let valid = first.is_ascii_alphabetic()
        && chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '+' | '-' | '.'));
    (valid && scheme.len() > 1).then_some(scheme)
}

fn strip_scheme<'u>(uri: &'u str, scheme: &str) -> Option<&'u str> {
    let (s, rest) = uri.split_once(':')?;
    s.eq_ignore_ascii_case(scheme).then_some(rest)
}

/// Decodes `[<mediatype>][;base64],<data>` (after `data:`).
fn decode_data_uri(rest: &str) -> std::result::Result<Vec<u8>, String> {
    let (meta, data) = rest
        .split_once(',')
        .ok_or_else(|| "a data: URI without ',' before its data".to_owned())?;
    if !meta.ends_with(";base64") {
        return Err(
            "a data: URI that is not base64-encoded (glTF buffers and images use ;base64)".into(),
        );
    }
    // Decoded size is known before allocating: 3 bytes per 4 characters.
    if (data.len() as u64 / 4) * 3 > MAX_RESOURCE_BYTES {
        return Err("a data: URI over the 4 GiB a glTF resource may hold".into());
    }
    base64_decode(data)
}

/// Standard base64 (RFC 4648, padding optional; whitespace is an error).
pub(crate) fn base64_decode(text: &str) -> std::result::Result<Vec<u8>, String> {
    fn value(c: u8) -> Option<u32> {
        match c {
            b'A'..=b'Z' => Some((c - b'A') as u32),
            b'a'..=b'z' => Some((c - b'a' + 26) as u32),
            b'0'..=b'9' => Some((c - b'0' + 52) as u32),
            b'+' | b'-' => Some(62),
            b'/' | b'_' => Some(63),
            _ => None,
        }
    }
    let bytes = text.trim_end_matches('=').as_bytes();
    if bytes.len() % 4 == 1 {
        return Err("a data: URI whose base64 has a dangling character".into());
    }
    let mut out = Vec::with_capacity(bytes.len() / 4 * 3 + 2);
    for chunk in bytes.chunks(4) {
        let mut n = 0u32;
        for (k, &c) in chunk.iter().enumerate() {
            let v =
                value(c).ok_or_else(|| format!("a data: URI with the non-base64 byte {c:#04x}"))?;
            n |= v << (18 - 6 * k);
        }
        out.push((n >> 16) as u8);
        if chunk.len() > 2 {
            out.push((n >> 8) as u8);
        }
        if chunk.len() > 3 {
            out.push(n as u8);
        }
    }
    Ok(out)
}

/// `%XX` decoding of a URI path; `None` for bad escapes or non-UTF-8.
fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = s.get(i + 1..i + 3)?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("limber-uri-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn base64_and_data_uris_decode() {
        assert_eq!(base64_decode("Zm9vYmFy").unwrap(), b"foobar");
        assert_eq!(base64_decode("Zm8=").unwrap(), b"fo");
        assert_eq!(base64_decode("Zg").unwrap(), b"f");
        assert!(base64_decode("Z").is_err());
        assert!(base64_decode("Zm9v YmFy").is_err());
        let r = Resolver::new(None, ReadOptions::default());
        assert_eq!(
            r.load("data:application/octet-stream;base64,Zm9v", "buffer 0")
                .unwrap(),
            b"foo"
        );
        assert!(matches!(
            r.load("data:text/plain,foo", "buffer 0"),
            Err(Error::Format(_))
        ));
    }

    #[test]
    fn schemes_absolute_paths_parent_dirs_and_symlinks_out_are_refused() {
        let root = temp("refuse");
        let asset = root.join("asset");
        std::fs::create_dir_all(asset.join("tex")).unwrap();
        std::fs::write(asset.join("tex/a b.bin"), b"inside").unwrap();
        std::fs::write(root.join("secret.bin"), b"outside").unwrap();
        let r = Resolver::new(Some(&asset), ReadOptions::default());
        assert_eq!(r.load("tex/a%20b.bin", "buffer 0").unwrap(), b"inside");
        assert_eq!(
            r.load("tex/../tex/a%20b.bin", "buffer 0").unwrap(),
            b"inside"
        );
        let secret = root.join("secret.bin");
        for (uri, needle) in [
            ("../secret.bin", "leaves the folder"),
            ("tex/../../secret.bin", "leaves the folder"),
            ("%2E%2E/secret.bin", "leaves the folder"),
            (secret.to_str().unwrap(), "absolute path"),
            ("file:///etc/passwd", "'file:' scheme"),
            ("https://example.com/x.bin", "'https:' scheme"),
        ] {
            match r.load(uri, "buffer 0") {
                Err(Error::Input(m)) => assert!(m.contains(needle), "{uri}: {m}"),
                other => panic!("{uri}: {other:?}"),
            }
        }
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(&secret, asset.join("link.bin")).unwrap();
            std::os::unix::fs::symlink(&root, asset.join("up")).unwrap();
            for uri in ["link.bin", "up/secret.bin"] {
                match r.load(uri, "image 1") {
                    Err(Error::Input(m)) => assert!(m.contains("symlink"), "{m}"),
                    other => panic!("{uri}: {other:?}"),
                }
            }
            // The opt-in lets a trusted library reach outside.
            let trusted = Resolver::new(
                Some(&asset),
                ReadOptions {
                    allow_external_uris: true,
                },
            );
            assert_eq!(trusted.load("link.bin", "b").unwrap(), b"outside");
            assert_eq!(trusted.load("../secret.bin", "b").unwrap(), b"outside");
            assert_eq!(
                trusted.load(secret.to_str().unwrap(), "b").unwrap(),
                b"outside"
            );
            assert!(trusted.load("file:///etc/passwd", "b").is_err());
        }
        // A folder is not a buffer.
        assert!(matches!(r.load("tex", "buffer 0"), Err(Error::Io(_))));
        std::fs::remove_dir_all(&root).unwrap();
    }
}
