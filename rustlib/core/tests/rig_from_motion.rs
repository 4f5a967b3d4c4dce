//! Rig from motion end to end on procedural characters with known rigs
//! (`limber_testkit::synth`) and on small hand-made meshes: rigid parts,
//! mirror planes, a known up, skin from motion, learnt joints, bone budgets,
//! determinism, and input errors before any work. Quick schedules; the
//! quality table in bench/RESULTS.md measures the default one.

use glam::{Quat, Vec3};
use limber_core::mesh::TriMesh;
use limber_core::pipeline::rig_from_motion::dense::{mirror_axis, NormalisedFrame};
use limber_core::pipeline::rig_from_motion::{
    metrics, run, Config, Ground, Input, Motion, MotionSource, Report, POOR_FIT_PERCENT,
};
use limber_core::{Error, Job};
use limber_testkit::synth;

fn example_input(ch: &synth::Character) -> Input {
    Input {
        mesh: ch.mesh.clone(),
        motions: vec![Motion::example(
            "clip",
            ch.clip.fps,
            Ground::Grounded,
            ch.frames.clone(),
        )],
        up: None,
    }
}

/// [`example_input`] with the mesh and every frame turned by `turn`.
fn turned_example_input(ch: &synth::Character, turn: impl Fn(Vec3) -> Vec3) -> Input {
    let mut input = example_input(ch);
    input.mesh = TriMesh::new(
        ch.mesh.positions.iter().map(|&p| turn(p)).collect(),
        ch.mesh.triangles.clone(),
    )
    .unwrap();
    for f in example_frames_mut(&mut input).iter_mut() {
        for p in f.iter_mut() {
            *p = turn(*p);
        }
    }
    input
}

