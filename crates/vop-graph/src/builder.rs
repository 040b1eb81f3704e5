//! The pose-graph builder (paper Sec. 4.4): every image starts as its own component; candidate
//! edges are visited rank-1 of every query, then rank-2, …; an edge whose ends are already in one
//! component is skipped **without RANSAC**; any other edge is verified and joins the components iff
//! it has more than `min_inliers` inliers.
//!
//! Parallelism without changing the result: the edge sequence is fixed up front, verification
//! results depend only on the pair, so the builder verifies the still-useful edges of a window
//! in parallel and then applies the window in order. The outcome equals the sequential algorithm's
//! for any thread count; RANSACs run on edges that an earlier edge of the same window made
//! redundant are counted as `speculative_wasted`.
//!
//! Beyond the paper, for real collections (all documented in `docs/formats.md`):
//! - `max_failures`: a query stops being tried after that many consecutive failed RANSACs
//!   (cross-scene candidates are the main waste in mixed folders).
//! - bridge rule: an edge joining two components that both hold ≥ `bridge_min_size` images
//!   needs ≥ `bridge_min_inliers` inliers (a false bridge merges two scenes for the mapper).
//! - densification: after connectivity, more verified edges, never across components and never a
//!   pair that failed, so the mapper has loops. Default ([`Densify::Growth`]): the images are put in
//!   the order an incremental mapper is likely to register them (Prim over the spanning forest,
//!   strongest edge first) and each gets `extra` more edges to images *before* it, so every new image
//!   is registered against a triangle rather than a single chain link, and more while those edges
//!   hold fewer than `densify_min_inliers` inliers in total. [`Densify::Rank`] instead adds
//!   up to `extra` edges per query in rank waves. Measured in docs/evaluation.md (densification sweep).

use crate::error::{GraphError, VerifyFailure};
use crate::init_pair::{
    angle_histogram, best_qualifying, component_edges, mapper_hint, search_candidates,
    transitive_estimates, ComponentInit, InitPairConfig, InitSource,
};
use crate::verify::{pair_seed, Verification, Verifier};
use petgraph::unionfind::UnionFind;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, HashSet};
use vop_score::candidates::CandidateList;

/// In which order queries are visited within a round.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum VisitOrder {
    /// One seeded shuffle of the queries, used for every round (paper).
    #[default]
    Shuffle,
    /// By the predicted score of the round's candidate, highest first.
    Score,
}

/// How densification picks its extra edges.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Densify {
    /// Each image gets `extra` edges to images earlier in the mapper-like growth order.
    #[default]
    Growth,
    /// Each query gets up to `extra` edges among its candidates, in waves by rank.
    Rank,
    /// As `Growth`, but each image tries its earlier partners widest predicted baseline first
    /// (summed triangulation angles along the verified path between them, capped at
    /// [`ANGLE_TARGET_DEG`]) instead of most overlap first: the extra edges widen the spread of
    /// viewing directions.
    Angle,
}

/// The angle densification prefers partners up to this predicted baseline (degrees); beyond it
/// they rank by overlap, since a wider angle buys little accuracy and costs matches.
pub const ANGLE_TARGET_DEG: f64 = 16.0;

/// Growth densification tries at most this many candidates per wanted edge of an image, so an
/// image whose earlier candidates all fail costs a bounded number of RANSACs.
pub const DENSIFY_TRIES_PER_EDGE: usize = 3;

/// Builder settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BuilderConfig {
    /// An edge is kept iff it has more than this many inliers. Default 10 (paper); the `vop` command
    /// uses 15 unless `--paper`, because the built-in F-only verification gives unrelated photos
    /// 11–13 spurious inliers.
    pub min_inliers: usize,
    /// Query order within a round. Default shuffle.
    pub order: VisitOrder,
    /// Seed of the shuffle and of every RANSAC.
    pub seed: u64,
    /// Stop when one component remains. Default true.
    pub early_stop: bool,
    /// Use candidates up to this rank only; `None` = all.
    pub max_rank: Option<usize>,
    /// Edges examined per parallel window (1 = strictly sequential). Default 8.
    pub window: usize,
    /// Densification: extra verified edges per image after connectivity. Default 0.
    pub extra: usize,
    /// Which edges densification adds. Default growth order.
    #[serde(default)]
    pub densify: Densify,
    /// Growth densification goes on adding edges to an image (within its tries) while its edges to
    /// earlier images hold fewer inliers than this in total: a cluster that hangs on weak edges
    /// needs several of them for the mapper to cross. 0 = off. Default 0 (`vop`: 200).
    #[serde(default)]
    pub densify_min_inliers: usize,
    /// Relative floor: an image's floor is at most this many times the inliers of its strongest
    /// verified edge, so photos with few features are not densified as if they had many. 0 = off
    /// (absolute floor only). Default 0.
    #[serde(default)]
    pub densify_relative_floor: f64,
    /// Weak scenes (no initial pair at COLMAP's default criteria, or a median edge below
    /// `weak_inliers` inliers) get this many more densification edges per image, after the
    /// initial-pair search: the mapper's slack is spent where a scene is weak, not on strong
    /// scenes. 0 = off. Default 0 (`vop`: see [`BuilderConfig::recommended`]).
    #[serde(default)]
    pub weak_extra: usize,
    /// A scene whose selected edges' median inlier count is below this is weak (see
    /// `weak_extra`). Default 0 (`vop`: see [`BuilderConfig::recommended`]).
    #[serde(default)]
    pub weak_inliers: usize,
    /// Give up on a query after this many consecutive failures; 0 = never. Default 0.
    pub max_failures: usize,
    /// Bridge rule applies when both components have at least this many images; 0 = off.
    pub bridge_min_size: usize,
    /// Inliers an edge needs to bridge two large components.
    pub bridge_min_inliers: usize,
    /// Pairs (lo, hi) that photo positions say overlap: exempt from the bridge rule, which guards
    /// against a false merge of two scenes that independent evidence rules out here. Not
    /// serialised (derived from the positions in each run).
    #[serde(skip)]
    pub bridge_exempt: std::sync::Arc<HashSet<(usize, usize)>>,
    /// Make sure every component holds a pair an incremental mapper can start from
    /// ([`crate::init_pair`]). `None` = off (default and `--paper`).
    #[serde(default)]
    pub init_pair: Option<InitPairConfig>,
}

impl Default for BuilderConfig {
    fn default() -> Self {
        BuilderConfig {
            min_inliers: 10,
            order: VisitOrder::Shuffle,
            seed: 0,
            early_stop: true,
            max_rank: None,
            window: 8,
            extra: 0,
            densify: Densify::Growth,
            densify_min_inliers: 0,
            densify_relative_floor: 0.0,
            weak_extra: 0,
            weak_inliers: 0,
            max_failures: 0,
            bridge_min_size: 0,
            bridge_min_inliers: 0,
            bridge_exempt: std::sync::Arc::default(),
            init_pair: None,
        }
    }
}

impl BuilderConfig {
    /// The paper-faithful settings: keep an edge with more than 10 inliers, no densification, no
    /// failure bound, no bridge rule (its inlier bar, 40, is recorded but inactive), no initial-pair
    /// search.
    pub fn paper(seed: u64) -> Self {
        BuilderConfig {
            seed,
            bridge_min_inliers: 40,
            ..Default::default()
        }
    }

