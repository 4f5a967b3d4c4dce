//! Image sequences in (PNG / JPEG / EXR, alpha as mask or separate mask
//! files) and PNG out.
//!
//! Frames are linear RGBA `f32`, row 0 at the top, `width * height * 4`
//! values per frame. 8- and 16-bit PNG and JPEG are taken as sRGB-encoded and
//! decoded with the sRGB transfer function (IEC 61966-2-1); EXR is already
//! linear. Alpha (and a mask file's value) is coverage, never gamma-decoded.

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::error::{Error, Result};

/// sRGB-encoded value in [0, 1] -> linear (IEC 61966-2-1).
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear value -> sRGB-encoded, clamped to [0, 1].
pub fn linear_to_srgb(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.0031308 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// One decoded image: linear RGBA, row 0 at the top.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearImage {
    pub width: u32,
    pub height: u32,
    /// `width * height * 4` values.
    pub rgba: Vec<f32>,
    /// Whether the file carried an alpha channel.
    pub has_alpha: bool,
}

/// Where a sequence's masks came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MaskSource {
    /// The frames' own alpha channel.
    Alpha,
    /// Separate mask files, copied into alpha.
    Files,
    /// Neither: alpha is 1 everywhere.
    Opaque,
}

/// A video as frames of equal size; frame k is time k / fps.
#[derive(Debug, Clone, PartialEq)]
pub struct Frames {
    pub width: u32,
    pub height: u32,
    /// One `width * height * 4` linear RGBA buffer per frame; alpha is the mask.
    pub frames: Vec<Vec<f32>>,
    pub paths: Vec<PathBuf>,
    pub mask: MaskSource,
}

/// Linear RGBA values of one image as a [`crate::image::Image`] of
/// sRGB-encoded colour (alpha kept), the form providers take.
fn srgb_image(width: u32, height: u32, rgba: &[f32]) -> Result<crate::image::Image> {
    let data = rgba
        .chunks_exact(4)
        .map(|p| {
            [
                linear_to_srgb(p[0]),
                linear_to_srgb(p[1]),
                linear_to_srgb(p[2]),
                p[3],
            ]
        })
        .collect();
    crate::image::Image::new(width as usize, height as usize, data)
}

impl LinearImage {
    /// The image with sRGB-encoded colour (see [`srgb_image`]).
    pub fn to_srgb(&self) -> Result<crate::image::Image> {
        srgb_image(self.width, self.height, &self.rgba)
    }
}

impl Frames {
    /// Every frame with sRGB-encoded colour, for the segment provider.
    pub fn to_srgb(&self) -> Result<Vec<crate::image::Image>> {
        self.frames
            .iter()
            .map(|f| srgb_image(self.width, self.height, f))
            .collect()
    }
}

const EXTENSIONS: [&str; 4] = ["png", "jpg", "jpeg", "exr"];

/// Largest image side read (pixels): 8192 x 8192 RGBA f32 is 1 GiB.
pub const MAX_IMAGE_SIDE: u32 = 8192;
/// Most memory the decoder may allocate for one image.
const MAX_DECODE_BYTES: u64 = 1 << 30;

/// Reads one PNG, JPEG or EXR file as linear RGBA.
///
/// Errors: [`Error::Io`] if unreadable, [`Error::Format`] if it is not a
/// decodable image (truncated, corrupt, unsupported), [`Error::Input`] for a
/// zero-area image.
pub fn read_image(path: &Path) -> Result<LinearImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode_image(&bytes, &path.display().to_string())
}

