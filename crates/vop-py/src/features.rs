//! Features another tool extracted (hloc's files) verified by vop's builder.

use crate::convert;
use crate::errors::{pipeline_error, vop_error};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;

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

/// `vop graph` on a candidates file with features another tool extracted (hloc's local-feature
/// file, one entry of `features` per name of the candidates file, in its order) instead of vop's
/// own verifier. `request` is the graph request's dict (`candidates`, `images`, `out`, settings).
/// Returns every output edge as (a, b, inlier matches [M, 2] into the given keypoints).
#[pyfunction]
#[pyo3(signature = (request, features, seed=0, threads=0))]
pub(crate) fn graph_from_features<'py>(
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
