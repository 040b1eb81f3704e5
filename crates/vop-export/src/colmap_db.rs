//! The pose graph's verified edges in a COLMAP database, so the mapper runs on them without any
//! further matching. The database format itself (schema, blobs, transactions) lives in
//! `vop_features::colmap_db`; this module decides what of a build goes in.

use crate::error::Result;
use rayon::prelude::*;
use std::borrow::Cow;
use std::path::{Path, PathBuf};
use vop_features::colmap_db::{self, DbImage, DbSummary, TwoView};

use vop_graph::verify::{pair_seed, Verification, Verifier};
use vop_graph::BuildResult;
use vop_io::progress::Progress;

/// The graph's edges (forest, densification, initial pairs) that verified, in
/// [`locality_order`].
fn verified_edges(build: &BuildResult) -> Vec<(usize, usize)> {
    let mut edges: Vec<(usize, usize)> = build
        .edges()
        .map(|e| (e.a, e.b))
        .filter(|k| matches!(build.verifications.head(k).as_deref(), Some(Ok(_))))
        .collect();
    locality_order(&mut edges);
    edges
}

/// Sorts `edges` so that each photo's edges come close together: photos are numbered in
/// breadth-first order over the edges (each component from its lowest position, neighbours in
/// ascending order, as Cuthill–McKee numbers a sparse matrix to narrow its band), and edges
/// sorted by their ends' numbers. The export reads both photos' features for every edge; past the
/// feature budget the least recently used are read again from the database or the spill, and in
/// the builder's order, whose photos are spread over the whole collection, most reads were
/// again-reads. The rows written do not depend on the order.
fn locality_order(edges: &mut [(usize, usize)]) {
    let n = edges.iter().map(|&(a, b)| a.max(b) + 1).max().unwrap_or(0);
    let mut adj: Vec<Vec<usize>> = vec![Vec::new(); n];
    for &(a, b) in edges.iter() {
        adj[a].push(b);
        adj[b].push(a);
    }
    let mut rank = vec![usize::MAX; n];
    let mut next = 0;
    let mut queue = std::collections::VecDeque::new();
    for start in 0..n {
        if rank[start] != usize::MAX || adj[start].is_empty() {
            continue;
        }
        rank[start] = next;
        next += 1;
        queue.push_back(start);
        while let Some(v) = queue.pop_front() {
            let mut nb = std::mem::take(&mut adj[v]);
            nb.sort_unstable();
            for &w in &nb {
                if rank[w] == usize::MAX {
                    rank[w] = next;
                    next += 1;
                    queue.push_back(w);
                }
            }
        }
    }
    edges.sort_by_key(|&(a, b)| {
        let (x, y) = (rank[a], rank[b]);
        (x.min(y), x.max(y))
    });
}

/// Edges exported per batch: each batch's verifications (read back where the builder spilled
/// their matches) and dense re-matches are written before the next is computed, so a run holds
/// one batch of them, not every exported edge's (38 524 edges at 10 000 photos held 1.2 GB,
/// docs/scale.md).
fn export_batch() -> usize {
    64 * rayon::current_num_threads().max(1)
}

/// Each verified edge's two-view geometry handed to `write` a batch at a time, re-verified for
/// the database where the verifier does that ([`Verifier::export_verification`], seeded per pair
/// from the run's `seed`; edges of a batch in parallel). One "database matches" stage on
/// `progress`; returns how many edges were re-verified.
fn export_in_batches(
    edges: &[(usize, usize)],
    build: &BuildResult,
    verifier: &dyn Verifier,
    seed: u64,
    progress: &dyn Progress,
    write: &mut dyn FnMut(&[TwoView]) -> Result<(), vop_features::FeatureError>,
) -> Result<usize, vop_features::FeatureError> {
    progress.begin("database matches", edges.len());
    let mut densified = 0;
    for batch in edges.chunks(export_batch()) {
        type Exported<'a> = (Cow<'a, Verification>, Option<Verification>);
        let done: Vec<Option<Exported>> = batch
            .par_iter()
            .map(|&(a, b)| {
                let d = build.verifications.verified(&(a, b))?.map(|v| {
                    let dense = verifier.export_verification(a, b, &v, pair_seed(seed, a, b));
                    (v, dense)
                });
                progress.advance(1);
                Ok(d)
            })
            .collect::<Result<_, vop_io::IoError>>()?;
        let views: Vec<TwoView> = batch
            .iter()
            .zip(&done)
            .filter_map(|(&(a, b), d)| {
                let (v, dense) = d.as_ref()?;
                let x = dense.as_ref().unwrap_or(v);
                Some(TwoView {
                    a,
                    b,
                    matches: &x.inlier_matches,
                    f: x.f,
                    e: x.e,
                })
            })
            .collect();
        densified += done.iter().flatten().filter(|d| d.1.is_some()).count();
        write(&views)?;
    }
    progress.end();
    Ok(densified)
}

