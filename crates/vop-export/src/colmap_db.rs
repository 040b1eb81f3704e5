//! The pose graph's verified edges in a COLMAP database, so the mapper runs on them without any
//! further matching. The database format itself (schema, blobs, transactions) lives in
//! `vop_features::colmap_db`; this module decides what of a build goes in.

use crate::error::Result;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use vop_features::colmap_db::{self, DbImage, DbSummary, TwoView};
use vop_graph::builder::BuilderConfig;
use vop_graph::verify::{pair_seed, Verification, Verifier, VerifyConfig};
use vop_graph::BuildResult;
use vop_io::progress::Progress;

/// What a database for COLMAP's mapper needs beyond what pair selection needs. The mapper reads
/// only the database's geometries: it registers a photo from the 3-D points its matches see,
/// so it needs dense matches and loops, where pair selection needs only the right pairs.
/// Measured on the shared sets (docs/evaluation.md, "vop alone"): with the selection defaults
/// (2 048 keypoints, 1 extra edge per image) vop's own database registered 53 of the 81 photos
/// that COLMAP's extract + match registers; the drone flight lost at its weak edges (27–40
/// inliers where COLMAP's SIFT has 200–300) and sacre_coeur's small baselines needed loops.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapperPreset {
    /// Keypoints per image for the built-in verifier (`--database`): as many as COLMAP's SIFT
    /// keeps on a 1 024-px photo.
    pub max_keypoints: usize,
    /// Densification edges per image (`--database`, `--colmap-db`).
    pub extra_edges: usize,
    /// Consecutive failed RANSACs after which a query gives up (0 = never). Every photo attached
    /// counts for the mapper, and top-k already bounds what a singleton costs: with COLMAP's
    /// features two photos' true neighbours sat at ranks 7–8 behind four failures (pipeline (d)).
    pub max_failures: usize,
    /// Lowe ratio of the re-matching of every exported edge under its verified F (`--database`;
    /// `None`: RANSAC's inliers): the mapper's first model needs the wide-baseline pairs'
    /// correspondences (measured: docs/evaluation.md, "Re-matching").
    pub export_ratio: Option<f32>,
}

/// The preset `--database` and `--colmap-db` apply where the user gave no flag.
pub const MAPPER_PRESET: MapperPreset = MapperPreset {
    max_keypoints: 8192,
    extra_edges: 3,
    max_failures: 0,
    export_ratio: Some(0.9),
};

impl MapperPreset {
    /// `v` extracting `self.max_keypoints` per image while deciding on its own `max_keypoints`
    /// strongest (unchanged decisions; the rest feed [`write_run`]'s dense re-verification), and
    /// the re-matching of the exported edges where the preset has it.
    pub fn verifier(&self, mut v: VerifyConfig) -> VerifyConfig {
        if self.max_keypoints > v.features.max_keypoints {
            v.decide_keypoints = Some(v.features.max_keypoints);
            v.features.max_keypoints = self.max_keypoints;
        }
        v.export_ratio = self.export_ratio;
        v
    }

    /// `b` with the preset's densification (loops for the mapper) and give-up rule.
    pub fn builder(&self, mut b: BuilderConfig) -> BuilderConfig {
        b.extra = self.extra_edges;
        b.max_failures = self.max_failures;
        b
    }
}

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

/// Each edge's re-verification for the database ([`Verifier::export_verification`], seeded per
/// pair from the run's `seed`; one "database matches" stage on `progress`, edges in parallel).
fn export_verifications(
    views: &[TwoView<'_>],
    build: &BuildResult,
    verifier: &dyn Verifier,
    seed: u64,
    progress: &dyn Progress,
) -> Vec<Option<Verification>> {
    progress.begin("database matches", views.len());
    let dense = views
        .par_iter()
        .map(|t| {
            let d = match build.verifications.get(&(t.a, t.b)) {
                Some(Ok(v)) => verifier.export_verification(t.a, t.b, v, pair_seed(seed, t.a, t.b)),
                _ => None,
            };
            progress.advance(1);
            d
        })
        .collect();
    progress.end();
    dense
}

/// `views` pointing at the re-verified matches and geometry where an edge has them.
fn use_exported<'a>(views: &mut [TwoView<'a>], dense: &'a [Option<Verification>]) {
    for (t, d) in views.iter_mut().zip(dense) {
        if let Some(d) = d {
            t.matches = &d.inlier_matches;
            t.f = d.f;
            t.e = d.e;
        }
    }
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
    let mut views = two_views(build);
    let dense = export_verifications(&views, build, verifier, seed, progress);
    use_exported(&mut views, &dense);
    Ok(colmap_db::add_two_views(path, names, &views)?)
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
    let mut views = two_views(build);
    let dense = export_verifications(&views, build, verifier, seed, progress);
    use_exported(&mut views, &dense);
    let s = colmap_db::create(db, &imgs, &|i| verifier.keypoints(i), &views)?;
    tracing::info!(
        images = s.images,
        geometries = s.geometries,
        densified = dense.iter().filter(|d| d.is_some()).count(),
        "wrote {}",
        db.display()
    );
    Ok(s)
}
