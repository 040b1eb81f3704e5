//! `vop._native`: the Python extension of the `vop-sfm` package. Thin on purpose: each command
//! deserialises its keyword arguments into the same `vop_pipeline` request the `vop` binary
//! builds from its flags (same defaults, same outputs) and runs it; the array functions convert
//! between numpy and `vop-score`'s types. The Python-facing API (`vop.pairs`, `vop.retrieve`, …)
//! lives in `python/vop/__init__.py`.

mod convert;

use numpy::{
    PyArray1, PyArray3, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3,
};
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::IntoPyObjectExt;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use vop_score::candidates::CandidateList;
use vop_score::index::Index;
use vop_score::retrieve::retrieve;

// Named by its full module path so that pickle (Ray, multiprocessing) finds it again: a worker's
// error arrives on the driver as this very class.
pyo3::create_exception!(
    vop._native,
    VopError,
    PyException,
    "A vop command failed: `args[0]` is the one-line message the CLI prints, `code` its exit code (1 input, 2 failure)."
);

fn vop_error(py: Python<'_>, code: u8, message: String) -> PyErr {
    let e = VopError::new_err(message);
    let _ = e.value(py).setattr("code", code);
    e
}

fn score_error(py: Python<'_>, e: &vop_score::ScoreError) -> PyErr {
    vop_error(py, vop_pipeline::error::code_of(e.kind()), e.to_string())
}

/// Progress of a call from Python. Skipped files and notes go to the call's `logging` logger
/// (warning, info; `quiet=False` prints them too), stages to its `progress` factory (tqdm's
/// signature: `progress(total=, desc=)` returning an object with `update(n)` and `close()`), and
/// `cancel` (set by Ctrl-C on the calling thread) stops the call at the next check.
struct PyProgress {
    quiet: bool,
    logger: Py<PyAny>,
    factory: Option<Py<PyAny>>,
    bar: Mutex<Option<Py<PyAny>>>,
    cancel: AtomicBool,
}

impl PyProgress {
    fn log(&self, level: &str, message: &str) {
        Python::attach(|py| {
            // A logger that raises must not take the call down: the message is also on stderr
            // unless quiet.
            let _ = self.logger.call_method1(py, level, (message,));
        });
    }