    /// vop's recommended settings, the `vop` command's defaults; each was chosen from a
    /// measurement in docs/evaluation.md: more than 15 inliers (fewer admitted false pairs on the
    /// mixed folder), one extra edge per image in growth order plus more while its edges hold fewer
    /// than 200 inliers (at most twice its strongest edge), give up on a query after 4 consecutive
    /// failures, a bridge between two components of 5 or more images needs 40 inliers, every
    /// scene gets a start pair for COLMAP's mapper, and a weak scene (no start pair at COLMAP's
    /// default criteria, or a median edge under 100 inliers) one more edge per image.
    pub fn recommended(seed: u64) -> Self {
        BuilderConfig {
            seed,
            min_inliers: 15,
            extra: 1,
            densify_min_inliers: 200,
            densify_relative_floor: 2.0,
            weak_extra: 1,
            weak_inliers: 100,
            max_failures: 4,
            bridge_min_size: 5,
            bridge_min_inliers: 40,
            init_pair: Some(InitPairConfig::default()),
            ..Default::default()
        }
    }

    /// Refuses settings that cannot work, with the setting's name.
    pub fn validate(&self) -> crate::error::Result<()> {
        let bad = |m: &str| Err(crate::GraphError::Invalid(m.to_string()));
        if self.window == 0 {
            return bad("window must be at least 1");
        }
        if self.max_rank == Some(0) {
            return bad("max rank must be at least 1");
        }
        if !(self.densify_relative_floor.is_finite() && self.densify_relative_floor >= 0.0) {
            return bad("densify relative floor must be a number ≥ 0");
        }
        if let Some(ic) = &self.init_pair {
            let c = &ic.criteria;
            if !(c.min_tri_angle_deg.is_finite() && (0.0..180.0).contains(&c.min_tri_angle_deg)) {
                return bad("initial-pair angle must be in [0, 180) degrees");
            }
            if !(0.0..=1.0).contains(&c.max_forward_motion) {
                return bad("initial-pair forward motion must be in [0, 1]");
            }
        }
        Ok(())
    }
}

/// What happened to one candidate edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    /// Both ends already in one component: no RANSAC.
    Skipped,
    /// Verified with enough inliers; components joined.
    Accepted,
    /// Verified, too few inliers.
    Failed,
    /// The same pair was verified before (other direction / other rank): result reused.
    Repeated,
    /// Enough inliers, but rejected by the bridge rule.
    BridgeRejected,
    /// The query had given up after `max_failures` consecutive failures.
    GaveUp,
    /// Verification raised an error (unreadable image).
    Error,
}

/// One processed candidate edge, in processing order.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProcessedEdge {
    /// Query image.
    pub a: usize,
    /// Candidate image.
    pub b: usize,
    /// Candidate rank.
    pub rank: usize,
    /// Predicted score.
    pub score: f32,
    /// What happened.
    pub outcome: Outcome,
    /// Inliers, when verified.
    pub inliers: Option<usize>,
    /// Number of components after this edge.
    pub components: usize,
}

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

/// Counters of a build (all in the JSON report).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct BuildStats {
    /// Images.
    pub images: usize,
    /// Candidate edges in the visiting sequence.
    pub candidate_edges: usize,
    /// Edges processed before stopping (1-based index of the last processed edge).
    pub processed: usize,
    /// Skipped without RANSAC (same component).
    pub skipped: usize,
    /// Accepted edges.
    pub successful: usize,
    /// Verified and failed.
    pub failed: usize,
    /// Reused an earlier verification of the same pair.
    pub repeated: usize,
    /// Rejected by the bridge rule.
    pub bridge_rejected: usize,
    /// Not tried because the query gave up.
    pub gave_up: usize,
    /// Verification errors.
    pub errors: usize,
    /// RANSACs actually run while building (including speculative ones).
    pub ransac_runs: usize,
    /// Speculative RANSACs whose result was not needed.
    pub speculative_wasted: usize,
    /// RANSACs a "verify every candidate" scheme would run (distinct unordered pairs).
    pub naive_ransacs: usize,
    /// Components at the end (before densification, which never merges).
    pub components: usize,
    /// Largest component size.
    pub max_component: usize,
    /// Number of components after each processed edge (paper Fig. 5).
    pub curve: Vec<usize>,
    /// Densification: pairs verified.
    pub densify_ransacs: usize,
    /// Densification: edges added.
    pub densify_added: usize,
    /// Initial-pair search: RANSACs run.
    #[serde(default)]
    pub init_ransacs: usize,
    /// Initial-pair search: edges added (verified earlier or by the search).
    #[serde(default)]
    pub init_added: usize,
    /// Components of ≥ 2 images left without a pair that meets the mapper's start criteria.
    #[serde(default)]
    pub init_missing: usize,
}

impl BuildStats {
    /// Percentages of skipped / successful / failed among processed edges.
    pub fn percentages(&self) -> (f64, f64, f64) {
        let p = self.processed.max(1) as f64;
        (
            100.0 * self.skipped as f64 / p,
            100.0 * self.successful as f64 / p,
            100.0 * (self.failed + self.bridge_rejected) as f64 / p,
        )
    }
}

/// Everything the builder produced.
#[derive(Debug, Clone, Default)]
pub struct BuildResult {
    /// Processed edges in order.
    pub processed: Vec<ProcessedEdge>,
    /// Spanning-forest edges (accepted by the union-find rounds).
    pub tree_edges: Vec<GraphEdge>,
    /// Densification edges.
    pub extra_edges: Vec<GraphEdge>,
    /// Edges added so that a component has an initial pair for the mapper.
    pub init_edges: Vec<GraphEdge>,
    /// The initial pair of every component of ≥ 2 images, when the search is on.
    pub inits: Vec<ComponentInit>,
    /// Every verification run, by unordered pair (lo, hi); errors as strings.
    pub verifications: BTreeMap<(usize, usize), Result<Verification, VerifyFailure>>,
    /// Final components (image positions), largest first, members ascending.
    pub components: Vec<Vec<usize>>,
    /// Pairs the verifier has no result for yet (a [`crate::verify::RecordedVerifier`] over
    /// verifications made elsewhere): the build stopped at the first step that needs them, so the
    /// rest of this result is partial. Verify these pairs, add the results and build again; the
    /// build is complete, and equal to one with the verifier in-process, when this is empty.
    pub pending: Vec<(usize, usize)>,
    /// Counters.
    pub stats: BuildStats,
}

impl BuildResult {
    /// All output edges: tree, densification, then initial-pair edges.
    pub fn edges(&self) -> impl Iterator<Item = &GraphEdge> {
        self.tree_edges
            .iter()
            .chain(&self.extra_edges)
            .chain(&self.init_edges)
    }
}

struct Step {
    a: usize,
    b: usize,
    rank: usize,
    score: f32,
}

fn key(a: usize, b: usize) -> (usize, usize) {
    (a.min(b), a.max(b))
}

