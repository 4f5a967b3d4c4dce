//! Rig from motion (RfM, paper 001): a skeleton and skin weights discovered
//! from motion, with a dense medial skeleton pruned by Hard Concrete gates.

pub mod bones;
pub mod config;
pub mod metrics;
pub mod resample;
pub mod rigid_fit;

pub use config::Config;