    fn close_bar(&self, py: Python<'_>) {
        if let Some(bar) = lock(&self.bar).take() {
            let _ = bar.call_method0(py, "close");
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl vop_io::Progress for PyProgress {
    fn begin(&self, stage: &'static str, len: usize) {
        let Some(factory) = &self.factory else {
            return;
        };
        Python::attach(|py| {
            self.close_bar(py);
            let kwargs = pyo3::types::PyDict::new(py);
            let _ = kwargs.set_item("total", len);
            let _ = kwargs.set_item("desc", stage);
            if let Ok(bar) = factory.call(py, (), Some(&kwargs)) {
                *lock(&self.bar) = Some(bar);
            }
        });
    }
    fn advance(&self, n: usize) {
        if self.factory.is_none() {
            return;
        }
        Python::attach(|py| {
            if let Some(bar) = lock(&self.bar).as_ref() {
                let _ = bar.call_method1(py, "update", (n,));
            }
        });
    }
    fn end(&self) {
        if self.factory.is_some() {
            Python::attach(|py| self.close_bar(py));
        }
    }
    fn note(&self, message: &str) {
        if !self.quiet {
            eprintln!("vop: {message}");
        }
        self.log("info", message);
    }
    fn skipped(&self, file: &vop_io::Skipped) {
        if !self.quiet {
            eprintln!("vop: skipped {}", file.line());
        }
        self.log("warning", &format!("skipped {}", file.line()));
    }
    fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }
}

/// A `tracing` writer that hands each formatted event to the call's logger at its level.
#[derive(Clone)]
struct ToLogger {
    logger: Arc<Py<PyAny>>,
}

/// One event's text, sent on drop.
struct EventLine {
    logger: Arc<Py<PyAny>>,
    level: &'static str,
    text: Vec<u8>,
}

impl std::io::Write for EventLine {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.text.extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for EventLine {
    fn drop(&mut self) {
        let line = String::from_utf8_lossy(&self.text).trim_end().to_string();
        if line.is_empty() {
            return;
        }
        Python::attach(|py| {
            let _ = self.logger.call_method1(py, self.level, (line,));
        });
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for ToLogger {
    type Writer = EventLine;
    fn make_writer(&'a self) -> EventLine {
        EventLine {
            logger: self.logger.clone(),
            level: "info",
            text: Vec::new(),
        }
    }
    fn make_writer_for(&'a self, meta: &tracing::Metadata<'_>) -> EventLine {
        let level = match *meta.level() {
            tracing::Level::ERROR => "error",
            tracing::Level::WARN => "warning",
            tracing::Level::INFO => "info",
            _ => "debug",
        };
        EventLine {
            logger: self.logger.clone(),
            level,
            text: Vec::new(),
        }
    }
}

/// The `tracing` level matching the logger's effective `logging` level.
fn level_of(py: Python<'_>, logger: &Py<PyAny>) -> tracing::level_filters::LevelFilter {
    use tracing::level_filters::LevelFilter;
    let level: i64 = logger
        .call_method0(py, "getEffectiveLevel")
        .and_then(|l| l.extract(py))
        .unwrap_or(30);
    match level {
        l if l <= 5 => LevelFilter::TRACE,
        l if l <= 10 => LevelFilter::DEBUG,
        l if l <= 20 => LevelFilter::INFO,
        l if l <= 30 => LevelFilter::WARN,
        _ => LevelFilter::ERROR,
    }
}

fn pipeline_error(py: Python<'_>, e: &vop_pipeline::PipelineError) -> PyErr {
    vop_error(py, e.code(), e.message())
}

/// Runs the request `command` reads from `request` (a dict of its field names) on a worker
/// thread, the GIL released, while this thread watches for Ctrl-C (which stops the call at its next
/// check and raises `KeyboardInterrupt`). Progress goes to `progress` (a tqdm-like factory) and
/// messages and `tracing` events to `logger` (a `logging.Logger`), both per call. Returns the
/// command's outcome as [`outcome_to_py`] gives it; raises `VopError` with the CLI's message and
/// code.
#[pyfunction]
#[pyo3(signature = (command, request, seed=0, threads=0, quiet=true, logger=None, progress=None))]
#[allow(clippy::too_many_arguments)] // the keyword arguments of every Python-facing command
fn run<'py>(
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
    let sink = ToLogger {
        logger: Arc::new(logger.clone_ref(py)),
    };
    let bridge = PyProgress {
        quiet,
        logger,
        factory: progress,
        bar: Mutex::new(None),
        cancel: AtomicBool::new(false),
    };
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
                    bridge.cancel.store(true, Ordering::Relaxed);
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
struct PyPlanner {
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
        match r {
            Ok(vop_pipeline::GraphOutcome::Planned { pending, .. }) => {
                pending.into_bound_py_any(py)
            }
            Ok(vop_pipeline::GraphOutcome::Built(b)) => built_to_py(py, &b),
            Err(e) => Err(pipeline_error(py, &e)),
        }
    }

    /// Verified pairs read so far.
    fn records(&self) -> usize {
        lock(&self.inner).records()
    }
}

/// What `run` returns of a command's outcome: for `graph` and `pairs`, the pairs still to verify
/// (an int) when the run stops at a round that needs more, else [`built_to_py`]'s dict; for
/// `retrieve`, the candidates' arrays (`read_candidates`'); `None` for the other commands.
fn outcome_to_py<'py>(py: Python<'py>, o: &vop_pipeline::Outcome) -> PyResult<Bound<'py, PyAny>> {
    if let vop_pipeline::Outcome::Features(f) = o {
        for s in &f.skipped {
            eprintln!("vop: skipped {s}");
        }
    }
    if let vop_pipeline::Outcome::Retrieve(r) = o {
        return candidate_arrays(py, &r.candidates)?.into_bound_py_any(py);
    }
    match o.graph() {
        Some(vop_pipeline::GraphOutcome::Planned { pending, .. }) => pending.into_bound_py_any(py),
        Some(vop_pipeline::GraphOutcome::Built(b)) => built_to_py(py, b),
        None => Ok(py.None().into_bound(py)),
    }
}

/// A finished graph as `{"report": the report as the file has it, "scenes": {name: "scene_K" or
/// None}}`.
fn built_to_py<'py>(
    py: Python<'py>,
    b: &vop_pipeline::graph::Built,
) -> PyResult<Bound<'py, PyAny>> {
    let report =
        convert::file_value(&b.report).map_err(|e| vop_error(py, 2, format!("the report: {e}")))?;
    let scenes = pyo3::types::PyDict::new(py);
    for (name, label) in &b.scenes {
        scenes.set_item(name, label.map(|k| format!("scene_{k}")))?;
    }
    let out = pyo3::types::PyDict::new(py);
    out.set_item("report", convert::to_py(py, &report)?)?;
    out.set_item("scenes", scenes)?;
    Ok(out.into_any())
}

