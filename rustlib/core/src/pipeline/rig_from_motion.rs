//! Rig from motion (RfM, paper 001): a skeleton and skin weights discovered
//! from motion, with a dense medial skeleton pruned by Hard Concrete gates.
//!
//! Stages: dense skeleton (Sec. 4.1, [`dense`]); warm-up of the gated dense
//! model (Sec. 4.2-4.3, [`model`], [`fit`]); post-process to bones
//! ([`postprocess`]); refinement of the pruned rig at a constant rate
//! (supplement G: "to allow for quick adaptation to changed skeleton
//! topology"); conversion to Blender bones and actions ([`output`]).
//!
//! Motion sources: this module fits example motions (a mesh's own
//! animation) by vertex error, the setting RfM uses to evaluate skinning on
//! DeformingThings4D. The data term stands in for the SDS term of Eq. 15.

pub mod bones;
pub mod config;
pub mod dense;
pub mod fit;
pub mod gltf_io;
pub mod metrics;
pub mod model;
pub mod output;
pub mod postprocess;
pub mod resample;

pub mod rigid_fit;

use std::time::Instant;

use glam::{Mat4, Quat, Vec3};
use serde::Serialize;

pub use config::Config;

use crate::error::{Error, Result};
use crate::job::Job;
use crate::loss::gates::HardConcrete;
use crate::loss::motion::CrossingBarrier;
use crate::mesh::TriMesh;
use crate::optim::Schedule;
use crate::skel::{FkRig, V3};
use dense::NormalisedFrame;
use model::{axis_aligned_skeleton, DataTarget, GateMode, Model, MotionSlot, Weights};

/// How a motion relates to the ground (RfM Sec. 4.2: the ground, gravity
/// and smoothness terms are skipped for swimming and flying).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ground {
    /// Walking, running, ...: Eq. 7-8 apply (when the source asks for them).
    Grounded,
    /// Swimming or flying: no ground, gravity or smoothness terms.
    Airborne,
}

/// One motion to learn from.
#[derive(Debug, Clone)]
pub struct Motion {
    pub name: String,
    pub fps: f32,
    pub ground: Ground,
    /// Example motion: vertex positions per frame, same count and order as
    /// the rest mesh, in the mesh's object space.
    pub frames: Vec<Vec<Vec3>>,
}

/// Everything the pipeline needs.
#[derive(Debug, Clone)]
pub struct Input {
    /// The rest (canonical) mesh, object space.
    pub mesh: TriMesh,
    pub motions: Vec<Motion>,
}

/// One clip of the output, in Blender pose-bone terms.
#[derive(Debug, Clone, Serialize)]
pub struct ClipOut {
    pub name: String,
    pub fps: f32,
    pub frames: usize,
    /// Pose-bone rotations `(w, x, y, z)`, frame-major (`f * bones + b`).
    pub rotations_wxyz: Vec<[f32; 4]>,
    /// Pose-bone locations, frame-major.
    pub locations: Vec<[f32; 3]>,
}

/// The discovered rig, in the mesh's object space.
#[derive(Debug, Clone)]
pub struct Output {
    pub bone_names: Vec<String>,
    pub parents: Vec<Option<usize>>,
    pub heads: Vec<Vec3>,
    pub tails: Vec<Vec3>,
    pub rolls: Vec<f32>,
    /// `bone.matrix_local`: object (armature) space from bone rest frame.
    pub armature_from_bone_rest: Vec<Mat4>,
    /// Skin weights: `influences` (bone, weight) pairs per vertex, rows
    /// summing to one, zero-padded.
    pub influences: usize,
    pub weight_indices: Vec<u32>,
    pub weight_values: Vec<f32>,
    pub clips: Vec<ClipOut>,
    /// The fitted animation, object space, per motion and frame.
    pub fitted_frames: Vec<Vec<Vec<Vec3>>>,
}

/// Timings, counts and fit quality.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Report {
    pub vertices: usize,
    pub motions: usize,
    pub frames: usize,
    pub occupied_voxels: usize,
    pub skeleton_voxels: usize,
    pub dense_joints: usize,
    pub active_joints_after_pruning: usize,
    pub bones: usize,
    pub warmup: fit::StageLog,
    pub refine: fit::StageLog,
    /// Per motion: RMSE and MAE of the final rig's fit, % of the rest
    /// bounding-box diagonal.
    pub fit_rmse_percent_diagonal: Vec<f64>,
    pub fit_mae_percent_diagonal: Vec<f64>,
    /// Stage name and seconds, in order.
    pub timings: Vec<(String, f64)>,
    pub warnings: Vec<String>,
}

