//! VOP retrieval (paper Sec. 3.3): global prefilter → radius search → voting with TF-IDF → top-k.
//!
//! Queries are independent, so all-vs-all retrieval runs them in parallel (rayon) and collects in
//! query order: the output does not depend on the thread count.

use crate::candidates::{Candidate, CandidateList};
use crate::config::VoteMode;
use crate::error::{Result, ScoreError};
use crate::index::{Index, MapWeights};
use crate::search::{fold_block, BruteForce, KdTree, NeighbourStats, RadiusSearch};
use crate::vote::{query_each_scores, scores, tfidf_weights, weighted_scores};
use crate::PATCHES;
use rand::SeedableRng;
use rayon::prelude::*;

use vop_features::kernels::dot;

pub use crate::config::{
    CandidateSettings, EpsilonEstimate, Method, Prefilter, RetrieveConfig, ScoresUsed, SearchKind,
    Tfidf, TfidfFallback, AUTO_PREFILTER_ALL_UP_TO, AUTO_PREFILTER_SHORTLIST, REFERENCE_PREFILTER,
};

/// Retrieval settings as a user gives them: what is left open is chosen from the index's
/// embedder and size by [`RetrieveOptions::resolve`], so every caller gets the same defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct RetrieveOptions {
    /// Global prefilter.
    pub prefilter: Prefilter,
    /// Candidates kept per query.
    pub top_k: usize,
    /// Voting mode.
    pub mode: VoteMode,
    /// TF-IDF weights.
    pub tfidf: Tfidf,
    /// Similarity threshold τ; `None` = estimated.
    pub epsilon: Option<f32>,
    /// The reference code's radius r instead of τ: a neighbour is kept when its cosine is > 1 − r.
    pub radius: Option<f32>,
    /// How τ is estimated when neither `epsilon` nor `radius` is given.
    pub epsilon_estimate: EpsilonEstimate,
    /// Quantile behind the estimated τ; `None` = the embedder's default.
    pub epsilon_quantile: Option<f32>,
    /// Seed of the ε sampling.
    pub seed: u64,
    /// Radius-search backend.
    pub search: SearchKind,
    /// Ranking method.
    pub method: Method,
    /// The reference modes' fallback to unweighted scores.
    pub tfidf_fallback: TfidfFallback,
}

impl Default for RetrieveOptions {
    fn default() -> Self {
        RetrieveOptions {
            prefilter: Prefilter::Auto,
            top_k: 10,
            mode: VoteMode::PaperSoft,
            tfidf: Tfidf::Auto,
            epsilon: None,
            radius: None,
            epsilon_estimate: EpsilonEstimate::Auto,
            epsilon_quantile: None,
            seed: 0,
            search: SearchKind::Brute,
            method: Method::Vop,
            tfidf_fallback: TfidfFallback::Auto,
        }
    }
}

impl RetrieveOptions {
    /// The settings for retrieval over `index`, checked.
    pub fn resolve(&self, index: &Index) -> Result<RetrieveConfig> {
        let id = index.embedder();
        if self.epsilon.is_some() && self.radius.is_some() {
            return Err(ScoreError::Invalid(
                "give ε or the radius r (ε = 1 − r), not both".into(),
            ));
        }
        let cfg = RetrieveConfig {
            prefilter: self.prefilter.size_for(index.len(), self.mode),
            top_k: self.top_k,
            mode: self.mode,
            tfidf: match self.tfidf {
                Tfidf::Off => false,
                Tfidf::On | Tfidf::Map => true,
                Tfidf::Auto => id.tfidf_by_default(),
            },
            map_weights: self.tfidf == Tfidf::Map,
            epsilon: self.epsilon.or(self.radius.map(|r| 1.0 - r)),
            epsilon_estimate: self.epsilon_estimate,
            epsilon_quantile: self
                .epsilon_quantile
                .unwrap_or_else(|| id.default_epsilon_quantile()),
            seed: self.seed,
            search: self.search,
            method: self.method,
            // An explicit `--tfidf on` (or `map`) wins over the reference modes' default rule,
            // which ranks a single scene unweighted whatever was asked: vop's per-query rule
            // then keeps the weights. Both asked explicitly is the authors' exact behaviour.
            tfidf_fallback: match (self.tfidf, self.tfidf_fallback) {
                (Tfidf::On | Tfidf::Map, TfidfFallback::Auto) => TfidfFallback::Queries,
                (_, f) => f.resolve(self.mode),
            },
        };
        cfg.validate()?;
        Ok(cfg)
    }
}

