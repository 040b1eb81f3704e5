//! # vop-pipeline — vop's commands as library calls
//!
//! One typed request per command ([`requests`]) with the settings of each stage ([`settings`]),
//! the presets and the rules that tie the stages together ([`presets`]), and one function per
//! command that runs it on the libraries: images → embeddings (`vop-score`) → candidates →
//! verified graph (`vop-graph`) → exports (`vop-export`). The `vop` binary turns flags into these
//! requests; the Python package turns keyword arguments into them. Neither holds a rule of its
//! own, so the two agree by construction.
//!
//! A function reports progress through [`vop_io::Progress`] (bars in the CLI, a callback in
//! Python) and returns what it did as a typed outcome; printing is the caller's.

pub mod error;
pub mod graph;
pub mod index;
pub mod pairs;
pub mod planner;
pub mod presets;
mod recording;
pub mod requests;
pub mod retrieval;
pub mod settings;
pub mod verification;

pub use error::{PipelineError, Result};
pub use graph::{positions, GraphOutcome, PositionsOutcome};
pub use index::{index, merge, vocab, IndexOutcome, MergeOutcome};
pub use pairs::{pairs, PairsOutcome};
pub use planner::Planner;
pub use presets::{MapperPreset, MAPPER_PRESET};
pub use requests::{
    FeaturesRequest, GraphRequest, IndexRequest, MergeRequest, PairsRequest, PositionsRequest,
    RetrieveRequest, VerifyRequest, VocabRequest,
};
pub use retrieval::{retrieve, RetrieveOutcome};
pub use verification::{features, verify, FeaturesOutcome, VerifyOutcome};

use vop_io::Progress;

/// `vop graph`: candidates verified into a pose graph, its pairs and every output asked for
/// written (module [`graph`]); with `--each-round`, every verification round run from here by the
/// persistent planner ([`planner`]).
pub fn graph(req: &GraphRequest, run: Run) -> Result<GraphOutcome> {
    match &req.each_round {
        Some(command) => planner::each_round(req, command, run),
        _ => graph::graph(req, run),
    }
}

/// What every request runs with: the seed of every random choice and where progress goes.
#[derive(Clone, Copy)]
pub struct Run<'a> {
    /// Seed of every random choice (ε sampling, visiting order, RANSAC).
    pub seed: u64,
    /// Stages, steps, notes and skipped files.
    pub progress: &'a dyn Progress,
}

/// Runs `f` on a pool of `threads` workers (0: rayon's global pool, all cores). Results do not
/// depend on the thread count; a pool of its own lets calls in one process differ in it.
pub fn with_threads<T: Send>(threads: usize, f: impl FnOnce() -> Result<T> + Send) -> Result<T> {
    if threads == 0 {
        return f();
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| PipelineError::Threads {
            threads,
            reason: e.to_string(),
        })?
        .install(f)
}
