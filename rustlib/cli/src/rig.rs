//! `limber rig IN.glb -o OUT.glb`: rig from motion on a glTF file.
//!
//! The body, [`rig_one`], is shared with `limber batch rig`.

use std::path::{Path, PathBuf};

use limber_core::io::gltf::{self, ReadOptions};
use limber_core::io::gltf_edit::Source;
use limber_core::pipeline::rig_from_motion::{self as rfm, gltf_io};
use limber_core::pipeline::video_camera::{estimate_camera, CameraEstimate, CameraSearch};
use limber_core::{Error, Job};

use crate::common::{
    check_input_dir, check_input_file, check_outputs, load_config, print_warnings, Failure, JobArgs,
};
use crate::progress::{run_job, Phase, Phases};

/// Discover a skeleton and skin weights from an animated character's clips
/// (rig from motion). Every mesh the clips move is rigged as one body; OUT
/// keeps the meshes' vertices and gets one skin and one skeletal clip per
/// input clip.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The animated character (.glb or .gltf).
    #[arg(value_name = "IN.glb")]
    pub input: PathBuf,
    /// Where to write the rigged character.
    #[arg(short, long, value_name = "OUT.glb")]
    pub output: PathBuf,
    /// Rig only the mesh with this name instead of the whole character.
    #[arg(long, value_name = "NAME")]
    pub mesh: Option<String>,
    #[command(flatten)]
    pub video: VideoArgs,
    #[command(flatten)]
    pub job: JobArgs,
}

/// The video source of `limber rig --video`.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct VideoArgs {
    /// Take the motion from DIR/frame_0000.png, ... instead of the file's
    /// clips (their alpha is the mask; IN.glb may then be a static mesh).
    #[arg(long = "video", value_name = "DIR")]
    pub frames: Option<PathBuf>,
    /// The fixed camera that filmed the video (Blender world; its fps,
    /// else --fps, times the frames). Without it the camera is estimated
    /// from the first frame's mask (a level 50 mm camera; the report gives
    /// the estimate).
    #[arg(long, value_name = "CAMERA.json", requires = "frames")]
    pub camera: Option<PathBuf>,
    /// Frames per second of the video when camera.json gives none.
    #[arg(long, value_name = "FPS", requires = "frames", default_value_t = 24.0)]
    pub fps: f64,
    /// Masks from DIR/mask_NNNN files instead of the frames' alpha.
    #[arg(
        long,
        value_name = "DIR",
        requires = "frames",
        conflicts_with = "segment"
    )]
    pub masks: Option<PathBuf>,
    /// Plain footage: find the subject in every frame with a segmenter
    /// instead of alpha or mask files. `median` (the fixed camera's
    /// background is the frames' median), `plate=IMAGE` (a clean plate
    /// shot without the subject) or `key=RRGGBB` (a chroma key).
    #[arg(long, value_name = "SEGMENTER", requires = "frames")]
    pub segment: Option<String>,
    /// The frames are normal-grey renders: fit their shading too.
    #[arg(long = "video-shaded", requires = "frames")]
    pub shaded: bool,
}

/// Rough shares of a rig's run time by stage, for the overall fraction.
pub const PHASES: Phases = Phases(&[
    Phase {
        weight: 2.0,
        prefixes: &["reading"],
    },
    Phase {
        weight: 8.0,
        prefixes: &["dense skeleton"],
    },
    Phase {
        weight: 20.0,
        prefixes: &["warm-up"],
    },
    Phase {
        weight: 30.0,
        prefixes: &["refinement"],
    },
    Phase {
        weight: 2.0,
        prefixes: &["post-process"],
    },
    Phase {
        weight: 8.0,
        prefixes: &["rigid parts"],
    },
    Phase {
        weight: 25.0,
        prefixes: &["skin"],
    },
    Phase {
        weight: 1.0,
        prefixes: &["output"],
    },
    Phase {
        weight: 2.0,
        prefixes: &["writing"],
    },
]);

