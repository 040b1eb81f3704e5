//! The settings of each stage as a user gives them: every `vop` flag is a field here, with its
//! help text as the doc comment. The command line parses them with clap (feature `clap`), the
//! Python package from keyword arguments with serde; [`Default`] is what both leave unset, and
//! `None` means "the preset decides" ([`crate::presets`]).

use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use vop_export::pairs::PairSelection;
use vop_export::viewer::RerunLevel;
use vop_graph::builder::{Densify, VisitOrder};
use vop_graph::verify::VerifierKind;
use vop_score::bow::BowFeatures;
use vop_score::gps::GpsMode;
use vop_score::pairs_file::PairFormat;
use vop_score::retrieve::{EpsilonEstimate, Method, Prefilter, SearchKind, Tfidf, TfidfFallback};
use vop_score::vote::VoteMode;

/// The embedders, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum EmbedderKind {
    /// Visual words of the local features that verification uses, vocabulary learned from the
    /// collection (no download).
    #[default]
    Bow,
    /// Gradient histograms at 224 px: about 50× faster to index, less accurate.
    #[cfg_attr(feature = "clap", value(alias = "builtin"))]
    #[serde(alias = "builtin")]
    Grad,
    /// Colour histograms (a baseline).
    Histogram,
    /// DINOv2 + VOP head (or any model with its contract) through ONNX Runtime; needs --model.
    Onnx,
}

/// How images become embeddings (`vop index`, `vop pairs`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
#[serde(default)]
pub struct EmbedSettings {
    /// Embedder backend.
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = EmbedderKind::Bow))]
    pub embedder: EmbedderKind,
    /// Embeddings computed elsewhere instead of an embedder: an `.npz` with `names` [N] (relative
    /// image paths), `patches` float32 [N, 256, D] and `global` float32 [N, G] (docs/formats.md has a
    /// PyTorch snippet that writes it). Every name must be an image under IMAGE_DIR. Retrieval then
    /// uses the defaults of a learned model (TF-IDF on, ε at the median).
    #[cfg_attr(feature = "clap", arg(long, conflicts_with_all = ["model"]))]
    pub embeddings: Option<PathBuf>,
    /// ONNX model for `--embedder onnx` (see scripts/export_onnx.py and docs/formats.md for the contract).
    #[cfg_attr(feature = "clap", arg(long))]
    pub model: Option<PathBuf>,
    /// onnxruntime shared library (libonnxruntime.so); default: $ORT_DYLIB_PATH.
    #[cfg_attr(feature = "clap", arg(long))]
    pub ort_lib: Option<PathBuf>,
    /// Images per ONNX inference batch.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 8))]
    pub batch_size: usize,
    /// Which local features the bag-of-words embedder reads: `own` (at the image's resolution: the
    /// octaves ≥ 0 of the verifier's pyramid, so `vop pairs` extracts each photo once for both) or
    /// `verifier` (the verifier's upsampled ones, octave −1 included; measured in
    /// docs/evaluation.md).
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = BowFeatures::Own))]
    pub bow_features: BowFeatures,
    /// Refuse image names that differ only in case (they collide on case-insensitive file systems).
    #[cfg_attr(feature = "clap", arg(long))]
    pub reject_case_duplicates: bool,
}

impl Default for EmbedSettings {
    fn default() -> Self {
        EmbedSettings {
            embedder: EmbedderKind::Bow,
            embeddings: None,
            model: None,
            ort_lib: None,
            batch_size: 8,
            bow_features: BowFeatures::Own,
            reject_case_duplicates: false,
        }
    }
}

