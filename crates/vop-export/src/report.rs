//! The JSON report of a run (`--report`, format `vop-report` version 1, see `docs/formats.md`) and
//! the replay file of recorded inlier counts (`--save-geometry`).

use crate::error::Result;
use serde::Serialize;
use std::path::Path;
use vop_graph::builder::{BuildResult, BuilderConfig, Outcome};
use vop_graph::verify::VerifierRecord;
use vop_io::atomic::write_string_atomic;
use vop_io::Skipped;
use vop_score::config::CandidateSettings;
use vop_score::gps::SpatialReport;

/// Version of the report format.
pub const REPORT_VERSION: u32 = 1;

/// A connected component of the final graph: one scene for the mapper.
#[derive(Debug, Clone, Serialize)]
pub struct Scene {
    /// Number of images.
    pub size: usize,
    /// Member names, sorted.
    pub images: Vec<String>,
}

/// The scene labels of a run ([`crate::scenes`]).
#[derive(Debug, Clone, Serialize)]
pub struct SceneLabels {
    /// Components with fewer photos are outliers.
    pub min_size: usize,
    /// Scenes labelled (`scene_0` … `scene_{n-1}`, largest first).
    pub scenes: usize,
    /// Photos labelled as outliers, sorted.
    pub outliers: Vec<String>,
}

/// One processed candidate edge, by name.
#[derive(Debug, Clone, Serialize)]
pub struct EdgeRecord {
    /// Query.
    pub a: String,
    /// Candidate.
    pub b: String,
    /// Candidate rank.
    pub rank: usize,
    /// What happened.
    pub outcome: Outcome,
    /// Inliers when verified.
    pub inliers: Option<usize>,
    /// Components after this edge.
    pub components: usize,
}

/// A selected output edge.
#[derive(Debug, Clone, Serialize)]
pub struct OutputEdge {
    /// First image.
    pub a: String,
    /// Second image.
    pub b: String,
    /// Inliers.
    pub inliers: usize,
    /// Median triangulation angle of the inliers, degrees, when known.
    pub tri_angle_deg: Option<f64>,
    /// |t_z| of the unit relative translation (1 = pure forward motion), when known.
    pub forward_motion: Option<f64>,
    /// COLMAP configuration type of the verified geometry (2 calibrated, 3 uncalibrated).
    pub config: Option<u32>,
    /// `tree` (joined two components), `extra` (densification) or `init` (added so the
    /// component has an initial pair for the mapper).
    pub kind: &'static str,
}

/// The initial pair of one scene, by name.
#[derive(Debug, Clone, Serialize)]
pub struct InitRecord {
    /// Images in the scene.
    pub size: usize,
    /// The scene's first image in builder order.
    pub first_image: String,
    /// The pair, when one meets the mapper's start criteria.
    pub pair: Option<[String; 2]>,
    /// Its inliers.
    pub inliers: Option<usize>,
    /// Its median triangulation angle, degrees.
    pub tri_angle_deg: Option<f64>,
    /// Its |t_z|.
    pub forward_motion: Option<f64>,
    /// COLMAP's relaxation step at which its mapper starts from this pair (0 = default criteria:
    /// 100 inliers, 16°; 1: 50/16°; 2: 50/8°; 3: 25/8°; 4: 25/4°).
    pub relaxation: Option<usize>,
    /// `selected`, `verified`, `transitive` or `ranking`.
    pub source: Option<vop_graph::init_pair::InitSource>,
    /// RANSACs the search ran for this scene.
    pub ransacs: usize,
    /// When no pair meets COLMAP's start criteria even relaxed: mapper options that let it start
    /// from the best pair vop verified (pass them to `colmap mapper` / pycolmap).
    pub mapper_hint: Option<HintRecord>,
    /// Selected edges per triangulation-angle bin; bins start at `angle_bins_deg`.
    pub angle_histogram: Vec<usize>,
    /// Lower bin edges of `angle_histogram`, degrees.
    pub angle_bins_deg: Vec<f64>,
}

