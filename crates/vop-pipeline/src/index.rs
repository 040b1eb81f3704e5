//! Images → embeddings: `vop index`, `vop vocab`, and `vop merge` of index shards or of the
//! candidates files of query slices.

use crate::error::Result;
use crate::presets::index_options;
use crate::requests::{check_shard, IndexRequest, MergeRequest, VocabRequest};
use crate::{error::usage, run::Run};
use std::path::Path;
use vop_score::candidates::CandidateList;
use vop_score::index::Index;
use vop_score::indexer::IndexOptions;

/// What `vop index` wrote.
#[derive(Debug, Clone)]
pub struct IndexOutcome {
    /// Images in the index.
    pub images: usize,
    /// Of which embedded by this run (the rest kept from the earlier index, `append`).
    pub new: usize,
    /// Files passed over.
    pub skipped: usize,
    /// The embedder, as the index names it.
    pub embedder: String,
}

/// `vop index`: embeds every image under `req.image_dir` into `req.out`.
pub fn index(req: &IndexRequest, run: Run) -> Result<IndexOutcome> {
    if let Some(s) = req.shard {
        check_shard(s)?;
    }
    let opts = IndexOptions {
        checkpoint_every: req.checkpoint_every,
        map_weights: req.map_weights.then_some(req.map_sample),
        shard: req.shard,
        vocabulary: match &req.vocab {
            Some(p) => Some(vop_score::bow::Vocabulary::read(p)?),
            None => None,
        },
        ..index_options(&req.embed, run.seed)?
    };
    let done = vop_score::indexer::index_to_file(
        &req.image_dir,
        &req.out,
        req.append,
        &opts,
        run.progress,
    )?;
    Ok(IndexOutcome {
        images: done.index.len(),
        new: done.index.len() - done.kept,
        skipped: done.skipped.len(),
        embedder: done.index.embedder().to_string(),
    })
}

/// `vop vocab`: learns the bag-of-words vocabulary of `req.image_dir` into `req.out`; returns
/// its number of words.
pub fn vocab(req: &VocabRequest, run: Run) -> Result<usize> {
    let opts = IndexOptions {
        seed: run.seed,
        bow_features: req.bow_features,
        ..Default::default()
    };
    let v = vop_score::indexer::learn_vocabulary(&req.image_dir, &opts, run.progress)?;
    v.write(&req.out)?;
    Ok(v.len())
}

/// What `vop merge` joined.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MergeOutcome {
    /// Index shards: how many, and the images of the whole index.
    Index {
        /// Shards joined.
        shards: usize,
        /// Images in the result.
        images: usize,
    },
    /// Candidates files of query slices: how many, and the pairs of the result.
    Candidates {
        /// Files joined.
        files: usize,
        /// Pairs in the result.
        pairs: usize,
    },
}

/// `vop merge`: joins index shards, or candidates files (recognised by their header), into one.
pub fn merge(req: &MergeRequest) -> Result<MergeOutcome> {
    let Some(first) = req.shards.first() else {
        return Err(usage("vop merge needs at least one file"));
    };
    if vop_score::candidates::is_candidates_file(first) {
        let lists = req
            .shards
            .iter()
            .map(|p| CandidateList::read(p))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let merged = CandidateList::merge(&lists)?;
        merged.write(&req.out)?;
        return Ok(MergeOutcome::Candidates {
            files: lists.len(),
            pairs: merged.pairs.len(),
        });
    }
    let shards = req
        .shards
        .iter()
        .map(|p| Index::open(p))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let index = vop_score::indexer::merge(&shards)?;
    index.write(&req.out)?;
    Ok(MergeOutcome::Index {
        shards: shards.len(),
        images: index.len(),
    })
}

/// Opens an index, for callers that hold a path.
pub(crate) fn open(p: &Path) -> Result<Index> {
    Ok(Index::open(p)?)
}