/// How candidates are ranked (`vop retrieve`, `vop pairs`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
#[serde(default)]
pub struct RetrieveSettings {
    /// Candidates kept per query image.
    #[cfg_attr(feature = "clap", arg(long, short = 'k', default_value_t = 10))]
    pub top_k: usize,
    /// Global-descriptor shortlist per query before patch voting: a number (paper: 20 for small
    /// databases, 100 for 5k images; 0 = off), or `auto` = vote over every image up to 200 images,
    /// shortlist 100 above (the reference modes: 20, the authors' [CLS] top-20). Measured: on a 75-photo folder of four scenes a shortlist of 20 lost a
    /// whole scene whose global descriptors resemble the others' (docs/evaluation.md).
    #[cfg_attr(feature = "clap", arg(long, default_value = "auto"))]
    pub prefilter: Prefilter,
    /// Patch voting. `reference` is the authors' `Voting.rerank` (the shortlist is the database),
    /// `reference-each` their `Voting.query_each` (every image is the database, the shortlist
    /// only masks what is returned); both prefilter by the raw [CLS] dot product.
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = VoteMode::PaperSoft))]
    pub mode: VoteMode,
    /// TF-IDF patch weights t_i = (n_id/n_d)·log(N/n_i) (the paper's). `auto` = on for ONNX models,
    /// off for the built-in embedders — bag-of-words patches already carry IDF word weights, and on
    /// the real sets TF-IDF lowered the inlier gain@5 of both built-ins (docs/evaluation.md).
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = Tfidf::Auto))]
    pub tfidf: Tfidf,
    /// Same as `--tfidf off`.
    #[cfg_attr(feature = "clap", arg(long, conflicts_with = "tfidf"))]
    pub no_tfidf: bool,
    /// Similarity threshold ε (cosine); default: estimated from 100 seeded random samples, rounded to 0.1.
    #[cfg_attr(feature = "clap", arg(long))]
    pub epsilon: Option<f32>,
    /// The reference code's radius r instead of ε: a neighbour is kept when its cosine is > 1 − r.
    #[cfg_attr(feature = "clap", arg(long, conflicts_with = "epsilon"))]
    pub radius: Option<f32>,
    /// How ε is estimated when neither --epsilon nor --radius is given: `auto` (`pairs` for the
    /// paper's modes, `reference-channel-median` for the reference modes), `pairs` (the paper's text: the
    /// rounded median similarity of 100 random patch pairs from different images),
    /// `within-image` (1 − the rounded median cosine between patches of the same image), or
    /// `reference-channel-median` (the authors' register.py exactly: a per-channel quantity over
    /// the patch axis, see docs/formats.md).
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = EpsilonEstimate::Auto))]
    pub epsilon_estimate: EpsilonEstimate,
    /// Quantile of sampled similarities that sets ε (paper: median = 0.5); default depends on the embedder.
    #[cfg_attr(feature = "clap", arg(long))]
    pub epsilon_quantile: Option<f32>,
    /// Radius-search backend (same results).
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = SearchKind::Brute))]
    pub search: SearchKind,
    /// What ranks the database images.
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = Method::Vop))]
    pub method: Method,
    /// The reference modes with TF-IDF: when to rank by unweighted scores instead. `reference`
    /// (the authors' register.py: weighted only when fewer than half of the scenes have all-zero
    /// weights — a run is one scene, so never), `queries` (vop's: when at least half of the
    /// queries have all-zero weighted scores); `auto` = `reference` in the reference modes.
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = TfidfFallback::Auto))]
    pub tfidf_fallback: TfidfFallback,
}

impl Default for RetrieveSettings {
    fn default() -> Self {
        RetrieveSettings {
            top_k: 10,
            prefilter: Prefilter::Auto,
            mode: VoteMode::PaperSoft,
            tfidf: Tfidf::Auto,
            no_tfidf: false,
            epsilon: None,
            radius: None,
            epsilon_estimate: EpsilonEstimate::Auto,
            epsilon_quantile: None,
            search: SearchKind::Brute,
            method: Method::Vop,
            tfidf_fallback: TfidfFallback::Auto,
        }
    }
}

