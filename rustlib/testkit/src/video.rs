//! Videos of characters with known motion for the animate-from-video
//! pipeline: the true animation rendered through a fixed perspective
//! camera by the core renderer, and the scores that compare a result with
//! the truth (shared by the core's tests and the `afv_quality` example
//! that writes `bench/RESULTS.md`'s table).

use std::f32::consts::TAU;
use std::path::Path;

use glam::{Mat4, Vec3};
use limber_core::error::{Error, Result};
use limber_core::io::gltf::ReadOptions;
use limber_core::io::gltf_edit::Source;
use limber_core::io::scene::Clip;
use limber_core::job::Job;
use limber_core::mesh::TriMesh;
use limber_core::pipeline::animate_from_video::gltf_io::rig_from_source;
use limber_core::pipeline::animate_from_video::render::{render, Look, Silhouette};
use limber_core::pipeline::animate_from_video::shape_flow::GuidanceMeshes;
use limber_core::pipeline::animate_from_video::{
    run, Config, Input, Report, ShapeFlowProvider, Video,
};
use limber_core::pipeline::rig_from_motion::gltf_io::sample_frame;
use limber_core::pipeline::rig_from_motion::sds::orbit_camera;
use limber_core::render::{Camera, EdgeTopology};
use limber_core::skel::{Skeleton, SparseWeights};

use crate::synth::Character;

/// A colour per vertex from its strongest bone: distinct limbs look
/// distinct, as a texture's parts do.
pub fn bone_colours(c: &Character) -> Vec<[f32; 3]> {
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
                0.2 + 0.7 * (TAU * h).cos().abs(),
                0.2 + 0.7 * (TAU * (h + 0.33)).cos().abs(),
                0.2 + 0.7 * (TAU * (h + 0.66)).cos().abs(),
            ]
        })
        .collect()
}

pub fn camera_for(mesh: &TriMesh, resolution: u32) -> Camera {
    let (lo, hi) = mesh.bounds();
    let centre = (lo + hi) / 2.0;
    let diag = (hi - lo).length() as f64;
    let mut cam = orbit_camera(35.0, 15.0, 2.2 * diag, 40.0, resolution);
    for (r, o) in [centre.x, centre.y, centre.z].iter().enumerate() {
        cam.world_from_camera[r][3] += *o as f64;
    }
    cam
}

/// A video with its truth.
pub struct Case {
    pub input: Input,
    /// Per frame, the true vertex positions (object space).
    pub truth: Vec<Vec<Vec3>>,
    /// The rest mesh's bounding-box diagonal.
    pub diagonal: f32,
}

/// The video of `frames` (true vertex positions per frame) through a
/// fixed camera, rendered by the core renderer in the mesh's colours.
pub fn case_of(
    mesh: &TriMesh,
    skeleton: &Skeleton,
    weights: &SparseWeights<f32>,
    colours: Vec<[f32; 3]>,
    frames: Vec<Vec<Vec3>>,
    fps: f32,
    resolution: u32,
) -> Result<Case> {
    let camera = camera_for(mesh, resolution);
    let view = camera.view()?;
    let look = Look {
        triangles: mesh.triangles.clone(),
        topology: EdgeTopology::new(&mesh.triangles, mesh.vertex_count())?,
        colours: colours.iter().flatten().copied().collect(),
        world_from_object: Mat4::IDENTITY,
    };
    let mut rgb = Vec::new();
    let mut masks = Vec::new();
    for f in &frames {
        let r = render(&view, &look, f, Silhouette::Antialiased)?;
        // A mask is a coverage in [0, 1]; the antialiased silhouette of
        // overlapping parts can step past it by the overlap.
        let mask: Vec<f32> = r.silhouette.iter().map(|v| v.clamp(0.0, 1.0)).collect();
        // Frames are straight alpha, as a PNG's are: the render over black
        // is premultiplied, so divide the coverage back out.
        let straight = r
            .colour
            .chunks_exact(3)
            .zip(&mask)
            .flat_map(|(c, &m)| {
                let k = if m > 1e-6 { 1.0 / m } else { 0.0 };
                [c[0] * k, c[1] * k, c[2] * k]
            })
            .collect();
        rgb.push(straight);
        masks.push(mask);
    }
    let (lo, hi) = mesh.bounds();
    Ok(Case {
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
    })
}

