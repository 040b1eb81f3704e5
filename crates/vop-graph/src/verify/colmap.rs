//! Verification on the SIFT features COLMAP's `feature_extractor` already wrote into its database.
//!
//! COLMAP extracts up to 8 192 keypoints per photo; matching all of them for every decision cost
//! 4–16× the built-in verifier's 2 048 (docs/benchmarks.md). Decisions run on a subset, as
//! `--database` decides on the strongest 2 048 of its own: the `decide_keypoints` (default:
//! `features.max_keypoints`, 2 048) of largest scale — the database stores no detector response,
//! and larger scales are what COLMAP itself keeps when a photo has more than its
//! `max_num_features`. Only the edges that are exported are matched densely ([`dense_export`]).

use super::recent::{held_bytes, Recent};
use super::{dense_export, retry_densely, verify_features, Verification, Verifier, VerifyConfig};
use crate::error::{GraphError, Result};
use std::path::Path;
use std::sync::Arc;
use vop_features::colmap_db::FeatureReader;
use vop_features::{Budget, Features, DESC_DIM};

/// One photo's COLMAP features and the subset its decisions use.
struct Photo {
    all: Arc<Features>,
    /// The decision's keypoints, in COLMAP's order (a copy of `all` when it has no more).
    decide: Arc<Features>,
    /// COLMAP's keypoint index of each decision keypoint; empty when `decide` is all of them.
    index: Vec<u32>,
}

/// The `n` keypoints of largest scale (ties: COLMAP's order), kept in COLMAP's order.
fn largest_scales(f: &Arc<Features>, n: usize) -> Photo {
    if f.keypoints.len() <= n {
        return Photo {
            all: f.clone(),
            decide: f.clone(),
            index: Vec::new(),
        };
    }
    let mut order: Vec<usize> = (0..f.keypoints.len()).collect();
    order.sort_by(|&a, &b| {
        f.keypoints[b]
            .scale
            .total_cmp(&f.keypoints[a].scale)
            .then(a.cmp(&b))
    });
    order.truncate(n);
    order.sort_unstable();
    let decide = Features {
        keypoints: order.iter().map(|&i| f.keypoints[i]).collect(),
        descriptors: order
            .iter()
            .flat_map(|&i| {
                f.descriptors[i * DESC_DIM..(i + 1) * DESC_DIM]
                    .iter()
                    .copied()
            })
            .collect(),
        width: f.width,
        height: f.height,
    };
    Photo {
        all: f.clone(),
        decide: Arc::new(decide),
        index: order.iter().map(|&i| i as u32).collect(),
    }
}

/// Where a [`ColmapVerifier`]'s photos come from.
enum Source {
    /// Every photo in memory (features another tool extracted).
    Memory(Vec<Arc<Photo>>),
    /// Read from COLMAP's database when needed.
    Database(Box<FromDatabase>),
}

/// COLMAP's database and the recently used photos read from it (within a budget when one is set).
struct FromDatabase {
    reader: FeatureReader,
    held: Recent<Photo>,
}

/// Verifies with the SIFT features that COLMAP's `feature_extractor` wrote into `database.db`.
pub struct ColmapVerifier {
    source: Source,
    cfg: VerifyConfig,
}

/// Bytes a photo takes in memory.
fn photo_bytes(p: &Photo) -> usize {
    held_bytes(&p.all, &p.decide) + p.index.len() * 4
}

impl ColmapVerifier {
    /// Reads keypoints and descriptors of `names` (builder order) from the database at `db`
    /// when first needed (every name must be in it).
    pub fn open(db: &Path, names: &[String], cfg: VerifyConfig) -> Result<Self> {
        Ok(ColmapVerifier {
            source: Source::Database(Box::new(FromDatabase {
                reader: FeatureReader::open(db, names)?,
                held: Recent::new(None),
            })),
            cfg,
        })
    }

    /// Holds the database's features within `budget`: the least recently used are read again
    /// when needed.
    pub fn with_budget(mut self, budget: Arc<Budget>) -> Self {
        if let Source::Database(d) = &mut self.source {
            d.held = Recent::new(Some(budget));
        }
        self
    }

