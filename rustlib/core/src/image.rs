//! 2D images and the raster algorithms of the model-sheet pipeline (paper
//! 003): colour spaces, binary morphology, exact distance transforms, 2D
//! thinning, connected components, bilinear sampling, and cubic B-spline
//! free-form warps (Eq. 6-7) with their backward passes.
//!
//! Conventions (DESIGN.md section 3): row 0 is the top of the image; pixel
//! (x, y) covers `[x, x + 1) x [y, y + 1)` in continuous pixel coordinates,
//! so its centre sits at `(x + 0.5, y + 0.5)`. Storage is row-major, x
//! fastest: `index = x + width * y`.
//!
//! The external `image` crate (file decoding) is reached as `::image`; this
//! module is `crate::image`.

pub mod colour;
pub mod components;
pub mod distance;
pub mod morph;
pub mod sample;
pub mod thin;
pub mod warp;

use crate::error::{Error, Result};
use crate::real::Real;

pub use colour::{
    convert, delta_e76, lab_to_linear, lab_to_srgb, linear_to_lab, linear_to_srgb, srgb_to_lab,
    srgb_to_linear, ColourSpace,
};
pub use components::{label_components, label_components_reference, Components, Connectivity};
pub use distance::{distance_transform, distance_transform_reference, DistanceMap};
pub use morph::{close, dilate, erode, morph_reference, open, Footprint};
pub use sample::{sample_bilinear, sample_bilinear_backward, Sample};
pub use thin::thin_zhang;
pub use warp::{warp_image, warp_image_backward, BsplineGrid, WarpSaved};

fn check_size(width: usize, height: usize, len: usize, per_pixel: usize, what: &str) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(Error::input(format!(
            "{what} must be at least 1x1 pixels, got {width}x{height}"
        )));
    }
    let need = width
        .checked_mul(height)
        .and_then(|n| n.checked_mul(per_pixel))
        .ok_or_else(|| {
            Error::input(format!(
                "{what} of {width}x{height} pixels overflows the address space"
            ))
        })?;
    if len != need {
        return Err(Error::input(format!(
            "{what} of {width}x{height} pixels needs {need} values, got {len}"
        )));
    }
    Ok(())
}

/// An RGBA image of `f32` values, row 0 at the top. Which colour space the
/// RGB values are in is the caller's to track (see [`colour`]); alpha is
/// straight (not premultiplied) coverage in [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    /// Row-major pixels, x fastest.
    pub data: Vec<[f32; 4]>,
}

impl Image {
    /// Validates and builds an image; every value must be finite.
    pub fn new(width: usize, height: usize, data: Vec<[f32; 4]>) -> Result<Self> {
        check_size(width, height, data.len(), 1, "image")?;
        if let Some(i) = data.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
            return Err(Error::input(format!(
                "image pixel ({}, {}) has a non-finite value {:?}",
                i % width,
                i / width,
                data[i]
            )));
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// An image with every pixel set to `rgba`.
    pub fn filled(width: usize, height: usize, rgba: [f32; 4]) -> Result<Self> {
        let n = width.checked_mul(height).unwrap_or(0);
        Self::new(width, height, vec![rgba; n])
    }

    /// Pixel (x, y); the caller keeps coordinates in range.
    #[inline]
    pub fn pixel(&self, x: usize, y: usize) -> [f32; 4] {
        self.data[x + self.width * y]
    }

    /// The alpha channel as a mask: set where alpha > `threshold`.
    pub fn alpha_mask(&self, threshold: f32) -> Mask {
        Mask {
            width: self.width,
            height: self.height,
            data: self.data.iter().map(|p| (p[3] > threshold) as u8).collect(),
        }
    }

    /// The image as a 4-channel raster of `T` (for differentiable ops).
    pub fn to_raster<T: Real>(&self) -> Raster<T> {
        Raster {
            width: self.width,
            height: self.height,
            channels: 4,
            data: self
                .data
                .iter()
                .flat_map(|p| p.map(|v| T::of(v as f64)))
                .collect(),
        }
    }

    /// Builds an image from a 4-channel raster.
    pub fn from_raster<T: Real>(raster: &Raster<T>) -> Result<Self> {
        if raster.channels != 4 {
            return Err(Error::input(format!(
                "an RGBA image needs 4 channels, the raster has {}",
                raster.channels
            )));
        }
        let data = raster
            .data
            .chunks_exact(4)
            .map(|c| {
                [
                    c[0].to64() as f32,
                    c[1].to64() as f32,
                    c[2].to64() as f32,
                    c[3].to64() as f32,
                ]
            })
            .collect();
        Self::new(raster.width, raster.height, data)
    }
}

/// A binary image: 1 = set (foreground), 0 = unset; row 0 at the top.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    pub width: usize,
    pub height: usize,
    /// Row-major values in {0, 1}, x fastest.
    pub data: Vec<u8>,
}

