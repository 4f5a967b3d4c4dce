//! Settings of the motion-transfer pipeline (MorphGS, paper 004). The loss
//! weights and the motion / scale / bone-length learning rates with their
//! step decay are appendix A.1-A.2's; the Gaussian attributes' rates are
//! 3D Gaussian Splatting's defaults (A.2 says so). The paper gives no
//! iteration count or stage split; ours are measured CPU budgets, each
//! documented with why.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// How the motion is parameterised (Table A6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseModel {
    /// Appendix A.2's time-conditioned pose network (`nn::pose`).
    Network,
    /// Free per-frame root translation and joint axis-angles (Table A6's
    /// "per-frame pose optimization").
    PerFrame,
}

/// All settings, serialisable to and from JSON (`limber transfer
/// --config`). Unknown fields are rejected so a typo is an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Seed of every random draw (Gaussian samples, network initialisation,
    /// the frame order).
    pub seed: u64,
    /// Optimisation steps; each renders `frames_per_step` frames (the
    /// paper optimises its objective "at each frame"). 400 steps of 4
    /// frames: a CPU budget (minutes at 512 px on 2 cores), not the
    /// paper's (which gives none; its step decay starts at 1000).
    pub iterations: usize,
    /// Steps of stage 1, in which the offsets `o_k` are frozen and only
    /// the skeleton (scale, lengths), the motion and the appearance move
    /// (Sec. D.4: offsets released once the skeleton is constrained).
    pub stage1_iterations: usize,
    /// The ablation of Sec. D.4: offsets free from the first step.
    pub offsets_from_start: bool,
    /// Frames rendered per step (chosen in a seeded random order, every
    /// frame once per pass). 4, measured: one frame a step let the shared
    /// pose network chase each frame in turn (silhouette IoU 0.60-0.65 on
    /// the procedural pairs at 400 single-frame steps against 0.72-0.83 at
    /// 200 steps of 4).
    pub frames_per_step: usize,
    /// Pose network or per-frame poses (Table A6).
    pub pose_model: PoseModel,
    /// Octaves of the pose network's time embedding (A.2 leaves them
    /// open). 0: from the frame count, the most whose top frequency stays
    /// at or below a quarter of the frames' Nyquist rate (`2^(L-1) / 2`
    /// cycles over the clip at most `F / 8`, at least one octave), so the
    /// network cannot fit frame-to-frame noise; see [`Config::octaves`].
    pub time_octaves: usize,
    /// Gaussians: one on each mesh vertex (so the offsets are the mesh's
    /// shape key) plus surface samples up to this count.
    pub gaussians: usize,

    // --- Eq. 1-5 (appendix A.1) ---
    pub lambda_render: f32,
    /// Weight of L_mv (synthesised views); used only with a `novel_views`
    /// provider, of which none ships (DESIGN.md: no view synthesiser).
    pub lambda_mv: f32,
    /// Weight of L_keyp (2D correspondences); used only with a
    /// `correspondences` provider (classical default none).
    pub lambda_keyp: f32,
    pub lambda_trans: f32,
    pub lambda_smooth: f32,
    pub lambda_chamf: f32,
    pub lambda_arap: f32,
    /// Weight of the mask term inside L_render beside the colour term
    /// (both mean absolute errors, 3DGS's L1).
    pub mask_weight: f32,
    /// Canonical nearest neighbours per Gaussian of Eq. 5's ARAP.
    pub arap_neighbours: usize,
    /// Points sampled on each bone of the posed skeleton for Eq. 3.
    pub chamfer_points_per_bone: usize,
    /// At most this many points of the mask's thinned skeleton (every n-th
    /// in scan order) for Eq. 3.
    pub chamfer_mask_points: usize,

    // --- A.2 learning rates ---
    /// The motion network's rate: 0.001, not A.2's 0.005 (measured: Adam's
    /// first steps move every weight of the 8 x 256 trunk by the rate, and
    /// at 0.005 that turns the joints by radians in one step; on the
    /// stretched pairs 0.001 gave PCK@0.2 0.87-0.89 against 0.33-0.89).
    /// Per-frame poses use it too.
    pub lr_motion: f64,
    pub lr_scale: f64,
    /// Bone lengths, in units of the target's bounding-box diagonal (the
    /// paper's characters are normalised to unit size).
    pub lr_lengths: f64,
    /// Step decay of the bone lengths' rate: times `lr_decay_factor` every
    /// `lr_decay_every` steps from step `lr_decay_start` (A.2: 0.1, 1000,
    /// 1000).
    pub lr_decay_factor: f64,
    pub lr_decay_every: u64,
    pub lr_decay_start: u64,
    /// Per-frame alignment (root SE(3), A.3): rotation (radians) and
    /// translation (diagonals); the motion network's rate (the paper gives
    /// none of its own).
    pub lr_alignment: f64,
    /// Frames per knot of the alignment's path over time
    /// ([`super::alignment::AlignmentBasis`], [`Config::alignment_knots`]):
    /// 0 leaves the alignment free per frame, as A.3 writes it; `n >= 1`
    /// makes it piecewise linear in time with a knot every `n` frames,
    /// starting from the nearest such path to the masks' per-frame
    /// placement. 4, measured (bench/RESULTS.md, 12 frames, 4 knots, against
    /// free per frame): jitter 4.1x -> 1.6x the truth's on the stretched
    /// quadruped, 6.5x -> 1.2x on the biped, 1.3x -> 0.7x on CesiumMan,
    /// MPJPE 0.086 -> 0.072, 0.117 -> 0.094 and 0.228 -> 0.230 L.
    pub alignment_frames_per_knot: usize,
    /// 3DGS defaults: positions (offsets, in diagonals: 3DGS's 0.00016
    /// times the scene extent), scaling, rotation, opacity, colour.
    pub lr_offsets: f64,
    pub lr_log_scale: f64,
    pub lr_rotation: f64,
    pub lr_opacity: f64,
    pub lr_colour: f64,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            seed: 0,
            iterations: 400,
            stage1_iterations: 200,
            offsets_from_start: false,
            frames_per_step: 4,
            pose_model: PoseModel::Network,
            time_octaves: 0,
            gaussians: 3000,
            lambda_render: 1.0,
            lambda_mv: 0.25,
            lambda_keyp: 0.006,
            lambda_trans: 0.005,
            lambda_smooth: 0.01,
            lambda_chamf: 0.001,
            lambda_arap: 1.0,
            mask_weight: 1.0,
            arap_neighbours: 8,
            chamfer_points_per_bone: 4,
            chamfer_mask_points: 400,
            lr_motion: 0.001,
            lr_scale: 0.01,
            lr_lengths: 0.001,
            lr_decay_factor: 0.1,
            lr_decay_every: 1000,
            lr_decay_start: 1000,
            lr_alignment: 0.005,
            alignment_frames_per_knot: 4,
            lr_offsets: 0.00016,
            lr_log_scale: 0.005,
            lr_rotation: 0.001,
            lr_opacity: 0.05,
            lr_colour: 0.0025,
        }
    }
}

