//! Model sheets (paper 003): a character's geometry, palette colours and
//! decals rebuilt from hand-drawn turnaround drawings.
//!
//! Stages, in the order `run` calls them:
//! - [`weld`] and [`manifold`]: the base mesh's seam copies welded into one
//!   vertex and the result repaired into a two-manifold mesh (Sec. 5.2's
//!   preprocessing); every output is mapped back to the input's own
//!   vertices and triangles;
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
pub mod config;
pub mod decals;
pub mod decompose;
pub mod deform;
pub mod gltf_io;
pub mod layers;
pub mod manifold;
pub mod metrics;
pub mod types;
pub mod warps;
pub mod weld;

use std::path::Path;
use std::time::Instant;

use glam::Vec3;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::image::{srgb_to_linear, BsplineGrid, Mask};
use crate::job::Job;
use crate::mesh::TriMesh;
use crate::provider::LinesProvider;
use crate::render::Camera;

pub use config::{Config, Stages};
pub use decals::DecalCloud;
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
/// mesh's vertex and triangle order (the weld and the manifold repair are
/// undone; input vertices welded together get the same position), so the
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
    /// Decal points (Sec. 6.2), same space as the mesh; `nearest_face`
    /// indexes the INPUT triangles.
    pub decals: DecalCloud,
    /// The fitted orthographic view of each drawing (Sec. 5.1).
    pub cameras: Vec<Camera>,
    /// Each view's per-pixel ray displacement field (Sec. 5.3).
    pub warps: Vec<BsplineGrid<f32>>,
    /// The drawing decomposition (Sec. 4): palette labels, lines, decals.
    pub decomposition: Decomposition,
}

/// Per-view silhouette IoU after each stage (the analysis of Fig. 12):
/// the rendered mesh against the drawing's mask, through the initial
/// (bounding-box) cameras, the fitted cameras, after deformation, and after
/// the ray warps (rendered mask against the inversely warped drawing mask).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct StageIou {
    pub base: Vec<f64>,
    pub cameras: Vec<f64>,
    pub deformation: Vec<f64>,
    pub ray_warps: Vec<f64>,
}

/// What the run did: sizes, per-stage logs and timings, alignment scores.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub views: usize,
    pub vertices: usize,
    pub triangles: usize,
    pub palette_size: usize,
    pub decal_points: usize,
    pub weld: weld::WeldReport,
    pub manifold: manifold::ManifoldReport,
    pub decompose: decompose::DecomposeLog,
    pub cameras: cameras::CameraLog,
    pub deformation: Option<deform::DeformLog>,
    pub ray_warps: Option<warps::WarpLog>,
    pub colouring: colouring::ColouringLog,
    pub decals: decals::DecalLog,
    pub iou: StageIou,
    /// Seconds per stage, in run order.
    pub timings: Vec<(String, f64)>,
    pub seconds_total: f64,
    pub warnings: Vec<String>,
}

fn check_input(input: &Input) -> Result<()> {
    if input.mesh.triangles.is_empty() {
        return Err(Error::input("the base mesh has no triangles"));
    }
    if let Some(c) = &input.vertex_colours {
        if c.len() != input.mesh.vertex_count() {
            return Err(Error::input(format!(
                "{} vertex colours for {} base-mesh vertices; give one sRGB colour per vertex or none",
                c.len(),
                input.mesh.vertex_count()
            )));
        }
        if c.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::input(
                "the base mesh's vertex colours hold NaN or infinite values",
            ));
        }
    }
    decompose::validate_views(&input.views, &input.decals)
}

fn silhouettes_iou(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    cameras: &[Camera],
    masks: &[Mask],
    warps: Option<&[BsplineGrid<f32>]>,
) -> Result<Vec<f64>> {
    let points: Vec<Vec3> = positions.iter().map(|&p| Vec3::from(p)).collect();
    cameras
        .iter()
        .zip(masks)
        .enumerate()
        .map(|(k, (camera, mask))| {
            let rendered = metrics::rendered_silhouette(&points, triangles, camera)?;
            match warps.and_then(|w| w.get(k)) {
                Some(grid) => metrics::silhouette_iou(&rendered, &metrics::warp_mask(mask, grid)?),
                None => metrics::silhouette_iou(&rendered, mask),
            }
        })
        .collect()
}

