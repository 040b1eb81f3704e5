//! Replayed verifications: re-run the builder with other settings without any image work.

use super::{config_type, Verification, Verifier};
use crate::error::Result;
use crate::geometry_file::GeometryRecord;
use crate::pose::TwoViewPose;
use std::collections::HashMap;

/// Replays recorded verifications (a [`crate::geometry_file`]); pairs missing from the record
/// have 0 inliers.
pub struct ReplayVerifier {
    records: HashMap<(usize, usize), GeometryRecord>,
}

impl ReplayVerifier {
    /// Reads a geometry file; names are resolved against `names` (builder order).
    pub fn read(path: &std::path::Path, names: &[String]) -> Result<Self> {
        Ok(ReplayVerifier {
            records: crate::geometry_file::read(path, names)?,
        })
    }

    /// Parses the text of a geometry file (`origin` names it in errors).
    pub fn parse(text: &str, origin: &str, names: &[String]) -> Result<Self> {
        Ok(ReplayVerifier {
            records: crate::geometry_file::parse(text, origin, names)?,
        })
    }

    /// From a map of unordered pairs (lo, hi) to inlier counts.
    pub fn from_counts(counts: HashMap<(usize, usize), usize>) -> Self {
        ReplayVerifier {
            records: counts
                .into_iter()
                .map(|(k, inliers)| {
                    (
                        k,
                        GeometryRecord {
                            inliers,
                            ..Default::default()
                        },
                    )
                })
                .collect(),
        }
    }

    /// Also replays a median triangulation angle and forward motion for the pair (lo, hi).
    pub fn with_geometry(mut self, pair: (usize, usize), angle_deg: f64, forward: f64) -> Self {
        let r = self.records.entry(pair).or_default();
        (r.tri_angle_deg, r.forward_motion) = (Some(angle_deg), Some(forward));
        self
    }
}

impl Verifier for ReplayVerifier {
    fn verify(&self, a: usize, b: usize, _seed: u64) -> Result<Verification> {
        let k = (a.min(b), a.max(b));
        let r = self.records.get(&k).copied().unwrap_or_default();
        let (n, angle, fwd, config) = (r.inliers, r.tri_angle_deg, r.forward_motion, r.config);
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
