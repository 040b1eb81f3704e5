//! A well-conditioned initial pair in every component.
//!
//! COLMAP's incremental mapper starts a model only from a pair that meets its `init_*` criteria
//! ([`InitCriteria`]: ≥ 100 inliers, median triangulation angle ≥ 16°, not pure forward motion).
//! The spanning forest is made of the pairs with the most predicted overlap, which are the pairs
//! with the least baseline: on a street walked forward none of them qualifies and the mapper
//! registers nothing. After the forest and densification, each component that holds no such pair
//! looks for one, cheapest source first:
//! 1. a pair verified earlier (speculatively, or rejected by a rule) — no RANSAC;
//! 2. **transitive candidates**: pairs two or more hops apart in the verified graph that share
//!    feature tracks (A–B and B–C inliers on the same keypoint of B). The shared tracks estimate
//!    the matches the pair will have, and the per-point triangulation angles summed along each
//!    track's path bound its angle from above (triangle inequality on the viewing rays; equality
//!    for collinear motion). These are the pairs with more baseline that overlap ranking puts last;
//! 3. candidates of the overlap ranking that were never verified, best rank first.
//!
//! Candidates are verified in small parallel waves, at most `max_ransacs` per component; the best
//! qualifying pair of the first wave that has one is added. Everything is deterministic.

use crate::edges::{verified, verified_with_matches, Cache, GraphEdge};
use crate::pose::{median, InitCriteria};
use crate::verify::Verification;
use petgraph::unionfind::UnionFind;
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};

/// Settings of the initial-pair search.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InitPairConfig {
    /// What the mapper needs (COLMAP's defaults).
    pub criteria: InitCriteria,
    /// RANSACs the search may run per component. Default 24.
    pub max_ransacs: usize,
    /// Pairs verified in parallel per wave. Default 4.
    pub wave: usize,
    /// Tracks longer than this are not used for transitive estimates (cost bound). Default 16.
    pub max_track_len: usize,
}

impl Default for InitPairConfig {
    fn default() -> Self {
        InitPairConfig {
            criteria: InitCriteria::default(),
            max_ransacs: 24,
            wave: 4,
            max_track_len: 16,
        }
    }
}

/// Where a component's initial pair came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InitSource {
    /// Already among the selected edges.
    Selected,
    /// Verified earlier in the run, added without a new RANSAC.
    Verified,
    /// A transitive candidate (shared tracks), verified by the search.
    Transitive,
    /// A lower-ranked overlap candidate, verified by the search.
    Ranking,
}

/// The initial pair of one component, as reported.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComponentInit {
    /// Smallest image position of the component (identifies it).
    pub first_image: usize,
    /// Images in the component.
    pub size: usize,
    /// The chosen pair (a < b), if any qualifies.
    pub pair: Option<(usize, usize)>,
    /// Its inliers.
    pub inliers: Option<usize>,
    /// Its median triangulation angle, degrees.
    pub tri_angle_deg: Option<f64>,
    /// Its |t_z|.
    pub forward_motion: Option<f64>,
    /// COLMAP's relaxation step at which the mapper can start from it (0 = default criteria;
    /// see [`InitCriteria::relaxed`]).
    pub relaxation: Option<usize>,
    /// Where it came from.
    pub source: Option<InitSource>,
    /// RANSACs the search ran for this component.
    pub ransacs: usize,
    /// When no pair meets COLMAP's criteria even relaxed: the mapper settings that let it start
    /// from the best pair vop verified (a forward-motion sequence has no pair whose baseline
    /// leaves the optical axis, so COLMAP's default mapper cannot start there from the true
    /// geometry).
    pub mapper_hint: Option<MapperHint>,
    /// Selected edges of the component by median triangulation angle, in the bins
    /// [`ANGLE_BINS_DEG`] (edges without a known angle are not counted).
    pub angle_histogram: Vec<usize>,
}

/// Mapper settings for a scene that COLMAP's default initial-pair rule cannot start.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MapperHint {
    /// The best start vop verified. Informational: naming it as COLMAP's `init_image_id1/2`
    /// makes every model of a multi-model run start there (measured: 50 copies of one model).
    pub pair: (usize, usize),
    /// `init_min_num_inliers` that admits it.
    pub init_min_num_inliers: usize,
    /// `init_min_tri_angle` that admits it, degrees (90 % of its angle, at most the default).
    pub init_min_tri_angle: f64,
    /// `init_max_forward_motion` that admits it (1.0 for forward motion, else the default).
    pub init_max_forward_motion: f64,
}

