//! `limber rig IN.glb -o OUT.glb`: rig from motion on a glTF file.
//!
//! The body, [`rig_one`], is shared with `limber batch rig`.

use std::path::{Path, PathBuf};

use limber_core::io::gltf;
use limber_core::pipeline::rig_from_motion::{self as rfm, gltf_io};
use limber_core::{Error, Job};

use crate::common::{load_config, print_warnings, usage_error, Failure, JobArgs};
use crate::progress::{run_job, Phase, Phases};

/// Discover a skeleton and skin weights from an animated mesh's clips (rig
/// from motion). OUT keeps the mesh's vertices and gets the skin and one
/// skeletal clip per input clip.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The animated character (.glb or .gltf).
    #[arg(value_name = "IN.glb")]
    pub input: PathBuf,
    /// Where to write the rigged character.
    #[arg(short, long, value_name = "OUT.glb")]
    pub output: PathBuf,
    /// Rig the mesh with this name instead of the first animated one.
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
    #[arg(long = "video", value_name = "DIR", requires = "camera")]
    pub frames: Option<PathBuf>,
    /// The fixed camera that filmed the video (Blender world; its fps,
    /// else 24, times the frames).
    #[arg(long, value_name = "CAMERA.json", requires = "frames")]
    pub camera: Option<PathBuf>,
    /// Masks from DIR/mask_NNNN files instead of the frames' alpha.
    #[arg(long, value_name = "DIR", requires = "frames")]
    pub masks: Option<PathBuf>,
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
    for other in [Some(&args.output), args.job.report.as_ref()]
        .into_iter()
        .flatten()
    {
        if *other == args.input {
            return Err(usage_error(
                "rig never overwrites its input; give different output paths",
            ));
        }
    }
    let config: rfm::Config = load_config(&args.job.settings)?;
    let video = args.video.frames.is_some().then_some(&args.video);
    let warnings = run_job(&args.job.progress, &PHASES, |job| {
        rig_with(
            &args.input,
            &args.output,
            args.job.report.as_deref(),
            &config,
            args.mesh.as_deref(),
            video,
            job,
        )
        .map_err(Failure::from)
    })?;
    print_warnings(&args.job.progress, &warnings);
    Ok(())
}

/// Frames sampled per clip at most (evenly spaced over the clip's keys).
const RIG_MAX_FRAMES: usize = 60;

/// Rigs one asset: reads `input`, discovers the skin from its first animated
/// mesh, writes `output` (and `report`, if given) atomically, and returns the
/// pipeline's warnings. Used by `limber rig` and by each asset of
/// `limber batch rig`.
pub fn rig_one(
    input: &Path,
    output: &Path,
    report_path: Option<&Path>,
    config: &rfm::Config,
    job: &Job,
) -> Result<Vec<String>, Error> {
    rig_with(input, output, report_path, config, None, None, job)
}

/// The video motion of `--video`: masks from the frames' alpha (or the mask
/// files), grey in display values when the frames are normal-grey renders.
fn video_motion(
    args: &VideoArgs,
    frames_dir: &Path,
    camera_path: &Path,
    mesh: &limber_core::io::scene::MeshData,
) -> Result<rfm::Motion, Error> {
    use limber_core::io::images::{linear_to_srgb, read_frames_dir, MaskSource};
    use rfm::{Ground, Motion, MotionSource, VideoSource};
    let camera = limber_core::io::camera::read_camera(camera_path)?;
    let frames = read_frames_dir(frames_dir, args.masks.as_deref())?;
    if frames.mask == MaskSource::Opaque {
        return Err(Error::input(format!(
            "the frames in {} have no alpha channel and no --masks were given; the video path needs a mask per frame",
            frames_dir.display()
        )));
    }
    let masks = frames
        .frames
        .iter()
        .map(|f| f.chunks_exact(4).map(|p| p[3]).collect())
        .collect();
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
    Ok(Motion {
        name: frames_dir
            .file_name()
            .map_or_else(|| "video".into(), |n| n.to_string_lossy().into_owned()),
        fps: camera.fps.unwrap_or(24.0) as f32,
        ground: Ground::Grounded,
        source: MotionSource::Video(VideoSource {
            camera,
            world_from_mesh: mesh.world_from_mesh,
            masks,
            grey,
        }),
    })
}

/// [`rig_one`], optionally with the motion from a video instead of the
/// file's clips.
fn rig_with(
    input: &Path,
    output: &Path,
    report_path: Option<&Path>,
    config: &rfm::Config,
    mesh: Option<&str>,
    video: Option<&VideoArgs>,
    job: &Job,
) -> Result<Vec<String>, Error> {
    job.stage("reading the input");
    let scene = gltf::read_path(input)?;
    let found = match video {
        Some(
            v @ VideoArgs {
                frames: Some(frames),
                camera: Some(camera),
                ..
            },
        ) => {
            let mut found = gltf_io::rest_from_scene(&scene, mesh)?;
            let mesh = scene
                .meshes
                .get(found.mesh_index)
                .ok_or_else(|| Error::input("the file has no mesh to rig"))?;
            found
                .input
                .motions
                .push(video_motion(v, frames, camera, mesh)?);
            found
        }
        _ => gltf_io::input_from_scene(&scene, RIG_MAX_FRAMES, mesh)?,
    };
    let (out, report) = rfm::run(&found.input, config, job)?;
    job.stage("writing the output");
    let result = gltf_io::output_scene(&scene, &found, &out)?;
    gltf::write_path(output, &result)?;
    let warnings = report.warnings.clone();
    if let Some(path) = report_path {
        let value = serde_json::json!({
            "input": input.display().to_string(),
            "output": output.display().to_string(),
            "joints": {
                "dense": report.dense_joints,
                "active_after_pruning": report.active_joints_after_pruning,
                "bones": report.bones,
            },
            "bone_names": out.bone_names,
            "clips": out.clips.iter().map(|c| c.name.clone()).collect::<Vec<_>>(),
            "sources": report.sources,
            "video_iou_final": report.video_iou_final,
            "fit_rmse_percent_diagonal": report.fit_rmse_percent_diagonal,
            "fit_mae_percent_diagonal": report.fit_mae_percent_diagonal,
            "timings_s": report.timings,
            "config": config,
            "report": report,
        });
        limber_core::io::write_json(path, &value)?;
    }
    Ok(warnings)
}
