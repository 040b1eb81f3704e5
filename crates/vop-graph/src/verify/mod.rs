//! Verifiers: decide whether an image pair has a consistent two-view geometry.
//!
//! A [`Verifier`] is the only place where pixels meet geometry. Variants plug in behind that one
//! method, one file each: [`BuiltinVerifier`] (pure-Rust DoG features, mutual ratio matching, RANSAC on F),
//! [`ColmapVerifier`] (same matching and RANSAC on the SIFT features COLMAP already extracted into
//! its database), [`ReplayVerifier`] (recorded inlier counts: re-run the builder with other
//! settings without any image work) and [`RecordedVerifier`] (complete verifications made
//! elsewhere, `vop verify` on other machines: the builder asks for the pairs it lacks). Results depend only on the pair and the seed, never on the
//! order of calls, which is what lets the builder verify speculatively in parallel.

mod builtin;
mod colmap;
mod recent;
mod recorded;
mod replay;
pub mod verified_file;

pub use builtin::BuiltinVerifier;
pub use colmap::ColmapVerifier;
pub use recorded::RecordedVerifier;
pub use replay::ReplayVerifier;

use crate::error::Result;
use crate::essential::EssentialEstimator;
use crate::geometry::{calibration, essential_from_fundamental, sampson_sq};
use crate::pose::{normalise, pose_from_essential, TwoViewPose, PRIOR_FOCAL_FACTOR};
use crate::ransac::{ransac, FundamentalEstimator, RansacConfig};
use std::sync::Arc;
use vop_features::matching::{MatchConfig, Nearest};
use vop_features::{FeatureConfig, Features};

pub use vop_features::colmap_db::config_type;

/// The verifiers vop ships, by name (command lines, reports).
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum VerifierKind {
    /// Pure-Rust features + RANSAC ([`BuiltinVerifier`]).
    #[default]
    Builtin,
    /// COLMAP's SIFT from its database ([`ColmapVerifier`]).
    Colmap,
    /// Recorded verifications from a geometry file ([`ReplayVerifier`]).
    Replay,
}

/// Outcome of verifying one pair.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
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
    /// Verifies a window of pairs `(a, b, seed)`, results in the same order. The builder asks a
    /// window at a time through this, so a verifier that answers from elsewhere (a planner that
    /// hands the window to a cluster) sees each round whole. Default: [`Verifier::verify`] on
    /// every pair in parallel.
    fn verify_batch(&self, pairs: &[(usize, usize, u64)]) -> Vec<Result<Verification>> {
        use rayon::prelude::*;
        pairs
            .par_iter()
            .map(|&(a, b, seed)| self.verify(a, b, seed))
            .collect()
    }
    /// Keypoints of image `i` (x, y in pixels), for exporters; empty when not applicable.
    fn keypoints(&self, _i: usize) -> Option<Arc<Features>> {
        None
    }
    /// EXIF focal length of image `i` in pixels, when the verifier read the image.
    fn exif_focal_px(&self, _i: usize) -> Option<f64> {
        None
    }
    /// The verified pair `(a, b)` re-verified for a COLMAP database on denser features than the
    /// decision `v` used (a verifier that holds more keypoints than it decided on), keypoint
    /// indices into [`Verifier::keypoints`]; `None`: export `v` as it is.
    fn export_verification(
        &self,
        _a: usize,
        _b: usize,
        _v: &Verification,
        _seed: u64,
    ) -> Option<Verification> {
        None
    }
}

/// Which verifier made a run's decisions and with what settings, as reports and verified-pairs
/// files record them.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct VerifierRecord {
    /// The verifier.
    pub kind: VerifierKind,
    /// Its settings.
    pub config: VerifyConfig,
}

