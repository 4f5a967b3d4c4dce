//! Tests of the video and score motion sources: gradients of the rendered
//! terms, recovery of known motions, determinism and bad inputs.

use std::sync::Arc;

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::dense::NormalisedFrame;
use super::model::{
    axis_aligned_skeleton, Batch, DataTarget, GateMode, ImageTerm, Model, MotionSlot, Weights,
};
use super::render_view::{render, CameraSpace, MeshLook, SilhouetteMode};
use super::sds::{self, orbit_camera};
use super::video::VideoTerm;
use super::*;
use crate::error::Error;
use crate::image::Image;
use crate::job::Job;
use crate::loss::gates::HardConcrete;
use crate::mesh::shapes::uv_sphere;
use crate::provider::quadratic_score::QuadraticScore;
use crate::skel::{FkRig, V3};

/// An ellipsoid along z skinned to a three-node chain, two samples.
fn chain() -> (Model, Vec<Vec3>, TriMesh) {
    let ball = uv_sphere(Vec3::ZERO, 1.0, 12, 8);
    let rest: Vec<Vec3> = ball
        .positions
        .iter()
        .map(|p| Vec3::new(0.3 * p.x, 0.3 * p.y, 0.7 * p.z))
        .collect();
    let mesh = TriMesh::new(rest.clone(), ball.triangles.clone()).unwrap();
    let nodes: Vec<V3<f32>> = vec![[0.0, 0.0, -0.5], [0.0, 0.0, 0.0], [0.0, 0.0, 0.5]];
    let heads = vec![
        Vec3::new(0.0, 0.0, -0.5),
        Vec3::new(0.0, 0.0, -0.5),
        Vec3::ZERO,
    ];
    let parents = vec![None, Some(0), Some(1)];
    let skeleton = axis_aligned_skeleton(&heads, &parents).unwrap();
    let rest3: Vec<V3<f32>> = rest.iter().map(|p| [p.x, p.y, p.z]).collect();
    let neighbours = crate::skel::rbf::rbf_neighbours(&rest3, &nodes, 2).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let samples = 2;
    let model = Model {
        rig: FkRig::new(&skeleton).unwrap(),
        bone_count: 3,
        nodes,
        node_bone: vec![0, 1, 2],
        gate_of: Some(vec![0, 0, 1]),
        hard_concrete: HardConcrete::default(),
        motions: vec![MotionSlot {
            first: 0,
            frames: samples,
            physics: false,
        }],
        rbf_k: 2,
        rotations: (0..samples * 9)
            .map(|_| rng.random_range(-0.3..0.3))
            .collect(),
        root: (0..samples * 6)
            .map(|_| rng.random_range(-0.05..0.05))
            .collect(),
        radii: vec![0.3, 0.35, 0.3],
        logits: vec![0.4, 0.2, -0.1],
        mirror: vec![0, 1, 2],
        crossing: None,
        ground_z: -1.0,
        sparsity_radius: 0.1,
        neighbours,
        fixed_skin: None,
        head_learning: None,
    };
    (model, rest, mesh)
}

fn image_only() -> Weights {
    Weights {
        data: 0.0,
        image: 1.0,
        smooth: 0.0,
        ground: 0.0,
        gravity: 0.0,
        crossing: 0.0,
        sparse: 0.0,
        sym: 0.0,
    }
}

