//! `limber_core`: the thin Python binding of limber-core (DESIGN.md section 4).
//!
//! Conventions of every entry point:
//! - keyword-only arguments; bulk data as numpy arrays of the documented
//!   dtype (float32, uint32/int32 for indices, bool for flags). A wrong
//!   dtype is refused, never silently cast; so is a non-C-contiguous array
//!   (pass `numpy.ascontiguousarray(a)`): the binding makes no hidden copy
//!   of a strided view, and the error names the argument.
//! - settings as a JSON string or a dict (`config=`), checked against the
//!   pipeline's `Config` (unknown keys are an error; see [`convert`] for
//!   every Python <-> core conversion);
//! - long calls release the GIL and run against an optional [`PyJob`];
//! - results are numpy arrays that own memory allocated in Rust (no copy on
//!   the way out) plus a report dict;
//! - every core error maps to one exception class (see [`errors`]), and no
//!   panic crosses the boundary: each entry runs under `catch_unwind` and a
//!   panic becomes `LimberError("internal error: ...")`.

mod animate;
mod arrays;
mod convert;
mod errors;
mod gltf;
mod job;
mod rig;
mod roundtrip_fixture;
mod shape_flow;
mod sheet;
mod transfer;

use pyo3::prelude::*;

/// Raises a panic inside the guarded boundary, to prove that it surfaces as
/// `LimberError("internal error: ...")` and not as a crash (used by tests).
#[pyfunction]
#[pyo3(signature = (*, message = "self-test"))]
fn _panic_for_test(py: Python<'_>, message: &str) -> PyResult<()> {
    let message = message.to_string();
    errors::guard(|| -> PyResult<()> {
        py.detach(|| {
            errors::guard_detached(|| -> ::limber_core::Result<()> { panic!("{message}") })
        })
        .map_err(|e| errors::to_py(py, e))
    })
}

#[pymodule]
fn limber_core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    errors::register(m)?;
    m.add_class::<job::PyJob>()?;
    m.add_function(wrap_pyfunction!(animate::animate_from_video, m)?)?;
    m.add_function(wrap_pyfunction!(animate::animate_from_video_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(transfer::transfer_motion, m)?)?;
    m.add_function(wrap_pyfunction!(transfer::transfer_motion_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(rig::rig_from_motion, m)?)?;
    m.add_function(wrap_pyfunction!(rig::rig_from_motion_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(sheet::model_sheet, m)?)?;
    m.add_function(wrap_pyfunction!(sheet::model_sheet_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(gltf::read_gltf, m)?)?;
    m.add_function(wrap_pyfunction!(gltf::write_gltf, m)?)?;
    // Test fixtures: underscore names, no part of the API (see their docs).
    m.add_function(wrap_pyfunction!(roundtrip_fixture::roundtrip_fixture, m)?)?;
    m.add_function(wrap_pyfunction!(
        roundtrip_fixture::roundtrip_fixture_defaults,
        m
    )?)?;
    m.add_function(wrap_pyfunction!(_panic_for_test, m)?)?;
    Ok(())
}
