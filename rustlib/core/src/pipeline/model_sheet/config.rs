//! The model-sheet pipeline's settings: one section per stage, each with
//! the paper's defaults (documented in the stage's own module), plus the
//! switches for the ablations of Fig. 10-11.

use serde::{Deserialize, Serialize};

use super::{cameras, colouring, decals, decompose, deform, layers, warps};

/// Which optional stages run (the ablations of Fig. 10-11; both on in the
/// paper's method). The image-loss-only and consistency-only ablations of
/// Fig. 11 are `warps.lambda_cons = 0` and `warps.lambda_img = 0`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Stages {
    /// Jacobian-field mesh deformation (Sec. 5.2).
    pub deformation: bool,
    /// Deformable per-pixel camera rays (Sec. 5.3).
    pub ray_warps: bool,
}

impl Default for Stages {
    fn default() -> Self {
        Self {
            deformation: true,
            ray_warps: true,
        }
    }
}

/// Every setting of [`super::run`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Seed of every random draw (the ray-warp stage's surface samples).
    pub seed: u64,
    pub stages: Stages,
    pub decompose: decompose::DecomposeConfig,
    pub cameras: cameras::CameraConfig,
    pub deform: deform::DeformConfig,
    pub warps: warps::WarpConfig,
    pub colouring: colouring::ColouringConfig,
    pub decals: decals::DecalConfig,
    pub layers: layers::LayerConfig,
}

impl Config {
    /// Checks every stage's settings, as the stages do when they start, so
    /// a caller can refuse bad settings before reading any input. Stages
    /// without checkable settings (colouring, decals, layers) accept any.
    pub fn validate(&self) -> crate::error::Result<()> {
        self.decompose.validate()?;
        self.cameras.validate()?;
        self.deform.validate()?;
        self.warps.validate()?;
        Ok(())
    }
}
