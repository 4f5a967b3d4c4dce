//! The pipelines: each exposes `Input`, `Config` (serde, paper defaults),
//! `Output`, `Report` and `run(&Input, &Config, &Job)`.
pub mod animate_from_video;
pub mod model_sheet;
pub mod rig_from_motion;
pub mod transfer_motion;
pub mod video_camera;