impl Config {
    /// The time embedding's octaves for `frames` frames (see
    /// [`Config::time_octaves`]).
    pub fn octaves(&self, frames: usize) -> usize {
        if self.time_octaves > 0 {
            return self.time_octaves;
        }
        // 2^(L-1) / 2 <= F / 8  <=>  2^(L-1) <= F / 4.
        let mut l = 1;
        while (1usize << l) <= frames / 4 {
            l += 1;
        }
        l
    }

    /// Knots of the alignment's path for `frames` frames: `None` when it is
    /// free per frame, else a knot every `alignment_frames_per_knot` frames,
    /// the first and last frames included (at least 2, at most one per
    /// frame).
    pub fn alignment_knots(&self, frames: usize) -> Option<usize> {
        let n = self.alignment_frames_per_knot;
        (n > 0).then(|| {
            (frames.saturating_sub(1).div_ceil(n) + 1)
                .min(frames)
                .max(2)
        })
    }

    /// Every setting checked, with a message naming it.
    pub fn validate(&self) -> Result<()> {
        for (name, n) in [
            ("iterations", self.iterations),
            ("frames_per_step", self.frames_per_step),
            ("gaussians", self.gaussians),
            ("arap_neighbours", self.arap_neighbours),
            ("chamfer_points_per_bone", self.chamfer_points_per_bone),
            ("chamfer_mask_points", self.chamfer_mask_points),
        ] {
            if n == 0 {
                return Err(Error::input(format!("{name} must be at least 1")));
            }
        }
        if self.stage1_iterations > self.iterations {
            return Err(Error::input(format!(
                "stage1_iterations ({}) must not exceed iterations ({})",
                self.stage1_iterations, self.iterations
            )));
        }
        for (name, v) in [
            ("lambda_render", self.lambda_render),
            ("lambda_mv", self.lambda_mv),
            ("lambda_keyp", self.lambda_keyp),
            ("lambda_trans", self.lambda_trans),
            ("lambda_smooth", self.lambda_smooth),
            ("lambda_chamf", self.lambda_chamf),
            ("lambda_arap", self.lambda_arap),
            ("mask_weight", self.mask_weight),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::input(format!(
                    "{name} is {v}; it must be a finite number, 0 or more"
                )));
            }
        }
        for (name, v) in [
            ("lr_motion", self.lr_motion),
            ("lr_scale", self.lr_scale),
            ("lr_lengths", self.lr_lengths),
            ("lr_decay_factor", self.lr_decay_factor),
            ("lr_alignment", self.lr_alignment),
            ("lr_offsets", self.lr_offsets),
            ("lr_log_scale", self.lr_log_scale),
            ("lr_rotation", self.lr_rotation),
            ("lr_opacity", self.lr_opacity),
            ("lr_colour", self.lr_colour),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::input(format!(
                    "{name} is {v}; it must be a finite number, 0 or more"
                )));
            }
        }
        if self.lr_decay_every == 0 {
            return Err(Error::input("lr_decay_every must be at least 1"));
        }
        Ok(())
    }
}
