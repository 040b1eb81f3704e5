//! The pose graph's verified edges in a COLMAP database, so the mapper runs on them without any
//! further matching. The database format itself (schema, blobs, transactions) lives in
//! `vop_features::colmap_db`; this module decides what of a build goes in.

use crate::error::Result;
use std::path::{Path, PathBuf};
use vop_features::colmap_db::{self, DbImage, DbSummary, TwoView};
use vop_graph::verify::Verifier;
use vop_graph::BuildResult;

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

/// Adds the graph's verified edges to an existing COLMAP database whose keypoints vop matched
/// (the COLMAP-verifier path). One transaction; a locked database or another schema is an error
/// and leaves the file untouched.
pub fn add_verified(path: &Path, names: &[String], build: &BuildResult) -> Result<DbSummary> {
    Ok(colmap_db::add_two_views(path, names, &two_views(build))?)
}

/// Writes a complete COLMAP database of a run: every image with the verifier's features (its
/// size from them, else from the file header), EXIF focal lengths as the verifier read them, and
/// the graph's verified edges.
pub fn write_run(
    db: &Path,
    names: &[String],
    paths: &[PathBuf],
    build: &BuildResult,
    verifier: &dyn Verifier,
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
    let s = colmap_db::create(db, &imgs, &|i| verifier.keypoints(i), &two_views(build))?;
    tracing::info!(
        images = s.images,
        geometries = s.geometries,
        "wrote {}",
        db.display()
    );
    Ok(s)
}
