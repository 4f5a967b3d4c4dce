//! Colour spaces: sRGB (IEC 61966-2-1 transfer curve), linear sRGB (Rec.
//! 709 primaries, D65) and CIE 1976 L*a*b* relative to D65. The model-sheet
//! palette (paper 003, Sec. 4) clusters colours in CIELAB and reports palette
//! errors as CIELAB delta E.
//!
//! All arithmetic runs in `f64` and rounds to `f32` once. The transfer
//! curve is extended to negative values by odd symmetry so that
//! out-of-gamut linear values survive a round trip. The XYZ white point is
//! the sum of the sRGB matrix rows (X_n = 0.95047, Y_n = 1, Z_n = 1.08883),
//! so sRGB white maps to exactly L* = 100, a* = b* = 0.

use std::sync::OnceLock;

use glam::{DMat3, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::Image;

/// The colour space an [`Image`]'s RGB values are in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ColourSpace {
    /// Gamma-encoded sRGB in [0, 1] (what PNG files and drawings hold).
    Srgb,
    /// Linear-light sRGB (what Blender's colour attributes and renders hold).
    Linear,
    /// CIELAB, D65: channels (L* in [0, 100], a*, b*).
    Lab,
}

/// sRGB transfer curve decode of one channel (IEC 61966-2-1).
pub fn srgb_to_linear(c: f32) -> f32 {
    let c = c as f64;
    let a = c.abs();
    let l = if a <= 0.04045 {
        a / 12.92
    } else {
        ((a + 0.055) / 1.055).powf(2.4)
    };
    (l.copysign(c)) as f32
}

/// sRGB transfer curve encode of one channel (IEC 61966-2-1).
pub fn linear_to_srgb(l: f32) -> f32 {
    let l = l as f64;
    let a = l.abs();
    let c = if a <= 0.003_130_8 {
        12.92 * a
    } else {
        1.055 * a.powf(1.0 / 2.4) - 0.055
    };
    (c.copysign(l)) as f32
}

/// XYZ from linear sRGB (IEC 61966-2-1, D65), rows X, Y, Z.
fn xyz_from_linear() -> DMat3 {
    DMat3::from_cols_array(&[
        0.412_456_4,
        0.212_672_9,
        0.019_333_9, // column R
        0.357_576_1,
        0.715_152_2,
        0.119_192_0, // column G
        0.180_437_5,
        0.072_175_0,
        0.950_304_1, // column B
    ])
}

fn linear_from_xyz() -> DMat3 {
    static INV: OnceLock<DMat3> = OnceLock::new();
    *INV.get_or_init(|| xyz_from_linear().inverse())
}

fn white() -> DVec3 {
    xyz_from_linear() * DVec3::ONE
}

const DELTA: f64 = 6.0 / 29.0;

fn lab_f(t: f64) -> f64 {
    if t > DELTA * DELTA * DELTA {
        t.cbrt()
    } else {
        t / (3.0 * DELTA * DELTA) + 4.0 / 29.0
    }
}

fn lab_f_inv(f: f64) -> f64 {
    if f > DELTA {
        f * f * f
    } else {
        3.0 * DELTA * DELTA * (f - 4.0 / 29.0)
    }
}

/// CIELAB (D65) of a linear sRGB colour.
pub fn linear_to_lab(rgb: [f32; 3]) -> [f32; 3] {
    let xyz = xyz_from_linear() * DVec3::new(rgb[0] as f64, rgb[1] as f64, rgb[2] as f64) / white();
    let (fx, fy, fz) = (lab_f(xyz.x), lab_f(xyz.y), lab_f(xyz.z));
    [
        (116.0 * fy - 16.0) as f32,
        (500.0 * (fx - fy)) as f32,
        (200.0 * (fy - fz)) as f32,
    ]
}

/// Linear sRGB of a CIELAB (D65) colour (may fall outside [0, 1]).
pub fn lab_to_linear(lab: [f32; 3]) -> [f32; 3] {
    let fy = (lab[0] as f64 + 16.0) / 116.0;
    let fx = fy + lab[1] as f64 / 500.0;
    let fz = fy - lab[2] as f64 / 200.0;
    let xyz = DVec3::new(lab_f_inv(fx), lab_f_inv(fy), lab_f_inv(fz)) * white();
    let rgb = linear_from_xyz() * xyz;
    [rgb.x as f32, rgb.y as f32, rgb.z as f32]
}

/// CIELAB (D65) of a gamma-encoded sRGB colour.
pub fn srgb_to_lab(rgb: [f32; 3]) -> [f32; 3] {
    linear_to_lab(rgb.map(srgb_to_linear))
}

/// Gamma-encoded sRGB of a CIELAB (D65) colour.
pub fn lab_to_srgb(lab: [f32; 3]) -> [f32; 3] {
    lab_to_linear(lab).map(linear_to_srgb)
}