impl Mask {
    /// Validates and builds a mask; values must be 0 or 1.
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<Self> {
        check_size(width, height, data.len(), 1, "mask")?;
        if let Some(i) = data.iter().position(|&v| v > 1) {
            return Err(Error::input(format!(
                "mask values must be 0 or 1, but pixel ({}, {}) holds {}",
                i % width,
                i / width,
                data[i]
            )));
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// A mask with every pixel unset.
    pub fn empty(width: usize, height: usize) -> Result<Self> {
        let n = width.checked_mul(height).unwrap_or(0);
        Self::new(width, height, vec![0; n])
    }

    /// A mask from booleans, row-major.
    pub fn from_bools(width: usize, height: usize, set: &[bool]) -> Result<Self> {
        Self::new(width, height, set.iter().map(|&b| b as u8).collect())
    }

    /// Whether (x, y) is set; the caller keeps coordinates in range.
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> bool {
        self.data[x + self.width * y] != 0
    }

    /// Number of set pixels.
    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&v| v != 0).count()
    }
}

/// A multi-channel image of `T`, channels interleaved per pixel
/// (`data[(x + width * y) * channels + c]`), row 0 at the top. The operand of
/// the differentiable ops, generic so gradient checks run in `f64`.
#[derive(Debug, Clone, PartialEq)]
pub struct Raster<T> {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data: Vec<T>,
}

impl<T: Real> Raster<T> {
    /// Validates and builds a raster; every value must be finite.
    pub fn new(width: usize, height: usize, channels: usize, data: Vec<T>) -> Result<Self> {
        if channels == 0 {
            return Err(Error::input("a raster needs at least one channel"));
        }
        check_size(width, height, data.len(), channels, "raster")?;
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            let p = i / channels;
            return Err(Error::input(format!(
                "raster pixel ({}, {}) channel {} is not finite",
                p % width,
                p / width,
                i % channels
            )));
        }
        Ok(Self {
            width,
            height,
            channels,
            data,
        })
    }

    /// A raster of zeros.
    pub fn zeros(width: usize, height: usize, channels: usize) -> Result<Self> {
        let n = width
            .checked_mul(height)
            .and_then(|n| n.checked_mul(channels))
            .unwrap_or(0);
        Self::new(width, height, channels, vec![T::zero(); n])
    }

    /// The values of pixel (x, y); the caller keeps coordinates in range.
    #[inline]
    pub fn pixel(&self, x: usize, y: usize) -> &[T] {
        let i = (x + self.width * y) * self.channels;
        &self.data[i..i + self.channels]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constructors_validate_with_named_culprits() {
        assert!(Image::new(0, 1, vec![]).is_err());
        assert!(Image::new(2, 1, vec![[0.0; 4]]).is_err());
        let e = Image::new(2, 1, vec![[0.0; 4], [0.0, f32::NAN, 0.0, 1.0]]).unwrap_err();
        assert!(e.to_string().contains("(1, 0)"), "{e}");
        let e = Mask::new(2, 2, vec![0, 1, 0, 7]).unwrap_err();
        assert!(e.to_string().contains("(1, 1)"), "{e}");
        assert!(Raster::<f64>::new(1, 1, 0, vec![]).is_err());
        assert!(Raster::<f64>::new(1, 1, 2, vec![0.0, f64::INFINITY]).is_err());
    }

    #[test]
    fn raster_round_trip_and_alpha_mask() {
        let img = Image::new(2, 1, vec![[0.1, 0.2, 0.3, 1.0], [0.5, 0.5, 0.5, 0.0]]).unwrap();
        let r: Raster<f64> = img.to_raster();
        assert_eq!(r.pixel(1, 0).len(), 4);
        assert_eq!(Image::from_raster(&r).unwrap(), img);
        assert_eq!(img.alpha_mask(0.5).data, vec![1, 0]);
    }
}
