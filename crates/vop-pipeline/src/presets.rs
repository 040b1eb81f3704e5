//! Settings → library configurations: the presets (the paper's, vop's recommended one, the
//! mapper's) with the settings a user gave on top, and the rules that tie stages together (which
//! verifier a run uses, when a run feeds COLMAP's mapper).

use crate::error::{usage, Result};
use crate::settings::{
    EmbedSettings, EmbedderKind, GraphSettings, RetrieveSettings, VerifierSettings,
};
use std::path::{Path, PathBuf};
use vop_graph::builder::BuilderConfig;
use vop_graph::verify::{VerifierKind, VerifierRecord, VerifyConfig};
use vop_score::indexer::{EmbedderChoice, IndexOptions};
use vop_score::retrieve::{RetrieveOptions, Tfidf};

/// What a database for COLMAP's mapper needs beyond what pair selection needs. The mapper reads
/// only the database's geometries: it registers a photo from the 3-D points its matches see,
/// so it needs dense matches and loops, where pair selection needs only the right pairs.
/// Measured on the shared sets (docs/evaluation.md, "vop alone"): with the selection defaults
/// (2 048 keypoints, 1 extra edge per image) vop's own database registered 53 of the 81 photos
/// that COLMAP's extract + match registers; the drone flight lost at its weak edges (27–40
/// inliers where COLMAP's SIFT has 200–300) and sacre_coeur's small baselines needed loops.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapperPreset {
    /// Keypoints per image for the built-in verifier (`--database`): as many as COLMAP's SIFT
    /// keeps on a 1 024-px photo.
    pub max_keypoints: usize,
    /// Densification edges per image (`--database`, `--colmap-db`).
    pub extra_edges: usize,
    /// Consecutive failed RANSACs after which a query gives up (0 = never). Every photo attached
    /// counts for the mapper, and top-k already bounds what a singleton costs: with COLMAP's
    /// features two photos' true neighbours sat at ranks 7–8 behind four failures (pipeline (d)).
    pub max_failures: usize,
    /// Lowe ratio of the re-matching of every exported edge under its verified F (`--database`;
    /// `None`: RANSAC's inliers): the mapper's first model needs the wide-baseline pairs'
    /// correspondences (measured: docs/evaluation.md, "Re-matching").
    pub export_ratio: Option<f32>,
    /// Subset decisions on COLMAP's features (`--colmap-db`) with at least this many inliers, up
    /// to the builder's threshold, are decided again on all keypoints
    /// ([`VerifyConfig::dense_retry`]); below it are RANSAC's
    /// chance consensus sets (7–9 on a 7-point sample: 226 of the 274 failures of pipeline (d)).
    pub dense_retry_from: usize,
}

/// The preset `--database` and `--colmap-db` apply where the user gave no flag.
pub const MAPPER_PRESET: MapperPreset = MapperPreset {
    max_keypoints: 8192,
    extra_edges: 3,
    max_failures: 0,
    export_ratio: Some(0.9),
    dense_retry_from: 10,
};

impl MapperPreset {
    /// `v` extracting `self.max_keypoints` per image while deciding on its own `max_keypoints`
    /// strongest (unchanged decisions; the rest feed the database's dense re-verification), and
    /// the re-matching of the exported edges where the preset has it.
    pub fn verifier(&self, mut v: VerifyConfig) -> VerifyConfig {
        if self.max_keypoints > v.features.max_keypoints {
            v.decide_keypoints = Some(v.features.max_keypoints);
            v.features.max_keypoints = self.max_keypoints;
        }
        v.export_ratio = self.export_ratio;
        v
    }

    /// `b` with the preset's densification (loops for the mapper) and give-up rule.
    pub fn builder(&self, mut b: BuilderConfig) -> BuilderConfig {
        b.extra = self.extra_edges;
        b.max_failures = self.max_failures;
        b
    }
}

