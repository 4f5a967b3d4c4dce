//! `limber_core.model_sheet`: a base mesh refined from a hand-drawn model
//! sheet (core: `pipeline::model_sheet`).

use limber_core::image::{Image, Mask};
use limber_core::mesh::TriMesh;
use limber_core::pipeline::model_sheet::{
    self as sheet, Config, DecalMask, Input, Output, SheetView,
};
use limber_core::provider::dark_strokes::DarkStrokes;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::arrays::{self, Dim};
use crate::convert::{config_of, job_of, json_to_py, owned};
use crate::errors::{self, guard, guard_detached, input};

fn result_dict<'py>(py: Python<'py>, out: Output) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let v = out.positions.len();
    let f = out.face_labels.len();
    let l = out.palette.len();
    let e = out.boundary_edges.len();
    let p = out.decals.points.len();
    d.set_item(
        "positions",
        owned(py, out.positions.into_flattened(), &[v, 3])?,
    )?;
    d.set_item("face_labels", owned(py, out.face_labels, &[f])?)?;
    d.set_item(
        "face_colours",
        owned(py, out.face_colours.into_flattened(), &[f, 3])?,
    )?;
    d.set_item("palette", owned(py, out.palette.into_flattened(), &[l, 3])?)?;
    d.set_item(
        "boundary_edges",
        owned(py, out.boundary_edges.into_flattened(), &[e, 2])?,
    )?;
    d.set_item(
        "decal_points",
        owned(py, out.decals.points.into_flattened(), &[p, 3])?,
    )?;
    d.set_item(
        "decal_colours",
        owned(py, out.decals.colours.into_flattened(), &[p, 3])?,
    )?;
    d.set_item("decal_views", owned(py, out.decals.views, &[p])?)?;
    let cameras = PyList::empty(py);
    for c in &out.cameras {
        cameras.append(json_to_py(py, c)?)?;
    }
    d.set_item("cameras", cameras)?;
    Ok(d)
}

/// One view dict: `image` float32[H,W,4] sRGB (straight alpha), `mask`
/// uint8/bool[H,W] or absent (then alpha > 0.5), `yaw` degrees.
fn view_of(py: Python<'_>, obj: &Bound<'_, PyAny>, k: usize) -> PyResult<SheetView> {
    let name = format!("views[{k}]");
    let d = arrays::dict(obj, &name)?;
    let (pixels, shape) = arrays::f32s(
        &arrays::item(&d, &name, "image")?,
        &format!("{name}['image']"),
        &[Dim::Any, Dim::Any, Dim::Is(4)],
    )?;
    let (h, w) = (shape[0], shape[1]);
    let data = pixels
        .chunks_exact(4)
        .map(|c| [c[0], c[1], c[2], c[3]])
        .collect();
    let image = Image::new(w, h, data).map_err(|e| input(py, format!("{name}['image']: {e}")))?;
    let mask = match arrays::opt_item(&d, "mask")? {
        Some(m) => {
            let (bytes, _) =
                arrays::mask_u8s(&m, &format!("{name}['mask']"), &[Dim::Is(h), Dim::Is(w)])?;
            Mask::new(w, h, bytes).map_err(|e| input(py, format!("{name}['mask']: {e}")))?
        }
        None => image.alpha_mask(0.5),
    };
    let yaw_deg: f64 = arrays::scalar(
        &arrays::item(&d, &name, "yaw")?,
        &format!("{name}['yaw']"),
        "a number of degrees",
    )?;
    if !yaw_deg.is_finite() {
        return Err(input(
            py,
            format!("{name}['yaw'] must be finite, got {yaw_deg}"),
        ));
    }
    Ok(SheetView {
        image,
        mask,
        yaw_deg,
    })
}

fn decal_of(py: Python<'_>, obj: &Bound<'_, PyAny>, i: usize) -> PyResult<DecalMask> {
    let name = format!("decals[{i}]");
    let d = arrays::dict(obj, &name)?;
    let view: usize = arrays::scalar(
        &arrays::item(&d, &name, "view")?,
        &format!("{name}['view']"),
        "a view index (int >= 0)",
    )?;
    let (bytes, shape) = arrays::mask_u8s(
        &arrays::item(&d, &name, "mask")?,
        &format!("{name}['mask']"),
        &[Dim::Any, Dim::Any],
    )?;
    let mask = Mask::new(shape[1], shape[0], bytes)
        .map_err(|e| input(py, format!("{name}['mask']: {e}")))?;
    Ok(DecalMask { view, mask })
}