/// Each query's candidates `(rank, db, score)`, ranks ascending; self-pairs and unknown images dropped.
fn by_query(cands: &CandidateList) -> Vec<Vec<(usize, usize, f32)>> {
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

/// The fixed visiting sequence: rank 1 of every query, then rank 2, …
fn sequence(cands: &CandidateList, cfg: &BuilderConfig) -> Vec<Step> {
    let n = cands.names.len();
    let by_query = by_query(cands);
    let max_rank = by_query.iter().map(std::vec::Vec::len).max().unwrap_or(0);
    let max_rank = cfg.max_rank.map_or(max_rank, |m| m.min(max_rank));
    let mut queries: Vec<usize> = (0..n).collect();
    queries.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed));
    let mut seq = Vec::new();
    for r in 0..max_rank {
        let mut round: Vec<Step> = queries
            .iter()
            .filter_map(|&q| {
                by_query[q].get(r).map(|&(rank, db, score)| Step {
                    a: q,
                    b: db,
                    rank,
                    score,
                })
            })
            .collect();
        if cfg.order == VisitOrder::Score {
            round.sort_by(|x, y| y.score.total_cmp(&x.score).then(x.a.cmp(&y.a)));
        }
        seq.extend(round);
    }
    seq
}

/// Every verification of a build, by unordered pair (lo, hi); errors as strings.
pub(crate) type Cache = BTreeMap<(usize, usize), Result<Verification, VerifyFailure>>;

/// The successful verification of pair `k` (lo, hi) in `cache`, if any.
pub(crate) fn verified(cache: &Cache, k: (usize, usize)) -> Option<&Verification> {
    match cache.get(&k) {
        Some(Ok(v)) => Some(v),
        _ => None,
    }
}

/// Verifies, in parallel, every pair of `pairs` that `cache` does not hold yet (each once) and
/// records the results; returns the pairs verified now, in first-occurrence order. Results depend
/// only on the pair and the seed, so the order of verification does not matter.
///
/// When the verifier has no result yet for some of them ([`GraphError::NotVerified`]), nothing
/// is recorded and those pairs come back as [`Pending`]: the caller stops the build there.
fn verify_uncached(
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
    let results: Vec<_> = todo
        .par_iter()
        .map(|&(a, b)| verifier.verify(a, b, pair_seed(seed, a, b)))
        .collect::<Vec<_>>();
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
struct Pending(Vec<(usize, usize)>);

/// Builds the verified pose graph from ranked candidates. With a verifier that lacks some
/// results (verification done elsewhere), the result is partial and lists the pairs it needs
/// in [`BuildResult::pending`].
pub fn build(cands: &CandidateList, verifier: &dyn Verifier, cfg: &BuilderConfig) -> BuildResult {
    let mut res = BuildResult::default();
    if let Err(Pending(pairs)) = build_into(cands, verifier, cfg, &mut res) {
        res.pending = pairs;
    }
    res
}

fn build_into(
    cands: &CandidateList,
    verifier: &dyn Verifier,
    cfg: &BuilderConfig,
    res: &mut BuildResult,
) -> Result<(), Pending> {
    let n = cands.names.len();
    let seq = sequence(cands, cfg);
    let mut uf = UnionFind::<usize>::new(n);
    let mut size = vec![1usize; n];
    let mut components = n;
    let mut cache: Cache = BTreeMap::new();
    let mut used: HashSet<(usize, usize)> = HashSet::new();
    let mut fails_in_row = vec![0usize; n];
    let st = &mut res.stats;
    st.images = n;
    st.candidate_edges = seq.len();
    st.naive_ransacs = seq
        .iter()
        .map(|s| key(s.a, s.b))
        .collect::<HashSet<_>>()
        .len();
    let window = cfg.window.max(1);
    let gave_up = |f: &[usize], q: usize| cfg.max_failures > 0 && f[q] >= cfg.max_failures;
    let mut i = 0;
    'outer: while i < seq.len() {
        if cfg.early_stop && components <= 1 {
            break;
        }
        let end = (i + window).min(seq.len());
        // Edges of the window that may still need a RANSAC given the current state.
        let wanted: Vec<(usize, usize)> = seq[i..end]
            .iter()
            .filter(|s| uf.find(s.a) != uf.find(s.b) && !gave_up(&fails_in_row, s.a))
            .map(|s| key(s.a, s.b))
            .collect();
        let fresh: HashSet<(usize, usize)> =
            verify_uncached(verifier, &mut cache, wanted, cfg.seed)?
                .into_iter()
                .collect();
        st.ransac_runs += fresh.len();
        for s in &seq[i..end] {
            if cfg.early_stop && components <= 1 {
                break 'outer;
            }
            let k = key(s.a, s.b);
            let (ra, rb) = (uf.find(s.a), uf.find(s.b));
            let mut inliers = None;
            let outcome = if ra == rb {
                Outcome::Skipped
            } else if gave_up(&fails_in_row, s.a) {
                Outcome::GaveUp
            } else {
                let first_use = used.insert(k);
                match cache.get(&k) {
                    Some(Ok(v)) => {
                        inliers = Some(v.inliers);
                        if !first_use && v.inliers <= cfg.min_inliers {
                            Outcome::Repeated
                        } else if v.inliers <= cfg.min_inliers {
                            fails_in_row[s.a] += 1;
                            Outcome::Failed
                        } else if cfg.bridge_min_size > 0
                            && !cfg.bridge_exempt.contains(&k)
                            && size[ra] >= cfg.bridge_min_size
                            && size[rb] >= cfg.bridge_min_size
                            && v.inliers < cfg.bridge_min_inliers
                        {
                            Outcome::BridgeRejected
                        } else {
                            uf.union(ra, rb);
                            let root = uf.find(ra);
                            let merged = size[ra] + size[rb];
                            size[root] = merged;
                            components -= 1;
                            fails_in_row[s.a] = 0;
                            res.tree_edges.push(GraphEdge {
                                a: k.0,
                                b: k.1,
                                inliers: v.inliers,
                            });
                            Outcome::Accepted
                        }
                    }
                    Some(Err(_)) | None => Outcome::Error,
                }
            };
            match outcome {
                Outcome::Skipped => st.skipped += 1,
                Outcome::Accepted => st.successful += 1,
                Outcome::Failed => st.failed += 1,
                Outcome::Repeated => st.repeated += 1,
                Outcome::BridgeRejected => st.bridge_rejected += 1,
                Outcome::GaveUp => st.gave_up += 1,
                Outcome::Error => st.errors += 1,
            }
            st.curve.push(components);
            res.processed.push(ProcessedEdge {
                a: s.a,
                b: s.b,
                rank: s.rank,
                score: s.score,
                outcome,
                inliers,
                components,
            });
        }
        st.speculative_wasted += fresh.iter().filter(|k| !used.contains(k)).count();
        i = end;
    }
    st.processed = res.processed.len();
    st.components = components;
    if cfg.extra > 0 {
        match cfg.densify {
            Densify::Growth | Densify::Angle => {
                let all = |_: usize| Some(cfg.extra);
                densify_growth(cands, verifier, cfg, &all, &mut uf, &mut cache, res)?;
            }
            Densify::Rank => densify(cands, verifier, cfg, &mut uf, &mut cache, res)?,
        }
    }
    let mut groups: HashMap<usize, Vec<usize>> = HashMap::new();
    for v in 0..n {
        groups.entry(uf.find(v)).or_default().push(v);
    }
    let mut comps: Vec<Vec<usize>> = groups.into_values().collect();
    comps.sort_by(|x, y| y.len().cmp(&x.len()).then(x[0].cmp(&y[0])));
    res.stats.max_component = comps.first().map_or(0, std::vec::Vec::len);
    if let Some(ic) = &cfg.init_pair {
        ensure_initial_pairs(cands, verifier, cfg, ic, &comps, &mut cache, res)?;
    }
    if cfg.weak_extra > 0 && cfg.densify != Densify::Rank {
        let weak = weak_images(n, cfg, &comps, res);
        if weak.iter().any(|&w| w) {
            let want = |x: usize| weak[x].then_some(cfg.extra + cfg.weak_extra);
            densify_growth(cands, verifier, cfg, &want, &mut uf, &mut cache, res)?;
        }
    }
    res.components = comps;
    res.verifications = cache;
    Ok(())
}

