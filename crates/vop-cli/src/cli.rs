//! Command-line definition (clap). Every flag documents its default and why one would change it.

use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use vop_export::pairs::PairSelection;
use vop_export::viewer::RerunLevel;
use vop_graph::builder::{Densify, VisitOrder};
use vop_graph::verify::VerifierKind;
use vop_score::bow::BowFeatures;
use vop_score::gps::GpsMode;
use vop_score::pairs_file::PairFormat;
use vop_score::retrieve::{EpsilonEstimate, Method, Prefilter, SearchKind, Tfidf};
use vop_score::vote::VoteMode;

/// vop — choose which image pairs an SfM pipeline should match.
///
/// Predicts overlapping image pairs from patch embeddings (VOP: global prefilter + patch radius
/// voting with TF-IDF), then verifies only the edges that grow the pose graph (RANSAC only where an
/// edge joins two components). Writes pairs files for COLMAP `matches_importer` and hloc, a COLMAP
/// database, a JSON report and a rerun recording.
#[derive(Debug, Parser)]
#[command(name = "vop", version, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    #[command(flatten)]
    pub global: GlobalArgs,
}

#[derive(Debug, Args)]
pub struct GlobalArgs {
    /// Seed for every random choice (ε sampling, visiting order, RANSAC). Same input + seed → same output.
    #[arg(long, global = true, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (0 = all cores). Results do not depend on it.
    #[arg(long, global = true, default_value_t = 0)]
    pub threads: usize,
    /// Print only errors (no progress bars, no summary).
    #[arg(short, long, global = true)]
    pub quiet: bool,
    /// More log output (-v info, -vv debug, -vvv trace); RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
}

#[derive(Debug, Subcommand)]
#[allow(clippy::large_enum_variant)] // parsed once; boxing would only obscure the clap derive
pub enum Command {
    /// Embed every image under IMAGE_DIR into an index file (images → embeddings).
    Index(IndexCmd),
    /// Rank candidate pairs from an index (embeddings → candidates).
    Retrieve(RetrieveCmd),
    /// Verify candidates into a pose graph and write the selected pairs (candidates → graph → pairs).
    Graph(GraphCmd),
    /// Run index, retrieve and graph in one go: IMAGE_DIR → pairs file.
    Pairs(PairsCmd),
    /// Learn the bag-of-words vocabulary of IMAGE_DIR once, for `vop index --vocab` on its shards.
    Vocab(VocabCmd),
    /// Join index shards (`vop index --shard i/n`) into the index of the whole collection, or
    /// candidates files of query slices (`vop retrieve --queries i/n`) into one.
    Merge(MergeCmd),
    /// Verify a list of pairs (a `vop graph --plan` file) into a verified-pairs file, on any
    /// machine: the builder's verification rounds for a scheduler (docs/scale.md).
    Verify(VerifyCmd),
    /// Extract the verifier's features of IMAGE_DIR (or one shard of it) into a feature cache.
    Features(FeaturesCmd),
}

/// The embedders, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EmbedderKind {
    /// Visual words of the local features that verification uses, vocabulary learned from the
    /// collection (no download).
    Bow,
    /// Gradient histograms at 224 px: about 50× faster to index, less accurate.
    #[value(alias = "builtin")]
    Grad,
    /// Colour histograms (a baseline).
    Histogram,
    /// DINOv2 + VOP head (or any model with its contract) through ONNX Runtime; needs --model.
    Onnx,
}

#[derive(Debug, Args, Clone)]
pub struct EmbedArgs {
    /// Embedder backend.
    #[arg(long, value_enum, default_value_t = EmbedderKind::Bow)]
    pub embedder: EmbedderKind,
    /// Embeddings computed elsewhere instead of an embedder: an `.npz` with `names` [N] (relative
    /// image paths), `patches` float32 [N, 256, D] and `global` float32 [N, G] (docs/formats.md has a
    /// PyTorch snippet that writes it). Every name must be an image under IMAGE_DIR. Retrieval then
    /// uses the defaults of a learned model (TF-IDF on, ε at the median).
    #[arg(long, conflicts_with_all = ["model"])]
    pub embeddings: Option<PathBuf>,
    /// ONNX model for `--embedder onnx` (see scripts/export_onnx.py and docs/formats.md for the contract).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// onnxruntime shared library (libonnxruntime.so); default: $ORT_DYLIB_PATH.
    #[arg(long)]
    pub ort_lib: Option<PathBuf>,
    /// Images per ONNX inference batch.
    #[arg(long, default_value_t = 8)]
    pub batch_size: usize,
    /// Which local features the bag-of-words embedder reads: `own` (at the image's resolution: the
    /// octaves ≥ 0 of the verifier's pyramid, so `vop pairs` extracts each photo once for both) or
    /// `verifier` (the verifier's upsampled ones, octave −1 included; measured in
    /// docs/evaluation.md).
    #[arg(long, value_enum, default_value_t = BowFeatures::Own)]
    pub bow_features: BowFeatures,
    /// Refuse image names that differ only in case (they collide on case-insensitive file systems).
    #[arg(long)]
    pub reject_case_duplicates: bool,
}