/// The index options of `a`: the embedder chosen (or the imported embeddings) and the seed.
pub fn index_options(a: &EmbedSettings, seed: u64) -> Result<IndexOptions> {
    let embedder = match (a.embedder, &a.embeddings) {
        (EmbedderKind::Bow, Some(file)) => EmbedderChoice::Imported { file: file.clone() },
        (_, Some(_)) => return Err(usage("--embeddings replaces the embedder; drop --embedder")),
        (kind, None) => match kind {
            EmbedderKind::Bow => EmbedderChoice::Bow,
            EmbedderKind::Grad => EmbedderChoice::Grad,
            EmbedderKind::Histogram => EmbedderChoice::Histogram,
            EmbedderKind::Onnx => EmbedderChoice::Onnx {
                model: a
                    .model
                    .clone()
                    .ok_or_else(|| usage("--embedder onnx needs --model MODEL.onnx"))?,
                ort_lib: a.ort_lib.clone(),
                batch_size: a.batch_size,
            },
        },
    };
    Ok(IndexOptions {
        embedder,
        reject_case_duplicates: a.reject_case_duplicates,
        seed,
        bow_features: a.bow_features,
        ..Default::default()
    })
}

/// The retrieval options of `a` (resolved against the index at retrieval time).
pub fn retrieve_options(a: &RetrieveSettings, seed: u64) -> RetrieveOptions {
    RetrieveOptions {
        prefilter: a.prefilter,
        top_k: a.top_k,
        mode: a.mode,
        tfidf: if a.no_tfidf { Tfidf::Off } else { a.tfidf },
        epsilon: a.epsilon,
        radius: a.radius,
        epsilon_estimate: a.epsilon_estimate,
        epsilon_quantile: a.epsilon_quantile,
        seed,
        search: a.search,
        method: a.method,
        tfidf_fallback: a.tfidf_fallback,
    }
}

/// The builder settings: the library's recommended (or paper) preset, the mapper preset where the
/// run feeds the mapper, and the settings given on top.
pub fn builder_config(a: &GraphSettings, seed: u64) -> Result<BuilderConfig> {
    let mut cfg = if a.paper {
        BuilderConfig::paper(seed)
    } else {
        BuilderConfig::recommended(seed)
    };
    cfg.order = a.order;
    cfg.early_stop = !a.no_early_stop;
    cfg.max_rank = a.max_rank;
    cfg.window = a.window;
    cfg.densify = a.densify;
    if feeds_mapper(a) && !a.paper {
        cfg = MAPPER_PRESET.builder(cfg);
    }
    let set = |slot: &mut usize, v: Option<usize>| *slot = v.unwrap_or(*slot);
    set(&mut cfg.min_inliers, a.min_inliers);
    set(&mut cfg.extra, a.extra);
    set(&mut cfg.densify_min_inliers, a.densify_min_inliers);
    set(&mut cfg.weak_extra, a.weak_extra);
    set(&mut cfg.weak_inliers, a.weak_inliers);
    set(&mut cfg.small_scene, a.small_scene);
    set(&mut cfg.max_failures, a.max_failures);
    set(&mut cfg.bridge_min_size, a.bridge_min_size);
    set(&mut cfg.bridge_min_inliers, a.bridge_min_inliers);
    cfg.densify_relative_floor = a
        .densify_relative_floor
        .unwrap_or(cfg.densify_relative_floor);
    if a.no_init_pair {
        cfg.init_pair = None;
    }
    if let Some(ic) = cfg.init_pair.as_mut() {
        set(&mut ic.max_ransacs, a.init_max_ransacs);
        set(&mut ic.criteria.min_inliers, a.init_min_inliers);
        ic.criteria.min_tri_angle_deg = a.init_min_angle.unwrap_or(ic.criteria.min_tri_angle_deg);
    }
    cfg.validate()?;
    Ok(cfg)
}

/// A `--*-memory` budget in bytes (saturating where the MiB do not fit).
pub(crate) fn bytes_of(mib: u64) -> usize {
    usize::try_from(mib.saturating_mul(1 << 20)).unwrap_or(usize::MAX)
}

/// Where what goes past a memory budget waits: `--spill-dir`, else the folder of `out`.
pub(crate) fn spill_parent(a: &VerifierSettings, out: &Path) -> PathBuf {
    a.spill_dir
        .clone()
        .unwrap_or_else(|| vop_io::atomic::parent_dir(out).to_path_buf())
}

/// The spatial neighbours' settings of a run with photo positions.
pub fn spatial_config(a: &GraphSettings) -> Result<vop_score::gps::SpatialConfig> {
    let d = vop_score::gps::SpatialConfig::default();
    let cfg = vop_score::gps::SpatialConfig {
        k: a.gps_k.unwrap_or(d.k),
        radius_factor: a.gps_radius_factor.unwrap_or(d.radius_factor),
    };
    cfg.validate()?;
    Ok(cfg)
}

