//! `vop._native`: the Python extension of the `vop-sfm` package. Thin on purpose: the pipeline
//! commands run through the same [`vop_cli::run_args`] as the `vop` binary (same flags, defaults
//! and outputs), and the array functions convert between numpy and `vop-score`'s types. The
//! Python-facing API (`vop.pairs`, `vop.retrieve`, …) lives in `python/vop/__init__.py`.

use numpy::{PyArray1, PyArray3, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use std::path::PathBuf;
use vop_score::candidates::CandidateList;
use vop_score::index::Index;
use vop_score::retrieve::{retrieve, RetrieveOptions};

pyo3::create_exception!(
    _native,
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
    let code = match e.kind() {
        vop_io::ErrorKind::Usage | vop_io::ErrorKind::Input => 1,
        _ => 2,
    };
    vop_error(py, code, e.to_string())
}

/// Runs one `vop` command line (without the program name) with the GIL released. Returns the
/// text of `--help`/`--version`, else `None`; raises `VopError` with the CLI's message and code.
#[pyfunction]
fn run(py: Python<'_>, args: Vec<String>) -> PyResult<Option<String>> {
    let command_line: Vec<String> = std::iter::once("vop".to_string()).chain(args).collect();
    match py.detach(|| vop_cli::run_args(command_line)) {
        Ok(vop_cli::Outcome::Done) => Ok(None),
        Ok(vop_cli::Outcome::Printed(t)) => Ok(Some(t)),
        Err(f) => Err(vop_error(py, f.code, f.message)),
    }
}

/// Type of the arrays a candidate list comes back as: names, query, db, score, rank.
type CandidateArrays<'py> = (
    Vec<String>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<i64>>,
    String,
);

fn candidate_arrays<'py>(py: Python<'py>, c: &CandidateList) -> CandidateArrays<'py> {
    let col = |f: &dyn Fn(&vop_score::candidates::Candidate) -> usize| {
        PyArray1::from_vec(
            py,
            c.pairs
                .iter()
                .map(|p| i64::try_from(f(p)).unwrap_or(i64::MAX))
                .collect(),
        )
    };
    (
        c.names.clone(),
        col(&|p| p.query),
        col(&|p| p.db),
        PyArray1::from_vec(py, c.pairs.iter().map(|p| p.score).collect()),
        col(&|p| p.rank),
        c.settings.to_string(),
    )
}

/// Reads a candidates file: (names, query, db, score, rank, settings JSON).
#[pyfunction]
fn read_candidates(py: Python<'_>, path: PathBuf) -> PyResult<CandidateArrays<'_>> {
    let c = py
        .detach(|| CandidateList::read(&path))
        .map_err(|e| score_error(py, &e))?;
    Ok(candidate_arrays(py, &c))
}

/// Reads an index file: (names, patches float32 [N, 256, D], global float32 [N, G], embedder JSON).
#[pyfunction]
#[allow(clippy::type_complexity)]
fn read_index(
    py: Python<'_>,
    path: PathBuf,
) -> PyResult<(
    Vec<String>,
    Bound<'_, PyArray3<f32>>,
    Bound<'_, numpy::PyArray2<f32>>,
    String,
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
    let embedder = serde_json::to_string(index.embedder()).unwrap_or_default();
    Ok((names, patches, global, embedder))
}

/// Ranks candidate pairs from embeddings given as arrays (patches [N, 256, D], global [N, G],
/// float32), with the retrieval settings of `options` (a JSON object of `vop retrieve`'s
/// settings by their library names; missing ones take the CLI's defaults).
#[pyfunction]
fn retrieve_arrays<'py>(
    py: Python<'py>,
    names: Vec<String>,
    patches: PyReadonlyArray3<'py, f32>,
    global: PyReadonlyArray2<'py, f32>,
    options: &str,
) -> PyResult<CandidateArrays<'py>> {
    let shape_p = patches.as_array().shape().to_vec();
    let shape_g = global.as_array().shape().to_vec();
    let pv = patches.as_array().iter().copied().collect::<Vec<f32>>();
    let gv = global.as_array().iter().copied().collect::<Vec<f32>>();
    let opts = retrieve_options(options).map_err(|m| vop_error(py, 1, m))?;
    let result = py.detach(move || {
        let mut h = blake3::Hasher::new();
        for n in &names {
            h.update(n.as_bytes());
            h.update(b"\n");
        }
        for x in pv.iter().chain(&gv) {
            h.update(&x.to_le_bytes());
        }
        let hash = h.finalize().to_hex().to_string();
        let imp = vop_score::import::embeddings_from_arrays(
            std::path::Path::new("<arrays>"),
            names,
            (pv, &shape_p),
            (gv, &shape_g),
            hash,
        )?;
        let index = vop_score::import::index_without_images(imp, "<arrays>")?;
        let cfg = opts.resolve(&index)?;
        retrieve(&index, &cfg, None, &|| ()).map(|r| r.candidates)
    });
    let c = result.map_err(|e| score_error(py, &e))?;
    Ok(candidate_arrays(py, &c))
}

fn parse<T: serde::de::DeserializeOwned>(v: &serde_json::Value, what: &str) -> Result<T, String> {
    serde_json::from_value(v.clone()).map_err(|_| what.to_string())
}

/// `RetrieveOptions` from a JSON object of field names (absent = the default).
fn retrieve_options(json: &str) -> Result<RetrieveOptions, String> {
    let v: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(json).map_err(|e| format!("retrieval options: {e}"))?;
    let mut o = RetrieveOptions::default();
    for (k, val) in v {
        let bad = |what: &str| format!("retrieval option {k}: expected {what}, got {val}");
        match k.as_str() {
            "top_k" => o.top_k = parse(&val, "an integer").map_err(|w| bad(&w))?,
            "prefilter" => {
                o.prefilter = match &val {
                    serde_json::Value::String(s) => s.parse()?,
                    serde_json::Value::Number(_) => vop_score::retrieve::Prefilter::Size(
                        parse(&val, "an integer").map_err(|w| bad(&w))?,
                    ),
                    _ => return Err(bad("a number or \"auto\"")),
                }
            }
            "mode" => o.mode = parse(&val, "a voting mode").map_err(|w| bad(&w))?,
            "tfidf" => o.tfidf = parse(&val, "auto, on, off or map").map_err(|w| bad(&w))?,
            "epsilon" => o.epsilon = parse(&val, "a number").map_err(|w| bad(&w))?,
            "radius" => o.radius = parse(&val, "a number").map_err(|w| bad(&w))?,
            "epsilon_quantile" => {
                o.epsilon_quantile = parse(&val, "a number").map_err(|w| bad(&w))?;
            }
            "epsilon_estimate" => {
                o.epsilon_estimate = parse(&val, "an estimate name").map_err(|w| bad(&w))?;
            }
            "seed" => o.seed = parse(&val, "an integer").map_err(|w| bad(&w))?,
            "search" => o.search = parse(&val, "brute or kdtree").map_err(|w| bad(&w))?,
            "method" => o.method = parse(&val, "a method name").map_err(|w| bad(&w))?,
            _ => return Err(format!("unknown retrieval option {k}")),
        }
    }
    Ok(o)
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

/// The extension module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("VopError", m.py().get_type::<VopError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(run, m)?)?;
    m.add_function(wrap_pyfunction!(read_candidates, m)?)?;
    m.add_function(wrap_pyfunction!(read_index, m)?)?;
    m.add_function(wrap_pyfunction!(retrieve_arrays, m)?)?;
    m.add_function(wrap_pyfunction!(write_pairs, m)?)?;
    Ok(())
}