/// The initial-pair search ([`crate::init_pair`]) over every component of ≥ 2 images. A
/// component's search reads only its own edges and candidates, so components are independent.
/// The search stops at the first pair that meets the default criteria; otherwise, after its
/// budget, the best pair at the lowest relaxation step COLMAP would reach is used.
fn ensure_initial_pairs(
    cands: &CandidateList,
    verifier: &dyn Verifier,
    cfg: &BuilderConfig,
    ic: &InitPairConfig,
    comps: &[Vec<usize>],
    cache: &mut Cache,
    res: &mut BuildResult,
) -> Result<(), Pending> {
    let crit = &ic.criteria;
    let by_query = by_query(cands);
    let by_query = &by_query;
    for comp in comps.iter().filter(|c| c.len() >= 2) {
        let members: HashSet<usize> = comp.iter().copied().collect();
        let all: Vec<GraphEdge> = res.edges().copied().collect();
        let edges = component_edges(&all, &members);
        let strict = |found: Option<((usize, usize), usize)>| found.is_some_and(|f| f.1 == 0);
        // Pairs the search examined, and where each came from. A pair verified earlier in the
        // run costs no RANSAC but counts against the budget like any other, so the outcome does
        // not depend on what the builder's window verified speculatively.
        let mut examined: Vec<((usize, usize), InitSource)> = Vec::new();
        let mut ransacs = 0;
        // Verifications of the selected edges do not change during the search.
        let in_selected = best_qualifying(crit, cache, edges.iter().copied());
        if !strict(in_selected) {
            // Ranking candidates inside the component, rank waves over its queries.
            let depth = comp.iter().map(|&q| by_query[q].len()).max().unwrap_or(0);
            let ranking: Vec<(usize, usize)> = (0..depth)
                .flat_map(|r| {
                    comp.iter()
                        .filter_map(move |&q| by_query[q].get(r).map(|&(_, d, _)| (q, d)))
                })
                .filter(|(_, d)| members.contains(d))
                .map(|(q, d)| key(q, d))
                .collect();
            let estimates = transitive_estimates(&edges, cache, ic.max_track_len);
            let todo = search_candidates(ic, &estimates, &ranking, &edges);
            for wave in todo.chunks(ic.wave.max(1)) {
                if examined.len() >= ic.max_ransacs {
                    break;
                }
                let wave = &wave[..wave.len().min(ic.max_ransacs - examined.len())];
                for &(k, src) in wave {
                    let src = if cache.contains_key(&k) {
                        InitSource::Verified
                    } else {
                        src
                    };
                    examined.push((k, src));
                }
                ransacs +=
                    verify_uncached(verifier, cache, wave.iter().map(|w| w.0), cfg.seed)?.len();
                if strict(best_qualifying(crit, cache, wave.iter().map(|w| w.0))) {
                    break;
                }
            }
        }
        res.stats.init_ransacs += ransacs;
        // The best start among the selected edges, unless an examined pair is at a lower step.
        let in_search = best_qualifying(crit, cache, examined.iter().map(|e| e.0));
        let found = match (in_selected, in_search) {
            (Some(s), Some(a)) if a.1 < s.1 => Some((a, false)),
            (Some(s), _) => Some((s, true)),
            (None, Some(a)) => Some((a, false)),
            (None, None) => None,
        };
        let searched: HashMap<(usize, usize), InitSource> = examined.into_iter().collect();
        let mut record = ComponentInit {
            first_image: comp[0],
            size: comp.len(),
            pair: None,
            inliers: None,
            tri_angle_deg: None,
            forward_motion: None,
            relaxation: None,
            source: None,
            ransacs,
            mapper_hint: None,
            angle_histogram: Vec::new(),
        };
        let mut selected = edges.clone();
        if let Some(((k, level), is_selected)) = found {
            let v = verified(cache, k);
            let source = if is_selected {
                InitSource::Selected
            } else {
                searched.get(&k).copied().unwrap_or(InitSource::Verified)
            };
            if !is_selected {
                if let Some(v) = v {
                    res.init_edges.push(GraphEdge {
                        a: k.0,
                        b: k.1,
                        inliers: v.inliers,
                    });
                    res.stats.init_added += 1;
                    selected.push(k);
                }
            }
            record.pair = Some(k);
            record.inliers = v.map(|v| v.inliers);
            record.tri_angle_deg = v.and_then(Verification::tri_angle_deg);
            record.forward_motion = v.and_then(|v| v.pose.as_ref().map(|p| p.forward_motion));
            record.relaxation = Some(level);
            record.source = Some(source);
        } else {
            res.stats.init_missing += 1;
            let pool = edges.iter().copied().chain(searched.keys().copied());
            record.mapper_hint = mapper_hint(crit, cache, pool, cfg.min_inliers);
        }
        let angles: Vec<f64> = selected
            .iter()
            .filter_map(|&k| verified(cache, k).and_then(Verification::tri_angle_deg))
            .collect();
        record.angle_histogram = angle_histogram(angles);
        res.inits.push(record);
    }
    Ok(())
}

/// Images of weak scenes ([`BuilderConfig::weak_extra`]): a component of ≥ 2 images whose
/// initial pair needs COLMAP's relaxed criteria or has none (recorded by the initial-pair search;
/// without the search, unknown, so not weak on that count), or whose selected edges' median
/// inliers fall below `weak_inliers`. Both say the mapper will have little to start and grow from.
fn weak_images(
    n: usize,
    cfg: &BuilderConfig,
    comps: &[Vec<usize>],
    res: &BuildResult,
) -> Vec<bool> {
    let mut weak = vec![false; n];
    let mut comp_of = vec![usize::MAX; n];
    for (c, members) in comps.iter().enumerate() {
        for &v in members {
            comp_of[v] = c;
        }
    }
    let mut inliers: Vec<Vec<usize>> = vec![Vec::new(); comps.len()];
    for e in res.edges() {
        inliers[comp_of[e.a]].push(e.inliers);
    }
    for (c, members) in comps.iter().enumerate().filter(|(_, m)| m.len() >= 2) {
        let init = res.inits.iter().find(|i| i.first_image == members[0]);
        let no_strict_start = init.is_some_and(|i| i.relaxation != Some(0));
        let mut edge_inliers = std::mem::take(&mut inliers[c]);
        edge_inliers.sort_unstable();
        let median = edge_inliers
            .get(edge_inliers.len() / 2)
            .copied()
            .unwrap_or(0);
        if no_strict_start || median < cfg.weak_inliers {
            for &v in members {
                weak[v] = true;
            }
        }
    }
    weak
}

