//! The classical foreground segmenters that ship with the core: the default
//! [`SegmentProvider`] for plain footage (frames with no alpha and no mask
//! files) of the video pipelines (animate from video, issue 14 item 1;
//! motion transfer, issue 15 item 1; rig from a video).
//!
//! Both segmenters see a fixed camera, so what is not the subject is a
//! background that stays put:
//!
//! - [`BackgroundSubtraction`] compares every frame with a background image:
//!   the per-pixel, per-channel median over all frames (the subject moves,
//!   so at most pixels it covers fewer than half of the frames and the
//!   median sees the background), or a clean plate the user shot without
//!   the subject.
//! - [`ChromaKey`] compares every frame with one key colour (a green or
//!   blue screen).
//!
//! A pixel is foreground when its colour differs from the background's (or
//! the key's) by more than `threshold` in CIE76 delta E (CIELAB distance,
//! roughly perceptual: 1 is a just-noticeable difference, sensor noise and
//! compression give 1-4). The binary mask is then cleaned: an opening with
//! a disk removes isolated noise pixels, a closing fills pinholes, and
//! 8-connected components smaller than `min_component_fraction` of the
//! largest are dropped (specks where the background flickers). Masks are
//! hard (0 or 1): the pipelines' silhouette losses antialias their own
//! renders and compare against coverage.
//!
//! Every output pixel is a pure function of the inputs (rows in parallel,
//! components sequential), so results do not depend on the thread count.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::SegmentProvider;
use crate::error::{Error, Result};
use crate::image::{
    close, delta_e76, label_components, open, srgb_to_lab, Connectivity, Footprint, Image, Mask,
};

/// How the mask of a segmenter is cleaned (shared by both segmenters).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MaskCleanup {
    /// Radius of the disk opening that removes noise pixels (0 skips it).
    /// Default 1 px: a lone pixel or a one-pixel line goes, a limb 3 px
    /// wide stays.
    pub open_radius: usize,
    /// Radius of the disk closing that fills pinholes where the subject's
    /// colour happens to match the background (0 skips it). Default 2 px.
    pub close_radius: usize,
    /// Components smaller than this fraction of the largest component are
    /// dropped. Default 0.02: a subject's detached parts (a hand in front
    /// of the background at 512 px is a few hundred pixels against a body
    /// of tens of thousands) survive, flicker specks do not.
    pub min_component_fraction: f32,
}

impl Default for MaskCleanup {
    fn default() -> Self {
        Self {
            open_radius: 1,
            close_radius: 2,
            min_component_fraction: 0.02,
        }
    }
}

/// Where the background of [`BackgroundSubtraction`] comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum Background {
    /// The per-pixel, per-channel median of all frames (needs 3 or more).
    Median,
    /// A clean plate: the same camera's view without the subject.
    Plate(Image),
}

/// Foreground by difference from a fixed camera's background (see the
/// module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct BackgroundSubtraction {
    pub background: Background,
    /// Smallest CIE76 delta E from the background that counts as
    /// foreground. Default 10: well above sensor and compression noise
    /// (1-4), below the contrast of a subject worth segmenting; soft
    /// shadows the subject casts (often 5-10) mostly stay background.
    pub threshold: f32,
    pub cleanup: MaskCleanup,
}

impl Default for BackgroundSubtraction {
    fn default() -> Self {
        Self {
            background: Background::Median,
            threshold: 10.0,
            cleanup: MaskCleanup::default(),
        }
    }
}

/// Foreground by difference from a key colour (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct ChromaKey {
    /// The screen's colour, sRGB-encoded in [0, 1].
    pub key: [f32; 3],
    /// Smallest CIE76 delta E from the key that counts as foreground.
    /// Default 25: a lit screen varies by 10-20 across the frame; spill on
    /// the subject's edges stays within it.
    pub threshold: f32,
    pub cleanup: MaskCleanup,
}

impl ChromaKey {
    /// A key with the default threshold and cleanup.
    pub fn new(key: [f32; 3]) -> Self {
        Self {
            key,
            threshold: 25.0,
            cleanup: MaskCleanup::default(),
        }
    }
}

