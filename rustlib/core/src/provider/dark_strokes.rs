//! The classical line extractor that ships with the core (DESIGN.md section
//! 5: "dark-stroke extraction with morphological clean-up"), the default
//! [`LinesProvider`] of the model-sheet decomposition (paper 003, Sec. 4,
//! where the paper uses Informative Drawings and then "morphological
//! operations as a post-processing step").
//!
//! A pixel is a stroke pixel when it is
//! 1. much darker than the lightest colour around it: its CIELAB L* lies at
//!    least `contrast_l_star` below the largest L* in a square window of
//!    radius `window_radius` (a grey-level dilation, so the "local flat
//!    colour" is the paper of the drawing or the fill a stroke is drawn on),
//!    or absolutely dark (`L* <= dark_l_star`) next to such a contrast;
//! 2. of low chroma (`C*ab <= max_chroma`): ink lines are black, grey or a
//!    dark desaturated tone, while dark fills that are strongly coloured are
//!    not strokes.
//!
//! The stroke mask is then cleaned ([`clean_line_mask`]): a closing with a
//! square bridges one- or two-pixel gaps in a stroke (a disk of radius 1 is
//! a plus and cannot bridge a gap in a stroke only 2 px thick), and connected components
//! smaller than `min_speck_px` (8-connected) are dropped as specks.
//!
//! Outlines on the silhouette are found like any other stroke: inside the
//! character they are darker than the fill next to them, and outside the
//! window sees the drawing's background (usually paper white). A stroke that
//! is wider than `2 * window_radius + 1` is a dark region, not a line, and its
//! interior is not marked (only the rim within `window_radius` of its edge).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::LinesProvider;
use crate::error::{Error, Result};
use crate::image::{close, label_components, srgb_to_lab, Connectivity, Footprint, Image, Mask};

/// Parameters of the dark-stroke extractor. Every default is this crate's
/// choice (the paper uses a learned extractor); each is documented with why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DarkStrokes {
    /// Half-size of the square window whose brightest pixel stands for the
    /// local flat colour. Default 4 px: lines of model sheets at 512-1024 px
    /// are 2-6 px wide, so a centre pixel of a line up to 8 px wide still
    /// sees the fill beside it.
    pub window_radius: usize,
    /// How much darker than the local flat colour a stroke pixel is, in L*.
    /// Default 25: antialiasing and noise change L* by a few units, a flat
    /// shadow tone next to its base by 10-20, a black ink line on a
    /// mid-tone fill by 40 or more.
    pub contrast_l_star: f32,
    /// A pixel this dark (L*) next to a contrast of `contrast_l_star / 2` is
    /// a stroke too, so lines drawn on dark fills are not missed. Default 20
    /// (near-black ink).
    pub dark_l_star: f32,
    /// Largest chroma `C*ab = sqrt(a*^2 + b*^2)` of a stroke pixel. Default
    /// 30: grey and desaturated dark inks pass, saturated fills do not.
    pub max_chroma: f32,
    /// Half-size of the square closing that bridges gaps (a
    /// `(2 r + 1)^2` square; 0 skips it). Default 1 px: bridges one-pixel
    /// gaps without merging strokes 3 px apart.
    pub close_radius: usize,
    /// Strokes with fewer pixels than this (8-connected) are dropped as
    /// specks. Default 8 px (a 3x3 blot is noise, not a line).
    pub min_speck_px: usize,
}

impl Default for DarkStrokes {
    fn default() -> Self {
        Self {
            window_radius: 4,
            contrast_l_star: 25.0,
            dark_l_star: 20.0,
            max_chroma: 30.0,
            close_radius: 1,
            min_speck_px: 8,
        }
    }
}

/// Cleans a binary line mask as the paper's post-process does: a closing
/// with a `(2 close_radius + 1)^2` square (0 skips it) bridges small gaps, then
/// 8-connected components with fewer than `min_speck_px` pixels are removed.
pub fn clean_line_mask(lines: &Mask, close_radius: usize, min_speck_px: usize) -> Result<Mask> {
    let closed = if close_radius > 0 {
        close(
            lines,
            Footprint::Square {
                width: 2 * close_radius + 1,
            },
        )?
    } else {
        lines.clone()
    };
    if min_speck_px <= 1 {
        return Ok(closed);
    }
    let comps = label_components(&closed, Connectivity::Eight);
    let data = comps
        .labels
        .iter()
        .map(|&c| {
            let keep = c != 0
                && comps
                    .sizes
                    .get(c as usize - 1)
                    .is_some_and(|&s| s >= min_speck_px);
            keep as u8
        })
        .collect();
    Mask::new(closed.width, closed.height, data)
}

/// Running maximum over `[i - r, i + r]` of one line of values (clamped at
/// the ends), written to `out`.
fn max_filter_line(values: &[f32], r: usize, out: &mut [f32]) {
    let n = values.len();
    for (i, o) in out.iter_mut().enumerate() {
        let lo = i.saturating_sub(r);
        let hi = (i + r + 1).min(n);
        *o = values[lo..hi]
            .iter()
            .fold(f32::NEG_INFINITY, |m, &v| m.max(v));
    }
}

