//! Differentiable rendering, nvdiffrast-style: a few primitive operations,
//! each a forward returning its output (plus what its backward needs) and a
//! hand-written backward.
//!
//! Data flow of one differentiable render (every arrow has a backward):
//!
//! ```text
//! p_world --camera::CameraView::project--> screen (x_px, y_px, depth)
//!   --raster::rasterize--> per pixel (triangle, perspective-correct barycentrics, depth)
//!   --interp::interpolate / texture::sample_bilinear / shade::*--> colour image
//!   --antialias::antialias--> image whose silhouette coverage moves with the vertices
//!   --loss::image::*--> scalar
//! ```
//!
//! Gradients reach vertex positions two ways: through the barycentrics
//! (interior shading, [`raster::rasterize_backward`]) and across silhouette
//! edges through the antialias pass ([`antialias::antialias_backward`]),
//! whose cost grows with the silhouette length, not with pixels x faces.
//! [`soft`] gives a SoftRas-like soft silhouette with a wider basin for the
//! start of an optimisation; [`splat`](mod@splat) composites screen-space Gaussians
//! front to back (RfM supplement A, MorphGS), and [`ewa`] projects
//! anisotropic 3D Gaussians to them (3DGS Eq. 5-6, EWA splatting):
//!
//! ```text
//! (centre, log_scale, quaternion) --ewa::project_ewa--> (mean, depth, Sigma')
//!   --splat::splat_covariance--> colour + alpha image
//! ```
//!
//! Conventions (DESIGN.md section 3): pixel centres at `i + 0.5`, image row 0
//! at the top, images stored row-major with channels innermost. Every output
//! is deterministic: tiles and rows are processed in parallel, but each
//! reduction runs in a fixed order, so results are bit-identical on any
//! number of threads.

pub mod antialias;
pub mod bins;
pub mod camera;
pub mod ewa;
pub mod interp;
pub mod raster;
pub mod shade;
pub mod shaded;
pub mod soft;
pub mod splat;
pub mod texture;

pub use antialias::{
    antialias, antialias_backward, antialias_events, AntialiasEvents, EdgeTopology,
};
pub use camera::{Camera, CameraKind, CameraView, Projection, SensorFit};
pub use ewa::{
    covariance_3d, covariance_factor, covariance_factor_backward, project_ewa,
    project_ewa_backward, project_ewa_factored, project_ewa_factored_backward, EwaGradients,
    EwaProjection, FactoredGaussians, FactoredGradients, WorldGaussians, DILATION_PX2,
};
pub use interp::{interpolate, interpolate_backward};
pub use raster::{
    rasterize, rasterize_backward, rasterize_backward_reference, rasterize_reference, Raster,
    ScreenVertices, NO_TRIANGLE, TILE_SIZE,
};
pub use soft::{soft_silhouette, soft_silhouette_backward, SoftSilhouette};
pub use splat::{
    project_isotropic, project_isotropic_backward, splat, splat_backward, splat_covariance,
    splat_covariance_backward, splat_covariance_backward_reference, splat_covariance_reference,
    CovarianceGaussians, CovarianceGradients, GaussianGradients, ScreenGaussians, Splat,
};
pub use texture::{sample_bilinear, sample_bilinear_backward, Texture};
