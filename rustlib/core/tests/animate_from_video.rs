//! Animate from video on procedural characters with known motion: render
//! the true animation through a fixed perspective camera with the core
//! renderer, animate the static mesh back from the frames, and compare
//! per-vertex positions with the truth.

use glam::{Mat4, Vec3};
use limber_core::io::gltf::ReadOptions;
use limber_core::io::gltf_edit::Source;
use limber_core::io::scene::Clip;
use limber_core::job::Job;
use limber_core::mesh::TriMesh;
use limber_core::pipeline::animate_from_video::gltf_io::rig_from_source;
use limber_core::pipeline::animate_from_video::render::{render, Look, Silhouette};
use limber_core::pipeline::animate_from_video::shape_flow::GuidanceMeshes;
use limber_core::pipeline::animate_from_video::{run, Config, Input, ShapeFlowProvider, Video};
use limber_core::pipeline::rig_from_motion::gltf_io::sample_frame;
use limber_core::pipeline::rig_from_motion::sds::orbit_camera;
use limber_core::render::{Camera, EdgeTopology};
use limber_core::skel::{Skeleton, SparseWeights};
use limber_testkit::synth::{self, Character, Spec};
use std::path::Path;

/// A colour per vertex from its strongest bone: distinct limbs look
/// distinct, as a texture's parts do.
fn bone_colours(c: &Character) -> Vec<[f32; 3]> {
    let k = c.weights.k;
    (0..c.mesh.vertex_count())
        .map(|v| {
            let row = &c.weights.values[v * k..(v + 1) * k];
            let best = (0..k)
                .max_by(|&a, &b| row[a].total_cmp(&row[b]))
                .unwrap_or(0);
            let j = c.weights.indices[v * k + best] as f32;
            let h = (j * 0.618_034).fract();
            [
                0.2 + 0.7 * (6.283 * h).cos().abs(),
                0.2 + 0.7 * (6.283 * (h + 0.33)).cos().abs(),
                0.2 + 0.7 * (6.283 * (h + 0.66)).cos().abs(),
            ]
        })
        .collect()
}

fn camera_for(mesh: &TriMesh, resolution: u32) -> Camera {
    let (lo, hi) = mesh.bounds();
    let centre = (lo + hi) / 2.0;
    let diag = (hi - lo).length() as f64;
    let mut cam = orbit_camera(35.0, 15.0, 2.2 * diag, 40.0, resolution);
    for (r, o) in [centre.x, centre.y, centre.z].iter().enumerate() {
        cam.world_from_camera[r][3] += *o as f64;
    }
    cam
}

struct Case {
    input: Input,
    truth: Vec<Vec<Vec3>>,
    diagonal: f32,
}

/// The video of `frames` (true vertex positions per frame) through a
/// fixed camera, rendered by the core renderer in the mesh's colours.
fn case_of(
    mesh: &TriMesh,
    skeleton: &Skeleton,
    weights: &SparseWeights<f32>,
    colours: Vec<[f32; 3]>,
    frames: Vec<Vec<Vec3>>,
    fps: f32,
    resolution: u32,
) -> Case {
    let camera = camera_for(mesh, resolution);
    let view = camera.view().unwrap();
    let look = Look {
        triangles: mesh.triangles.clone(),
        topology: EdgeTopology::new(&mesh.triangles, mesh.vertex_count()).unwrap(),
        colours: colours.iter().flatten().copied().collect(),
        world_from_object: Mat4::IDENTITY,
    };
    let mut rgb = Vec::new();
    let mut masks = Vec::new();
    for f in &frames {
        let r = render(&view, &look, f, Silhouette::Antialiased).unwrap();
        rgb.push(r.colour.clone());
        // A mask is a coverage in [0, 1]; the antialiased silhouette of
        // overlapping parts can step past it by the overlap.
        masks.push(r.silhouette.iter().map(|v| v.clamp(0.0, 1.0)).collect());
    }
    let (lo, hi) = mesh.bounds();
    Case {
        input: Input {
            mesh: mesh.clone(),
            skeleton: skeleton.clone(),
            weights: weights.clone(),
            colours,
            camera,
            world_from_object: Mat4::IDENTITY,
            video: Video { rgb, masks, fps },
            rig_source: "mesh skin".into(),
        },
        truth: frames,
        diagonal: (hi - lo).length(),
    }
}

fn case(c: &Character, resolution: u32) -> Case {
    case_of(
        &c.mesh,
        &c.skeleton,
        &c.weights,
        bone_colours(c),
        c.frames.clone(),
        c.clip.fps,
        resolution,
    )
}