/// Grey-level dilation of a `w x h` field by a `(2r + 1)^2` square
/// (separable: rows, then columns). Each output is a pure function of the
/// input, so the result does not depend on threads.
fn max_filter(field: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut rows = vec![0.0f32; w * h];
    rows.par_chunks_mut(w)
        .zip(field.par_chunks(w))
        .for_each(|(o, f)| max_filter_line(f, r, o));
    // Columns: transpose, filter rows, transpose back.
    let mut t = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            t[x * h + y] = rows[y * w + x];
        }
    }
    let mut tf = vec![0.0f32; w * h];
    tf.par_chunks_mut(h)
        .zip(t.par_chunks(h))
        .for_each(|(o, f)| max_filter_line(f, r, o));
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            out[y * w + x] = tf[x * h + y];
        }
    }
    out
}

impl DarkStrokes {
    fn validate(&self) -> Result<()> {
        let finite_pos = |v: f32, name: &str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::input(format!(
                    "dark strokes: {name} must be a finite number > 0, got {v}"
                )))
            }
        };
        finite_pos(self.contrast_l_star, "contrast_l_star")?;
        finite_pos(self.max_chroma, "max_chroma")?;
        if !(self.dark_l_star.is_finite() && (0.0..=100.0).contains(&self.dark_l_star)) {
            return Err(Error::input(format!(
                "dark strokes: dark_l_star must lie in [0, 100], got {}",
                self.dark_l_star
            )));
        }
        if self.window_radius == 0 || self.window_radius > 256 {
            return Err(Error::input(format!(
                "dark strokes: window_radius must lie in 1..=256 px, got {}",
                self.window_radius
            )));
        }
        if self.close_radius > 64 {
            return Err(Error::input(format!(
                "dark strokes: close_radius must be at most 64 px, got {}",
                self.close_radius
            )));
        }
        Ok(())
    }

    /// The binary stroke mask of an sRGB drawing (see the module docs).
    pub fn stroke_mask(&self, image: &Image) -> Result<Mask> {
        self.validate()?;
        let (w, h) = (image.width, image.height);
        if w == 0 || h == 0 || image.data.len() != w * h {
            return Err(Error::input(format!(
                "dark strokes: image of {w}x{h} pixels holds {} values",
                image.data.len()
            )));
        }
        if let Some(i) = image
            .data
            .iter()
            .position(|p| p.iter().any(|v| !v.is_finite()))
        {
            return Err(Error::input(format!(
                "dark strokes: pixel ({}, {}) is not finite",
                i % w,
                i / w
            )));
        }
        let lab: Vec<[f32; 3]> = image
            .data
            .par_iter()
            .map(|p| srgb_to_lab([p[0], p[1], p[2]]))
            .collect();
        let lightness: Vec<f32> = lab.iter().map(|c| c[0]).collect();
        let local_max = max_filter(&lightness, w, h, self.window_radius);
        let raw: Vec<u8> = lab
            .iter()
            .zip(&local_max)
            .map(|(c, &lmax)| {
                let chroma = (c[1] * c[1] + c[2] * c[2]).sqrt();
                let contrast = lmax - c[0];
                let dark = contrast >= self.contrast_l_star
                    || (c[0] <= self.dark_l_star && contrast >= 0.5 * self.contrast_l_star);
                (dark && chroma <= self.max_chroma) as u8
            })
            .collect();
        clean_line_mask(&Mask::new(w, h, raw)?, self.close_radius, self.min_speck_px)
    }
}

impl LinesProvider for DarkStrokes {
    fn name(&self) -> &str {
        "dark-strokes"
    }

