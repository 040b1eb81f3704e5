//! The graph growth as a rerun recording (`--rerun`, `--rerun-spawn`, `--rerun-connect`).

use crate::error::Result;
use crate::settings::GraphSettings;
use std::path::PathBuf;
use vop_graph::builder::BuildResult;
use vop_graph::verify::Verifier;
use vop_score::candidates::CandidateList;
use vop_score::index::Index;

/// What a run hands to its rerun recording.
#[cfg_attr(not(feature = "rerun"), allow(dead_code))] // read only by the recording
pub(crate) struct RunView<'a> {
    pub cands: &'a CandidateList,
    pub paths: &'a [PathBuf],
    pub build: &'a BuildResult,
    pub verifier: &'a dyn Verifier,
    pub positions: Option<&'a [Option<[f64; 3]>]>,
    pub index: Option<&'a Index>,
}

/// Without the `rerun` feature a recording asked for is a usage error, given before any work
/// (a run that embedded and verified everything first would throw it all away).
pub(crate) fn check_available(a: &GraphSettings) -> Result<()> {
    if cfg!(not(feature = "rerun")) && a.records() {
        return Err(crate::error::usage(
            "this vop was built without the `rerun` feature",
        ));
    }
    Ok(())
}

/// Without the `rerun` feature there is nothing to record ([`check_available`] refused a run
/// that asked for a recording).
#[cfg(not(feature = "rerun"))]
pub(crate) fn record_growth(a: &GraphSettings, _: &RunView) -> Result<()> {
    check_available(a)
}

/// Records the run `v` to every sink `a` names (none: nothing to do).
#[cfg(feature = "rerun")]
pub(crate) fn record_growth(a: &GraphSettings, v: &RunView) -> Result<()> {
    use vop_export::rerun_log::{record, RecordingInputs, Sink};
    use vop_export::viewer::thumbnail;
    let mut sinks = Vec::new();
    if let Some(p) = &a.rerun {
        sinks.push(Sink::File(p.clone()));
    }
    if a.rerun_spawn {
        sinks.push(Sink::Spawn);
    }
    if let Some(u) = &a.rerun_connect {
        sinks.push(Sink::Connect(u.clone()));
    }
    if sinks.is_empty() {
        return Ok(());
    }
    let layout = v.index.map_or(vop_score::preprocess::Layout::Paper, |i| {
        i.embedder().layout
    });
    // The heat maps need the embeddings and the run's threshold and voting mode.
    let settings = v.cands.settings.as_ref();
    let votes = |q: usize, d: usize| {
        let (index, s) = (v.index?, settings?);
        Some(vop_score::retrieve::patch_votes(
            index,
            q,
            d,
            s.epsilon,
            s.config.mode,
        ))
    };
    let inputs = RecordingInputs {
        names: &v.cands.names,
        build: v.build,
        candidates: v.cands,
        thumbnail: &|i| thumbnail(&v.paths[i], layout),
        keypoints: &|i| v.verifier.keypoints(i),
        patch_votes: &votes,
        positions: v.positions,
        level: a.rerun_level,
        stop_at: a.rerun_stop_at,
    };
    for s in sinks {
        record(&s, &inputs)?;
    }
    Ok(())
}