/// How the pose graph is built and what is written from it (`vop graph`, `vop pairs`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
#[serde(default)]
pub struct GraphSettings {
    /// Paper-faithful builder: no densification, no failure bound, no bridge rule.
    #[cfg_attr(feature = "clap", arg(long))]
    pub paper: bool,
    /// An edge is kept iff it has more than this many RANSAC inliers. Default 15 (COLMAP's own minimum);
    /// 10 with --paper. Unrelated photos reach 11–13 spurious F inliers with the built-in features
    /// (measured on the mixed evaluation folder), which merged scenes at 10.
    #[cfg_attr(feature = "clap", arg(long))]
    pub min_inliers: Option<usize>,
    /// Query order within a round.
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = VisitOrder::Shuffle))]
    pub order: VisitOrder,
    /// Keep visiting candidates after everything is connected.
    #[cfg_attr(feature = "clap", arg(long))]
    pub no_early_stop: bool,
    /// Use candidates up to this rank only.
    #[cfg_attr(feature = "clap", arg(long))]
    pub max_rank: Option<usize>,
    /// Densification: extra verified edges per image after connectivity (loops for the mapper). Default 1 (3 with --database or --colmap-db, where the mapper reads only these edges); 0 with --paper.
    #[cfg_attr(feature = "clap", arg(long))]
    pub extra: Option<usize>,
    /// Which edges densification adds (`growth`: each image gets --extra edges to images registered
    /// before it in a mapper-like growth order, so triangles, not chains).
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = Densify::Growth))]
    pub densify: Densify,
    /// Growth densification: keep adding edges to an image (up to 3 more tries) while its edges to
    /// images before it hold fewer inliers than this in total, so a weakly attached image or
    /// cluster gets several links. Default 200 (measured: docs/evaluation.md); 0 with --paper.
    #[cfg_attr(feature = "clap", arg(long))]
    pub densify_min_inliers: Option<usize>,
    /// Relative floor: an image's --densify-min-inliers floor is capped at this many times the
    /// inliers of its strongest verified edge, so photos with few features are not densified as if
    /// they had many (0 = absolute floor only). Default 2; 0 with --paper.
    #[cfg_attr(feature = "clap", arg(long))]
    pub densify_relative_floor: Option<f64>,
    /// Weak scenes (no initial pair at COLMAP's default start criteria, or a median edge below
    /// --weak-inliers inliers) get this many more growth-densification edges per image, after the
    /// initial-pair search: the slack COLMAP's mapper needs there, not spent on strong scenes
    /// (0 = off). Default 1 (measured: docs/evaluation.md, "No scene lost"); 0 with --paper.
    #[cfg_attr(feature = "clap", arg(long))]
    pub weak_extra: Option<usize>,
    /// A scene whose selected edges hold a median below this many inliers is weak (--weak-extra).
    /// Default 100.
    #[cfg_attr(feature = "clap", arg(long))]
    pub weak_inliers: Option<usize>,
    /// A weak scene of at most this many photos gets every candidate pair inside it verified and
    /// written (0 = off): COLMAP's threaded mapper otherwise starts such a scene from pairs it
    /// cannot grow from on some runs. Default 16; 0 with --paper.
    #[cfg_attr(feature = "clap", arg(long))]
    pub small_scene: Option<usize>,
    /// Give up on a query after this many consecutive failed RANSACs (0 = never). Default 4 (0 with --database or --colmap-db: every photo attached counts for the mapper); 0 with --paper.
    #[cfg_attr(feature = "clap", arg(long))]
    pub max_failures: Option<usize>,
    /// Bridge rule: joining two components of at least this many images needs --bridge-min-inliers. Default 5; off with --paper.
    #[cfg_attr(feature = "clap", arg(long))]
    pub bridge_min_size: Option<usize>,
    /// Inliers an edge needs to bridge two large components. Default 40.
    #[cfg_attr(feature = "clap", arg(long))]
    pub bridge_min_inliers: Option<usize>,
    /// Photo positions as candidates (`auto`: EXIF GPS, or --pose-prior, when at least two photos
    /// have one). Each photo's spatial neighbours are interleaved with its overlap ranking
    /// (overlap 1, nearest, overlap 2, next nearest, …); photos without a position keep the
    /// overlap ranking alone, and every pair is still verified.
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = GpsMode::Auto))]
    pub gps: GpsMode,
    /// Positions from a CSV file instead of EXIF (`name,x,y,z` in metres, optional yaw,pitch
    /// columns; `#` comments; a header line starting with `name`).
    #[cfg_attr(feature = "clap", arg(long))]
    pub pose_prior: Option<PathBuf>,
    /// Positions that `vop positions` wrote for these candidates, instead of reading them from the
    /// photos (and --pose-prior) again: every planning round of a sharded run reads this file
    /// only. Same result.
    #[cfg_attr(feature = "clap", arg(long, value_name = "FILE"))]
    pub positions: Option<PathBuf>,
    /// Spatial neighbours per photo. Default 6.
    #[cfg_attr(feature = "clap", arg(long))]
    pub gps_k: Option<usize>,
    /// Spatial neighbours farther than this many times the median nearest-neighbour distance are
    /// not candidates. Default 4.
    #[cfg_attr(feature = "clap", arg(long))]
    pub gps_radius_factor: Option<f64>,
    /// Do not search for a pair the mapper can start from in each component. By default every
    /// component gets one verified pair with COLMAP's start criteria (≥ --init-min-inliers
    /// inliers, median triangulation angle ≥ --init-min-angle, not pure forward motion), looked for
    /// among transitive and lower-ranked candidates when the spanning forest has none. Off with --paper.
    #[cfg_attr(feature = "clap", arg(long))]
    pub no_init_pair: bool,
    /// Initial-pair search: inliers the pair needs (COLMAP's init_min_num_inliers). Default 100.
    #[cfg_attr(feature = "clap", arg(long))]
    pub init_min_inliers: Option<usize>,
    /// Initial-pair search: median triangulation angle the pair needs, degrees (COLMAP's
    /// init_min_tri_angle). Default 16.
    #[cfg_attr(feature = "clap", arg(long))]
    pub init_min_angle: Option<f64>,
    /// Initial-pair search: RANSACs allowed per component. Default 24.
    #[cfg_attr(feature = "clap", arg(long))]
    pub init_max_ransacs: Option<usize>,
    /// Candidate edges verified in parallel per window (results are identical for any value).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 8))]
    pub window: usize,
    /// How pairs are verified.
    #[cfg_attr(feature = "clap", command(flatten))]
    #[serde(flatten)]
    pub verify: VerifierSettings,
    /// Save every verification here (inliers, median triangulation angle, forward motion, rotation,
    /// configuration; the replay format) to inspect the geometry or re-run the builder cheaply.
    #[cfg_attr(feature = "clap", arg(long))]
    pub save_geometry: Option<PathBuf>,
    /// Write a complete new COLMAP database (cameras, images, keypoints, verified matches) from
    /// vop's features, for `colmap mapper` with no matcher. Applies the mapper preset where no
    /// flag is given: --database-keypoints 8192, --extra 3 and --max-failures 0 (measured:
    /// docs/evaluation.md).
    #[cfg_attr(feature = "clap", arg(long))]
    pub database: Option<PathBuf>,
    /// Keypoints per image in the --database: the verifier extracts this many, decides on the
    /// --max-keypoints strongest (each decision is the one a run without --database makes) and
    /// re-verifies every kept edge on all of them, for the mapper's dense matches. Default 8192.
    #[cfg_attr(feature = "clap", arg(long, requires = "database"))]
    pub database_keypoints: Option<usize>,
    /// Export each edge's RANSAC inliers only. By default every edge written for the mapper
    /// (--database, or --colmap-db with COLMAP's verifier) is matched again at a looser ratio
    /// test (0.9) and the matches that fit its verified geometry within the RANSAC threshold are
    /// exported: more correspondences on the wide baselines where COLMAP's mapper starts
    /// (measured: docs/evaluation.md, "Re-matching").
    #[cfg_attr(feature = "clap", arg(long))]
    pub no_rematch: bool,
    /// Pairs file layout.
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = PairFormat::Colmap))]
    pub format: PairFormat,
    /// Which pairs to write.
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = PairSelection::VerifiedDensified))]
    pub select: PairSelection,
    /// Scene labels as CSV (`image,scene`: `scene_K` from the largest component, empty for an
    /// outlier), the builder's components as the Image Matching Challenge 2025 scores them; every
    /// scene gets at most one COLMAP model from the pairs file (docs/formats.md).
    #[cfg_attr(feature = "clap", arg(long, value_name = "FILE.csv"))]
    pub scenes: Option<PathBuf>,
    /// Components with fewer photos than this are outliers in the scene labels (--scenes and the
    /// report). Default 3: two photos are one verified edge, what a single false verification makes.
    #[cfg_attr(feature = "clap", arg(long))]
    pub scene_min_size: Option<usize>,
    /// JSON report with every statistic and setting (docs/formats.md).
    #[cfg_attr(feature = "clap", arg(long))]
    pub report: Option<PathBuf>,
    /// Save the graph growth as a rerun recording (.rrd), laid out for debugging (docs/viewer.md).
    #[cfg_attr(feature = "clap", arg(long))]
    pub rerun: Option<PathBuf>,
    /// How much the recording holds: `summary` (counters, outcome texts, final graph: ~0.2 kB
    /// per image), `edges` (also graph snapshots within a budget, the candidate bars and the
    /// photos, patch-vote heat maps and inlier matches of every edge that ran RANSAC) or `full`
    /// (the graph and the pair view at every step). Sizes per image: docs/viewer.md.
    #[cfg_attr(feature = "clap", arg(long, value_enum, default_value_t = RerunLevel::Edges))]
    pub rerun_level: RerunLevel,
    /// End the recording at this step of the `step` timeline, so the viewer opens on that edge
    /// (for a screenshot or a bug report); default: the whole run.
    #[cfg_attr(feature = "clap", arg(long))]
    pub rerun_stop_at: Option<usize>,
    /// Stream the graph growth to a newly spawned rerun viewer.
    #[cfg_attr(feature = "clap", arg(long))]
    pub rerun_spawn: bool,
    /// Stream the graph growth to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy.
    #[cfg_attr(feature = "clap", arg(long))]
    pub rerun_connect: Option<String>,
}