/// Each image's position in the growth order of its component, `None` for singletons: Prim over
/// the spanning-forest edges, most inliers first, starting at the lower end of the component's
/// strongest edge (an incremental mapper starts from a well-matched pair and adds the image that
/// sees most of what it has).
fn growth_order(n: usize, tree: &[GraphEdge]) -> Vec<Option<usize>> {
    use std::cmp::Reverse;
    let mut adj: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
    for e in tree {
        adj[e.a].push((e.inliers, e.b));
        adj[e.b].push((e.inliers, e.a));
    }
    let mut starts: Vec<&GraphEdge> = tree.iter().collect();
    starts.sort_by_key(|e| (Reverse(e.inliers), e.a, e.b));
    let mut pos = vec![None; n];
    let mut next = 0;
    for s in starts {
        if pos[s.a].is_some() {
            continue;
        }
        let mut heap = std::collections::BinaryHeap::new();
        heap.push((usize::MAX, Reverse(s.a)));
        while let Some((_, Reverse(v))) = heap.pop() {
            if pos[v].is_some() {
                continue;
            }
            pos[v] = Some(next);
            next += 1;
            for &(w, u) in &adj[v] {
                if pos[u].is_none() {
                    heap.push((w, Reverse(u)));
                }
            }
        }
    }
    pos
}

/// Growth densification ([`Densify::Growth`]): in waves, every image that still has fewer than
/// `1 + extra` verified edges to images earlier in the growth order, or whose edges to them hold
/// fewer than `densify_min_inliers` inliers, tries its next such candidate (either direction of the
/// candidate list, best rank first), at most [`DENSIFY_TRIES_PER_EDGE`] per wanted edge. An
/// image's partners all lie before it, so the images of a wave are independent and the result
/// does not depend on the thread count.
fn densify_growth(
    cands: &CandidateList,
    verifier: &dyn Verifier,
    cfg: &BuilderConfig,
    extra_of: &dyn Fn(usize) -> Option<usize>,
    uf: &mut UnionFind<usize>,
    cache: &mut Cache,
    res: &mut BuildResult,
) -> Result<(), Pending> {
    let n = cands.names.len();
    let pos = growth_order(n, &res.tree_edges);
    let earlier = |x: usize, d: usize| matches!((pos[x], pos[d]), (Some(px), Some(pd)) if pd < px);
    let later_of = |(a, b): (usize, usize)| if earlier(a, b) { a } else { b };
    let mut have: HashSet<(usize, usize)> = res.edges().map(|e| (e.a, e.b)).collect();
    // Partners before each image, best rank over both directions first.
    let mut partners: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
    for c in &cands.pairs {
        let (q, d) = (c.query, c.db);
        if q >= n || d >= n || q == d || uf.find(q) != uf.find(d) {
            continue;
        }
        let (x, y) = if earlier(q, d) { (q, d) } else { (d, q) };
        if earlier(x, y) && !have.contains(&key(x, y)) {
            partners[x].push((c.rank, y));
        }
    }
    for p in &mut partners {
        p.sort_by_key(|&(rank, y)| (y, rank));
        p.dedup_by_key(|e| e.1);
        p.sort_unstable();
    }
    if cfg.densify == Densify::Angle {
        let baseline = tree_path_angles(n, &res.tree_edges, cache);
        for (x, p) in partners.iter_mut().enumerate() {
            // Widest predicted baseline (capped) first, then rank; unknown angles count as 0.
            let score = |y: usize| {
                let a = baseline[x].get(&y).copied().unwrap_or(0.0);
                (a.min(ANGLE_TARGET_DEG) * 1000.0).round() as i64
            };
            p.sort_by_key(|&(rank, y)| (std::cmp::Reverse(score(y)), rank, y));
        }
    }
    let mut back = vec![0usize; n];
    let mut back_inl = vec![0usize; n];
    // Strongest verified edge of each image (either direction): what the image can give.
    let mut best = vec![0usize; n];
    // Every edge so far counts (a second pass for weak scenes sees the first pass's edges).
    for e in res.edges() {
        let later = later_of((e.a, e.b));
        back[later] += 1;
        back_inl[later] += e.inliers;
        best[e.a] = best[e.a].max(e.inliers);
        best[e.b] = best[e.b].max(e.inliers);
    }
    let floor: Vec<usize> = best
        .iter()
        .map(|&b| {
            if cfg.densify_relative_floor > 0.0 {
                let rel = (cfg.densify_relative_floor * b as f64).round() as usize;
                cfg.densify_min_inliers.min(rel)
            } else {
                cfg.densify_min_inliers
            }
        })
        .collect();
    let max_tries =
        |extra: usize| (extra + usize::from(cfg.densify_min_inliers > 0)) * DENSIFY_TRIES_PER_EDGE;
    let wants = |x: usize, extra: usize, back: &[usize], inl: &[usize]| {
        back[x] > 0 && (back[x] < 1 + extra || inl[x] < floor[x])
    };
    // A pair the builder already verified (possibly speculatively) counts as a try like any
    // other, so the decisions do not depend on the builder's window.
    let mut next = vec![0usize; n];
    loop {
        let mut wave = Vec::new();
        for x in 0..n {
            let Some(extra) = extra_of(x) else { continue };
            if wants(x, extra, &back, &back_inl)
                && next[x] < max_tries(extra).min(partners[x].len())
            {
                wave.push(key(x, partners[x][next[x]].1));
                next[x] += 1;
            }
        }
        if wave.is_empty() {
            break;
        }
        res.stats.densify_ransacs +=
            verify_uncached(verifier, cache, wave.clone(), cfg.seed)?.len();
        for k in wave {
            if let Some(Ok(v)) = cache.get(&k) {
                if v.inliers > cfg.min_inliers && have.insert(k) {
                    let later = later_of(k);
                    back[later] += 1;
                    back_inl[later] += v.inliers;
                    res.extra_edges.push(GraphEdge {
                        a: k.0,
                        b: k.1,
                        inliers: v.inliers,
                    });
                }
            }
        }
    }
    res.stats.densify_added = res.extra_edges.len();
    Ok(())
}