mod threshold;

#[cfg(test)]
use threshold::sampled_quantile;
use threshold::seeded_prefix;
pub use threshold::{
    estimate_epsilon, reference_channel_radius, threshold, EPSILON_SAMPLES, REFERENCE_SAMPLE_SEED,
};

/// Result of a retrieval run.
#[derive(Debug, Clone)]
pub struct Retrieval {
    /// Ranked candidates.
    pub candidates: CandidateList,
    /// The τ used.
    pub epsilon: f32,
}

/// How the prefilter compares global descriptors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GlobalMetric {
    /// Raw dot product (the reference code's, on un-normalised [CLS] tokens).
    Dot,
    /// Cosine similarity.
    Cosine,
}

impl GlobalMetric {
    /// The prefilter metric of a retrieval: the reference modes use the reference's raw dot
    /// product; the others cosine, which is the same dot product when the index's global
    /// descriptors are unit length (every embedder of vop), so only imported ones are normalised.
    pub fn of(index: &Index, mode: VoteMode) -> Self {
        if mode.is_reference() || index.globals_are_unit() {
            GlobalMetric::Dot
        } else {
            GlobalMetric::Cosine
        }
    }
}

/// The `prefilter` database images most similar to `q` by global descriptor (see
/// [`GlobalMetric`]), excluding `q`; all of them when `prefilter == 0`. Ties break by position.
pub fn shortlist(
    index: &Index,
    q: usize,
    prefilter: usize,
    allowed: &dyn Fn(usize) -> bool,
) -> Vec<(usize, f32)> {
    shortlist_by(index, q, prefilter, allowed, GlobalMetric::Dot)
}

