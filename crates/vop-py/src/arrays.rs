//! Candidates, indexes and pairs as numpy arrays: read, ranked from arrays, written.

use crate::convert;
use crate::errors::{pipeline_error, score_error, vop_error};
use numpy::{PyArray1, PyArray3, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::prelude::*;
use std::path::PathBuf;
use vop_score::candidates::CandidateList;
use vop_score::index::Index;
use vop_score::retrieve::retrieve;

/// Type of the arrays a candidate list comes back as: names, query, db, score, rank, and the
/// settings they were ranked with (a dict, or None).
pub(crate) type CandidateArrays<'py> = (
    Vec<String>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyAny>,
);

pub(crate) fn candidate_arrays<'py>(
    py: Python<'py>,
    c: &CandidateList,
) -> PyResult<CandidateArrays<'py>> {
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
pub(crate) fn read_candidates(py: Python<'_>, path: PathBuf) -> PyResult<CandidateArrays<'_>> {
    let c = py
        .detach(|| CandidateList::read(&path))
        .map_err(|e| score_error(py, &e))?;
    candidate_arrays(py, &c)
}

/// Reads an index file: (names, patches float32 [N, 256, D], global float32 [N, G], the
/// embedder's record as a dict).
#[pyfunction]
#[allow(clippy::type_complexity)]
pub(crate) fn read_index(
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
pub(crate) fn retrieve_arrays<'py>(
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
pub(crate) fn write_pairs(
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

/// Writes candidates (positions into `names`, scores, ranks, grouped by query) as a candidates
/// file, atomically, with the settings they were ranked with (a dict; None or empty: none
/// recorded).
#[pyfunction]
#[allow(clippy::too_many_arguments)] // the columns of a candidate list
pub(crate) fn write_candidates(
    py: Python<'_>,
    path: PathBuf,
    names: Vec<String>,
    query: Vec<usize>,
    db: Vec<usize>,
    score: Vec<f32>,
    rank: Vec<usize>,
    settings: &Bound<'_, PyAny>,
) -> PyResult<usize> {
    let mut list = candidate_list(py, names, (query, db, score, rank))?;
    let value = convert::to_value(settings)
        .map_err(|e| vop_error(py, 1, format!("candidate settings: {e}")))?;
    list.settings = match value {
        serde_json::Value::Null => None,
        serde_json::Value::Object(ref o) if o.is_empty() => None,
        v => Some(
            serde_json::from_value(v)
                .map_err(|e| vop_error(py, 1, format!("candidate settings: {e}")))?,
        ),
    };
    py.detach(|| list.write(&path))
        .map_err(|e| score_error(py, &e))?;
    Ok(list.pairs.len())
}

/// The candidate list of the columns (positions into `names`, scores, ranks, grouped by query),
/// no settings recorded.
pub(crate) fn candidate_list(
    py: Python<'_>,
    names: Vec<String>,
    (query, db, score, rank): (Vec<usize>, Vec<usize>, Vec<f32>, Vec<usize>),
) -> PyResult<CandidateList> {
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
    Ok(CandidateList {
        names,
        pairs: (0..query.len())
            .map(|i| vop_score::candidates::Candidate {
                query: query[i],
                db: db[i],
                score: score[i],
                rank: rank[i],
            })
            .collect(),
        settings: None,
    })
}