/// Settings of the feature-based verifiers.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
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
    /// Decide on the strongest this many of the extracted keypoints (the detector's order makes
    /// them a prefix of the list); the rest serve [`Verifier::export_verification`] only. `None`:
    /// decide on all. Set by `--database`, whose mapper needs denser matches than the decision.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub decide_keypoints: Option<usize>,
    /// Lowe ratio of the re-matching ([`rematch`]) of every edge exported to a database; `None`:
    /// export RANSAC's inliers. Set by `--database`; the decisions never use it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub export_ratio: Option<f32>,
    /// A decision on the `decide_keypoints` subset whose inlier count falls in this band
    /// (inclusive) is decided again on all keypoints, and the dense result is kept where it has
    /// more inliers: a near miss on the subset is where a photo is lost (pipeline (d): palm 0042's
    /// only plausible candidate held 15 inliers on COLMAP's 2 048 largest scales, one short, and
    /// the mapper lost the photo on every seed). Below the band are RANSAC's chance consensus sets.
    /// `None`: never. Set by the mapper preset of `--colmap-db` (not `--database`, whose decisions
    /// stay those of a run without it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dense_retry: Option<(usize, usize)>,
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
            decide_keypoints: None,
            export_ratio: None,
            dense_retry: None,
        }
    }
}