/// Type of the arrays a candidate list comes back as: names, query, db, score, rank, and the
/// settings they were ranked with (a dict, or None).
type CandidateArrays<'py> = (
    Vec<String>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyAny>,
);

fn candidate_arrays<'py>(py: Python<'py>, c: &CandidateList) -> PyResult<CandidateArrays<'py>> {
    let col = |f: &dyn Fn(&vop_score::candidates::Candidate) -> usize| {
        PyArray1::from_vec(
            py,
            c.pairs
                .iter()
                .map(|p| i64::try_from(f(p)).unwrap_or(i64::MAX))
                .collect(),
        )
    };
    let settings = match &c.settings {
        Some(s) => {
            let v = convert::file_value(s)
                .map_err(|e| vop_error(py, 2, format!("candidate settings: {e}")))?;
            convert::to_py(py, &v)?
        }
        None => py.None().into_bound(py),
    };
    Ok((
        c.names.clone(),
        col(&|p| p.query),
        col(&|p| p.db),
        PyArray1::from_vec(py, c.pairs.iter().map(|p| p.score).collect()),
        col(&|p| p.rank),
        settings,
    ))
}

/// Reads a candidates file: (names, query, db, score, rank, settings dict or None).
#[pyfunction]
fn read_candidates(py: Python<'_>, path: PathBuf) -> PyResult<CandidateArrays<'_>> {
    let c = py
        .detach(|| CandidateList::read(&path))
        .map_err(|e| score_error(py, &e))?;
    candidate_arrays(py, &c)
}

/// Reads an index file: (names, patches float32 [N, 256, D], global float32 [N, G], the
/// embedder's record as a dict).
#[pyfunction]
#[allow(clippy::type_complexity)]
fn read_index(
    py: Python<'_>,
    path: PathBuf,
) -> PyResult<(
    Vec<String>,
    Bound<'_, PyArray3<f32>>,
    Bound<'_, numpy::PyArray2<f32>>,
    Bound<'_, PyAny>,
)> {
    let index = py
        .detach(|| Index::open(&path))
        .map_err(|e| score_error(py, &e))?;
    let (n, d, g) = (index.len(), index.dim(), index.embedder().global_dim);
    let mut patches = vec![0f32; n * vop_score::PATCHES * d];
    for (i, chunk) in patches.chunks_mut(vop_score::PATCHES * d).enumerate() {
        index.raw_patches_into(i, chunk);
    }
    let global: Vec<f32> = (0..n).flat_map(|i| index.global(i).to_vec()).collect();
    let names = index.images().iter().map(|i| i.name.clone()).collect();
    let patches = PyArray1::from_vec(py, patches).reshape([n, vop_score::PATCHES, d])?;
    let global = PyArray1::from_vec(py, global).reshape([n, g])?;
    let embedder = convert::file_value(index.embedder())
        .map_err(|e| vop_error(py, 2, format!("the index's embedder: {e}")))?;
    Ok((names, patches, global, convert::to_py(py, &embedder)?))
}

/// Ranks candidate pairs from embeddings given as arrays (patches [N, 256, D], global [N, G],
/// float32), with the retrieval settings of `options` (a dict of `vop retrieve`'s settings by
/// their flag names; missing ones take the CLI's defaults) and `seed`.
#[pyfunction]
fn retrieve_arrays<'py>(
    py: Python<'py>,
    names: Vec<String>,
    patches: PyReadonlyArray3<'py, f32>,
    global: PyReadonlyArray2<'py, f32>,
    options: &Bound<'py, PyAny>,
    seed: u64,
    threads: usize,
) -> PyResult<CandidateArrays<'py>> {
    let shape_p = patches.as_array().shape().to_vec();
    let shape_g = global.as_array().shape().to_vec();
    let pv = patches.as_array().iter().copied().collect::<Vec<f32>>();
    let gv = global.as_array().iter().copied().collect::<Vec<f32>>();
    let value = convert::to_value(options)
        .map_err(|e| vop_error(py, 1, format!("vop.pairs_from_overlap: {e}")))?;
    let settings: vop_pipeline::settings::RetrieveSettings =
        vop_pipeline::requests::from_json("vop.pairs_from_overlap", &value)
            .map_err(|e| vop_error(py, 1, e.to_string()))?;
    let opts = vop_pipeline::presets::retrieve_options(&settings, seed);
    let result = py.detach(move || {
        let hash = vop_score::import::arrays_hash(&names, &pv, &gv);
        let ranked = || -> Result<CandidateList, vop_score::ScoreError> {
            let imp = vop_score::import::embeddings_from_arrays(
                std::path::Path::new("<arrays>"),
                &names,
                (&pv, &shape_p),
                (&gv, &shape_g),
                hash,
            )?;
            let index = vop_score::import::index_without_images(imp, "<arrays>")?;
            let cfg = opts.resolve(&index)?;
            retrieve(&index, &cfg, None, &|| ()).map(|r| r.candidates)
        };
        vop_pipeline::with_threads(threads, || {
            ranked().map_err(vop_pipeline::PipelineError::from)
        })
    });
    let c = result.map_err(|e| pipeline_error(py, &e))?;
    candidate_arrays(py, &c)
}

