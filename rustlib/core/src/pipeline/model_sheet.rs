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
pub mod gltf_io;

use crate::image::BsplineGrid;
use crate::mesh::TriMesh;
use crate::render::Camera;

pub use types::{DecalMask, Decomposition, SheetView, BACKGROUND};

/// Everything the pipeline needs.
#[derive(Debug, Clone)]
pub struct Input {
    /// The base mesh (a generator's output or the user's own), in the space
    /// the views look at (Blender space: Z up, facing -Y).
    pub mesh: TriMesh,
    /// The base mesh's own colours (sRGB, one per vertex), if it has any: the
    /// "textured base mesh" of Eq. 4-5 and 8. Without them the colour terms
    /// fall back to masks (see [`cameras`] and [`warps`]).
    pub vertex_colours: Option<Vec<[f32; 3]>>,
    /// The drawings, each with its mask and yaw.
    pub views: Vec<SheetView>,
    /// Optional coarse decal masks, each tied to one view.
    pub decals: Vec<DecalMask>,
}

/// What the pipeline makes. Per-vertex and per-face arrays follow the INPUT
/// mesh's vertex and triangle order (the manifold repair is undone), so the
/// positions can be written back as a shape key.
#[derive(Debug, Clone)]
pub struct Output {
    /// Deformed vertex positions (Sec. 5.2, then the boundary smoothing of
    /// Sec. 6.1), one per input vertex.
    pub positions: Vec<[f32; 3]>,
    /// Palette label of each input triangle (Eq. 15 + refinement).
    pub face_labels: Vec<u32>,
    /// sRGB colour of each input triangle (its palette colour).
    pub face_colours: Vec<[f32; 3]>,
    /// The global palette (Eq. 1), sRGB.
    pub palette: Vec<[f32; 3]>,
    /// Mesh edges (input vertex indices) between differently labelled faces.
    pub boundary_edges: Vec<[u32; 2]>,
    /// Decal points (Sec. 6.2), same space as the mesh.
    pub decal_points: Vec<[f32; 3]>,
    /// sRGB colour of each decal point.
    pub decal_colours: Vec<[f32; 3]>,
    /// The view each decal point was lifted from.
    pub decal_views: Vec<u32>,
    /// The fitted orthographic view of each drawing (Sec. 5.1).
    pub cameras: Vec<Camera>,
    /// Each view's per-pixel ray displacement field (Sec. 5.3).
    pub warps: Vec<BsplineGrid<f32>>,
    /// The drawing decomposition (Sec. 4): palette labels, lines, decals.
    pub decomposition: Decomposition,
}
