//! Every loss and regulariser of the four papers, each a forward returning
//! the value and a backward (or a fused value-and-gradient) with a
//! finite-difference check in its tests.

pub mod gates;
pub mod geometry;
pub mod image;
pub mod motion;
