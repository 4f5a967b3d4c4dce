//! `limber animate MESH.glb --video DIR -o OUT.glb`: animate a rigged mesh
//! from a fixed-view video (paper 000, Shape Flow Guidance).
//!
//! The mesh's own skin is the rig (every mesh skinned to the file's first
//! skin, merged; `animate_from_video::gltf_io`); a file without a skin is
//! rigged from the video's masks by rig from motion first. OUT is MESH.glb with the
//! same meshes and vertices, a skin of the same joints and one clip of
//! the video's frames, the per-frame correction as morph targets.

use std::path::{Path, PathBuf};

use limber_core::io::gltf::{self, ReadOptions};
use limber_core::io::gltf_edit::Source;
use limber_core::pipeline::animate_from_video::{self as afv, gltf_io};
use limber_core::pipeline::rig_from_motion as rfm;
use limber_core::{Error, Job};

use crate::common::{
    check_input_dir, check_input_file, check_outputs, load_config, print_warnings, read_config,
    Failure, JobArgs,
};
use crate::progress::{run_job, Phase, Phases};
use crate::video_input::{read_video, VideoSpec};

/// Animate a rigged character from a video of it filmed by a fixed camera
/// (its own skin is the rig). OUT keeps the character's meshes and
/// vertices and gets one clip of the video's frames.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The rigged character (.glb or .gltf), at rest.
    #[arg(value_name = "MESH.glb")]
    pub input: PathBuf,
    /// Where to write the animated character.
    #[arg(short, long, value_name = "OUT.glb")]
    pub output: PathBuf,
    /// The video: DIR/frame_0000.png, ... (their alpha is the mask unless
    /// --masks or --segment says otherwise); at least two frames.
    #[arg(long = "video", value_name = "DIR")]
    pub frames: PathBuf,
    /// The fixed camera that filmed the video (Blender world; its fps,
    /// else --fps, times the frames). Without it the camera is estimated
    /// from the first frame's mask (a level 50 mm camera; the report gives
    /// the estimate).
    #[arg(long, value_name = "CAMERA.json")]
    pub camera: Option<PathBuf>,
    /// Frames per second of the video when camera.json gives none.
    #[arg(long, value_name = "FPS", default_value_t = 24.0)]
    pub fps: f64,
    /// Masks from DIR/mask_NNNN files instead of the frames' alpha.
    #[arg(long, value_name = "DIR", conflicts_with = "segment")]
    pub masks: Option<PathBuf>,
    /// Plain footage: find the subject in every frame with a segmenter
    /// instead of alpha or mask files. `median` (the fixed camera's
    /// background is the frames' median), `plate=IMAGE` (a clean plate
    /// shot without the subject) or `key=RRGGBB` (a chroma key).
    #[arg(long, value_name = "SEGMENTER")]
    pub segment: Option<String>,
    /// 3D shape guidance (Eq. 9): DIR/mesh_0000.glb, ... one per frame,
    /// each file's first mesh giving the character's shape at that frame
    /// in its own space with the travel removed (root space). Meshes of
    /// one topology are smoothed across frames by the shape flow's
    /// advection-diffusion (Eq. 7) before use; meshes of several
    /// topologies are used as they are (a warning says so).
    #[arg(long, value_name = "DIR")]
    pub guidance: Option<PathBuf>,
    /// Rig-from-motion settings (JSON, any subset of its config) for a
    /// MESH without a skin, which is rigged from the video's masks first
    /// (default: rig from motion's defaults, minutes on a long video).
    #[arg(long, value_name = "RIG.json")]
    pub rig_config: Option<PathBuf>,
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
        weight: 40.0,
        prefixes: &["discovering a rig"],
    },
    Phase {
        weight: 1.0,
        prefixes: &["validat"],
    },
    Phase {
        weight: 10.0,
        prefixes: &["guidance", "shape flow"],
    },
    Phase {
        weight: 1.0,
        prefixes: &["initialis"],
    },
    Phase {
        weight: 80.0,
        prefixes: &["optimis"],
    },
    Phase {
        weight: 1.0,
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
    check_outputs(&[&args.input], &outputs, "animate")?;
    let config: afv::Config = load_config(&args.job.settings)?;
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
    if let Some(dir) = &args.guidance {
        check_input_dir(dir)?;
    }
    let rig_config: rfm::Config = match &args.rig_config {
        Some(path) => {
            check_input_file(path)?;
            read_config(path).map_err(|e| match e {
                Error::Input(m) => Error::Input(m.replacen("--config", "--rig-config", 1)),
                other => other,
            })?
        }
        None => rfm::Config::default(),
    };
    if let Some(spec) = &args.segment {
        // Parses the spec (and reads a clean plate) before the work starts.
        limber_core::provider::segment::from_spec(spec)?;
    }
    let read = args.job.read.options();
    let warnings = run_job(&args.job.progress, &PHASES, |job| {
        animate(&args, &config, &rig_config, read, job).map_err(Failure::from)
    })?;
    print_warnings(&args.job.progress, &warnings);
    Ok(())
}