impl VerifyConfig {
    /// Refuses settings that cannot work (features, RANSAC threshold), naming the setting.
    pub fn validate(&self) -> Result<()> {
        self.features
            .validate()
            .map_err(|m| crate::GraphError::Invalid(m.to_string()))?;
        if self.decide_keypoints == Some(0) {
            return Err(crate::GraphError::Invalid(
                "the verifier must decide on at least one keypoint".into(),
            ));
        }
        if !(self.ransac.threshold_px.is_finite() && self.ransac.threshold_px > 0.0) {
            return Err(crate::GraphError::Invalid(
                "RANSAC threshold must be a positive number of pixels".into(),
            ));
        }
        if !(self.matching.ratio > 0.0 && self.matching.ratio <= 1.0) {
            return Err(crate::GraphError::Invalid(
                "matching ratio must be in (0, 1]".into(),
            ));
        }
        Ok(())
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
    tentative_from(&Nearest::of(&fa.descriptors, &fb.descriptors), fa, fb, cfg)
}

/// [`tentative_matches`] from the pair's nearest neighbours, computed once.
fn tentative_from(
    nn: &Nearest,
    fa: &Features,
    fb: &Features,
    cfg: &VerifyConfig,
) -> TentativeMatches {
    let mut m = nn.matches(&cfg.matching);
    if cfg.ransac.prosac {
        m.sort_by(|x, y| x.2.total_cmp(&y.2).then(x.0.cmp(&y.0)));
    }
    let pa = m.iter().map(|&(i, _, _)| keypoint_xy(fa, i)).collect();
    let pb = m.iter().map(|&(_, j, _)| keypoint_xy(fb, j)).collect();
    (m, pa, pb)
}

/// Position of keypoint `k` of `f`, pixels.
fn keypoint_xy(f: &Features, k: u32) -> [f64; 2] {
    let kp = f.keypoints[k as usize];
    [f64::from(kp.x), f64::from(kp.y)]
}

/// Re-matching of a verified pair for COLMAP's mapper: the mutual nearest neighbours of all
/// keypoints that pass the ratio test at `ratio` (looser than the decision's) and fit the pair's
/// verified F (x_bᵀ F x_a ≈ 0, row-major) within the RANSAC threshold (Sampson distance).
/// Indices into `fa` and `fb`, sorted by index in a.
///
/// Why: a wide-baseline pair keeps few correspondences through the decision's ratio test (about
/// 60 on sacre_coeur's widest pairs), and those are the pairs COLMAP's mapper starts from: its
/// first model then holds ~40 points, a third photo must see 30 of them, and on 7 of 20 mapper
/// seeds the run ended with 2 of 10 photos. Guided matching (the best match within each
/// epipolar band) was tried first and measured worse: on a wrong F it still found ~280 matches,
/// and on the ground-truth set it tripled the camera position error (docs/evaluation.md).
pub fn rematch(
    fa: &Features,
    fb: &Features,
    f: &[f64; 9],
    ratio: f32,
    cfg: &VerifyConfig,
) -> Vec<[u32; 2]> {
    rematch_from(
        &Nearest::of(&fa.descriptors, &fb.descriptors),
        fa,
        fb,
        f,
        ratio,
        cfg,
    )
}

/// [`rematch`] from the pair's nearest neighbours, computed once.
fn rematch_from(
    nn: &Nearest,
    fa: &Features,
    fb: &Features,
    f: &[f64; 9],
    ratio: f32,
    cfg: &VerifyConfig,
) -> Vec<[u32; 2]> {
    let loose = MatchConfig {
        ratio,
        ..cfg.matching
    };
    let f = nalgebra::Matrix3::from_row_slice(f);
    let t2 = cfg.ransac.threshold_px * cfg.ransac.threshold_px;
    nn.matches(&loose)
        .into_iter()
        .filter(|&(i, j, _)| sampson_sq(&f, keypoint_xy(fa, i), keypoint_xy(fb, j)) <= t2)
        .map(|(i, j, _)| [i, j])
        .collect()
}

/// `base` with [`rematch`]'s matches at `cfg.export_ratio` under its F, where that finds more
/// than `base`'s inliers; `None` otherwise (no ratio set, no F, or no gain).
pub fn rematched(
    fa: &Features,
    fb: &Features,
    base: &Verification,
    cfg: &VerifyConfig,
) -> Option<Verification> {
    rematched_from(None, fa, fb, base, cfg)
}

/// [`rematched`], reusing the pair's nearest neighbours when they are at hand.
fn rematched_from(
    nn: Option<&Nearest>,
    fa: &Features,
    fb: &Features,
    base: &Verification,
    cfg: &VerifyConfig,
) -> Option<Verification> {
    let (f, ratio) = (base.f?, cfg.export_ratio?);
    let m = match nn {
        Some(nn) => rematch_from(nn, fa, fb, &f, ratio, cfg),
        None => rematch(fa, fb, &f, ratio, cfg),
    };
    (m.len() > base.inliers).then(|| Verification {
        inliers: m.len(),
        inlier_matches: m,
        // The pose's per-inlier angles belong to RANSAC's inliers.
        pose: None,
        ..base.clone()
    })
}

/// What a database gets for a kept edge whose decision `v` ran on a subset of the keypoints:
/// RANSAC again on all of `fa` and `fb` (seeded like the decision) when `denser`, kept where it
/// finds more inliers than the decision, then the re-matching of the kept geometry at
/// `export_ratio` ([`rematched`]), kept where it finds more. Keeping dense matches that fit the
/// *decision's* F was measured worse in an earlier round: where the 2 048-keypoint consensus was a
/// wrong F on repetitive structure, it exported 25 wrong matches (sacre_coeur: 6 of 10 registered
/// against 10 of 10); the dense RANSAC comes first for that reason. `v`'s matches must index `fa`
/// and `fb`.
pub fn dense_export(
    fa: &Features,
    fb: &Features,
    focal: (Option<f64>, Option<f64>),
    v: &Verification,
    cfg: &VerifyConfig,
    seed: u64,
    denser: bool,
) -> Option<Verification> {
    // One nearest-neighbour pass serves the dense RANSAC and the re-matching: the all-keypoint
    // matrix product was the path's cost, twice. On 16-bit descriptors (exact integer products,
    // 1.4× the fused f32 pass): this product is most of `--colmap-db`'s and `--database`'s work, and
    // the decisions, which choose the pairs, stay on f32.
    let nn = (denser || cfg.export_ratio.is_some())
        .then(|| Nearest::of_quantised(&fa.descriptors, &fb.descriptors));
    let dense = match (&nn, denser) {
        (Some(nn), true) => Some(verify_from(nn, fa, fb, focal, cfg, seed)),
        _ => None,
    }
    .filter(|d| d.inliers > v.inliers);
    rematched_from(nn.as_ref(), fa, fb, dense.as_ref().unwrap_or(v), cfg).or(dense)
}

/// The decision on all of `fa`'s and `fb`'s keypoints, where `v` (a decision on subsets of them)
/// has inliers in `cfg.dense_retry`'s band and the dense RANSAC (seeded like `v`) finds more;
/// its matches index `fa` and `fb`. `None`: keep `v`.
pub fn retry_densely(
    fa: &Features,
    fb: &Features,
    focal: (Option<f64>, Option<f64>),
    v: &Verification,
    cfg: &VerifyConfig,
    seed: u64,
) -> Option<Verification> {
    let (lo, hi) = cfg.dense_retry?;
    if !(lo..=hi).contains(&v.inliers) {
        return None;
    }
    let nn = Nearest::of_quantised(&fa.descriptors, &fb.descriptors);
    Some(verify_from(&nn, fa, fb, focal, cfg, seed)).filter(|d| d.inliers > v.inliers)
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
    verify_from(
        &Nearest::of(&fa.descriptors, &fb.descriptors),
        fa,
        fb,
        focal,
        cfg,
        seed,
    )
}

/// [`verify_features`] from the pair's nearest neighbours, computed once.
fn verify_from(
    nn: &Nearest,
    fa: &Features,
    fb: &Features,
    focal: (Option<f64>, Option<f64>),
    cfg: &VerifyConfig,
    seed: u64,
) -> Verification {
    let (m, pa, pb) = tentative_from(nn, fa, fb, cfg);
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use vop_features::matching::match_descriptors;
    use vop_features::{Keypoint, DESC_DIM};

    #[test]
    fn a_near_miss_on_the_subset_is_decided_again_on_all_keypoints() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut unit = || -> Vec<f32> {
            let v: Vec<f32> = (0..DESC_DIM)
                .map(|_| rng.random_range(0.0f32..1.0))
                .collect();
            let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.iter().map(|x| x / n).collect()
        };
        let feats = |pts: &[(f32, f32)], descs: &[Vec<f32>]| Features {
            keypoints: pts
                .iter()
                .map(|&(x, y)| Keypoint {
                    x,
                    y,
                    scale: 2.0,
                    orientation: 0.0,
                    response: 1.0,
                })
                .collect(),
            descriptors: descs.concat(),
            width: 1000,
            height: 1000,
        };
        // 80 correspondences of a general motion (a rotation about the vertical axis and a
        // sideways step, pinhole f = 800), scattered in depth; the first 12 are the subset.
        let project = |x: f64, y: f64, z: f64| {
            (
                (500.0 + 800.0 * x / z) as f32,
                (500.0 + 800.0 * y / z) as f32,
            )
        };
        let (mut pa, mut pb, mut da) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..80u32 {
            let h = i.wrapping_mul(2_654_435_761);
            let (x, y, z) = (
                f64::from(h % 1000) / 1000.0 - 0.5,
                f64::from((h >> 10) % 1000) / 1000.0 - 0.5,
                2.0 + f64::from((h >> 20) % 1000) / 250.0,
            );
            let (c, s) = (0.1f64.cos(), 0.1f64.sin());
            let (xb, zb) = (c * x + s * z - 0.3, -s * x + c * z);
            pa.push(project(x, y, z));
            pb.push(project(xb, y, zb));
            da.push(unit());
        }
        let (fa, fb) = (feats(&pa, &da), feats(&pb, &da));
        let (sa, sb) = (feats(&pa[..12], &da[..12]), feats(&pb[..12], &da[..12]));
        let mut cfg = VerifyConfig::default();
        let v = verify_features(&sa, &sb, (None, None), &cfg, 1);
        assert!(
            (10..=15).contains(&v.inliers),
            "the subset decides on {}",
            v.inliers
        );
        assert!(
            retry_densely(&fa, &fb, (None, None), &v, &cfg, 1).is_none(),
            "off by default"
        );
        cfg.dense_retry = Some((10, 15));
        let dense = retry_densely(&fa, &fb, (None, None), &v, &cfg, 1).expect("retried");
        assert!(dense.inliers >= 70, "{} dense inliers", dense.inliers);
        cfg.dense_retry = Some((16, 20));
        assert!(
            retry_densely(&fa, &fb, (None, None), &v, &cfg, 1).is_none(),
            "outside the band"
        );
    }