fn example_frames_mut(input: &mut Input) -> &mut Vec<Vec<Vec3>> {
    match &mut input.motions[0].source {
        MotionSource::Example { frames } => frames,
        _ => unreachable!("the test input is an example motion"),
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

/// Rigid parts hinged on their surface (a cabinet's lid and doors): the
/// medial skeleton has no joint on the hinge lines and fits poorly, so
/// the rig is made of the motion's rigid parts instead, with each joint
/// on its hinge line, mirrored doors named as a pair, and the report
/// says which source the bones came from.
#[test]
fn hinged_parts_are_rigged_as_rigid_parts_on_their_hinges() {
    let ch = synth::hinged_box(0).unwrap();
    let (out, report) = run(&example_input(&ch), &quick(), &Job::new()).unwrap();
    assert_eq!(report.joint_source, "rigid_parts", "{report:?}");
    assert_eq!((report.rigid_parts, out.heads.len()), (4, 4), "{report:?}");
    let rmse = report.fit_rmse_percent_diagonal[0].unwrap();
    assert!(rmse < 0.01, "{rmse}");
    assert!(
        report.warnings.iter().any(|w| w.contains("rigid parts")),
        "{:?}",
        report.warnings
    );
    // Every true hinge has a bone head on its hinge line (the lid's
    // runs along x, the doors' along z).
    let true_heads = ch.skeleton.rest_heads();
    let names = &ch.skeleton.names;
    for (name, off_axis) in [("lid", [1usize, 2]), ("door.L", [0, 1]), ("door.R", [0, 1])] {
        let t = true_heads[names.iter().position(|n| n == name).unwrap()];
        let best = out
            .heads
            .iter()
            .map(|h| {
                off_axis
                    .iter()
                    .map(|&a| (h[a] - t[a]).abs())
                    .fold(0.0f32, f32::max)
            })
            .fold(f32::INFINITY, f32::min);
        assert!(
            best < 2e-3,
            "{name}: nearest head off its hinge line by {best}"
        );
    }
    assert_eq!(
        out.bone_names.iter().filter(|n| n.ends_with(".L")).count(),
        1,
        "{:?}",
        out.bone_names
    );
    assert_eq!(
        out.bone_names.iter().filter(|n| n.ends_with(".R")).count(),
        1,
        "{:?}",
        out.bone_names
    );
    // Rigid parts: one influence of weight 1 per vertex.
    let k = out.influences;
    let lightest = (0..ch.mesh.vertex_count())
        .map(|v| out.weight_values[v * k])
        .fold(1.0f32, f32::min);
    let blended = (0..ch.mesh.vertex_count())
        .filter(|&v| out.weight_values[v * k] < 1.0)
        .count();
    assert!(lightest == 1.0, "lightest {lightest}, {blended} blended");
}

/// Disconnected parts that never move together (two balls sliding apart
/// along different axes): no rotation about a joint between them can
/// reproduce two independent slides, so the medial rig fits poorly and
/// the rig is made of the two parts, each bone following its ball.
#[test]
fn disconnected_parts_that_never_move_together_get_a_bone_each() {
    use limber_core::mesh::shapes::{concat, uv_sphere};
    let left = uv_sphere(Vec3::new(-0.6, 0.0, 0.3), 0.3, 12, 8);
    let right = uv_sphere(Vec3::new(0.6, 0.0, 0.3), 0.3, 12, 8);
    let split = left.vertex_count();
    let mesh = concat(&[left, right]);
    let frames: Vec<Vec<Vec3>> = (0..12)
        .map(|t| {
            let a = (t as f32 * 0.5).sin() * 0.2;
            mesh.positions
                .iter()
                .enumerate()
                .map(|(v, &p)| {
                    if v < split {
                        p + Vec3::Z * a
                    } else {
                        p + Vec3::Y * a
                    }
                })
                .collect()
        })
        .collect();
    let input = Input {
        mesh,
        motions: vec![Motion::example("slides", 12.0, Ground::Grounded, frames)],
        up: Some(Vec3::Z),
    };
    let (out, report) = run(&input, &quick(), &Job::new()).unwrap();
    assert_eq!(report.joint_source, "rigid_parts", "{report:?}");
    assert_eq!(out.heads.len(), 2);
    // Sliding parts have no pivot: the joint stays where they meet,
    // between the balls, never far off.
    let (lo, hi) = input.mesh.bounds();
    for h in &out.heads {
        assert!(
            h.cmpge(lo - 0.05).all() && h.cmple(hi + 0.05).all(),
            "{h} outside {lo} {hi}"
        );
    }
    assert!(
        report.fit_rmse_percent_diagonal[0].unwrap() < 0.01,
        "{report:?}"
    );
    let k = out.influences;
    let bone = |v: usize| out.weight_indices[v * k];
    assert!((0..split).all(|v| bone(v) == bone(0)));
    assert!((split..input.mesh.vertex_count()).all(|v| bone(v) != bone(0)));
}

/// The documented behaviour on an open sheet (no volume): voxelised by
/// winding numbers as a shell about a voxel thick, it is rigged like any
/// other mesh and reproduces its motion.
#[test]
fn an_open_sheet_is_rigged_as_a_thin_shell() {
    let n = 10;
    let positions: Vec<Vec3> = (0..n * n)
        .map(|i| Vec3::new((i % n) as f32 / 9.0, (i / n) as f32 / 9.0, 0.0))
        .collect();
    let mut triangles = Vec::new();
    for y in 0..n - 1 {
        for x in 0..n - 1 {
            let i = (y * n + x) as u32;
            let n = n as u32;
            triangles.push([i, i + 1, i + n + 1]);
            triangles.push([i, i + n + 1, i + n]);
        }
    }
    let mesh = TriMesh::new(positions, triangles).unwrap();
    let frames: Vec<Vec<Vec3>> = (0..3)
        .map(|t| {
            mesh.positions
                .iter()
                .map(|&p| p + Vec3::Z * (p.x * t as f32 * 0.1))
                .collect()
        })
        .collect();
    let input = Input {
        mesh,
        motions: vec![Motion::example("wave", 12.0, Ground::Grounded, frames)],
        up: None,
    };
    let (_, report) = run(&input, &quick(), &Job::new()).unwrap();
    assert_eq!(report.joint_source, "medial_skeleton");
    assert!(
        report.occupied_voxels > 0 && report.dense_joints > 1,
        "{report:?}"
    );
    assert!(
        report.fit_rmse_percent_diagonal[0].unwrap() < 1.0,
        "{report:?}"
    );
}

/// With the rigid-part source off, the documented behaviour on hinges:
/// the fit stays poor and the report says so.
#[test]
fn hinged_parts_without_rigid_parts_give_a_poor_fit_warning() {
    let ch = synth::hinged_box(0).unwrap();
    let config = Config {
        rigid_parts: false,
        ..quick()
    };
    let (_, report) = run(&example_input(&ch), &config, &Job::new()).unwrap();
    assert_eq!(report.joint_source, "medial_skeleton");
    let rmse = report.fit_rmse_percent_diagonal[0].unwrap();
    assert!(rmse > POOR_FIT_PERCENT, "{report:?}");
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.contains("hinge") && w.contains("'clip'")),
        "{:?}",
        report.warnings
    );
}