pub fn run(args: Args) -> Result<(), Failure> {
    // Every setting, input and output is checked before the rig starts.
    check_input_file(&args.input)?;
    let mut outputs = vec![args.output.as_path()];
    outputs.extend(args.job.report.as_deref());
    check_outputs(&[&args.input], &outputs, "rig")?;
    let config: rfm::Config = load_config(&args.job.settings)?;
    check_rig_config(&config)?;
    if let Some(frames) = &args.video.frames {
        check_input_dir(frames)?;
        if let Some(camera) = &args.video.camera {
            check_input_file(camera)?;
        }
        if !(args.video.fps.is_finite() && args.video.fps > 0.0) {
            return Err(Error::input(format!(
                "--fps must be a positive number, got {}",
                args.video.fps
            ))
            .into());
        }
        if let Some(masks) = &args.video.masks {
            check_input_dir(masks)?;
        }
        if let Some(spec) = &args.video.segment {
            // Parses the spec (and reads a clean plate) before the rig starts.
            limber_core::provider::segment::from_spec(spec)?;
        }
    }
    let video = args.video.frames.is_some().then_some(&args.video);
    let warnings = run_job(&args.job.progress, &PHASES, |job| {
        rig_with(
            &args.input,
            &args.output,
            args.job.report.as_deref(),
            &config,
            &RigOptions {
                mesh: args.mesh.as_deref(),
                video,
                read: args.job.read.options(),
            },
            job,
        )
        .map_err(Failure::from)
    })?;
    print_warnings(&args.job.progress, &warnings);
    Ok(())
}

/// The settings' own checks plus what a glTF output needs, before any work.
pub fn check_rig_config(config: &rfm::Config) -> Result<(), Failure> {
    config.validate()?;
    gltf_io::check_output_config(config.max_influences)?;
    Ok(())
}

/// What `limber rig` adds to [`rig_one`]'s inputs.
#[derive(Default)]
pub struct RigOptions<'a> {
    pub mesh: Option<&'a str>,
    pub video: Option<&'a VideoArgs>,
    pub read: ReadOptions,
}

/// Frames sampled from the clips (evenly spaced over each clip's keys): at
/// most 60 of one clip, 120 of all (a file of 14 clips gives about 8 of
/// each; the fit's cost per step grows with the frames it holds).
const RIG_FRAMES: gltf_io::FrameBudget = gltf_io::FrameBudget {
    per_clip: 60,
    total: 120,
};

/// Rigs one asset: reads `input`, discovers the skin of the character its
/// clips animate, writes `output` (and `report`, if given) atomically, and returns the
/// pipeline's warnings. Used by `limber rig` and by each asset of
/// `limber batch rig`.
pub fn rig_one(
    input: &Path,
    output: &Path,
    report_path: Option<&Path>,
    config: &rfm::Config,
    read: ReadOptions,
    job: &Job,
) -> Result<Vec<String>, Error> {
    let options = RigOptions {
        read,
        ..Default::default()
    };
    rig_with(input, output, report_path, config, &options, job)
}

/// The video motion of `--video`: masks from the frames' alpha (or the mask
/// files, or the segmenter), grey in display values when the frames are
/// normal-grey renders; the camera from camera.json or, without one,
/// estimated from the first mask (returned for the report).
fn video_motion(
    args: &VideoArgs,
    frames_dir: &Path,
    mesh: &limber_core::mesh::TriMesh,
    world_from_mesh: glam::Mat4,
    job: &Job,
) -> Result<(rfm::Motion, Option<CameraEstimate>), Error> {
    use limber_core::io::images::{linear_to_srgb, read_frames_dir, MaskSource};
    use rfm::{Ground, Motion, MotionSource, VideoSource};
    let given = args
        .camera
        .as_deref()
        .map(limber_core::io::camera::read_camera)
        .transpose()?;
    let frames = read_frames_dir(frames_dir, args.masks.as_deref())?;
    let masks = match (&args.segment, frames.mask) {
        (Some(spec), _) => {
            let segmenter = limber_core::provider::segment::from_spec(spec)?;
            let masks = segmenter.segment(&frames.to_srgb()?)?;
            let pixels = frames.width as usize * frames.height as usize;
            if masks.len() != frames.frames.len() || masks.iter().any(|m| m.len() != pixels) {
                return Err(Error::Provider(format!(
                    "the {} segmenter returned {} masks for {} frames of {pixels} pixels",
                    segmenter.name(),
                    masks.len(),
                    frames.frames.len()
                )));
            }
            masks
        }
        (None, MaskSource::Opaque) => {
            return Err(Error::input(format!(
                "the frames in {} have no alpha channel and no --masks were given; the video path needs a mask per frame (for plain footage from a fixed camera, --segment median finds the subject against the background)",
                frames_dir.display()
            )))
        }
        (None, _) => frames
            .frames
            .iter()
            .map(|f| f.chunks_exact(4).map(|p| p[3]).collect())
            .collect(),
    };
    let grey = args.shaded.then(|| {
        frames
            .frames
            .iter()
            .map(|f| {
                f.chunks_exact(4)
                    .map(|p| linear_to_srgb((p[0] + p[1] + p[2]) / 3.0))
                    .collect()
            })
            .collect()
    });
    let (camera, estimate) = match given {
        Some(camera) => (camera, None),
        None => {
            job.stage("estimating the camera");
            let world: Vec<[f64; 3]> = mesh
                .positions
                .iter()
                .map(|&p| world_from_mesh.transform_point3(p).as_dvec3().to_array())
                .collect();
            let mut estimate = estimate_camera(
                &world,
                &mesh.triangles,
                masks
                    .first()
                    .ok_or_else(|| Error::input("the video has no frames"))?,
                frames.width as usize,
                frames.height as usize,
                &CameraSearch::default(),
            )?;
            estimate.camera.fps = Some(args.fps);
            (estimate.camera.clone(), Some(estimate))
        }
    };
    let motion = Motion {
        name: frames_dir
            .file_name()
            .map_or_else(|| "video".into(), |n| n.to_string_lossy().into_owned()),
        fps: camera.fps.unwrap_or(args.fps) as f32,
        ground: Ground::Grounded,
        source: MotionSource::Video(VideoSource {
            camera,
            world_from_mesh,
            masks,
            grey,
        }),
    };
    Ok((motion, estimate))
}