/// The video term's hand-chained gradient (render -> vertices -> LBS -> FK
/// -> rotations, root, RBF radii, gates) against central differences, with
/// the soft silhouette and with the antialiased one.
#[test]
fn video_loss_gradient_matches_central_differences() {
    let (model, rest, mesh) = chain();
    let look = MeshLook::of_rest(&mesh).unwrap();
    // Object space differs from normalised units: the Jacobian scale counts.
    // ... and so does a turned frame (a mesh mirrored across object z).
    let frame = NormalisedFrame {
        centre: Vec3::new(0.05, 0.0, 0.1),
        scale: 1.25,
        norm_from_object: glam::Mat3::from_cols(Vec3::Y, Vec3::Z, Vec3::X),
    };
    let camera = orbit_camera(20.0, 10.0, 3.0, 45.0, 48);
    let view = camera.view().unwrap();
    let space = CameraSpace::Object {
        frame,
        world_from_object: glam::Mat4::from_rotation_z(0.3)
            * glam::Mat4::from_translation(Vec3::new(0.1, -0.2, 0.05)),
    };
    // Targets: the model in another pose, silhouettes and grey.
    let mut truth = model.clone();
    for (i, r) in truth.rotations.iter_mut().enumerate() {
        *r += if i % 2 == 0 { 0.25 } else { -0.15 };
    }
    let posed = truth
        .posed_vertices(&rest, GateMode::Deterministic)
        .unwrap();
    let (mut masks, mut greys) = (Vec::new(), Vec::new());
    for p in &posed {
        let r = render(&view, space, p, &look, None, SilhouetteMode::Antialiased).unwrap();
        masks.push(
            r.silhouette
                .iter()
                .map(|&s| if s > 0.5 { 1.0 } else { 0.0 })
                .collect::<Vec<f32>>(),
        );
        greys.push(r.grey.clone());
    }
    let term = VideoTerm {
        first: 0,
        view: view.clone(),
        space,
        look: &look,
        masks: &masks,
        grey: Some(&greys),
        w_silhouette: 1.0,
        w_shading: 0.5,
        soft_sigma: 2.0,
        frames_per_step: 0,
    };
    let terms: Vec<Box<dyn ImageTerm + '_>> = vec![Box::new(term)];
    let empty = vec![Vec::new(); 2];
    let batch = Batch::draw(rest.len(), 0, 0);
    for (soft, tol) in [(true, 0.05f32), (false, 0.25)] {
        let target = DataTarget {
            images: &terms,
            soft,
            ..DataTarget::vertices(&empty)
        };
        let value = |m: &Model| {
            m.evaluate(
                &rest,
                &target,
                &batch,
                &image_only(),
                GateMode::Deterministic,
                &[],
            )
            .unwrap()
            .0
            .total
        };
        let (b, g) = model
            .evaluate(
                &rest,
                &target,
                &batch,
                &image_only(),
                GateMode::Deterministic,
                &[],
            )
            .unwrap();
        assert!(b.image > 1e-4, "the test poses must differ: {b:?}");
        for (what, v) in [
            ("rotations", &g.rotations),
            ("root", &g.root),
            ("radii", &g.radii),
        ] {
            let peak = v.iter().fold(0.0f32, |m, x| m.max(x.abs()));
            assert!(
                peak > 1e-4,
                "{what} gradient is ~0 ({peak}) with soft={soft}"
            );
        }
        let h = 1e-3f32;
        let mut worst = 0.0f32;
        let mut check = |analytic: f32, plus: f64, minus: f64, what: String| {
            let numeric = ((plus - minus) / (2.0 * h as f64)) as f32;
            let scale = analytic.abs().max(numeric.abs());
            let err = (analytic - numeric).abs();
            assert!(
                err <= tol * scale + 2e-4,
                "soft={soft} {what}: analytic {analytic} numeric {numeric}"
            );
            worst = worst.max(err / scale.max(1e-6));
        };
        for i in [3 + 1, 6 + 2, 9 + 3, 9 + 6 + 1] {
            let (mut a, mut m) = (model.clone(), model.clone());
            a.rotations[i] += h;
            m.rotations[i] -= h;
            check(
                g.rotations[i],
                value(&a),
                value(&m),
                format!("rotation {i}"),
            );
        }
        for i in [0, 3, 5, 7, 10] {
            let (mut a, mut m) = (model.clone(), model.clone());
            a.root[i] += h;
            m.root[i] -= h;
            check(g.root[i], value(&a), value(&m), format!("root {i}"));
        }
        for i in 0..3 {
            let (mut a, mut m) = (model.clone(), model.clone());
            a.radii[i] += h;
            m.radii[i] -= h;
            check(g.radii[i], value(&a), value(&m), format!("radius {i}"));
            let (mut a, mut m) = (model.clone(), model.clone());
            a.logits[i] += h;
            m.logits[i] -= h;
            check(g.logits[i], value(&a), value(&m), format!("logit {i}"));
        }
        eprintln!("soft={soft}: worst relative gradient error {worst:.4}");
    }
}

