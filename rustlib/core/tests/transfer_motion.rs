//! Motion transfer (MorphGS) end to end: bad input refused before work, a
//! fit that improves on its start, the output file's skin and clip, and
//! determinism on 1 and 2 threads.

use std::path::Path;

use limber_core::io::gltf::{self, ReadOptions};
use limber_core::io::gltf_edit::Source;
use limber_core::job::Job;
use limber_core::pipeline::transfer_motion::{gltf_io, run, Config};
use limber_core::Error;
use limber_testkit::synth::{self, Spec};
use limber_testkit::transfer::{pair, similarity};
use limber_testkit::video::asset_case;

fn quick(iterations: usize) -> Config {
    Config {
        iterations,
        stage1_iterations: iterations / 2,
        gaussians: 800,
        ..Config::default()
    }
}

#[test]
fn bad_input_is_refused_before_any_work() {
    let spec = Spec {
        seed: 1,
        detail: 0.5,
        frames: 3,
    };
    let t = synth::quadruped_with(&spec).unwrap();
    let p = pair("q", &t, &t, 48).unwrap();
    let refuse = |input: &limber_core::pipeline::transfer_motion::Input, needle: &str| match run(
        input,
        &quick(5),
        &Job::new(),
    ) {
        Err(Error::Input(m)) => assert!(m.contains(needle), "{m}"),
        other => panic!("expected an input error naming {needle:?}, got {other:?}"),
    };
    let mut one = p.input.clone();
    one.video.masks.truncate(1);
    one.video.rgb.truncate(1);
    refuse(&one, "at least 2 frames");
    let mut empty = p.input.clone();
    empty.video.masks[1].iter_mut().for_each(|v| *v = 0.0);
    refuse(&empty, "mask 1 is empty");
    let mut small = p.input.clone();
    small.video.masks[2].truncate(10);
    refuse(&small, "frame 2 is not");
    let bad = Config {
        stage1_iterations: 10,
        ..quick(5)
    };
    assert!(matches!(
        run(&p.input, &bad, &Job::new()),
        Err(Error::Input(_))
    ));
}

#[test]
fn similarity_recovers_a_known_transform() {
    let a: Vec<glam::DVec3> = (0..10)
        .map(|i| glam::DVec3::new(i as f64, (i * i) as f64 * 0.1, (i as f64).sin()))
        .collect();
    let r = glam::DMat3::from_quat(glam::DQuat::from_euler(glam::EulerRot::XYZ, 0.3, -0.5, 1.1));
    let b: Vec<glam::DVec3> = a
        .iter()
        .map(|p| 1.7 * (r * *p) + glam::DVec3::new(1.0, 2.0, 3.0))
        .collect();
    let (s, rr, t) = similarity(&a, &b);
    assert!((s - 1.7).abs() < 1e-9, "{s}");
    for (p, q) in a.iter().zip(&b) {
        assert!((s * (rr * *p) + t - *q).length() < 1e-8);
    }
}

#[test]
fn the_fit_improves_on_its_start_and_is_the_same_on_any_thread_count() {
    let spec = Spec {
        seed: 2,
        detail: 0.6,
        frames: 4,
    };
    let t = synth::quadruped_with(&spec).unwrap();
    let s = synth::stretched(&t, &|n| if n.contains("leg") { 1.25 } else { 1.0 }).unwrap();
    let p = pair("q", &t, &s, 64).unwrap();
    let go = |threads: usize, iterations: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| run(&p.input, &quick(iterations), &Job::new()).unwrap())
    };
    let (start, start_report) = go(1, 1);
    let (a, ra) = go(1, 60);
    let (b, rb) = go(2, 60);
    assert_eq!(a.rest_vertices, b.rest_vertices);
    assert_eq!(a.rotations, b.rotations);
    assert_eq!(ra.iou, rb.iou);
    assert!(
        ra.mean_iou > start_report.mean_iou + 0.05,
        "IoU {} after 60 steps, {} at the start",
        ra.mean_iou,
        start_report.mean_iou
    );
    let first: f64 = ra.loss_history[..5].iter().sum::<f64>() / 5.0;
    let last: f64 = ra.loss_history[55..].iter().sum::<f64>() / 5.0;
    assert!(last < first, "loss {first} -> {last}");
    assert_eq!(start.vertices.len(), 4);
}

