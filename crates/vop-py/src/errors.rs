//! `VopError` and the one place every library error becomes it, with the CLI's message and exit
//! code.

use pyo3::exceptions::PyException;
use pyo3::prelude::*;

// Named by its full module path so that pickle (Ray, multiprocessing) finds it again: a worker's
// error arrives on the driver as this very class.
pyo3::create_exception!(
    vop._native,
    VopError,
    PyException,
    "A vop command failed: `args[0]` is the one-line message the CLI prints, `code` its exit code (1 input, 2 failure)."
);

pub(crate) fn vop_error(py: Python<'_>, code: u8, message: String) -> PyErr {
    let e = VopError::new_err(message);
    let _ = e.value(py).setattr("code", code);
    e
}

pub(crate) fn score_error(py: Python<'_>, e: &vop_score::ScoreError) -> PyErr {
    vop_error(py, vop_pipeline::error::code_of(e.kind()), e.to_string())
}

pub(crate) fn pipeline_error(py: Python<'_>, e: &vop_pipeline::PipelineError) -> PyErr {
    vop_error(py, e.code(), e.message())
}