/// Predicted baseline between images of one tree: for every image, the sum of the median
/// triangulation angles of the verified edges along the tree path to each other image of its
/// component (an upper bound of the pair's angle by the triangle inequality on the viewing rays,
/// equal for collinear motion). Paths longer than [`ANGLE_PATH_HOPS`] are not followed.
fn tree_path_angles(n: usize, tree: &[GraphEdge], cache: &Cache) -> Vec<HashMap<usize, f64>> {
    let mut adj: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
    for e in tree {
        let a = verified(cache, (e.a, e.b))
            .and_then(Verification::tri_angle_deg)
            .unwrap_or(0.0);
        adj[e.a].push((e.b, a));
        adj[e.b].push((e.a, a));
    }
    (0..n)
        .map(|src| {
            let mut seen: HashMap<usize, (f64, usize)> = HashMap::from([(src, (0.0, 0))]);
            let mut queue = std::collections::VecDeque::from([src]);
            while let Some(u) = queue.pop_front() {
                let (sum, hops) = seen[&u];
                if hops >= ANGLE_PATH_HOPS {
                    continue;
                }
                for &(w, a) in &adj[u] {
                    if let std::collections::hash_map::Entry::Vacant(e) = seen.entry(w) {
                        e.insert((sum + a, hops + 1));
                        queue.push_back(w);
                    }
                }
            }
            seen.into_iter().map(|(k, v)| (k, v.0)).collect()
        })
        .collect()
}

/// Tree paths followed by [`tree_path_angles`].
const ANGLE_PATH_HOPS: usize = 4;

