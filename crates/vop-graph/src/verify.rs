//! Verifiers: decide whether an image pair has a consistent two-view geometry.
//!
//! A [`Verifier`] is the only place where pixels meet geometry. Variants plug in behind that one
//! method: [`BuiltinVerifier`] (pure-Rust DoG features, mutual ratio matching, RANSAC on F),
//! [`ColmapVerifier`] (same matching and RANSAC on the SIFT features COLMAP already extracted into
//! its database), and [`ReplayVerifier`] (recorded inlier counts: re-run the builder with other
//! settings without any image work). Results depend only on the pair and the seed, never on the
//! order of calls, which is what lets the builder verify speculatively in parallel.

use crate::error::{GraphError, Result};
use crate::essential::EssentialEstimator;
use crate::feature_cache::FeatureCache;
use crate::features::{extract, FeatureConfig, Features, DESC_DIM};
use crate::geometry::{calibration, essential_from_fundamental};
use crate::matching::{match_descriptors, MatchConfig};
use crate::pose::{normalise, pose_from_essential, TwoViewPose, PRIOR_FOCAL_FACTOR};
use crate::ransac::{ransac, FundamentalEstimator, RansacConfig};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

/// COLMAP `TwoViewGeometry::ConfigurationType` codes that vop writes.
pub mod config_type {
    /// No geometry.
    pub const UNDEFINED: u32 = 0;
    /// Too few inliers.
    pub const DEGENERATE: u32 = 1;
    /// Essential matrix (focal lengths known).
    pub const CALIBRATED: u32 = 2;
    /// Fundamental matrix.
    pub const UNCALIBRATED: u32 = 3;
}

/// Outcome of verifying one pair.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Verification {
    /// Tentative matches before RANSAC.
    pub tentative: usize,
    /// Inlier matches (keypoint index in a, keypoint index in b).
    pub inlier_matches: Vec<[u32; 2]>,
    /// Inlier count (equals `inlier_matches.len()` except for replayed results).
    pub inliers: usize,
    /// Fundamental matrix, row-major, when estimated.
    pub f: Option<[f64; 9]>,
    /// Essential matrix, row-major, when focal lengths are known.
    pub e: Option<[f64; 9]>,
    /// COLMAP configuration type (see [`config_type`]).
    pub config: u32,
    /// Relative pose and triangulation angles of the inliers (from E; for an F-only pair from
    /// E = K_bᵀ F K_a with COLMAP's prior focal length). `None` when no geometry was found or the
    /// result was replayed without one.
    pub pose: Option<TwoViewPose>,
}

impl Verification {
    /// Median triangulation angle of the inliers, degrees, when known.
    pub fn tri_angle_deg(&self) -> Option<f64> {
        self.pose.as_ref().map(|p| p.tri_angle_deg)
    }
}

/// A pair verifier. Implementations must be deterministic per (pair, seed).
pub trait Verifier: Send + Sync {
    /// Verifies images `a` and `b` (positions in the builder's image list).
    fn verify(&self, a: usize, b: usize, seed: u64) -> Result<Verification>;
    /// Keypoints of image `i` (x, y in pixels), for exporters; empty when not applicable.
    fn keypoints(&self, _i: usize) -> Option<Arc<Features>> {
        None
    }
    /// EXIF focal length of image `i` in pixels, when the verifier read the image.
    fn exif_focal_px(&self, _i: usize) -> Option<f64> {
        None
    }
}

/// Settings of the feature-based verifiers.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct VerifyConfig {
    /// Detector/descriptor.
    pub features: FeatureConfig,
    /// Matching.
    pub matching: MatchConfig,
    /// RANSAC.
    pub ransac: RansacConfig,
    /// Fit an essential matrix (5-point) instead of F when both focal lengths are known.
    /// Default on; off reproduces the uncalibrated path for every pair.
    #[serde(default = "yes")]
    pub essential: bool,
}

fn yes() -> bool {
    true
}