/// [`shortlist`] with an explicit metric.
pub fn shortlist_by(
    index: &Index,
    q: usize,
    prefilter: usize,
    allowed: &dyn Fn(usize) -> bool,
    metric: GlobalMetric,
) -> Vec<(usize, f32)> {
    let gq = index.global(q);
    let norm = |g: &[f32]| dot(g, g).sqrt().max(1e-12);
    let nq = norm(gq);
    let mut all: Vec<(usize, f32)> = (0..index.len())
        .filter(|&j| j != q && allowed(j))
        .map(|j| {
            let g = index.global(j);
            let s = dot(gq, g);
            (
                j,
                match metric {
                    GlobalMetric::Dot => s,
                    GlobalMetric::Cosine => s / (nq * norm(g)),
                },
            )
        })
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

/// One query's scores before ranking: the scores used by default and, for the reference modes
/// with TF-IDF, the unweighted ones too (for the reference's fallback).
struct QueryScores {
    scores: Vec<(usize, f32)>,
    unweighted: Option<Vec<(usize, f32)>>,
}

fn score_query(
    index: &Index,
    search: &dyn RadiusSearch,
    q: usize,
    cfg: &RetrieveConfig,
    tau: f32,
    allowed: &dyn Fn(usize) -> bool,
) -> QueryScores {
    let metric = GlobalMetric::of(index, cfg.mode);
    let short = shortlist_by(index, q, cfg.prefilter, allowed, metric);
    if cfg.method == Method::Global {
        return QueryScores {
            scores: short,
            unweighted: None,
        };
    }
    let query = index.patches_f32(q);
    let fallback = cfg.tfidf && !cfg.map_weights && cfg.mode.is_reference();
    if cfg.mode == VoteMode::ReferenceEach {
        // Every image is the database (the query's own one too); the shortlist only says which
        // images may be returned, as the reference masks its votes by the [CLS] top-k.
        let all: Vec<usize> = (0..index.len()).collect();
        let stats = search.search(&query, &all, tau);
        let pick = |sc: &[f32]| short.iter().map(|&(j, _)| (j, sc[j])).collect::<Vec<_>>();
        let weighted = query_each_scores(&stats, q, cfg.tfidf);
        return QueryScores {
            scores: pick(&weighted),
            unweighted: fallback.then(|| pick(&query_each_scores(&stats, q, false))),
        };
    }
    let ids: Vec<usize> = short.iter().map(|s| s.0).collect();
    let stats = search.search(&query, &ids, tau);
    let sc = match index.header().map_weights.as_ref() {
        Some(m) if cfg.tfidf && cfg.map_weights => weighted_scores(&stats, cfg.mode, &m.of(q), tau),
        _ => scores(&stats, cfg.mode, cfg.tfidf, tau),
    };
    let unweighted = fallback.then(|| {
        let u = scores(&stats, cfg.mode, false, tau);
        ids.iter().copied().zip(u).collect()
    });
    QueryScores {
        scores: ids.into_iter().zip(sc).collect(),
        unweighted,
    }
}

fn top(mut v: Vec<(usize, f32)>, k: usize) -> Vec<(usize, f32)> {
    sort_desc(&mut v);
    v.truncate(k);
    v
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
    top(
        score_query(index, search, q, cfg, tau, allowed).scores,
        cfg.top_k,
    )
}

/// Where the overlap of one pair comes from, patch by patch (for the viewer's heat maps).
#[derive(Debug, Clone, PartialEq)]
pub struct PatchVotes {
    /// Each query patch's vote for the database image (256, row-major grid), as the retrieval's
    /// mode counts it, before TF-IDF.
    pub query: Vec<f32>,
    /// Each database patch's share: the summed similarities of the query patches within the
    /// threshold of it (its voting partners).
    pub partner: Vec<f32>,
}

/// The patch votes of query `q` for database image `db` at threshold `tau`.
pub fn patch_votes(index: &Index, q: usize, db: usize, tau: f32, mode: VoteMode) -> PatchVotes {
    let dim = index.dim();
    let (a, b) = (index.patches_f32(q), index.patches_f32(db));
    let mut query = vec![0f32; PATCHES];
    let mut partner = vec![0f32; PATCHES];
    for (p, qv) in query.iter_mut().enumerate() {
        let mut st = NeighbourStats::default();
        for (r, pv) in partner.iter_mut().enumerate() {
            let s = dot(&a[p * dim..(p + 1) * dim], &b[r * dim..(r + 1) * dim]);
            if s > tau {
                st.add(s);
                *pv += s;
            }
        }
        *qv = crate::vote::patch_vote(&st, mode, tau);
    }
    PatchVotes { query, partner }
}

/// The reference's fallback for one run: its `register.py` ranks by the unweighted scores when
/// the weighted ones are all zero in at least half of the scenes (every database image holding a
/// neighbour of every patch makes every TF-IDF weight 0). A vop run does not know scenes, so the
/// unit is the query: unweighted when at least half of the queries have all-zero weighted scores.
pub fn weighted_fallback(per_query_all_zero: &[bool]) -> bool {
    let zero = per_query_all_zero.iter().filter(|&&z| z).count();
    !per_query_all_zero.is_empty() && 2 * zero >= per_query_all_zero.len()
}

/// The authors' rule (`register.py`): over S scenes, the weighted scores rank only when fewer
/// than ⌊S/2⌋ scenes have an all-zero weighted matrix; true = rank unweighted. With one scene
/// (⌊1/2⌋ = 0) that never holds, so a single scene always ranks unweighted.
pub fn reference_fallback(per_scene_all_zero: &[bool]) -> bool {
    let zero = per_scene_all_zero.iter().filter(|&&z| z).count();
    zero >= per_scene_all_zero.len() / 2
}

/// Retrieval for `queries` (all images when `None`) against the whole index.
/// `progress` is called once per finished query.
pub fn retrieve(
    index: &Index,
    cfg: &RetrieveConfig,
    queries: Option<&[usize]>,
    progress: &(dyn Fn() + Sync),
) -> Result<Retrieval> {
    cfg.validate()?;
    let tau = threshold(index, cfg);
    if cfg.tfidf && cfg.map_weights {
        check_map_weights(index, cfg.mode, tau)?;
    }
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
    let scored: Vec<QueryScores> = qs
        .par_iter()
        .map(|&q| {
            let r = score_query(index, search, q, cfg, tau, &|_| true);
            progress();
            r
        })
        .collect();
    let zero: Vec<bool> = scored
        .iter()
        .filter(|s| s.unweighted.is_some())
        .map(|s| s.scores.iter().all(|x| x.1 == 0.0))
        .collect();
    let fallback = match cfg.tfidf_fallback {
        // The run is one scene of register.py; its matrix is all-zero when every query's is.
        TfidfFallback::Reference if !zero.is_empty() => {
            reference_fallback(&[zero.iter().all(|&z| z)])
        }
        _ => weighted_fallback(&zero),
    };
    let used = if cfg.tfidf && !fallback {
        ScoresUsed::Weighted
    } else {
        ScoresUsed::Unweighted
    };
    let mut pairs = Vec::new();
    for (&q, s) in qs.iter().zip(scored) {
        let chosen = match (fallback, s.unweighted) {
            (true, Some(u)) => u,
            _ => s.scores,
        };
        for (k, (db, score)) in top(chosen, cfg.top_k).into_iter().enumerate() {
            pairs.push(Candidate {
                query: q,
                db,
                score,
                rank: k + 1,
            });
        }
    }
    let reference_tfidf = !zero.is_empty();
    let settings = CandidateSettings {
        config: cfg.clone(),
        epsilon: tau,
        embedder: index.embedder().clone(),
        // The reference modes with TF-IDF: which scores ranked, and why.
        scores_used: reference_tfidf.then_some(used),
        all_zero_weighted_queries: reference_tfidf.then(|| zero.iter().filter(|&&z| z).count()),
    };
    Ok(Retrieval {
        candidates: CandidateList {
            names: index.images().iter().map(|i| i.name.clone()).collect(),
            pairs,
            settings: Some(settings),
        },
        epsilon: tau,
    })
}

/// Refuses map weights that are missing or were computed for another ε or TF-IDF flavour.
pub fn check_map_weights(index: &Index, mode: VoteMode, tau: f32) -> Result<()> {
    let m = index.header().map_weights.as_ref().ok_or_else(|| {
        ScoreError::Invalid("the index has no map weights: run `vop index --map-weights`".into())
    })?;
    if m.mode.is_reference() != mode.is_reference() || (m.epsilon - tau).abs() > 1e-6 {
        return Err(ScoreError::Invalid(format!(
            "the index's map weights were computed for {} at ε = {}, this retrieval uses {} at ε = {tau}; \
             re-run `vop index --map-weights` with the same settings",
            m.mode.name(),
            m.epsilon,
            mode.name()
        )));
    }
    Ok(())
}

/// Computes map-side TF-IDF weights of every indexed image: its radius-search neighbours (at τ)
/// among a seeded sample of `sample` other images (all of them when fewer), weighted as
/// [`tfidf_weights`] does for `mode`. With a sample of every other image the weights equal those
/// that query-time TF-IDF computes without a prefilter.
pub fn compute_map_weights(
    index: &Index,
    mode: VoteMode,
    tau: f32,
    sample: usize,
    seed: u64,
    progress: &(dyn Fn() + Sync),
) -> MapWeights {
    let n = index.len();
    let brute = BruteForce::new(index);
    let per: Vec<[f32; PATCHES]> = (0..n)
        .into_par_iter()
        .map(|i| {
            let others: Vec<usize> = if sample >= n.saturating_sub(1) {
                (0..n).filter(|&j| j != i).collect()
            } else {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
                    seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
                );
                let mut v: Vec<usize> = (0..n).filter(|&j| j != i).collect();
                seeded_prefix(&mut v, sample, &mut rng);
                v.sort_unstable();
                v
            };
            let stats = brute.search(&index.patches_f32(i), &others, tau);
            progress();
            tfidf_weights(&stats, mode)
        })
        .collect();
    MapWeights {
        mode,
        epsilon: tau,
        sample,
        seed,
        bits: per
            .iter()
            .flat_map(|w| w.iter().map(|&v| half::f16::from_f32(v).to_bits()))
            .collect(),
    }
}