/// Mean per-vertex error over frames, % of the rest diagonal.
fn mean_error(result: &[Vec<Vec3>], truth: &[Vec<Vec3>], diagonal: f32) -> f64 {
    let mut s = 0f64;
    let mut n = 0usize;
    for (a, b) in result.iter().zip(truth) {
        for (p, q) in a.iter().zip(b) {
            s += (*p - *q).length() as f64;
            n += 1;
        }
    }
    100.0 * s / n as f64 / diagonal as f64
}

/// Mean norm of the third difference of vertex positions over frames,
/// % of the diagonal (the jitter measure).
fn jitter(frames: &[Vec<Vec3>], diagonal: f32) -> f64 {
    let mut s = 0f64;
    let mut n = 0usize;
    for l in 3..frames.len() {
        for v in 0..frames[l].len() {
            let d =
                frames[l][v] - 3.0 * frames[l - 1][v] + 3.0 * frames[l - 2][v] - frames[l - 3][v];
            s += d.length() as f64;
            n += 1;
        }
    }
    100.0 * s / n.max(1) as f64 / diagonal as f64
}

/// The settings every case here runs with: the defaults at a test's
/// budget (the quality table in `bench/RESULTS.md` runs the full 200).
fn quick() -> Config {
    Config {
        epochs: 120,
        ..Config::default()
    }
}

struct Scores {
    error: f64,
    floor: f64,
    iou: f64,
    jitter: f64,
    true_jitter: f64,
}

fn score(
    c: &Character,
    resolution: u32,
    config: &Config,
    guidance: Option<&GuidanceMeshes>,
) -> Scores {
    score_case(&case(c, resolution), config, guidance)
}

fn score_case(case: &Case, config: &Config, guidance: Option<&GuidanceMeshes>) -> Scores {
    let provider = guidance.map(|g| g as &dyn ShapeFlowProvider);
    let (out, report) = run(&case.input, config, provider, &Job::new()).expect("animate");
    assert_eq!(out.vertices.len(), case.truth.len());
    assert_eq!(
        report.correction_fitted,
        guidance.is_some(),
        "the correction is fitted with guidance only"
    );
    let static_mesh: Vec<Vec<Vec3>> = vec![case.input.mesh.positions.clone(); case.truth.len()];
    Scores {
        error: mean_error(&out.vertices, &case.truth, case.diagonal),
        floor: mean_error(&static_mesh, &case.truth, case.diagonal),
        iou: report.mean_iou,
        jitter: jitter(&out.vertices, case.diagonal),
        true_jitter: jitter(&case.truth, case.diagonal),
    }
}

/// A real character read by `gltf_io` (its own skin, texture colours) and
/// `frames` evenly spaced keys of its clip named like `clip` as the truth.
fn asset_case(file: &str, clip: &str, frames: usize, resolution: u32) -> Case {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(file);
    let source = Source::read(&path, &ReadOptions::default()).unwrap();
    let rig = rig_from_source(&source).unwrap();
    let scene = source.scene();
    let clip = scene
        .clips
        .iter()
        .find(|c| c.name.contains(clip))
        .unwrap_or_else(|| panic!("{file} has no clip named like {clip:?}"));
    let keys = clip.times.len();
    assert!(keys >= frames, "{file}'s {} has {keys} keys", clip.name);
    let sample = |clip: &Clip, k: usize| -> Vec<Vec3> {
        rig.parts
            .iter()
            .flat_map(|part| sample_frame(scene, part.mesh, clip, k).unwrap())
            .collect()
    };
    // The merged rest mesh is what the file shows with nothing animating.
    let rest = sample(&Clip::default(), 0);
    assert!(rest
        .iter()
        .zip(&rig.mesh.positions)
        .all(|(a, b)| (*a - *b).length() < 1e-4));
    let truth: Vec<Vec<Vec3>> = (0..frames)
        .map(|i| sample(clip, i * (keys - 1) / (frames - 1)))
        .collect();
    let span = clip.times[keys - 1] - clip.times[0];
    let fps = (frames - 1) as f32 / span.max(1e-3);
    case_of(
        &rig.mesh,
        &rig.skeleton,
        &rig.weights,
        rig.colours.clone(),
        truth,
        fps,
        resolution,
    )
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
/// 4.4% of the diagonal (rest pose 7.2%), IoU 0.80, well short of the
/// procedural walk's 0.97: a guard against regressions and the open gap
/// the note records, not a claim of quality.
#[test]
fn cesium_mans_walk_is_recovered_from_a_video_of_it() {
    let case = asset_case("CesiumMan.glb", "", 12, 128);
    let s = score_case(&case, &Config::default(), None);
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
/// of the cycle at 128 px. Measured at the defaults: error 3.2% (rest pose
/// 4.2%), IoU 0.94.
#[test]
fn the_robot_of_rigid_parts_walks_from_a_video_of_it() {
    let case = asset_case("RobotExpressive.glb", "Walking", 12, 128);
    let s = score_case(&case, &Config::default(), None);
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
