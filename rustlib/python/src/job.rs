//! `limber_core.Job`: the handle a Python caller polls while a Rust call
//! runs with the GIL released on another thread.

use std::sync::Arc;

use limber_core::Job;
use pyo3::prelude::*;

/// Progress, cancellation and warnings of one long call.
///
/// Thread-safe: `cancel()`, `progress()`, `warnings()` and `cancelled` may
/// be called from any thread (Blender's main thread polls them from a modal
/// timer) while a worker thread runs the call. A job can be passed to one
/// call at a time; reusing it after cancellation keeps it cancelled.
#[pyclass(name = "Job", module = "limber_core", frozen)]
pub struct PyJob {
    pub inner: Arc<Job>,
}

#[pymethods]
impl PyJob {
    #[new]
    fn new() -> Self {
        Self {
            inner: Arc::new(Job::new()),
        }
    }

    /// Asks the running call to stop at its next checkpoint; it then raises
    /// `limber_core.Cancelled`.
    fn cancel(&self) {
        self.inner.cancel();
    }

    /// True once `cancel()` was called.
    #[getter]
    fn cancelled(&self) -> bool {
        self.inner.is_cancelled()
    }

    /// `(stage, fraction)`: the current stage's name and the fraction of it
    /// done, in [0, 1].
    fn progress(&self) -> (String, f32) {
        self.inner.progress()
    }

    /// Warnings recorded so far, oldest first.
    fn warnings(&self) -> Vec<String> {
        self.inner.warnings()
    }

    fn __repr__(&self) -> String {
        let (stage, fraction) = self.inner.progress();
        format!(
            "limber_core.Job(stage={stage:?}, fraction={fraction:.3}, cancelled={})",
            self.inner.is_cancelled()
        )
    }
}