/// CIE 1976 colour difference (Euclidean distance in CIELAB).
pub fn delta_e76(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d: f64 = (0..3).map(|i| (a[i] as f64 - b[i] as f64).powi(2)).sum();
    d.sqrt() as f32
}

/// Converts the RGB channels of every pixel from `from` to `to`; alpha is
/// copied unchanged. Per-pixel, so the result does not depend on threads.
pub fn convert(image: &Image, from: ColourSpace, to: ColourSpace) -> Image {
    use ColourSpace::*;
    let f = |rgb: [f32; 3]| -> [f32; 3] {
        match (from, to) {
            (a, b) if a == b => rgb,
            (Srgb, Linear) => rgb.map(srgb_to_linear),
            (Linear, Srgb) => rgb.map(linear_to_srgb),
            (Srgb, Lab) => srgb_to_lab(rgb),
            (Linear, Lab) => linear_to_lab(rgb),
            (Lab, Srgb) => lab_to_srgb(rgb),
            (Lab, Linear) => lab_to_linear(rgb),
            _ => rgb,
        }
    };
    Image {
        width: image.width,
        height: image.height,
        data: image
            .data
            .par_iter()
            .map(|p| {
                let [r, g, b] = f([p[0], p[1], p[2]]);
                [r, g, b, p[3]]
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close3(a: [f32; 3], b: [f32; 3], tol: f32) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() <= tol)
    }

    #[test]
    fn transfer_curve_known_values_and_round_trip() {
        assert_eq!(srgb_to_linear(0.0), 0.0);
        assert!((srgb_to_linear(1.0) - 1.0).abs() < 1e-7);
        // (0.5 + 0.055) / 1.055)^2.4 = 0.214041140...
        assert!((srgb_to_linear(0.5) - 0.214_041_14).abs() < 1e-7);
        assert!((srgb_to_linear(0.04) - 0.04 / 12.92).abs() < 1e-9);
        assert!((linear_to_srgb(0.214_041_14) - 0.5).abs() < 1e-6);
        for i in -20..=120 {
            let c = i as f32 / 100.0;
            assert!((linear_to_srgb(srgb_to_linear(c)) - c).abs() < 1e-6, "{c}");
        }
    }

    #[test]
    fn cielab_known_values() {
        // Reference values: Lindbloom's calculator, sRGB, D65, 2 degrees.
        assert!(close3(
            srgb_to_lab([1.0, 1.0, 1.0]),
            [100.0, 0.0, 0.0],
            1e-4
        ));
        assert!(close3(srgb_to_lab([0.0, 0.0, 0.0]), [0.0, 0.0, 0.0], 1e-6));
        assert!(close3(
            srgb_to_lab([1.0, 0.0, 0.0]),
            [53.2408, 80.0925, 67.2032],
            2e-3
        ));
        assert!(close3(
            srgb_to_lab([0.0, 1.0, 0.0]),
            [87.7347, -86.1827, 83.1793],
            2e-3
        ));
        assert!(close3(
            srgb_to_lab([0.0, 0.0, 1.0]),
            [32.2970, 79.1875, -107.8602],
            2e-3
        ));
        // Neutral greys have a* = b* = 0 and L* from Y alone.
        let g = srgb_to_lab([0.5, 0.5, 0.5]);
        assert!(close3(g, [53.3890, 0.0, 0.0], 2e-3), "{g:?}");
        // Dark colours use the linear segment of f.
        let d = linear_to_lab([0.001, 0.001, 0.001]);
        assert!((d[0] - 0.903_296_3 * 1.0).abs() < 1e-3, "{d:?}");
    }

    #[test]
    fn cielab_round_trips() {
        for &rgb in &[
            [0.2f32, 0.7, 0.1],
            [0.9, 0.05, 0.5],
            [0.0, 0.0, 0.0],
            [1.0, 1.0, 1.0],
            [0.01, 0.002, 0.03],
        ] {
            assert!(
                close3(lab_to_linear(linear_to_lab(rgb)), rgb, 1e-5),
                "{rgb:?}"
            );
            assert!(close3(lab_to_srgb(srgb_to_lab(rgb)), rgb, 1e-5), "{rgb:?}");
        }
        assert!((delta_e76([50.0, 10.0, 0.0], [50.0, 13.0, 4.0]) - 5.0).abs() < 1e-6);
    }

    #[test]
    fn image_conversion_keeps_alpha() {
        let img = Image::new(2, 1, vec![[1.0, 0.0, 0.0, 0.25], [0.5, 0.5, 0.5, 1.0]]).unwrap();
        let lab = convert(&img, ColourSpace::Srgb, ColourSpace::Lab);
        assert_eq!(lab.data[0][3], 0.25);
        assert!((lab.data[0][0] - 53.2408).abs() < 2e-3);
        let back = convert(&lab, ColourSpace::Lab, ColourSpace::Srgb);
        for (a, b) in back.data.iter().zip(&img.data) {
            assert!((0..4).all(|i| (a[i] - b[i]).abs() < 1e-5));
        }
    }
}