/// [`rig_one`], optionally with a named mesh or the motion from a video
/// instead of the file's clips. The output is the input file plus the rig
/// (`limber_core::io::gltf_edit`); it and the report are written together.
fn rig_with(
    input: &Path,
    output: &Path,
    report_path: Option<&Path>,
    config: &rfm::Config,
    options: &RigOptions<'_>,
    job: &Job,
) -> Result<Vec<String>, Error> {
    job.stage("reading the input");
    let source = Source::read(input, &options.read)?;
    let scene = source.scene();
    let mut estimate = None;
    let found = match options.video {
        Some(
            v @ VideoArgs {
                frames: Some(frames),
                ..
            },
        ) => {
            let mut found = gltf_io::rest_from_scene(scene, options.mesh)?;
            let (motion, estimated) =
                video_motion(v, frames, &found.input.mesh, found.world_from_object, job)?;
            found.input.motions.push(motion);
            estimate = estimated;
            found
        }
        _ => gltf_io::input_from_scene(scene, RIG_FRAMES, options.mesh)?,
    };
    let (out, report) = rfm::run(&found.input, config, job)?;
    job.stage("writing the output");
    let rigging = gltf_io::rigging(scene, &found, &out)?;
    let mut edit = source.edit();
    edit.apply_rigging(&rigging)?;
    let (bytes, carried) = gltf::encode_edit(output, edit)?;
    let mut warnings = report.warnings.clone();
    warnings.extend(
        estimate
            .as_ref()
            .and_then(|e| e.ambiguity_warning("give --camera if the rig looks mirrored")),
    );
    warnings.extend(carried);
    let mut files: Vec<(&Path, Vec<u8>)> = vec![(output, bytes)];
    if let Some(path) = report_path {
        let input_bytes = std::fs::read(input).map_err(|e| Error::io(input, e))?;
        let value = serde_json::json!({
            "input": input.display().to_string(),
            "input_file": {
                "size": input_bytes.len(),
                "fnv1a64": crate::batch::fnv1a(&input_bytes),
            },
            "output": output.display().to_string(),
            "meshes": found.parts.iter().map(|p| serde_json::json!({
                "name": p.name,
                "vertices": p.vertex_count,
            })).collect::<Vec<_>>(),
            "meshes_left_out": found.left_out,
            "joints": {
                "dense": report.dense_joints,
                "active_after_pruning": report.active_joints_after_pruning,
                "bones": report.bones,
            },
            "bone_names": out.bone_names,
            "clips": out.clips.iter().map(|c| c.name.clone()).collect::<Vec<_>>(),
            "sources": report.sources,
            "video_camera_estimate": estimate,
            "video_masks": options.video.map(|v| match (&v.segment, &v.masks) {
                (Some(spec), _) => format!("segmenter {spec}"),
                (None, Some(_)) => "mask files".to_owned(),
                (None, None) => "frame alpha".to_owned(),
            }),
            "video_iou_final": report.video_iou_final,
            "fit_rmse_percent_diagonal": report.fit_rmse_percent_diagonal,
            "fit_mae_percent_diagonal": report.fit_mae_percent_diagonal,
            "timings_s": report.timings,
            "warnings": warnings,
            "config": config,
            "report": report,
        });
        files.push((path, limber_core::io::json_bytes(path, &value)?));
    }
    let refs: Vec<(&Path, &[u8])> = files.iter().map(|(p, b)| (*p, b.as_slice())).collect();
    limber_core::io::write_all_atomic(&refs)?;
    Ok(warnings)
}