/// Labels of the input triangles from those of the repaired mesh: each kept
/// triangle passes its label to the input triangle it came from; an input
/// triangle the repair dropped (degenerate or duplicate) takes the label of
/// a kept triangle sharing a vertex with it (0 if it touches none).
/// `input_triangles` carry welded vertex indices (so "sharing a vertex"
/// reaches across seams) and `vertex_count` is the welded count.
fn labels_to_input(
    input_triangles: &[[u32; 3]],
    vertex_count: usize,
    triangle_to_input: &[u32],
    labels: &[u32],
) -> Vec<u32> {
    let mut out = vec![BACKGROUND; input_triangles.len()];
    for (t, &label) in triangle_to_input.iter().zip(labels) {
        if let Some(slot) = out.get_mut(*t as usize) {
            *slot = label;
        }
    }
    let mut at_vertex = vec![BACKGROUND; vertex_count];
    for (tri, &label) in input_triangles.iter().zip(&out) {
        if label != BACKGROUND {
            for &v in tri {
                at_vertex[v as usize] = at_vertex[v as usize].min(label);
            }
        }
    }
    for (tri, label) in input_triangles.iter().zip(out.iter_mut()) {
        if *label == BACKGROUND {
            *label = tri
                .iter()
                .map(|&v| at_vertex[v as usize])
                .min()
                .filter(|&l| l != BACKGROUND)
                .unwrap_or(0);
        }
    }
    out
}

/// Runs the whole pipeline (Sec. 4-6): decomposition, cameras, deformation,
/// ray warps, palette colouring, decals. Every input check runs first.
pub fn run(
    input: &Input,
    config: &Config,
    lines: &dyn LinesProvider,
    job: &Job,
) -> Result<(Output, Report)> {
    config.validate()?;
    check_input(input)?;
    let started = Instant::now();
    let mut timings: Vec<(String, f64)> = Vec::new();
    let mut lap = Instant::now();
    let mut tick = |name: &str, lap: &mut Instant| {
        timings.push((name.to_string(), lap.elapsed().as_secs_f64()));
        *lap = Instant::now();
    };

    job.stage("decomposing the drawings");
    let (decomposition, decompose_log) =
        decompose::decompose(&input.views, &input.decals, lines, &config.decompose, job)?;
    tick("decompose", &mut lap);
    job.checkpoint()?;

    job.stage("repairing the base mesh");
    let (mesh, map, weld_report, manifold_report) = weld::prepare_base(&input.mesh)?;
    let colours = match &input.vertex_colours {
        Some(c) => Some(map.gather_colours(c)?),
        None => None,
    };
    let colours = colours.as_deref();
    if manifold_report.vertices_added > 0 || manifold_report.degenerate_triangles_removed > 0 {
        job.warn(format!(
            "the base mesh was not two-manifold: removed {} degenerate and {} duplicate triangles, \
             split {} vertices (the result is mapped back to the input vertices)",
            manifold_report.degenerate_triangles_removed,
            manifold_report.duplicate_triangles_removed,
            manifold_report.vertices_split
        ));
    }
    tick("manifold", &mut lap);

    let masks: Vec<Mask> = input.views.iter().map(|v| v.mask.clone()).collect();
    let flat: Vec<crate::image::Image> = decomposition
        .views
        .iter()
        .map(|v| v.colour.clone())
        .collect();
    let labels: Vec<Vec<u32>> = decomposition
        .views
        .iter()
        .map(|v| v.labels.clone())
        .collect();
    let yaws: Vec<f64> = input.views.iter().map(|v| v.yaw_deg).collect();
    let base_positions: Vec<[f32; 3]> = mesh.positions.iter().map(|p| p.to_array()).collect();

    job.stage("fitting the views");
    let initial_config = cameras::CameraConfig {
        soft_iterations: 0,
        antialias_iterations: 0,
        ..config.cameras.clone()
    };
    let (initial, _) = cameras::fit_cameras(
        &mesh,
        colours,
        &masks,
        Some(&flat),
        &yaws,
        &initial_config,
        job,
    )?;
    let initial: Vec<Camera> = initial.into_iter().map(|v| v.camera).collect();
    let (fitted, camera_log) = cameras::fit_cameras(
        &mesh,
        colours,
        &masks,
        Some(&flat),
        &yaws,
        &config.cameras,
        job,
    )?;
    let cameras_fitted: Vec<Camera> = fitted.iter().map(|v| v.camera.clone()).collect();
    let mut iou = StageIou {
        base: silhouettes_iou(&base_positions, &mesh.triangles, &initial, &masks, None)?,
        cameras: silhouettes_iou(
            &base_positions,
            &mesh.triangles,
            &cameras_fitted,
            &masks,
            None,
        )?,
        ..Default::default()
    };
    tick("cameras", &mut lap);
    job.checkpoint()?;

    let (positions, deform_log) = if config.stages.deformation {
        job.stage("deforming the mesh");
        let (p, log) = deform::deform(
            &mesh,
            colours,
            &masks,
            Some(&flat),
            &fitted,
            &config.deform,
            job,
        )?;
        (p, Some(log))
    } else {
        (base_positions.clone(), None)
    };
    iou.deformation = silhouettes_iou(&positions, &mesh.triangles, &cameras_fitted, &masks, None)?;
    tick("deformation", &mut lap);
    job.checkpoint()?;

    let (grids, warp_log) = if config.stages.ray_warps {
        job.stage("fitting the per-pixel rays");
        let warp_config = warps::WarpConfig {
            seed: config.seed,
            ..config.warps.clone()
        };
        let (g, log) = warps::fit_warps(
            &positions,
            &mesh.triangles,
            colours,
            &cameras_fitted,
            &yaws,
            &masks,
            &flat,
            &labels,
            decomposition.palette.len(),
            &warp_config,
            job,
        )?;
        (g, Some(log))
    } else {
        let zero = masks
            .iter()
            .map(|m| BsplineGrid::zeros(config.warps.grid_size, m.width, m.height))
            .collect::<Result<Vec<_>>>()?;
        (zero, None)
    };
    iou.ray_warps = silhouettes_iou(
        &positions,
        &mesh.triangles,
        &cameras_fitted,
        &masks,
        Some(&grids),
    )?;
    tick("ray_warps", &mut lap);
    job.checkpoint()?;

    job.stage("colouring the mesh");
    let (colouring, colouring_log) = colouring::colour_mesh(
        &positions,
        &mesh.triangles,
        &cameras_fitted,
        &grids,
        &flat,
        &labels,
        &decomposition.palette,
        &config.colouring,
        job,
    )?;
    tick("colouring", &mut lap);
    job.checkpoint()?;

    job.stage("lifting the decals");
    let (mut cloud, decal_log) = decals::lift_decals(
        &colouring.positions,
        &mesh.triangles,
        &cameras_fitted,
        &grids,
        &decomposition.decals,
        &config.decals,
        job,
    )?;
    for f in cloud.nearest_face.iter_mut() {
        *f = map
            .triangle_to_input()
            .get(*f as usize)
            .copied()
            .unwrap_or(0);
    }
    tick("decals", &mut lap);

    let final_positions = map.to_input_order(&colouring.positions)?;
    let face_labels = labels_to_input(
        &map.welded_triangles(&input.mesh.triangles),
        map.weld.welded_vertex_count,
        map.triangle_to_input(),
        &colouring.face_labels,
    );
    let face_colours = face_labels
        .iter()
        .map(|&l| {
            decomposition
                .palette
                .get(l as usize)
                .copied()
                .unwrap_or([0.0; 3])
        })
        .collect();
    let boundary_edges = map.edges_to_input(&input.mesh.triangles, &colouring.boundary_edges);

    let mut warnings = job.warnings();
    if decomposition.palette.len() < 2 {
        warnings.push(format!(
            "the palette has {} colour: the drawings show one flat colour region",
            decomposition.palette.len()
        ));
    }
    let report = Report {
        views: input.views.len(),
        vertices: input.mesh.vertex_count(),
        triangles: input.mesh.triangle_count(),
        palette_size: decomposition.palette.len(),
        decal_points: cloud.points.len(),
        weld: weld_report,
        manifold: manifold_report,
        decompose: decompose_log,
        cameras: camera_log,
        deformation: deform_log,
        ray_warps: warp_log,
        colouring: colouring_log,
        decals: decal_log,
        iou,
        timings,
        seconds_total: started.elapsed().as_secs_f64(),
        warnings,
    };
    let output = Output {
        positions: final_positions,
        face_labels,
        face_colours,
        palette: decomposition.palette.clone(),
        boundary_edges,
        decals: cloud,
        cameras: cameras_fitted,
        warps: grids,
        decomposition,
    };
    Ok((output, report))
}