/// The hint for the best verified pair of `pairs` (most inliers-and-angle margin ignoring the
/// forward-motion rule), when the pair has a pose and more than `min_inliers` inliers.
pub fn mapper_hint(
    c: &InitCriteria,
    cache: &Cache,
    pairs: impl IntoIterator<Item = (usize, usize)>,
    min_inliers: usize,
) -> Option<MapperHint> {
    let mut best: Option<((usize, usize), f64)> = None;
    for k in pairs {
        let Some(v) = verified(cache, k) else {
            continue;
        };
        let Some(angle) = v.tri_angle_deg() else {
            continue;
        };
        if v.inliers <= min_inliers || angle <= 0.0 {
            continue;
        }
        let q = init_quality(c, v.inliers, angle);
        if best.is_none_or(|(bk, bq)| q > bq || (q == bq && k < bk)) {
            best = Some((k, q));
        }
    }
    let (k, _) = best?;
    let v = verified(cache, k)?;
    let p = v.pose.as_ref()?;
    let tenth = |x: f64| (x * 10.0).floor() / 10.0;
    Some(MapperHint {
        pair: k,
        init_min_num_inliers: c.min_inliers.min(v.inliers),
        init_min_tri_angle: tenth(c.min_tri_angle_deg.min(0.9 * p.tri_angle_deg)).max(0.1),
        init_max_forward_motion: if p.forward_motion < c.max_forward_motion {
            c.max_forward_motion
        } else {
            1.0
        },
    })
}

/// Lower edges of the angle histogram bins, degrees (the last bin is open).
pub const ANGLE_BINS_DEG: [f64; 6] = [0.0, 2.0, 4.0, 8.0, 16.0, 32.0];

/// Histogram of `angles` over [`ANGLE_BINS_DEG`].
pub fn angle_histogram(angles: impl IntoIterator<Item = f64>) -> Vec<usize> {
    let mut h = vec![0; ANGLE_BINS_DEG.len()];
    for a in angles {
        let bin = ANGLE_BINS_DEG.iter().rposition(|&lo| a >= lo).unwrap_or(0);
        h[bin] += 1;
    }
    h
}

/// A pair's estimate from shared tracks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransitiveEstimate {
    /// Tracks seen by both images.
    pub shared_tracks: usize,
    /// Median over those tracks of the summed per-point angles along the track's path, degrees.
    pub angle_deg: f64,
}