#[derive(Debug, Args)]
pub struct IndexCmd {
    /// Folder of images (searched recursively for .jpg, .jpeg, .png).
    pub image_dir: PathBuf,
    /// Index file to write (atomically).
    #[arg(long)]
    pub out: PathBuf,
    /// Add only images not yet in the existing index at --out (old embeddings are kept as they are).
    #[arg(long)]
    pub append: bool,
    /// Write a resumable checkpoint (OUT.partial) after every N embedded images; an interrupted
    /// run restarts from it. Default: every 5 % of the images, at least 32.
    #[arg(long)]
    pub checkpoint_every: Option<usize>,
    /// Also precompute map-side TF-IDF weights (each image's patches against a seeded sample of
    /// --map-sample other images, at the ε and TF-IDF flavour that `vop retrieve` uses by default
    /// with the same --seed); `vop retrieve --tfidf map` then uses them instead of weights from the
    /// shortlist. Costs about one retrieval with a prefilter of --map-sample.
    #[arg(long)]
    pub map_weights: bool,
    /// Database images sampled per image for --map-weights.
    #[arg(long, default_value_t = 100)]
    pub map_sample: usize,
    /// Embed only shard I of N (`I/N`, 0-based): the I-th of N contiguous slices of the images sorted
    /// by name, so N machines (a Slurm array, a shell loop) index one collection; `vop merge` joins
    /// them into exactly the index a single run writes. The bag-of-words embedder needs --vocab.
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    /// Embed with this vocabulary (`vop vocab`) instead of learning one.
    #[arg(long)]
    pub vocab: Option<PathBuf>,
    #[command(flatten)]
    pub embed: EmbedArgs,
}

/// `I/N` with I < N.
fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| format!("expected I/N, got {s:?}"))?;
    let (i, n): (usize, usize) = (
        i.trim()
            .parse()
            .map_err(|_| format!("bad shard index {i:?}"))?,
        n.trim()
            .parse()
            .map_err(|_| format!("bad shard count {n:?}"))?,
    );
    if n == 0 || i >= n {
        return Err(format!("shard {s}: need 0 ≤ I < N"));
    }
    Ok((i, n))
}

#[derive(Debug, Args)]
pub struct VocabCmd {
    /// Folder of images (the whole collection).
    pub image_dir: PathBuf,
    /// Vocabulary file to write (JSON, docs/formats.md).
    #[arg(long)]
    pub out: PathBuf,
    /// Learn it from the embedder's own features or the verifier's (`vop index --bow-features`).
    #[arg(long, value_enum, default_value_t = BowFeatures::Own)]
    pub bow_features: BowFeatures,
}

