//! The video input shared by `limber animate` and `limber transfer`:
//! frames, masks (alpha, mask files or a segmenter) and the camera
//! (camera.json or estimated on the character's rest mesh).

use std::path::Path;

use limber_core::io::images::{read_frames_dir, MaskSource};
use limber_core::mesh::TriMesh;
use limber_core::pipeline::animate_from_video as afv;
use limber_core::pipeline::video_camera::CameraEstimate;
use limber_core::{Error, Job};

/// Where the video comes from and what it is for (the messages name it).
pub struct VideoSpec<'a> {
    pub frames: &'a Path,
    pub masks: Option<&'a Path>,
    pub segment: Option<&'a str>,
    pub camera: Option<&'a Path>,
    pub fps: f64,
    /// "animating", "motion transfer": how errors name the job.
    pub purpose: &'a str,
}

/// The video as the pipeline takes it, the fps and, when estimated, the
/// camera estimate for the report.
pub struct ReadVideo {
    pub video: afv::Video,
    pub camera: limber_core::render::Camera,
    pub estimate: Option<CameraEstimate>,
    pub mask_source: &'static str,
}

/// Frames (linear RGB), masks (alpha, --masks or --segment), the camera
/// (camera.json or estimated from the first mask on the rest mesh, whose
/// object space is the file's world). Errors ([`Error::Input`]): fewer
/// than two frames, an empty mask, frames of different sizes.
pub fn read_video(args: &VideoSpec, mesh: &TriMesh, job: &Job) -> Result<ReadVideo, Error> {
    let given = args
        .camera
        .map(limber_core::io::camera::read_camera)
        .transpose()?;
    let frames = read_frames_dir(args.frames, args.masks)?;
    if frames.frames.len() < 2 {
        return Err(Error::input(format!(
            "{} holds {} frame; {} from video needs at least two",
            args.frames.display(),
            frames.frames.len(),
            args.purpose
        )));
    }
    let pixels = frames.width as usize * frames.height as usize;
    let (masks, mask_source) = match (args.segment, frames.mask) {
        (Some(spec), _) => {
            job.stage("segmenting the frames");
            let segmenter = limber_core::provider::segment::from_spec(spec)?;
            let masks = segmenter.segment(&frames.to_srgb()?)?;
            if masks.len() != frames.frames.len() || masks.iter().any(|m| m.len() != pixels) {
                return Err(Error::Provider(format!(
                    "the {} segmenter returned {} masks for {} frames of {pixels} pixels",
                    segmenter.name(),
                    masks.len(),
                    frames.frames.len()
                )));
            }
            (masks, "segmenter")
        }
        (None, MaskSource::Opaque) => {
            return Err(Error::input(format!(
                "the frames in {} have no alpha channel and no --masks were given; {} needs a mask per frame (for plain footage from a fixed camera, --segment median finds the subject against the background)",
                args.frames.display(),
                args.purpose
            )))
        }
        (None, source) => (
            frames
                .frames
                .iter()
                .map(|f| f.chunks_exact(4).map(|p| p[3]).collect())
                .collect(),
            if source == MaskSource::Files {
                "mask files"
            } else {
                "frame alpha"
            },
        ),
    };
    if let Some(k) = masks
        .iter()
        .position(|m: &Vec<f32>| !m.iter().any(|&x| x > 0.5))
    {
        return Err(Error::input(format!(
            "the mask of frame {k} is empty (no pixel above 0.5): every frame must show the character; trim the video or fix its masks"
        )));
    }
    let (camera, estimate) = match given {
        Some(camera) => (camera, None),
        None => {
            job.stage("estimating the camera");
            let estimate = afv::estimate_camera(
                mesh,
                glam::Mat4::IDENTITY,
                &masks[0],
                frames.width as usize,
                frames.height as usize,
                args.fps as f32,
            )?;
            (estimate.camera.clone(), Some(estimate))
        }
    };
    let fps = camera.fps.unwrap_or(args.fps) as f32;
    let rgb = frames
        .frames
        .iter()
        .map(|f| f.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect())
        .collect();
    Ok(ReadVideo {
        video: afv::Video { rgb, masks, fps },
        camera,
        estimate,
        mask_source,
    })
}
