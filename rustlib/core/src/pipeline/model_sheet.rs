//! Model sheets (paper 003): a character's geometry, palette colours and
//! decals rebuilt from hand-drawn turnaround drawings.
//!
//! Stages, in the order `run` calls them:
//! - [`decompose`]: drawing decomposition (Sec. 4): line layer, global
//!   palette (Eq. 1), per-drawing palette labels (Eq. 2-3), decals;
//! - [`cameras`]: orthographic views from the yaw angles with per-view scale
//!   and translation fitted by differentiable rendering (Sec. 5.1, Eq. 4-5);
//! - [`deform`]: Jacobian-field mesh deformation (Sec. 5.2);
//! - [`warps`]: deformable per-pixel camera rays (Sec. 5.3, Eq. 6-13);
//! - [`colouring`]: palette mesh colouring (Sec. 6.1, Eq. 14-15) and boundary
//!   refinement;
//! - [`decals`]: decal point clouds (Sec. 6.2);
//! - [`layers`]: the line / colour / decal layers rendered to images
//!   (Sec. 6.3).
//!
//! Shared data between stages lives in [`types`].

pub mod cameras;
pub mod colouring;
pub mod decals;
pub mod decompose;
pub mod deform;
pub mod layers;
pub mod manifold;
pub mod metrics;
pub mod types;
pub mod warps;