#[derive(Debug, Args)]
pub struct MergeCmd {
    /// The shard files: all index files, or all candidates files.
    #[arg(required = true)]
    pub shards: Vec<PathBuf>,
    /// Index file to write.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args, Clone)]
pub struct RetrieveArgs {
    /// Candidates kept per query image.
    #[arg(long, short = 'k', default_value_t = 10)]
    pub top_k: usize,
    /// Global-descriptor shortlist per query before patch voting: a number (paper: 20 for small
    /// databases, 100 for 5k images; 0 = off), or `auto` = vote over every image up to 200 images,
    /// shortlist 100 above. Measured: on a 75-photo folder of four scenes a shortlist of 20 lost a
    /// whole scene whose global descriptors resemble the others' (docs/evaluation.md).
    #[arg(long, default_value = "auto")]
    pub prefilter: Prefilter,
    /// Patch voting. `reference` is the authors' `Voting.rerank` (the shortlist is the database),
    /// `reference-each` their `Voting.query_each` (every image is the database, the shortlist
    /// only masks what is returned); both prefilter by the raw [CLS] dot product.
    #[arg(long, value_enum, default_value_t = VoteMode::PaperSoft)]
    pub mode: VoteMode,
    /// TF-IDF patch weights t_i = (n_id/n_d)·log(N/n_i) (the paper's). `auto` = on for ONNX models,
    /// off for the built-in embedders — bag-of-words patches already carry IDF word weights, and on
    /// the real sets TF-IDF lowered the inlier gain@5 of both built-ins (docs/evaluation.md).
    #[arg(long, value_enum, default_value_t = Tfidf::Auto)]
    pub tfidf: Tfidf,
    /// Same as `--tfidf off`.
    #[arg(long, conflicts_with = "tfidf")]
    pub no_tfidf: bool,
    /// Similarity threshold ε (cosine); default: estimated from 100 seeded random samples, rounded to 0.1.
    #[arg(long)]
    pub epsilon: Option<f32>,
    /// The reference code's radius r instead of ε: a neighbour is kept when its cosine is > 1 − r.
    #[arg(long, conflicts_with = "epsilon")]
    pub radius: Option<f32>,
    /// How ε is estimated when neither --epsilon nor --radius is given: `auto` (`pairs` for the
    /// paper's modes, `within-image` for the reference modes), `pairs` (the paper's text: the
    /// rounded median similarity of 100 random patch pairs from different images),
    /// `within-image` (1 − the rounded median cosine between patches of the same image), or
    /// `reference-channel-median` (the authors' register.py exactly: a per-channel quantity over
    /// the patch axis, see docs/formats.md).
    #[arg(long, value_enum, default_value_t = EpsilonEstimate::Auto)]
    pub epsilon_estimate: EpsilonEstimate,
    /// Quantile of sampled similarities that sets ε (paper: median = 0.5); default depends on the embedder.
    #[arg(long)]
    pub epsilon_quantile: Option<f32>,
    /// Radius-search backend (same results).
    #[arg(long, value_enum, default_value_t = SearchKind::Brute)]
    pub search: SearchKind,
    /// What ranks the database images.
    #[arg(long, value_enum, default_value_t = Method::Vop)]
    pub method: Method,
}

#[derive(Debug, Args)]
pub struct RetrieveCmd {
    /// Index file written by `vop index`.
    pub index: PathBuf,
    /// Candidates file to write (`query db score rank` lines, see docs/formats.md).
    #[arg(long)]
    pub out: PathBuf,
    /// Rank only queries that are not in this earlier index (after `vop index --append`).
    #[arg(long)]
    pub new_only: Option<PathBuf>,
    /// Rank only query slice I of N (`I/N`, 0-based, contiguous in index order) against the whole
    /// index; `vop merge` joins the N candidates files into exactly the single run's file.
    #[arg(long, value_parser = parse_shard, conflicts_with = "new_only")]
    pub queries: Option<(usize, usize)>,
    /// Keep each unordered pair once (its best-ranked direction).
    #[arg(long)]
    pub dedup: bool,
    #[command(flatten)]
    pub retrieve: RetrieveArgs,
}

#[derive(Debug, Args, Clone)]
pub struct GraphArgs {
    /// Paper-faithful builder: no densification, no failure bound, no bridge rule.
    #[arg(long)]
    pub paper: bool,
    /// An edge is kept iff it has more than this many RANSAC inliers. Default 15 (COLMAP's own minimum);
    /// 10 with --paper. Unrelated photos reach 11–13 spurious F inliers with the built-in features
    /// (measured on the mixed evaluation folder), which merged scenes at 10.
    #[arg(long)]
    pub min_inliers: Option<usize>,
    /// Query order within a round.
    #[arg(long, value_enum, default_value_t = VisitOrder::Shuffle)]
    pub order: VisitOrder,
    /// Keep visiting candidates after everything is connected.
    #[arg(long)]
    pub no_early_stop: bool,
    /// Use candidates up to this rank only.
    #[arg(long)]
    pub max_rank: Option<usize>,
    /// Densification: extra verified edges per image after connectivity (loops for the mapper). Default 1 (3 with --database or --colmap-db, where the mapper reads only these edges); 0 with --paper.
    #[arg(long)]
    pub extra: Option<usize>,
    /// Which edges densification adds (`growth`: each image gets --extra edges to images registered
    /// before it in a mapper-like growth order, so triangles, not chains).
    #[arg(long, value_enum, default_value_t = Densify::Growth)]
    pub densify: Densify,
    /// Growth densification: keep adding edges to an image (up to 3 more tries) while its edges to
    /// images before it hold fewer inliers than this in total, so a weakly attached image or
    /// cluster gets several links. Default 200 (measured: docs/evaluation.md); 0 with --paper.
    #[arg(long)]
    pub densify_min_inliers: Option<usize>,
    /// Relative floor: an image's --densify-min-inliers floor is capped at this many times the
    /// inliers of its strongest verified edge, so photos with few features are not densified as if
    /// they had many (0 = absolute floor only). Default 2; 0 with --paper.
    #[arg(long)]
    pub densify_relative_floor: Option<f64>,
    /// Weak scenes (no initial pair at COLMAP's default start criteria, or a median edge below
    /// --weak-inliers inliers) get this many more growth-densification edges per image, after the
    /// initial-pair search: the slack COLMAP's mapper needs there, not spent on strong scenes
    /// (0 = off). Default 1 (measured: docs/evaluation.md, "No scene lost"); 0 with --paper.
    #[arg(long)]
    pub weak_extra: Option<usize>,
    /// A scene whose selected edges hold a median below this many inliers is weak (--weak-extra).
    /// Default 100.
    #[arg(long)]
    pub weak_inliers: Option<usize>,
    /// Give up on a query after this many consecutive failed RANSACs (0 = never). Default 4 (0 with --database or --colmap-db: every photo attached counts for the mapper); 0 with --paper.
    #[arg(long)]
    pub max_failures: Option<usize>,
    /// Bridge rule: joining two components of at least this many images needs --bridge-min-inliers. Default 5; off with --paper.
    #[arg(long)]
    pub bridge_min_size: Option<usize>,
    /// Inliers an edge needs to bridge two large components. Default 40.
    #[arg(long)]
    pub bridge_min_inliers: Option<usize>,
    /// Photo positions as candidates (`auto`: EXIF GPS, or --pose-prior, when at least two photos
    /// have one). Each photo's spatial neighbours are interleaved with its overlap ranking
    /// (overlap 1, nearest, overlap 2, next nearest, …); photos without a position keep the
    /// overlap ranking alone, and every pair is still verified.
    #[arg(long, value_enum, default_value_t = GpsMode::Auto)]
    pub gps: GpsMode,
    /// Positions from a CSV file instead of EXIF (`name,x,y,z` in metres, optional yaw,pitch
    /// columns; `#` comments; a header line starting with `name`).
    #[arg(long)]
    pub pose_prior: Option<PathBuf>,
    /// Spatial neighbours per photo. Default 6.
    #[arg(long)]
    pub gps_k: Option<usize>,
    /// Spatial neighbours farther than this many times the median nearest-neighbour distance are
    /// not candidates. Default 4.
    #[arg(long)]
    pub gps_radius_factor: Option<f64>,
    /// Do not search for a pair the mapper can start from in each component. By default every
    /// component gets one verified pair with COLMAP's start criteria (≥ --init-min-inliers
    /// inliers, median triangulation angle ≥ --init-min-angle, not pure forward motion), looked for
    /// among transitive and lower-ranked candidates when the spanning forest has none. Off with --paper.
    #[arg(long)]
    pub no_init_pair: bool,
    /// Initial-pair search: inliers the pair needs (COLMAP's init_min_num_inliers). Default 100.
    #[arg(long)]
    pub init_min_inliers: Option<usize>,
    /// Initial-pair search: median triangulation angle the pair needs, degrees (COLMAP's
    /// init_min_tri_angle). Default 16.
    #[arg(long)]
    pub init_min_angle: Option<f64>,
    /// Initial-pair search: RANSACs allowed per component. Default 24.
    #[arg(long)]
    pub init_max_ransacs: Option<usize>,
    /// Candidate edges verified in parallel per window (results are identical for any value).
    #[arg(long, default_value_t = 8)]
    pub window: usize,
    #[command(flatten)]
    pub verify: VerifierArgs,
    /// Save every verification here (inliers, median triangulation angle, forward motion, rotation,
    /// configuration; the replay format) to inspect the geometry or re-run the builder cheaply.
    #[arg(long)]
    pub save_geometry: Option<PathBuf>,
    /// Write a complete new COLMAP database (cameras, images, keypoints, verified matches) from
    /// vop's features, for `colmap mapper` with no matcher. Applies the mapper preset where no
    /// flag is given: --database-keypoints 8192, --extra 3 and --max-failures 0 (measured:
    /// docs/evaluation.md).
    #[arg(long)]
    pub database: Option<PathBuf>,
    /// Keypoints per image in the --database: the verifier extracts this many, decides on the
    /// --max-keypoints strongest (each decision is the one a run without --database makes) and
    /// re-verifies every kept edge on all of them, for the mapper's dense matches. Default 8192.
    #[arg(long, requires = "database")]
    pub database_keypoints: Option<usize>,
    /// Export each edge's RANSAC inliers only. By default every edge written for the mapper
    /// (--database, or --colmap-db with COLMAP's verifier) is matched again at a looser ratio
    /// test (0.9) and the matches that fit its verified geometry within the RANSAC threshold are
    /// exported: more correspondences on the wide baselines where COLMAP's mapper starts
    /// (measured: docs/evaluation.md, "Re-matching").
    #[arg(long)]
    pub no_rematch: bool,
    /// Pairs file layout.
    #[arg(long, value_enum, default_value_t = PairFormat::Colmap)]
    pub format: PairFormat,
    /// Which pairs to write.
    #[arg(long, value_enum, default_value_t = PairSelection::VerifiedDensified)]
    pub select: PairSelection,
    /// JSON report with every statistic and setting (docs/formats.md).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Save the graph growth as a rerun recording (.rrd), laid out for debugging (docs/viewer.md).
    #[arg(long)]
    pub rerun: Option<PathBuf>,
    /// How much the recording holds: `summary` (counters, outcome texts, final graph: ~0.2 kB
    /// per image), `edges` (also graph snapshots within a budget, the candidate bars and the
    /// photos, patch-vote heat maps and inlier matches of every edge that ran RANSAC) or `full`
    /// (the graph and the pair view at every step). Sizes per image: docs/viewer.md.
    #[arg(long, value_enum, default_value_t = RerunLevel::Edges)]
    pub rerun_level: RerunLevel,
    /// End the recording at this step of the `step` timeline, so the viewer opens on that edge
    /// (for a screenshot or a bug report); default: the whole run.
    #[arg(long)]
    pub rerun_stop_at: Option<usize>,
    /// Stream the graph growth to a newly spawned rerun viewer.
    #[arg(long)]
    pub rerun_spawn: bool,
    /// Stream the graph growth to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy.
    #[arg(long)]
    pub rerun_connect: Option<String>,
}

/// How pairs are verified: the verifier and its settings (`vop graph`, `vop pairs`, `vop verify`).
#[derive(Debug, Args, Clone)]
pub struct VerifierArgs {
    /// Verifier. Default: `colmap` when --colmap-db is given, else `builtin`.
    #[arg(long, value_enum)]
    pub verifier: Option<VerifierKind>,
    /// COLMAP database that `colmap feature_extractor` filled: vop verifies with its SIFT features
    /// and adds the verified matches and two-view geometries to it, so `colmap mapper` runs next with
    /// no matcher. In `vop pairs` the bag-of-words embedder is built from the same features: vop
    /// decodes no photo and extracts nothing.
    #[arg(long)]
    pub colmap_db: Option<PathBuf>,
    /// Recorded verifications (a `--save-geometry` file: inliers, triangulation angle, forward
    /// motion, rotation, configuration per pair; or version 1's `nameA nameB inliers`), for `--verifier replay`.
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// Focal length in pixels for all images (default: EXIF when present, else uncalibrated).
    #[arg(long)]
    pub focal: Option<f64>,
    /// RANSAC Sampson threshold in pixels. Default 1.5.
    #[arg(long)]
    pub ransac_threshold: Option<f64>,
    /// Always fit a fundamental matrix (7-point), even where focal lengths are known; by default
    /// pairs with known focal lengths (EXIF or --focal) get an essential matrix (5-point).
    #[arg(long)]
    pub uncalibrated: bool,
    /// Turn off SPRT early rejection of RANSAC hypotheses (slower; the plain RANSAC of the paper).
    #[arg(long)]
    pub no_sprt: bool,
    /// Sample RANSAC hypotheses uniformly instead of PROSAC's best-ratio-first schedule (slower:
    /// 2.5× on real pairs, docs/benchmarks.md).
    #[arg(long)]
    pub no_prosac: bool,
    /// Keep the built-in verifier's features in this folder and reuse them on later runs (keyed by
    /// image content and feature settings; results are identical with and without it).
    #[arg(long)]
    pub feature_cache: Option<PathBuf>,
    /// Most keypoints per image for the built-in verifier. Default 2048.
    #[arg(long)]
    pub max_keypoints: Option<usize>,
    /// Built-in verifier: start the DoG pyramid at the image's own resolution instead of 2× (about a third
    /// of the keypoints and of the extraction time; agreement with COLMAP's decision drops on
    /// forward-motion scenes, docs/evaluation.md).
    #[arg(long)]
    pub no_upsample: bool,
    /// Built-in verifier: DoG contrast threshold (lower finds more, weaker keypoints; Lowe 0.04,
    /// COLMAP 0.02 at its 3 levels per octave). Default 0.02.
    #[arg(long)]
    pub contrast_threshold: Option<f32>,
    /// Built-in verifier: images are downscaled so that the long side is at most this many
    /// pixels. Default 1024.
    #[arg(long)]
    pub max_side: Option<u32>,
}

#[derive(Debug, Args)]
pub struct GraphCmd {
    /// Candidates file from `vop retrieve`, or any hloc/COLMAP pairs file.
    pub candidates: PathBuf,
    /// Image root the names are relative to.
    #[arg(long)]
    pub images: PathBuf,
    /// The index the candidates came from: gives the rerun recording its patch-vote heat maps.
    #[arg(long)]
    pub index: Option<PathBuf>,
    /// Pairs file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Verifications made elsewhere (`vop verify` outputs; a folder means every `*.jsonl` in
    /// it), instead of verifying here. The builder stops at the first round that needs pairs not
    /// in them and writes those to --plan; verify them, add the file and run again. When nothing
    /// is missing, every output is exactly what an in-process run writes.
    #[arg(long, num_args = 1.., value_name = "FILE_OR_DIR")]
    pub verified: Vec<PathBuf>,
    /// With --verified: where to write the pairs still to verify (`nameA nameB` lines; an empty
    /// file once the graph is complete).
    #[arg(long, requires = "verified")]
    pub plan: Option<PathBuf>,
    #[command(flatten)]
    pub graph: GraphArgs,
}

#[derive(Debug, Args)]
pub struct VerifyCmd {
    /// The candidates file the graph stage reads: its image order sets each pair's RANSAC seed.
    pub candidates: PathBuf,
    /// Image root the names are relative to.
    #[arg(long)]
    pub images: PathBuf,
    /// Pairs to verify: a `vop graph --plan` file or any pairs file (`nameA nameB` lines).
    #[arg(long)]
    pub pairs: PathBuf,
    /// Verified-pairs file to write, atomically (JSON lines, docs/formats.md).
    #[arg(long)]
    pub out: PathBuf,
    /// Verify only slice I of N of the pairs (`I/N`, 0-based, contiguous in file order).
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    #[command(flatten)]
    pub verify: VerifierArgs,
}

#[derive(Debug, Args)]
pub struct FeaturesCmd {
    /// Folder of images (searched recursively).
    pub image_dir: PathBuf,
    /// Extract only shard I of N of the images sorted by name (`I/N`, 0-based).
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    #[command(flatten)]
    pub verify: VerifierArgs,
}

#[derive(Debug, Args)]
pub struct PairsCmd {
    /// Folder of images (searched recursively).
    pub image_dir: PathBuf,
    /// Pairs file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Also keep the index here.
    #[arg(long)]
    pub save_index: Option<PathBuf>,
    /// Also keep the candidates here.
    #[arg(long)]
    pub save_candidates: Option<PathBuf>,
    #[command(flatten)]
    pub embed: EmbedArgs,
    #[command(flatten)]
    pub retrieve: RetrieveArgs,
    #[command(flatten)]
    pub graph: GraphArgs,
}
