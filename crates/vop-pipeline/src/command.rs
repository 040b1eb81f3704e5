//! Every command as one value: the sub-commands of the `vop` binary and the `command` argument of
//! Python's `_native.run` are this enum, so the dispatch is written once for both front ends, and
//! each returns its typed [`Outcome`].

use crate::error::Result;
use crate::graph::{GraphOutcome, PositionsOutcome};
use crate::index::{IndexOutcome, MergeOutcome};
use crate::pairs::PairsOutcome;
use crate::requests::{
    from_json, FeaturesRequest, GraphRequest, IndexRequest, MergeRequest, PairsRequest,
    PositionsRequest, RequestError, RetrieveRequest, VerifyRequest, VocabRequest,
};
use crate::retrieval::RetrieveOutcome;
use crate::run::Run;
use crate::verification::{FeaturesOutcome, VerifyOutcome};

/// One call of a command with its request.
#[derive(Debug)]
#[cfg_attr(feature = "clap", derive(clap::Subcommand))]
#[allow(clippy::large_enum_variant)] // parsed once; boxing would only obscure the clap derive
pub enum Command {
    /// Embed every image under IMAGE_DIR into an index file (images → embeddings).
    Index(IndexRequest),
    /// Rank candidate pairs from an index (embeddings → candidates).
    Retrieve(RetrieveRequest),
    /// Verify candidates into a pose graph and write the selected pairs (candidates → graph → pairs).
    Graph(GraphRequest),
    /// Run index, retrieve and graph in one go: IMAGE_DIR → pairs file.
    Pairs(PairsRequest),
    /// Learn the bag-of-words vocabulary of IMAGE_DIR once, for `vop index --vocab` on its shards.
    Vocab(VocabRequest),
    /// Join index shards (`vop index --shard i/n`) into the index of the whole collection, or
    /// candidates files of query slices (`vop retrieve --queries i/n`) into one.
    Merge(MergeRequest),
    /// Verify a list of pairs (a `vop graph --plan` file) into a verified-pairs file, on any
    /// machine: the builder's verification rounds for a scheduler (docs/scale.md).
    Verify(VerifyRequest),
    /// Extract the verifier's features of IMAGE_DIR (or one shard of it) into a feature cache.
    Features(FeaturesRequest),
    /// Read the candidates' photo positions (EXIF GPS or --pose-prior) once into a file for
    /// `vop graph --positions` (the planning rounds of a sharded run).
    Positions(PositionsRequest),
}

/// What a command did, typed per command.
#[derive(Debug)]
pub enum Outcome {
    /// `vop index`.
    Index(IndexOutcome),
    /// `vop retrieve`.
    Retrieve(RetrieveOutcome),
    /// `vop graph`.
    Graph(GraphOutcome),
    /// `vop pairs`.
    Pairs(PairsOutcome),
    /// `vop vocab`: the vocabulary's words.
    Vocab(usize),
    /// `vop merge`.
    Merge(MergeOutcome),
    /// `vop verify`.
    Verify(VerifyOutcome),
    /// `vop features`.
    Features(FeaturesOutcome),
    /// `vop positions`.
    Positions(PositionsOutcome),
}

impl Command {
    /// The request of `command` (the sub-command's name) from keyword arguments: a JSON object of
    /// the request's field names (unknown names are refused, as flags are).
    pub fn from_keywords(
        command: &str,
        v: &serde_json::Value,
    ) -> std::result::Result<Self, RequestError> {
        let what = format!("vop.{command}");
        Ok(match command {
            "index" => Command::Index(from_json(&what, v)?),
            "vocab" => Command::Vocab(from_json(&what, v)?),
            "merge" => Command::Merge(from_json(&what, v)?),
            "retrieve" => Command::Retrieve(from_json(&what, v)?),
            "graph" => Command::Graph(from_json(&what, v)?),
            "pairs" => Command::Pairs(from_json(&what, v)?),
            "verify" => Command::Verify(from_json(&what, v)?),
            "features" => Command::Features(from_json(&what, v)?),
            "positions" => Command::Positions(from_json(&what, v)?),
            _ => return Err(RequestError::UnknownCommand(command.to_string())),
        })
    }

    /// Runs the command.
    pub fn run(&self, run: Run) -> Result<Outcome> {
        Ok(match self {
            Command::Index(r) => Outcome::Index(crate::index::index(r, run)?),
            Command::Vocab(r) => Outcome::Vocab(crate::index::vocab(r, run)?),
            Command::Merge(r) => Outcome::Merge(crate::index::merge(r)?),
            Command::Retrieve(r) => Outcome::Retrieve(crate::retrieval::retrieve(r, run)?),
            Command::Graph(r) => Outcome::Graph(graph(r, run)?),
            Command::Pairs(r) => Outcome::Pairs(crate::pairs::pairs(r, run)?),
            Command::Verify(r) => Outcome::Verify(crate::verification::verify(r, run)?),
            Command::Features(r) => Outcome::Features(crate::verification::features(r, run)?),
            Command::Positions(r) => Outcome::Positions(crate::graph::positions(r)?),
        })
    }
}

impl Outcome {
    /// A graph-building command's outcome (`graph`, `pairs`).
    pub fn graph(&self) -> Option<&GraphOutcome> {
        match self {
            Outcome::Graph(g) => Some(g),
            Outcome::Pairs(p) => Some(&p.graph),
            _ => None,
        }
    }
}

/// `vop graph`: candidates verified into a pose graph, its pairs and every output asked for
/// written (module [`crate::graph`]); with `--each-round`, every verification round run from here
/// by the persistent planner ([`crate::planner`]).
pub fn graph(req: &GraphRequest, run: Run) -> Result<GraphOutcome> {
    match &req.each_round {
        Some(command) => crate::planner::each_round(req, command, run),
        _ => crate::graph::graph(req, run),
    }
}
