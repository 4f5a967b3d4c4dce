//! Differentiable renders of the posed mesh for the rendered data terms
//! (video silhouettes and shading, video SDS): a silhouette channel and an
//! RfM normal-grey channel (supplement Eq. S1), with a hand-written backward
//! to the posed vertex positions.
//!
//! The paper renders surface Gaussians (supplement A); here the mesh itself
//! is rasterised with the same fixed Eq. S1 colours, which carries the same
//! surface-orientation cue without a second representation and makes the
//! silhouette exact. Colours are computed once from the rest mesh's vertex
//! normals and held fixed (supplement A: "computed once in the canonical
//! pose"), so gradients reach vertices only through where the surface lands
//! on screen: barycentrics inside ([`crate::render::rasterize_backward`]) and
//! silhouette edges ([`crate::render::antialias_backward`], or the soft
//! silhouette's [`crate::render::soft_silhouette_backward`]).

use glam::{Mat4, Vec3};
use rayon::prelude::*;

use super::dense::NormalisedFrame;
use crate::error::{Error, Result};
use crate::mesh::{vertex_normals, TriMesh};
use crate::render::shaded::{render_shaded, ShadedTape};
use crate::render::{shade::normal_grey, CameraView, EdgeTopology};
use crate::skel::V3;

/// The fixed parts of every render: triangles, their edge topology and the
/// Eq. S1 grey of every vertex.
#[derive(Debug, Clone)]
pub struct MeshLook {
    pub triangles: Vec<[u32; 3]>,
    pub topology: EdgeTopology,
    /// Eq. S1 grey per vertex, from the rest normals.
    pub grey: Vec<f32>,
}

impl MeshLook {
    /// From the rest mesh (any units: normals do not depend on scale).
    pub fn of_rest(mesh: &TriMesh) -> Result<Self> {
        let normals: Vec<[f32; 3]> = vertex_normals(mesh)
            .iter()
            .map(|n| [n.x, n.y, n.z])
            .collect();
        let rgb = normal_grey(&normals)?;
        Ok(Self {
            topology: EdgeTopology::new(&mesh.triangles, mesh.vertex_count())?,
            triangles: mesh.triangles.clone(),
            grey: rgb.chunks(3).map(|c| c[0]).collect(),
        })
    }
}

/// Where the camera's world sits relative to the model's normalised units:
/// a video's camera lives in the world the mesh object is placed in
/// (`p_world = world_from_object * p_object`, `p_object` from the
/// normalised frame), the SDS cameras in normalised units directly.
#[derive(Debug, Clone, Copy)]
pub enum CameraSpace {
    Normalised,
    Object {
        frame: NormalisedFrame,
        world_from_object: Mat4,
    },
}

impl CameraSpace {
    /// A video camera in the mesh's own object space.
    pub fn object(frame: NormalisedFrame) -> Self {
        CameraSpace::Object {
            frame,
            world_from_object: Mat4::IDENTITY,
        }
    }

    fn to_camera(self, p: V3<f32>) -> V3<f32> {
        match self {
            CameraSpace::Normalised => p,
            CameraSpace::Object {
                frame,
                world_from_object,
            } => {
                let q = world_from_object.transform_point3(frame.from_norm(Vec3::from_array(p)));
                [q.x, q.y, q.z]
            }
        }
    }

    /// Pulls a world-space gradient back to normalised units:
    /// `d p_norm = (A R^T / s)^T d p_world` with `A` the linear part of
    /// `world_from_object`, `R` the frame's `norm_from_object` and `s` its
    /// scale.
    fn pull_back(self, d: [f32; 3]) -> [f32; 3] {
        match self {
            CameraSpace::Normalised => d,
            CameraSpace::Object {
                frame,
                world_from_object,
            } => {
                let g = frame.gradient_to_norm(
                    world_from_object
                        .transpose()
                        .transform_vector3(Vec3::from_array(d)),
                );
                [g.x, g.y, g.z]
            }
        }
    }
}

pub use crate::render::shaded::SilhouetteMode;

/// One render and what its backward needs.
pub struct ViewRender {
    pub width: usize,
    pub height: usize,
    /// Silhouette per pixel in [0, 1].
    pub silhouette: Vec<f32>,
    /// Grey per pixel: Eq. S1 over the mesh, `background` elsewhere, then
    /// antialiased across the silhouette.
    pub grey: Vec<f32>,
    tape: ShadedTape,
    space: CameraSpace,
}

/// Renders posed vertices (normalised units) through `view`.
/// `background` is one grey per pixel behind the mesh (`None`: 0).
pub fn render(
    view: &CameraView,
    space: CameraSpace,
    posed: &[V3<f32>],
    look: &MeshLook,
    background: Option<&[f32]>,
    mode: SilhouetteMode,
) -> Result<ViewRender> {
    if posed.len() != look.grey.len() {
        return Err(Error::input(format!(
            "{} posed vertices for a mesh of {}",
            posed.len(),
            look.grey.len()
        )));
    }
    let world: Vec<V3<f32>> = posed.iter().map(|&p| space.to_camera(p)).collect();
    let (shaded, tape) = render_shaded(
        view,
        &world,
        &look.triangles,
        &look.topology,
        &look.grey,
        1,
        background,
        mode,
    )?;
    Ok(ViewRender {
        width: view.width,
        height: view.height,
        silhouette: shaded.silhouette,
        grey: shaded.shade,
        tape,
        space,
    })
}

impl ViewRender {
    /// Backward of [`render`]: d loss / d posed vertices (normalised units)
    /// from the gradients of the silhouette and grey channels (either may be
    /// `None`: no gradient). Background pixels carry no vertex gradient
    /// except through the antialias blend at the silhouette.
    pub fn backward(
        &self,
        view: &CameraView,
        look: &MeshLook,
        d_silhouette: Option<&[f32]>,
        d_grey: Option<&[f32]>,
    ) -> Result<Vec<V3<f32>>> {
        let d_world =
            self.tape
                .backward(view, &look.triangles, &look.grey, d_silhouette, d_grey)?;
        Ok(d_world
            .into_iter()
            .map(|d| self.space.pull_back(d))
            .collect())
    }
}

/// Renders several frames in parallel (frame order kept).
pub fn render_frames(
    view: &CameraView,
    space: CameraSpace,
    frames: &[&[V3<f32>]],
    look: &MeshLook,
    background: Option<&[f32]>,
    mode: SilhouetteMode,
) -> Result<Vec<ViewRender>> {
    frames
        .par_iter()
        .map(|f| render(view, space, f, look, background, mode))
        .collect()
}