/// A closed tube along z (radius 0.2, height 2) that bends at z = 1 about
/// the x axis by up to 60 degrees over `frames` frames: a two-bone motion
/// thick enough for silhouettes of neighbouring poses to overlap.
struct Bending {
    mesh: TriMesh,
    frames: Vec<Vec<Vec3>>,
}

fn bending(frames: usize) -> Bending {
    // The tube of tests/test_rig_operator.py, which the pipeline is known
    // to voxelise and thin at these settings.
    let (rings, segments, radius, height) = (25usize, 20usize, 0.2f32, 2.0f32);
    let mut p = Vec::new();
    for r in 0..rings {
        let z = height * r as f32 / (rings - 1) as f32;
        for s in 0..segments {
            let a = std::f32::consts::TAU * s as f32 / segments as f32;
            p.push(Vec3::new(radius * a.cos(), radius * a.sin(), z));
        }
    }
    let (bottom, top) = (p.len() as u32, p.len() as u32 + 1);
    p.push(Vec3::ZERO);
    p.push(Vec3::new(0.0, 0.0, height));
    let mut t = Vec::new();
    let seg = segments as u32;
    for r in 0..rings as u32 - 1 {
        for s in 0..seg {
            let i0 = r * seg + s;
            let i1 = r * seg + (s + 1) % seg;
            t.push([i0, i1, i1 + seg]);
            t.push([i0, i1 + seg, i0 + seg]);
        }
    }
    let last = (rings as u32 - 1) * seg;
    for s in 0..seg {
        t.push([bottom, (s + 1) % seg, s]);
        t.push([top, last + s, last + (s + 1) % seg]);
    }
    let mesh = TriMesh::new(p.clone(), t).unwrap();
    let frames = (0..frames)
        .map(|f| {
            let angle = 60f32.to_radians() * f as f32 / (frames - 1) as f32;
            let (sn, cs) = angle.sin_cos();
            p.iter()
                .map(|q| {
                    if q.z > 1.0 {
                        let (y, z) = (q.y, q.z - 1.0);
                        Vec3::new(q.x, cs * y - sn * z, sn * y + cs * z + 1.0)
                    } else {
                        *q
                    }
                })
                .collect()
        })
        .collect();
    Bending { mesh, frames }
}

/// A camera in the tube's object space, on its side (+X), a little above.
fn side_camera(resolution: u32) -> Camera {
    let mut c = orbit_camera(90.0, 10.0, 4.0, 45.0, resolution);
    // orbit_camera looks at the origin; the tube's middle is at z = 1.
    c.world_from_camera[2][3] += 1.0;
    c
}

/// Masks of `frames` (object space) through `camera`.
fn masks_of(camera: &Camera, mesh: &TriMesh, frames: &[Vec<Vec3>]) -> Vec<Vec<f32>> {
    let view = camera.view().unwrap();
    let look = MeshLook::of_rest(mesh).unwrap();
    frames
        .iter()
        .map(|f| {
            let p: Vec<V3<f32>> = f.iter().map(|v| [v.x, v.y, v.z]).collect();
            let r = render(
                &view,
                CameraSpace::Normalised,
                &p,
                &look,
                None,
                SilhouetteMode::Antialiased,
            )
            .unwrap();
            r.silhouette
                .iter()
                .map(|&s| if s > 0.5 { 1.0 } else { 0.0 })
                .collect()
        })
        .collect()
}

/// RMSE (object units) between fitted frames and the truth.
fn rmse(a: &[Vec<Vec3>], b: &[Vec<Vec3>]) -> f64 {
    let mut sum = 0.0f64;
    let mut n = 0usize;
    for (fa, fb) in a.iter().zip(b) {
        for (p, q) in fa.iter().zip(fb) {
            sum += (*p - *q).length_squared() as f64;
            n += 1;
        }
    }
    (sum / n.max(1) as f64).sqrt()
}

