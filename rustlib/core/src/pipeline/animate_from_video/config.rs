//! Settings of the animate-from-video pipeline. Defaults come from the SFG
//! paper (000) where it gives them (Sec. 4.1: lambda_1 = lambda_2 = 0.1;
//! Sec. 5: lambda_reg = 10, 200 epochs); the supplement's per-term weights
//! are not in our copy of the paper, so the remaining values are measured
//! choices, each documented with why.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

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
    /// antialiased silhouette (exact edges) after. Default 0: the root is
    /// initialised from the masks (centroid and area), which puts the mesh
    /// inside the antialiased silhouette's basin already; on the quadruped
    /// walk soft epochs cost 98% of the run time and lowered the final IoU.
    pub soft_epochs: usize,
    /// Soft-silhouette sharpness (squared pixels).
    pub soft_sigma: f32,
    /// Fit the joints' local rotations (and the correction). False: the
    /// root's motion alone (Eq. 8's `T0`), the rigid-only floor of the
    /// quality table, and what a prop that moves in one piece needs.
    pub local_motion: bool,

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
    /// Weight of Eq. 9's L_shape (when guidance is given). 100, measured on
    /// the cabinet of rigid parts with exact guidance: vertex error 18% of
    /// the diagonal at 1, 4.4% at 10, 2.3% at 100, 2.0% at 1000 (where the
    /// IoU starts to fall); the distances are squared fractions of the
    /// diagonal, so a weight of 1 leaves them negligible beside L_recon.
    pub w_shape: f32,
    /// Inner weights of the regularisers under lambda_reg (each term is
    /// dimensionless: positions are divided by the mesh's bounding-box
    /// diagonal). `w_joint` weighs the squared acceleration of the joint
    /// transformations (bone frame points); 0.3 was measured on the
    /// quadruped walk (1.0 over-smooths a walk's footfalls: error 2.8% at
    /// 24 frames against 1.6%; 0.1 and below leave 6x the true jitter and
    /// more). Sparse clips of fast motion want less (CesiumMan's walk at
    /// 12 frames a cycle: 3.1% at 0.03, 4.1% at 0.3).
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
    /// When to fit the correction network (Table 3's "w/o PSC" is `never`).
    /// Default `with_guidance`: under one fixed view the network can move
    /// vertices along the camera's rays at no cost to the rendering loss,
    /// and Eq. 9's 3D shape guidance is what pins that depth down. Without
    /// guidance it bought nothing measurable on the quadruped walk (vertex
    /// error 1.11% -> 1.19% of the diagonal) at about 9x the run time
    /// (`bench/RESULTS.md`).
    pub correction: CorrectionUse,
    /// Hidden widths of the correction MLP.
    pub correction_hidden: Vec<usize>,
    /// NeRF positional-encoding frequencies of the rest position.
    pub correction_frequencies: usize,
    /// The network's linear output is multiplied by this fraction of the
    /// mesh diagonal, so its unit-scale initialisation means corrections
    /// of a few percent of the character's size.
    pub correction_scale: f32,

    // --- Learning rates (Adam) ---
    /// Local joint rotations (radians per step, before Adam's normalising).
    pub lr_rotation: f64,
    /// Root rotation.
    pub lr_root_rotation: f64,
    /// Root translation, as a fraction of the mesh diagonal per step (0.02:
    /// the mask-based initialisation leaves depth errors of a few percent
    /// that 0.005 could not close in 200 epochs).
    pub lr_root_translation: f64,
    /// Correction network parameters.
    pub lr_correction: f64,
    /// Factor on every rate by the last epoch (linear decay).
    pub lr_final_factor: f64,
}

/// When the post-skinning correction network is fitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CorrectionUse {
    Never,
    Always,
    /// Only when 3D shape guidance is given.
    WithGuidance,
}

