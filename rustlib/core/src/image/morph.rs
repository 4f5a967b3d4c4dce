//! Binary morphology on [`Mask`]s: dilation, erosion, opening and closing
//! with disk or square footprints. The model-sheet line extractor (paper
//! 003, Sec. 4, classical default) cleans dark strokes with these.
//!
//! Borders follow `skimage.morphology.binary_erosion` / `binary_dilation`:
//! pixels outside the image count as set for erosion and as unset for
//! dilation, so a shape touching the border is not eaten from outside.
//! Footprints are symmetric, so dilation needs no reflection.
//!
//! Each footprint is a list of row spans; each output row ORs (or ANDs) the
//! spans of the input rows it covers, using per-row prefix counts, so the
//! cost is `O(width * height * rows of the footprint)` whatever the radius.
//! Rows are computed in parallel; every output pixel is a pure function of
//! the input, so results do not depend on threads.

use rayon::prelude::*;

use super::Mask;
use crate::error::{Error, Result};

/// A symmetric structuring element centred on the pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Footprint {
    /// Offsets (dx, dy) with `dx^2 + dy^2 <= radius^2` (skimage's `disk`).
    Disk { radius: usize },
    /// A `width x width` square; `width` must be odd so it has a centre.
    Square { width: usize },
}

impl Footprint {
    /// Row spans `(dy, h)`: the footprint holds `(dx, dy)` for `|dx| <= h`.
    fn spans(&self) -> Result<Vec<(i64, i64)>> {
        match *self {
            Footprint::Disk { radius } => {
                let r = radius as i64;
                if r > 1 << 15 {
                    return Err(Error::input(format!("disk radius {radius} is too large")));
                }
                Ok((-r..=r)
                    .map(|dy| (dy, ((r * r - dy * dy) as f64).sqrt().floor() as i64))
                    .collect())
            }
            Footprint::Square { width } => {
                if width % 2 == 0 || width > 1 << 16 {
                    return Err(Error::input(format!(
                        "square footprint width must be odd (so it has a centre pixel) and <= 65536, got {width}"
                    )));
                }
                let h = (width / 2) as i64;
                Ok((-h..=h).map(|dy| (dy, h)).collect())
            }
        }
    }