fn quick() -> Config {
    Config {
        voxel_resolution: 64,
        smoothing_sigma: 1.5,
        warmup_steps_per_motion: 80,
        refine_steps: 80,
        lr_kinematics_start: 2e-2,
        lr_kinematics_end: 5e-3,
        lr_refine: 1e-2,
        ..Config::default()
    }
}

fn video_input(b: &Bending, resolution: u32) -> Input {
    let camera = side_camera(resolution);
    let masks = masks_of(&camera, &b.mesh, &b.frames);
    Input {
        mesh: b.mesh.clone(),
        motions: vec![Motion {
            name: "video".into(),
            fps: 12.0,
            ground: Ground::Grounded,
            source: MotionSource::Video(VideoSource {
                camera,
                world_from_mesh: glam::Mat4::IDENTITY,
                masks,
                grey: None,
            }),
        }],
        up: None,
    }
}

/// Rig from a video: the truth's masks from one fixed camera; the fit's
/// IoU rises and the bend is recovered (vertex error well below the rest
/// pose's), which needs a joint near the bend.
#[test]
fn bending_tube_is_rigged_from_its_silhouette_video() {
    let b = bending(6);
    let input = video_input(&b, 64);
    let cfg = Config {
        video_frames_per_step: 3,
        ..quick()
    };
    let t0 = std::time::Instant::now();
    let (out, report) = run(&input, &cfg, &Job::new()).unwrap();
    let (before, after) = (
        report.video_iou_initial[0].unwrap(),
        report.video_iou_final[0].unwrap(),
    );
    let rest = vec![b.mesh.positions.clone(); b.frames.len()];
    let (e_rest, e_fit) = (
        rmse(&rest, &b.frames),
        rmse(&out.fitted_frames[0], &b.frames),
    );
    eprintln!(
        "video: IoU {before:.3} -> {after:.3}, vertex RMSE rest {e_rest:.4} fit {e_fit:.4}, bones {}, {:.1} s",
        report.bones,
        t0.elapsed().as_secs_f64()
    );
    assert_eq!(report.sources, vec!["video".to_string()]);
    assert!(report.fit_rmse_percent_diagonal[0].is_none());
    assert!(
        after > before + 0.03 && after > 0.9,
        "IoU {before} -> {after}"
    );
    assert!(report.bones >= 2, "{report:?}");
    assert!(e_fit < 0.5 * e_rest, "rest {e_rest} fit {e_fit}");
}

/// Builds a score input whose quadratic provider's targets are the truth
/// frames rendered from the motion's fixed cameras.
fn score_input(b: &Bending, cfg: &Config) -> (Input, Arc<QuadraticScore>) {
    let frame = NormalisedFrame::of_mesh(&b.mesh).unwrap();
    let norm = |f: &Vec<Vec3>| -> Vec<V3<f32>> {
        f.iter()
            .map(|&p| {
                let q = frame.to_norm(p);
                [q.x, q.y, q.z]
            })
            .collect()
    };
    let rest_norm: Vec<Vec3> = b.mesh.positions.iter().map(|&p| frame.to_norm(p)).collect();
    let mesh_norm = TriMesh::new(rest_norm.clone(), b.mesh.triangles.clone()).unwrap();
    let look = MeshLook::of_rest(&mesh_norm).unwrap();
    let ground_z = rest_norm.iter().map(|p| p.z).fold(f32::INFINITY, f32::min);
    assert_eq!(b.frames.len(), cfg.sds_frames);
    let truth: Vec<Vec<V3<f32>>> = b.frames.iter().map(norm).collect();
    let truth_refs: Vec<&[V3<f32>]> = truth.iter().map(|f| f.as_slice()).collect();
    // The cameras need the input (its sample layout), the input a provider:
    // a stand-in provider comes first.
    let stand_in: Arc<dyn ScoreProvider> = Arc::new(
        QuadraticScore::new(vec![vec![Image::filled(1, 1, [0.0; 4]).unwrap()]], 1.0).unwrap(),
    );
    let score = |provider: Arc<dyn ScoreProvider>| {
        MotionSource::Score(ScoreSource {
            prompt: "a tube bending".into(),
            provider,
        })
    };
    let mut input = Input {
        mesh: b.mesh.clone(),
        motions: vec![Motion {
            name: "bend".into(),
            fps: 10.0,
            ground: Ground::Airborne,
            source: score(stand_in),
        }],
        up: None,
    };
    let targets: Vec<Vec<Image>> = sds_fixed_cameras(&input, cfg, 0)
        .unwrap()
        .iter()
        .map(|cam| {
            let view = cam.view().unwrap();
            sds::clip_images(&sds::render_clip(&view, &truth_refs, &look, ground_z).unwrap())
                .unwrap()
        })
        .collect();
    let provider = Arc::new(QuadraticScore::new(targets, 1.0).unwrap());
    input.motions[0].source = score(provider.clone());
    (input, provider)
}