    fn lines(&self, image: &Image) -> Result<Vec<f32>> {
        Ok(self
            .stroke_mask(image)?
            .data
            .into_iter()
            .map(f32::from)
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A light-grey page with a blue disc outlined in black (2 px), a black
    /// horizontal stroke across a yellow rectangle, an isolated 2x2 black
    /// speck, and a large black filled square (a dark region, not a line).
    fn drawing(n: usize) -> (Image, Mask) {
        let mut img = vec![[0.95f32, 0.95, 0.95, 1.0]; n * n];
        let mut truth = vec![0u8; n * n];
        let c = n as f32 * 0.3;
        let r = n as f32 * 0.2;
        for y in 0..n {
            for x in 0..n {
                let (fx, fy) = (x as f32 + 0.5, y as f32 + 0.5);
                let d = ((fx - c).powi(2) + (fy - c).powi(2)).sqrt();
                if d < r - 2.0 {
                    img[y * n + x] = [0.2, 0.4, 0.9, 1.0];
                } else if d < r {
                    img[y * n + x] = [0.05, 0.05, 0.05, 1.0];
                    truth[y * n + x] = 1;
                }
                // Yellow rectangle with a 2 px stroke through it.
                if (n * 6 / 10..n * 9 / 10).contains(&x) && (n / 10..n * 4 / 10).contains(&y) {
                    img[y * n + x] = [0.95, 0.85, 0.2, 1.0];
                    if (n / 4..n / 4 + 2).contains(&y) {
                        img[y * n + x] = [0.1, 0.1, 0.1, 1.0];
                        truth[y * n + x] = 1;
                    }
                }
            }
        }
        // A speck.
        for (x, y) in [(5, n - 6), (6, n - 6), (5, n - 5), (6, n - 5)] {
            img[y * n + x] = [0.0, 0.0, 0.0, 1.0];
        }
        // A 30 px dark square far from everything else.
        for y in n * 6 / 10..n * 6 / 10 + 30 {
            for x in n * 6 / 10..n * 6 / 10 + 30 {
                img[y * n + x] = [0.05, 0.05, 0.05, 1.0];
            }
        }
        (
            Image::new(n, n, img).unwrap(),
            Mask::new(n, n, truth).unwrap(),
        )
    }

    #[test]
    fn finds_outlines_and_strokes_drops_specks_and_dark_interiors() {
        let n = 128;
        let (img, truth) = drawing(n);
        let p = DarkStrokes::default();
        let map = p.lines(&img).unwrap();
        assert_eq!(map.len(), n * n);
        let found = |x: usize, y: usize| map[y * n + x] > 0.5;
        let (mut tp, mut fn_, mut fp) = (0, 0, 0);
        for y in 0..n {
            for x in 0..n {
                let t = truth.get(x, y);
                // Pixels of the dark square are scored separately below.
                let in_square = (n * 6 / 10..n * 6 / 10 + 30).contains(&x)
                    && (n * 6 / 10..n * 6 / 10 + 30).contains(&y);
                if in_square {
                    continue;
                }
                match (t, found(x, y)) {
                    (true, true) => tp += 1,
                    (true, false) => fn_ += 1,
                    (false, true) => fp += 1,
                    _ => {}
                }
            }
        }
        let recall = tp as f64 / (tp + fn_) as f64;
        let precision = tp as f64 / (tp + fp) as f64;
        assert!(recall > 0.98, "recall {recall}");
        assert!(precision > 0.95, "precision {precision}");
        // The speck is gone.
        assert!(!found(5, n - 6) && !found(6, n - 5));
        // The dark square's interior is not a line (only a rim of
        // window_radius px may be).
        let mid = n * 6 / 10 + 15;
        assert!(!found(mid, mid));
        // A saturated dark fill is not a stroke even next to light paper.
        let mut sat = vec![[0.95f32, 0.95, 0.95, 1.0]; 32 * 32];
        for p in sat.iter_mut().skip(32 * 10).take(32 * 3) {
            *p = [0.6, 0.0, 0.0, 1.0];
        }
        let m = p.lines(&Image::new(32, 32, sat).unwrap()).unwrap();
        assert!(m.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn closing_bridges_a_one_pixel_gap() {
        let n = 48;
        let mut img = vec![[0.9f32, 0.9, 0.9, 1.0]; n * n];
        for x in 5..40 {
            if x != 20 {
                for y in 20..22 {
                    img[y * n + x] = [0.0, 0.0, 0.0, 1.0];
                }
            }
        }
        let m = DarkStrokes::default()
            .stroke_mask(&Image::new(n, n, img).unwrap())
            .unwrap();
        assert!(m.get(20, 20) || m.get(20, 21));
        let raw = DarkStrokes {
            close_radius: 0,
            ..DarkStrokes::default()
        };
        let img2 = {
            let mut v = vec![[0.9f32, 0.9, 0.9, 1.0]; n * n];
            for x in 5..40 {
                if x != 20 {
                    for y in 20..22 {
                        v[y * n + x] = [0.0, 0.0, 0.0, 1.0];
                    }
                }
            }
            Image::new(n, n, v).unwrap()
        };
        let m2 = raw.stroke_mask(&img2).unwrap();
        assert!(!m2.get(20, 20) && !m2.get(20, 21));
    }

    #[test]
    fn rejects_bad_parameters() {
        let img = Image::filled(4, 4, [1.0; 4]).unwrap();
        for bad in [
            DarkStrokes {
                window_radius: 0,
                ..Default::default()
            },
            DarkStrokes {
                contrast_l_star: f32::NAN,
                ..Default::default()
            },
            DarkStrokes {
                max_chroma: -1.0,
                ..Default::default()
            },
        ] {
            assert!(matches!(bad.lines(&img), Err(Error::Input(_))));
        }
    }

    #[test]
    fn max_filter_matches_brute_force() {
        let (w, h, r) = (13usize, 9usize, 2usize);
        let f: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 23) as f32).collect();
        let fast = max_filter(&f, w, h, r);
        for y in 0..h {
            for x in 0..w {
                let mut m = f32::NEG_INFINITY;
                for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                    for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                        m = m.max(f[yy * w + xx]);
                    }
                }
                assert_eq!(fast[y * w + x], m);
            }
        }
    }
}
