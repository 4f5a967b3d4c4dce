//! Differentiable colour and silhouette renders of the animated mesh
//! (L_recon of Sec. 4.2), with a hand-written backward to the object-space
//! vertex positions.
//!
//! The mesh is rasterised with its fixed per-vertex colours (the static
//! mesh's texture, which "the globally transformed mesh inherits"), over a
//! black background so that colour is premultiplied by coverage and the
//! antialias pass moves colour across silhouette edges exactly as it moves
//! coverage. Gradients reach the vertices through the barycentrics inside
//! ([`crate::render::rasterize_backward`]) and across silhouette edges
//! ([`crate::render::antialias_backward`]), or through the soft silhouette
//! ([`crate::render::soft_silhouette_backward`]) in the first epochs, whose
//! wide basin pulls a far-off root in (the pipeline's `soft_epochs`).

use glam::{Mat4, Vec3};

use crate::error::{Error, Result};
use crate::render::shaded::{render_shaded, ShadedTape};
use crate::render::{CameraView, EdgeTopology};

/// The fixed parts of every render.
#[derive(Debug, Clone)]
pub struct Look {
    pub triangles: Vec<[u32; 3]>,
    pub topology: EdgeTopology,
    /// Linear RGB per vertex, flattened (3 per vertex).
    pub colours: Vec<f32>,
    /// Where the object stands in the camera's world.
    pub world_from_object: Mat4,
}

/// How the silhouette channel is formed (the soft one for a wide basin
/// while the root is still far off).
pub use crate::render::shaded::SilhouetteMode as Silhouette;

/// One render and what its backward needs.
pub struct Render {
    /// Silhouette per pixel in [0, 1] (the antialiased one can step past 1
    /// where separate parts overlap).
    pub silhouette: Vec<f32>,
    /// Premultiplied linear RGB per pixel (3 per pixel), antialiased.
    pub colour: Vec<f32>,
    tape: ShadedTape,
}

/// Renders object-space vertices `positions` through `view`.
pub fn render(
    view: &CameraView,
    look: &Look,
    positions: &[Vec3],
    mode: Silhouette,
) -> Result<Render> {
    if positions.len() * 3 != look.colours.len() {
        return Err(Error::input(format!(
            "{} vertices to render for {} colours",
            positions.len(),
            look.colours.len() / 3
        )));
    }
    let world: Vec<[f32; 3]> = positions
        .iter()
        .map(|&p| look.world_from_object.transform_point3(p).to_array())
        .collect();
    let (shaded, tape) = render_shaded(
        view,
        &world,
        &look.triangles,
        &look.topology,
        &look.colours,
        3,
        None,
        mode,
    )?;
    Ok(Render {
        silhouette: shaded.silhouette,
        colour: shaded.shade,
        tape,
    })
}

impl Render {
    /// d loss / d object-space vertices from the gradients of the
    /// silhouette (one per pixel) and colour (three per pixel) channels;
    /// either may be `None`.
    pub fn backward(
        &self,
        view: &CameraView,
        look: &Look,
        d_silhouette: Option<&[f32]>,
        d_colour: Option<&[f32]>,
    ) -> Result<Vec<Vec3>> {
        let d_world =
            self.tape
                .backward(view, &look.triangles, &look.colours, d_silhouette, d_colour)?;
        // p_world = A p_object + t: d p_object = A^T d p_world.
        let object_from_world_t = look.world_from_object.transpose();
        Ok(d_world
            .into_iter()
            .map(|d| object_from_world_t.transform_vector3(Vec3::from_array(d)))
            .collect())
    }
}

pub use crate::pipeline::rig_from_motion::video::iou;
