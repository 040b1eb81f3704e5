//! The JSON report of a run (`--report`, format `vop-report` version 1, see `docs/formats.md`) and
//! the replay file of recorded inlier counts (`--save-geometry`).

use crate::error::Result;
use serde::Serialize;
use std::path::Path;
use vop_graph::builder::{BuildResult, BuilderConfig, Outcome};
use vop_score::atomic::{write_atomic, write_string_atomic};

/// Version of the report format.
pub const REPORT_VERSION: u32 = 1;

/// An image that was not used, and why.
#[derive(Debug, Clone, Serialize)]
pub struct SkippedEntry {
    /// Name (or path) of the file.
    pub name: String,
    /// One-line reason.
    pub reason: String,
}

/// A connected component of the final graph: one scene for the mapper.
#[derive(Debug, Clone, Serialize)]
pub struct Scene {
    /// Number of images.
    pub size: usize,
    /// Member names, sorted.
    pub images: Vec<String>,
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
    /// `tree` (joined two components) or `extra` (densification).
    pub kind: &'static str,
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
    pub skipped_images: Vec<SkippedEntry>,
    /// Retrieval settings as recorded in the candidates file.
    pub retrieval: serde_json::Value,
    /// Builder settings.
    pub builder: BuilderConfig,
    /// Verifier settings.
    pub verifier: serde_json::Value,
    /// Counters, including the components-vs-processed curve.
    pub stats: vop_graph::builder::BuildStats,
    /// % skipped, % successful, % failed of processed edges.
    pub percent: [f64; 3],
    /// Components with more than one image, largest first.
    pub scenes: Vec<Scene>,
    /// Images that no verified edge attaches.
    pub singletons: Vec<String>,
    /// Selected output edges.
    pub edges: Vec<OutputEdge>,
    /// Every processed candidate edge, in order.
    pub processed: Vec<EdgeRecord>,
}

impl Report {
    /// Assembles the report of `build` over `names`.
    pub fn new(
        names: &[String],
        build: &BuildResult,
        builder: &BuilderConfig,
        retrieval: serde_json::Value,
        verifier: serde_json::Value,
        skipped_images: Vec<SkippedEntry>,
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
        let edges = build
            .tree_edges
            .iter()
            .map(|e| (e, "tree"))
            .chain(build.extra_edges.iter().map(|e| (e, "extra")))
            .map(|(e, kind)| OutputEdge {
                a: names[e.a].clone(),
                b: names[e.b].clone(),
                inliers: e.inliers,
                kind,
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
            edges,
            processed,
        }
    }

    /// Writes the report atomically as pretty JSON.
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| vop_score::ScoreError::Invalid(e.to_string()))?;
        write_string_atomic(path, &text)?;
        Ok(())
    }
}

/// Writes every verification of `build` as `nameA nameB inliers` lines (the replay format read by
/// `vop graph --verifier replay`), atomically.
pub fn write_replay(path: &Path, names: &[String], build: &BuildResult) -> Result<()> {
    write_atomic(path, |w| {
        writeln!(w, "# vop-geometry 1: nameA nameB inliers")?;
        for ((a, b), v) in &build.verifications {
            if let Ok(v) = v {
                writeln!(w, "{} {} {}", names[*a], names[*b], v.inliers)?;
            }
        }
        Ok(())
    })?;
    Ok(())
}