/// Frames must be non-empty, of one size, with finite values.
fn check_frames(frames: &[Image], at_least: usize, who: &str) -> Result<(usize, usize)> {
    if frames.len() < at_least {
        return Err(Error::input(format!(
            "{who} needs at least {at_least} frames, got {}",
            frames.len()
        )));
    }
    let (w, h) = (frames[0].width, frames[0].height);
    for (f, frame) in frames.iter().enumerate() {
        if (frame.width, frame.height) != (w, h) {
            return Err(Error::input(format!(
                "frame {f} is {}x{} but frame 0 is {w}x{h}; a fixed camera's frames share one size",
                frame.width, frame.height
            )));
        }
        if let Some(p) = frame
            .data
            .iter()
            .position(|px| px[..3].iter().any(|c| !c.is_finite()))
        {
            return Err(Error::input(format!(
                "frame {f} has a non-finite colour at pixel ({}, {})",
                p % w,
                p / w
            )));
        }
    }
    Ok((w, h))
}

fn lab_of(image: &Image) -> Vec<[f32; 3]> {
    image
        .data
        .par_iter()
        .map(|px| srgb_to_lab([px[0], px[1], px[2]]))
        .collect()
}

/// The per-pixel, per-channel median of `frames` (sRGB values; the lower
/// median for an even count, so every value is one a frame had).
pub fn median_frame(frames: &[Image]) -> Result<Image> {
    let (w, h) = check_frames(frames, 1, "the median background")?;
    let data = (0..w * h)
        .into_par_iter()
        .map_init(
            || Vec::with_capacity(frames.len()),
            |values: &mut Vec<f32>, p| {
                let mut out = [0.0, 0.0, 0.0, 1.0];
                for (c, o) in out.iter_mut().take(3).enumerate() {
                    values.clear();
                    values.extend(frames.iter().map(|f| f.data[p][c]));
                    values.sort_by(f32::total_cmp);
                    *o = values[(values.len() - 1) / 2];
                }
                out
            },
        )
        .collect();
    Image::new(w, h, data)
}

/// Pixels whose Lab colour lies farther than `threshold` from `reference(p)`,
/// cleaned by `cleanup`. Errors name the frame when nothing is left.
fn foreground_masks(
    frames: &[Image],
    reference: &(dyn Fn(usize) -> [f32; 3] + Sync),
    threshold: f32,
    cleanup: &MaskCleanup,
    who: &str,
) -> Result<Vec<Vec<f32>>> {
    if !(threshold.is_finite() && threshold > 0.0) {
        return Err(Error::input(format!(
            "{who}: threshold must be a positive delta E, got {threshold}"
        )));
    }
    if !(0.0..=1.0).contains(&cleanup.min_component_fraction) {
        return Err(Error::input(format!(
            "{who}: min_component_fraction must lie in [0, 1], got {}",
            cleanup.min_component_fraction
        )));
    }
    frames
        .iter()
        .enumerate()
        .map(|(f, frame)| {
            let lab = lab_of(frame);
            let set: Vec<bool> = lab
                .par_iter()
                .enumerate()
                .map(|(p, c)| delta_e76(*c, reference(p)) > threshold)
                .collect();
            let mask = Mask::from_bools(frame.width, frame.height, &set)?;
            let mask = clean(mask, cleanup)?;
            if mask.count() == 0 {
                return Err(Error::input(format!(
                    "{who} found no subject in frame {f}: nothing differs from the background by more than delta E {threshold}; give masks (--masks) or a lower threshold"
                )));
            }
            Ok(mask.data.iter().map(|&v| f32::from(v)).collect())
        })
        .collect()
}

