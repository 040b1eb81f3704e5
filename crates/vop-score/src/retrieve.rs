//! VOP retrieval (paper Sec. 3.3): global prefilter → radius search → voting with TF-IDF → top-k.
//!
//! Queries are independent, so all-vs-all retrieval runs them in parallel (rayon) and collects in
//! query order: the output does not depend on the thread count.

use crate::candidates::{Candidate, CandidateList};
use crate::error::{Result, ScoreError};
use crate::index::Index;
use crate::search::{dot, fold_block, BruteForce, KdTree, NeighbourStats, RadiusSearch};
use crate::vote::{scores, VoteMode};
use crate::PATCHES;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Which radius-search backend to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SearchKind {
    /// Blocked brute-force dot products over the shortlist (default).
    #[default]
    Brute,
    /// kiddo k-d tree over all database patches.
    Kdtree,
}

impl std::str::FromStr for SearchKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "brute" => Ok(SearchKind::Brute),
            "kdtree" => Ok(SearchKind::Kdtree),
            _ => Err(format!("unknown search backend {s:?} (brute, kdtree)")),
        }
    }
}

/// What ranks the database images.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Patch voting (VOP).
    #[default]
    Vop,
    /// Global descriptor similarity only (the prefilter as a retrieval baseline).
    Global,
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "vop" => Ok(Method::Vop),
            "global" => Ok(Method::Global),
            _ => Err(format!("unknown method {s:?} (vop, global)")),
        }
    }
}

/// Retrieval settings; every field is recorded in the candidates file.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RetrieveConfig {
    /// Shortlist size of the global prefilter; 0 = every database image. Default 20.
    pub prefilter: usize,
    /// Candidates kept per query. Default 10.
    pub top_k: usize,
    /// Voting mode. Default `paper-soft`.
    pub mode: VoteMode,
    /// TF-IDF patch weights. Default on.
    pub tfidf: bool,
    /// Similarity threshold τ; `None` = estimate it (see [`estimate_epsilon`]).
    pub epsilon: Option<f32>,
    /// Quantile of the sampled similarities that sets τ when estimated. Default 0.5 (the median,
    /// as in the paper); the built-in embedder's histograms are all-positive and want a higher one.
    pub epsilon_quantile: f32,
    /// Seed of the ε sampling.
    pub seed: u64,
    /// Radius-search backend.
    pub search: SearchKind,
    /// Ranking method.
    pub method: Method,
}

impl Default for RetrieveConfig {
    fn default() -> Self {
        RetrieveConfig {
            prefilter: 20,
            top_k: 10,
            mode: VoteMode::PaperSoft,
            tfidf: true,
            epsilon: None,
            epsilon_quantile: 0.5,
            seed: 42,
            search: SearchKind::Brute,
            method: Method::Vop,
        }
    }
}

/// Number of random samples behind the ε estimate (paper: 100).
pub const EPSILON_SAMPLES: usize = 100;

fn quantile(mut v: Vec<f32>, q: f32) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f32::total_cmp);
    let k = ((v.len() - 1) as f32 * q.clamp(0.0, 1.0)).round() as usize;
    v[k]
}

/// Estimates the similarity threshold τ from 100 seeded random samples, rounded to 0.1.
///
/// - paper modes: 100 random pairs of different images; τ = round(q-quantile of all their
///   patch-to-patch similarities).
/// - reference mode: 100 random images; radius r = round(q-quantile of the similarities between
///   patches *within* each image) and τ = 1 − r (a neighbour is kept when cos > 1 − r).
pub fn estimate_epsilon(index: &Index, mode: VoteMode, q: f32, seed: u64) -> f32 {
    let n = index.len();
    if n < 2 {
        return 0.5;
    }
    let dim = index.dim();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut sims = Vec::with_capacity(EPSILON_SAMPLES * PATCHES * PATCHES);
    for _ in 0..EPSILON_SAMPLES {
        let a = rng.random_range(0..n);
        let b = if mode.is_reference() {
            a
        } else {
            let b = rng.random_range(0..n - 1);
            if b >= a {
                b + 1
            } else {
                b
            }
        };
        let (pa, pb) = (index.patches_f32(a), index.patches_f32(b));
        for p in 0..PATCHES {
            for r in 0..PATCHES {
                if a == b && p == r {
                    continue;
                }
                sims.push(dot(
                    &pa[p * dim..(p + 1) * dim],
                    &pb[r * dim..(r + 1) * dim],
                ));
            }
        }
    }
    let v = (quantile(sims, q) * 10.0).round() / 10.0;
    if mode.is_reference() {
        1.0 - v
    } else {
        v
    }
}

/// Result of a retrieval run.
#[derive(Debug, Clone)]
pub struct Retrieval {
    /// Ranked candidates.
    pub candidates: CandidateList,
    /// The τ used.
    pub epsilon: f32,
}

