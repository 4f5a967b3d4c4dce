//! limber-testkit: Limber's test code, kept out of the product crates.
//!
//! - [`synth`]: procedural characters (skeleton, skin weights and motion
//!   known exactly) and synthetic model sheets (true mesh, palette, decals
//!   and cameras known), for tests, benchmarks and the CLI's examples;
//! - [`gradient`]: central-difference gradients for the gradient checks of
//!   every differentiable kernel (DESIGN.md: checks run in f64).
//!
//! Only a dev-dependency: of `limber-core`'s tests, examples and benches.
//! `limber-core`'s own unit tests (inside `src/`) may use [`gradient`],
//! whose functions take and return plain `f64` slices; they must not use
//! [`synth`], whose values carry `limber_core` types: a unit test is built
//! inside its own copy of the core crate, whose types differ from the ones
//! this crate was compiled against. Tests that need a procedural character
//! are integration tests (`rustlib/core/tests/*.rs`) or tests of this crate.

pub mod gradient;
pub mod synth;
pub mod transfer;
pub mod video;