fn write_srgb_png(path: &Path, image: &crate::image::Image) -> Result<()> {
    let rgba: Vec<f32> = image
        .data
        .iter()
        .flat_map(|p| {
            [
                srgb_to_linear(p[0]),
                srgb_to_linear(p[1]),
                srgb_to_linear(p[2]),
                p[3],
            ]
        })
        .collect();
    crate::io::images::write_png(path, image.width as u32, image.height as u32, &rgba)
}

/// Renders the result's three layers (Sec. 6.3) through every fitted view
/// and writes `view_<k>_{colour,lines,decals,composite}.png` into `dir`
/// (created if missing; each file written atomically). No warps are applied
/// (the paper: they compensate the drawings, not the render).
pub fn write_layer_images(dir: &Path, input: &Input, out: &Output, config: &Config) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    for (k, camera) in out.cameras.iter().enumerate() {
        let layers = layers::render_layers(
            &out.positions,
            &input.mesh.triangles,
            &out.face_colours,
            &out.face_labels,
            &out.decals,
            camera,
            &config.layers,
        )?;
        for (name, image) in [
            ("colour", &layers.colour),
            ("lines", &layers.lines),
            ("decals", &layers.decals),
            ("composite", &layers.composite),
        ] {
            write_srgb_png(&dir.join(format!("view_{k}_{name}.png")), image)?;
        }
    }
    Ok(())
}
