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
mod recorded;
mod replay;

pub use builtin::BuiltinVerifier;
pub use colmap::ColmapVerifier;
pub use recorded::RecordedVerifier;
pub use replay::ReplayVerifier;

use crate::error::Result;
use crate::essential::EssentialEstimator;
use crate::geometry::{calibration, essential_from_fundamental};
use crate::pose::{normalise, pose_from_essential, TwoViewPose, PRIOR_FOCAL_FACTOR};
use crate::ransac::{ransac, FundamentalEstimator, RansacConfig};
use std::sync::Arc;
use vop_features::matching::{
    match_descriptors, match_descriptors_guided, EpipolarGate, MatchConfig,
};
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
    /// Decide on the strongest this many of the extracted keypoints (the detector's order makes
    /// them a prefix of the list); the rest serve [`Verifier::export_verification`] only. `None`:
    /// decide on all. Set by `--database`, whose mapper needs denser matches than the decision.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub decide_keypoints: Option<usize>,
    /// Guided matching ([`guided_matches`]) of every edge exported to a database; off: export
    /// RANSAC's inliers. Set by `--database`; the decisions never use it.
    #[serde(default)]
    pub guided_export: bool,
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
            guided_export: false,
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

/// Guided matching of a verified pair for COLMAP's mapper: each keypoint of a is matched among
/// the keypoints of b within the RANSAC threshold (Sampson distance) of its epipolar line under
/// `f` (b's points x_b with x_bᵀ F x_a ≈ 0), with the ratio test and the mutual check among those
/// candidates only. Indices into `fa` and `fb`, sorted by index in a.
///
/// Why: a wide-baseline pair keeps few of its true correspondences through the unguided ratio
/// test (60 of 8 192 keypoints on sacre_coeur's widest pairs), and those are the pairs COLMAP's
/// mapper starts from. Its first model then holds ~40 points, a third photo must see 30 of them,
/// and the run ended with 2 of 10 photos on 7 of 20 mapper seeds (docs/evaluation.md).
pub fn guided_matches(
    fa: &Features,
    fb: &Features,
    f: &[f64; 9],
    cfg: &VerifyConfig,
) -> Vec<[u32; 2]> {
    let pos = |x: &Features| x.keypoints.iter().map(|k| [k.x, k.y]).collect::<Vec<_>>();
    let gate = EpipolarGate::new(f, &pos(fa), &pos(fb), cfg.ransac.threshold_px);
    match_descriptors_guided(&fa.descriptors, &fb.descriptors, &cfg.matching, &gate)
        .into_iter()
        .map(|(i, j, _)| [i, j])
        .collect()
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
