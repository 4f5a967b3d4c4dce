//! Shape flow guidance (Sec. 4.1, Eq. 2-7).

use crate::error::Result;
use crate::mesh::TriMesh;

/// A rectified-flow shape generator conditioned on the video's frames
/// (the paper: TRELLIS). Contract (DESIGN.md section 5's one time
/// convention): a latent `x` of [`ShapeFlowProvider::dim`] values is noise
/// at `tau = 1` and a shape at `tau = 0`; [`ShapeFlowProvider::velocity`]
/// returns `dx / dtau` under frame `frame`'s conditioning (frame 0 is the
/// static mesh's frame); [`ShapeFlowProvider::decode`] turns a latent into a
/// triangle mesh in the static mesh's object space, posed like frame 0's
/// root (local deformation only, as the paper's guidance is).
pub trait ShapeFlowProvider: Send + Sync {
    /// A short name for reports ("guidance-meshes", "trellis").
    fn name(&self) -> &str;
    /// Number of frames the provider conditions on (the video's).
    fn frames(&self) -> usize;
    /// Latent dimension.
    fn dim(&self) -> usize;
    /// `dx / dtau` at `(x, tau)` for frame `frame`.
    fn velocity(&self, x: &[f32], tau: f32, frame: usize) -> Result<Vec<f32>>;
    /// The mesh a latent stands for.
    fn decode(&self, x: &[f32]) -> Result<TriMesh>;
}