/// Mapper options for a scene the default initial-pair rule cannot start, by name.
#[derive(Debug, Clone, Serialize)]
pub struct HintRecord {
    /// The best start pair vop verified (for inspection; leave COLMAP's `init_image_id1/2` unset,
    /// naming the pair makes every model of a multi-model run start there).
    pub start_pair: [String; 2],
    /// `--Mapper.init_min_num_inliers`.
    pub init_min_num_inliers: usize,
    /// `--Mapper.init_min_tri_angle`.
    pub init_min_tri_angle: f64,
    /// `--Mapper.init_max_forward_motion`.
    pub init_max_forward_motion: f64,
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Always `vop-report`.
    pub format: &'static str,
    /// [`REPORT_VERSION`].
    pub version: u32,
    /// Tool and version.
    pub tool: String,
    /// Images in the graph.
    pub images: usize,
    /// Inputs passed over.
    pub skipped_images: Vec<Skipped>,
    /// Retrieval settings as recorded in the candidates file (null for a pairs file).
    #[serde(serialize_with = "vop_io::json::sorted_keys")]
    pub retrieval: Option<CandidateSettings>,
    /// Builder settings.
    pub builder: BuilderConfig,
    /// Verifier settings.
    #[serde(serialize_with = "vop_io::json::sorted_keys")]
    pub verifier: VerifierRecord,
    /// Counters, including the components-vs-processed curve.
    pub stats: vop_graph::builder::BuildStats,
    /// % skipped, % successful, % failed of processed edges.
    pub percent: [f64; 3],
    /// Components with more than one image, largest first.
    pub scenes: Vec<Scene>,
    /// Images that no verified edge attaches.
    pub singletons: Vec<String>,
    /// Spatial candidates (`--gps`): settings, counts of candidates from overlap / space / both,
    /// and each photo's local position (ENU metres) and its source; absent when no positions.
    #[serde(
        skip_serializing_if = "Option::is_none",
        serialize_with = "vop_io::json::sorted_keys"
    )]
    pub spatial: Option<SpatialReport>,
    /// Scene labels: how many scenes, and the photos that are outliers (`--scenes` writes each
    /// photo's label).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene_labels: Option<SceneLabels>,
    /// Selected output edges.
    pub edges: Vec<OutputEdge>,
    /// Per scene: the initial pair for the mapper and the angle histogram of its edges (empty
    /// when the search is off).
    pub initial_pairs: Vec<InitRecord>,
    /// Every processed candidate edge, in order.
    pub processed: Vec<EdgeRecord>,
    /// The scenes COLMAP's default initial-pair rule cannot start, with the settings that start
    /// each from vop's pair ([`crate::mapper`]).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub mapper_starts: Vec<crate::mapper::MapperStart>,
}

impl Report {
    /// Assembles the report of `build` over `names`.
    pub fn new(
        names: &[String],
        build: &BuildResult,
        builder: &BuilderConfig,
        retrieval: Option<CandidateSettings>,
        verifier: VerifierRecord,
        skipped_images: Vec<Skipped>,
    ) -> Self {
        let (s, ok, f) = build.stats.percentages();
        let mut scenes = Vec::new();
        let mut singletons = Vec::new();
        for c in &build.components {
            if c.len() == 1 {
                singletons.push(names[c[0]].clone());
            } else {
                let mut images: Vec<String> = c.iter().map(|&i| names[i].clone()).collect();
                images.sort();
                scenes.push(Scene {
                    size: c.len(),
                    images,
                });
            }
        }
        singletons.sort();
        // Counts and poses only: no matches read back.
        let verified =
            |a: usize, b: usize| build.verifications.verified_head(&(a.min(b), a.max(b)));
        let edges = build
            .tree_edges
            .iter()
            .map(|e| (e, "tree"))
            .chain(build.extra_edges.iter().map(|e| (e, "extra")))
            .chain(build.init_edges.iter().map(|e| (e, "init")))
            .map(|(e, kind)| {
                let v = verified(e.a, e.b);
                let v = v.as_deref();
                OutputEdge {
                    a: names[e.a].clone(),
                    b: names[e.b].clone(),
                    inliers: e.inliers,
                    tri_angle_deg: v.and_then(vop_graph::Verification::tri_angle_deg),
                    forward_motion: v.and_then(|v| v.pose.as_ref().map(|p| p.forward_motion)),
                    config: v.map(|v| v.config),
                    kind,
                }
            })
            .collect();
        let initial_pairs = build
            .inits
            .iter()
            .map(|i| InitRecord {
                size: i.size,
                first_image: names[i.first_image].clone(),
                pair: i.pair.map(|(a, b)| [names[a].clone(), names[b].clone()]),
                inliers: i.inliers,
                tri_angle_deg: i.tri_angle_deg,
                forward_motion: i.forward_motion,
                relaxation: i.relaxation,
                source: i.source,
                ransacs: i.ransacs,
                mapper_hint: i.mapper_hint.map(|h| HintRecord {
                    start_pair: [names[h.pair.0].clone(), names[h.pair.1].clone()],
                    init_min_num_inliers: h.init_min_num_inliers,
                    init_min_tri_angle: h.init_min_tri_angle,
                    init_max_forward_motion: h.init_max_forward_motion,
                }),
                angle_histogram: i.angle_histogram.clone(),
                angle_bins_deg: vop_graph::init_pair::ANGLE_BINS_DEG.to_vec(),
            })
            .collect();
        let processed = build
            .processed
            .iter()
            .map(|p| EdgeRecord {
                a: names[p.a].clone(),
                b: names[p.b].clone(),
                rank: p.rank,
                outcome: p.outcome,
                inliers: p.inliers,
                components: p.components,
            })
            .collect();
        Report {
            format: "vop-report",
            version: REPORT_VERSION,
            tool: format!("vop {}", env!("CARGO_PKG_VERSION")),
            images: names.len(),
            skipped_images,
            retrieval,
            builder: builder.clone(),
            verifier,
            stats: build.stats.clone(),
            percent: [s, ok, f],
            scenes,
            singletons,
            spatial: None,
            scene_labels: None,
            edges,
            initial_pairs,
            processed,
            mapper_starts: Vec::new(),
        }
    }

    /// Writes the report atomically as pretty JSON.
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| crate::error::ExportError::Internal(e.to_string()))?;
        write_string_atomic(path, &text)?;
        Ok(())
    }
}
