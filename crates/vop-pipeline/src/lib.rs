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

pub mod command;
pub mod error;
pub mod graph;
pub mod index;
pub mod pairs;
pub mod planner;
pub mod presets;
mod recording;
pub mod requests;
pub mod retrieval;
pub mod run;
pub mod settings;
pub mod verification;

pub use command::{graph, Command, Outcome};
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
pub use run::{with_threads, Run};
pub use verification::{features, verify, FeaturesOutcome, VerifyOutcome};