/// Opening, closing, then small components dropped (see [`MaskCleanup`]).
pub fn clean(mask: Mask, cleanup: &MaskCleanup) -> Result<Mask> {
    let mut mask = mask;
    if cleanup.open_radius > 0 {
        mask = open(
            &mask,
            Footprint::Disk {
                radius: cleanup.open_radius,
            },
        )?;
    }
    if cleanup.close_radius > 0 {
        mask = close(
            &mask,
            Footprint::Disk {
                radius: cleanup.close_radius,
            },
        )?;
    }
    let parts = label_components(&mask, Connectivity::Eight);
    let largest = parts.sizes.iter().copied().max().unwrap_or(0);
    let keep_from = (cleanup.min_component_fraction * largest as f32).ceil() as usize;
    let data = parts
        .labels
        .iter()
        .map(|&l| u8::from(l > 0 && parts.sizes[l as usize - 1] >= keep_from))
        .collect();
    Mask::new(mask.width, mask.height, data)
}

impl SegmentProvider for BackgroundSubtraction {
    fn name(&self) -> &str {
        match self.background {
            Background::Median => "median-background",
            Background::Plate(_) => "clean-plate",
        }
    }

    fn segment(&self, frames: &[Image]) -> Result<Vec<Vec<f32>>> {
        let who = self.name();
        let background = match &self.background {
            Background::Median => {
                // With two frames the lower median is frame 0 itself.
                check_frames(frames, 3, who)?;
                median_frame(frames)?
            }
            Background::Plate(plate) => {
                let (w, h) = check_frames(frames, 1, who)?;
                if (plate.width, plate.height) != (w, h) {
                    return Err(Error::input(format!(
                        "the clean plate is {}x{} but the frames are {w}x{h}",
                        plate.width, plate.height
                    )));
                }
                check_frames(std::slice::from_ref(plate), 1, "the clean plate")?;
                plate.clone()
            }
        };
        let background_lab = lab_of(&background);
        foreground_masks(
            frames,
            &|p| background_lab[p],
            self.threshold,
            &self.cleanup,
            who,
        )
    }
}

impl SegmentProvider for ChromaKey {
    fn name(&self) -> &str {
        "chroma-key"
    }

    fn segment(&self, frames: &[Image]) -> Result<Vec<Vec<f32>>> {
        check_frames(frames, 1, "chroma-key")?;
        if self.key.iter().any(|c| !(0.0..=1.0).contains(c)) {
            return Err(Error::input(format!(
                "chroma-key: the key colour must be sRGB values in [0, 1], got {:?}",
                self.key
            )));
        }
        let key = srgb_to_lab(self.key);
        foreground_masks(
            frames,
            &|_| key,
            self.threshold,
            &self.cleanup,
            "chroma-key",
        )
    }
}

/// The segmenter a `--segment` value names: `median` (background from the
/// frames' median), `plate=PATH` (a clean plate image: PNG, JPEG or EXR,
/// read as the frames are) or `key=RRGGBB` (a chroma key, hex sRGB), each
/// with its default threshold and cleanup. Errors name what is wrong
/// before any frame is read.
pub fn from_spec(spec: &str) -> Result<Box<dyn SegmentProvider>> {
    let (kind, arg) = match spec.split_once('=') {
        Some((k, a)) => (k, Some(a)),
        None => (spec, None),
    };
    match (kind, arg) {
        ("median", None) => Ok(Box::new(BackgroundSubtraction::default())),
        ("plate", Some(path)) => {
            let plate = crate::io::images::read_image(std::path::Path::new(path))?.to_srgb()?;
            Ok(Box::new(BackgroundSubtraction {
                background: Background::Plate(plate),
                ..Default::default()
            }))
        }
        ("key", Some(hex)) => Ok(Box::new(ChromaKey::new(parse_key(hex)?))),
        _ => Err(Error::input(format!(
            "unknown segmenter {spec:?}: use median, plate=IMAGE or key=RRGGBB"
        ))),
    }
}