impl GraphSettings {
    /// True when the run is recorded for the rerun viewer (a file, a spawned or a connected one).
    pub fn records(&self) -> bool {
        self.rerun.is_some() || self.rerun_spawn || self.rerun_connect.is_some()
    }
}

impl Default for GraphSettings {
    fn default() -> Self {
        GraphSettings {
            paper: false,
            min_inliers: None,
            order: VisitOrder::Shuffle,
            no_early_stop: false,
            max_rank: None,
            extra: None,
            densify: Densify::Growth,
            densify_min_inliers: None,
            densify_relative_floor: None,
            weak_extra: None,
            weak_inliers: None,
            small_scene: None,
            max_failures: None,
            bridge_min_size: None,
            bridge_min_inliers: None,
            gps: GpsMode::Auto,
            pose_prior: None,
            positions: None,
            gps_k: None,
            gps_radius_factor: None,
            no_init_pair: false,
            init_min_inliers: None,
            init_min_angle: None,
            init_max_ransacs: None,
            window: 8,
            verify: VerifierSettings::default(),
            save_geometry: None,
            database: None,
            database_keypoints: None,
            no_rematch: false,
            format: PairFormat::Colmap,
            select: PairSelection::VerifiedDensified,
            scenes: None,
            scene_min_size: None,
            report: None,
            rerun: None,
            rerun_level: RerunLevel::Edges,
            rerun_stop_at: None,
            rerun_spawn: false,
            rerun_connect: None,
        }
    }
}

