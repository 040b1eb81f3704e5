//! The pose graph's verified edges in a COLMAP database, so the mapper runs on them without any
//! further matching. The database format itself (schema, blobs, transactions) lives in
//! `vop_features::colmap_db`; this module decides what of a build goes in.

use crate::error::Result;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use vop_features::colmap_db::{self, DbImage, DbSummary, TwoView};

use vop_graph::verify::{pair_seed, Verification, Verifier};
use vop_graph::BuildResult;
use vop_io::progress::Progress;

/// The two-view geometries of the graph's edges (forest, densification, initial pairs) that
/// verified, in edge order.
pub fn two_views(build: &BuildResult) -> Vec<TwoView<'_>> {
    build
        .edges()
        .filter_map(|e| match build.verifications.get(&(e.a, e.b)) {
            Some(Ok(v)) => Some(TwoView {
                a: e.a,
                b: e.b,
                matches: &v.inlier_matches,
                f: v.f,
                e: v.e,
            }),
            _ => None,
        })
        .collect()
}

/// Edges re-verified per batch: each batch's dense matches are written before the next is
/// computed, so a run holds one batch of them, not every exported edge's (38 524 edges at 10 000
/// photos held 1.2 GB, docs/scale.md).
fn export_batch() -> usize {
    64 * rayon::current_num_threads().max(1)
}

/// Each edge's re-verification for the database ([`Verifier::export_verification`], seeded per
/// pair from the run's `seed`; edges of a batch in parallel), handed to `write` a batch at a
/// time: `views` with the re-verified matches and geometry where an edge has them. One "database
/// matches" stage on `progress`; returns how many edges were re-verified.
fn export_in_batches(
    views: &[TwoView<'_>],
    build: &BuildResult,
    verifier: &dyn Verifier,
    seed: u64,
    progress: &dyn Progress,
    write: &mut dyn FnMut(&[TwoView]) -> Result<(), vop_features::FeatureError>,
) -> Result<usize, vop_features::FeatureError> {
    progress.begin("database matches", views.len());
    let mut densified = 0;
    for batch in views.chunks(export_batch()) {
        let dense: Vec<Option<Verification>> = batch
            .par_iter()
            .map(|t| {
                let d = match build.verifications.get(&(t.a, t.b)) {
                    Some(Ok(v)) => {
                        verifier.export_verification(t.a, t.b, v, pair_seed(seed, t.a, t.b))
                    }
                    _ => None,
                };
                progress.advance(1);
                d
            })
            .collect();
        let mut batch = batch.to_vec();
        for (t, d) in batch.iter_mut().zip(&dense) {
            if let Some(d) = d {
                t.matches = &d.inlier_matches;
                t.f = d.f;
                t.e = d.e;
                densified += 1;
            }
        }
        write(&batch)?;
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
    let views = two_views(build);
    Ok(colmap_db::add_two_views_in_batches(
        path,
        names,
        &mut |write| export_in_batches(&views, build, verifier, seed, progress, write).map(drop),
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
    let views = two_views(build);
    let mut densified = 0;
    let s = colmap_db::create_in_batches(db, &imgs, &|i| verifier.keypoints(i), &mut |write| {
        densified = export_in_batches(&views, build, verifier, seed, progress, write)?;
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