/// Writes pairs (positions into `names`) as a pairs file, atomically: `format` is "hloc" (one
/// line per direction) or "colmap" (one per unordered pair).
#[pyfunction]
fn write_pairs(
    py: Python<'_>,
    path: PathBuf,
    names: Vec<String>,
    pairs: Vec<(usize, usize)>,
    format: &str,
) -> PyResult<usize> {
    let format: vop_score::pairs_file::PairFormat =
        serde_json::from_value(serde_json::Value::String(format.into()))
            .map_err(|_| vop_error(py, 1, format!("pairs format {format:?}: hloc or colmap")))?;
    if let Some(&(a, b)) = pairs
        .iter()
        .find(|p| p.0 >= names.len() || p.1 >= names.len())
    {
        return Err(vop_error(
            py,
            1,
            format!("pair ({a}, {b}) is outside the {} names", names.len()),
        ));
    }
    py.detach(|| vop_score::pairs_file::write(&path, &names, &pairs, format))
        .map_err(|e| score_error(py, &e))
}

/// Keypoints (N × 2, hloc's pixel convention: the centre of the top-left pixel is (0, 0)),
/// descriptors (D × N, hloc's layout), scores (N) and the image size (width, height) of one image.
type LocalFeatures<'py> = (
    PyReadonlyArray2<'py, f32>,
    PyReadonlyArray2<'py, f32>,
    Option<PyReadonlyArray1<'py, f32>>,
    (u32, u32),
);

/// One image's features as vop's (`vop_features::hloc` holds the conventions).
fn features_of(
    i: usize,
    (kp, desc, scores, size): &LocalFeatures<'_>,
) -> Result<vop_features::Features, vop_features::hloc::HlocError> {
    let shape = |a: &[usize]| [a[0], a[1]];
    let keypoints: Vec<f32> = kp.as_array().iter().copied().collect();
    let descriptors: Vec<f32> = desc.as_array().iter().copied().collect();
    let scores: Option<Vec<f32>> = scores.as_ref().map(|s| s.as_array().to_vec());
    vop_features::hloc::HlocFeatures {
        keypoints: &keypoints,
        kp_shape: shape(kp.as_array().shape()),
        descriptors: &descriptors,
        desc_shape: shape(desc.as_array().shape()),
        scores: scores.as_deref(),
        size: *size,
    }
    .to_features(i)
}

/// An output edge: (a, b, its inlier matches M × 2 into the keypoints of a and of b).
type EdgeMatches<'py> = (usize, usize, Bound<'py, numpy::PyArray2<u32>>);