    #[test]
    fn rematching_adds_the_ambiguous_matches_that_fit_the_geometry_and_no_others() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut noise = |eps: f32| -> Vec<f32> {
            let v: Vec<f32> = (0..DESC_DIM)
                .map(|_| rng.random_range(-1.0f32..1.0))
                .collect();
            let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.iter().map(|x| eps * x / n).collect()
        };
        let unit = |v: Vec<f32>| -> Vec<f32> {
            let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.iter().map(|x| x / n).collect()
        };
        let plus = |u: &[f32], e: Vec<f32>| unit(u.iter().zip(e).map(|(a, b)| a + b).collect());
        let kp = |x: f32, y: f32| Keypoint {
            x,
            y,
            scale: 2.0,
            orientation: 0.0,
            response: 1.0,
        };
        // Sideways motion: x_b = x_a + 50, y_b = y_a; F = [e]ₓ with e = (1, 0, 0).
        let f = [0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0];
        let (mut a, mut b) = (
            Features {
                keypoints: Vec::new(),
                descriptors: Vec::new(),
                width: 1000,
                height: 1000,
            },
            Features {
                keypoints: Vec::new(),
                descriptors: Vec::new(),
                width: 1000,
                height: 1000,
            },
        );
        // Keypoints 0–9: distinctive true matches. 10–19: true matches with a look-alike 40 px
        // off the epipolar line (ratio ≈ 0.85: the decision's 0.8 rejects them). 20–29: only a
        // look-alike off the line (a distinctive wrong match).
        for i in 0..30u16 {
            let (x, y) = (10.0 + 20.0 * f32::from(i), 15.0 + 30.0 * f32::from(i));
            let u = unit(noise(1.0));
            a.keypoints.push(kp(x, y));
            a.descriptors.extend(&u);
            match i {
                0..=9 => {
                    b.keypoints.push(kp(x + 50.0, y + 0.3));
                    b.descriptors.extend(plus(&u, noise(0.05)));
                }
                10..=19 => {
                    b.keypoints.push(kp(x + 50.0, y + 0.3));
                    b.descriptors.extend(plus(&u, noise(0.085)));
                    b.keypoints.push(kp(x + 50.0, y + 40.0));
                    b.descriptors.extend(plus(&u, noise(0.1)));
                }
                _ => {
                    b.keypoints.push(kp(x + 50.0, y + 40.0));
                    b.descriptors.extend(plus(&u, noise(0.05)));
                }
            }
        }
        let cfg = VerifyConfig::default();
        let at = |m: &[[u32; 2]]| m.iter().map(|p| p[0]).collect::<Vec<_>>();
        let decision: Vec<[u32; 2]> =
            match_descriptors(&a.descriptors, &b.descriptors, &cfg.matching)
                .into_iter()
                .map(|(i, j, _)| [i, j])
                .collect();
        let distinctive: Vec<u32> = (0..10).chain(20..30).collect();
        assert_eq!(at(&decision), distinctive, "the decision's ratio test");
        let m = rematch(&a, &b, &f, 0.9, &cfg);
        assert_eq!(at(&m), (0..20).collect::<Vec<u32>>(), "{m:?}");
        for &[i, j] in &m {
            let (pa, pb) = (a.keypoints[i as usize], b.keypoints[j as usize]);
            assert!((pb.y - pa.y - 0.3).abs() < 1e-4, "{i} matched off its line");
        }
        // At the decision's own ratio it is the decision's matches that fit F.
        assert_eq!(
            at(&rematch(&a, &b, &f, 0.8, &cfg)),
            (0..10).collect::<Vec<u32>>()
        );
    }
}