impl CorrectionUse {
    /// Whether the network is fitted, given whether guidance is present.
    pub fn applies(self, guided: bool) -> bool {
        match self {
            Self::Never => false,
            Self::Always => true,
            Self::WithGuidance => guided,
        }
    }
}

impl Config {
    /// Checks every setting before any work: counts at least 1, weights,
    /// strengths and rates finite and not negative, sharpness, scale and
    /// rates positive where a zero would stall the fit.
    pub fn validate(&self) -> Result<()> {
        for (name, n) in [
            ("epochs", self.epochs),
            ("anchors", self.anchors),
            ("guidance_samples", self.guidance_samples),
            ("flow_steps", self.flow_steps),
        ] {
            if n == 0 {
                return Err(Error::input(format!("{name} must be at least 1")));
            }
        }
        for (name, v) in [
            ("lambda_reg", self.lambda_reg),
            ("w_silhouette", self.w_silhouette),
            ("w_colour", self.w_colour),
            ("w_shape", self.w_shape),
            ("w_joint", self.w_joint),
            ("w_arap", self.w_arap),
            ("w_normal", self.w_normal),
            ("lambda_advection", self.lambda_advection),
            ("lambda_diffusion", self.lambda_diffusion),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::input(format!(
                    "{name} is {v}; it must be a finite number, 0 or more"
                )));
            }
        }
        for (name, v) in [
            ("soft_sigma", self.soft_sigma as f64),
            ("correction_scale", self.correction_scale as f64),
            ("lr_rotation", self.lr_rotation),
            ("lr_root_rotation", self.lr_root_rotation),
            ("lr_root_translation", self.lr_root_translation),
            ("lr_correction", self.lr_correction),
            ("lr_final_factor", self.lr_final_factor),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::input(format!(
                    "{name} is {v}; it must be a positive number"
                )));
            }
        }
        if self.correction_hidden.is_empty() || self.correction_hidden.contains(&0) {
            return Err(Error::input(format!(
                "correction_hidden is {:?}; give at least one layer, each at least 1 wide",
                self.correction_hidden
            )));
        }
        Ok(())
    }
}

impl Default for Config {
    fn default() -> Self {
        Self {
            seed: 0,
            epochs: 200,
            soft_epochs: 0,
            soft_sigma: 4.0,
            local_motion: true,
            lambda_reg: 10.0,
            w_silhouette: 1.0,
            w_colour: 1.0,
            w_shape: 100.0,
            w_joint: 0.3,
            w_arap: 1.0,
            w_normal: 0.01,
            anchors: 4096,
            guidance_samples: 4096,
            lambda_advection: 0.1,
            lambda_diffusion: 0.1,
            flow_steps: 25,
            advection_diffusion: true,
            correction: CorrectionUse::WithGuidance,
            correction_hidden: vec![32, 32],
            correction_frequencies: 4,
            correction_scale: 0.05,
            lr_rotation: 0.02,
            lr_root_rotation: 0.01,
            lr_root_translation: 0.02,
            lr_correction: 1e-3,
            lr_final_factor: 0.1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_pass_and_bad_settings_are_named() {
        assert!(Config::default().validate().is_ok());
        let bad = |c: Config, needle: &str| {
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(needle), "{e}");
        };
        bad(
            Config {
                w_colour: -1.0,
                ..Config::default()
            },
            "w_colour",
        );
        bad(
            Config {
                lambda_reg: f32::NAN,
                ..Config::default()
            },
            "lambda_reg",
        );
        bad(
            Config {
                flow_steps: 0,
                ..Config::default()
            },
            "flow_steps",
        );
        bad(
            Config {
                soft_sigma: 0.0,
                ..Config::default()
            },
            "soft_sigma",
        );
        bad(
            Config {
                correction_hidden: vec![8, 0],
                ..Config::default()
            },
            "correction_hidden",
        );
        bad(
            Config {
                lr_rotation: f64::INFINITY,
                ..Config::default()
            },
            "lr_rotation",
        );
    }
}