/// Largest per-vertex displacement (normalised units) below which a motion
/// counts as "no motion".
const STILL_TOLERANCE: f32 = 1e-5;

fn validate(input: &Input, config: &Config) -> Result<()> {
    if input.motions.is_empty() {
        return Err(Error::input(
            "rig from motion needs at least one motion; the mesh has no animation to learn from",
        ));
    }
    let nv = input.mesh.vertex_count();
    for m in &input.motions {
        if m.frames.len() < 2 {
            return Err(Error::input(format!(
                "motion {:?} has {} frame(s); at least 2 frames are needed to see motion",
                m.name,
                m.frames.len()
            )));
        }
        if !(m.fps.is_finite() && m.fps > 0.0) {
            return Err(Error::input(format!(
                "motion {:?} has frame rate {}; give a positive fps",
                m.name, m.fps
            )));
        }
        for (f, frame) in m.frames.iter().enumerate() {
            if frame.len() != nv {
                return Err(Error::input(format!(
                    "motion {:?} frame {f} has {} vertices but the mesh has {nv}; the vertex count must stay constant",
                    m.name,
                    frame.len()
                )));
            }
            if let Some(v) = frame.iter().position(|p| !p.is_finite()) {
                return Err(Error::input(format!(
                    "motion {:?} frame {f} vertex {v} is not finite (NaN or infinite)",
                    m.name
                )));
            }
        }
    }
    if config.voxel_resolution < 16 || config.voxel_resolution > 1024 {
        return Err(Error::input(format!(
            "voxel_resolution {} must lie in 16..=1024",
            config.voxel_resolution
        )));
    }
    if config.rbf_neighbours == 0 || config.max_influences == 0 {
        return Err(Error::input(
            "rbf_neighbours and max_influences must be at least 1",
        ));
    }
    if !(config.d_min > 0.0 && config.smoothing_sigma > 0.0 && config.initial_radius_factor > 0.0) {
        return Err(Error::input(
            "d_min, smoothing_sigma and initial_radius_factor must be positive",
        ));
    }
    Ok(())
}

