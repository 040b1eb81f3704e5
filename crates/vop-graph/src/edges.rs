//! Verified edges and the cache of every verification of a build: what the forest, the
//! densification and the initial-pair search share.

use crate::error::{GraphError, VerifyFailure};
use crate::verifications::Verifications;
use crate::verify::{pair_seed, Verification, Verifier};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::collections::HashSet;
use vop_score::candidates::CandidateList;

/// A verified edge of the output graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct GraphEdge {
    /// Smaller image position.
    pub a: usize,
    /// Larger image position.
    pub b: usize,
    /// Inlier count.
    pub inliers: usize,
}

/// The unordered pair (lo, hi).
pub(crate) fn key(a: usize, b: usize) -> (usize, usize) {
    (a.min(b), a.max(b))
}

/// Every verification of a build, by unordered pair (lo, hi); errors as strings.
pub(crate) type Cache = Verifications;

/// The successful verification of pair `k` (lo, hi) in `cache`, if any, without its inlier
/// matches and per-point angles where they were spilled ([`Verifications::head`]).
pub(crate) fn verified(cache: &Cache, k: (usize, usize)) -> Option<Cow<'_, Verification>> {
    cache.verified_head(&k)
}

/// [`verified`] with the inlier matches and per-point angles, read back where they were spilled.
/// A spill file that cannot be read back (the system's failure, not the input's) is logged and
/// the pair counts as having no matches, as a replayed count does.
pub(crate) fn verified_with_matches(
    cache: &Cache,
    k: (usize, usize),
) -> Option<Cow<'_, Verification>> {
    match cache.verified(&k) {
        Ok(v) => v,
        Err(e) => {
            tracing::error!(
                "verifications: {e}: pair ({}, {}) has no matches here",
                k.0,
                k.1
            );
            verified(cache, k)
        }
    }
}

/// Verifies, in parallel, every pair of `pairs` that `cache` does not hold yet (each once) and
/// records the results; returns the pairs verified now, in first-occurrence order. Results depend
/// only on the pair and the seed, so the order of verification does not matter.
///
/// When the verifier has no result yet for some of them ([`GraphError::NotVerified`]), nothing
/// is recorded and those pairs come back as [`Pending`]: the caller stops the build there.
pub(crate) fn verify_uncached(
    verifier: &dyn Verifier,
    cache: &mut Cache,
    pairs: impl IntoIterator<Item = (usize, usize)>,
    seed: u64,
) -> Result<Vec<(usize, usize)>, Pending> {
    let mut seen = HashSet::new();
    let todo: Vec<(usize, usize)> = pairs
        .into_iter()
        .filter(|k| !cache.contains_key(k) && seen.insert(*k))
        .collect();
    let asked: Vec<(usize, usize, u64)> = todo
        .iter()
        .map(|&(a, b)| (a, b, pair_seed(seed, a, b)))
        .collect();
    let results = verifier.verify_batch(&asked);
    let pending: Vec<(usize, usize)> = todo
        .iter()
        .zip(&results)
        .filter(|(_, r)| matches!(r, Err(GraphError::NotVerified { .. })))
        .map(|(&k, _)| k)
        .collect();
    if !pending.is_empty() {
        return Err(Pending(pending));
    }
    for (&k, r) in todo.iter().zip(results) {
        cache.insert(k, r.map_err(|e| VerifyFailure::from(&e)));
    }
    Ok(todo)
}

/// Pairs a build needs verified before it can go on.
pub(crate) struct Pending(pub(crate) Vec<(usize, usize)>);

/// Each query's candidates `(rank, db, score)`, ranks ascending; self-pairs and unknown images dropped.
pub(crate) fn by_query(cands: &CandidateList) -> Vec<Vec<(usize, usize, f32)>> {
    let n = cands.names.len();
    let mut by_query: Vec<Vec<(usize, usize, f32)>> = vec![Vec::new(); n];
    for c in &cands.pairs {
        if c.query != c.db && c.query < n && c.db < n {
            by_query[c.query].push((c.rank, c.db, c.score));
        }
    }
    for v in &mut by_query {
        v.sort_by(|x, y| x.0.cmp(&y.0).then(x.1.cmp(&y.1)));
    }
    by_query
}
