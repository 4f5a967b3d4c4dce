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
use crate::render::{
    antialias, antialias_backward, antialias_events, interpolate, interpolate_backward, rasterize,
    rasterize_backward, soft_silhouette, soft_silhouette_backward, AntialiasEvents, CameraView,
    EdgeTopology, Projection, Raster, SoftSilhouette, NO_TRIANGLE,
};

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

/// How the silhouette channel is formed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Silhouette {
    /// Point-sampled coverage plus the antialias pass (exact edges).
    Antialiased,
    /// SoftRas silhouette with sharpness `sigma` (squared pixels).
    Soft(f32),
}

/// One render and what its backward needs.
pub struct Render {
    /// Silhouette per pixel in [0, 1].
    pub silhouette: Vec<f32>,
    /// Premultiplied linear RGB per pixel (3 per pixel), antialiased.
    pub colour: Vec<f32>,
    proj: Projection<f32>,
    raster: Raster<f32>,
    events: AntialiasEvents<f32>,
    flat_colour: Vec<f32>,
    coverage: Vec<f32>,
    soft: Option<SoftSilhouette<f32>>,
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
    let proj = view.project(&world)?;
    let raster = rasterize(&proj.screen, &look.triangles)?;
    let interpolated = interpolate(&raster, &look.triangles, &look.colours, 3)?;
    let flat_colour: Vec<f32> = interpolated
        .chunks_exact(3)
        .zip(&raster.triangle)
        .flat_map(|(c, &t)| {
            if t == NO_TRIANGLE {
                [0.0; 3]
            } else {
                [c[0], c[1], c[2]]
            }
        })
        .collect();
    let events = antialias_events(&raster, &proj.screen, &look.triangles, &look.topology)?;
    let colour = antialias(&flat_colour, 3, &events)?;
    let coverage = raster.coverage();
    let (silhouette, soft) = match mode {
        Silhouette::Antialiased => (antialias(&coverage, 1, &events)?, None),
        Silhouette::Soft(sigma) => {
            let s = soft_silhouette(&proj.screen, &look.triangles, sigma)?;
            (s.image.clone(), Some(s))
        }
    };
    Ok(Render {
        silhouette,
        colour,
        proj,
        raster,
        events,
        flat_colour,
        coverage,
        soft,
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
        let n = self.raster.triangle.len();
        let screen = &self.proj.screen;
        let mut d_screen = vec![[0.0f32; 3]; screen.xyz.len()];
        let mut add = |g: &[[f32; 3]]| {
            for (d, x) in d_screen.iter_mut().zip(g) {
                for c in 0..3 {
                    d[c] += x[c];
                }
            }
        };
        if let Some(dc) = d_colour {
            if dc.len() != 3 * n {
                return Err(Error::input("colour gradient does not match the render size"));
            }
            let (d_flat, d_edge) = antialias_backward(
                &self.flat_colour,
                3,
                &self.events,
                screen,
                &look.triangles,
                dc,
            )?;
            add(&d_edge);
            // The background is fixed: only mesh pixels reach the
            // interpolation.
            let d_mesh: Vec<f32> = d_flat
                .chunks_exact(3)
                .zip(&self.raster.triangle)
                .flat_map(|(d, &t)| {
                    if t == NO_TRIANGLE {
                        [0.0; 3]
                    } else {
                        [d[0], d[1], d[2]]
                    }
                })
                .collect();
            let (_, d_bary) =
                interpolate_backward(&self.raster, &look.triangles, &look.colours, 3, &d_mesh)?;
            add(&rasterize_backward(
                &self.raster,
                screen,
                &look.triangles,
                &d_bary,
            )?);
        }
        if let Some(ds) = d_silhouette {
            if ds.len() != n {
                return Err(Error::input(
                    "silhouette gradient does not match the render size",
                ));
            }
            match &self.soft {
                Some(soft) => add(&soft_silhouette_backward(
                    screen,
                    &look.triangles,
                    soft,
                    ds,
                )?),
                None => {
                    let (_, d_edge) = antialias_backward(
                        &self.coverage,
                        1,
                        &self.events,
                        screen,
                        &look.triangles,
                        ds,
                    )?;
                    add(&d_edge);
                }
            }
        }
        let d_world = view.project_backward(&self.proj, &d_screen)?;
        // p_world = A p_object + t: d p_object = A^T d p_world.
        let object_from_world_t = look.world_from_object.transpose();
        Ok(d_world
            .into_iter()
            .map(|d| object_from_world_t.transform_vector3(Vec3::from_array(d)))
            .collect())
    }
}

pub use crate::pipeline::rig_from_motion::video::iou;
