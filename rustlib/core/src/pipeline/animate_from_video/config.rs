//! Settings of the animate-from-video pipeline. Defaults come from the SFG
//! paper (000) where it gives them (Sec. 4.1: lambda_1 = lambda_2 = 0.1;
//! Sec. 5: lambda_reg = 10, 200 epochs); the supplement's per-term weights
//! are not in our copy of the paper, so the remaining values are measured
//! choices, each documented with why.

use serde::{Deserialize, Serialize};

/// All settings, serialisable to and from JSON (`limber animate --config`).
/// Unknown fields are rejected so a typo is an error, not a silent default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Seed of every random draw (surface anchors, network initialisation,
    /// the shape flow's shared noise).
    pub seed: u64,
    /// Optimisation epochs; each epoch is one step over all frames at once
    /// (Sec. 5 "Implementation details": 200 epochs, full-frame parallel).
    pub epochs: usize,
    /// Epochs (from the start) on which the silhouette is the soft
    /// silhouette: a wide basin while the root is still far off; the
    /// antialiased silhouette (exact edges) after.
    pub soft_epochs: usize,
    /// Soft-silhouette sharpness (squared pixels).
    pub soft_sigma: f32,

    // --- Eq. 12 ---
    /// lambda_reg on L_joint + L_arap + L_nc (Sec. 5: 10).
    pub lambda_reg: f32,
    /// Weight of the silhouette part of L_recon (mean squared error over
    /// pixels).
    pub w_silhouette: f32,
    /// Weight of the colour part of L_recon (mean squared error over pixels
    /// of premultiplied linear RGB). Colour carries the depth-order and limb
    /// cues silhouettes lack; the frames and the mesh colours must agree
    /// in colour space for it to help.
    pub w_colour: f32,
    /// Weight of Eq. 9's L_shape (when guidance is given).
    pub w_shape: f32,
    /// Inner weights of the regularisers under lambda_reg (each term is
    /// dimensionless: positions are divided by the mesh's bounding-box
    /// diagonal).
    pub w_joint: f32,
    pub w_arap: f32,
    pub w_normal: f32,

    // --- Eq. 9-11 ---
    /// Barycentric anchors sampled on the static mesh (Eq. 10).
    pub anchors: usize,
    /// Surface samples per guidance mesh for Eq. 9's mesh-to-point term.
    pub guidance_samples: usize,

    // --- Shape flow (Sec. 4.1, Eq. 2-7) ---
    /// Advection strength lambda_1 (Eq. 7: 0.1).
    pub lambda_advection: f32,
    /// Diffusion strength lambda_2 (Eq. 7: 0.1).
    pub lambda_diffusion: f32,
    /// Euler steps of the flow from noise to shape.
    pub flow_steps: usize,
    /// Eq. 7's coupled 2D field (true) or Eq. 3's 1D flow (false; Table 3's
    /// "w/o ADT" ablation).
    pub advection_diffusion: bool,

    // --- Post-skinning correction (Sec. 4.2) ---
    /// Use the correction network (false: plain LBS, Table 3's "w/o PSC").
    pub correction: bool,
    /// Hidden widths of the correction MLP.
    pub correction_hidden: Vec<usize>,
    /// NeRF positional-encoding frequencies of the rest position.
    pub correction_frequencies: usize,
    /// The network's output is this fraction of the mesh diagonal (a
    /// bounded correction: tanh output times this scale).
    pub correction_scale: f32,

    // --- Learning rates (Adam) ---
    /// Local joint rotations (radians per step, before Adam's normalising).
    pub lr_rotation: f64,
    /// Root rotation.
    pub lr_root_rotation: f64,
    /// Root translation, as a fraction of the mesh diagonal per step.
    pub lr_root_translation: f64,
    /// Correction network parameters.
    pub lr_correction: f64,
    /// Factor on every rate by the last epoch (linear decay).
    pub lr_final_factor: f64,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            seed: 0,
            epochs: 200,
            soft_epochs: 40,
            soft_sigma: 4.0,
            lambda_reg: 10.0,
            w_silhouette: 1.0,
            w_colour: 1.0,
            w_shape: 1.0,
            w_joint: 1.0,
            w_arap: 1.0,
            w_normal: 0.01,
            anchors: 4096,
            guidance_samples: 4096,
            lambda_advection: 0.1,
            lambda_diffusion: 0.1,
            flow_steps: 25,
            advection_diffusion: true,
            correction: true,
            correction_hidden: vec![64, 64],
            correction_frequencies: 4,
            correction_scale: 0.05,
            lr_rotation: 0.02,
            lr_root_rotation: 0.01,
            lr_root_translation: 0.005,
            lr_correction: 1e-3,
            lr_final_factor: 0.1,
        }
    }
}
