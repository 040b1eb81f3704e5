//! What a build produced: every processed edge, the output edges, the components and the
//! counters of the report.

use crate::edges::GraphEdge;
use crate::init_pair::ComponentInit;
use crate::verifications::Verifications;
use serde::{Deserialize, Serialize};

/// What happened to one candidate edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    /// Both ends already in one component: no RANSAC.
    Skipped,
    /// Verified with enough inliers; components joined.
    Accepted,
    /// Verified, too few inliers.
    Failed,
    /// The same pair was verified before (other direction / other rank): result reused.
    Repeated,
    /// Enough inliers, but rejected by the bridge rule.
    BridgeRejected,
    /// The query had given up after `max_failures` consecutive failures.
    GaveUp,
    /// Verification raised an error (unreadable image).
    Error,
}

/// One processed candidate edge, in processing order.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProcessedEdge {
    /// Query image.
    pub a: usize,
    /// Candidate image.
    pub b: usize,
    /// Candidate rank.
    pub rank: usize,
    /// Predicted score.
    pub score: f32,
    /// What happened.
    pub outcome: Outcome,
    /// Inliers, when verified.
    pub inliers: Option<usize>,
    /// Number of components after this edge.
    pub components: usize,
}

/// Counters of a build (all in the JSON report).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct BuildStats {
    /// Images.
    pub images: usize,
    /// Candidate edges in the visiting sequence.
    pub candidate_edges: usize,
    /// Edges processed before stopping (1-based index of the last processed edge).
    pub processed: usize,
    /// Skipped without RANSAC (same component).
    pub skipped: usize,
    /// Accepted edges.
    pub successful: usize,
    /// Verified and failed.
    pub failed: usize,
    /// Reused an earlier verification of the same pair.
    pub repeated: usize,
    /// Rejected by the bridge rule.
    pub bridge_rejected: usize,
    /// Not tried because the query gave up.
    pub gave_up: usize,
    /// Verification errors.
    pub errors: usize,
    /// RANSACs actually run while building (including speculative ones).
    pub ransac_runs: usize,
    /// Speculative RANSACs whose result was not needed.
    pub speculative_wasted: usize,
    /// RANSACs a "verify every candidate" scheme would run (distinct unordered pairs).
    pub naive_ransacs: usize,
    /// Components at the end (before densification, which never merges).
    pub components: usize,
    /// Largest component size.
    pub max_component: usize,
    /// Number of components after each processed edge (paper Fig. 5).
    pub curve: Vec<usize>,
    /// Densification: pairs verified.
    pub densify_ransacs: usize,
    /// Densification: edges added.
    pub densify_added: usize,
    /// Initial-pair search: RANSACs run.
    #[serde(default)]
    pub init_ransacs: usize,
    /// Small weak scenes made whole ([`crate::BuilderConfig::small_scene`]): RANSACs run.
    #[serde(default)]
    pub small_scene_ransacs: usize,
    /// Small weak scenes made whole: edges added.
    #[serde(default)]
    pub small_scene_added: usize,
    /// Initial-pair search: edges added (verified earlier or by the search).
    #[serde(default)]
    pub init_added: usize,
    /// Components of ≥ 2 images left without a pair that meets the mapper's start criteria.
    #[serde(default)]
    pub init_missing: usize,
}

impl BuildStats {
    /// Percentages of skipped / successful / failed among processed edges.
    pub fn percentages(&self) -> (f64, f64, f64) {
        let p = self.processed.max(1) as f64;
        (
            100.0 * self.skipped as f64 / p,
            100.0 * self.successful as f64 / p,
            100.0 * (self.failed + self.bridge_rejected) as f64 / p,
        )
    }
}

/// Everything the builder produced.
#[derive(Debug, Clone, Default)]
pub struct BuildResult {
    /// Processed edges in order.
    pub processed: Vec<ProcessedEdge>,
    /// Spanning-forest edges (accepted by the union-find rounds).
    pub tree_edges: Vec<GraphEdge>,
    /// Densification edges.
    pub extra_edges: Vec<GraphEdge>,
    /// Edges added so that a component has an initial pair for the mapper.
    pub init_edges: Vec<GraphEdge>,
    /// The initial pair of every component of ≥ 2 images, when the search is on.
    pub inits: Vec<ComponentInit>,
    /// Every verification run, by unordered pair (lo, hi); errors as strings. The inlier
    /// matches of those past the store's budget wait on disk ([`Verifications::verified`]).
    pub verifications: Verifications,
    /// Final components (image positions), largest first, members ascending.
    pub components: Vec<Vec<usize>>,
    /// Pairs the verifier has no result for yet (a [`crate::verify::RecordedVerifier`] over
    /// verifications made elsewhere): the build stopped at the first step that needs them, so the
    /// rest of this result is partial. Verify these pairs, add the results and build again; the
    /// build is complete, and equal to one with the verifier in-process, when this is empty.
    pub pending: Vec<(usize, usize)>,
    /// Counters.
    pub stats: BuildStats,
}

impl BuildResult {
    /// All output edges: tree, densification, then initial-pair edges.
    pub fn edges(&self) -> impl Iterator<Item = &GraphEdge> {
        self.tree_edges
            .iter()
            .chain(&self.extra_edges)
            .chain(&self.init_edges)
    }
}