/// Rank densification ([`Densify::Rank`]): adds up to `cfg.extra` verified edges per image among
/// its candidates, in waves by rank, never across components and never a pair that failed.
fn densify(
    cands: &CandidateList,
    verifier: &dyn Verifier,
    cfg: &BuilderConfig,
    uf: &mut UnionFind<usize>,
    cache: &mut Cache,
    res: &mut BuildResult,
) -> Result<(), Pending> {
    let n = cands.names.len();
    let by_query = by_query(cands);
    let mut have: HashSet<(usize, usize)> = res.edges().map(|e| (e.a, e.b)).collect();
    let mut added = vec![0usize; n];
    let max_rank = by_query.iter().map(std::vec::Vec::len).max().unwrap_or(0);
    for r in 0..max_rank {
        let wave: Vec<(usize, usize)> = (0..n)
            .filter(|&q| added[q] < cfg.extra)
            .filter_map(|q| by_query[q].get(r).map(|&(_, d, _)| (q, d)))
            .filter(|&(q, d)| uf.find(q) == uf.find(d) && !have.contains(&key(q, d)))
            .filter(|&(q, d)| match cache.get(&key(q, d)) {
                Some(Ok(v)) => v.inliers > cfg.min_inliers,
                Some(Err(_)) => false,
                None => true,
            })
            .collect();
        let keys = wave.iter().map(|&(q, d)| key(q, d));
        res.stats.densify_ransacs += verify_uncached(verifier, cache, keys, cfg.seed)?.len();
        for (q, d) in wave {
            let k = key(q, d);
            if have.contains(&k) {
                continue;
            }
            if let Some(Ok(v)) = cache.get(&k) {
                if v.inliers > cfg.min_inliers {
                    have.insert(k);
                    added[q] += 1;
                    res.extra_edges.push(GraphEdge {
                        a: k.0,
                        b: k.1,
                        inliers: v.inliers,
                    });
                }
            }
        }
    }
    res.stats.densify_added = res.extra_edges.len();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::verify::ReplayVerifier;
    use vop_score::candidates::Candidate;

    fn list(n: usize, pairs: &[(usize, usize, usize)]) -> CandidateList {
        CandidateList {
            names: (0..n).map(|i| format!("i{i}")).collect(),
            pairs: pairs
                .iter()
                .map(|&(q, d, rank)| Candidate {
                    query: q,
                    db: d,
                    score: 1.0 / rank as f32,
                    rank,
                })
                .collect(),
            settings: serde_json::Value::Null,
        }
    }

    fn replay(counts: &[((usize, usize), usize)]) -> ReplayVerifier {
        ReplayVerifier::from_counts(counts.iter().map(|&(k, v)| (key(k.0, k.1), v)).collect())
    }

    /// Scene A = {0,1,2,3}: a forward-motion chain (rank 1, 300 inliers, 2°). Its rank-3
    /// candidates 0–2 (pure rotation: 400 inliers, 0.3°) and 0–3 (150 inliers, 20°).
    /// Scene B = {4,5}: one pair at 120 inliers and 25°, already a start. `more` candidates.
    fn start_search_scene(more: &[(usize, usize, usize)]) -> (CandidateList, ReplayVerifier) {
        let mut pairs = vec![
            (0, 1, 1),
            (1, 2, 1),
            (2, 3, 1),
            (4, 5, 1),
            (0, 2, 2),
            (0, 3, 3),
            (3, 4, 4),
        ];
        pairs.extend_from_slice(more);
        let v = replay(&[
            ((0, 1), 300),
            ((1, 2), 300),
            ((2, 3), 300),
            ((4, 5), 120),
            ((0, 2), 400),
            ((0, 3), 150),
        ])
        .with_geometry((0, 1), 2.0, 0.99)
        .with_geometry((1, 2), 2.0, 0.99)
        .with_geometry((2, 3), 2.0, 0.99)
        .with_geometry((4, 5), 25.0, 0.3)
        .with_geometry((0, 2), 0.3, 0.5)
        .with_geometry((0, 3), 20.0, 0.6);
        (list(6, &pairs), v)
    }

    #[test]
    fn hand_made_sequence_of_skips_and_verifications() {
        // 4 images. Rank 1: 0→1 (ok), 1→0 (same comp: skip), 2→3 (fails), 3→2 (repeated).
        // Rank 2: 0→2 (ok, joins {0,1} and {2}), 1→3 (ok, joins 3), then everything is one.
        let cands = list(
            4,
            &[
                (0, 1, 1),
                (1, 0, 1),
                (2, 3, 1),
                (3, 2, 1),
                (0, 2, 2),
                (1, 3, 2),
                (2, 0, 2),
                (3, 1, 2),
            ],
        );
        let v = replay(&[((0, 1), 50), ((2, 3), 5), ((0, 2), 30), ((1, 3), 11)]);
        let mut cfg = BuilderConfig::paper(0);
        cfg.order = VisitOrder::Score; // equal scores within a round → query order 0,1,2,3
        for window in [1, 3, 16] {
            cfg.window = window;
            let r = build(&cands, &v, &cfg);
            let got: Vec<_> = r.processed.iter().map(|e| (e.a, e.b, e.outcome)).collect();
            assert_eq!(
                got,
                vec![
                    (0, 1, Outcome::Accepted),
                    (1, 0, Outcome::Skipped),
                    (2, 3, Outcome::Failed),
                    (3, 2, Outcome::Repeated),
                    (0, 2, Outcome::Accepted),
                    (1, 3, Outcome::Accepted),
                ],
                "window {window}"
            );
            assert_eq!(r.stats.curve, vec![3, 3, 3, 3, 2, 1]);
            assert_eq!(r.components, vec![vec![0, 1, 2, 3]]);
            assert_eq!(r.stats.processed, 6, "early stop after the last join");
            assert_eq!(r.stats.naive_ransacs, 4);
        }
        // Strictly sequential: exactly 4 RANSACs (0-1, 2-3, 0-2, 1-3), none wasted.
        cfg.window = 1;
        let r = build(&cands, &v, &cfg);
        assert_eq!((r.stats.ransac_runs, r.stats.speculative_wasted), (4, 0));
    }

    #[test]
    fn separate_scenes_stay_apart_and_densify_within() {
        // Scene A = {0,1,2}, scene B = {3,4}; one cross candidate 2→3 fails.
        let cands = list(
            5,
            &[
                (0, 1, 1),
                (1, 2, 1),
                (2, 3, 1),
                (3, 4, 1),
                (4, 3, 1),
                (0, 2, 2),
                (2, 0, 2),
                (3, 2, 2),
            ],
        );
        let v = replay(&[((0, 1), 40), ((1, 2), 40), ((3, 4), 40), ((0, 2), 25)]);
        let mut cfg = BuilderConfig::paper(3);
        cfg.extra = 2;
        for mode in [Densify::Rank, Densify::Growth] {
            cfg.densify = mode;
            let r = build(&cands, &v, &cfg);
            assert_eq!(r.components, vec![vec![0, 1, 2], vec![3, 4]]);
            assert_eq!(
                r.extra_edges,
                vec![GraphEdge {
                    a: 0,
                    b: 2,
                    inliers: 25
                }],
                "{mode:?}"
            );
            assert!(
                r.edges().all(|e| (e.a < 3) == (e.b < 3)),
                "no edge across scenes"
            );
        }
    }

    #[test]
    fn weak_scenes_get_more_edges_and_strong_ones_none() {
        // Scene A = {0..4}, every pair 300 inliers (strong); scene B = {5..9}, every pair 40
        // (median below weak_inliers). Candidates: every pair of a scene, by image distance.
        let mut pairs = Vec::new();
        let mut known = Vec::new();
        for base in [0, 5] {
            for q in base..base + 5 {
                for (r, d) in (base..base + 5).filter(|&d| d != q).enumerate() {
                    pairs.push((q, d, r + 1));
                }
                for d in q + 1..base + 5 {
                    known.push(((q, d), if base == 0 { 300 } else { 40 }));
                }
            }
        }
        let cands = list(10, &pairs);
        let v = replay(&known);
        let mut cfg = BuilderConfig::paper(0);
        cfg.extra = 1;
        let plain = build(&cands, &v, &cfg);
        cfg.weak_extra = 1;
        cfg.weak_inliers = 100;
        let weak = build(&cands, &v, &cfg);
        let in_scene =
            |r: &BuildResult, lo: usize| r.edges().filter(|e| (lo..lo + 5).contains(&e.a)).count();
        assert_eq!(
            in_scene(&weak, 0),
            in_scene(&plain, 0),
            "the strong scene gains nothing"
        );
        assert!(
            in_scene(&weak, 5) > in_scene(&plain, 5),
            "weak {} vs plain {}",
            in_scene(&weak, 5),
            in_scene(&plain, 5)
        );
        // Each weak image after the first two of its growth order now has 3 earlier partners.
        let pos = growth_order(10, &weak.tree_edges);
        for x in 5..10 {
            let back = weak
                .edges()
                .filter(|e| {
                    (e.a == x || e.b == x) && pos[if e.a == x { e.b } else { e.a }] < pos[x]
                })
                .count();
            let p = pos[x].unwrap() - pos[5..10].iter().flatten().min().unwrap();
            assert_eq!(back, p.min(3), "image {x}");
        }
        assert_eq!(weak.components, plain.components);
    }

    #[test]
    fn growth_order_follows_the_strongest_tree_edges() {
        // Tree 0-1 (100), 1-2 (30), 1-3 (80), 3-4 (60): Prim from 0 takes 1, then 3 (80) before
        // 2 (30), then 4 (60) before 2.
        let e = |a, b, inliers| GraphEdge { a, b, inliers };
        let tree = [e(1, 2, 30), e(3, 4, 60), e(0, 1, 100), e(1, 3, 80)];
        let pos = growth_order(6, &tree);
        assert_eq!(pos, vec![Some(0), Some(1), Some(4), Some(2), Some(3), None]);
    }

    #[test]
    fn growth_densification_links_each_image_to_two_earlier_ones() {
        // Chain 0-1-2-3-4 from rank 1 (inliers falling along it, so growth order = 0,1,2,3,4).
        // Earlier partners: 2: {0}; 3: {1 (fails), 0}; 4: {2, 0}. Image 5 hangs on 4 and has
        // five earlier candidates that all fail: it may try only DENSIFY_TRIES_PER_EDGE of them.
        let mut pairs = vec![(0, 1, 1), (1, 2, 1), (2, 3, 1), (3, 4, 1), (5, 4, 1)];
        pairs.extend([(2, 0, 2), (3, 1, 2), (4, 2, 2), (3, 0, 3), (4, 0, 3)]);
        pairs.extend((0..4).map(|d| (5, d, 2 + d)));
        let cands = list(6, &pairs);
        let v = replay(&[
            ((0, 1), 100),
            ((1, 2), 80),
            ((2, 3), 60),
            ((3, 4), 40),
            ((4, 5), 35),
            ((0, 2), 30),
            ((1, 3), 5),
            ((2, 4), 25),
            ((0, 3), 20),
            ((0, 4), 50),
        ]);
        let mut cfg = BuilderConfig::paper(0);
        cfg.order = VisitOrder::Score;
        cfg.extra = 1;
        for window in [1, 8] {
            cfg.window = window;
            let r = build(&cands, &v, &cfg);
            let got: Vec<_> = r.extra_edges.iter().map(|e| (e.a, e.b)).collect();
            // Wave 1: 2→0 ok, 3→1 fails, 4→2 ok (rank 2 before 0's rank 3), 5→0 fails;
            // wave 2: 3→0 ok, 5→1 fails; wave 3: 5→2 fails, and 5 has used its tries.
            assert_eq!(got, vec![(0, 2), (2, 4), (0, 3)], "window {window}");
            // Window 1 runs exactly these 7 RANSACs; a wider builder window may already have
            // verified some of them speculatively, which saves RANSACs but changes no decision.
            let tried = [(0, 2), (1, 3), (2, 4), (0, 5), (0, 3), (1, 5), (2, 5)];
            assert!(tried.iter().all(|k| r.verifications.contains_key(k)));
            assert!(
                !r.verifications.contains_key(&(3, 5)),
                "5 stopped after 3 tries"
            );
            if window == 1 {
                assert_eq!(r.stats.densify_ransacs, 7);
            } else {
                assert!(r.stats.densify_ransacs <= 7);
            }
            assert!(
                !r.edges().any(|e| (e.a, e.b) == (1, 3)),
                "a failed pair is never added"
            );
        }
        // With an inlier floor of 100 on the edges to earlier images: 4 (40 + 25) also takes 0-4;
        // 3 (60 + 20) has no partner left; 5 gets twice the tries and reaches 3-5.
        cfg.densify_min_inliers = 100;
        let r = build(&cands, &v, &cfg);
        let got: Vec<_> = r.extra_edges.iter().map(|e| (e.a, e.b)).collect();
        assert_eq!(got, vec![(0, 2), (2, 4), (0, 3), (0, 4)]);
        assert!(r.verifications.contains_key(&(3, 5)));
    }

    #[test]
    fn each_component_gets_an_initial_pair_from_further_down_the_ranking() {
        let (cands, v) = start_search_scene(&[]);
        let mut cfg = BuilderConfig::paper(0);
        cfg.order = VisitOrder::Score;
        let off = build(&cands, &v, &cfg);
        assert!(
            off.init_edges.is_empty() && off.inits.is_empty(),
            "off by default"
        );
        cfg.init_pair = Some(InitPairConfig::default());
        for window in [1, 8] {
            cfg.window = window;
            let r = build(&cands, &v, &cfg);
            assert_eq!(r.components, vec![vec![0, 1, 2, 3], vec![4, 5]]);
            assert_eq!(
                r.init_edges,
                vec![GraphEdge {
                    a: 0,
                    b: 3,
                    inliers: 150
                }],
                "window {window}"
            );
            let a = &r.inits[0];
            assert_eq!((a.pair, a.relaxation), (Some((0, 3)), Some(0)));
            // The tree rounds' window may have verified 0–2 and 0–3 speculatively already.
            let src = if window == 1 {
                InitSource::Ranking
            } else {
                InitSource::Verified
            };
            assert_eq!(a.source, Some(src));
            assert_eq!(a.ransacs, if window == 1 { 2 } else { 0 });
            let b = &r.inits[1];
            assert_eq!(
                (b.pair, b.source, b.ransacs),
                (Some((4, 5)), Some(InitSource::Selected), 0)
            );
            assert!(
                !r.edges().any(|e| (e.a < 4) != (e.b < 4)),
                "never across components"
            );
            assert!(
                !r.edges().any(|e| (e.a, e.b) == (0, 2)),
                "rotation-only pair"
            );
            assert_eq!(r.stats.init_added, 1);
        }
        // A budget of one RANSAC reaches only the rotation-only pair: no start is found.
        cfg.init_pair = Some(InitPairConfig {
            max_ransacs: 1,
            ..Default::default()
        });
        let r = build(&cands, &v, &cfg);
        assert_eq!(r.inits[0].pair, None);
        assert_eq!(r.stats.init_missing, 1);
        // The hint names the best verified pair and settings that admit its forward motion.
        let hint = r.inits[0].mapper_hint.expect("a hint");
        assert_eq!(
            hint.pair,
            (0, 1),
            "the chain's 300-inlier pairs; 0–2 is rotation only"
        );
        assert_eq!(hint.init_max_forward_motion, 1.0);
        assert!((hint.init_min_tri_angle - 1.8).abs() < 1e-9, "{hint:?}");
        assert_eq!(hint.init_min_num_inliers, 100);
    }

    #[test]
    fn rounds_verified_elsewhere_give_the_same_build() {
        use crate::verified_file::{Recorded, VerifiedFile};
        use crate::verify::RecordedVerifier;
        // The initial-pair scene above, with the recommended builder (densification and the
        // initial-pair search both ask for pairs after the tree rounds).
        let (cands, truth) = start_search_scene(&[(5, 3, 2)]);
        for window in [1, 3] {
            let mut cfg = BuilderConfig::recommended(9);
            cfg.window = window;
            let direct = build(&cands, &truth, &cfg);
            assert!(direct.pending.is_empty());
            let mut recorded = RecordedVerifier::default();
            let mut rounds = 0;
            let done = loop {
                let r = build(&cands, &recorded, &cfg);
                if r.pending.is_empty() {
                    break r;
                }
                rounds += 1;
                assert!(rounds < 50, "the rounds end");
                // What `vop verify` does with the pending pairs, anywhere.
                let records = r
                    .pending
                    .iter()
                    .map(|&(a, b)| {
                        let seed = pair_seed(cfg.seed, a, b);
                        let result = truth
                            .verify(a, b, seed)
                            .map_err(|e| VerifyFailure::from(&e));
                        ((a, b), Recorded { seed, result })
                    })
                    .collect();
                let file = VerifiedFile {
                    verifier: serde_json::Value::Null,
                    records,
                };
                recorded.add(file, "round").unwrap();
            };
            assert!(
                rounds >= 2,
                "tree rounds, then densification or the start search"
            );
            assert_eq!(done.tree_edges, direct.tree_edges);
            assert_eq!(done.extra_edges, direct.extra_edges);
            assert_eq!(done.init_edges, direct.init_edges);
            assert_eq!(done.components, direct.components);
            assert_eq!(done.verifications, direct.verifications);
            assert_eq!(
                serde_json::to_value(&done.stats).unwrap(),
                serde_json::to_value(&direct.stats).unwrap()
            );
            assert_eq!(
                recorded.len(),
                direct.verifications.len(),
                "nothing verified twice"
            );
            recorded.check_seed(cfg.seed, &cands.names).unwrap();
            let e = recorded.check_seed(cfg.seed + 1, &cands.names).unwrap_err();
            assert!(e.to_string().contains("another --seed"), "{e}");
        }
    }

    #[test]
    fn bridge_rule_rejects_a_single_strong_cross_edge() {
        // Two chains of 4; the only link between them (3→4) has 40 inliers.
        let cands = list(
            8,
            &[
                (0, 1, 1),
                (1, 2, 1),
                (2, 3, 1),
                (4, 5, 1),
                (5, 6, 1),
                (6, 7, 1),
                (3, 4, 2),
            ],
        );
        let v = replay(&[
            ((0, 1), 60),
            ((1, 2), 60),
            ((2, 3), 60),
            ((4, 5), 60),
            ((5, 6), 60),
            ((6, 7), 60),
            ((3, 4), 40),
        ]);
        let mut cfg = BuilderConfig::paper(0);
        cfg.order = VisitOrder::Score;
        cfg.bridge_min_size = 3;
        cfg.bridge_min_inliers = 100;
        let r = build(&cands, &v, &cfg);
        assert_eq!(r.stats.bridge_rejected, 1);
        assert_eq!(r.components.len(), 2);
        cfg.bridge_min_size = 0;
        assert_eq!(
            build(&cands, &v, &cfg).components.len(),
            1,
            "without the rule it merges"
        );
        // Positions that say 3 and 4 overlap exempt their edge from the rule.
        cfg.bridge_min_size = 3;
        cfg.bridge_exempt = std::sync::Arc::new([(3, 4)].into_iter().collect());
        let r = build(&cands, &v, &cfg);
        assert_eq!((r.components.len(), r.stats.bridge_rejected), (1, 0));
    }

    #[test]
    fn failure_bound_stops_hopeless_queries() {
        // Image 0 is unrelated; all its candidates fail.
        let pairs: Vec<_> = (1..6)
            .map(|d| (0, d, d))
            .chain([(1, 2, 1), (2, 3, 1), (3, 4, 1), (4, 5, 1)])
            .collect();
        let cands = list(6, &pairs);
        let v = replay(&[((1, 2), 50), ((2, 3), 50), ((3, 4), 50), ((4, 5), 50)]);
        let mut cfg = BuilderConfig::paper(1);
        cfg.max_failures = 2;
        let r = build(&cands, &v, &cfg);
        assert_eq!(r.stats.failed, 2);
        assert_eq!(r.stats.gave_up, 3);
        cfg.max_failures = 0;
        assert_eq!(build(&cands, &v, &cfg).stats.failed, 5);
    }
}