impl Default for VerifyConfig {
    fn default() -> Self {
        VerifyConfig {
            // Upsampled (first octave −1, as COLMAP's SIFT): about three times more keypoints, which
            // lifted agreement with COLMAP's decision on the forward-motion set from 83 % to 91 %
            // (docs/evaluation.md) for about three times the extraction cost.
            features: FeatureConfig {
                upsample: true,
                ..FeatureConfig::default()
            },
            matching: MatchConfig::default(),
            ransac: RansacConfig::default(),
            essential: true,
        }
    }
}

/// Per-pair seed: independent of visiting order.
pub fn pair_seed(seed: u64, a: usize, b: usize) -> u64 {
    let (lo, hi) = (a.min(b) as u64, a.max(b) as u64);
    let mut z = seed ^ (lo << 32 | hi).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Matches `(index in a, index in b, ratio)` with their positions in image a and in image b.
pub type TentativeMatches = (Vec<(u32, u32, f32)>, Vec<[f64; 2]>, Vec<[f64; 2]>);

/// Tentative matches `(index in a, index in b, ratio)` of two feature sets and their keypoint
/// positions in pixels; best (lowest ratio) first when PROSAC samples from them, by index in a
/// otherwise.
pub fn tentative_matches(fa: &Features, fb: &Features, cfg: &VerifyConfig) -> TentativeMatches {
    let mut m = match_descriptors(&fa.descriptors, &fb.descriptors, &cfg.matching);
    if cfg.ransac.prosac {
        m.sort_by(|x, y| x.2.total_cmp(&y.2).then(x.0.cmp(&y.0)));
    }
    let at = |f: &Features, k: u32| {
        let kp = f.keypoints[k as usize];
        [f64::from(kp.x), f64::from(kp.y)]
    };
    let pa = m.iter().map(|&(i, _, _)| at(fa, i)).collect();
    let pb = m.iter().map(|&(_, j, _)| at(fb, j)).collect();
    (m, pa, pb)
}

/// Matches and verifies two feature sets. With both focal lengths (pixels) known, RANSAC fits an
/// essential matrix with the 5-point solver; otherwise a fundamental matrix with 7 points.
pub fn verify_features(
    fa: &Features,
    fb: &Features,
    focal: (Option<f64>, Option<f64>),
    cfg: &VerifyConfig,
    seed: u64,
) -> Verification {
    let (m, pa, pb) = tentative_matches(fa, fb, cfg);
    let mut v = Verification {
        tentative: m.len(),
        ..Default::default()
    };
    let calibrated = match focal {
        (Some(f1), Some(f2)) if cfg.essential && f1 > 0.0 && f2 > 0.0 => Some((
            calibration(f1, fa.width, fa.height),
            calibration(f2, fb.width, fb.height),
        )),
        _ => None,
    };
    let essential = calibrated
        .as_ref()
        .and_then(|(ka, kb)| EssentialEstimator::new(&pa, &pb, ka, kb));
    let found = match &essential {
        Some(est) => ransac(est, &cfg.ransac, seed),
        None => ransac(&FundamentalEstimator { a: &pa, b: &pb }, &cfg.ransac, seed),
    };
    let Some(c) = found else {
        v.config = config_type::DEGENERATE;
        return v;
    };
    v.f = Some(row_major(&c.model));
    v.config = config_type::UNCALIBRATED;
    let (ka, kb) = match calibrated {
        Some((ka, kb)) if essential.is_some() => {
            v.config = config_type::CALIBRATED;
            (ka, kb)
        }
        // COLMAP's prior for an unknown camera, so that an F-only pair still has a baseline.
        _ => (prior_calibration(fa), prior_calibration(fb)),
    };
    // The model is K_b⁻ᵀ E K_a⁻¹ (or F): E = K_bᵀ F K_a, normalised to σ = 1.
    let e = essential_from_fundamental(&c.model, &ka, &kb);
    let e = e / e.norm().max(1e-300);
    if v.config == config_type::CALIBRATED {
        v.e = Some(row_major(&e));
    }
    if let (Some(ka_inv), Some(kb_inv)) = (ka.try_inverse(), kb.try_inverse()) {
        let na = normalise(
            &ka_inv,
            &c.inliers.iter().map(|&k| pa[k]).collect::<Vec<_>>(),
        );
        let nb = normalise(
            &kb_inv,
            &c.inliers.iter().map(|&k| pb[k]).collect::<Vec<_>>(),
        );
        v.pose = pose_from_essential(&e, &na, &nb);
    }
    // Inliers sorted by keypoint index, the per-point angles kept aligned with them.
    let mut inl: Vec<([u32; 2], f32)> = c
        .inliers
        .iter()
        .enumerate()
        .map(|(j, &k)| {
            let angle = v.pose.as_ref().map_or(0.0, |p| p.point_angles_deg[j]);
            ([m[k].0, m[k].1], angle)
        })
        .collect();
    inl.sort_unstable_by_key(|x| x.0);
    v.inlier_matches = inl.iter().map(|x| x.0).collect();
    if let Some(p) = v.pose.as_mut() {
        p.point_angles_deg = inl.iter().map(|x| x.1).collect();
    }
    v.inliers = v.inlier_matches.len();
    v
}

/// Pinhole calibration with COLMAP's prior focal length (1.2 × the longer side).
fn prior_calibration(f: &Features) -> nalgebra::Matrix3<f64> {
    let side = f64::from(f.width.max(f.height)).max(1.0);
    calibration(PRIOR_FOCAL_FACTOR * side, f.width, f.height)
}

fn row_major(m: &nalgebra::Matrix3<f64>) -> [f64; 9] {
    let mut o = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            o[r * 3 + c] = m[(r, c)];
        }
    }
    o
}

