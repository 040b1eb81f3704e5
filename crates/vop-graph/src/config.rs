//! The builder's settings ([`BuilderConfig`]) and its presets: the paper's and the one vop
//! recommends for real collections.

use crate::init_pair::InitPairConfig;
use serde::{Deserialize, Serialize};
use std::collections::HashSet;

/// In which order queries are visited within a round.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum VisitOrder {
    /// One seeded shuffle of the queries, used for every round (paper).
    #[default]
    Shuffle,
    /// By the predicted score of the round's candidate, highest first.
    Score,
}

/// How densification picks its extra edges.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Densify {
    /// Each image gets `extra` edges to images earlier in the mapper-like growth order.
    #[default]
    Growth,
    /// Each query gets up to `extra` edges among its candidates, in waves by rank.
    Rank,
    /// As `Growth`, but each image tries its earlier partners widest predicted baseline first
    /// (summed triangulation angles along the verified path between them, capped at
    /// [`ANGLE_TARGET_DEG`]) instead of most overlap first: the extra edges widen the spread of
    /// viewing directions.
    Angle,
}

/// The angle densification prefers partners up to this predicted baseline (degrees); beyond it
/// they rank by overlap, since a wider angle buys little accuracy and costs matches.
pub const ANGLE_TARGET_DEG: f64 = 16.0;

/// Growth densification tries at most this many candidates per wanted edge of an image, so an
/// image whose earlier candidates all fail costs a bounded number of RANSACs.
pub const DENSIFY_TRIES_PER_EDGE: usize = 3;

/// Builder settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BuilderConfig {
    /// An edge is kept iff it has more than this many inliers. Default 10 (paper); the `vop` command
    /// uses 15 unless `--paper`, because the built-in F-only verification gives unrelated photos
    /// 11–13 spurious inliers.
    pub min_inliers: usize,
    /// Query order within a round. Default shuffle.
    pub order: VisitOrder,
    /// Seed of the shuffle and of every RANSAC.
    pub seed: u64,
    /// Stop when one component remains. Default true.
    pub early_stop: bool,
    /// Use candidates up to this rank only; `None` = all.
    pub max_rank: Option<usize>,
    /// Edges examined per parallel window (1 = strictly sequential). Default 8.
    pub window: usize,
    /// Densification: extra verified edges per image after connectivity. Default 0.
    pub extra: usize,
    /// Which edges densification adds. Default growth order.
    #[serde(default)]
    pub densify: Densify,
    /// Growth densification goes on adding edges to an image (within its tries) while its edges to
    /// earlier images hold fewer inliers than this in total: a cluster that hangs on weak edges
    /// needs several of them for the mapper to cross. 0 = off. Default 0 (`vop`: 200).
    #[serde(default)]
    pub densify_min_inliers: usize,
    /// Relative floor: an image's floor is at most this many times the inliers of its strongest
    /// verified edge, so photos with few features are not densified as if they had many. 0 = off
    /// (absolute floor only). Default 0.
    #[serde(default)]
    pub densify_relative_floor: f64,
    /// Weak scenes (no initial pair at COLMAP's default criteria, or a median edge below
    /// `weak_inliers` inliers) get this many more densification edges per image, after the
    /// initial-pair search: the mapper's slack is spent where a scene is weak, not on strong
    /// scenes. 0 = off. Default 0 (`vop`: see [`BuilderConfig::recommended`]).
    #[serde(default)]
    pub weak_extra: usize,
    /// A scene whose selected edges' median inlier count is below this is weak (see
    /// `weak_extra`). Default 0 (`vop`: see [`BuilderConfig::recommended`]).
    #[serde(default)]
    pub weak_inliers: usize,
    /// A weak scene of at most this many images gets every candidate pair inside it verified,
    /// and each that holds becomes an edge: at that size the pairs are few, and a sparse graph
    /// there is what sends COLMAP's threaded mapper to a start it cannot grow from. 0 = off.
    /// Default 0 (`vop`: see [`BuilderConfig::recommended`]).
    #[serde(default)]
    pub small_scene: usize,
    /// Give up on a query after this many consecutive failures; 0 = never. Default 0.
    pub max_failures: usize,
    /// Bridge rule applies when both components have at least this many images; 0 = off.
    pub bridge_min_size: usize,
    /// Inliers an edge needs to bridge two large components.
    pub bridge_min_inliers: usize,
    /// Pairs (lo, hi) that photo positions say overlap: exempt from the bridge rule, which guards
    /// against a false merge of two scenes that independent evidence rules out here. Not
    /// serialised (derived from the positions in each run).
    #[serde(skip)]
    pub bridge_exempt: std::sync::Arc<HashSet<(usize, usize)>>,
    /// Make sure every component holds a pair an incremental mapper can start from
    /// ([`crate::init_pair`]). `None` = off (default and `--paper`).
    #[serde(default)]
    pub init_pair: Option<InitPairConfig>,
}