    /// Verifies with features another tool extracted (hloc's local-feature files, say): one
    /// [`Features`] per image in builder order, 128-d unit descriptors, keypoints in COLMAP's pixel
    /// convention. Decisions use the `decide_keypoints` of largest `scale` (give a detector score
    /// there when the tool has no scale), as for COLMAP's own.
    pub fn from_features(features: Vec<Features>, cfg: VerifyConfig) -> Result<Self> {
        let n = decide_count(&cfg);
        let mut photos = Vec::with_capacity(features.len());
        for (i, f) in features.into_iter().enumerate() {
            if f.descriptors.len() != f.keypoints.len() * DESC_DIM {
                return Err(GraphError::Invalid(format!(
                    "image {i}: {} descriptor values for {} keypoints: vop matches {DESC_DIM}-d descriptors",
                    f.descriptors.len(),
                    f.keypoints.len()
                )));
            }
            photos.push(Arc::new(largest_scales(&Arc::new(f), n)));
        }
        Ok(ColmapVerifier {
            source: Source::Memory(photos),
            cfg,
        })
    }

    fn photo(&self, i: usize) -> Result<Arc<Photo>> {
        match &self.source {
            Source::Memory(p) => p
                .get(i)
                .cloned()
                .ok_or_else(|| GraphError::Invalid(format!("no image {i}"))),
            Source::Database(d) => {
                if let Some(p) = d.held.get(i) {
                    return Ok(p);
                }
                let p = largest_scales(&Arc::new(d.reader.read(i)?), decide_count(&self.cfg));
                let bytes = photo_bytes(&p);
                Ok(d.held.insert(i, Arc::new(p), bytes))
            }
        }
    }
}

/// How many keypoints a decision uses.
fn decide_count(cfg: &VerifyConfig) -> usize {
    cfg.decide_keypoints.unwrap_or(cfg.features.max_keypoints)
}

impl Verifier for ColmapVerifier {
    fn verify(&self, a: usize, b: usize, seed: u64) -> Result<Verification> {
        let (pa, pb) = (self.photo(a)?, self.photo(b)?);
        let v = verify_features(&pa.decide, &pb.decide, (None, None), &self.cfg, seed);
        let subset = !(pa.index.is_empty() && pb.index.is_empty());
        if subset {
            if let Some(dense) = retry_densely(&pa.all, &pb.all, (None, None), &v, &self.cfg, seed)
            {
                return Ok(dense); // already in COLMAP's numbering
            }
        }
        let mut v = v;
        // Matches in COLMAP's keypoint numbering, which the database and the viewer use.
        for m in &mut v.inlier_matches {
            for (k, p) in m.iter_mut().zip([&pa, &pb]) {
                if let Some(&i) = p.index.get(*k as usize) {
                    *k = i;
                }
            }
        }
        Ok(v)
    }
    fn keypoints(&self, i: usize) -> Option<Arc<Features>> {
        self.photo(i).ok().map(|p| p.all.clone())
    }
    /// [`dense_export`] on all of COLMAP's keypoints when a decision used a subset; the
    /// re-matching alone otherwise.
    fn export_verification(
        &self,
        a: usize,
        b: usize,
        v: &Verification,
        seed: u64,
    ) -> Option<Verification> {
        let (pa, pb) = (self.photo(a).ok()?, self.photo(b).ok()?);
        let denser = !(pa.index.is_empty() && pb.index.is_empty());
        dense_export(&pa.all, &pb.all, (None, None), v, &self.cfg, seed, denser)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vop_features::Keypoint;

    #[test]
    fn decisions_use_the_largest_scales_in_colmaps_order() {
        let scales = [1.0, 4.0, 2.0, 4.0, 0.5, 3.0];
        let f = Arc::new(Features {
            keypoints: scales
                .iter()
                .map(|&scale| Keypoint {
                    x: 0.0,
                    y: 0.0,
                    scale,
                    orientation: 0.0,
                    response: 0.0,
                })
                .collect(),
            descriptors: (0..scales.len() * DESC_DIM).map(|i| i as f32).collect(),
            width: 10,
            height: 10,
        });
        let p = largest_scales(&f, 3);
        assert_eq!(p.index, vec![1, 3, 5]);
        let s: Vec<f32> = p.decide.keypoints.iter().map(|k| k.scale).collect();
        assert_eq!(s, vec![4.0, 4.0, 3.0]);
        assert_eq!(p.decide.descriptors[DESC_DIM], (3 * DESC_DIM) as f32);
        assert!(
            largest_scales(&f, 6).index.is_empty(),
            "all of them: no subset"
        );
    }
}