/// How pairs are verified: the verifier and its settings (`vop graph`, `vop pairs`, `vop verify`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
#[serde(default)]
pub struct VerifierSettings {
    /// Verifier. Default: `colmap` when --colmap-db is given, else `builtin`.
    #[cfg_attr(feature = "clap", arg(long, value_enum))]
    pub verifier: Option<VerifierKind>,
    /// COLMAP database that `colmap feature_extractor` filled: vop verifies with its SIFT features
    /// and adds the verified matches and two-view geometries to it, so `colmap mapper` runs next with
    /// no matcher. In `vop pairs` the bag-of-words embedder is built from the same features: vop
    /// decodes no photo and extracts nothing.
    #[cfg_attr(feature = "clap", arg(long))]
    pub colmap_db: Option<PathBuf>,
    /// Recorded verifications (a `--save-geometry` file: inliers, triangulation angle, forward
    /// motion, rotation, configuration per pair; or version 1's `nameA nameB inliers`), for `--verifier replay`.
    #[cfg_attr(feature = "clap", arg(long))]
    pub replay: Option<PathBuf>,
    /// Focal length in pixels for all images (default: EXIF when present, else uncalibrated).
    #[cfg_attr(feature = "clap", arg(long))]
    pub focal: Option<f64>,
    /// RANSAC Sampson threshold in pixels. Default 1.5.
    #[cfg_attr(feature = "clap", arg(long))]
    pub ransac_threshold: Option<f64>,
    /// Always fit a fundamental matrix (7-point), even where focal lengths are known; by default
    /// pairs with known focal lengths (EXIF or --focal) get an essential matrix (5-point).
    #[cfg_attr(feature = "clap", arg(long))]
    pub uncalibrated: bool,
    /// Turn off SPRT early rejection of RANSAC hypotheses (slower; the plain RANSAC of the paper).
    #[cfg_attr(feature = "clap", arg(long))]
    pub no_sprt: bool,
    /// Sample RANSAC hypotheses uniformly instead of PROSAC's best-ratio-first schedule (slower:
    /// 2.5× on real pairs, docs/benchmarks.md).
    #[cfg_attr(feature = "clap", arg(long))]
    pub no_prosac: bool,
    /// Keep the built-in verifier's features in this folder and reuse them on later runs (keyed by
    /// image content and feature settings; results are identical with and without it).
    #[cfg_attr(feature = "clap", arg(long))]
    pub feature_cache: Option<PathBuf>,
    /// Most keypoints per image for the built-in verifier. Default 2048.
    #[cfg_attr(feature = "clap", arg(long))]
    pub max_keypoints: Option<usize>,
    /// Built-in verifier: start the DoG pyramid at the image's own resolution instead of 2× (about a third
    /// of the keypoints and of the extraction time; agreement with COLMAP's decision drops on
    /// forward-motion scenes, docs/evaluation.md).
    #[cfg_attr(feature = "clap", arg(long))]
    pub no_upsample: bool,
    /// Built-in verifier: DoG contrast threshold (lower finds more, weaker keypoints; Lowe 0.04,
    /// COLMAP 0.02 at its 3 levels per octave). Default 0.02.
    #[cfg_attr(feature = "clap", arg(long))]
    pub contrast_threshold: Option<f32>,
    /// Built-in verifier: images are downscaled so that the long side is at most this many
    /// pixels. Default 1024.
    #[cfg_attr(feature = "clap", arg(long))]
    pub max_side: Option<u32>,
    /// Memory for the verifier's features, in MiB. Default 512. Past it features wait on disk
    /// (--spill-dir) and are read back when needed: results are the same for any value.
    #[cfg_attr(feature = "clap", arg(long, value_name = "MIB"))]
    pub feature_memory: Option<u64>,
    /// Memory for the verifications' inlier matches, in MiB (12 bytes per inlier, about 14 kB
    /// per verified pair on COLMAP's features). Default 256. Past it they wait in an unnamed
    /// temporary file in --spill-dir and are read back when needed: results are the same for any
    /// value.
    #[cfg_attr(feature = "clap", arg(long, value_name = "MIB"))]
    pub verification_memory: Option<u64>,
    /// Folder for features past --feature-memory (a `.vop-spill-*` folder inside it, removed at
    /// the end of the run) and verifications past --verification-memory. Default: the output
    /// file's folder.
    #[cfg_attr(feature = "clap", arg(long, value_name = "DIR"))]
    pub spill_dir: Option<PathBuf>,
}

#[cfg(all(test, feature = "clap"))]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use clap::{Args, FromArgMatches};

    /// The settings a command line with no flags gives: what clap's `default_value_t`s say.
    fn from_no_flags<S: Args + FromArgMatches>() -> S {
        let cmd = S::augment_args(clap::Command::new("vop"));
        S::from_arg_matches(&cmd.get_matches_from(["vop"])).unwrap()
    }

    #[test]
    fn every_flag_default_is_the_default_impl() {
        // One source per setting: the `Default` impls (which Python's keywords start from too);
        // a `default_value_t` that disagrees with them fails here.
        assert_eq!(from_no_flags::<EmbedSettings>(), EmbedSettings::default());
        assert_eq!(
            from_no_flags::<RetrieveSettings>(),
            RetrieveSettings::default()
        );
        assert_eq!(from_no_flags::<GraphSettings>(), GraphSettings::default());
        assert_eq!(
            from_no_flags::<VerifierSettings>(),
            VerifierSettings::default()
        );
    }
}
