//! Embeddings → candidates: `vop retrieve`, and the retrieval stage of `vop pairs`.

use crate::error::{usage, Result};
use crate::presets::retrieve_options;
use crate::requests::{check_shard, RetrieveRequest};
use crate::run::Run;
use crate::settings::RetrieveSettings;
use vop_score::candidates::CandidateList;
use vop_score::index::Index;

/// What `vop retrieve` ranked (and wrote, where `out` was given).
#[derive(Debug, Clone)]
pub struct RetrieveOutcome {
    /// Candidate pairs ranked.
    pub pairs: usize,
    /// Images in the index.
    pub images: usize,
    /// The similarity threshold τ the votes used.
    pub epsilon: f32,
    /// The candidates, as the file has them.
    pub candidates: CandidateList,
}

/// Ranks the candidates of `queries` (all images when `None`) in `index`.
pub fn rank(
    index: &Index,
    a: &RetrieveSettings,
    run: Run,
    queries: Option<&[usize]>,
) -> Result<(CandidateList, f32)> {
    let cfg = retrieve_options(a, run.seed).resolve(index)?;
    run.progress
        .begin("retrieve", queries.map_or(index.len(), <[usize]>::len));
    let r = vop_score::retrieve::retrieve(index, &cfg, queries, &|| run.progress.advance(1))?;
    run.progress.end();
    tracing::info!(epsilon = r.epsilon, "retrieval done");
    if cfg.mode.is_reference() && cfg.method == vop_score::retrieve::Method::Vop && r.epsilon >= 1.0
    {
        // The authors' radius rounds to 0 on sparse, non-negative patches (the built-in
        // embedder's): nothing is a neighbour and every score is 0.
        run.progress.note(&format!(
            "the reference radius is {:.1} for these embeddings: no patch has a neighbour; give \
             --radius, or --epsilon-estimate within-image",
            1.0 - r.epsilon
        ));
    }
    Ok((r.candidates, r.epsilon))
}

/// `vop retrieve`: ranks candidate pairs from `req.index` into `req.out`.
pub fn retrieve(req: &RetrieveRequest, run: Run) -> Result<RetrieveOutcome> {
    let index = crate::index::open(&req.index)?;
    let queries = match (&req.new_only, req.queries) {
        (Some(_), Some(_)) => return Err(usage("give --new-only or --queries, not both")),
        (Some(old), _) => Some(index.new_since(&crate::index::open(old)?)?),
        (None, Some((i, n))) => {
            check_shard((i, n))?;
            Some(vop_score::indexer::shard_range(index.len(), i, n).collect())
        }
        (None, None) => None,
    };
    let (mut cands, epsilon) = rank(&index, &req.retrieve, run, queries.as_deref())?;
    if req.dedup {
        cands.dedup_unordered();
    }
    if let Some(out) = &req.out {
        cands.write(out)?;
    }
    Ok(RetrieveOutcome {
        pairs: cands.pairs.len(),
        images: index.len(),
        epsilon,
        candidates: cands,
    })
}
