//! Verification on the SIFT features COLMAP's `feature_extractor` already wrote into its database.

use super::{rematched, verify_features, Verification, Verifier, VerifyConfig};
use crate::error::{GraphError, Result};
use std::path::Path;
use std::sync::Arc;
use vop_features::Features;

/// Verifies with the SIFT features that COLMAP's `feature_extractor` wrote into `database.db`.
pub struct ColmapVerifier {
    features: Vec<Arc<Features>>,
    cfg: VerifyConfig,
}

impl ColmapVerifier {
    /// Loads keypoints and descriptors of `names` (builder order) from the database at `db`.
    pub fn open(db: &Path, names: &[String], cfg: VerifyConfig) -> Result<Self> {
        let features = vop_features::colmap_db::read_features(db, names)?
            .into_iter()
            .map(Arc::new)
            .collect();
        Ok(ColmapVerifier { features, cfg })
    }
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
    /// The re-matching of the decision's geometry at `export_ratio` ([`rematched`]): COLMAP's
    /// SIFT is all there is, so no denser RANSAC comes first.
    fn export_verification(
        &self,
        a: usize,
        b: usize,
        v: &Verification,
        _seed: u64,
    ) -> Option<Verification> {
        rematched(self.features.get(a)?, self.features.get(b)?, v, &self.cfg)
    }
}