/// Features of one image and its EXIF focal length (pixels), or why the image could not be read.
type Cached = std::result::Result<(Arc<Features>, Option<f64>), String>;

/// The built-in verifier: features extracted once per image (lazily, thread-safe) and cached.
pub struct BuiltinVerifier {
    paths: Vec<PathBuf>,
    focal_override: Option<f64>,
    cfg: VerifyConfig,
    cache: Vec<OnceLock<Cached>>,
    disk: Option<FeatureCache>,
    disk_hits: AtomicUsize,
}

impl BuiltinVerifier {
    /// A verifier over `paths` (builder positions). Focal lengths come from EXIF unless
    /// `focal_override` (pixels) is given for all images.
    pub fn new(paths: Vec<PathBuf>, focal_override: Option<f64>, cfg: VerifyConfig) -> Self {
        let cache = (0..paths.len()).map(|_| OnceLock::new()).collect();
        BuiltinVerifier {
            paths,
            focal_override,
            cfg,
            cache,
            disk: None,
            disk_hits: AtomicUsize::new(0),
        }
    }

    /// Also keeps features in `cache` on disk: read from there when present, written after
    /// extraction otherwise.
    pub fn with_disk_cache(mut self, cache: FeatureCache) -> Self {
        self.disk = Some(cache);
        self
    }

    /// Hands over features of image `i` that were extracted earlier in the same run with this
    /// verifier's settings (and writes them to the disk cache, if one is set). Returns false, and
    /// changes nothing, when image `i` already has features or is out of range.
    pub fn preload(&self, i: usize, f: Arc<Features>, focal_px: Option<f64>) -> bool {
        let Some(slot) = self.cache.get(i) else {
            return false;
        };
        if slot.get().is_some() {
            return false;
        }
        if let Some(d) = &self.disk {
            let path = &self.paths[i];
            match std::fs::read(path) {
                Ok(bytes) if !d.path_for(&bytes).exists() => {
                    if let Err(e) = d.store(&bytes, &f, focal_px) {
                        tracing::warn!("{}: features not cached: {e}", path.display());
                    }
                }
                _ => {}
            }
        }
        slot.set(Ok((f, focal_px))).is_ok()
    }

    /// Images whose features came from the disk cache so far.
    pub fn disk_hits(&self) -> usize {
        self.disk_hits.load(Ordering::Relaxed)
    }