/// Transitive estimates for every pair of images that share a track over `edges` and are not
/// an edge themselves. Tracks are the connected sets of (image, keypoint) under the inlier
/// matches of the edges; tracks that see an image twice or are longer than `max_len` are dropped.
pub fn transitive_estimates(
    edges: &[(usize, usize)],
    cache: &Cache,
    max_len: usize,
) -> BTreeMap<(usize, usize), TransitiveEstimate> {
    let direct: HashSet<(usize, usize)> = edges.iter().copied().collect();
    let with: Vec<(usize, usize, Cow<'_, Verification>)> = edges
        .iter()
        .filter_map(|&(a, b)| verified_with_matches(cache, (a, b)).map(|v| (a, b, v)))
        .collect();
    // Observations (image, keypoint) get dense ids: each image a run of ids up to its largest
    // matched keypoint, so no observation is hashed (this runs once per component and round).
    let mut span: BTreeMap<usize, usize> = BTreeMap::new();
    for (a, b, v) in &with {
        let (a, b) = (*a, *b);
        for m in &v.inlier_matches {
            let ea = span.entry(a).or_default();
            *ea = (*ea).max(m[0] as usize + 1);
            let eb = span.entry(b).or_default();
            *eb = (*eb).max(m[1] as usize + 1);
        }
    }
    let mut base: HashMap<usize, usize> = HashMap::with_capacity(span.len());
    let mut image_of: Vec<usize> = Vec::new();
    for (&img, &len) in &span {
        base.insert(img, image_of.len());
        image_of.resize(image_of.len() + len, img);
    }
    // (observation, observation, angle) of every inlier of every edge.
    let mut links: Vec<(usize, usize, f32)> = Vec::new();
    for (a, b, v) in &with {
        let (a, b) = (*a, *b);
        let angles = v.pose.as_ref().map(|p| &p.point_angles_deg);
        // An edge without inlier matches (a replayed count) links nothing.
        let (Some(&ba), Some(&bb)) = (base.get(&a), base.get(&b)) else {
            continue;
        };
        for (j, m) in v.inlier_matches.iter().enumerate() {
            let angle = angles.and_then(|x| x.get(j)).copied().unwrap_or(0.0);
            links.push((ba + m[0] as usize, bb + m[1] as usize, angle));
        }
    }
    let mut uf = UnionFind::<usize>::new(image_of.len());
    for &(x, y, _) in &links {
        uf.union(x, y);
    }
    // Links grouped by track, each track's links in their order.
    let mut order: Vec<(usize, usize)> = links
        .iter()
        .enumerate()
        .map(|(k, &(x, _, _))| (uf.find(x), k))
        .collect();
    order.sort_unstable();
    let mut sums: BTreeMap<(usize, usize), Vec<f64>> = BTreeMap::new();
    let (mut members, mut images) = (Vec::<usize>::new(), Vec::<usize>::new());
    let mut adj: Vec<Vec<(usize, f32)>> = Vec::new();
    for track in order.chunk_by(|p, q| p.0 == q.0) {
        members.clear();
        for &(_, k) in track {
            members.extend([links[k].0, links[k].1]);
        }
        members.sort_unstable();
        members.dedup();
        if members.len() < 3 || members.len() > max_len {
            continue;
        }
        images.clear();
        images.extend(members.iter().map(|&o| image_of[o]));
        images.sort_unstable();
        images.dedup();
        if images.len() != members.len() {
            continue; // an inconsistent track: two keypoints of one image
        }
        // Neighbours of each member (by position in `members`), in link order.
        let at = |o: usize| members.binary_search(&o).unwrap_or(0);
        adj.iter_mut().for_each(Vec::clear);
        adj.resize(members.len(), Vec::new());
        for &(_, k) in track {
            let (x, y, ang) = links[k];
            let (i, j) = (at(x), at(y));
            adj[i].push((j, ang));
            adj[j].push((i, ang));
        }
        for src in 0..members.len() {
            // Breadth-first by hops, summing the angles along the (first) path found.
            let mut seen: Vec<Option<f64>> = vec![None; members.len()];
            seen[src] = Some(0.0);
            let mut queue = VecDeque::from([src]);
            while let Some(u) = queue.pop_front() {
                let base = seen[u].unwrap_or(0.0);
                for &(w, ang) in &adj[u] {
                    if seen[w].is_none() {
                        seen[w] = Some(base + f64::from(ang));
                        queue.push_back(w);
                    }
                }
            }
            let ia = image_of[members[src]];
            for (dst, sum) in seen.iter().enumerate() {
                let (ib, Some(sum)) = (image_of[members[dst]], *sum) else {
                    continue;
                };
                if ia < ib && !direct.contains(&(ia, ib)) {
                    sums.entry((ia, ib)).or_default().push(sum);
                }
            }
        }
    }
    estimates_of(sums)
}

/// Each pair's estimate from its tracks' summed angles.
fn estimates_of(
    sums: BTreeMap<(usize, usize), Vec<f64>>,
) -> BTreeMap<(usize, usize), TransitiveEstimate> {
    sums.into_iter()
        .map(|(k, mut v)| {
            let shared_tracks = v.len();
            (
                k,
                TransitiveEstimate {
                    shared_tracks,
                    angle_deg: median(&mut v),
                },
            )
        })
        .collect()
}

/// How well a verified pair serves as a start: the smaller of its inlier and angle margins
/// (1 = exactly at COLMAP's thresholds).
pub fn init_quality(c: &InitCriteria, inliers: usize, angle_deg: f64) -> f64 {
    let i = inliers as f64 / c.min_inliers.max(1) as f64;
    let a = angle_deg / c.min_tri_angle_deg.max(1e-9);
    i.min(a)
}

/// The best pair of `pairs` that COLMAP's mapper could start from in `cache`: the lowest
/// relaxation step ([`InitCriteria::level`]), then the highest [`init_quality`], then the pair.
/// Returns the pair and its step.
pub fn best_qualifying(
    c: &InitCriteria,
    cache: &Cache,
    pairs: impl IntoIterator<Item = (usize, usize)>,
) -> Option<((usize, usize), usize)> {
    let mut best: Option<((usize, usize), usize, f64)> = None;
    for k in pairs {
        let Some(v) = verified(cache, k) else {
            continue;
        };
        let Some(level) = c.level(v.inliers, v.pose.as_ref()) else {
            continue;
        };
        let q = init_quality(c, v.inliers, v.tri_angle_deg().unwrap_or(0.0));
        let better = best.is_none_or(|(bk, bl, bq)| {
            level < bl || (level == bl && (q > bq || (q == bq && k < bk)))
        });
        if better {
            best = Some((k, level, q));
        }
    }
    best.map(|b| (b.0, b.1))
}

/// The search's candidate list for one component: transitive candidates whose estimate could
/// qualify (most promising first), then the ranking's candidates in rank order; never one of the
/// component's selected `edges`.
pub fn search_candidates(
    c: &InitPairConfig,
    estimates: &BTreeMap<(usize, usize), TransitiveEstimate>,
    ranking: &[(usize, usize)],
    edges: &[(usize, usize)],
) -> Vec<((usize, usize), InitSource)> {
    let crit = &c.criteria;
    let mut trans: Vec<((usize, usize), f64)> = estimates
        .iter()
        .filter(|(_, e)| {
            2 * e.shared_tracks >= crit.min_inliers && e.angle_deg >= crit.min_tri_angle_deg
        })
        .map(|(&k, e)| {
            // Direct matching finds about twice the matches that survive as tracks through a
            // third image; the angle sum is an upper bound, so count it at three quarters.
            (
                k,
                init_quality(crit, 2 * e.shared_tracks, 0.75 * e.angle_deg),
            )
        })
        .collect();
    trans.sort_by(|x, y| y.1.total_cmp(&x.1).then(x.0.cmp(&y.0)));
    let mut seen: HashSet<(usize, usize)> = edges.iter().copied().collect();
    let mut out = Vec::new();
    for (k, _) in trans {
        if seen.insert(k) {
            out.push((k, InitSource::Transitive));
        }
    }
    for &k in ranking {
        if seen.insert(k) {
            out.push((k, InitSource::Ranking));
        }
    }
    out
}

/// Edges of `edges` inside the component `members`.
pub fn component_edges(edges: &[GraphEdge], members: &HashSet<usize>) -> Vec<(usize, usize)> {
    edges
        .iter()
        .filter(|e| members.contains(&e.a) && members.contains(&e.b))
        .map(|e| (e.a, e.b))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::TwoViewPose;
    use crate::verify::Verification;

    fn verified(matches: &[[u32; 2]], angle: f32, inliers: usize, tri: f64) -> Verification {
        Verification {
            inlier_matches: matches.to_vec(),
            inliers,
            pose: Some(TwoViewPose {
                tri_angle_deg: tri,
                point_angles_deg: vec![angle; matches.len()],
                ..Default::default()
            }),
            ..Default::default()
        }
    }

    /// The estimates as first written (every observation hashed), the reference of the dense ids.
    #[allow(clippy::items_after_statements)]
    fn hashed_reference(
        edges: &[(usize, usize)],
        cache: &Cache,
        max_len: usize,
    ) -> BTreeMap<(usize, usize), TransitiveEstimate> {
        let mut obs: HashMap<(usize, u32), usize> = HashMap::new();
        let id = |k: (usize, u32), obs: &mut HashMap<(usize, u32), usize>| {
            let n = obs.len();
            *obs.entry(k).or_insert(n)
        };
        // (observation, observation, angle) of every inlier of every edge.
        let mut links: Vec<(usize, usize, f32)> = Vec::new();
        let direct: HashSet<(usize, usize)> = edges.iter().copied().collect();
        for &(a, b) in edges {
            let Some(v) = crate::edges::verified_with_matches(cache, (a, b)) else {
                continue;
            };
            let angles = v.pose.as_ref().map(|p| &p.point_angles_deg);
            for (j, m) in v.inlier_matches.iter().enumerate() {
                let angle = angles.and_then(|x| x.get(j)).copied().unwrap_or(0.0);
                let (oa, ob) = (id((a, m[0]), &mut obs), id((b, m[1]), &mut obs));
                links.push((oa, ob, angle));
            }
        }
        let mut image_of = vec![0usize; obs.len()];
        for (&(img, _), &o) in &obs {
            image_of[o] = img;
        }
        let mut uf = UnionFind::<usize>::new(obs.len());
        for &(x, y, _) in &links {
            uf.union(x, y);
        }
        let mut tracks: HashMap<usize, Vec<usize>> = HashMap::new();
        for (k, &(x, _, _)) in links.iter().enumerate() {
            tracks.entry(uf.find(x)).or_default().push(k);
        }
        let mut sums: BTreeMap<(usize, usize), Vec<f64>> = BTreeMap::new();
        let mut roots: Vec<usize> = tracks.keys().copied().collect();
        roots.sort_unstable();
        for root in roots {
            let link_ids = &tracks[&root];
            let mut adj: BTreeMap<usize, Vec<(usize, f32)>> = BTreeMap::new();
            for &k in link_ids {
                let (x, y, ang) = links[k];
                adj.entry(x).or_default().push((y, ang));
                adj.entry(y).or_default().push((x, ang));
            }
            let members: Vec<usize> = adj.keys().copied().collect();
            if members.len() < 3 || members.len() > max_len {
                continue;
            }
            let images: HashSet<usize> = members.iter().map(|&o| image_of[o]).collect();
            if images.len() != members.len() {
                continue; // an inconsistent track: two keypoints of one image
            }
            for &src in &members {
                // Breadth-first by hops, summing the angles along the (first) path found.
                let mut seen: HashMap<usize, f64> = HashMap::from([(src, 0.0)]);
                let mut queue = VecDeque::from([src]);
                while let Some(u) = queue.pop_front() {
                    let base = seen[&u];
                    for &(w, ang) in &adj[&u] {
                        if let std::collections::hash_map::Entry::Vacant(e) = seen.entry(w) {
                            e.insert(base + f64::from(ang));
                            queue.push_back(w);
                        }
                    }
                }
                let (ia, mut list) = (image_of[src], Vec::new());
                for (&dst, &sum) in &seen {
                    let ib = image_of[dst];
                    if ia < ib && !direct.contains(&(ia, ib)) {
                        list.push(((ia, ib), sum));
                    }
                }
                for (k, sum) in list {
                    sums.entry(k).or_default().push(sum);
                }
            }
        }
        estimates_of(sums)
    }

    #[test]
    fn dense_observation_ids_give_the_hashed_estimates() {
        use rand::{Rng, SeedableRng};
        let mut estimated = 0;
        for seed in 0..20u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let images = rng.random_range(3..9usize);
            // Points seen by a few images each (keypoint = point), plus stray matches that
            // join tracks wrongly (two keypoints of one image in a track).
            let seen: Vec<Vec<bool>> = (0..40)
                .map(|_| (0..images).map(|_| rng.random_bool(0.4)).collect())
                .collect();
            let mut cache = Cache::default();
            let mut edges = Vec::new();
            for a in 0..images {
                for b in a + 1..images {
                    let mut m: Vec<[u32; 2]> = (0..40u32)
                        .filter(|&p| seen[p as usize][a] && seen[p as usize][b])
                        .filter(|_| rng.random_bool(0.8))
                        .map(|p| [p, p])
                        .collect();
                    for _ in 0..rng.random_range(0..3) {
                        m.push([rng.random_range(0..60u32), rng.random_range(0..60u32)]);
                    }
                    if !m.is_empty() {
                        let angle = rng.random_range(0.0..10.0f32);
                        cache.insert((a, b), Ok(verified(&m, angle, m.len(), 5.0)));
                        edges.push((a, b));
                    }
                }
            }
            // Some edges stay out of the selection: pairs to estimate.
            let selected: Vec<(usize, usize)> = edges
                .iter()
                .copied()
                .filter(|_| rng.random_bool(0.7))
                .collect();
            // The same matches, every one spilled to disk past a budget of nothing.
            let dir = tempfile::tempdir().unwrap();
            let mut spilled = crate::Verifications::within(0, dir.path());
            for (k, e) in cache.heads() {
                spilled.insert(k, Ok(cache.verified(&k).unwrap().unwrap().into_owned()));
                assert!(e.is_ok());
            }
            assert_eq!(spilled.spilled(), edges.len());
            for max_len in [3, 6, 100] {
                let dense = transitive_estimates(&selected, &cache, max_len);
                assert_eq!(
                    dense,
                    hashed_reference(&selected, &cache, max_len),
                    "seed {seed}, max_len {max_len}"
                );
                assert_eq!(dense, transitive_estimates(&selected, &spilled, max_len));
                estimated += dense.len();
            }
        }
        assert!(estimated > 50, "the cases estimate pairs: {estimated}");
    }

    #[test]
    fn tracks_through_a_chain_estimate_the_far_pair() {
        // 0–1 and 1–2 share keypoints 0..120 of image 1; 2–3 continues 60 of them.
        let m01: Vec<[u32; 2]> = (0..150).map(|k| [k, k]).collect();
        let m12: Vec<[u32; 2]> = (0..120).map(|k| [k, k + 1000]).collect();
        let m23: Vec<[u32; 2]> = (0..60).map(|k| [k + 1000, k]).collect();
        let mut cache = Cache::default();
        cache.insert((0, 1), Ok(verified(&m01, 6.0, 150, 6.0)));
        cache.insert((1, 2), Ok(verified(&m12, 7.0, 120, 7.0)));
        cache.insert((2, 3), Ok(verified(&m23, 5.0, 60, 5.0)));
        let est = transitive_estimates(&[(0, 1), (1, 2), (2, 3)], &cache, 16);
        let e02 = est[&(0, 2)];
        assert_eq!(e02.shared_tracks, 120);
        assert!((e02.angle_deg - 13.0).abs() < 1e-6);
        let e03 = est[&(0, 3)];
        assert_eq!(e03.shared_tracks, 60);
        assert!((e03.angle_deg - 18.0).abs() < 1e-6);
        assert_eq!(est[&(1, 3)].shared_tracks, 60);
        assert!(
            !est.contains_key(&(0, 1)),
            "direct edges are not candidates"
        );
        // Searching: (0, 3) has the angle but half the tracks (60·2 ≥ 100), (0, 2) too little angle.
        let cfg = InitPairConfig::default();
        let cands = search_candidates(&cfg, &est, &[(0, 1), (0, 2), (1, 3)], &[(0, 1)]);
        assert_eq!(cands[0], ((0, 3), InitSource::Transitive));
        assert!(cands.contains(&((0, 2), InitSource::Ranking)));
        assert!(
            !cands.iter().any(|c| c.0 == (0, 1)),
            "a selected edge is no candidate"
        );
        // Tracks longer than the bound are ignored.
        assert!(transitive_estimates(&[(0, 1), (1, 2), (2, 3)], &cache, 2).is_empty());
    }

    #[test]
    fn best_qualifying_pair_needs_every_criterion() {
        let mut cache = Cache::default();
        let mut v = verified(&[], 0.0, 300, 20.0);
        v.pose.as_mut().unwrap().forward_motion = 0.99; // forward motion: never a start
        cache.insert((0, 1), Ok(v));
        cache.insert((1, 2), Ok(verified(&[], 0.0, 300, 10.0)));
        cache.insert((2, 3), Ok(verified(&[], 0.0, 120, 18.0)));
        cache.insert((3, 4), Ok(verified(&[], 0.0, 400, 30.0)));
        let c = InitCriteria::default();
        // (1, 2) starts only after relaxing the angle (step 2), (2, 3) at once.
        assert_eq!(
            best_qualifying(&c, &cache, [(0, 1), (1, 2), (2, 3)]),
            Some(((2, 3), 0))
        );
        assert_eq!(
            best_qualifying(&c, &cache, [(2, 3), (3, 4)]),
            Some(((3, 4), 0))
        );
        assert_eq!(
            best_qualifying(&c, &cache, [(0, 1), (1, 2)]),
            Some(((1, 2), 2))
        );
        assert_eq!(best_qualifying(&c, &cache, [(0, 1)]), None, "forward");
    }

    #[test]
    fn histogram_bins() {
        assert_eq!(
            angle_histogram([0.5, 3.0, 3.9, 16.0, 45.0]),
            vec![1, 2, 0, 0, 1, 1]
        );
    }
}