/// Reads MESH.glb and the video, runs the pipeline, writes OUT (and the
/// report) atomically and returns the warnings.
fn animate(
    args: &Args,
    config: &afv::Config,
    rig_config: &rfm::Config,
    read: ReadOptions,
    job: &Job,
) -> Result<Vec<String>, Error> {
    job.stage("reading the input");
    let source = Source::read(&args.input, &read)?;
    // The file's own skin is the rig; a file without one is rigged from
    // the video's masks first (issue 14 item 2).
    let pending = if gltf_io::has_skin(&source) {
        Ok(gltf_io::rig_from_source(&source)?)
    } else {
        Err(gltf_io::unrigged_from_source(&source)?)
    };
    let mesh = match &pending {
        Ok(rig) => &rig.mesh,
        Err(unrigged) => &unrigged.mesh,
    };
    let read_video = read_video(
        &VideoSpec {
            frames: &args.frames,
            masks: args.masks.as_deref(),
            segment: args.segment.as_deref(),
            camera: args.camera.as_deref(),
            fps: args.fps,
            purpose: "animating",
        },
        mesh,
        job,
    )?;
    let fps = read_video.video.fps;
    let (rig, rig_report) = match pending {
        Ok(rig) => (rig, None),
        Err(unrigged) => {
            job.stage("discovering a rig");
            let found = afv::discover_rig::discover_rig(
                &unrigged.mesh,
                &read_video.camera,
                glam::Mat4::IDENTITY,
                &read_video.video.masks,
                fps,
                rig_config,
                job,
            )?;
            let rig = unrigged.with_rig(found.skeleton, found.weights, "limber_rig");
            (rig, Some(found.report))
        }
    };
    let input = afv::Input {
        mesh: rig.mesh.clone(),
        skeleton: rig.skeleton.clone(),
        weights: rig.weights.clone(),
        colours: rig.colours.clone(),
        camera: read_video.camera.clone(),
        // Object space is the file's world (gltf_io's module docs).
        world_from_object: glam::Mat4::IDENTITY,
        video: read_video.video,
        rig_source: if rig_report.is_some() {
            "rig_from_motion".into()
        } else {
            "mesh skin".into()
        },
    };
    let guidance = match &args.guidance {
        None => None,
        Some(dir) => {
            job.stage("reading the guidance");
            Some(gltf_io::read_guidance(dir, &read, glam::Mat4::IDENTITY)?)
        }
    };
    let provider = guidance.as_ref().map(|g| g as &dyn afv::ShapeFlowProvider);
    let (out, report) = afv::run(&input, config, provider, job)?;
    job.stage("writing the output");
    let (bytes, carried) =
        gltf_io::write_output(&source, &rig, &out, fps, gltf::is_gltf_json(&args.output))?;
    let mut warnings = rig.warnings.clone();
    warnings.extend(report.warnings.iter().cloned());
    warnings.extend(
        read_video
            .estimate
            .as_ref()
            .and_then(|e| e.ambiguity_warning("give --camera if the motion looks mirrored")),
    );
    warnings.extend(carried);
    let mut files: Vec<(&Path, Vec<u8>)> = vec![(args.output.as_path(), bytes)];
    if let Some(path) = args.job.report.as_deref() {
        let input_bytes = std::fs::read(&args.input).map_err(|e| Error::io(&args.input, e))?;
        let value = serde_json::json!({
            "input": args.input.display().to_string(),
            "input_file": {
                "size": input_bytes.len(),
                "fnv1a64": crate::batch::fnv1a(&input_bytes),
            },
            "output": args.output.display().to_string(),
            "meshes": rig.parts.iter().map(|p| serde_json::json!({
                "name": p.name,
                "vertices": p.vertex_count,
            })).collect::<Vec<_>>(),
            "skin": rig.skeleton_name,
            "bone_names": rig.skeleton.names,
            "clip": gltf_io::CLIP_NAME,
            "fps": fps,
            "video": args.frames.display().to_string(),
            "video_masks": read_video.mask_source,
            "video_camera_estimate": read_video.estimate,
            "rig_report": rig_report,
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