/// Decodes one PNG, JPEG or EXR image held in memory (a glTF texture, say)
/// as linear RGBA, with the same rules and limits as [`read_image`];
/// `what` names it in errors.
///
/// Errors: [`Error::Format`] if it is not a decodable image,
/// [`Error::Input`] for a zero-area image.
pub fn decode_image(bytes: &[u8], what: &str) -> Result<LinearImage> {
    let mut reader = ::image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| Error::format(format!("{what}: not a readable image: {e}")))?;
    // Decompression bombs: a header declaring a huge image is refused
    // before the pixels are allocated.
    let mut limits = ::image::Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE);
    limits.max_image_height = Some(MAX_IMAGE_SIDE);
    limits.max_alloc = Some(MAX_DECODE_BYTES);
    reader.limits(limits);
    let decoded = reader.decode().map_err(|e| {
        Error::format(format!(
            "{what}: not a readable PNG, JPEG or EXR image: {e}"
        ))
    })?;
    let (width, height) = (decoded.width(), decoded.height());
    if width == 0 || height == 0 {
        return Err(Error::input(format!("{what}: the image has zero area")));
    }
    let has_alpha = decoded.color().has_alpha();
    let linear_source = matches!(
        decoded,
        ::image::DynamicImage::ImageRgb32F(_) | ::image::DynamicImage::ImageRgba32F(_)
    );
    let mut rgba = decoded.into_rgba32f().into_raw();
    if !linear_source {
        for px in rgba.chunks_exact_mut(4) {
            for c in &mut px[..3] {
                *c = srgb_to_linear(*c);
            }
        }
    }
    if rgba.iter().any(|x| !x.is_finite()) {
        return Err(Error::format(format!(
            "{what}: the image holds NaN or infinite values"
        )));
    }
    Ok(LinearImage {
        width,
        height,
        rgba,
        has_alpha,
    })
}

/// The numbered frames `<prefix>NNNN.<ext>` of a folder, in number order, with
/// their numbers. Errors if none exist or numbers have gaps (a gap would shift
/// every later frame's time).
pub fn list_frames(dir: &Path, prefixes: &[&str]) -> Result<Vec<(u64, PathBuf)>> {
    let first = prefixes.first().copied().unwrap_or("frame_");
    list_numbered(
        dir,
        "frames",
        prefixes,
        &EXTENSIONS,
        &format!("{first}0000.png (or .jpg, .exr), {first}0001.png, ..."),
    )
}

/// The numbered files `<prefix>NNNN.<ext>` of a folder (ASCII digits, an
/// extension of `extensions`, any case), in number order, with their
/// numbers. Errors if none exist (saying "no `what` found" and naming
/// `expected`), two share a number or numbers have gaps.
pub fn list_numbered(
    dir: &Path,
    what: &str,
    prefixes: &[&str],
    extensions: &[&str],
    expected: &str,
) -> Result<Vec<(u64, PathBuf)>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut found: Vec<(u64, PathBuf)> = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let path = entry.path();
        let (Some(stem), Some(ext)) = (
            path.file_stem().and_then(|s| s.to_str()),
            path.extension().and_then(|s| s.to_str()),
        ) else {
            continue;
        };
        if !extensions.contains(&ext.to_ascii_lowercase().as_str()) {
            continue;
        }
        let Some(digits) = prefixes.iter().find_map(|p| stem.strip_prefix(p)) else {
            continue;
        };
        if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
            continue;
        }
        let Ok(n) = digits.parse::<u64>() else {
            continue;
        };
        found.push((n, path));
    }
    if found.is_empty() {
        return Err(Error::input(format!(
            "{}: no {what} found; expected files named {expected}",
            dir.display()
        )));
    }
    found.sort();
    for w in found.windows(2) {
        if w[1].0 == w[0].0 {
            return Err(Error::input(format!(
                "{} and {} have the same frame number; keep one",
                w[0].1.display(),
                w[1].1.display()
            )));
        }
        if w[1].0 != w[0].0 + 1 {
            return Err(Error::input(format!(
                "{}: numbers {} to {} are missing after {}; the numbers must be consecutive",
                dir.display(),
                w[0].0 + 1,
                w[1].0 - 1,
                w[0].1.display()
            )));
        }
    }
    Ok(found)
}