fn score_config() -> Config {
    Config {
        sds_frames: 6,
        sds_resolution: 64,
        sds_views_per_step: 3,
        sds_resample_cameras: false,
        ..quick()
    }
}

/// SDS through the closed-form provider recovers the known motion: the
/// fitted frames' vertex error shrinks by a large factor from the rest
/// pose's.
#[test]
fn sds_with_the_quadratic_provider_recovers_the_known_motion() {
    let cfg = score_config();
    let b = bending(cfg.sds_frames);
    let (input, provider) = score_input(&b, &cfg);
    let t0 = std::time::Instant::now();
    let (out, report) = run(&input, &cfg, &Job::new()).unwrap();
    let rest = vec![b.mesh.positions.clone(); cfg.sds_frames];
    let (e_rest, e_fit) = (
        rmse(&rest, &b.frames),
        rmse(&out.fitted_frames[0], &b.frames),
    );
    eprintln!(
        "sds: vertex RMSE rest {e_rest:.4} fit {e_fit:.4} (x{:.1}), bones {}, {} provider calls, {:.1} s",
        e_rest / e_fit,
        report.bones,
        provider.calls(),
        t0.elapsed().as_secs_f64()
    );
    assert_eq!(report.sources, vec!["score:quadratic-test".to_string()]);
    // One call per view per step.
    assert_eq!(
        provider.calls(),
        cfg.sds_views_per_step * (cfg.warmup_steps_per_motion + cfg.refine_steps)
    );
    assert!(e_fit < e_rest / 3.0, "rest {e_rest} fit {e_fit}");
}

/// Same seed, same SDS rig on 1 and 2 threads (seeded cameras and times);
/// the draws themselves are seeded and inside the paper's ranges.
#[test]
fn sds_is_deterministic_and_draws_in_range() {
    let cfg = Config {
        warmup_steps_per_motion: 10,
        refine_steps: 10,
        ..score_config()
    };
    let b = bending(cfg.sds_frames);
    let run_in = |threads: usize| {
        let (input, _) = score_input(&b, &cfg);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| run(&input, &cfg, &Job::new()).unwrap().0)
    };
    let (x, y) = (run_in(1), run_in(2));
    assert_eq!(x.heads, y.heads);
    assert_eq!(x.clips[0].rotations_wxyz, y.clips[0].rotations_wxyz);

    let rig = camera_rig(&Config::default());
    let cams = sds::draw_cameras(&rig, 7);
    assert_eq!(cams, sds::draw_cameras(&rig, 7));
    assert_ne!(cams, sds::draw_cameras(&rig, 8));
    assert_eq!(cams.len(), 3);
    for c in &cams {
        let eye = [
            c.world_from_camera[0][3],
            c.world_from_camera[1][3],
            c.world_from_camera[2][3],
        ];
        let d = (eye[0] * eye[0] + eye[1] * eye[1] + eye[2] * eye[2]).sqrt();
        let el = (eye[2] / d).asin().to_degrees();
        assert!(
            (3.0..=4.0).contains(&d) && (-20.0..=5.0).contains(&el),
            "{d} {el}"
        );
        assert_eq!(c.resolution, [256, 256]);
        // 45 degrees horizontal field of view.
        let fov = 2.0 * (c.sensor_width_mm * 0.5 / c.lens_mm).atan().to_degrees();
        assert!((fov - 45.0).abs() < 1e-9);
        // The camera looks at the character: the origin projects to the centre.
        let p = c.view().unwrap().project_point([0.0, 0.0, 0.0]);
        assert!(
            (p[0] - 128.0).abs() < 1e-6 && (p[1] - 128.0).abs() < 1e-6,
            "{p:?}"
        );
    }
}