/// Refines a base mesh from a model sheet.
///
/// Keyword-only arguments (V vertices, T triangles):
/// - `positions` float32[V,3], `triangles` uint32/int32[T,3]: the base mesh,
///   in the space the yaw angles refer to (object space, Z up, facing -Y);
/// - `vertex_colours` float32[V,3] sRGB or None: the base mesh's own colours;
/// - `views`: list of dicts `{"image": float32[H,W,4] sRGB, "mask":
///   uint8/bool[H,W] (optional; else alpha > 0.5), "yaw": degrees}`;
/// - `decals`: list of dicts `{"view": int, "mask": uint8/bool[H,W]}`;
/// - `config`: JSON string or dict of `pipeline::model_sheet::Config`;
/// - `job`: a `limber_core.Job` to poll and cancel.
///
/// Returns one dict holding `positions` float32[V,3] (the
/// deformed mesh, input order), `face_labels` uint32[T], `face_colours`
/// float32[T,3] sRGB, `palette` float32[L,3] sRGB, `boundary_edges`
/// uint32[E,2], `decal_points` float32[P,3], `decal_colours` float32[P,3]
/// sRGB, `decal_views` uint32[P], `cameras` (camera.json dicts) and
/// `report` (stages, timings, per-view silhouette IoU). The
/// line layer uses the classical dark-stroke extractor. The GIL is released
/// while the core runs.
#[pyfunction]
#[pyo3(signature = (*, positions, triangles, views, vertex_colours=None, decals=None, config=None, job=None))]
#[allow(clippy::too_many_arguments)]
pub fn model_sheet<'py>(
    py: Python<'py>,
    positions: &Bound<'py, PyAny>,
    triangles: &Bound<'py, PyAny>,
    views: &Bound<'py, PyAny>,
    vertex_colours: Option<&Bound<'py, PyAny>>,
    decals: Option<&Bound<'py, PyAny>>,
    config: Option<&Bound<'py, PyAny>>,
    job: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    guard(|| {
        let (p, t, v) = arrays::mesh(py, positions, triangles)?;
        let colours = match vertex_colours.filter(|c| !c.is_none()) {
            Some(c) => {
                let (flat, _) = arrays::f32s(c, "vertex_colours", &[Dim::Is(v), Dim::Is(3)])?;
                Some(flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
            }
            None => None,
        };
        let view_list = views
            .cast::<PyList>()
            .map_err(|_| input(py, "views must be a list of dicts {image, mask, yaw}"))?;
        let views: Vec<SheetView> = view_list
            .iter()
            .enumerate()
            .map(|(k, o)| view_of(py, &o, k))
            .collect::<PyResult<_>>()?;
        let decals: Vec<DecalMask> = match decals.filter(|d| !d.is_none()) {
            Some(d) => d
                .cast::<PyList>()
                .map_err(|_| input(py, "decals must be a list of dicts {view, mask}"))?
                .iter()
                .enumerate()
                .map(|(i, o)| decal_of(py, &o, i))
                .collect::<PyResult<_>>()?,
            None => Vec::new(),
        };
        let config: Config = config_of(py, config, "model-sheet")?;
        let job = job_of(job)?;
        let positions = arrays::vec3s(&p);
        let triangles: Vec<[u32; 3]> = t.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let result = py.detach(|| {
            guard_detached(|| {
                let input_data = Input {
                    mesh: TriMesh::new(positions, triangles)?,
                    vertex_colours: colours,
                    views,
                    decals,
                };
                sheet::run(&input_data, &config, &DarkStrokes::default(), &job)
            })
        });
        let (out, report) = result.map_err(|e| errors::to_py(py, e))?;
        let result = result_dict(py, out)?;
        result.set_item("report", json_to_py(py, &report)?)?;
        Ok(result)
    })
}

/// The model-sheet default config as a dict.
#[pyfunction]
pub fn model_sheet_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyAny>> {
    guard(|| json_to_py(py, &Config::default()))
}
