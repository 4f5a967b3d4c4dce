//! Provider interfaces for the pretrained networks the papers lean on
//! (DESIGN.md section 5). The core never loads weights: a provider is either
//! a classical default that ships with the core, or an adapter the user
//! supplies (Python callables in `addon/providers/`, reached through the
//! binding). Every provider states its contract here; pipelines validate
//! what a provider returns before using it, and report a malformed answer
//! as [`crate::error::Error::Provider`].

pub mod dark_strokes;
pub mod quadratic_score;
pub mod segment;

use crate::error::Result;
use crate::image::Image;

/// A line extractor (model sheets, Sec. 4: the paper uses Informative
/// Drawings). Contract: given an sRGB drawing, return one value per pixel in
/// [0, 1], row-major like the image, where 1 means "this pixel is a
/// view-dependent line" and 0 "it is not". Pipelines threshold the map at
/// 0.5 and clean it with morphology themselves.
pub trait LinesProvider: Send + Sync {
    /// A short name for reports ("dark-strokes", "informative-drawings").
    fn name(&self) -> &str;
    /// The line map of `image` (width * height values in [0, 1]).
    fn lines(&self, image: &Image) -> Result<Vec<f32>>;
}

/// A video-diffusion score (RfM Eq. 1 and S2: the paper uses ModelScope
/// text-to-video). Contract: given `frames` (sRGB, all the same size, values
/// in [0, 1]), a prompt, a negative prompt, a diffusion time `t` in (0, 1)
/// and a classifier-free guidance scale, return d loss / d frames: one RGB
/// gradient per pixel per frame, in the frames' layout
/// (`[frame][pixel][channel]`, flattened). For SDS this is
/// `w(t) (eps_hat(x_t, t) - eps)` pulled back through the encoder; the
/// pipeline scales it by its own weight and never differentiates through it.
pub trait ScoreProvider: Send + Sync {
    /// A short name for reports ("modelscope-t2v", "quadratic-test").
    fn name(&self) -> &str;
    /// d loss / d frames, `frames.len() * width * height * 3` values.
    fn score(
        &self,
        frames: &[Image],
        prompt: &str,
        negative_prompt: &str,
        t: f32,
        guidance_scale: f32,
    ) -> Result<Vec<f32>>;
}

/// A foreground segmenter for plain footage (SFG and MorphGS take masks
/// with their videos; real footage comes without them). Contract: given
/// the frames of one fixed camera (sRGB-encoded, values in [0, 1], all the
/// same size), return one mask per frame, `width * height` values in
/// [0, 1] row-major like the images, 1 where the subject is. An answer
/// with another count or size is a provider error; a frame where nothing
/// is found is an [`crate::error::Error::Input`] naming it. The classical
/// defaults are in [`segment`] (median-frame background subtraction, a
/// clean plate, a chroma key).
pub trait SegmentProvider: Send + Sync {
    /// A short name for reports ("median-background", "chroma-key").
    fn name(&self) -> &str;
    /// One mask per frame.
    fn segment(&self, frames: &[Image]) -> Result<Vec<Vec<f32>>>;
}