/// A provider that answers with a fixed malformed gradient.
struct Broken(Vec<f32>);
impl ScoreProvider for Broken {
    fn name(&self) -> &str {
        "broken"
    }
    fn score(
        &self,
        _: &[Image],
        _: &str,
        _: &str,
        _: f32,
        _: f32,
    ) -> crate::error::Result<Vec<f32>> {
        Ok(self.0.clone())
    }
}

#[test]
fn bad_sources_and_malformed_scores_are_rejected() {
    let b = bending(3);
    let cfg = Config {
        warmup_steps_per_motion: 2,
        refine_steps: 2,
        sds_frames: 3,
        sds_resolution: 16,
        sds_views_per_step: 1,
        ..quick()
    };
    let job = Job::new();
    let expect_input = |input: &Input, needle: &str| match run(input, &cfg, &job) {
        Err(Error::Input(m)) => assert!(m.contains(needle), "{m:?} lacks {needle:?}"),
        other => panic!(
            "expected an input error with {needle:?}, got {:?}",
            other.map(|_| ())
        ),
    };
    let video = |f: &dyn Fn(&mut VideoSource)| {
        let mut input = video_input(&b, 32);
        if let MotionSource::Video(v) = &mut input.motions[0].source {
            f(v);
        }
        input
    };
    expect_input(
        &video(&|v| v.masks[1].pop().map(|_| ()).unwrap_or(())),
        "must match camera.json's resolution",
    );
    expect_input(&video(&|v| v.masks[2].fill(0.0)), "mask 2 is empty");
    expect_input(&video(&|v| v.masks.truncate(1)), "at least 2 frames");
    expect_input(
        &video(&|v| v.masks[0][5] = f32::NAN),
        "mask values must lie in [0, 1]",
    );
    expect_input(&video(&|v| v.camera.resolution = [0, 32]), "camera");
    expect_input(
        &video(&|v| v.grey = Some(vec![vec![0.5; 32 * 32]])),
        "grey frames",
    );
    let score = |prompt: &str, provider: Arc<dyn ScoreProvider>| Input {
        mesh: b.mesh.clone(),
        motions: vec![Motion {
            name: "s".into(),
            fps: 10.0,
            ground: Ground::Grounded,
            source: MotionSource::Score(ScoreSource {
                prompt: prompt.into(),
                provider,
            }),
        }],
        up: None,
    };
    expect_input(&score("  ", Arc::new(Broken(vec![]))), "empty prompt");
    // Nothing ran for any of these.
    assert_eq!(job.progress().0, "");
    // A provider answer of the wrong size or with NaN is a provider error.
    let e = run(
        &score("walk", Arc::new(Broken(vec![0.0; 5]))),
        &cfg,
        &Job::new(),
    )
    .unwrap_err();
    assert!(
        matches!(&e, Error::Provider(m) if m.contains("returned 5 values")),
        "{e}"
    );
    let mut nan = vec![0.0; 3 * 16 * 16 * 3];
    nan[16 * 16 * 3 + 4] = f32::NAN;
    let e = run(&score("walk", Arc::new(Broken(nan))), &cfg, &Job::new()).unwrap_err();
    assert!(
        matches!(&e, Error::Provider(m) if m.contains("non-finite") && m.contains("frame 1")),
        "{e}"
    );
}