/// A biped whose data is turned so its mirror plane is object z = 0 (as
/// CesiumMan's in Blender): the frame finds the plane and turns it back
/// (this turn, (x, y, z) -> (y, z, x), is exactly the frame's inverse,
/// so the fit sees the upright biped), and the limbs' pairs mirror
/// across object z.
#[test]
fn a_turned_biped_is_paired_across_its_own_mirror_plane() {
    let ch = synth::biped(0).unwrap();
    let turn = glam::Mat3::from_cols(Vec3::Z, Vec3::X, Vec3::Y);
    let input = turned_example_input(&ch, |p| turn * p);
    let (out, report) = run(&input, &quick(), &Job::new()).unwrap();
    assert_eq!(report.mirror_axis, "z");
    assert!(
        report.fit_rmse_percent_diagonal[0].unwrap() < 0.5,
        "{report:?}"
    );
    let (lo, hi) = input.mesh.bounds();
    let (centre_z, side) = ((lo.z + hi.z) * 0.5, (hi - lo).max_element());
    let mut pairs = 0;
    for (i, name) in out.bone_names.iter().enumerate() {
        let Some(stem) = name.strip_suffix(".L") else {
            continue;
        };
        let j = out
            .bone_names
            .iter()
            .position(|n| *n == format!("{stem}.R"))
            .unwrap();
        let mut m = out.heads[j];
        m.z = 2.0 * centre_z - m.z;
        assert!((out.heads[i] - m).length() < 0.05 * side, "{name}");
        pairs += 1;
    }
    assert!(pairs >= 2, "{:?}", out.bone_names);
}

/// The biped laid on its back (its up is object -y). Without `up` the
/// frame keeps object z as up and the fit at these quick settings is
/// much worse than upright (4.1 % against 0.18 % RMSE, measured before
/// `up` existed); told
/// its up, the frame stands it upright and the fit matches the upright
/// one.
#[test]
fn a_known_up_stands_a_lying_biped_upright() {
    let ch = synth::biped(0).unwrap();
    let turn = glam::Quat::from_rotation_x(std::f32::consts::FRAC_PI_2);
    let mut input = turned_example_input(&ch, |p| turn * p);
    input.up = Some(turn * Vec3::Z);
    let (out, report) = run(&input, &quick(), &Job::new()).unwrap();
    assert_eq!(report.mirror_axis, "x");
    assert!(
        (Vec3::from_array(report.up) - turn * Vec3::Z).length() < 1e-5,
        "{:?}",
        report.up
    );
    let upright = run(&example_input(&ch), &quick(), &Job::new()).unwrap().1;
    let (lying, standing) = (
        report.fit_rmse_percent_diagonal[0].unwrap(),
        upright.fit_rmse_percent_diagonal[0].unwrap(),
    );
    assert!(
        lying < 0.5 && (lying - standing).abs() < 0.02,
        "{lying} vs {standing}"
    );
    assert_eq!(out.bone_names.len(), upright.bones);
}

#[test]
fn snake_is_rigged_from_its_wave_with_joints_on_the_true_chain() {
    let ch = synth::snake(0).unwrap();
    let (out, report) = run(&example_input(&ch), &quick(), &Job::new()).unwrap();
    // A smoke test at a tenth of the default steps; the quality table in
    // bench/RESULTS.md measures the default schedule.
    assert!(
        report.fit_rmse_percent_diagonal[0].unwrap() < 2.0,
        "{report:?}"
    );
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

/// The skin solved against the example motion (with bone-motion
/// refits between solves) reproduces it better than the RBF skin it
/// starts from, and stays a valid skin: at most `max_influences`
/// non-negative weights per vertex summing to one.
#[test]
fn the_skin_solved_from_the_motion_beats_the_rbf_skin() {
    let ch = synth::snake(0).unwrap();
    let (out, report) = run(&example_input(&ch), &quick(), &Job::new()).unwrap();
    assert_eq!(report.skin_weights, "solved");
    let solved = report.fit_rmse_percent_diagonal[0].unwrap();
    let rbf = report.rbf_skin_rmse_percent_diagonal[0].unwrap();
    assert!(solved < 0.8 * rbf, "solved {solved} % vs RBF {rbf} %");
    assert_eq!(out.influences, 4);
    for row in out.weight_values.chunks(out.influences) {
        assert!(row.iter().all(|&w| w >= 0.0), "{row:?}");
        assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-4, "{row:?}");
    }
    assert!(report.timings.iter().any(|(n, _)| n == "skin weights"));
}

