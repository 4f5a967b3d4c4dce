//! limber-core: every algorithm of Limber, in pure Rust (no Python, no bpy).
//!
//! Space is Blender's: right-handed, Z up, metres. glTF's Y-up is converted
//! only in [`io`]. Storage is `f32`; long sums accumulate in `f64`.
//! Transforms are named `a_from_b` (`world_from_bone`, `camera_from_world`).
//!
//! Every differentiable operation is a forward function returning its output
//! plus what the backward needs, and a hand-written backward mapping the
//! output's gradient to the inputs' gradients (see DESIGN.md section 2).

pub mod error;
pub mod graph;
pub mod image;
pub mod io;
pub mod job;
pub mod loss;
pub mod mesh;
pub mod nn;
pub mod optim;
pub mod pipeline;
pub mod provider;
pub mod real;
pub mod render;
pub mod roundtrip_fixture;
pub mod skel;
pub mod solve;
pub mod volume;

pub use error::{Error, Result};
pub use job::Job;

/// The core's version (the crate version).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
