//! Features another tool extracted (hloc's files) verified by vop's builder.

use crate::arrays::candidate_list;
use crate::convert;
use crate::errors::{pipeline_error, vop_error};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use std::path::PathBuf;

/// Keypoints (N × 2, hloc's pixel convention: the centre of the top-left pixel is (0, 0)),
/// descriptors (D × N, hloc's layout), scores (N) and the image size (width, height) of one image.
pub(crate) type LocalFeatures<'py> = (
    PyReadonlyArray2<'py, f32>,
    PyReadonlyArray2<'py, f32>,
    Option<PyReadonlyArray1<'py, f32>>,
    (u32, u32),
);

/// One image's features as vop's (`vop_features::hloc` holds the conventions).
pub(crate) fn features_of(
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
pub(crate) type EdgeMatches<'py> = (usize, usize, Bound<'py, numpy::PyArray2<u32>>);

/// `vop graph` on candidates given as arrays (`names` and the columns `query`, `db`, `score`,
/// `rank`) with features another tool extracted (hloc's local-feature file, one entry of
/// `features` per name, in its order) instead of vop's own verifier. `request` holds `images`,
/// `out` and the graph settings by their keyword names. Returns every output edge as (a, b,
/// inlier matches [M, 2] into the given keypoints).
#[pyfunction]
#[pyo3(signature = (request, names, columns, features, seed=0, threads=0))]
#[allow(clippy::type_complexity)] // the columns of a candidate list
pub(crate) fn graph_from_features<'py>(
    py: Python<'py>,
    request: &Bound<'py, PyAny>,
    names: Vec<String>,
    columns: (Vec<usize>, Vec<usize>, Vec<f32>, Vec<usize>),
    features: Vec<LocalFeatures<'py>>,
    seed: u64,
    threads: usize,
) -> PyResult<Vec<EdgeMatches<'py>>> {
    let what = "vop.pairs_from_overlap";
    let mut value =
        convert::to_value(request).map_err(|e| vop_error(py, 1, format!("{what}: {e}")))?;
    let mut path_of = |key: &str| -> PyResult<PathBuf> {
        match value.as_object_mut().and_then(|o| o.remove(key)) {
            Some(serde_json::Value::String(p)) => Ok(PathBuf::from(p)),
            _ => Err(vop_error(py, 1, format!("{what}: `{key}` must be a path"))),
        }
    };
    let (images, out) = (path_of("images")?, path_of("out")?);
    let settings: vop_pipeline::settings::GraphSettings =
        vop_pipeline::requests::from_json(what, &value)
            .map_err(|e| vop_error(py, 1, e.to_string()))?;
    let cands = candidate_list(py, names, columns)?;
    let feats = features
        .iter()
        .enumerate()
        .map(|(i, f)| features_of(i, f))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| vop_error(py, 1, e.to_string()))?;
    let outcome = py.detach(|| {
        vop_pipeline::with_threads(threads, || {
            let cfg = vop_pipeline::presets::verify_config(&settings.verify, None)?;
            let verifier = vop_graph::verify::ColmapVerifier::from_features(feats, cfg)?;
            let record = vop_graph::verify::VerifierRecord {
                kind: vop_graph::verify::VerifierKind::Colmap,
                config: cfg,
            };
            vop_pipeline::graph::graph_of(
                &cands,
                (&images, &out),
                &settings,
                (Box::new(verifier), record),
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