/// `vop graph` on a candidates file with features another tool extracted (hloc's local-feature
/// file, one entry of `features` per name of the candidates file, in its order) instead of vop's
/// own verifier. `request` is the graph request's dict (`candidates`, `images`, `out`, settings).
/// Returns every output edge as (a, b, inlier matches [M, 2] into the given keypoints).
#[pyfunction]
#[pyo3(signature = (request, features, seed=0, threads=0))]
fn graph_from_features<'py>(
    py: Python<'py>,
    request: &Bound<'py, PyAny>,
    features: Vec<LocalFeatures<'py>>,
    seed: u64,
    threads: usize,
) -> PyResult<Vec<EdgeMatches<'py>>> {
    let value = convert::to_value(request).map_err(|e| vop_error(py, 1, format!("graph: {e}")))?;
    let req: vop_pipeline::GraphRequest = vop_pipeline::requests::from_json("vop.graph", &value)
        .map_err(|e| vop_error(py, 1, e.to_string()))?;
    let feats = features
        .iter()
        .enumerate()
        .map(|(i, f)| features_of(i, f))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| vop_error(py, 1, e.to_string()))?;
    let outcome = py.detach(|| {
        vop_pipeline::with_threads(threads, || {
            let cfg = vop_pipeline::presets::verify_config(&req.graph.verify, None)?;
            let verifier = vop_graph::verify::ColmapVerifier::from_features(feats, cfg)?;
            let record = vop_graph::verify::VerifierRecord {
                kind: vop_graph::verify::VerifierKind::Colmap,
                config: cfg,
            };
            vop_pipeline::graph::graph_with_verifier(
                &req,
                Box::new(verifier),
                record,
                vop_pipeline::Run {
                    seed,
                    progress: &vop_io::NoProgress,
                },
            )
        })
    });
    let built = match outcome.map_err(|e| pipeline_error(py, &e))? {
        vop_pipeline::GraphOutcome::Built(b) => b,
        vop_pipeline::GraphOutcome::Planned { .. } => {
            return Err(vop_error(py, 2, "the graph stopped at a plan".into()))
        }
    };
    let mut edges = Vec::new();
    for e in built.build.edges() {
        let v = built
            .build
            .verifications
            .verified(&(e.a, e.b))
            .map_err(|e| pipeline_error(py, &vop_pipeline::PipelineError::from(e)))?;
        if let Some(v) = v {
            let flat: Vec<u32> = v.inlier_matches.iter().flatten().copied().collect();
            let m = PyArray1::from_vec(py, flat).reshape([v.inlier_matches.len(), 2])?;
            edges.push((e.a, e.b, m));
        }
    }
    Ok(edges)
}

/// Writes candidates (positions into `names`, scores, ranks, grouped by query) as a candidates
/// file, atomically, with the settings they were ranked with (a dict; None or empty: none
/// recorded).
#[pyfunction]
#[allow(clippy::too_many_arguments)] // the columns of a candidate list
fn write_candidates(
    py: Python<'_>,
    path: PathBuf,
    names: Vec<String>,
    query: Vec<usize>,
    db: Vec<usize>,
    score: Vec<f32>,
    rank: Vec<usize>,
    settings: &Bound<'_, PyAny>,
) -> PyResult<usize> {
    let n = names.len();
    if [db.len(), score.len(), rank.len()]
        .iter()
        .any(|&l| l != query.len())
    {
        return Err(vop_error(
            py,
            1,
            "query, db, score and rank differ in length".into(),
        ));
    }
    if query.iter().chain(&db).any(|&i| i >= n) {
        return Err(vop_error(
            py,
            1,
            format!("a candidate is outside the {n} names"),
        ));
    }
    let value = convert::to_value(settings)
        .map_err(|e| vop_error(py, 1, format!("candidate settings: {e}")))?;
    let settings = match value {
        serde_json::Value::Null => None,
        serde_json::Value::Object(ref o) if o.is_empty() => None,
        v => Some(
            serde_json::from_value(v)
                .map_err(|e| vop_error(py, 1, format!("candidate settings: {e}")))?,
        ),
    };
    let list = CandidateList {
        names,
        pairs: (0..query.len())
            .map(|i| vop_score::candidates::Candidate {
                query: query[i],
                db: db[i],
                score: score[i],
                rank: rank[i],
            })
            .collect(),
        settings,
    };
    py.detach(|| list.write(&path))
        .map_err(|e| score_error(py, &e))?;
    Ok(list.pairs.len())
}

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
