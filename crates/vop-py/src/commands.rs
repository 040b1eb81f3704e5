//! The pipeline's commands: `run` (any command, as the `vop` binary's sub-commands) and `Planner`
//! (a graph's verification rounds answered from outside), their outcomes returned as objects.

use crate::arrays::candidate_arrays;
use crate::bridge::{level_of, lock, PyProgress, ToLogger};
use crate::convert;
use crate::errors::{pipeline_error, vop_error};
use pyo3::prelude::*;
use pyo3::IntoPyObjectExt;
use std::sync::Mutex;

/// Runs the request `command` reads from `request` (a dict of its field names) on a worker
/// thread, the GIL released, while this thread watches for Ctrl-C (which stops the call at its next
/// check and raises `KeyboardInterrupt`). Progress goes to `progress` (a tqdm-like factory) and
/// messages and `tracing` events to `logger` (a `logging.Logger`), both per call. Returns the
/// command's outcome as [`outcome_to_py`] gives it; raises `VopError` with the CLI's message and
/// code.
#[pyfunction]
#[pyo3(signature = (command, request, seed=0, threads=0, quiet=true, logger=None, progress=None))]
#[allow(clippy::too_many_arguments)] // the keyword arguments of every Python-facing command
pub(crate) fn run<'py>(
    py: Python<'py>,
    command: &str,
    request: &Bound<'py, PyAny>,
    seed: u64,
    threads: usize,
    quiet: bool,
    logger: Option<Py<PyAny>>,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let value =
        convert::to_value(request).map_err(|e| vop_error(py, 1, format!("{command}: {e}")))?;
    let command = vop_pipeline::Command::from_keywords(command, &value)
        .map_err(|e| vop_error(py, 1, e.to_string()))?;
    let logger = match logger {
        Some(l) => l,
        None => py
            .import("logging")?
            .call_method1("getLogger", ("vop",))?
            .unbind(),
    };
    let level = level_of(py, &logger);
    let sink = ToLogger::new(logger.clone_ref(py));
    let bridge = PyProgress::new(quiet, logger, progress);
    let mut interrupt = None;
    let result = std::thread::scope(|s| {
        let work = s.spawn(|| {
            vop_pipeline::with_threads(threads, || {
                let subscriber = tracing_subscriber::fmt()
                    .with_max_level(level)
                    .with_writer(sink.clone())
                    .with_target(false)
                    .without_time()
                    .with_level(false)
                    .with_ansi(false)
                    .finish();
                tracing::subscriber::with_default(subscriber, || {
                    command.run(vop_pipeline::Run {
                        seed,
                        progress: &bridge,
                    })
                })
            })
        });
        while !work.is_finished() {
            py.detach(|| std::thread::sleep(std::time::Duration::from_millis(50)));
            if interrupt.is_none() {
                if let Err(e) = py.check_signals() {
                    bridge.cancel();
                    interrupt = Some(e);
                }
            }
        }
        py.detach(|| work.join())
    });
    bridge.close_bar(py);
    if let Some(e) = interrupt {
        return Err(e);
    }
    match result {
        Ok(r) => outcome_to_py(py, &r.map_err(|e| pipeline_error(py, &e))?),
        Err(_) => Err(vop_error(
            py,
            2,
            "vop: the call panicked (a bug: please report it)".to_string(),
        )),
    }
}

/// A `graph` request with `verified` that stays between rounds (`vop_pipeline::Planner`): the
/// builder runs once in a thread of its own and each `step` reads only the verified files it has
/// not read, so a round costs the builder's work in it, not a replay of every record.
#[pyclass(module = "vop._native", name = "Planner")]
pub(crate) struct PyPlanner {
    inner: Mutex<vop_pipeline::Planner>,
}

#[pymethods]
impl PyPlanner {
    /// Starts the builder on a `graph` request (a dict of its field names, with `verified`); nothing is read from the verified folders before the first step.
    #[new]
    #[pyo3(signature = (request, seed=0))]
    fn new(py: Python<'_>, request: &Bound<'_, PyAny>, seed: u64) -> PyResult<Self> {
        let value = convert::to_value(request)
            .map_err(|e| vop_error(py, 1, format!("vop.Planner: {e}")))?;
        let req: vop_pipeline::GraphRequest =
            vop_pipeline::requests::from_json("vop.Planner", &value)
                .map_err(|e| vop_error(py, 1, e.to_string()))?;
        let inner = vop_pipeline::Planner::start(&req, seed).map_err(|e| pipeline_error(py, &e))?;
        Ok(PyPlanner {
            inner: Mutex::new(inner),
        })
    }

    /// Reads the new verified files and lets the builder go on, the GIL released: returns the
    /// number of pairs written to `plan` for the next round, or, once every output is written,
    /// the finished graph's dict (`run`'s: its report and scene labels).
    fn step<'py>(&self, py: Python<'py>, plan: &str) -> PyResult<Bound<'py, PyAny>> {
        let plan = std::path::PathBuf::from(plan);
        let r = py.detach(|| lock(&self.inner).step(&plan));
        graph_to_py(py, &r.map_err(|e| pipeline_error(py, &e))?)
    }

    /// Verified pairs read so far.
    fn records(&self) -> usize {
        lock(&self.inner).records()
    }
}

/// What `run` returns of a command's outcome: for `graph` and `pairs`, the pairs still to verify
/// (an int) when the run stops at a round that needs more, else [`built_to_py`]'s dict; for
/// `retrieve`, the candidates' arrays (`read_candidates`'); `None` for the other commands.
pub(crate) fn outcome_to_py<'py>(
    py: Python<'py>,
    o: &vop_pipeline::Outcome,
) -> PyResult<Bound<'py, PyAny>> {
    if let vop_pipeline::Outcome::Features(f) = o {
        for s in &f.skipped {
            eprintln!("vop: skipped {s}");
        }
    }
    if let vop_pipeline::Outcome::Retrieve(r) = o {
        return candidate_arrays(py, &r.candidates)?.into_bound_py_any(py);
    }
    match o.graph() {
        Some(g) => graph_to_py(py, g),
        None => Ok(py.None().into_bound(py)),
    }
}

/// A graph-building outcome: the pairs still to verify (an int) when it stopped at a round that
/// needs more, else [`built_to_py`]'s dict.
fn graph_to_py<'py>(
    py: Python<'py>,
    g: &vop_pipeline::GraphOutcome,
) -> PyResult<Bound<'py, PyAny>> {
    match g {
        vop_pipeline::GraphOutcome::Planned { pending, .. } => pending.into_bound_py_any(py),
        vop_pipeline::GraphOutcome::Built(b) => built_to_py(py, b),
    }
}

/// A finished graph as `{"report": the report as the file has it, "scenes": {name: "scene_K" or
/// None}}`.
pub(crate) fn built_to_py<'py>(
    py: Python<'py>,
    b: &vop_pipeline::graph::Built,
) -> PyResult<Bound<'py, PyAny>> {
    let report =
        convert::file_value(&b.report).map_err(|e| vop_error(py, 2, format!("the report: {e}")))?;
    let scenes = pyo3::types::PyDict::new(py);
    for (name, label) in &b.scenes {
        scenes.set_item(name, label.map(vop_export::scenes::label_name))?;
    }
    let out = pyo3::types::PyDict::new(py);
    out.set_item("report", convert::to_py(py, &report)?)?;
    out.set_item("scenes", scenes)?;
    Ok(out.into_any())
}