/// Whether the run writes geometries for COLMAP's mapper (`--database`, or `--colmap-db` with
/// COLMAP's verifier): then [`MAPPER_PRESET`] fills the settings not given.
pub fn feeds_mapper(a: &GraphSettings) -> bool {
    a.database.is_some() || colmap_verifies(&a.verify)
}

/// Whether the run verifies on the features of `--colmap-db` (COLMAP's verifier).
fn colmap_verifies(a: &VerifierSettings) -> bool {
    a.colmap_db.is_some() && verifier_kind(a) == VerifierKind::Colmap
}

/// The mapper preset of `--database` (with `--database-keypoints`), if the run writes one.
pub fn database_preset(a: &GraphSettings) -> Option<MapperPreset> {
    a.database.as_ref().map(|_| MapperPreset {
        max_keypoints: a.database_keypoints.unwrap_or(MAPPER_PRESET.max_keypoints),
        ..MAPPER_PRESET
    })
}

/// The verifier settings: the library's defaults and the settings given on top. With a
/// `database` preset (`--database`), the built-in verifier extracts its `max_keypoints` per
/// image but decides on the usual `--max-keypoints` strongest of them, so each decision is that
/// of a run without `--database`, and the rest (and the re-matching) give the database its dense
/// matches.
pub fn verify_config(
    a: &VerifierSettings,
    database: Option<&MapperPreset>,
) -> Result<VerifyConfig> {
    let mut v = VerifyConfig::default();
    v.ransac.threshold_px = a.ransac_threshold.unwrap_or(v.ransac.threshold_px);
    v.ransac.sprt = !a.no_sprt;
    v.ransac.prosac = !a.no_prosac;
    v.essential = !a.uncalibrated;
    let f = &mut v.features;
    f.max_keypoints = a.max_keypoints.unwrap_or(f.max_keypoints);
    f.upsample = !a.no_upsample;
    f.contrast_threshold = a.contrast_threshold.unwrap_or(f.contrast_threshold);
    f.max_side = a.max_side.unwrap_or(f.max_side);
    if let Some(preset) = database {
        v = preset.verifier(v);
    }
    v.validate()?;
    Ok(v)
}

/// The verifier settings of a graph-building run: those of [`verify_config`] with the database
/// preset, and the preset's re-matching on every database written for the mapper (`--database`,
/// `--colmap-db` with COLMAP's verifier) unless `--no-rematch`.
pub fn graph_verify_config(a: &GraphSettings) -> Result<VerifyConfig> {
    let mut v = verify_config(&a.verify, database_preset(a).as_ref())?;
    v.export_ratio = if feeds_mapper(a) && !a.no_rematch {
        MAPPER_PRESET.export_ratio
    } else {
        None
    };
    // COLMAP's features only: with `--database` every decision stays that of a run without it
    // (the same pairs file either way), which the built-in verifier's database path promises.
    if colmap_verifies(&a.verify) && !a.paper {
        let threshold = builder_config(a, 0)?.min_inliers;
        v.dense_retry = (MAPPER_PRESET.dense_retry_from <= threshold)
            .then_some((MAPPER_PRESET.dense_retry_from, threshold));
    }
    Ok(v)
}

/// `--verifier`, or `colmap` when a COLMAP database is given, else `builtin`.
pub fn verifier_kind(a: &VerifierSettings) -> VerifierKind {
    a.verifier.unwrap_or(if a.colmap_db.is_some() {
        VerifierKind::Colmap
    } else {
        VerifierKind::Builtin
    })
}