/// A key colour from six hex digits `RRGGBB` (a leading `#` allowed), as
/// sRGB values in [0, 1].
pub fn parse_key(hex: &str) -> Result<[f32; 3]> {
    let hex = hex.trim_start_matches('#');
    if hex.len() != 6 || !hex.chars().all(|c| c.is_ascii_hexdigit()) {
        return Err(Error::input(format!(
            "a key colour is six hex digits RRGGBB (e.g. 00b140), got {hex:?}"
        )));
    }
    let mut out = [0.0; 3];
    for (c, o) in out.iter_mut().enumerate() {
        let v = u8::from_str_radix(&hex[2 * c..2 * c + 2], 16)
            .map_err(|e| Error::input(format!("key colour {hex:?}: {e}")))?;
        *o = f32::from(v) / 255.0;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 96;
    const H: usize = 64;

    /// A textured background (smooth gradients and a checker of two close
    /// tones, so the median has something to get right) with a subject:
    /// a disc of radius 10 whose centre walks left to right, plus a thin
    /// "arm" bar 3 px tall, 6.5 px above the disc (wider than the closing
    /// bridges); pixel noise of +-0.01 from a fixed hash.
    fn scene(frames: usize) -> (Vec<Image>, Vec<Vec<bool>>, Image) {
        let noise = |x: usize, y: usize, f: usize, c: usize| {
            let h = (x * 73856093) ^ (y * 19349663) ^ (f * 83492791) ^ (c * 2654435761);
            ((h % 1000) as f32 / 1000.0 - 0.5) * 0.02
        };
        let background = |x: usize, y: usize| {
            let checker = if (x / 8 + y / 8) % 2 == 0 { 0.05 } else { 0.0 };
            [
                0.3 + 0.4 * x as f32 / W as f32 + checker,
                0.5 + 0.2 * y as f32 / H as f32,
                0.6 - checker,
            ]
        };
        let plate_data = (0..W * H)
            .map(|p| {
                let b = background(p % W, p / W);
                [b[0], b[1], b[2], 1.0]
            })
            .collect();
        let mut images = Vec::new();
        let mut truth = Vec::new();
        for f in 0..frames {
            let cx = 15.0 + 66.0 * f as f32 / (frames - 1) as f32;
            let cy = 32.0;
            let mut data = Vec::with_capacity(W * H);
            let mut inside = Vec::with_capacity(W * H);
            for y in 0..H {
                for x in 0..W {
                    let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                    let disc = (px - cx).powi(2) + (py - cy).powi(2) <= 100.0;
                    let arm = (py - (cy - 18.0)).abs() <= 1.5 && (px - cx).abs() <= 12.0;
                    let on = disc || arm;
                    let base = if on {
                        [0.8, 0.2 + 0.002 * x as f32, 0.1]
                    } else {
                        background(x, y)
                    };
                    let c: Vec<f32> = (0..3)
                        .map(|c| (base[c] + noise(x, y, f, c)).clamp(0.0, 1.0))
                        .collect();
                    data.push([c[0], c[1], c[2], 1.0]);
                    inside.push(on);
                }
            }
            images.push(Image::new(W, H, data).unwrap());
            truth.push(inside);
        }
        (images, truth, Image::new(W, H, plate_data).unwrap())
    }

    fn iou(mask: &[f32], truth: &[bool]) -> f64 {
        let inter = mask
            .iter()
            .zip(truth)
            .filter(|(m, t)| **m > 0.5 && **t)
            .count();
        let union = mask
            .iter()
            .zip(truth)
            .filter(|(m, t)| **m > 0.5 || **t)
            .count();
        inter as f64 / union.max(1) as f64
    }

    #[test]
    fn median_background_recovers_a_moving_subject() {
        let (frames, truth, _) = scene(9);
        let masks = BackgroundSubtraction::default().segment(&frames).unwrap();
        assert_eq!(masks.len(), 9);
        for (f, (m, t)) in masks.iter().zip(&truth).enumerate() {
            let i = iou(m, t);
            assert!(i > 0.95, "frame {f}: IoU {i}");
        }
        // The median is the background where the subject passes.
        let median = median_frame(&frames).unwrap();
        let (_, _, plate) = scene(2);
        let worst = median
            .data
            .iter()
            .zip(&plate.data)
            .map(|(a, b)| (0..3).map(|c| (a[c] - b[c]).abs()).fold(0.0, f32::max))
            .fold(0.0, f32::max);
        assert!(worst < 0.02, "median differs from the plate by {worst}");
    }

    #[test]
    fn a_clean_plate_works_from_one_frame_and_keeps_a_thin_arm() {
        let (frames, truth, plate) = scene(5);
        let seg = BackgroundSubtraction {
            background: Background::Plate(plate),
            ..Default::default()
        };
        let masks = seg.segment(&frames[2..3]).unwrap();
        assert!(iou(&masks[0], &truth[2]) > 0.95);
        // The 3 px arm survives the opening (a pixel on it, away from the disc).
        let cx = 15.0 + 66.0 * 2.0 / 4.0;
        let (x, y) = ((cx + 11.0) as usize, 14usize);
        assert!(truth[2][x + W * y] && masks[0][x + W * y] > 0.5);
    }

    #[test]
    fn chroma_key_separates_a_subject_from_a_green_screen() {
        let green = [0.0, 0.69, 0.25];
        let mut data = vec![[green[0], green[1], green[2], 1.0]; W * H];
        let mut truth = vec![false; W * H];
        for y in 20..40 {
            for x in 30..60 {
                data[x + W * y] = [0.7, 0.5, 0.4, 1.0];
                truth[x + W * y] = true;
            }
        }
        // A speck of three pixels that differs from the key is dropped.
        data[5 + W * 5] = [0.9, 0.1, 0.1, 1.0];
        let frame = Image::new(W, H, data).unwrap();
        let masks = ChromaKey::new(green).segment(&[frame]).unwrap();
        assert!(iou(&masks[0], &truth) > 0.99);
        assert_eq!(masks[0][5 + W * 5], 0.0);
        assert_eq!(
            parse_key("#00b040").unwrap(),
            [0.0, 176.0 / 255.0, 64.0 / 255.0]
        );
        assert!(parse_key("00b04").is_err() && parse_key("zzzzzz").is_err());
        assert_eq!(from_spec("key=00b040").unwrap().name(), "chroma-key");
        assert_eq!(from_spec("median").unwrap().name(), "median-background");
        for bad in ["mean", "key", "median=3", "plate"] {
            assert!(matches!(from_spec(bad), Err(Error::Input(_))), "{bad}");
        }
        assert!(from_spec("plate=/nonexistent/plate.png").is_err());
    }

    #[test]
    fn deterministic_across_thread_counts() {
        let (frames, _, _) = scene(5);
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| BackgroundSubtraction::default().segment(&frames).unwrap())
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn bad_input_is_refused_with_reasons() {
        let (frames, _, plate) = scene(4);
        let median = BackgroundSubtraction::default();
        let err = |r: Result<Vec<Vec<f32>>>| match r {
            Err(Error::Input(m)) => m,
            other => panic!("expected an input error, got {other:?}"),
        };
        assert!(err(median.segment(&frames[..2])).contains("at least 3 frames"));
        let mut odd = frames.clone();
        odd[1] = Image::filled(W, H + 1, [0.0, 0.0, 0.0, 1.0]).unwrap();
        assert!(err(median.segment(&odd)).contains("frame 1 is 96x65"));
        let mut nan = frames.clone();
        nan[2].data[7][1] = f32::NAN;
        assert!(err(median.segment(&nan)).contains("frame 2 has a non-finite colour"));
        // A subject that never moves becomes the median background: the
        // error says no subject was found and what to do.
        let still = vec![frames[0].clone(); 4];
        assert!(err(median.segment(&still)).contains("no subject in frame 0"));
        let small_plate = Image::filled(W - 1, H, [0.0; 4]).unwrap();
        let plated = BackgroundSubtraction {
            background: Background::Plate(small_plate),
            ..Default::default()
        };
        assert!(err(plated.segment(&frames)).contains("clean plate is 95x64"));
        let bad_threshold = BackgroundSubtraction {
            background: Background::Plate(plate),
            threshold: -1.0,
            ..Default::default()
        };
        assert!(err(bad_threshold.segment(&frames)).contains("threshold"));
        assert!(err(ChromaKey::new([2.0, 0.0, 0.0]).segment(&frames)).contains("key colour"));
    }
}
