//! Densification: after connectivity, more verified edges per image, so COLMAP's mapper has loops
//! and triangles to register against (the builder's `extra`, `densify_min_inliers` and
//! `weak_extra` settings; measured in docs/evaluation.md).

use crate::config::{BuilderConfig, Densify, ANGLE_TARGET_DEG, DENSIFY_TRIES_PER_EDGE};
use crate::edges::{by_query, key, verified, verify_uncached, Cache, GraphEdge, Pending};
use crate::result::BuildResult;
use crate::verify::Verifier;
use petgraph::unionfind::UnionFind;
use std::collections::{HashMap, HashSet};
use vop_score::candidates::CandidateList;

/// Images of weak scenes ([`BuilderConfig::weak_extra`]): a component of ≥ 2 images whose
/// initial pair needs COLMAP's relaxed criteria or has none (recorded by the initial-pair search;
/// without the search, unknown, so not weak on that count), or whose selected edges' median
/// inliers fall below `weak_inliers`. Both say the mapper will have little to start and grow from.
pub(crate) fn weak_images(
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
pub(crate) fn growth_order(n: usize, tree: &[GraphEdge]) -> Vec<Option<usize>> {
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
pub(crate) fn densify_growth(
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
            if let Some(Ok(v)) = cache.head(&k).as_deref() {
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

/// Small weak scenes ([`BuilderConfig::small_scene`]): every candidate pair (either direction)
/// inside a weak component of at most `small_scene` images, verified in one wave; each with
/// enough inliers becomes an edge. A failed pair stays out, as everywhere.
pub(crate) fn complete_small_scenes(
    cands: &CandidateList,
    verifier: &dyn Verifier,
    cfg: &BuilderConfig,
    comps: &[Vec<usize>],
    weak: &[bool],
    cache: &mut Cache,
    res: &mut BuildResult,
) -> Result<(), Pending> {
    let n = cands.names.len();
    let mut comp_of = vec![usize::MAX; n];
    for (c, members) in comps.iter().enumerate() {
        if (3..=cfg.small_scene).contains(&members.len()) && members.iter().all(|&v| weak[v]) {
            for &v in members {
                comp_of[v] = c;
            }
        }
    }
    let inside = |a: usize, b: usize| {
        a < n && b < n && a != b && comp_of[a] != usize::MAX && comp_of[a] == comp_of[b]
    };
    let mut have: HashSet<(usize, usize)> = res.edges().map(|e| (e.a, e.b)).collect();
    let mut wave: Vec<(usize, usize)> = cands
        .pairs
        .iter()
        .filter(|c| inside(c.query, c.db))
        .map(|c| key(c.query, c.db))
        .filter(|k| !have.contains(k))
        .collect();
    wave.sort_unstable();
    wave.dedup();
    res.stats.small_scene_ransacs +=
        verify_uncached(verifier, cache, wave.clone(), cfg.seed)?.len();
    let before = res.extra_edges.len();
    for k in wave {
        if let Some(Ok(v)) = cache.head(&k).as_deref() {
            if v.inliers > cfg.min_inliers && have.insert(k) {
                res.extra_edges.push(GraphEdge {
                    a: k.0,
                    b: k.1,
                    inliers: v.inliers,
                });
            }
        }
    }
    res.stats.small_scene_added = res.extra_edges.len() - before;
    Ok(())
}

/// Predicted baseline between images of one tree: for every image, the sum of the median
/// triangulation angles of the verified edges along the tree path to each other image of its
/// component (an upper bound of the pair's angle by the triangle inequality on the viewing rays,
/// equal for collinear motion). Paths longer than [`ANGLE_PATH_HOPS`] are not followed.
pub(crate) fn tree_path_angles(
    n: usize,
    tree: &[GraphEdge],
    cache: &Cache,
) -> Vec<HashMap<usize, f64>> {
    let mut adj: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
    for e in tree {
        let a = verified(cache, (e.a, e.b))
            .and_then(|v| v.tri_angle_deg())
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
pub(crate) fn densify(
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
            .filter(|&(q, d)| match cache.head(&key(q, d)).as_deref() {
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
            if let Some(Ok(v)) = cache.head(&k).as_deref() {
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
