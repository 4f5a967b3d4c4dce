//! `limber transfer TARGET.glb --video DIR -o OUT.glb`: a video's motion
//! onto a rigged character of other proportions, its skeleton adapted
//! (paper 004, MorphGS).
//!
//! The target's own skin is the rig (every mesh skinned to the file's
//! first skin, merged; `transfer_motion::gltf_io`). OUT is TARGET.glb with
//! the same meshes and vertices bound to the adapted skeleton (same joint
//! names and hierarchy, new rest pose), the offsets as a morph target and
//! one clip of the video's frames.

use std::path::{Path, PathBuf};

use limber_core::io::gltf::{self, ReadOptions};
use limber_core::io::gltf_edit::Source;
use limber_core::pipeline::transfer_motion::{self as tm, gltf_io};
use limber_core::{Error, Job};

use crate::common::{
    check_input_dir, check_input_file, check_outputs, load_config, print_warnings, Failure, JobArgs,
};
use crate::progress::{run_job, Phase, Phases};
use crate::video_input::{read_video, VideoSpec};

/// Transfer the motion of a video (another character filmed by a fixed
/// camera) onto a rigged character, adapting its bone lengths, scale and
/// shape to the filmed one. OUT keeps the character's meshes, vertices and
/// joint names and gets the adapted skeleton and one clip.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The rigged target character (.glb or .gltf), at rest.
    #[arg(value_name = "TARGET.glb")]
    pub input: PathBuf,
    /// Where to write the adapted, animated character.
    #[arg(short, long, value_name = "OUT.glb")]
    pub output: PathBuf,
    /// The source video: DIR/frame_0000.png, ... (their alpha is the mask
    /// unless --masks or --segment says otherwise); at least two frames.
    #[arg(long = "video", value_name = "DIR")]
    pub frames: PathBuf,
    /// The fixed camera that filmed the video (Blender world, the target
    /// standing at its file's origin; its fps, else --fps, times the
    /// frames). Without it the camera is estimated from the first frame's
    /// mask on the target at rest.
    #[arg(long, value_name = "CAMERA.json")]
    pub camera: Option<PathBuf>,
    /// Frames per second of the video when camera.json gives none.
    #[arg(long, value_name = "FPS", default_value_t = 24.0)]
    pub fps: f64,
    /// Masks from DIR/mask_NNNN files instead of the frames' alpha.
    #[arg(long, value_name = "DIR", conflicts_with = "segment")]
    pub masks: Option<PathBuf>,
    /// Plain footage: find the subject in every frame with a segmenter
    /// (`median`, `plate=IMAGE` or `key=RRGGBB`, as `limber animate`).
    #[arg(long, value_name = "SEGMENTER")]
    pub segment: Option<String>,
    #[command(flatten)]
    pub job: JobArgs,
}

/// Rough shares of a run's time by stage, for the overall fraction.
pub const PHASES: Phases = Phases(&[
    Phase {
        weight: 2.0,
        prefixes: &["reading"],
    },
    Phase {
        weight: 3.0,
        prefixes: &["estimating the camera", "segmenting"],
    },
    Phase {
        weight: 2.0,
        prefixes: &["initialis"],
    },
    Phase {
        weight: 90.0,
        prefixes: &["optimis"],
    },
    Phase {
        weight: 2.0,
        prefixes: &["evaluat"],
    },
    Phase {
        weight: 2.0,
        prefixes: &["writing"],
    },
]);

pub fn run(args: Args) -> Result<(), Failure> {
    // Every setting, input and output is checked before the work starts.
    check_input_file(&args.input)?;
    check_input_dir(&args.frames)?;
    let mut outputs = vec![args.output.as_path()];
    outputs.extend(args.job.report.as_deref());
    check_outputs(&[&args.input], &outputs, "transfer")?;
    let config: tm::Config = load_config(&args.job.settings)?;
    config.validate()?;
    if let Some(camera) = &args.camera {
        check_input_file(camera)?;
    }
    if !(args.fps.is_finite() && args.fps > 0.0) {
        return Err(
            Error::input(format!("--fps must be a positive number, got {}", args.fps)).into(),
        );
    }
    if let Some(masks) = &args.masks {
        check_input_dir(masks)?;
    }
    if let Some(spec) = &args.segment {
        limber_core::provider::segment::from_spec(spec)?;
    }
    let read = args.job.read.options();
    let warnings = run_job(&args.job.progress, &PHASES, |job| {
        transfer(&args, &config, read, job).map_err(Failure::from)
    })?;
    print_warnings(&args.job.progress, &warnings);
    Ok(())
}

/// Reads TARGET.glb and the video, runs the pipeline, writes OUT (and the
/// report) atomically and returns the warnings.
fn transfer(
    args: &Args,
    config: &tm::Config,
    read: ReadOptions,
    job: &Job,
) -> Result<Vec<String>, Error> {
    job.stage("reading the input");
    let source = Source::read(&args.input, &read)?;
    let rig = gltf_io::target_from_source(&source)?;
    let video = read_video(
        &VideoSpec {
            frames: &args.frames,
            masks: args.masks.as_deref(),
            segment: args.segment.as_deref(),
            camera: args.camera.as_deref(),
            fps: args.fps,
            purpose: "motion transfer",
        },
        &rig.mesh,
        job,
    )?;
    let fps = video.video.fps;
    let input = tm::Input {
        mesh: rig.mesh.clone(),
        skeleton: rig.skeleton.clone(),
        weights: rig.weights.clone(),
        colours: rig.colours.clone(),
        camera: video.camera.clone(),
        // Object space is the file's world (gltf_io's module docs).
        world_from_object: glam::Mat4::IDENTITY,
        video: video.video,
    };
    let (out, report) = tm::run(&input, config, job)?;
    job.stage("writing the output");
    let (bytes, carried) =
        gltf_io::write_output(&source, &rig, &out, fps, gltf::is_gltf_json(&args.output))?;
    let mut warnings = rig.warnings.clone();
    warnings.extend(report.warnings.iter().cloned());
    warnings.extend(
        video
            .estimate
            .as_ref()
            .and_then(|e| e.ambiguity_warning("give --camera if the motion looks mirrored")),
    );
    warnings.extend(carried);
    let mut files: Vec<(&Path, Vec<u8>)> = vec![(args.output.as_path(), bytes)];
    if let Some(path) = args.job.report.as_deref() {
        let value = serde_json::json!({
            "input": args.input.display().to_string(),
            "output": args.output.display().to_string(),
            "meshes": rig.parts.iter().map(|p| serde_json::json!({
                "name": p.name,
                "vertices": p.vertex_count,
            })).collect::<Vec<_>>(),
            "skin": rig.skeleton_name,
            "clip": gltf_io::CLIP_NAME,
            "offsets_target": gltf_io::OFFSETS_TARGET,
            "fps": fps,
            "video": args.frames.display().to_string(),
            "video_masks": video.mask_source,
            "video_camera_estimate": video.estimate,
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