    fn load(&self, i: usize) -> std::result::Result<(Arc<Features>, Option<f64>), String> {
        let path = &self.paths[i];
        let bytes =
            std::fs::read(path).map_err(|e| vop_score::ScoreError::io(path, e).to_string())?;
        if let Some((f, focal)) = self.disk.as_ref().and_then(|d| d.load(&bytes)) {
            self.disk_hits.fetch_add(1, Ordering::Relaxed);
            return Ok((Arc::new(f), focal));
        }
        let img = vop_score::image_io::decode_image(
            path,
            &bytes,
            vop_score::image_io::DEFAULT_MAX_ALLOC_BYTES,
        )
        .map_err(|e| e.to_string())?;
        let f = extract(&img.rgb, &self.cfg.features);
        if let Some(Err(e)) = self
            .disk
            .as_ref()
            .map(|d| d.store(&bytes, &f, img.focal_px))
        {
            tracing::warn!("{}: features not cached: {e}", path.display());
        }
        Ok((Arc::new(f), img.focal_px))
    }

    fn cached(&self, i: usize) -> Result<(Arc<Features>, Option<f64>)> {
        let slot = self
            .cache
            .get(i)
            .ok_or_else(|| GraphError::Invalid(format!("image position {i} out of range")))?;
        slot.get_or_init(|| self.load(i))
            .clone()
            .map_err(GraphError::Invalid)
    }

    /// Features of image `i`, extracted on first use.
    pub fn features(&self, i: usize) -> Result<Arc<Features>> {
        self.cached(i).map(|c| c.0)
    }

    /// Extracts the features of every image now (in parallel), e.g. to time extraction.
    pub fn warm_up(&self, progress: &(dyn Fn() + Sync)) {
        use rayon::prelude::*;
        (0..self.paths.len()).into_par_iter().for_each(|i| {
            let _ = self.cached(i);
            progress();
        });
    }
}

impl Verifier for BuiltinVerifier {
    fn verify(&self, a: usize, b: usize, seed: u64) -> Result<Verification> {
        let ((fa, exif_a), (fb, exif_b)) = (self.cached(a)?, self.cached(b)?);
        let focal = (
            self.focal_override.or(exif_a),
            self.focal_override.or(exif_b),
        );
        Ok(verify_features(&fa, &fb, focal, &self.cfg, seed))
    }
    fn keypoints(&self, i: usize) -> Option<Arc<Features>> {
        self.features(i).ok()
    }
    fn exif_focal_px(&self, i: usize) -> Option<f64> {
        self.cached(i).ok().and_then(|c| c.1)
    }
}

/// Verifies with the SIFT features that COLMAP's `feature_extractor` wrote into `database.db`.
pub struct ColmapVerifier {
    features: Vec<Arc<Features>>,
    cfg: VerifyConfig,
}

impl ColmapVerifier {
    /// Loads keypoints and descriptors of `names` (builder order) from the database at `db`.
    pub fn open(db: &Path, names: &[String], cfg: VerifyConfig) -> Result<Self> {
        let err = |r: String| GraphError::Database {
            path: db.display().to_string(),
            reason: r,
        };
        let conn =
            rusqlite::Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
                .map_err(|e| err(e.to_string()))?;
        let mut ids = HashMap::new();
        {
            // Image sizes from the cameras table: the relative pose of an F-only pair uses
            // COLMAP's prior focal length, which needs them.
            let mut st = conn
                .prepare(
                    "SELECT images.image_id, images.name, cameras.width, cameras.height \
                     FROM images LEFT JOIN cameras ON images.camera_id = cameras.camera_id",
                )
                .map_err(|e| err(format!("not a COLMAP database ({e})")))?;
            let rows = st
                .query_map([], |r| {
                    Ok((
                        r.get::<_, i64>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, Option<i64>>(2)?.unwrap_or(0),
                        r.get::<_, Option<i64>>(3)?.unwrap_or(0),
                    ))
                })
                .map_err(|e| err(e.to_string()))?;
            for row in rows {
                let (id, name, w, h) = row.map_err(|e| err(e.to_string()))?;
                let size = |v: i64| u32::try_from(v).unwrap_or(0);
                ids.insert(name, (id, size(w), size(h)));
            }
        }
        let mut features = Vec::with_capacity(names.len());
        for name in names {
            let (id, width, height) = *ids
                .get(name)
                .ok_or_else(|| err(format!("image {name} is not in the database")))?;
            let (rows, cols, kp) = read_blob(&conn, "keypoints", id)
                .map_err(|e| err(format!("keypoints of {name}: {e}")))?;
            let (drows, dcols, desc) = read_blob(&conn, "descriptors", id)
                .map_err(|e| err(format!("descriptors of {name}: {e}")))?;
            let mut f = decode_colmap_features(rows, cols, &kp, drows, dcols, &desc)
                .map_err(|r| err(format!("{name}: {r}")))?;
            (f.width, f.height) = (width, height);
            features.push(Arc::new(f));
        }
        Ok(ColmapVerifier { features, cfg })
    }
}