/// Reads a folder of `frame_0000.png`, ... and, if `mask_dir` is given, its
/// `mask_NNNN.*` (or `frame_NNNN.*`) files with the same numbers.
pub fn read_frames_dir(dir: &Path, mask_dir: Option<&Path>) -> Result<Frames> {
    let frames = list_frames(dir, &["frame_"])?;
    let masks = match mask_dir {
        Some(md) => {
            let masks = list_frames(md, &["mask_", "frame_"])?;
            let fnums: Vec<u64> = frames.iter().map(|f| f.0).collect();
            let mnums: Vec<u64> = masks.iter().map(|f| f.0).collect();
            if fnums != mnums {
                return Err(Error::input(format!(
                    "{} has masks numbered {:?}..{:?} but {} has frames {:?}..{:?}; give one mask per frame",
                    md.display(),
                    mnums.first(),
                    mnums.last(),
                    dir.display(),
                    fnums.first(),
                    fnums.last()
                )));
            }
            Some(masks.into_iter().map(|m| m.1).collect::<Vec<_>>())
        }
        None => None,
    };
    let paths: Vec<PathBuf> = frames.into_iter().map(|f| f.1).collect();
    read_frames(&paths, masks.as_deref())
}

/// A mask file's coverage per pixel: its alpha where it has one that is not
/// fully opaque, else the mean of its RGB (masks are data: no sRGB decoding).
fn mask_values(path: &Path) -> Result<(u32, u32, Vec<f32>)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let img = ::image::load_from_memory(&bytes).map_err(|e| {
        Error::format(format!(
            "{}: not a readable mask image: {e}",
            path.display()
        ))
    })?;
    let (w, h) = (img.width(), img.height());
    let has_alpha = img.color().has_alpha();
    let px = img.into_rgba32f().into_raw();
    let use_alpha = has_alpha && px.chunks_exact(4).any(|p| p[3] < 1.0);
    let values = px
        .chunks_exact(4)
        .map(|p| {
            if use_alpha {
                p[3]
            } else {
                (p[0] + p[1] + p[2]) / 3.0
            }
            .clamp(0.0, 1.0)
        })
        .collect();
    Ok((w, h, values))
}

/// Reads the given frames (and optional masks, one per frame) in parallel.
/// Output does not depend on the thread count (each frame decodes alone).
///
/// Errors: [`Error::Input`] for an empty list, mismatched list lengths or
/// image sizes (naming both files); decoding errors as [`read_image`].
pub fn read_frames(paths: &[PathBuf], mask_paths: Option<&[PathBuf]>) -> Result<Frames> {
    if paths.is_empty() {
        return Err(Error::input(
            "no frames given; pass at least one image path",
        ));
    }
    if let Some(m) = mask_paths {
        if m.len() != paths.len() {
            return Err(Error::input(format!(
                "{} frames but {} masks; give one mask per frame",
                paths.len(),
                m.len()
            )));
        }
    }
    let images: Vec<LinearImage> = paths
        .par_iter()
        .map(|p| read_image(p))
        .collect::<Result<_>>()?;
    let (width, height) = (images[0].width, images[0].height);
    for (img, p) in images.iter().zip(paths) {
        if (img.width, img.height) != (width, height) {
            return Err(Error::input(format!(
                "{} is {}x{} but {} is {width}x{height}; every frame must have the same size",
                p.display(),
                img.width,
                img.height,
                paths[0].display()
            )));
        }
    }
    let mut frames: Vec<Vec<f32>> = Vec::with_capacity(images.len());
    let mask = match mask_paths {
        Some(mp) => {
            let masks: Vec<(u32, u32, Vec<f32>)> = mp
                .par_iter()
                .map(|p| mask_values(p))
                .collect::<Result<_>>()?;
            for ((img, (mw, mh, mv)), p) in images.into_iter().zip(masks).zip(mp) {
                if (mw, mh) != (width, height) {
                    return Err(Error::input(format!(
                        "mask {} is {mw}x{mh} but the frames are {width}x{height}",
                        p.display()
                    )));
                }
                let mut rgba = img.rgba;
                for (px, m) in rgba.chunks_exact_mut(4).zip(mv) {
                    px[3] = m;
                }
                frames.push(rgba);
            }
            MaskSource::Files
        }
        None => {
            let any_alpha = images.iter().any(|i| i.has_alpha);
            frames.extend(images.into_iter().map(|i| i.rgba));
            if any_alpha {
                MaskSource::Alpha
            } else {
                MaskSource::Opaque
            }
        }
    };
    Ok(Frames {
        width,
        height,
        frames,
        paths: paths.to_vec(),
        mask,
    })
}