/// Joint positions learnt in the refinement (`Config::learn_joints`)
/// reproduce the motion better than the post-processed medial joints,
/// and stay inside the mesh's box.
#[test]
fn learnt_joints_fit_better_and_stay_inside_the_mesh() {
    let ch = synth::snake(0).unwrap();
    let fixed = Config {
        learn_joints: false,
        ..quick()
    };
    let (_, without) = run(&example_input(&ch), &fixed, &Job::new()).unwrap();
    let (out, with) = run(&example_input(&ch), &quick(), &Job::new()).unwrap();
    let rmse = |r: &Report| r.fit_rmse_percent_diagonal[0].unwrap();
    assert!(
        rmse(&with) < 0.9 * rmse(&without),
        "{} vs {}",
        rmse(&with),
        rmse(&without)
    );
    let (lo, hi) = ch.mesh.bounds();
    let slack = 1e-3 * (hi - lo).length();
    for h in &out.heads {
        assert!(
            h.cmpge(lo - Vec3::splat(slack)).all() && h.cmple(hi + Vec3::splat(slack)).all(),
            "{h} outside {lo}..{hi}"
        );
    }
}

/// A bone budget caps a rigid-part rig too (one bone per part).
#[test]
fn a_bone_budget_caps_the_rigid_parts() {
    let ch = synth::snake(0).unwrap();
    // Learnt joints let three bones fit the snake well enough that
    // rigid parts are not tried; this test is about the parts' cap.
    let cfg = Config {
        max_bones: 3,
        learn_joints: false,
        ..quick()
    };
    let (out, report) = run(&example_input(&ch), &cfg, &Job::new()).unwrap();
    assert_eq!(report.joint_source, "rigid_parts", "{report:?}");
    assert!(out.bone_names.len() <= 3, "{:?} {report:?}", out.bone_names);
}