#[test]
fn the_output_file_binds_the_targets_meshes_to_the_adapted_skeleton() {
    let case = asset_case("CesiumMan.glb", "", 3, 48).unwrap();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/CesiumMan.glb");
    let source = Source::read(&path, &ReadOptions::default()).unwrap();
    let rig = gltf_io::target_from_source(&source).unwrap();
    let input = limber_core::pipeline::transfer_motion::Input {
        mesh: rig.mesh.clone(),
        skeleton: rig.skeleton.clone(),
        weights: rig.weights.clone(),
        colours: rig.colours.clone(),
        camera: case.input.camera.clone(),
        world_from_object: glam::Mat4::IDENTITY,
        video: case.input.video.clone(),
    };
    let (out, report) = run(&input, &quick(4), &Job::new()).unwrap();
    assert_eq!(report.bone_lengths.len(), rig.skeleton.len());
    let (bytes, _) = gltf_io::write_output(&source, &rig, &out, 24.0, false).unwrap();
    let dir = std::env::temp_dir().join(format!("limber_transfer_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("out.glb");
    std::fs::write(&file, &bytes).unwrap();
    let scene = gltf::read_path_with(&file, &ReadOptions::default()).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    // The same meshes and vertex counts, one skin of the same joints.
    assert_eq!(scene.meshes.len(), source.scene().meshes.len());
    for (a, b) in scene.meshes.iter().zip(&source.scene().meshes) {
        assert_eq!(a.positions.len(), b.positions.len());
        assert!(a
            .morph_targets
            .iter()
            .any(|t| t.name == gltf_io::OFFSETS_TARGET));
    }
    let skin = scene
        .skeletons
        .iter()
        .find(|s| s.joint_names == rig.skeleton.names)
        .expect("a skin of the target's joints");
    assert_eq!(skin.parents, rig.skeleton.parents);
    // Its rest pose is the adapted skeleton and equals its bind pose.
    let mut world = vec![glam::Mat4::IDENTITY; skin.parents.len()];
    for j in 0..skin.parents.len() {
        let local = skin.rest_local[j].matrix();
        world[j] = match skin.parents[j] {
            None => local,
            Some(p) => world[p] * local,
        };
        let id = world[j] * skin.bind_from_world[j];
        assert!(
            id.abs_diff_eq(glam::Mat4::IDENTITY, 1e-4),
            "joint {j}: {id}"
        );
        let want = out.armature_from_bone_rest[j].w_axis.truncate();
        assert!((world[j].w_axis.truncate() - want).length() < 1e-4);
    }
    let clip = scene
        .clips
        .iter()
        .find(|c| c.name == gltf_io::CLIP_NAME)
        .expect("the transfer clip");
    assert_eq!(clip.times.len(), 3);
}

#[test]
fn exact_correspondences_pull_the_skeleton_toward_the_source() {
    use limber_core::pipeline::transfer_motion::{
        run_with, Correspondence, CorrespondenceProvider,
    };
    use limber_testkit::transfer::{scores_of, ExactCorrespondences};
    let spec = Spec {
        seed: 4,
        detail: 0.6,
        frames: 6,
    };
    let t = synth::quadruped_with(&spec).unwrap();
    let s = synth::stretched(&t, &|n| if n.contains("leg") { 1.3 } else { 1.0 }).unwrap();
    let p = pair("q", &t, &s, 96).unwrap();
    let exact = ExactCorrespondences::of(&s, &p.input.camera, 5).unwrap();
    let config = Config {
        lambda_keyp: 0.05,
        ..quick(80)
    };
    let score = |provider: Option<&dyn CorrespondenceProvider>| {
        let (out, report) = run_with(&p.input, &config, provider, &Job::new()).unwrap();
        let rest: Vec<glam::Vec3> = out
            .armature_from_bone_rest
            .iter()
            .map(|m| m.w_axis.truncate())
            .collect();
        (scores_of(&p, &rest, &out.joints), report)
    };
    let (without, _) = score(None);
    let (with, report) = score(Some(&exact));
    assert!(report.final_losses.keyp > 0.0);
    assert!(
        with.motion_error < without.motion_error && with.mpjpe < without.mpjpe,
        "with correspondences: MPJPE {} motion {}; without: {} {}",
        with.mpjpe,
        with.motion_error,
        without.mpjpe,
        without.motion_error
    );
    // A match past the mesh's vertices is the provider's fault, named.
    struct Bad;
    impl CorrespondenceProvider for Bad {
        fn name(&self) -> &str {
            "bad"
        }
        fn frames(&self) -> usize {
            6
        }
        fn correspondences(&self, _: usize) -> limber_core::Result<Vec<Correspondence>> {
            Ok(vec![Correspondence {
                vertex: 1_000_000,
                pixel: [1.0, 1.0],
            }])
        }
    }
    match run_with(&p.input, &config, Some(&Bad), &Job::new()) {
        Err(Error::Provider(m)) => assert!(m.contains("vertex 1000000"), "{m}"),
        other => panic!("expected a provider error, got {other:?}"),
    }
}