/// Encodes linear RGBA as an 8-bit sRGB PNG (alpha kept linear) and writes
/// it atomically. `rgba` must hold `width * height * 4` finite values;
/// values outside [0, 1] are clamped.
pub fn write_png(path: &Path, width: u32, height: u32, rgba: &[f32]) -> Result<()> {
    let bytes = encode_png(width, height, rgba)?;
    super::write_atomic(path, &bytes)
}

/// PNG bytes of a linear RGBA buffer (see [`write_png`]).
pub fn encode_png(width: u32, height: u32, rgba: &[f32]) -> Result<Vec<u8>> {
    let want = width as usize * height as usize * 4;
    if width == 0 || height == 0 || rgba.len() != want {
        return Err(Error::input(format!(
            "PNG of {width}x{height} needs {want} RGBA values, got {}",
            rgba.len()
        )));
    }
    if rgba.iter().any(|x| !x.is_finite()) {
        return Err(Error::input(
            "the image to write holds NaN or infinite values",
        ));
    }
    let bytes: Vec<u8> = rgba
        .chunks_exact(4)
        .flat_map(|p| {
            let q = |c: f32| (c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
            [
                q(linear_to_srgb(p[0])),
                q(linear_to_srgb(p[1])),
                q(linear_to_srgb(p[2])),
                q(p[3]),
            ]
        })
        .collect();
    let mut out = Vec::new();
    ::image::codecs::png::PngEncoder::new(&mut out)
        .write_image(&bytes, width, height, ::image::ExtendedColorType::Rgba8)
        .map_err(|e| Error::input(format!("PNG encoding failed: {e}")))?;
    Ok(out)
}

use ::image::ImageEncoder;

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("limber-img-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn gradient(w: u32, h: u32, k: f32) -> Vec<f32> {
        (0..w * h)
            .flat_map(|i| {
                let x = (i % w) as f32 / w as f32;
                [x, k, 1.0 - x, if i % 2 == 0 { 1.0 } else { 0.0 }]
            })
            .collect()
    }

    #[test]
    fn srgb_transfer_round_trips() {
        for i in 0..=255 {
            let c = i as f32 / 255.0;
            assert!((linear_to_srgb(srgb_to_linear(c)) - c).abs() < 1e-5);
        }
        assert!((srgb_to_linear(0.5) - 0.2140).abs() < 1e-3);
    }

    #[test]
    fn png_sequence_round_trips_with_alpha_as_mask() {
        let d = dir("seq");
        for k in 0..3 {
            write_png(
                &d.join(format!("frame_{k:04}.png")),
                8,
                4,
                &gradient(8, 4, k as f32 * 0.25),
            )
            .unwrap();
        }
        std::fs::write(d.join("notes.txt"), "ignored").unwrap();
        let f = read_frames_dir(&d, None).unwrap();
        assert_eq!(
            (f.width, f.height, f.frames.len(), f.mask),
            (8, 4, 3, MaskSource::Alpha)
        );
        let want = gradient(8, 4, 0.5);
        // 8-bit sRGB quantisation bounds the error.
        assert!(f.frames[2]
            .iter()
            .zip(&want)
            .all(|(a, b)| (a - b).abs() < 0.01));
        assert_eq!(f.frames[1][3], 1.0);
        assert_eq!(f.frames[1][7], 0.0);
        // Deterministic across thread counts.
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        assert_eq!(
            one.install(|| read_frames_dir(&d, None).unwrap()),
            two.install(|| read_frames_dir(&d, None).unwrap())
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn separate_masks_replace_alpha() {
        let d = dir("masks");
        let md = d.join("masks");
        std::fs::create_dir_all(&md).unwrap();
        for k in 0..2 {
            write_png(&d.join(format!("frame_{k:04}.png")), 4, 4, &vec![0.5; 64]).unwrap();
            let img = ::image::GrayImage::from_fn(4, 4, |x, _| {
                ::image::Luma([if x < 2 { 255 } else { 0 }])
            });
            img.save(md.join(format!("mask_{k:04}.png"))).unwrap();
        }
        let f = read_frames_dir(&d, Some(&md)).unwrap();
        assert_eq!(f.mask, MaskSource::Files);
        assert_eq!(f.frames[0][3], 1.0);
        assert_eq!(f.frames[0][4 * 3 + 3], 0.0);
        std::fs::remove_file(md.join("mask_0001.png")).unwrap();
        assert!(
            matches!(read_frames_dir(&d, Some(&md)), Err(Error::Input(m)) if m.contains("one mask per frame"))
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn bad_sequences_give_clear_errors() {
        let d = dir("bad");
        assert!(
            matches!(read_frames_dir(&d, None), Err(Error::Input(m)) if m.contains("no frames"))
        );
        write_png(&d.join("frame_0000.png"), 4, 4, &vec![0.5; 64]).unwrap();
        write_png(&d.join("frame_0001.png"), 5, 4, &vec![0.5; 80]).unwrap();
        assert!(
            matches!(read_frames_dir(&d, None), Err(Error::Input(m)) if m.contains("same size"))
        );
        write_png(&d.join("frame_0001.png"), 4, 4, &vec![0.5; 64]).unwrap();
        write_png(&d.join("frame_0003.png"), 4, 4, &vec![0.5; 64]).unwrap();
        assert!(matches!(read_frames_dir(&d, None), Err(Error::Input(m)) if m.contains("missing")));
        std::fs::remove_file(d.join("frame_0003.png")).unwrap();
        let good = std::fs::read(d.join("frame_0001.png")).unwrap();
        std::fs::write(d.join("frame_0001.png"), &good[..good.len() / 2]).unwrap();
        assert!(
            matches!(read_frames_dir(&d, None), Err(Error::Format(m)) if m.contains("frame_0001"))
        );
        assert!(matches!(read_image(&d.join("nope.png")), Err(Error::Io(_))));
        // A decompression bomb: a 57-byte PNG declaring 100000 x 100000
        // pixels (40 GB) is refused before the pixels are allocated.
        fn crc32(bytes: &[u8]) -> u32 {
            let mut c = 0xFFFF_FFFFu32;
            for &b in bytes {
                c ^= b as u32;
                for _ in 0..8 {
                    c = if c & 1 != 0 {
                        0xEDB8_8320 ^ (c >> 1)
                    } else {
                        c >> 1
                    };
                }
            }
            !c
        }
        let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
        let mut ihdr = b"IHDR".to_vec();
        ihdr.extend(100_000u32.to_be_bytes());
        ihdr.extend(100_000u32.to_be_bytes());
        ihdr.extend([8, 6, 0, 0, 0]);
        png.extend(13u32.to_be_bytes());
        png.extend(&ihdr);
        png.extend(crc32(&ihdr).to_be_bytes());
        let idat = b"IDAT\x78\x9c\x03\x00\x00\x00\x00\x01".to_vec();
        png.extend(((idat.len() - 4) as u32).to_be_bytes());
        png.extend(&idat);
        png.extend(crc32(&idat).to_be_bytes());
        std::fs::write(d.join("bomb.png"), &png).unwrap();
        match read_image(&d.join("bomb.png")) {
            Err(Error::Format(m)) => assert!(
                m.contains("bomb.png") && m.to_lowercase().contains("limit"),
                "{m}"
            ),
            other => panic!("a bomb must be refused: {other:?}"),
        }
        assert!(matches!(
            write_png(&d.join("x.png"), 2, 2, &[0.0; 3]),
            Err(Error::Input(_))
        ));
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn exr_frames_are_read_as_linear() {
        let d = dir("exr");
        let img = ::image::Rgba32FImage::from_fn(3, 2, |x, y| {
            ::image::Rgba([x as f32 * 0.5, y as f32, 2.0, 0.25])
        });
        ::image::DynamicImage::ImageRgba32F(img)
            .save(d.join("frame_0000.exr"))
            .unwrap();
        let f = read_frames_dir(&d, None).unwrap();
        assert_eq!(&f.frames[0][..4], &[0.0, 0.0, 2.0, 0.25]);
        assert_eq!(&f.frames[0][4..8], &[0.5, 0.0, 2.0, 0.25]);
        std::fs::remove_dir_all(&d).unwrap();
    }
}
