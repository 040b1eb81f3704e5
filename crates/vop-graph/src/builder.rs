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

pub use crate::config::{
    BuilderConfig, Densify, VisitOrder, ANGLE_TARGET_DEG, DENSIFY_TRIES_PER_EDGE,
};
pub use crate::edges::GraphEdge;
pub use crate::result::{BuildResult, BuildStats, Outcome, ProcessedEdge};

use crate::densify::{complete_small_scenes, densify, densify_growth, weak_images};
use crate::edges::{by_query, key, verified, verify_uncached, Cache, Pending};
use crate::init_pair::{
    angle_histogram, best_qualifying, component_edges, mapper_hint, search_candidates,
    transitive_estimates, ComponentInit, InitPairConfig, InitSource,
};
use crate::verifications::Verifications;
use crate::verify::{Verification, Verifier};
use petgraph::unionfind::UnionFind;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use std::collections::{HashMap, HashSet};
use vop_score::candidates::CandidateList;

struct Step {
    a: usize,
    b: usize,
    rank: usize,
    score: f32,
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

/// Builds the verified pose graph from ranked candidates. With a verifier that lacks some
/// results (verification done elsewhere), the result is partial and lists the pairs it needs
/// in [`BuildResult::pending`].
pub fn build(cands: &CandidateList, verifier: &dyn Verifier, cfg: &BuilderConfig) -> BuildResult {
    build_in(cands, verifier, cfg, Verifications::default())
}

/// [`build`] keeping its verifications in `store` (a [`Verifications::within`] a memory budget,
/// whose matches past it wait on disk); the result is the same for any store.
pub fn build_in(
    cands: &CandidateList,
    verifier: &dyn Verifier,
    cfg: &BuilderConfig,
    store: Verifications,
) -> BuildResult {
    let mut res = BuildResult {
        verifications: store,
        ..BuildResult::default()
    };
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
    let mut cache: Cache = std::mem::take(&mut res.verifications);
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
                match cache.head(&k).as_deref() {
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
    if cfg.small_scene > 0 {
        let weak = weak_images(n, cfg, &comps, res);
        complete_small_scenes(cands, verifier, cfg, &comps, &weak, &mut cache, res)?;
    }
    res.components = comps;
    res.verifications = cache;
    Ok(())
}

/// One component's initial-pair search in progress.
struct Search {
    comp: usize,
    edges: Vec<(usize, usize)>,
    in_selected: Option<((usize, usize), usize)>,
    todo: Vec<((usize, usize), InitSource)>,
    /// Waves of `todo` taken so far.
    waves: usize,
    /// Pairs the search examined, and where each came from.
    examined: Vec<((usize, usize), InitSource)>,
    ransacs: usize,
    done: bool,
}

/// The initial-pair search ([`crate::init_pair`]) over every component of ≥ 2 images. A
/// component's search reads only its own edges and candidates, so components are independent:
/// their waves are verified together, one window for all (a sharded run then needs as many
/// rounds as the longest search, not the sum over components), and each component decides as if
/// it searched alone. A search stops at the first pair that meets the default criteria;
/// otherwise, after its budget, the best pair at the lowest relaxation step COLMAP would reach is
/// used.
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
    let strict = |found: Option<((usize, usize), usize)>| found.is_some_and(|f| f.1 == 0);
    let all: Vec<GraphEdge> = res.edges().copied().collect();
    let mut searches: Vec<Search> = Vec::new();
    for (ci, comp) in comps.iter().enumerate().filter(|(_, c)| c.len() >= 2) {
        let members: HashSet<usize> = comp.iter().copied().collect();
        let edges = component_edges(&all, &members);
        // Verifications of the selected edges do not change during the search.
        let in_selected = best_qualifying(crit, cache, edges.iter().copied());
        let mut todo = Vec::new();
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
            todo = search_candidates(ic, &estimates, &ranking, &edges);
        }
        let done = todo.is_empty();
        searches.push(Search {
            comp: ci,
            edges,
            in_selected,
            todo,
            waves: 0,
            examined: Vec::new(),
            ransacs: 0,
            done,
        });
    }
    let width = ic.wave.max(1);
    while searches.iter().any(|s| !s.done) {
        // Each open search's next wave; all of them verified in one window.
        let mut waves: Vec<(usize, Vec<(usize, usize)>)> = Vec::new();
        for (i, s) in searches.iter_mut().enumerate().filter(|(_, s)| !s.done) {
            let from = s.waves * width;
            if s.examined.len() >= ic.max_ransacs || from >= s.todo.len() {
                s.done = true;
                continue;
            }
            let wave = &s.todo[from..(from + width).min(s.todo.len())];
            let wave = &wave[..wave.len().min(ic.max_ransacs - s.examined.len())];
            s.waves += 1;
            // A pair verified earlier in the run costs no RANSAC but counts against the budget
            // like any other, so the outcome does not depend on what was verified speculatively.
            for &(k, src) in wave {
                let src = if cache.contains_key(&k) {
                    InitSource::Verified
                } else {
                    src
                };
                s.examined.push((k, src));
            }
            let keys: Vec<(usize, usize)> = wave.iter().map(|w| w.0).collect();
            s.ransacs += keys
                .iter()
                .filter(|k| !cache.contains_key(k))
                .collect::<HashSet<_>>()
                .len();
            waves.push((i, keys));
        }
        if waves.is_empty() {
            break;
        }
        let union: Vec<(usize, usize)> = waves.iter().flat_map(|w| w.1.iter().copied()).collect();
        verify_uncached(verifier, cache, union, cfg.seed)?;
        for (i, keys) in &waves {
            if strict(best_qualifying(crit, cache, keys.iter().copied())) {
                searches[*i].done = true;
            }
        }
    }
    for search in searches {
        let Search {
            comp,
            edges,
            in_selected,
            examined,
            ransacs,
            ..
        } = search;
        let comp = &comps[comp];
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
            let v = v.as_deref();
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
            .filter_map(|&k| verified(cache, k).and_then(|v| v.tri_angle_deg()))
            .collect();
        record.angle_histogram = angle_histogram(angles);
        res.inits.push(record);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::densify::growth_order;
    use crate::error::VerifyFailure;
    use crate::verify::pair_seed;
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
            settings: None,
        }
    }

    /// The graph of `got` is `want`'s: every kind of edge, the components, every verification.
    fn assert_same_build(got: &BuildResult, want: &BuildResult) {
        assert_eq!(got.tree_edges, want.tree_edges);
        assert_eq!(got.extra_edges, want.extra_edges);
        assert_eq!(got.init_edges, want.init_edges);
        assert_eq!(got.components, want.components);
        assert_eq!(got.verifications, want.verifications);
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

    /// Counts the windows a build hands its verifier (what a sharded run's rounds are).
    struct Windows<'a> {
        inner: &'a dyn Verifier,
        calls: std::sync::atomic::AtomicUsize,
    }

    impl Verifier for Windows<'_> {
        fn verify(&self, a: usize, b: usize, seed: u64) -> crate::error::Result<Verification> {
            self.inner.verify(a, b, seed)
        }
        fn verify_batch(
            &self,
            pairs: &[(usize, usize, u64)],
        ) -> Vec<crate::error::Result<Verification>> {
            if !pairs.is_empty() {
                self.calls
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
            pairs
                .iter()
                .map(|&(a, b, s)| self.inner.verify(a, b, s))
                .collect()
        }
    }

    /// `copies` disjoint copies of scene A of [`start_search_scene`] (a forward-motion chain whose
    /// start is found by searching its candidates), searched one pair per wave.
    fn searches(copies: usize) -> (usize, Vec<ComponentInit>, usize) {
        let mut pairs = Vec::new();
        let mut counts = Vec::new();
        for c in 0..copies {
            let o = 4 * c;
            pairs.extend([
                (o, o + 1, 1),
                (o + 1, o + 2, 1),
                (o + 2, o + 3, 1),
                (o, o + 2, 2),
                (o, o + 3, 3),
            ]);
            counts.extend([
                ((o, o + 1), 300),
                ((o + 1, o + 2), 300),
                ((o + 2, o + 3), 300),
                ((o, o + 2), 400),
                ((o, o + 3), 150),
            ]);
        }
        let mut v = replay(&counts);
        for c in 0..copies {
            let o = 4 * c;
            v = v
                .with_geometry((o, o + 1), 2.0, 0.99)
                .with_geometry((o + 1, o + 2), 2.0, 0.99)
                .with_geometry((o + 2, o + 3), 2.0, 0.99)
                .with_geometry((o, o + 2), 0.3, 0.5)
                .with_geometry((o, o + 3), 20.0, 0.6);
        }
        let mut cfg = BuilderConfig::recommended(9);
        // The chains come from rank 1 alone and nothing densifies them, so the search verifies
        // the other candidates itself, one window per wave.
        (cfg.window, cfg.max_rank, cfg.extra, cfg.weak_extra) = (1000, Some(1), 0, 0);
        cfg.init_pair = Some(InitPairConfig {
            wave: 1,
            ..InitPairConfig::default()
        });
        let w = Windows {
            inner: &v,
            calls: 0.into(),
        };
        let r = build(&list(4 * copies, &pairs), &w, &cfg);
        (w.calls.into_inner(), r.inits, r.stats.init_ransacs)
    }

    #[test]
    fn the_start_searches_of_all_components_share_their_windows() {
        let (one, inits, ransacs) = searches(1);
        assert_eq!(inits[0].pair, Some((0, 3)));
        assert!(ransacs >= 2, "a search of several waves: {ransacs}");
        let (three, inits3, ransacs3) = searches(3);
        assert_eq!(ransacs3, 3 * ransacs, "each component searches as if alone");
        for (c, init) in inits3.iter().enumerate() {
            let o = 4 * c;
            assert_eq!(init.pair, Some((o, o + 3)), "component {c}");
            assert_eq!(
                (init.ransacs, init.relaxation),
                (inits[0].ransacs, inits[0].relaxation)
            );
        }
        assert_eq!(one, three, "the windows do not grow with the components");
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

    /// A verifier whose results carry `inliers` matches `[i, i]`, each with an angle, so that
    /// tracks run along chains of edges (what the initial-pair search reads).
    struct WithMatches<'a>(&'a dyn Verifier);

    impl Verifier for WithMatches<'_> {
        fn verify(&self, a: usize, b: usize, seed: u64) -> crate::error::Result<Verification> {
            let mut v = self.0.verify(a, b, seed)?;
            v.inlier_matches = (0..v.inliers as u32).map(|i| [i, i]).collect();
            if let Some(p) = v.pose.as_mut() {
                p.point_angles_deg = (0..v.inliers).map(|i| (i % 7) as f32).collect();
            }
            Ok(v)
        }
    }

    #[test]
    fn a_build_whose_matches_wait_on_disk_is_the_same_build() {
        let (cands, truth) = start_search_scene(&[(5, 3, 2)]);
        let verifier = WithMatches(&truth);
        let cfg = BuilderConfig::recommended(9);
        let direct = build(&cands, &verifier, &cfg);
        let dir = tempfile::tempdir().unwrap();
        for limit in [0, 4_000] {
            let spilled = build_in(
                &cands,
                &verifier,
                &cfg,
                Verifications::within(limit, dir.path()),
            );
            assert!(spilled.verifications.spilled() > 0, "limit {limit}");
            assert_eq!(direct.verifications.spilled(), 0);
            assert_same_build(&spilled, &direct);
            assert_eq!(
                serde_json::to_value(&spilled.inits).unwrap(),
                serde_json::to_value(&direct.inits).unwrap()
            );
        }
        assert!(
            direct.inits.iter().any(|i| i.pair.is_some()),
            "the scene has initial pairs: {:?}",
            direct.inits
        );
    }

    #[test]
    fn rounds_verified_elsewhere_give_the_same_build() {
        use crate::verify::verified_file::{Recorded, VerifiedFile};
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
                    verifier: crate::verify::VerifierRecord::default(),
                    records,
                };
                recorded.add(file, "round").unwrap();
            };
            assert!(
                rounds >= 2,
                "tree rounds, then densification or the start search"
            );
            assert_same_build(&done, &direct);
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
