//! Small dense neural networks with hand-written backward passes.
//!
//! Sized for the two networks the papers train from scratch: SFG's
//! post-skinning correction (per-vertex offsets from position and time
//! encodings) and MorphGS's pose network (appendix A.2: time -> sinusoidal
//! embedding -> small time encoder -> 30-D latent -> 8 x 256 MLP with a skip
//! -> translation and per-joint axis-angle heads). No autodiff: each layer's
//! adjoint is written out, and every one is checked against central
//! differences in f64.

pub mod encoding;
pub mod mlp;
pub mod pose;

pub use encoding::SinusoidalEncoding;
pub use mlp::{Activation, Init, Mlp, MlpGrads, MlpSpec, MlpTape};
pub use pose::{PoseNet, PoseNetGrads, PoseNetSpec, PoseNetTape};