/// Adds the graph's verified edges to an existing COLMAP database whose keypoints vop matched
/// (the COLMAP-verifier path), each re-verified for the mapper where `verifier` does that (the
/// re-matching of `--colmap-db`). One transaction; a locked database or another schema is an
/// error and leaves the file untouched.
pub fn add_verified(
    path: &Path,
    names: &[String],
    build: &BuildResult,
    verifier: &dyn Verifier,
    seed: u64,
    progress: &dyn Progress,
) -> Result<DbSummary> {
    let edges = verified_edges(build);
    Ok(colmap_db::add_two_views_in_batches(
        path,
        names,
        &mut |write| export_in_batches(&edges, build, verifier, seed, progress, write).map(drop),
    )?)
}

/// Writes a complete COLMAP database of a run: every image with the verifier's features (its
/// size from them, else from the file header), EXIF focal lengths as the verifier read them, and
/// the graph's verified edges, each re-verified on the verifier's denser features where it holds
/// more than it decided on (`seed`: the run's, so each pair gets its decision's RANSAC seed; one
/// "database matches" stage on `progress`, edges in parallel).
pub fn write_run(
    db: &Path,
    names: &[String],
    paths: &[PathBuf],
    build: &BuildResult,
    verifier: &dyn Verifier,
    seed: u64,
    progress: &dyn Progress,
) -> Result<DbSummary> {
    let mut imgs = Vec::with_capacity(names.len());
    for (i, (n, p)) in names.iter().zip(paths).enumerate() {
        let (width, height) = match verifier.keypoints(i) {
            Some(f) if f.width > 0 => (f.width, f.height),
            _ => {
                image::image_dimensions(p).map_err(|e| vop_io::IoError::image(p, e.to_string()))?
            }
        };
        imgs.push(DbImage {
            name: n.clone(),
            width,
            height,
            focal_px: verifier.exif_focal_px(i),
        });
    }
    let edges = verified_edges(build);
    let mut densified = 0;
    let s = colmap_db::create_in_batches(db, &imgs, &|i| verifier.keypoints(i), &mut |write| {
        densified = export_in_batches(&edges, build, verifier, seed, progress, write)?;
        Ok(())
    })?;
    tracing::info!(
        images = s.images,
        geometries = s.geometries,
        densified,
        "wrote {}",
        db.display()
    );
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::locality_order;

    /// Photos read from outside a least-recently-used cache of `capacity` photos, edge by edge.
    fn reads(edges: &[(usize, usize)], capacity: usize) -> usize {
        let mut held: Vec<usize> = Vec::new();
        let mut n = 0;
        for &(a, b) in edges {
            for p in [a, b] {
                if let Some(i) = held.iter().position(|&h| h == p) {
                    held.remove(i);
                } else {
                    n += 1;
                    if held.len() == capacity {
                        held.remove(0);
                    }
                }
                held.push(p);
            }
        }
        n
    }

    #[test]
    fn photos_of_neighbouring_edges_are_read_once() {
        // Two components: a chain of 300 photos with chords 2 and 3 apart (the builder's tree,
        // densification and loop edges), and a ring of 100; positions scattered (a seeded
        // permutation), edges in a seeded random order as the builder's rounds leave them.
        let mut state = 7u64;
        let mut rnd = |m: usize| {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (state >> 33) as usize % m
        };
        let mut pos: Vec<usize> = (0..400).collect();
        for i in (1..pos.len()).rev() {
            pos.swap(i, rnd(i + 1));
        }
        let mut edges = Vec::new();
        for i in 0..300 {
            for d in [1, 2, 3] {
                if i + d < 300 {
                    edges.push((pos[i], pos[i + d]));
                }
            }
        }
        for i in 0..100 {
            edges.push((pos[300 + i], pos[300 + (i + 1) % 100]));
        }
        let edges: Vec<(usize, usize)> = edges
            .into_iter()
            .map(|(a, b)| (a.min(b), a.max(b)))
            .collect();
        let mut given = edges.clone();
        for i in (1..given.len()).rev() {
            given.swap(i, rnd(i + 1));
        }
        let mut ordered = given.clone();
        locality_order(&mut ordered);
        let (mut x, mut y) = (ordered.clone(), edges.clone());
        x.sort_unstable();
        y.sort_unstable();
        assert_eq!(x, y, "the same edges");
        let (before, after) = (reads(&given, 16), reads(&ordered, 16));
        assert!(before > 1_500, "{before}");
        assert!(
            after <= 440,
            "each photo read about once: {after} reads of 400 photos"
        );
        let mut again = given;
        again.reverse();
        locality_order(&mut again);
        assert_eq!(
            again, ordered,
            "the order depends on the edges, not on how they came"
        );
    }
}
