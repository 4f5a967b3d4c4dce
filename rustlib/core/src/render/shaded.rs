//! A mesh rendered with fixed per-vertex attributes, composited over a
//! fixed background and antialiased, plus a silhouette channel: the render
//! both video pipelines compare with their frames (rig from motion's Eq. S1
//! grey, animate from video's colours), with one backward to the world
//! positions of the vertices.
//!
//! Gradients reach the vertices through the barycentrics inside the mesh
//! ([`rasterize_backward`]), across silhouette edges ([`antialias_backward`])
//! and, for a soft silhouette, through [`soft_silhouette_backward`].
//! Background pixels carry no vertex gradient except through the antialias
//! blend at the silhouette. Every stage is one of the renderer's primitives,
//! each gradient-checked on its own.

use super::{
    antialias, antialias_backward, antialias_events, interpolate, interpolate_backward, rasterize,
    rasterize_backward, soft_silhouette, soft_silhouette_backward, AntialiasEvents, CameraView,
    EdgeTopology, Projection, Raster, SoftSilhouette, NO_TRIANGLE,
};
use crate::error::{Error, Result};

/// How the silhouette channel is formed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SilhouetteMode {
    /// Point-sampled coverage plus the antialias pass (exact edges).
    Antialiased,
    /// SoftRas silhouette with sharpness `sigma` (squared pixels): a wider
    /// basin for a far-off start.
    Soft(f32),
}

/// The render's two channels.
pub struct Shaded {
    /// Silhouette per pixel in [0, 1] (the antialiased one may step past
    /// 1 where parts overlap).
    pub silhouette: Vec<f32>,
    /// `channels` values per pixel: the interpolated attributes over the
    /// mesh, the background elsewhere, antialiased across the silhouette.
    pub shade: Vec<f32>,
}

/// What [`ShadedTape::backward`] needs from the forward pass.
pub struct ShadedTape {
    channels: usize,
    proj: Projection<f32>,
    raster: Raster<f32>,
    events: AntialiasEvents<f32>,
    /// The shade before the antialias pass.
    flat: Vec<f32>,
    coverage: Vec<f32>,
    soft: Option<SoftSilhouette<f32>>,
}

/// Renders `world` vertices through `view` with `attributes` (`channels`
/// per vertex) over `background` (`channels` per pixel; `None`: zeros).
pub fn render_shaded(
    view: &CameraView,
    world: &[[f32; 3]],
    triangles: &[[u32; 3]],
    topology: &EdgeTopology,
    attributes: &[f32],
    channels: usize,
    background: Option<&[f32]>,
    mode: SilhouetteMode,
) -> Result<(Shaded, ShadedTape)> {
    if channels == 0 || world.len() * channels != attributes.len() {
        return Err(Error::input(format!(
            "{} vertices to render for {} attribute values of {channels} channels",
            world.len(),
            attributes.len()
        )));
    }
    let pixels = view.width * view.height;
    if let Some(bg) = background {
        if bg.len() != pixels * channels {
            return Err(Error::input(format!(
                "the background has {} values, the view {}x{} of {channels} channels",
                bg.len(),
                view.width,
                view.height
            )));
        }
    }
    let proj = view.project(world)?;
    let raster = rasterize(&proj.screen, triangles)?;
    let mesh = interpolate(&raster, triangles, attributes, channels)?;
    let mut flat = mesh;
    for (p, &t) in raster.triangle.iter().enumerate() {
        if t == NO_TRIANGLE {
            for c in 0..channels {
                flat[p * channels + c] = background.map_or(0.0, |bg| bg[p * channels + c]);
            }
        }
    }
    let events = antialias_events(&raster, &proj.screen, triangles, topology)?;
    let shade = antialias(&flat, channels, &events)?;
    let coverage = raster.coverage();
    let (silhouette, soft) = match mode {
        SilhouetteMode::Antialiased => (antialias(&coverage, 1, &events)?, None),
        SilhouetteMode::Soft(sigma) => {
            let s = soft_silhouette(&proj.screen, triangles, sigma)?;
            (s.image.clone(), Some(s))
        }
    };
    Ok((
        Shaded { silhouette, shade },
        ShadedTape {
            channels,
            proj,
            raster,
            events,
            flat,
            coverage,
            soft,
        },
    ))
}