/// Neighbour stats of `query` against one database image's f32 patches (for tests and tools).
pub fn pair_stats(query: &[f32], db: &[f32], dim: usize, tau: f32) -> [NeighbourStats; PATCHES] {
    let mut s = [NeighbourStats::default(); PATCHES];
    fold_block(query, db, dim, tau, &mut s);
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::embed::{l2_normalise, Embedding};
    use rand::Rng;

    /// Random unit patches at D = 16 in 12 "scenes": images share patches within a scene, so
    /// neighbours are sparse and the TF-IDF weights differ from patch to patch.
    fn toy_index(n: usize, dim: usize) -> Index {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let protos = crate::synthetic::unit_vectors(&mut rng, 4 * PATCHES, dim);
        let embs: Vec<Embedding> = (0..n)
            .map(|i| {
                let mut patches = Vec::new();
                for p in 0..PATCHES {
                    let base = &protos[(i % 4) * PATCHES / 2 + p];
                    let mut v: Vec<f32> = base
                        .iter()
                        .map(|x| x + 0.3 * rng.random_range(-1.0..1.0))
                        .collect();
                    l2_normalise(&mut v);
                    patches.extend(v);
                }
                Embedding {
                    patches,
                    global: vec![1.0, 0.0, 0.0],
                }
            })
            .collect();
        crate::index::tests::index_of(&embs, dim)
    }

    fn ranking(r: &Retrieval) -> Vec<(usize, usize, usize)> {
        r.candidates
            .pairs
            .iter()
            .map(|c| (c.query, c.db, c.rank))
            .collect()
    }

    #[test]
    fn map_weights_over_every_image_rank_like_query_time_tfidf() {
        let index = toy_index(12, 16);
        let cfg = RetrieveConfig {
            prefilter: 0,
            epsilon: Some(0.8),
            ..Default::default()
        };
        let live = retrieve(&index, &cfg, None, &|| {}).unwrap();
        // A sample of at least N − 1 images is every other image: the paper's weights exactly.
        let w = compute_map_weights(&index, cfg.mode, 0.8, 100, 5, &|| {});
        let bits = w.bits.clone();
        let index = index.with_map_weights(Some(w)).unwrap();
        let mapped = RetrieveConfig {
            map_weights: true,
            ..cfg.clone()
        };
        let pre = retrieve(&index, &mapped, None, &|| {}).unwrap();
        assert_eq!(ranking(&live), ranking(&pre));
        for (a, b) in live.candidates.pairs.iter().zip(&pre.candidates.pairs) {
            assert!(
                (a.score - b.score).abs() <= 2e-3 * a.score.abs() + 1e-6,
                "f16 weights"
            );
        }
        // A smaller sample gives other, still seeded, weights.
        let small = compute_map_weights(&index, cfg.mode, 0.8, 3, 5, &|| {});
        assert!(bits.iter().any(|&b| b != 0), "weights are not all zero");
        assert!(small.bits != bits, "a sample of 3 gives other weights");
        // ... and retrieval really uses the stored weights.
        let with_small = toy_index(12, 16)
            .with_map_weights(Some(small.clone()))
            .unwrap();
        let r = retrieve(&with_small, &mapped, None, &|| {}).unwrap();
        assert!(r
            .candidates
            .pairs
            .iter()
            .zip(&live.candidates.pairs)
            .any(|(a, b)| (a.score - b.score).abs() > 1e-3 * b.score.abs()));
        assert_eq!(
            small,
            compute_map_weights(&index, cfg.mode, 0.8, 3, 5, &|| {})
        );
        // Another ε or TF-IDF flavour is refused; so is an index without weights.
        let other = RetrieveConfig {
            epsilon: Some(0.85),
            ..mapped.clone()
        };
        assert!(retrieve(&index, &other, None, &|| {}).is_err());
        let reference = RetrieveConfig {
            mode: VoteMode::Reference,
            ..mapped.clone()
        };
        assert!(retrieve(&index, &reference, None, &|| {}).is_err());
        let bare = toy_index(12, 16);
        assert!(retrieve(&bare, &mapped, None, &|| {}).is_err());
        assert!(bare.with_map_weights(Some(small.clone())).is_ok());
        let mut wrong = small;
        wrong.bits.pop();
        assert!(toy_index(12, 16).with_map_weights(Some(wrong)).is_err());
    }

    #[test]
    fn map_weights_survive_the_file_round_trip() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("w.vopi");
        let index = toy_index(6, 8);
        let w = compute_map_weights(&index, VoteMode::PaperSoft, 0.8, 100, 1, &|| {});
        index
            .with_map_weights(Some(w.clone()))
            .unwrap()
            .write(&p)
            .unwrap();
        let back = Index::open(&p).unwrap();
        assert_eq!(back.header().map_weights.as_ref(), Some(&w));
    }

    #[test]
    fn the_reference_modes_alone_give_the_authors_retrieval() {
        let index = toy_index(12, 16);
        for mode in [VoteMode::Reference, VoteMode::ReferenceEach] {
            let cfg = RetrieveOptions {
                mode,
                ..Default::default()
            }
            .resolve(&index)
            .unwrap();
            // register.py: [CLS] top-20 mask, channel-median radius, its TF-IDF rule.
            assert_eq!(cfg.prefilter, REFERENCE_PREFILTER, "{mode:?}");
            assert_eq!(cfg.tfidf_fallback, TfidfFallback::Reference);
            assert_eq!(
                threshold(&index, &cfg),
                1.0 - reference_channel_radius(&index)
            );
            // Every setting stays overridable.
            let own = RetrieveOptions {
                mode,
                prefilter: Prefilter::Size(0),
                epsilon_estimate: EpsilonEstimate::WithinImage,
                tfidf_fallback: TfidfFallback::Queries,
                ..Default::default()
            }
            .resolve(&index)
            .unwrap();
            assert_eq!(own.prefilter, 0);
            assert_eq!(own.tfidf_fallback, TfidfFallback::Queries);
            // An explicit `--tfidf on` is not silently undone by the mode's single-scene rule
            // (which would rank unweighted); asking for that rule too keeps it.
            for (tfidf, given, want) in [
                (Tfidf::On, TfidfFallback::Auto, TfidfFallback::Queries),
                (Tfidf::Auto, TfidfFallback::Auto, TfidfFallback::Reference),
                (
                    Tfidf::On,
                    TfidfFallback::Reference,
                    TfidfFallback::Reference,
                ),
            ] {
                let got = RetrieveOptions {
                    mode,
                    tfidf,
                    tfidf_fallback: given,
                    ..Default::default()
                }
                .resolve(&index)
                .unwrap();
                assert_eq!(got.tfidf_fallback, want, "{mode:?} {tfidf:?} {given:?}");
            }
            assert_eq!(
                threshold(&index, &own),
                1.0 - sampled_quantile(&index, true, own.epsilon_quantile, own.seed)
            );
        }
        // The paper modes are unchanged: every image up to 200, no fallback recorded.
        let paper = RetrieveOptions::default().resolve(&index).unwrap();
        assert_eq!(paper.prefilter, 0);
        assert_eq!(paper.tfidf_fallback, TfidfFallback::Queries);
        let json = serde_json::to_string(&paper).unwrap();
        assert!(
            !json.contains("tfidf_fallback"),
            "paper-mode files keep their bytes"
        );
    }

    #[test]
    fn the_authors_tfidf_rule_counts_scenes() {
        // ⌊S/2⌋: one scene never ranks weighted; two only when neither is all-zero.
        assert!(reference_fallback(&[false]));
        assert!(reference_fallback(&[true]));
        assert!(!reference_fallback(&[false, false]));
        assert!(reference_fallback(&[true, false]));
        assert!(!reference_fallback(&[true, false, false, false]));
        assert!(reference_fallback(&[true, true, false, false]));
        // vop's per-query rule: at least half of the queries.
        assert!(!weighted_fallback(&[true, false, false]));
        assert!(weighted_fallback(&[true, true, false]));
    }

    #[test]
    fn the_fallback_rule_decides_which_scores_rank() {
        let index = toy_index(12, 16);
        let run = |f: TfidfFallback, e: f32| {
            let cfg = RetrieveConfig {
                mode: VoteMode::ReferenceEach,
                prefilter: 0,
                epsilon: Some(e),
                tfidf_fallback: f,
                ..Default::default()
            };
            let s = retrieve(&index, &cfg, None, &|| {})
                .unwrap()
                .candidates
                .settings
                .unwrap();
            (s.scores_used.unwrap(), s.all_zero_weighted_queries.unwrap())
        };
        // τ = 0.85, sparse neighbours: no query's weights are all zero, so vop's rule keeps them;
        // the authors' rule ranks the one scene unweighted all the same.
        let u = ScoresUsed::Unweighted;
        assert_eq!(run(TfidfFallback::Queries, 0.85), (ScoresUsed::Weighted, 0));
        assert_eq!(run(TfidfFallback::Reference, 0.85), (u, 0));
        // τ = 0.7: every query has a neighbour in every image, all weights are 0: both fall back.
        assert_eq!(run(TfidfFallback::Queries, 0.7), (u, 12));
        assert_eq!(run(TfidfFallback::Reference, 0.7), (u, 12));
    }

    /// The channel median over `x` (N × 256 × D raw values) written out directly.
    fn channel_median_of(x: &[f32], n: usize, dim: usize, picks: &[usize]) -> f32 {
        let mut vals = Vec::new();
        for &i in picks {
            let img = &x[i * PATCHES * dim..(i + 1) * PATCHES * dim];
            for d in 0..dim {
                let col: Vec<f64> = (0..PATCHES).map(|p| f64::from(img[p * dim + d])).collect();
                let (sum, norm) = (
                    col.iter().sum::<f64>(),
                    col.iter().map(|v| v * v).sum::<f64>().sqrt(),
                );
                for v in &col {
                    vals.push((v.signum() * sum / (16.0 * norm)) as f32);
                }
            }
        }
        let _ = n;
        vals.sort_by(f32::total_cmp);
        (vals[(vals.len() - 1) / 2] * 10.0).round_ties_even() / 10.0
    }

    #[test]
    fn onnx_indexes_keep_the_raw_patches_the_radius_estimate_needs() {
        // 120 images (> 100: torch's permutation picks the sample). Half the patches are short
        // and positive in every channel, half long with random signs: raw, the long ones rule
        // each channel (median ≈ 0); normalised, every patch counts alike (median ≈ 0.5).
        let (n, dim) = (120usize, 8usize);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let raw: Vec<f32> = (0..n * PATCHES * dim)
            .map(|k| {
                let u = rng.random_range(-1.0f32..1.0);
                if (k / dim) % PATCHES < 128 {
                    0.1 * (1.0 + 0.1 * u)
                } else {
                    10.0 * u
                }
            })
            .collect();
        let half: Vec<half::f16> = raw.iter().map(|&v| half::f16::from_f32(v)).collect();
        let stored: Vec<f32> = half.iter().map(|v| v.to_f32()).collect();
        let images: Vec<crate::index::IndexedImage> = (0..n)
            .map(|i| crate::index::IndexedImage {
                name: format!("{i:03}.jpg"),
                width: 1,
                height: 1,
                focal_px: None,
                content: None,
            })
            .collect();
        let id = |version| crate::embed::EmbedderId {
            name: "onnx".into(),
            version,
            model_hash: None,
            dim,
            global_dim: 1,
            layout: crate::preprocess::Layout::Reference,
        };
        let index =
            Index::from_f16_parts(id(3), images.clone(), half.clone(), vec![1.0; n]).unwrap();
        assert!(index.stores_raw());
        let picks: Vec<usize> = crate::torch_perm::randperm(n, 42)[..100].to_vec();
        let want = channel_median_of(&stored, n, dim, &picks);
        assert_eq!(reference_channel_radius(&index), want);
        // Reading normalises: the search sees unit patches.
        let p = index.patches_f32(5);
        let norm = p[..dim].iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-5);
        // Normalised storage (embedder version 2) loses what the estimate needs.
        let mut unit = stored.clone();
        for row in unit.chunks_mut(dim) {
            crate::embed::l2_normalise(row);
        }
        let unit16: Vec<half::f16> = unit.iter().map(|&v| half::f16::from_f32(v)).collect();
        let old = Index::from_f16_parts(id(2), images, unit16, vec![1.0; n]).unwrap();
        assert!(!old.stores_raw());
        assert_ne!(
            reference_channel_radius(&old),
            want,
            "the test data tells them apart"
        );
    }
}