/// The `prefilter` database images most similar to `q` by global descriptor (cosine; descriptors
/// are unit length), excluding `q`; all of them when `prefilter == 0`. Ties break by position.
pub fn shortlist(
    index: &Index,
    q: usize,
    prefilter: usize,
    allowed: &dyn Fn(usize) -> bool,
) -> Vec<(usize, f32)> {
    let gq = index.global(q);
    let mut all: Vec<(usize, f32)> = (0..index.len())
        .filter(|&j| j != q && allowed(j))
        .map(|j| (j, dot(gq, index.global(j))))
        .collect();
    if prefilter > 0 && prefilter < all.len() {
        // Partial selection first: O(N) instead of sorting every database image.
        all.select_nth_unstable_by(prefilter - 1, by_score_desc);
        all.truncate(prefilter);
    }
    sort_desc(&mut all);
    all
}

fn by_score_desc(a: &(usize, f32), b: &(usize, f32)) -> std::cmp::Ordering {
    b.1.total_cmp(&a.1).then(a.0.cmp(&b.0))
}

fn sort_desc(v: &mut [(usize, f32)]) {
    v.sort_by(by_score_desc);
}

/// Ranks the database for one query; returns (database position, score), best first, at most
/// `top_k`.
pub fn rank_query(
    index: &Index,
    search: &dyn RadiusSearch,
    q: usize,
    cfg: &RetrieveConfig,
    tau: f32,
    allowed: &dyn Fn(usize) -> bool,
) -> Vec<(usize, f32)> {
    let short = shortlist(index, q, cfg.prefilter, allowed);
    let mut ranked = match cfg.method {
        Method::Global => short,
        Method::Vop => {
            let ids: Vec<usize> = short.iter().map(|s| s.0).collect();
            let query = index.patches_f32(q);
            let stats = search.search(&query, &ids, tau);
            let sc = scores(&stats, cfg.mode, cfg.tfidf, tau);
            ids.into_iter().zip(sc).collect()
        }
    };
    sort_desc(&mut ranked);
    ranked.truncate(cfg.top_k);
    ranked
}

/// Retrieval for `queries` (all images when `None`) against the whole index.
/// `progress` is called once per finished query.
pub fn retrieve(
    index: &Index,
    cfg: &RetrieveConfig,
    queries: Option<&[usize]>,
    progress: &(dyn Fn() + Sync),
) -> Result<Retrieval> {
    if !(0.0..=1.0).contains(&cfg.epsilon_quantile) {
        return Err(ScoreError::Invalid(
            "epsilon quantile must be in [0, 1]".into(),
        ));
    }
    if cfg.top_k == 0 {
        return Err(ScoreError::Invalid("top-k must be at least 1".into()));
    }
    let tau = cfg
        .epsilon
        .unwrap_or_else(|| estimate_epsilon(index, cfg.mode, cfg.epsilon_quantile, cfg.seed));
    let tree;
    let brute = BruteForce::new(index);
    let search: &dyn RadiusSearch = match (cfg.method, cfg.search) {
        (Method::Vop, SearchKind::Kdtree) => {
            tree = KdTree::build(index)?;
            &tree
        }
        _ => &brute,
    };
    let all: Vec<usize> = (0..index.len()).collect();
    let qs = queries.unwrap_or(&all);
    let ranked: Vec<Vec<(usize, f32)>> = qs
        .par_iter()
        .map(|&q| {
            let r = rank_query(index, search, q, cfg, tau, &|_| true);
            progress();
            r
        })
        .collect();
    let mut pairs = Vec::new();
    for (&q, r) in qs.iter().zip(ranked) {
        for (k, (db, score)) in r.into_iter().enumerate() {
            pairs.push(Candidate {
                query: q,
                db,
                score,
                rank: k + 1,
            });
        }
    }
    let mut settings = serde_json::to_value(cfg).map_err(|e| ScoreError::Invalid(e.to_string()))?;
    if let Some(o) = settings.as_object_mut() {
        o.insert("epsilon".into(), serde_json::json!(tau));
        o.insert(
            "embedder".into(),
            serde_json::to_value(index.embedder()).unwrap_or_default(),
        );
    }
    Ok(Retrieval {
        candidates: CandidateList {
            names: index.images().iter().map(|i| i.name.clone()).collect(),
            pairs,
            settings,
        },
        epsilon: tau,
    })
}

/// Neighbour stats of `query` against one database image's f32 patches (for tests and tools).
pub fn pair_stats(query: &[f32], db: &[f32], dim: usize, tau: f32) -> [NeighbourStats; PATCHES] {
    let mut s = [NeighbourStats::default(); PATCHES];
    fold_block(query, db, dim, tau, &mut s);
    s
}