/// `max_bones` caps the rig by pruning the least certain joints first.
#[test]
fn a_bone_budget_caps_the_rig() {
    let ch = synth::snake(0).unwrap();
    let cfg = Config {
        max_bones: 5,
        rigid_parts: false,
        ..quick()
    };
    let (out, report) = run(&example_input(&ch), &cfg, &Job::new()).unwrap();
    assert!(out.bone_names.len() <= 5, "{:?}", out.bone_names);
    assert!(report.prune_logit > cfg.prune_logit, "{report:?}");
    assert!(
        report.fit_rmse_percent_diagonal[0].unwrap() < 5.0,
        "{report:?}"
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
    example_frames_mut(&mut input).truncate(1);
    assert!(matches!(run(&input, &quick(), &job), Err(Error::Input(m)) if m.contains("1 frame")));
    let mut input = example_input(&ch);
    example_frames_mut(&mut input)[3][7].x = f32::NAN;
    assert!(
        matches!(run(&input, &quick(), &job), Err(Error::Input(m)) if m.contains("frame 3 vertex 7"))
    );
    let mut input = example_input(&ch);
    example_frames_mut(&mut input)[2].pop();
    assert!(
        matches!(run(&input, &quick(), &job), Err(Error::Input(m)) if m.contains("vertex count"))
    );
    let mut input = example_input(&ch);
    let rest = input.mesh.positions.clone();
    *example_frames_mut(&mut input) = vec![rest.clone(), rest];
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

// ------------------------------------------------------ normalised frame

fn turned(mesh: &TriMesh, q: Quat) -> TriMesh {
    TriMesh::new(
        mesh.positions.iter().map(|&p| q * p).collect(),
        mesh.triangles.clone(),
    )
    .unwrap()
}

/// The biped (mirror plane x = 0) stays as it is; turned so its mirror
/// axis is object y or z, the frame turns it back: the normalised rest
/// shapes agree up to the (mirror-preserving) turn, and the mirror plane
/// is normalised x = 0 in every case.
#[test]
fn the_mirror_plane_lands_on_normalised_x() {
    let biped = synth::biped(0).unwrap().mesh;
    let cases = [
        (Quat::IDENTITY, 0usize),
        // x -> y: mirror axis y.
        (Quat::from_rotation_z(std::f32::consts::FRAC_PI_2), 1),
        // x -> z (Y-up glTF data seen in Blender): mirror axis z.
        (Quat::from_rotation_y(-std::f32::consts::FRAC_PI_2), 2),
    ];
    for (q, axis) in cases {
        let mesh = turned(&biped, q);
        let (lo, hi) = mesh.bounds();
        assert_eq!(
            mirror_axis(&mesh.positions, (lo + hi) * 0.5, [true; 3]),
            axis
        );
        let frame = NormalisedFrame::of_mesh(&mesh).unwrap();
        assert_eq!(frame.mirror_axis_name(), ["x", "y", "z"][axis]);
        assert!((frame.norm_from_object.determinant() - 1.0).abs() < 1e-6);
        let norm: Vec<Vec3> = mesh.positions.iter().map(|&p| frame.to_norm(p)).collect();
        // Mirror image across normalised x = 0 lands on the mesh.
        let worst = norm
            .iter()
            .step_by(37)
            .map(|p| {
                let m = Vec3::new(-p.x, p.y, p.z);
                norm.iter()
                    .map(|r| (*r - m).length())
                    .fold(f32::INFINITY, f32::min)
            })
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-3, "axis {axis}: mirror error {worst}");
        for &p in mesh.positions.iter().step_by(101) {
            assert!((frame.from_norm(frame.to_norm(p)) - p).length() < 1e-5);
            let m = frame.norm_from_object_mat4().transform_point3(p);
            assert!((m - frame.to_norm(p)).length() < 1e-5);
        }
    }
}

/// With the world's up known, the frame turns the mirror plane onto
/// normalised x = 0 and up onto +z, for any proper turn of the biped
/// (whose up is +z and mirror plane x = 0), axis-aligned or not.
#[test]
fn a_known_up_lands_on_normalised_z() {
    let biped = synth::biped(0).unwrap().mesh;
    let half = std::f32::consts::FRAC_PI_2;
    let turns = [
        Quat::IDENTITY,
        // Y-up data (glTF) turned into Blender: up is object -y... or +y.
        Quat::from_rotation_x(half),
        Quat::from_rotation_x(-half),
        // Mirror plane on object z and up on object -y, as CesiumMan
        // in Blender: without up the frame would take +y as up.
        Quat::from_rotation_x(half) * Quat::from_rotation_y(-half),
        Quat::from_rotation_z(half),
        Quat::from_rotation_y(std::f32::consts::PI),
    ];
    for (i, &q) in turns.iter().enumerate() {
        let mesh = turned(&biped, q);
        let frame = NormalisedFrame::of_mesh_with_up(&mesh, Some(q * Vec3::Z)).unwrap();
        let n = frame.norm_from_object;
        assert!((n.determinant() - 1.0).abs() < 1e-5, "turn {i}");
        // Up lands on +z; the mirror normal (q x) on +-x.
        assert!(
            (n * (q * Vec3::Z) - Vec3::Z).length() < 1e-5,
            "turn {i}: {}",
            n * (q * Vec3::Z)
        );
        assert!((n * (q * Vec3::X)).x.abs() > 1.0 - 1e-5, "turn {i}");
    }
    // A tilted up (no object axis is up) still lands on +z.
    let tilt = Quat::from_rotation_x(0.3);
    let mesh = turned(&biped, tilt);
    let frame = NormalisedFrame::of_mesh_with_up(&mesh, Some(tilt * Vec3::Z)).unwrap();
    assert_eq!(frame.mirror_axis_name(), "x");
    assert!((frame.norm_from_object * (tilt * Vec3::Z) - Vec3::Z).length() < 1e-5);
    for bad in [Vec3::ZERO, Vec3::new(f32::NAN, 0.0, 1.0)] {
        assert!(matches!(
            NormalisedFrame::of_mesh_with_up(&biped, Some(bad)),
            Err(Error::Input(_))
        ));
    }
}
