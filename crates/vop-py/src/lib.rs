//! `vop._native`: the Python extension of the `vop-sfm` package. Thin on purpose: each command
//! deserialises its keyword arguments into the same `vop_pipeline` request the `vop` binary
//! builds from its flags (same defaults, same outputs) and runs it; the array functions convert
//! between numpy and `vop-score`'s types. The Python-facing API (`vop.pairs`, `vop.retrieve`, …)
//! lives in `python/vop/api.py` (re-exported by `python/vop/__init__.py`).

mod arrays;
mod bridge;
mod commands;
mod convert;
mod errors;
mod features;

use arrays::{read_candidates, read_index, retrieve_arrays, write_candidates, write_pairs};
use commands::{run, PyPlanner};
use errors::VopError;
use features::graph_from_features;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;

/// The numbers the Python side shares with the Rust side, written once: the looser
/// registration a stalled or forward-moving scene is mapped with (the printed mapper start
/// carries the same) and the inliers at which a verified pair ties two photos (the builder's
/// recommended `min_inliers`).
fn add_shared_constants(m: &Bound<'_, PyModule>) -> PyResult<()> {
    use vop_pipeline::settings::{EmbedSettings, GraphSettings, RetrieveSettings};
    let r = vop_export::mapper::FORWARD_REGISTRATION;
    let relaxed = pyo3::types::PyDict::new(m.py());
    relaxed.set_item("abs_pose_min_num_inliers", r.abs_pose_min_num_inliers)?;
    relaxed.set_item("abs_pose_min_inlier_ratio", r.abs_pose_min_inlier_ratio)?;
    relaxed.set_item("filter_min_tri_angle", r.filter_min_tri_angle)?;
    relaxed.set_item("triangulation_min_angle", r.tri_min_angle)?;
    m.add("FORWARD_REGISTRATION", relaxed)?;
    m.add(
        "MIN_TIE_INLIERS",
        vop_graph::BuilderConfig::recommended(0).min_inliers,
    )?;
    // Every setting's default, from the `Default` impls the flags are checked against, so that a
    // Python signature that repeats one (`top_k=10`) is checked against it too (test_api.py).
    let defaults = pyo3::types::PyDict::new(m.py());
    let py = m.py();
    let as_py = |v: Result<serde_json::Value, serde_json::Error>| -> PyResult<Bound<'_, PyAny>> {
        convert::to_py(py, &v.map_err(|e| PyException::new_err(e.to_string()))?)
    };
    defaults.set_item(
        "embed",
        as_py(convert::file_value(&EmbedSettings::default()))?,
    )?;
    defaults.set_item(
        "retrieve",
        as_py(convert::file_value(&RetrieveSettings::default()))?,
    )?;
    defaults.set_item(
        "graph",
        as_py(convert::file_value(&GraphSettings::default()))?,
    )?;
    m.add("DEFAULTS", defaults)?;
    Ok(())
}

/// The extension module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("VopError", m.py().get_type::<VopError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    add_shared_constants(m)?;
    m.add_function(wrap_pyfunction!(run, m)?)?;
    m.add_class::<PyPlanner>()?;
    m.add_function(wrap_pyfunction!(read_candidates, m)?)?;
    m.add_function(wrap_pyfunction!(read_index, m)?)?;
    m.add_function(wrap_pyfunction!(retrieve_arrays, m)?)?;
    m.add_function(wrap_pyfunction!(write_pairs, m)?)?;
    m.add_function(wrap_pyfunction!(write_candidates, m)?)?;
    m.add_function(wrap_pyfunction!(graph_from_features, m)?)?;
    Ok(())
}