/// The largest weak scene [`BuilderConfig::recommended`] verifies whole ([`BuilderConfig::small_scene`]):
/// at 16 images its within-scene candidates are at most 120 pairs (7.5 per image), and a
/// collection's weak scenes of that size are few (docs/evaluation.md, "Same photos, same model").
pub const SMALL_SCENE: usize = 16;

impl Default for BuilderConfig {
    fn default() -> Self {
        BuilderConfig {
            min_inliers: 10,
            order: VisitOrder::Shuffle,
            seed: 0,
            early_stop: true,
            max_rank: None,
            window: 8,
            extra: 0,
            densify: Densify::Growth,
            densify_min_inliers: 0,
            densify_relative_floor: 0.0,
            weak_extra: 0,
            weak_inliers: 0,
            small_scene: 0,
            max_failures: 0,
            bridge_min_size: 0,
            bridge_min_inliers: 0,
            bridge_exempt: std::sync::Arc::default(),
            init_pair: None,
        }
    }
}

impl BuilderConfig {
    /// The paper-faithful settings: keep an edge with more than 10 inliers, no densification, no
    /// failure bound, no bridge rule (its inlier bar, 40, is recorded but inactive), no initial-pair
    /// search.
    pub fn paper(seed: u64) -> Self {
        BuilderConfig {
            seed,
            bridge_min_inliers: 40,
            ..Default::default()
        }
    }

    /// vop's recommended settings, the `vop` command's defaults; each was chosen from a
    /// measurement in docs/evaluation.md: more than 15 inliers (fewer admitted false pairs on the
    /// mixed folder), one extra edge per image in growth order plus more while its edges hold fewer
    /// than 200 inliers (at most twice its strongest edge), give up on a query after 4 consecutive
    /// failures, a bridge between two components of 5 or more images needs 40 inliers, every
    /// scene gets a start pair for COLMAP's mapper, and a weak scene (no start pair at COLMAP's
    /// default criteria, or a median edge under 100 inliers) one more edge per image, and every
    /// candidate pair inside it when it holds at most [`SMALL_SCENE`] images.
    pub fn recommended(seed: u64) -> Self {
        BuilderConfig {
            seed,
            min_inliers: 15,
            extra: 1,
            densify_min_inliers: 200,
            densify_relative_floor: 2.0,
            weak_extra: 1,
            weak_inliers: 100,
            small_scene: SMALL_SCENE,
            max_failures: 4,
            bridge_min_size: 5,
            bridge_min_inliers: 40,
            init_pair: Some(InitPairConfig::default()),
            ..Default::default()
        }
    }

    /// Refuses settings that cannot work, with the setting's name.
    pub fn validate(&self) -> crate::error::Result<()> {
        let bad = |m: &str| Err(crate::GraphError::Invalid(m.to_string()));
        if self.window == 0 {
            return bad("window must be at least 1");
        }
        if self.max_rank == Some(0) {
            return bad("max rank must be at least 1");
        }
        if !(self.densify_relative_floor.is_finite() && self.densify_relative_floor >= 0.0) {
            return bad("densify relative floor must be a number ≥ 0");
        }
        if let Some(ic) = &self.init_pair {
            let c = &ic.criteria;
            if !(c.min_tri_angle_deg.is_finite() && (0.0..180.0).contains(&c.min_tri_angle_deg)) {
                return bad("initial-pair angle must be in [0, 180) degrees");
            }
            if !(0.0..=1.0).contains(&c.max_forward_motion) {
                return bad("initial-pair forward motion must be in [0, 1]");
            }
        }
        Ok(())
    }
}