impl ShadedTape {
    /// d loss / d world vertex positions from the gradients of the
    /// silhouette (one per pixel) and shade (`channels` per pixel)
    /// channels; either may be `None` (no gradient).
    pub fn backward(
        &self,
        view: &CameraView,
        triangles: &[[u32; 3]],
        attributes: &[f32],
        d_silhouette: Option<&[f32]>,
        d_shade: Option<&[f32]>,
    ) -> Result<Vec<[f32; 3]>> {
        let n = self.raster.triangle.len();
        let ch = self.channels;
        let screen = &self.proj.screen;
        let mut d_screen = vec![[0.0f32; 3]; screen.xyz.len()];
        let mut add = |g: &[[f32; 3]]| {
            for (d, x) in d_screen.iter_mut().zip(g) {
                for c in 0..3 {
                    d[c] += x[c];
                }
            }
        };
        if let Some(ds) = d_shade {
            if ds.len() != ch * n {
                return Err(Error::input(
                    "shade gradient does not match the render size",
                ));
            }
            let (d_flat, d_edge) =
                antialias_backward(&self.flat, ch, &self.events, screen, triangles, ds)?;
            add(&d_edge);
            // The background is fixed: only mesh pixels reach the
            // interpolation.
            let mut d_mesh = d_flat;
            for (p, &t) in self.raster.triangle.iter().enumerate() {
                if t == NO_TRIANGLE {
                    d_mesh[p * ch..(p + 1) * ch].fill(0.0);
                }
            }
            let (_, d_bary) =
                interpolate_backward(&self.raster, triangles, attributes, ch, &d_mesh)?;
            add(&rasterize_backward(
                &self.raster,
                screen,
                triangles,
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
                Some(soft) => add(&soft_silhouette_backward(screen, triangles, soft, ds)?),
                None => {
                    let (_, d_edge) =
                        antialias_backward(&self.coverage, 1, &self.events, screen, triangles, ds)?;
                    add(&d_edge);
                }
            }
        }
        view.project_backward(&self.proj, &d_screen)
    }
}

#[cfg(test)]
mod tests {
    use glam::Vec3;

    use super::*;
    use crate::mesh::shapes::uv_sphere;
    use crate::pipeline::rig_from_motion::sds::orbit_camera;

    /// `sum(a * silhouette) + sum(b * shade)` and its gradient by the tape,
    /// against central differences on every world coordinate, for three
    /// channels over a background and both silhouettes.
    #[test]
    fn backward_matches_central_differences() {
        let mesh = uv_sphere(Vec3::new(0.1, 0.0, 0.05), 0.5, 10, 6);
        let world: Vec<[f32; 3]> = mesh.positions.iter().map(|p| p.to_array()).collect();
        let topology = EdgeTopology::new(&mesh.triangles, world.len()).unwrap();
        let attributes: Vec<f32> = (0..world.len() * 3)
            .map(|i| 0.2 + 0.6 * ((i as f32 * 0.37).sin() * 0.5 + 0.5))
            .collect();
        let view = orbit_camera(25.0, 10.0, 3.0, 40.0, 24).view().unwrap();
        let pixels = view.width * view.height;
        let background: Vec<f32> = (0..pixels * 3)
            .map(|i| 0.1 + 0.05 * (i % 7) as f32)
            .collect();
        let a: Vec<f32> = (0..pixels)
            .map(|p| ((p * 13) % 11) as f32 / 11.0 - 0.4)
            .collect();
        let b: Vec<f32> = (0..pixels * 3)
            .map(|p| ((p * 7) % 5) as f32 / 5.0 - 0.3)
            .collect();
        for (mode, tol) in [
            (SilhouetteMode::Soft(2.0), 0.05f64),
            (SilhouetteMode::Antialiased, 0.25),
        ] {
            let loss = |w: &[[f32; 3]]| -> f64 {
                let (s, _) = render_shaded(
                    &view,
                    w,
                    &mesh.triangles,
                    &topology,
                    &attributes,
                    3,
                    Some(&background),
                    mode,
                )
                .unwrap();
                let l1: f64 = s
                    .silhouette
                    .iter()
                    .zip(&a)
                    .map(|(x, y)| (x * y) as f64)
                    .sum();
                let l2: f64 = s.shade.iter().zip(&b).map(|(x, y)| (x * y) as f64).sum();
                l1 + l2
            };
            let (_, tape) = render_shaded(
                &view,
                &world,
                &mesh.triangles,
                &topology,
                &attributes,
                3,
                Some(&background),
                mode,
            )
            .unwrap();
            let g = tape
                .backward(&view, &mesh.triangles, &attributes, Some(&a), Some(&b))
                .unwrap();
            let h = 1e-3f32;
            let (mut num, mut den) = (0f64, 0f64);
            for v in 0..world.len() {
                for c in 0..3 {
                    let mut p = world.clone();
                    p[v][c] += h;
                    let up = loss(&p);
                    p[v][c] -= 2.0 * h;
                    let down = loss(&p);
                    let fd = (up - down) / (2.0 * h as f64);
                    num += (fd - g[v][c] as f64).powi(2);
                    den += fd.powi(2);
                }
            }
            let rel = (num / den.max(1e-12)).sqrt();
            assert!(
                den > 0.0 && rel < tol,
                "{mode:?}: relative gradient error {rel}"
            );
        }
    }
}