    /// Every offset (dx, dy) of the footprint (for the reference twins).
    pub fn offsets(&self) -> Result<Vec<(i64, i64)>> {
        Ok(self
            .spans()?
            .into_iter()
            .flat_map(|(dy, h)| (-h..=h).map(move |dx| (dx, dy)))
            .collect())
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Op {
    Dilate,
    Erode,
}

fn apply(mask: &Mask, footprint: Footprint, op: Op) -> Result<Mask> {
    let spans = footprint.spans()?;
    let (w, h) = (mask.width, mask.height);
    // prefix[y * (w + 1) + x] = number of set pixels in row y before column x.
    let mut prefix = vec![0u32; (w + 1) * h];
    prefix
        .par_chunks_mut(w + 1)
        .zip(mask.data.par_chunks(w))
        .for_each(|(p, row)| {
            for x in 0..w {
                p[x + 1] = p[x] + row[x] as u32;
            }
        });
    let mut out = vec![0u8; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row_out)| {
        // Dilation starts unset and ORs; erosion starts set and ANDs.
        row_out.fill((op == Op::Erode) as u8);
        for &(dy, half) in &spans {
            let yy = y as i64 + dy;
            if yy < 0 || yy >= h as i64 {
                continue; // outside: unset for dilation, set for erosion
            }
            let p = &prefix[yy as usize * (w + 1)..(yy as usize + 1) * (w + 1)];
            for (x, o) in row_out.iter_mut().enumerate() {
                let lo = (x as i64 - half).max(0) as usize;
                let hi = (x as i64 + half + 1).min(w as i64) as usize;
                let set = p[hi] - p[lo];
                match op {
                    Op::Dilate => *o |= (set > 0) as u8,
                    Op::Erode => *o &= (set as usize == hi - lo) as u8,
                }
            }
        }
    });
    Ok(Mask {
        width: w,
        height: h,
        data: out,
    })
}

/// Dilation: a pixel is set when any footprint offset lands on a set pixel.
pub fn dilate(mask: &Mask, footprint: Footprint) -> Result<Mask> {
    apply(mask, footprint, Op::Dilate)
}

/// Erosion: a pixel is set when every footprint offset lands on a set pixel
/// or outside the image.
pub fn erode(mask: &Mask, footprint: Footprint) -> Result<Mask> {
    apply(mask, footprint, Op::Erode)
}

/// Opening (erode, then dilate): removes specks smaller than the footprint.
pub fn open(mask: &Mask, footprint: Footprint) -> Result<Mask> {
    dilate(&erode(mask, footprint)?, footprint)
}

/// Closing (dilate, then erode): fills gaps and holes smaller than the footprint.
pub fn close(mask: &Mask, footprint: Footprint) -> Result<Mask> {
    erode(&dilate(mask, footprint)?, footprint)
}

/// Brute-force twin of [`dilate`] / [`erode`] for tests.
pub fn morph_reference(mask: &Mask, footprint: Footprint, dilation: bool) -> Result<Mask> {
    let offsets = footprint.offsets()?;
    let (w, h) = (mask.width as i64, mask.height as i64);
    let mut out = vec![0u8; mask.data.len()];
    for y in 0..h {
        for x in 0..w {
            let hit = |&(dx, dy): &(i64, i64)| {
                let (xx, yy) = (x + dx, y + dy);
                if xx < 0 || yy < 0 || xx >= w || yy >= h {
                    !dilation
                } else {
                    mask.data[(xx + w * yy) as usize] == 1
                }
            };
            let v = if dilation {
                offsets.iter().any(hit)
            } else {
                offsets.iter().all(hit)
            };
            out[(x + w * y) as usize] = v as u8;
        }
    }
    Ok(Mask {
        width: mask.width,
        height: mask.height,
        data: out,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_mask(seed: u64, w: usize, h: usize, p: f64) -> Mask {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Mask::new(w, h, (0..w * h).map(|_| rng.random_bool(p) as u8).collect()).unwrap()
    }

    #[test]
    fn disk_matches_skimage_disk_shape() {
        // skimage.morphology.disk(2) has 13 pixels; disk(3) has 29.
        assert_eq!(Footprint::Disk { radius: 2 }.offsets().unwrap().len(), 13);
        assert_eq!(Footprint::Disk { radius: 3 }.offsets().unwrap().len(), 29);
        assert_eq!(Footprint::Square { width: 3 }.offsets().unwrap().len(), 9);
        assert!(Footprint::Square { width: 4 }.offsets().is_err());
    }

    #[test]
    fn fast_matches_brute_force() {
        for (seed, fp) in [
            (1, Footprint::Disk { radius: 0 }),
            (2, Footprint::Disk { radius: 2 }),
            (3, Footprint::Disk { radius: 5 }),
            (4, Footprint::Square { width: 3 }),
            (5, Footprint::Square { width: 7 }),
        ] {
            for p in [0.1, 0.5, 0.9] {
                let m = random_mask(seed, 23, 17, p);
                assert_eq!(
                    dilate(&m, fp).unwrap(),
                    morph_reference(&m, fp, true).unwrap(),
                    "{fp:?} {p}"
                );
                assert_eq!(
                    erode(&m, fp).unwrap(),
                    morph_reference(&m, fp, false).unwrap(),
                    "{fp:?} {p}"
                );
            }
        }
    }

    #[test]
    fn opening_removes_specks_and_closing_fills_gaps() {
        let mut m = Mask::empty(20, 20).unwrap();
        for y in 4..16 {
            for x in 4..16 {
                m.data[x + 20 * y] = 1;
            }
        }
        m.data[21] = 1; // a speck at (1, 1)
        m.data[10 + 20 * 10] = 0; // a pinhole
        let fp = Footprint::Disk { radius: 1 };
        let o = open(&m, fp).unwrap();
        assert_eq!(o.data[21], 0);
        assert_eq!(o.data[5 + 20 * 5], 1);
        let c = close(&m, fp).unwrap();
        assert_eq!(c.data[10 + 20 * 10], 1);
        assert_eq!(c.data[21], 1);
        // Erosion keeps a full image full: outside counts as set.
        let full = Mask::new(5, 4, vec![1; 20]).unwrap();
        assert_eq!(erode(&full, Footprint::Square { width: 3 }).unwrap(), full);
    }
}
