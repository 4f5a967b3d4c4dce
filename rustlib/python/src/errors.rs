//! The exception classes of `limber_core` and the one mapping from the
//! core's [`Error`] to them.
//!
//! ```text
//! LimberError(Exception)
//! ├── InputError(LimberError, ValueError)        Error::Input
//! ├── FormatError(LimberError, ValueError)       Error::Format
//! ├── IoError(LimberError, OSError)              Error::Io
//! ├── Cancelled(LimberError)                     Error::Cancelled
//! ├── NumericalError(LimberError, ArithmeticError) Error::Numerical
//! └── ProviderError(LimberError)                 Error::Provider
//! ```
//! A panic anywhere below an entry point becomes
//! `LimberError("internal error: ...")`.

use std::panic::{catch_unwind, AssertUnwindSafe};

use limber_core::Error;
use pyo3::exceptions::{PyArithmeticError, PyException, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};

static LIMBER_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static INPUT_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static FORMAT_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static IO_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static CANCELLED: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static NUMERICAL_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static PROVIDER_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();

/// Which class to raise.
#[derive(Clone, Copy, Debug)]
pub enum Kind {
    Limber,
    Input,
    Format,
    Io,
    Cancelled,
    Numerical,
    Provider,
}

fn cell(kind: Kind) -> &'static PyOnceLock<Py<PyType>> {
    match kind {
        Kind::Limber => &LIMBER_ERROR,
        Kind::Input => &INPUT_ERROR,
        Kind::Format => &FORMAT_ERROR,
        Kind::Io => &IO_ERROR,
        Kind::Cancelled => &CANCELLED,
        Kind::Numerical => &NUMERICAL_ERROR,
        Kind::Provider => &PROVIDER_ERROR,
    }
}

/// Builds `class name(*bases)` with `__module__ = "limber_core"` (multiple
/// inheritance, which `create_exception!` cannot express).
fn new_class<'py>(
    py: Python<'py>,
    name: &str,
    doc: &str,
    bases: Vec<Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyType>> {
    let ns = PyDict::new(py);
    ns.set_item("__module__", "limber_core")?;
    ns.set_item("__doc__", doc)?;
    let bases = PyTuple::new(py, bases)?;
    let ty = py
        .import("builtins")?
        .getattr("type")?
        .call1((name, bases, ns))?;
    Ok(ty.cast_into::<PyType>()?)
}

/// Creates the classes once and adds them to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    let base = new_class(
        py,
        "LimberError",
        "Base class of every error raised by limber_core.",
        vec![py.get_type::<PyException>().into_any()],
    )?;
    let specs: [(Kind, &str, &str, Option<Bound<'_, PyType>>); 6] = [
        (
            Kind::Input,
            "InputError",
            "The data passed in is unusable (NaN, bad index, wrong dtype or shape, ...).",
            Some(py.get_type::<PyValueError>()),
        ),
        (
            Kind::Format,
            "FormatError",
            "A file was read but its content is malformed.",
            Some(py.get_type::<PyValueError>()),
        ),
        (
            Kind::Io,
            "IoError",
            "A file could not be read or written.",
            Some(py.get_type::<PyOSError>()),
        ),
        (
            Kind::Cancelled,
            "Cancelled",
            "The job was cancelled; no partial result.",
            None,
        ),
        (
            Kind::Numerical,
            "NumericalError",
            "An optimisation or solve failed numerically.",
            Some(py.get_type::<PyArithmeticError>()),
        ),
        (
            Kind::Provider,
            "ProviderError",
            "A pretrained-network provider failed.",
            None,
        ),
    ];
    m.add("LimberError", &base)?;
    for (kind, name, doc, extra) in specs {
        let mut bases = vec![base.clone().into_any()];
        if let Some(extra) = extra {
            bases.push(extra.into_any());
        }
        let ty = new_class(py, name, doc, bases)?;
        m.add(name, &ty)?;
        let _ = cell(kind).set(py, ty.unbind());
    }
    let _ = LIMBER_ERROR.set(py, base.unbind());
    Ok(())
}

/// A new exception of `kind` with `msg`.
pub fn raise(py: Python<'_>, kind: Kind, msg: impl Into<String>) -> PyErr {
    let msg = msg.into();
    match cell(kind).get(py) {
        Some(ty) => PyErr::from_type(ty.bind(py).clone(), msg),
        // Only reachable if the module failed half-way through import.
        None => PyValueError::new_err(msg),
    }
}

/// Shorthand for an `InputError`.
pub fn input(py: Python<'_>, msg: impl Into<String>) -> PyErr {
    raise(py, Kind::Input, msg)
}

/// A failure of work done with the GIL released.
#[derive(Debug)]
pub enum Fail {
    Core(Error),
    Panic(String),
}

impl From<Error> for Fail {
    fn from(e: Error) -> Self {
        Fail::Core(e)
    }
}

/// The one mapping from core errors (and caught panics) to exceptions.
pub fn to_py(py: Python<'_>, fail: Fail) -> PyErr {
    match fail {
        Fail::Core(Error::Input(m)) => raise(py, Kind::Input, m),
        Fail::Core(Error::Format(m)) => raise(py, Kind::Format, m),
        Fail::Core(Error::Io(m)) => raise(py, Kind::Io, m),
        Fail::Core(Error::Cancelled) => raise(
            py,
            Kind::Cancelled,
            "cancelled: the job's cancel() was called; nothing was kept",
        ),
        Fail::Core(Error::Numerical(m)) => raise(py, Kind::Numerical, m),
        Fail::Core(Error::Provider(m)) => raise(py, Kind::Provider, m),
        Fail::Panic(m) => raise(py, Kind::Limber, internal(&m)),
    }
}

fn internal(m: &str) -> String {
    format!("internal error: {m} (this is a bug in Limber; please report it with the input)")
}

fn panic_message(payload: Box<dyn std::any::Any + Send>) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "panic with a non-text payload".to_string()
    }
}

/// Runs an entry point's body, turning a panic into `LimberError`.
pub fn guard<T>(f: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => {
            let msg = internal(&panic_message(payload));
            Python::attach(|py| Err(raise(py, Kind::Limber, msg)))
        }
    }
}

/// Runs work without the GIL, turning a panic into [`Fail::Panic`] so the
/// unwinding stops before the GIL is taken back.
pub fn guard_detached<T>(f: impl FnOnce() -> limber_core::Result<T>) -> Result<T, Fail> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r.map_err(Fail::Core),
        Err(payload) => Err(Fail::Panic(panic_message(payload))),
    }
}