/// The verifier and its settings, as reports and verified-pairs files record them.
pub fn verifier_record(a: &VerifierSettings, config: &VerifyConfig) -> VerifierRecord {
    VerifierRecord {
        kind: verifier_kind(a),
        config: *config,
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn only_colmaps_features_are_decided_again_densely() {
        let plain = GraphSettings::default();
        assert_eq!(graph_verify_config(&plain).unwrap().dense_retry, None);
        let mut colmap = GraphSettings::default();
        colmap.verify.colmap_db = Some("c.db".into());
        let v = graph_verify_config(&colmap).unwrap();
        let threshold = builder_config(&colmap, 0).unwrap().min_inliers;
        assert_eq!(
            v.dense_retry,
            Some((MAPPER_PRESET.dense_retry_from, threshold))
        );
        colmap.min_inliers = Some(30);
        assert_eq!(
            graph_verify_config(&colmap).unwrap().dense_retry,
            Some((MAPPER_PRESET.dense_retry_from, 30)),
            "the band ends at the builder's threshold"
        );
        // `--database`: the decisions stay those of a run without it.
        let database = GraphSettings {
            database: Some("v.db".into()),
            ..GraphSettings::default()
        };
        assert_eq!(graph_verify_config(&database).unwrap().dense_retry, None);
    }

    /// The number a flag's help gives after "Default ", if any.
    #[cfg(feature = "clap")]
    fn documented_default(help: &str) -> Option<f64> {
        let rest = &help[help.find("Default ")? + "Default ".len()..];
        let end = rest
            .find(|c: char| !(c.is_ascii_digit() || c == '.'))
            .unwrap_or(rest.len());
        rest[..end].trim_end_matches('.').parse().ok()
    }

    #[cfg(feature = "clap")]
    #[test]
    fn every_default_the_graph_flags_document_is_the_one_a_run_uses() {
        // The help's "Default N" is written by hand beside each flag; the value a run uses comes
        // from the libraries' defaults through the presets. Every flag of `vop graph` / `vop
        // pairs` whose help names a default is compared with what the plain run resolves, and a
        // documented default with no resolved value here fails too.
        use clap::Args;
        let a = GraphSettings::default();
        let cfg = builder_config(&a, 0).unwrap();
        let init = cfg.init_pair.as_ref().unwrap();
        let spatial = spatial_config(&a).unwrap();
        let v = verify_config(&a.verify, None).unwrap();
        let resolved: std::collections::HashMap<&str, f64> = [
            ("min_inliers", cfg.min_inliers as f64),
            ("extra", cfg.extra as f64),
            ("densify_min_inliers", cfg.densify_min_inliers as f64),
            ("densify_relative_floor", cfg.densify_relative_floor),
            ("weak_extra", cfg.weak_extra as f64),
            ("weak_inliers", cfg.weak_inliers as f64),
            ("small_scene", cfg.small_scene as f64),
            ("max_failures", cfg.max_failures as f64),
            ("bridge_min_size", cfg.bridge_min_size as f64),
            ("bridge_min_inliers", cfg.bridge_min_inliers as f64),
            ("init_min_inliers", init.criteria.min_inliers as f64),
            ("init_min_angle", init.criteria.min_tri_angle_deg),
            ("init_max_ransacs", init.max_ransacs as f64),
            ("gps_k", spatial.k as f64),
            ("gps_radius_factor", spatial.radius_factor),
            ("database_keypoints", MAPPER_PRESET.max_keypoints as f64),
            (
                "scene_min_size",
                vop_export::scenes::DEFAULT_MIN_SIZE as f64,
            ),
            ("ransac_threshold", v.ransac.threshold_px),
            ("max_keypoints", v.features.max_keypoints as f64),
            (
                "contrast_threshold",
                f64::from(v.features.contrast_threshold),
            ),
            ("max_side", f64::from(v.features.max_side)),
            (
                "feature_memory",
                crate::verification::DEFAULT_FEATURE_MEMORY_MIB as f64,
            ),
            (
                "verification_memory",
                crate::verification::DEFAULT_VERIFICATION_MEMORY_MIB as f64,
            ),
        ]
        .into_iter()
        .collect();
        let cmd = GraphSettings::augment_args(clap::Command::new("vop"));
        let mut checked = 0;
        for arg in cmd.get_arguments() {
            let id = arg.get_id().as_str();
            let help = arg.get_help().map(ToString::to_string).unwrap_or_default();
            let Some(doc) = documented_default(&help) else {
                continue;
            };
            let value = resolved
                .get(id)
                .unwrap_or_else(|| panic!("--{id} documents default {doc}, not checked here"));
            // f32 settings (the contrast threshold) compare at f32 precision.
            assert!(
                (doc - value).abs() <= 1e-6 * doc.abs().max(1.0),
                "--{id}: the help says {doc}, a run uses {value}"
            );
            checked += 1;
        }
        assert_eq!(
            checked,
            resolved.len(),
            "a resolved default no flag documents"
        );
    }
}
