//! 2D thinning: the Zhang-Suen ("A fast parallel algorithm for thinning
//! digital patterns", CACM 27(3), 1984) variant that scikit-image's default
//! 2D `skeletonize` runs, so both give the same pixels.
//!
//! Each iteration has two sub-iterations; in each, every set pixel whose
//! 8-neighbourhood code is deletable in that sub-iteration is removed, all
//! decisions taken on the image as it was at the start of the
//! sub-iteration (a parallel step). Iterations repeat until one removes
//! nothing. Pixels outside the image count as unset.
//!
//! The neighbourhood code sums `1` NW, `2` N, `4` NE, `8` E, `16` SE, `32`
//! S, `64` SW and `128` W for the set neighbours (N = row above). skimage's
//! deletion table differs from the textbook Zhang-Suen conditions on 25 of
//! the 256 codes (it is not mirror-symmetric), so it cannot be regenerated
//! from those conditions; the codes it deletes are listed below as data
//! and `tests/test_thinning_vs_skimage.py` checks the result against
//! skimage itself.

use rayon::prelude::*;

use super::Mask;
use crate::error::Result;

/// Codes deleted only in the first sub-iteration.
const FIRST_ONLY: [u8; 16] = [
    3, 6, 11, 12, 14, 131, 134, 143, 159, 161, 194, 198, 207, 227, 231, 243,
];
/// Codes deleted only in the second sub-iteration.
const SECOND_ONLY: [u8; 15] = [
    24, 26, 56, 62, 63, 96, 104, 108, 126, 176, 192, 224, 248, 249, 252,
];
/// Codes deleted in both sub-iterations.
const BOTH: [u8; 20] = [
    7, 10, 15, 28, 30, 31, 40, 60, 112, 120, 124, 130, 135, 160, 193, 195, 199, 225, 240, 241,
];

/// `DELETABLE[code]`: bit 0 = deletable in the first sub-iteration, bit 1 =
/// in the second.
const DELETABLE: [u8; 256] = {
    let mut t = [0u8; 256];
    let mut i = 0;
    while i < FIRST_ONLY.len() {
        t[FIRST_ONLY[i] as usize] = 1;
        i += 1;
    }
    i = 0;
    while i < SECOND_ONLY.len() {
        t[SECOND_ONLY[i] as usize] = 2;
        i += 1;
    }
    i = 0;
    while i < BOTH.len() {
        t[BOTH[i] as usize] = 3;
        i += 1;
    }
    t
};

/// Thins `mask` to a one-pixel-wide skeleton (see the module docs); equal
/// to `skimage.morphology.skeletonize(mask)` for 2D input.
pub fn thin_zhang(mask: &Mask) -> Result<Mask> {
    let (w, h) = (mask.width, mask.height);
    let pw = w + 2;
    // Padded copy: a one-pixel unset margin removes bounds checks.
    let mut cur = vec![0u8; pw * (h + 2)];
    for y in 0..h {
        cur[1 + pw * (y + 1)..1 + pw * (y + 1) + w].copy_from_slice(&mask.data[w * y..w * (y + 1)]);
    }
    let mut next = cur.clone();
    loop {
        let mut removed = false;
        for pass_bit in [1u8, 2u8] {
            let src = &cur;
            let any = next[pw..pw * (h + 1)]
                .par_chunks_mut(pw)
                .enumerate()
                .map(|(r, row)| {
                    let y = r + 1;
                    let mut any = false;
                    for (x, out) in row.iter_mut().enumerate().take(w + 1).skip(1) {
                        let i = x + pw * y;
                        if src[i] == 0 {
                            continue;
                        }
                        let code = src[i - pw - 1]
                            | src[i - pw] << 1
                            | src[i - pw + 1] << 2
                            | src[i + 1] << 3
                            | src[i + pw + 1] << 4
                            | src[i + pw] << 5
                            | src[i + pw - 1] << 6
                            | src[i - 1] << 7;
                        if DELETABLE[code as usize] & pass_bit != 0 {
                            *out = 0;
                            any = true;
                        }
                    }
                    any
                })
                .reduce(|| false, |a, b| a | b);
            removed |= any;
            cur.copy_from_slice(&next);
        }
        if !removed {
            break;
        }
    }
    let mut out = vec![0u8; w * h];
    for y in 0..h {
        out[w * y..w * (y + 1)].copy_from_slice(&cur[1 + pw * (y + 1)..1 + pw * (y + 1) + w]);
    }
    Mask::new(w, h, out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask_from(rows: &[&str]) -> Mask {
        let w = rows[0].len();
        Mask::new(
            w,
            rows.len(),
            rows.iter()
                .flat_map(|r| r.bytes().map(|b| (b == b'#') as u8))
                .collect(),
        )
        .unwrap()
    }

    #[test]
    fn table_is_disjoint_and_only_deletes_border_codes() {
        let mut seen = [false; 256];
        for &c in FIRST_ONLY.iter().chain(&SECOND_ONLY).chain(&BOTH) {
            assert!(!seen[c as usize], "code {c} listed twice");
            seen[c as usize] = true;
            // Never deletes an isolated pixel, an end of a line or an interior pixel.
            assert!((2..=6).contains(&c.count_ones()), "code {c}");
        }
    }

    #[test]
    fn skimage_docstring_ellipse() {
        // The example of skimage.morphology.skeletonize's docstring.
        let m = mask_from(&[
            "...###...",
            "..#####..",
            "..#####..",
            "..#####..",
            "..#####..",
            "..#####..",
            "..#####..",
            "..#####..",
            "...###...",
        ]);
        let expect = mask_from(&[
            ".........",
            ".........",
            ".........",
            "....#....",
            "....#....",
            "....#....",
            "....#....",
            ".........",
            ".........",
        ]);
        assert_eq!(thin_zhang(&m).unwrap(), expect);
    }

    #[test]
    fn thin_lines_stay_and_result_is_stable() {
        let m = mask_from(&["..........", ".########.", ".........."]);
        let s = thin_zhang(&m).unwrap();
        assert!(s.count() >= 6);
        assert_eq!(thin_zhang(&s).unwrap(), s);
        let blob = mask_from(&["#######", "#######", "#######", "#######", "#######"]);
        let s = thin_zhang(&blob).unwrap();
        assert!(s.count() >= 1 && s.count() < 10);
    }

    #[test]
    fn deterministic_across_thread_counts() {
        let w = 80;
        let data: Vec<u8> = (0..w * 60)
            .map(|i| (((i % w) / 7 + (i / w) / 5) % 3 != 0) as u8)
            .collect();
        let m = Mask::new(w, 60, data).unwrap();
        let run = |t| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| thin_zhang(&m).unwrap())
        };
        assert_eq!(run(1), run(2));
    }
}
