//! Settings of the rig-from-motion pipeline. Every default comes from the
//! RfM paper (001): Table S3 for hyperparameters, supplement G for the
//! schedule and learning rates, Sec. 4 for the structure.

use serde::{Deserialize, Serialize};

/// All settings, serialisable to and from JSON (`limber rig --config`).
/// Unknown fields are rejected so a typo is an error, not a silent default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Seed of every random draw (gate noise, vertex subsets).
    pub seed: u64,

    // --- Dense skeleton (Sec. 4.1) ---
    /// Voxels along the longest side of the mesh (Table S3: 256).
    pub voxel_resolution: usize,
    /// Standard deviation, in voxels, of the 3D Gaussian that closes gaps
    /// between shells before thinning (Eq. 5; Table S3: 3.0).
    pub smoothing_sigma: f32,
    /// Binarisation threshold of the smoothed occupancy (Sec. 4.1: 0.5).
    pub binarize_threshold: f32,
    /// Keep the voxels the smoothing erodes: the closed volume is the union
    /// of the binarised smoothing and the solid voxels. Ours (on by
    /// default): Sec. 4.1 smooths to close gaps between shells, but at
    /// sigma 3 it also erases every part thinner than about 4 voxels (a
    /// bird's wings, ears, fingers at 256^3), which then get no joints;
    /// the union closes the same gaps and keeps those parts. Off: the
    /// paper's smoothing alone.
    pub keep_thin_parts: bool,
    /// Minimum spacing of consecutive joints along a chain, in normalised
    /// units (Table S3: 2e-2). Normalised units: the mesh is centred on its
    /// bounding box and scaled so its longest side spans 2 (the [-1, 1]
    /// cube the paper's cameras at distance 3-4 with 45 degrees FOV frame).
    pub d_min: f32,

    // --- Animation model (Sec. 4.2) ---
    /// Nearest joints per vertex in the RBF skin weights (Eq. 6; Table S3: 3).
    pub rbf_neighbours: usize,
    /// Initial RBF radius as a multiple of `d_min` (the paper leaves it
    /// open; about two joint spacings makes neighbouring kernels overlap).
    pub initial_radius_factor: f32,
    /// Minimum tree distance for the self-crossing barrier (Eq. 9: 10).
    pub crossing_min_tree_distance: usize,
    /// Frames on which Eq. 9's barrier is evaluated per step (a random
    /// subset; all frames every step costs O(frames x joints^2)).
    pub crossing_frames_per_step: usize,
    /// Vertices drawn per step for the data term (0: all). A random subset
    /// per step is an unbiased estimate of the mean vertex error.
    pub batch_vertices: usize,
    /// Apply Eq. 7-8 (ground, gravity, smoothness) to example motions too.
    /// Off by default: the paper adds them to make distilled motion
    /// physically plausible, while an example motion is the answer itself
    /// and gravity would pull the fit away from it.
    pub example_physics: bool,

    // --- Stochastic skeleton (Sec. 4.3, Eq. 2-4) ---
    /// Hard Concrete temperature T (Table S3: 1.0).
    pub hc_temperature: f32,
    /// Hard Concrete lower stretch gamma (Table S3: -0.1).
    pub hc_gamma: f32,
    /// Hard Concrete upper stretch zeta (Table S3: 1.1).
    pub hc_zeta: f32,
    /// Initial gate logit x_n. The paper leaves it open; 0 is Louizos et
    /// al.'s (2018) default (log alpha = 0, drop rate 0.5 before stretching),
    /// where the Hard Concrete sample is most sensitive to the logit. A
    /// large start saturates Eq. 4's sigmoid (P(z != 0) near 1), so the
    /// sparsity gradient (proportional to 1 - P) vanishes and nothing is
    /// ever pruned.
    pub initial_logit: f32,
    /// Spatial sparsity radius r (Eq. 12-13; Table S3: 0.1, normalised units).
    pub sparsity_radius: f32,

    // --- Objective weights (Eq. 15, Table S3) ---
    pub w_smooth: f32,
    pub w_sym: f32,
    pub w_ground: f32,
    pub w_gravity: f32,
    pub w_crossing: f32,
    pub w_sparse: f32,
    /// Weight of the data term (mean squared vertex error in normalised
    /// units for example motion). It stands where Eq. 15's SDS term stands,
    /// whose scale has no counterpart here, so its value is ours: it sets
    /// how much fit a joint must buy to survive the sparsity terms. Higher
    /// keeps more joints and fits tighter. 1000 (bench/RESULTS.md, the four
    /// procedural characters with interior joints, with `keep_thin_parts`):
    /// J2B 1.0-1.9 and RMSE 0.11-0.17 % at 19-57 bones; at 100 (without
    /// `keep_thin_parts`) 8-41 bones, and the quadruped missed the goals
    /// (J2B 2.58, RMSE 1.36 %; 1.47 and 0.11 % at 1000).
    pub w_data: f32,

    // --- Schedule (supplement G) ---
    /// Warm-up steps per motion ("2000 steps, scaling with the number of
    /// prompts").
    pub warmup_steps_per_motion: usize,
    /// Most warm-up steps in all (8000: four motions' worth). The paper
    /// scales the warm-up with its prompts, a few per character; a file
    /// of 14 clips would need 28000 steps, each costing more with every
    /// clip's frames, so time would grow with the square of the clip count.
    /// With the cap (and the CLI's frame budget over all clips) it stops
    /// growing past four motions.
    pub warmup_steps_max: usize,
    /// Refinement steps after pruning (3000).
    pub refine_steps: usize,
    /// Learning rate of rotations and radii at the start of warm-up (1e-3),
    /// decayed linearly to `lr_kinematics_end` (1e-4) over warm-up.
    pub lr_kinematics_start: f32,
    pub lr_kinematics_end: f32,
    /// Learning rate of the gate logits (0.2).
    pub lr_logits: f32,
    /// Constant learning rate of rotations and radii during refinement (1e-3).
    pub lr_refine: f32,
    /// Learn the joint positions during refinement too (ours, beyond the
    /// paper, which keeps the post-processed medial joints): the bones'
    /// rest heads get gradients through FK and the bind, mirrored pairs
    /// kept symmetric, anchored by `w_joint_anchor`.
    pub learn_joints: bool,
    /// Learning rate of the joint positions (normalised units per step).
    /// Ours: 1e-3, as the rotations'.
    pub lr_joints: f32,
    /// Weight of `Σ_b |h_b − h⁰_b|²`, holding joints the motion does not
    /// pin. Ours: 0.01 (bench/RESULTS.md: at 0 the biped's J2B went 1.02 ->
    /// 1.90 as joints drifted; at 1 they barely move and CesiumMan's RMSE
    /// gained a third of what it does at 0.01).
    pub w_joint_anchor: f32,

    // --- Post-process (Sec. 4.3, "Skeleton Postprocess") ---
    /// Joints whose logit is below this are pruned (the paper: 0).
    pub prune_logit: f32,
    /// DBSCAN radius merging nearby active joints, normalised units (the
    /// paper gives no value; one `d_min` merges only immediate neighbours).
    pub dbscan_eps: f32,
    /// Junction-merging distance (Table S3: 0.3, normalised units).
    pub d_junction: f32,
    /// Most bones the rig may have, root bone included (0: no limit, the
    /// paper's pruning alone). Ours: when the gates keep more, the pruning
    /// threshold rises until the rig fits the budget, dropping the joints
    /// with the lowest logits first.
    pub max_bones: usize,
    /// Move each joint to the point its two rigid segments carry to the
    /// same place in every frame of the example motions, where that makes
    /// them agree much better than the medial joint does (`pivots`; ours,
    /// beyond the paper, which keeps the medial joints). Puts the joints of
    /// lids and doors on their hinges, which lie on the surface where the
    /// medial skeleton has none. Example motions only.
    pub relocate_joints: bool,
    /// When every motion is an example motion and the medial rig fits one
    /// of them poorly (over 0.5 % RMSE), also rig the mesh as rigid parts
    /// segmented by motion (`rigid_parts`; ours, beyond the paper) and keep
    /// that rig if its worst fit is under half the medial rig's.
    pub rigid_parts: bool,
    /// Most parts the rigid-part segmentation may find.
    pub rigid_parts_max: usize,
    /// Largest number of bone influences per vertex in the output.
    pub max_influences: usize,
    /// When every motion is an example motion, solve each vertex's skin
    /// weights against it with the fitted bone motion fixed (`skin_solve`;
    /// ours, beyond the paper, whose skin is the summed RBF weights): the
    /// weight update of skinning decomposition (Le & Deng 2012),
    /// regularised towards the RBF weights.
    pub solve_skin_weights: bool,
    /// The solve's pull towards the RBF weights `λ |w − w⁰|²`, normalised
    /// units squared: moving a unit of weight from one bone to another
    /// costs 2λ of mean squared vertex error. Ours: 1e-6 (it must buy a
    /// fit better by about 0.0014 units, 0.05 % of the diagonal). At least
    /// 1e-12.
    pub skin_solve_regularisation: f32,
    /// Candidate bones of a vertex in the solve: those of its nearest
    /// dense nodes (this many) and their parents.
    pub skin_solve_nodes: usize,
    /// Solves of the skin in all: after each, the bone motion is refitted
    /// under the solved skin (`skin_round_steps` Adam steps at the
    /// refinement's settings) before the next, as skinning decomposition
    /// alternates. 1: a single solve.
    pub skin_solve_rounds: usize,
    /// Adam steps of each bone-motion refit between skin solves (ours: 1000).
    pub skin_round_steps: usize,

    // --- Video source (issue source (b); see `video`) ---
    /// Weight of the silhouette term (mean squared mask error per pixel).
    /// Ours: 100, measured on the video tests (a mask error per pixel is
    /// not a vertex error, so `w_data`'s value does not carry over).
    pub w_video_silhouette: f32,
    /// Weight of the Eq. S1 shading term, used only when the video carries
    /// normal-grey frames (`VideoSource::grey`). Ours, as above.
    pub w_video_shading: f32,
    /// Fraction of warm-up that uses the soft silhouette (wide basin) before
    /// switching to the antialiased one (exact edges). Ours: the first
    /// 30 %, after which the placement fit has the mesh over the mask.
    pub video_soft_fraction: f32,
    /// SoftRas sharpness of the soft silhouette, squared pixels (reach about
    /// `3 sqrt(sigma)` px). Ours: 2.
    pub video_soft_sigma: f32,
    /// Frames rendered per step (a seeded subset; 0 renders all). An
    /// unbiased estimate of the mean over frames at a fraction of the cost.
    pub video_frames_per_step: usize,
    /// Apply Eq. 7-8 to grounded video motions. Off by default: the video's
    /// silhouettes fix the motion and the mesh's rest height need not be
    /// the video's floor (the camera's world has no known ground).
    pub video_physics: bool,

    // --- Video-diffusion score source (issue source (c); supplement G) ---
    /// Frames per SDS clip (G: 20, 2 s at 10 fps).
    pub sds_frames: usize,
    /// Render resolution, square (G: 256).
    pub sds_resolution: u32,
    /// Cameras per step (G: three).
    pub sds_views_per_step: usize,
    /// Field of view, degrees (G: 45).
    pub sds_fov_deg: f64,
    /// Elevation range, degrees (G: -20 to 5).
    pub sds_elevation_deg: [f64; 2],
    /// Camera distance range, normalised units (G: three to four).
    pub sds_distance: [f64; 2],
    /// Classifier-free guidance scale (G: 100).
    pub sds_guidance: f32,
    /// Diffusion time range (G: the middle 96 % of the schedule).
    pub sds_t_range: [f32; 2],
    /// Negative prompt (G).
    pub sds_negative_prompt: String,
    /// New random cameras every step (G). Off: the cameras drawn from `seed`
    /// are kept for every step (for providers tied to fixed views, such as
    /// the closed-form test provider).
    pub sds_resample_cameras: bool,
    /// Weight of the SDS gradient (Eq. 15 puts L_SDS at weight 1 beside the
    /// Table S3 weights).
    pub w_sds: f32,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            seed: 0,
            voxel_resolution: 256,
            smoothing_sigma: 3.0,
            binarize_threshold: 0.5,
            keep_thin_parts: true,
            d_min: 0.02,
            rbf_neighbours: 3,
            initial_radius_factor: 2.0,
            crossing_min_tree_distance: 10,
            crossing_frames_per_step: 2,
            batch_vertices: 2048,
            example_physics: false,
            hc_temperature: 1.0,
            hc_gamma: -0.1,
            hc_zeta: 1.1,
            initial_logit: 0.0,
            sparsity_radius: 0.1,
            w_smooth: 1e4,
            w_sym: 1e4,
            w_ground: 1e5,
            w_gravity: 1e2,
            w_crossing: 1e5,
            w_sparse: 5.0,
            w_data: 1000.0,
            warmup_steps_per_motion: 2000,
            warmup_steps_max: 8000,
            refine_steps: 3000,
            lr_kinematics_start: 1e-3,
            lr_kinematics_end: 1e-4,
            lr_logits: 0.2,
            lr_refine: 1e-3,
            learn_joints: true,
            lr_joints: 1e-3,
            w_joint_anchor: 0.01,
            prune_logit: 0.0,
            dbscan_eps: 0.02,
            d_junction: 0.3,
            max_bones: 0,
            relocate_joints: true,
            rigid_parts: true,
            rigid_parts_max: 32,
            max_influences: 4,
            solve_skin_weights: true,
            skin_solve_regularisation: 1e-6,
            skin_solve_nodes: 16,
            skin_solve_rounds: 3,
            skin_round_steps: 1000,
            w_video_silhouette: 100.0,
            w_video_shading: 100.0,
            video_soft_fraction: 0.3,
            video_soft_sigma: 2.0,
            video_frames_per_step: 8,
            video_physics: false,
            sds_frames: 20,
            sds_resolution: 256,
            sds_views_per_step: 3,
            sds_fov_deg: 45.0,
            sds_elevation_deg: [-20.0, 5.0],
            sds_distance: [3.0, 4.0],
            sds_guidance: 100.0,
            sds_t_range: [0.02, 0.98],
            sds_negative_prompt:
                "rubber, worst quality, inconsistent motion, blurry, jittery, distorted".into(),
            sds_resample_cameras: true,
            w_sds: 1.0,
        }
    }
}