/// Runs the whole pipeline. Inputs are checked before any work.
pub fn run(input: &Input, config: &Config, job: &Job) -> Result<(Output, Report)> {
    validate(input, config)?;
    let mut report = Report {
        vertices: input.mesh.vertex_count(),
        motions: input.motions.len(),
        ..Report::default()
    };
    let mut clock = Instant::now();
    let mut lap = |name: &str, report: &mut Report| {
        report
            .timings
            .push((name.to_string(), clock.elapsed().as_secs_f64()));
        clock = Instant::now();
    };

    // Normalised units (Config::d_min).
    let frame = NormalisedFrame::of_mesh(&input.mesh)?;
    let rest: Vec<Vec3> = input
        .mesh
        .positions
        .iter()
        .map(|&p| frame.to_norm(p))
        .collect();
    let mesh_norm = TriMesh::new(rest.clone(), input.mesh.triangles.clone())?;
    let targets: Vec<Vec<Vec3>> = input
        .motions
        .iter()
        .flat_map(|m| {
            m.frames
                .iter()
                .map(|f| f.iter().map(|&p| frame.to_norm(p)).collect::<Vec<_>>())
        })
        .collect();
    let still = input.motions.iter().all(|m| {
        m.frames.iter().all(|f| {
            f.iter()
                .zip(&input.mesh.positions)
                .all(|(a, b)| ((*a - *b) * frame.scale).length() < STILL_TOLERANCE)
        })
    });
    if still {
        return Err(Error::input(
            "the motion never moves the mesh away from its rest shape; RfM needs motion to discover joints",
        ));
    }
    report.frames = targets.len();

    // --- Dense skeleton.
    job.stage("dense skeleton: voxelise");
    let dense = dense::build(&mesh_norm, config, job)?;
    report.occupied_voxels = dense.occupied_voxels;
    report.skeleton_voxels = dense.skeleton_voxels;
    report.dense_joints = dense.tree.positions.len();
    lap("dense skeleton", &mut report);
    if dense.tree.positions.len() < 2 {
        job.warn("the dense skeleton has a single joint: the mesh will move rigidly");
    }

    // --- Warm-up on the gated dense model.
    let hc = HardConcrete {
        temperature: config.hc_temperature as f64,
        gamma: config.hc_gamma as f64,
        zeta: config.hc_zeta as f64,
    };
    hc.validate()?;
    let motions = motion_slots(input, config);
    let nodes: Vec<V3<f32>> = dense
        .tree
        .positions
        .iter()
        .map(|p| [p.x, p.y, p.z])
        .collect();
    let node_count = nodes.len();
    let heads: Vec<Vec3> = (0..node_count)
        .map(|i| dense.tree.parents[i].map_or(dense.tree.positions[i], |p| dense.tree.positions[p]))
        .collect();
    let skeleton = axis_aligned_skeleton(&heads, &dense.tree.parents)?;
    let rig = FkRig::<f32>::new(&skeleton)?;
    let samples = targets.len();
    let rbf_k = config.rbf_neighbours.min(node_count);
    let crossing = CrossingBarrier::new(
        &dense.tree.parents,
        &nodes,
        &rest.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
        config.crossing_min_tree_distance,
    )?;
    let ground_z = rest.iter().map(|p| p.z).fold(f32::INFINITY, f32::min);
    let rest3: Vec<V3<f32>> = rest.iter().map(|p| [p.x, p.y, p.z]).collect();
    let neighbours = crate::skel::rbf::rbf_neighbours(&rest3, &nodes, rbf_k)?;
    let mut warm = Model {
        rig,
        bone_count: node_count,
        nodes: nodes.clone(),
        node_bone: (0..node_count as u32).collect(),
        gate_of: Some(
            (0..node_count)
                .map(|i| dense.tree.parents[i].unwrap_or(i))
                .collect(),
        ),
        hard_concrete: hc,
        motions: motions.clone(),
        rbf_k,
        rotations: vec![0.0; samples * node_count * 3],
        root: vec![0.0; samples * 6],
        radii: vec![config.initial_radius_factor * config.d_min; node_count],
        logits: vec![config.initial_logit; node_count],
        mirror: Vec::new(),
        crossing: Some(crossing),
        ground_z,
        sparsity_radius: config.sparsity_radius as f64,
        neighbours: neighbours.clone(),
    };
    warm.refresh_mirror();
    job.stage("warm-up: initial fit");
    fit::init_from_example(&mut warm, &rest, &targets)?;
    let warm_weights = Weights {
        data: config.w_data,
        smooth: config.w_smooth,
        ground: config.w_ground,
        gravity: config.w_gravity,
        crossing: config.w_crossing,
        sparse: config.w_sparse,
        sym: config.w_sym,
    };
    let warm_steps = config.warmup_steps_per_motion * input.motions.len();
    let warm_stage = fit::Stage {
        name: "warm-up",
        steps: warm_steps,
        lr_kinematics: config.lr_kinematics_start as f64,
        lr_kinematics_schedule: Schedule::Linear {
            final_lr: config.lr_kinematics_end as f64,
            steps: warm_steps as u64,
        },
        lr_logits: config.lr_logits as f64,
        weights: warm_weights,
        batch_size: config.batch_vertices,
        crossing_samples_per_step: config.crossing_frames_per_step,
        seed: config.seed,
    };
    let target = DataTarget::Vertices(&targets);
    report.warmup = fit::optimise(&mut warm, &rest, &target, &warm_stage, job)?;
    lap("warm-up", &mut report);

    // --- Post-process: prune, merge, bones.
    job.stage("post-process");
    let fin = postprocess::finalise(&dense.tree, &warm.logits, config)?;
    report.active_joints_after_pruning = fin.active_after_pruning;
    report.bones = fin.heads.len();

    // --- Refinement on the pruned rig (no gates).
    let bone_count = fin.heads.len();
    let fin_skeleton = axis_aligned_skeleton(&fin.heads, &fin.parents)?;
    let mut refined = Model {
        rig: FkRig::<f32>::new(&fin_skeleton)?,
        bone_count,
        nodes,
        node_bone: fin.node_bone.clone(),
        gate_of: None,
        hard_concrete: hc,
        motions,
        rbf_k,
        rotations: vec![0.0; samples * bone_count * 3],
        root: vec![0.0; samples * 6],
        radii: warm.radii.clone(),
        logits: Vec::new(),
        mirror: Vec::new(),
        crossing: None,
        ground_z,
        sparsity_radius: config.sparsity_radius as f64,
        neighbours,
    };
    // The pruned rig starts from whichever fits the example better: the
    // warm-up's own motion (each bone moving as a dense node of its chain,
    // under the deterministic gates) or fresh rigid fits of the pruned bones
    // (their summed dense weights). Both are cheap; neither always wins
    // (long rigid chains fit poorly as one rigid body, while merged joints
    // move the pivots the warm-up's motion was fitted about).
    let dense_world = warm.world_skinning(GateMode::Deterministic)?;
    let seed_world: Vec<_> = (0..samples)
        .flat_map(|s| fin.representative.iter().map(move |&n| (s, n)))
        .map(|(s, n)| dense_world[s * node_count + n])
        .collect();
    let probe = model::Batch::draw(rest.len(), 4096, config.seed ^ 0x0B5E);
    let data_only = Weights {
        data: 1.0,
        smooth: 0.0,
        ground: 0.0,
        gravity: 0.0,
        crossing: 0.0,
        sparse: 0.0,
        sym: 0.0,
    };
    fit::set_from_world(&mut refined, &seed_world)?;
    let (from_warmup, _) = refined.evaluate(
        &rest,
        &DataTarget::Vertices(&targets),
        &probe,
        &data_only,
        GateMode::Deterministic,
        &[],
    )?;
    let mut rigid = refined.clone();
    fit::init_from_example(&mut rigid, &rest, &targets)?;
    let (from_rigid, _) = rigid.evaluate(
        &rest,
        &DataTarget::Vertices(&targets),
        &probe,
        &data_only,
        GateMode::Deterministic,
        &[],
    )?;
    if from_rigid.data < from_warmup.data {
        refined = rigid;
    }
    let refine_stage = fit::Stage {
        name: "refinement",
        steps: config.refine_steps,
        lr_kinematics: config.lr_refine as f64,
        lr_kinematics_schedule: Schedule::Constant,
        lr_logits: 0.0,
        weights: Weights {
            sparse: 0.0,
            sym: 0.0,
            crossing: 0.0,
            ..warm_weights
        },
        batch_size: config.batch_vertices,
        crossing_samples_per_step: 0,
        seed: config.seed ^ 0x5EED,
    };
    report.refine = fit::optimise(&mut refined, &rest, &target, &refine_stage, job)?;
    lap("refinement", &mut report);

    // --- Output in object space.
    job.stage("output");
    let out = build_output(input, config, &frame, &rest, &refined, &fin, &mut report)?;
    lap("output", &mut report);
    report.warnings = job.warnings();
    Ok((out, report))
}