/// [`case_of`] for a procedural character, coloured by bone.
pub fn case(c: &Character, resolution: u32) -> Result<Case> {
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
pub fn mean_error(result: &[Vec<Vec3>], truth: &[Vec<Vec3>], diagonal: f32) -> f64 {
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

/// PMD x 10^3: per frame both meshes centred at their vertex centroids,
/// the mean per-vertex distance over frames as a fraction of the rest
/// diagonal (the centring leaves out global placement, so PMD scores the
/// shape and the local motion).
pub fn pmd(result: &[Vec<Vec3>], truth: &[Vec<Vec3>], diagonal: f32) -> f64 {
    let centroid = |f: &[Vec3]| f.iter().copied().sum::<Vec3>() / f.len().max(1) as f32;
    let mut s = 0f64;
    let mut n = 0usize;
    for (a, b) in result.iter().zip(truth) {
        let (ca, cb) = (centroid(a), centroid(b));
        for (p, q) in a.iter().zip(b) {
            s += ((*p - ca) - (*q - cb)).length() as f64;
            n += 1;
        }
    }
    1000.0 * s / n.max(1) as f64 / diagonal as f64
}

/// Mean norm of the third difference of vertex positions over frames,
/// % of the diagonal (the jitter measure).
pub fn jitter(frames: &[Vec<Vec3>], diagonal: f32) -> f64 {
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

/// A result's scores against its truth (percent of the rest diagonal).
pub struct Scores {
    pub error: f64,
    /// PMD x 10^3 ([`pmd`]).
    pub pmd: f64,
    /// The error of the rest mesh left standing (the floor to beat).
    pub floor: f64,
    pub iou: f64,
    pub jitter: f64,
    pub true_jitter: f64,
    pub report: Report,
}

/// Runs the pipeline on `case` and scores the result.
pub fn score_case(
    case: &Case,
    config: &Config,
    guidance: Option<&GuidanceMeshes>,
) -> Result<Scores> {
    let provider = guidance.map(|g| g as &dyn ShapeFlowProvider);
    let (out, report) = run(&case.input, config, provider, &Job::new())?;
    let static_mesh: Vec<Vec<Vec3>> = vec![case.input.mesh.positions.clone(); case.truth.len()];
    Ok(Scores {
        error: mean_error(&out.vertices, &case.truth, case.diagonal),
        pmd: pmd(&out.vertices, &case.truth, case.diagonal),
        floor: mean_error(&static_mesh, &case.truth, case.diagonal),
        iou: report.mean_iou,
        jitter: jitter(&out.vertices, case.diagonal),
        true_jitter: jitter(&case.truth, case.diagonal),
        report,
    })
}

/// A real character read by `gltf_io` (its own skin, texture colours) and
/// `frames` evenly spaced keys of its clip named like `clip` as the truth.
pub fn asset_case(file: &str, clip: &str, frames: usize, resolution: u32) -> Result<Case> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(file);
    let source = Source::read(&path, &ReadOptions::default())?;
    let rig = rig_from_source(&source)?;
    let scene = source.scene();
    let clip = scene
        .clips
        .iter()
        .find(|c| c.name.contains(clip))
        .ok_or_else(|| Error::input(format!("{file} has no clip named like {clip:?}")))?;
    let keys = clip.times.len();
    if keys < frames || frames < 2 {
        return Err(Error::input(format!(
            "{file}'s {} has {keys} keys; asked for {frames} frames",
            clip.name
        )));
    }
    let sample = |clip: &Clip, k: usize| -> Result<Vec<Vec3>> {
        let mut all = Vec::new();
        for part in &rig.parts {
            all.extend(sample_frame(scene, part.mesh, clip, k)?);
        }
        Ok(all)
    };
    // The merged rest mesh is what the file shows with nothing animating.
    let rest = sample(&Clip::default(), 0)?;
    if rest
        .iter()
        .zip(&rig.mesh.positions)
        .any(|(a, b)| (*a - *b).length() > 1e-4)
    {
        return Err(Error::input(format!(
            "{file}: the clip's sampler and rig_from_source disagree on the rest mesh"
        )));
    }
    let truth = (0..frames)
        .map(|i| sample(clip, i * (keys - 1) / (frames - 1)))
        .collect::<Result<Vec<_>>>()?;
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
