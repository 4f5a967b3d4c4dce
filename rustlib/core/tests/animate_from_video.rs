//! Animate from video on characters with known motion: render the true
//! animation through a fixed perspective camera with the core renderer,
//! animate the static mesh back from the frames, and compare per-vertex
//! positions with the truth (`limber_testkit::video`).

use limber_core::mesh::TriMesh;
use limber_core::pipeline::animate_from_video::shape_flow::GuidanceMeshes;
use limber_core::pipeline::animate_from_video::Config;
use limber_testkit::synth::{self, Character, Spec};
use limber_testkit::video::{asset_case, case, score_case, Scores};

/// The settings every case here runs with: the defaults at a test's
/// budget (the quality table in `bench/RESULTS.md` runs the full 200).
fn quick() -> Config {
    Config {
        epochs: 120,
        ..Config::default()
    }
}

fn score(
    c: &Character,
    resolution: u32,
    config: &Config,
    guidance: Option<&GuidanceMeshes>,
) -> Scores {
    let s = score_case(&case(c, resolution).expect("video"), config, guidance).expect("animate");
    assert_eq!(
        s.report.correction_fitted,
        guidance.is_some(),
        "the correction is fitted with guidance only"
    );
    s
}

#[test]
fn a_quadruped_walk_is_recovered_from_its_frames() {
    let c = synth::quadruped_with(&Spec {
        seed: 3,
        detail: 1.0,
        frames: 16,
    })
    .unwrap();
    let s = score(&c, 96, &quick(), None);
    eprintln!(
        "quadruped: error {:.2}% (static {:.2}%), IoU {:.3}, jitter {:.3} (truth {:.3})",
        s.error, s.floor, s.iou, s.jitter, s.true_jitter
    );
    assert!(
        s.error < 2.5 && s.error < 0.2 * s.floor,
        "error {}% vs static {}%",
        s.error,
        s.floor
    );
    assert!(s.iou > 0.95, "IoU {}", s.iou);
    assert!(
        s.jitter < 5.0 * s.true_jitter,
        "jitter {} vs truth {}",
        s.jitter,
        s.true_jitter
    );
}

/// A cabinet of rigid parts on hinges (0/1 weights, a thin lid, thin
/// doors) with Eq. 9's 3D shape guidance (here the true meshes,
/// which sit in root space since the base never moves): a single view
/// leaves a thin lid's swing ambiguous (unguided it swings the wrong way),
/// and the guidance is what the paper adds to settle it.
#[test]
fn shape_guidance_settles_the_cabinet_a_single_view_leaves_ambiguous() {
    let c = synth::hinged_box_with(&Spec {
        seed: 2,
        detail: 1.0,
        frames: 12,
    })
    .unwrap();
    assert!(c.clip.root_translation.iter().all(|t| *t == [0.0; 3]));
    assert!(c.clip.root_rotation.iter().all(|r| *r == [0.0; 3]));
    let meshes = c
        .frames
        .iter()
        .map(|f| TriMesh {
            positions: f.clone(),
            triangles: c.mesh.triangles.clone(),
        })
        .collect();
    let guidance = GuidanceMeshes::new(meshes).unwrap();
    let unguided = score(&c, 96, &quick(), None);
    let guided = score(&c, 96, &quick(), Some(&guidance));
    eprintln!(
        "hinged box: unguided error {:.2}%, guided {:.2}% (static {:.2}%), IoU {:.3} / {:.3}",
        unguided.error, guided.error, guided.floor, unguided.iou, guided.iou
    );
    assert!(
        guided.error < 3.0 && guided.error < 0.5 * guided.floor,
        "guided error {}% vs static {}%",
        guided.error,
        guided.floor
    );
    assert!(guided.error < 0.5 * unguided.error);
    assert!(guided.iou > 0.95, "IoU {}", guided.iou);
}

/// CesiumMan's walk (one textured skinned mesh, 19 joints) from twelve
/// frames of the whole cycle at 128 px: limbs cross in front of each other
/// and frame 0 is far from the rest pose. Measured at the defaults: error
/// 3.8% of the diagonal (rest pose 7.2%), IoU 0.79, well short of the
/// procedural walk's 0.99: a guard against regressions and the open gap
/// the note records, not a claim of quality.
#[test]
fn cesium_mans_walk_is_recovered_from_a_video_of_it() {
    let case = asset_case("CesiumMan.glb", "", 12, 128).expect("video");
    let s = score_case(&case, &Config::default(), None).expect("animate");
    eprintln!(
        "CesiumMan: error {:.2}% (static {:.2}%), IoU {:.3}, jitter {:.3} (truth {:.3})",
        s.error, s.floor, s.iou, s.jitter, s.true_jitter
    );
    assert!(
        s.error < 0.7 * s.floor,
        "error {}% vs static {}%",
        s.error,
        s.floor
    );
    assert!(s.iou > 0.75, "IoU {}", s.iou);
}

/// RobotExpressive's walk: a character of separate rigid parts (several
/// meshes, hard 0/1 weights on the limbs) under 43 joints, twelve frames
/// of the cycle at 128 px. Measured at the defaults: error 3.1% (rest pose
/// 4.2%), IoU 0.95.
#[test]
fn the_robot_of_rigid_parts_walks_from_a_video_of_it() {
    let case = asset_case("RobotExpressive.glb", "Walking", 12, 128).expect("video");
    let s = score_case(&case, &Config::default(), None).expect("animate");
    eprintln!(
        "RobotExpressive: error {:.2}% (static {:.2}%), IoU {:.3}, jitter {:.3} (truth {:.3})",
        s.error, s.floor, s.iou, s.jitter, s.true_jitter
    );
    assert!(
        s.error < 0.9 * s.floor,
        "error {}% vs static {}%",
        s.error,
        s.floor
    );
    assert!(s.iou > 0.9, "IoU {}", s.iou);
}

/// Same input and seed, same animation, on any thread count: the per-frame
/// work runs in parallel but every reduction has a fixed order. Guided, so
/// the shape flow, Eq. 9 and the correction network are covered too.
#[test]
fn same_seed_same_animation_on_any_thread_count() {
    use limber_core::job::Job;
    use limber_core::pipeline::animate_from_video::{run, ShapeFlowProvider};

    let cabinet = synth::hinged_box_with(&Spec {
        seed: 2,
        detail: 1.0,
        frames: 6,
    })
    .unwrap();
    let video = case(&cabinet, 48).unwrap();
    let guidance = GuidanceMeshes::new(
        cabinet
            .frames
            .iter()
            .map(|f| TriMesh {
                positions: f.clone(),
                triangles: cabinet.mesh.triangles.clone(),
            })
            .collect(),
    )
    .unwrap();
    let config = Config {
        epochs: 8,
        anchors: 512,
        guidance_samples: 512,
        ..Config::default()
    };
    let run_in = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let provider: &dyn ShapeFlowProvider = &guidance;
            run(&video.input, &config, Some(provider), &Job::new())
                .unwrap()
                .0
        })
    };
    let (a, b, c) = (run_in(1), run_in(2), run_in(3));
    for other in [&b, &c] {
        assert_eq!(a.vertices, other.vertices);
        assert_eq!(a.rotations, other.rotations);
        assert_eq!(a.root_translation, other.root_translation);
        assert_eq!(a.morph_deltas, other.morph_deltas);
    }
    assert!(a.morph_deltas.iter().flatten().any(|d| d.length() > 0.0));
}
