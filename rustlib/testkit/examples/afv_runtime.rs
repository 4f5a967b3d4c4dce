//! The animate-from-video runtime row of `bench/RESULTS.md` (issue 14:
//! "32 frames at 512x512 of a 10k-vertex character in under 2 minutes on 2
//! cores, measured beside rig_from_motion's video source on the same
//! frames"): the procedural quadruped's walk at the detail that gives about
//! 10k vertices, rendered by the core renderer, animated back at the
//! pipeline's defaults; then rig from motion's video source, at its
//! defaults, on the same masks and camera. Both in one run, so their ratio
//! holds on a shared machine.
//!
//! `cargo run --release -p limber-testkit --example afv_runtime [DETAIL]`

use std::time::Instant;

use limber_core::error::Result;
use limber_core::job::Job;
use limber_core::pipeline::animate_from_video::Config;
use limber_core::pipeline::rig_from_motion::{
    self as rfm, Ground, Input as RigInput, Motion, MotionSource, VideoSource,
};
use limber_testkit::synth::{self, Spec};
use limber_testkit::video::{case, mean_error, score_case};

fn main() -> Result<()> {
    let detail: f32 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(1.9);
    let threads = rayon::current_num_threads();
    let quadruped = synth::quadruped_with(&Spec {
        seed: 3,
        detail,
        frames: 32,
    })?;
    let t = Instant::now();
    let walk = case(&quadruped, 512)?;
    let render_s = t.elapsed().as_secs_f64();
    println!(
        "quadruped walk: {} vertices, {} triangles, {} frames at 512x512, {threads} threads (video rendered in {render_s:.1} s)",
        walk.input.mesh.vertex_count(),
        walk.input.mesh.triangle_count(),
        walk.truth.len()
    );

    let t = Instant::now();
    let s = score_case(&walk, &Config::default(), None)?;
    let afv_s = t.elapsed().as_secs_f64();
    let stages: Vec<String> = s
        .report
        .timings
        .iter()
        .map(|st| format!("{} {:.1} s", st.stage, st.seconds))
        .collect();
    println!(
        "animate_from_video (defaults): {afv_s:.1} s ({}), vertex error {:.2}% of the diagonal, IoU {:.3}",
        stages.join(", "),
        s.error,
        s.iou
    );

    let input = RigInput {
        mesh: walk.input.mesh.clone(),
        motions: vec![Motion {
            name: "walk".into(),
            fps: walk.input.video.fps,
            ground: Ground::Grounded,
            source: MotionSource::Video(VideoSource {
                camera: walk.input.camera.clone(),
                world_from_mesh: walk.input.world_from_object,
                masks: walk.input.video.masks.clone(),
                grey: None,
            }),
        }],
        up: Some(glam::Vec3::Z),
    };
    let t = Instant::now();
    let (out, report) = rfm::run(&input, &rfm::Config::default(), &Job::new())?;
    let rfm_s = t.elapsed().as_secs_f64();
    let fitted = out.fitted_frames.first().cloned().unwrap_or_default();
    let rfm_error = if fitted.len() == walk.truth.len() {
        format!("{:.2}%", mean_error(&fitted, &walk.truth, walk.diagonal))
    } else {
        "n/a".into()
    };
    println!(
        "rig_from_motion video source (defaults): {rfm_s:.1} s, {} bones, vertex error {rfm_error}, IoU {:.3}",
        report.bones,
        report.video_iou_final.first().copied().flatten().unwrap_or(f64::NAN)
    );
    println!(
        "ratio rig_from_motion / animate_from_video: {:.1}x",
        rfm_s / afv_s
    );
    Ok(())
}