/// `(rows, cols, data)` of image `id` in a COLMAP blob table (`keypoints`, `descriptors`).
fn read_blob(
    conn: &rusqlite::Connection,
    table: &str,
    id: i64,
) -> rusqlite::Result<(i64, i64, Vec<u8>)> {
    conn.query_row(
        &format!("SELECT rows, cols, data FROM {table} WHERE image_id = ?1"),
        [id],
        |r| {
            Ok((
                r.get(0)?,
                r.get(1)?,
                r.get::<_, Option<Vec<u8>>>(2)?.unwrap_or_default(),
            ))
        },
    )
}

/// Decodes COLMAP keypoint (float32, 2/4/6 columns) and descriptor (uint8, 128 columns) blobs.
pub fn decode_colmap_features(
    rows: i64,
    cols: i64,
    kp: &[u8],
    drows: i64,
    dcols: i64,
    desc: &[u8],
) -> std::result::Result<Features, String> {
    if rows < 0 || !(cols == 2 || cols == 4 || cols == 6) {
        return Err(format!("keypoints blob has shape {rows}×{cols}"));
    }
    let (rows, cols) = (rows as usize, cols as usize);
    if kp.len()
        != rows
            .checked_mul(cols * 4)
            .ok_or("keypoint size overflows")?
    {
        return Err(format!(
            "keypoints blob has {} bytes, expected {}",
            kp.len(),
            rows * cols * 4
        ));
    }
    if usize::try_from(drows) != Ok(rows)
        || usize::try_from(dcols) != Ok(DESC_DIM)
        || rows.checked_mul(DESC_DIM) != Some(desc.len())
    {
        return Err(format!(
            "descriptors blob has shape {drows}×{dcols}, {} bytes",
            desc.len()
        ));
    }
    let mut f = Features::default();
    for r in 0..rows {
        let at = |c: usize| {
            let o = (r * cols + c) * 4;
            f32::from_le_bytes([kp[o], kp[o + 1], kp[o + 2], kp[o + 3]])
        };
        f.keypoints.push(crate::features::Keypoint {
            x: at(0),
            y: at(1),
            scale: 1.0,
            orientation: 0.0,
            response: 0.0,
        });
        let d = &desc[r * DESC_DIM..(r + 1) * DESC_DIM];
        let n = d
            .iter()
            .map(|&v| f32::from(v).powi(2))
            .sum::<f32>()
            .sqrt()
            .max(1e-6);
        f.descriptors.extend(d.iter().map(|&v| f32::from(v) / n));
    }
    Ok(f)
}

impl Verifier for ColmapVerifier {
    fn verify(&self, a: usize, b: usize, seed: u64) -> Result<Verification> {
        let (fa, fb) = (
            self.features
                .get(a)
                .ok_or_else(|| GraphError::Invalid(format!("no image {a}")))?,
            self.features
                .get(b)
                .ok_or_else(|| GraphError::Invalid(format!("no image {b}")))?,
        );
        Ok(verify_features(fa, fb, (None, None), &self.cfg, seed))
    }
    fn keypoints(&self, i: usize) -> Option<Arc<Features>> {
        self.features.get(i).cloned()
    }
}

/// Median triangulation angle, forward motion and configuration of a recorded verification.
type ReplayedGeometry = (Option<f64>, Option<f64>, Option<u32>);

/// Replays recorded verifications (`nameA nameB inliers [tri_angle_deg forward_motion rotation_deg config]`
/// per line, `-` for an unknown value, `#` comments); pairs missing from the file have 0 inliers.
pub struct ReplayVerifier {
    counts: HashMap<(usize, usize), usize>,
    /// Recorded geometry by pair.
    geometry: HashMap<(usize, usize), ReplayedGeometry>,
}