fn motion_slots(input: &Input, config: &Config) -> Vec<MotionSlot> {
    let mut first = 0;
    input
        .motions
        .iter()
        .map(|m| {
            let slot = MotionSlot {
                first,
                frames: m.frames.len(),
                physics: config.example_physics && m.ground == Ground::Grounded,
            };
            first += m.frames.len();
            slot
        })
        .collect()
}

/// Object space from normalised units, for a transform: `N^-1 S N`.
fn to_object_space(frame: &NormalisedFrame, s: &crate::skel::Affine<f32>) -> Mat4 {
    let m = output::mat4_of(s);
    let n = Mat4::from_scale(Vec3::splat(frame.scale)) * Mat4::from_translation(-frame.centre);
    n.inverse() * m * n
}

fn build_output(
    input: &Input,
    config: &Config,
    frame: &NormalisedFrame,
    rest: &[Vec3],
    model: &Model,
    fin: &postprocess::FinalSkeleton,
    report: &mut Report,
) -> Result<Output> {
    let nb = model.bone_count;
    let heads: Vec<Vec3> = fin.heads.iter().map(|&p| frame.from_norm(p)).collect();
    let tails: Vec<Vec3> = fin.tails.iter().map(|&p| frame.from_norm(p)).collect();
    let rolls: Vec<f32> = heads
        .iter()
        .zip(&tails)
        .map(|(h, t)| output::sensible_roll(*t - *h))
        .collect();
    let armature_from_bone_rest: Vec<Mat4> = (0..nb)
        .map(|b| {
            Mat4::from_rotation_translation(
                Quat::from_mat3(&output::bone_rotation(tails[b] - heads[b], rolls[b])),
                heads[b],
            )
        })
        .collect();
    let names = bones::name_bones(
        &heads,
        &tails,
        &fin.parents,
        frame.centre.x,
        0.05 / frame.scale * 2.0,
    );

    // Skin: dense RBF weights summed per bone (Sec. 4.3), top influences.
    let rest3: Vec<V3<f32>> = rest.iter().map(|p| [p.x, p.y, p.z]).collect();
    let rbf =
        crate::skel::rbf::rbf_weights_forward(&rest3, &model.nodes, &model.radii, model.rbf_k)?;
    let k = model.rbf_k;
    let influences = config.max_influences;
    let mut weight_indices = Vec::with_capacity(rest.len() * influences);
    let mut weight_values = Vec::with_capacity(rest.len() * influences);
    for v in 0..rest.len() {
        let mut per_bone: Vec<(u32, f32)> = Vec::with_capacity(k);
        for slot in 0..k {
            let b = model.node_bone[rbf.weights.indices[v * k + slot] as usize];
            let w = rbf.weights.values[v * k + slot];
            match per_bone.iter_mut().find(|e| e.0 == b) {
                Some(e) => e.1 += w,
                None => per_bone.push((b, w)),
            }
        }
        per_bone.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        per_bone.truncate(influences);
        let sum: f32 = per_bone.iter().map(|e| e.1).sum();
        for i in 0..influences {
            let (b, w) = per_bone.get(i).copied().unwrap_or((0, 0.0));
            weight_indices.push(b);
            weight_values.push(if sum > 0.0 {
                w / sum
            } else if i == 0 {
                1.0
            } else {
                0.0
            });
        }
    }

    // Clips and the fitted animation.
    let world = model.world_skinning(GateMode::Deterministic)?;
    let mut clips = Vec::new();
    let mut fitted_frames = Vec::new();
    let mut first = 0;
    let diagonal = {
        let (lo, hi) = input.mesh.bounds();
        (hi - lo).length()
    };
    for m in &input.motions {
        let mut rotations_wxyz = Vec::with_capacity(m.frames.len() * nb);
        let mut locations = Vec::with_capacity(m.frames.len() * nb);
        let mut fitted = Vec::with_capacity(m.frames.len());
        for f in 0..m.frames.len() {
            let s = first + f;
            let skin_obj: Vec<Mat4> = (0..nb)
                .map(|b| to_object_space(frame, &world[s * nb + b]))
                .collect();
            for (q, t) in output::pose_basis(&armature_from_bone_rest, &fin.parents, &skin_obj) {
                rotations_wxyz.push([q.w, q.x, q.y, q.z]);
                locations.push([t.x, t.y, t.z]);
            }
            let posed: Vec<Vec3> = (0..rest.len())
                .map(|v| {
                    (0..influences).fold(Vec3::ZERO, |acc, i| {
                        let w = weight_values[v * influences + i];
                        let b = weight_indices[v * influences + i] as usize;
                        acc + skin_obj[b].transform_point3(input.mesh.positions[v]) * w
                    })
                })
                .collect();
            fitted.push(posed);
        }
        let scores = metrics::reconstruction_scores(&fitted, &m.frames, diagonal)
            .ok_or_else(|| Error::numerical("could not score the fit"))?;
        report
            .fit_rmse_percent_diagonal
            .push(scores.rmse_percent_diagonal);
        report
            .fit_mae_percent_diagonal
            .push(scores.mae_percent_diagonal);
        clips.push(ClipOut {
            name: m.name.clone(),
            fps: m.fps,
            frames: m.frames.len(),
            rotations_wxyz,
            locations,
        });
        fitted_frames.push(fitted);
        first += m.frames.len();
    }
    Ok(Output {
        bone_names: names,
        parents: fin.parents.clone(),
        heads,
        tails,
        rolls,
        armature_from_bone_rest,
        influences,
        weight_indices,
        weight_values,
        clips,
        fitted_frames,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth;

    fn example_input(ch: &synth::Character) -> Input {
        Input {
            mesh: ch.mesh.clone(),
            motions: vec![Motion {
                name: "clip".into(),
                fps: ch.clip.fps,
                ground: Ground::Grounded,
                frames: ch.frames.clone(),
            }],
        }
    }

    /// A quick configuration for tests: coarser voxels, fewer steps.
    fn quick() -> Config {
        Config {
            voxel_resolution: 96,
            smoothing_sigma: 1.5,
            warmup_steps_per_motion: 300,
            refine_steps: 1000,
            batch_vertices: 512,
            ..Config::default()
        }
    }

    #[test]
    fn snake_is_rigged_from_its_wave_with_joints_on_the_true_chain() {
        let ch = synth::snake(0).unwrap();
        let (out, report) = run(&example_input(&ch), &quick(), &Job::new()).unwrap();
        // A smoke test at a tenth of the default steps; the quality table in
        // bench/RESULTS.md measures the default schedule.
        assert!(report.fit_rmse_percent_diagonal[0] < 2.0, "{report:?}");
        assert!(
            report.bones < report.dense_joints,
            "pruning removed nothing: {report:?}"
        );
        // Every discovered joint lies near the true bone chain.
        let (lo, hi) = ch.mesh.bounds();
        let frame = metrics::MetricFrame::from_bounds(lo, hi);
        let truth =
            metrics::SkeletonGeometry::from_parents(ch.skeleton.rest_heads(), &ch.skeleton.parents);
        let mut joints = out.heads.clone();
        joints.extend(out.tails.iter().copied());
        let bones = (0..out.heads.len())
            .map(|b| (b, out.heads.len() + b))
            .collect();
        let pred = metrics::SkeletonGeometry { joints, bones };
        let s = metrics::skeleton_scores(&frame.apply(&pred), &frame.apply(&truth));
        assert!(s.j2b < 5.0, "{s:?}");
        // Output is well formed: weights sum to one, one clip, rest matrices rigid.
        assert_eq!(out.clips.len(), 1);
        assert_eq!(
            out.clips[0].rotations_wxyz.len(),
            ch.frames.len() * out.bone_names.len()
        );
        for row in out.weight_values.chunks(out.influences) {
            assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-4);
        }
        let names: std::collections::HashSet<_> = out.bone_names.iter().collect();
        assert_eq!(
            names.len(),
            out.bone_names.len(),
            "bone names must be unique"
        );
    }

    #[test]
    fn same_seed_same_rig_on_any_thread_count() {
        let ch = synth::snake(1).unwrap();
        let cfg = Config {
            warmup_steps_per_motion: 40,
            refine_steps: 40,
            ..quick()
        };
        let run_in = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| run(&example_input(&ch), &cfg, &Job::new()).unwrap().0)
        };
        let (a, b) = (run_in(1), run_in(2));
        assert_eq!(a.heads, b.heads);
        assert_eq!(a.weight_values, b.weight_values);
        assert_eq!(a.clips[0].rotations_wxyz, b.clips[0].rotations_wxyz);
    }

    #[test]
    fn bad_motion_is_rejected_before_work() {
        let ch = synth::snake(0).unwrap();
        let job = Job::new();
        let mut input = example_input(&ch);
        input.motions.clear();
        assert!(
            matches!(run(&input, &quick(), &job), Err(Error::Input(m)) if m.contains("no animation"))
        );
        let mut input = example_input(&ch);
        input.motions[0].frames.truncate(1);
        assert!(
            matches!(run(&input, &quick(), &job), Err(Error::Input(m)) if m.contains("1 frame"))
        );
        let mut input = example_input(&ch);
        input.motions[0].frames[3][7].x = f32::NAN;
        assert!(
            matches!(run(&input, &quick(), &job), Err(Error::Input(m)) if m.contains("frame 3 vertex 7"))
        );
        let mut input = example_input(&ch);
        input.motions[0].frames[2].pop();
        assert!(
            matches!(run(&input, &quick(), &job), Err(Error::Input(m)) if m.contains("vertex count"))
        );
        let mut input = example_input(&ch);
        let rest = input.mesh.positions.clone();
        input.motions[0].frames = vec![rest.clone(), rest];
        assert!(
            matches!(run(&input, &quick(), &job), Err(Error::Input(m)) if m.contains("never moves"))
        );
        // Nothing ran: the job never entered a stage.
        assert_eq!(job.progress().0, "");
    }

    #[test]
    fn cancellation_stops_the_run() {
        let ch = synth::snake(0).unwrap();
        let job = Job::new();
        job.cancel();
        assert_eq!(
            run(&example_input(&ch), &quick(), &job).unwrap_err(),
            Error::Cancelled
        );
    }
}