impl ReplayVerifier {
    /// Parses `text`; names are resolved against `names` (builder order).
    pub fn parse(text: &str, origin: &str, names: &[String]) -> Result<Self> {
        let pos: HashMap<&str, usize> = names
            .iter()
            .enumerate()
            .map(|(i, n)| (n.as_str(), i))
            .collect();
        let mut counts = HashMap::new();
        let mut geometry = HashMap::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let bad = |r: String| GraphError::Replay {
                path: origin.into(),
                line: i + 1,
                reason: r,
            };
            let f: Vec<&str> = line.split_whitespace().collect();
            if f.len() != 3 && f.len() != 7 {
                return Err(bad(
                    "expected `nameA nameB inliers [tri_angle_deg forward_motion rotation_deg config]`"
                        .into(),
                ));
            }
            let a = *pos
                .get(f[0])
                .ok_or_else(|| bad(format!("unknown image {}", f[0])))?;
            let b = *pos
                .get(f[1])
                .ok_or_else(|| bad(format!("unknown image {}", f[1])))?;
            let n: usize = f[2]
                .parse()
                .map_err(|_| bad(format!("bad inlier count {:?}", f[2])))?;
            counts.insert((a.min(b), a.max(b)), n);
            if f.len() == 7 {
                let num = |s: &str, what: &str| -> Result<Option<f64>> {
                    if s == "-" {
                        return Ok(None);
                    }
                    match s.parse::<f64>() {
                        Ok(x) if x.is_finite() => Ok(Some(x)),
                        _ => Err(bad(format!("bad {what} {s:?}"))),
                    }
                };
                let angle = num(f[3], "triangulation angle")?;
                let fwd = num(f[4], "forward motion")?;
                num(f[5], "rotation")?;
                let config = match f[6] {
                    "-" => None,
                    c => Some(c.parse().map_err(|_| bad(format!("bad config {c:?}")))?),
                };
                geometry.insert((a.min(b), a.max(b)), (angle, fwd, config));
            }
        }
        Ok(ReplayVerifier { counts, geometry })
    }

    /// From a map of unordered pairs (lo, hi) to inlier counts.
    pub fn from_counts(counts: HashMap<(usize, usize), usize>) -> Self {
        ReplayVerifier {
            counts,
            geometry: HashMap::new(),
        }
    }

    /// Also replays a median triangulation angle and forward motion for the pair (lo, hi).
    pub fn with_geometry(mut self, pair: (usize, usize), angle_deg: f64, forward: f64) -> Self {
        self.geometry
            .insert(pair, (Some(angle_deg), Some(forward), None));
        self
    }
}

impl Verifier for ReplayVerifier {
    fn verify(&self, a: usize, b: usize, _seed: u64) -> Result<Verification> {
        let k = (a.min(b), a.max(b));
        let n = self.counts.get(&k).copied().unwrap_or(0);
        let (angle, fwd, config) = self.geometry.get(&k).copied().unwrap_or_default();
        Ok(Verification {
            tentative: n,
            inliers: n,
            config: config.unwrap_or(if n > 0 {
                config_type::UNCALIBRATED
            } else {
                config_type::DEGENERATE
            }),
            pose: angle.map(|tri_angle_deg| TwoViewPose {
                tri_angle_deg,
                forward_motion: fwd.unwrap_or(0.0),
                ..Default::default()
            }),
            ..Default::default()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colmap_blob_shapes_that_overflow_are_errors() {
        // 2-column keypoints whose descriptor size (rows × 128) overflows usize.
        let rows = (usize::MAX / 128 + 1) as i64;
        assert!(decode_colmap_features(0, 2, &[], rows, 128, &[]).is_err());
        assert!(decode_colmap_features(1, 2, &[0; 8], -1, 128, &[]).is_err());
        assert!(decode_colmap_features(1, 2, &[0; 8], 1, 128, &[0; 127]).is_err());
        assert!(decode_colmap_features(-3, 2, &[], 0, 128, &[]).is_err());
        let f = decode_colmap_features(1, 4, &[0; 16], 1, 128, &[1; 128]).unwrap();
        assert_eq!((f.keypoints.len(), f.descriptors.len()), (1, 128));
    }
}
