//! The sub-commands: glue between the CLI, the libraries and the terminal.

use crate::cli::{
    Cli, Command, EmbedArgs, GlobalArgs, GraphArgs, GraphCmd, IndexCmd, PairsCmd, RetrieveArgs,
    RetrieveCmd,
};
use crate::progress::bar;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use vop_export::report::{Report, SkippedEntry};
use vop_graph::builder::{BuildResult, BuilderConfig};
use vop_graph::verify::{
    BuiltinVerifier, ColmapVerifier, ReplayVerifier, Verification, Verifier, VerifyConfig,
};
use vop_score::candidates::CandidateList;
use vop_score::embed::Embedder;
use vop_score::features::FeatureMemo;
use vop_score::image_io::{discover_images, DiscoverOptions};
use vop_score::index::{embed_images, Index};
use vop_score::retrieve::{retrieve, RetrieveConfig};

/// An error caused by the user's input (exit code 1), as opposed to a failure (exit code 2).
#[derive(Debug)]
pub struct InputError(pub String);

impl std::fmt::Display for InputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for InputError {}

fn input(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::Error::new(InputError(e.to_string()))
}

/// Dispatches the parsed command line.
pub fn run(cli: &Cli) -> Result<()> {
    let g = &cli.global;
    match &cli.command {
        Command::Index(c) => cmd_index(c, g),
        Command::Retrieve(c) => cmd_retrieve(c, g),
        Command::Graph(c) => cmd_graph(c, g),
        Command::Pairs(c) => cmd_pairs(c, g),
        Command::Bench(c) => crate::bench::run(c, g),
    }
}

/// ε quantile used when neither --epsilon nor --epsilon-quantile is given. The built-in
/// embedder's descriptors are non-negative histograms whose cosines crowd near the median, so a
/// high quantile picks out the few truly similar patches (measured in docs/evaluation.md).
fn default_quantile(embedder: &str) -> f32 {
    match embedder {
        "builtin-grad" | "histogram" => 0.9,
        // Bag-of-words patches are sparse: most pairs share no word (cosine 0).
        "builtin-bow" => 0.99,
        _ => 0.5,
    }
}

/// Images sampled to learn the bag-of-words vocabulary.
const VOCAB_SAMPLE_IMAGES: usize = 100;

/// The bag-of-words embedder: the vocabulary of `existing` (append), else one learned from a seeded
/// sample of `todo`.
fn bow_embedder(
    todo: &[vop_score::image_io::ImageEntry],
    existing: Option<&Index>,
    g: &GlobalArgs,
    memo: Arc<FeatureMemo>,
) -> Result<vop_score::bow::BowEmbedder> {
    use rand::seq::SliceRandom;
    use rand::SeedableRng;
    use rayon::prelude::*;
    if let Some(v) = existing.and_then(|i| i.header().vocabulary.clone()) {
        return Ok(vop_score::bow::BowEmbedder::new(v)
            .map_err(input)?
            .with_memo(memo));
    }
    let mut sample: Vec<_> = todo.iter().collect();
    sample.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(g.seed));
    sample.truncate(VOCAB_SAMPLE_IMAGES);
    sample.sort_by(|x, y| x.name.cmp(&y.name));
    let pb = bar(sample.len(), "vocabulary", g.quiet);
    let cfg = vop_score::bow::BowEmbedder::feature_config();
    let feats: Vec<_> = sample
        .par_iter()
        .filter_map(|e| {
            let r = vop_score::image_io::load_image(
                &e.path,
                vop_score::image_io::DEFAULT_MAX_ALLOC_BYTES,
            )
            .ok();
            pb.inc(1);
            r.map(|img| {
                // The embedding pass takes these instead of extracting them again.
                let f = Arc::new(vop_score::features::extract(&img.rgb, &cfg));
                memo.put(&e.name, f.clone());
                f
            })
        })
        .collect();
    pb.finish_and_clear();
    let vocab = vop_score::bow::Vocabulary::learn(&feats, vop_score::bow::DEFAULT_WORDS, g.seed);
    Ok(vop_score::bow::BowEmbedder::new(vocab)
        .map_err(input)?
        .with_memo(memo))
}

fn make_embedder(a: &EmbedArgs) -> Result<Box<dyn Embedder>> {
    match a.embedder.as_str() {
        "grad" | "builtin" => Ok(Box::new(vop_score::builtin::BuiltinEmbedder)),
        "histogram" => Ok(Box::new(vop_score::histogram::HistogramEmbedder)),
        #[cfg(feature = "onnx")]
        "onnx" => {
            let model = a
                .model
                .as_ref()
                .ok_or_else(|| input("--embedder onnx needs --model MODEL.onnx"))?;
            let e = vop_score::onnx::OnnxEmbedder::load(model, a.ort_lib.as_deref(), a.batch_size)
                .map_err(input)?;
            Ok(Box::new(e))
        }
        #[cfg(not(feature = "onnx"))]
        "onnx" => Err(input("this vop was built without the `onnx` feature")),
        other => Err(input(format!(
            "unknown embedder {other:?} (bow, grad, histogram, onnx)"
        ))),
    }
}

/// Discovers and embeds the images of `dir`; images already in `existing` are kept as they are.
fn index_folder(
    dir: &Path,
    a: &EmbedArgs,
    g: &GlobalArgs,
    existing: Option<&Index>,
    checkpoint: Option<(&Path, Option<usize>)>,
    memo: Arc<FeatureMemo>,
) -> Result<(Index, Vec<SkippedEntry>)> {
    let found = discover_images(
        dir,
        DiscoverOptions {
            reject_case_duplicates: a.reject_case_duplicates,
        },
    )
    .map_err(input)?;
    let mut vocabulary = None;
    let embedder: Box<dyn Embedder> = if a.embedder == "bow" {
        let e = bow_embedder(&found.images, existing, g, memo)?;
        vocabulary = Some(e.vocabulary().clone());
        Box::new(e)
    } else {
        make_embedder(a)?
    };
    let mut skipped: Vec<SkippedEntry> = found
        .skipped
        .iter()
        .map(|(p, r)| SkippedEntry {
            name: p.display().to_string(),
            reason: r.clone(),
        })
        .collect();
    let (mut images, mut embeddings) = (Vec::new(), Vec::new());
    let mut todo = found.images;
    if let Some(old) = existing {
        old.check_same_embedder(&embedder.id()).map_err(input)?;
        todo.retain(|e| old.position(&e.name).is_none());
        for i in 0..old.len() {
            images.push(old.images()[i].clone());
            embeddings.push(vop_score::Embedding {
                patches: old.patches_f32(i),
                global: old.global(i).to_vec(),
            });
        }
    }
    let pb = bar(todo.len(), "embed", g.quiet);
    // Embed in chunks; after each, a checkpoint index (atomic) lets a killed run resume.
    let every = checkpoint
        .and_then(|c| c.1)
        .unwrap_or((todo.len() / 20).max(32))
        .max(1);
    let (mut new_images, mut new_embeddings, mut bad) = (Vec::new(), Vec::new(), Vec::new());
    for chunk in todo.chunks(every) {
        let (i, e, b) = embed_images(embedder.as_ref(), chunk, &|n| pb.inc(n as u64))?;
        new_images.extend(i);
        new_embeddings.extend(e);
        bad.extend(b);
        if let Some((cp, _)) = checkpoint {
            if new_images.len() < todo.len() {
                let imgs: Vec<_> = images.iter().chain(&new_images).cloned().collect();
                let embs: Vec<_> = embeddings.iter().chain(&new_embeddings).cloned().collect();
                Index::from_embeddings(embedder.id(), imgs, &embs)?
                    .with_vocabulary(vocabulary.clone())
                    .write(cp)
                    .with_context(|| format!("writing checkpoint {}", cp.display()))?;
            }
        }
    }
    pb.finish_and_clear();
    for s in bad {
        let path = dir.join(&s.name);
        skipped.push(SkippedEntry {
            name: path.display().to_string(),
            reason: s.reason,
        });
    }
    for s in &skipped {
        eprintln!("vop: skipped {}", one_line(&s.reason, &s.name));
    }
    images.extend(new_images);
    embeddings.extend(new_embeddings);
    // Keep index order sorted by name so appending equals indexing everything at once.
    let mut order: Vec<usize> = (0..images.len()).collect();
    order.sort_by(|&x, &y| images[x].name.cmp(&images[y].name));
    let images: Vec<_> = order.iter().map(|&i| images[i].clone()).collect();
    let embeddings: Vec<_> = order.iter().map(|&i| embeddings[i].clone()).collect();
    if images.len() < 2 {
        return Err(input(format!(
            "{}: need at least 2 readable images, found {} ({} skipped)",
            dir.display(),
            images.len(),
            skipped.len()
        )));
    }
    let index =
        Index::from_embeddings(embedder.id(), images, &embeddings)?.with_vocabulary(vocabulary);
    Ok((index, skipped))
}

/// "name: reason" unless the reason already names the file.
fn one_line(reason: &str, name: &str) -> String {
    if reason.contains(name) {
        reason.to_string()
    } else {
        format!("{name}: {reason}")
    }
}

fn cmd_index(c: &IndexCmd, g: &GlobalArgs) -> Result<()> {
    let mut partial = c.out.clone().into_os_string();
    partial.push(".partial");
    let partial = PathBuf::from(partial);
    let existing = if partial.exists() {
        // A previous run was interrupted: keep what it finished.
        let cp = Index::open(&partial).map_err(input)?;
        if !g.quiet {
            eprintln!(
                "vop: resuming from {} ({} images done)",
                partial.display(),
                cp.len()
            );
        }
        Some(cp)
    } else if c.append && c.out.exists() {
        Some(Index::open(&c.out).map_err(input)?)
    } else {
        None
    };
    let before = existing.as_ref().map_or(0, Index::len);
    let (index, skipped) = index_folder(
        &c.image_dir,
        &c.embed,
        g,
        existing.as_ref(),
        Some((&partial, c.checkpoint_every)),
        Arc::new(FeatureMemo::new(false)),
    )?;
    let index = if c.map_weights {
        let mode = vop_score::vote::VoteMode::default();
        let q = default_quantile(&index.embedder().name);
        let tau = vop_score::retrieve::estimate_epsilon(&index, mode, q, g.seed);
        let pb = bar(index.len(), "map weights", g.quiet);
        let w = vop_score::retrieve::compute_map_weights(
            &index,
            mode,
            tau,
            c.map_sample,
            g.seed,
            &|| pb.inc(1),
        );
        pb.finish_and_clear();
        index.with_map_weights(Some(w))?
    } else {
        index
    };
    index
        .write(&c.out)
        .with_context(|| format!("writing {}", c.out.display()))?;
    let _ = std::fs::remove_file(&partial);
    if !g.quiet {
        eprintln!(
            "vop: indexed {} images ({} new, {} skipped) with {} → {}",
            index.len(),
            index.len() - before,
            skipped.len(),
            index.embedder(),
            c.out.display()
        );
    }
    Ok(())
}

/// Collections up to this size are voted exhaustively by `--prefilter auto`.
const AUTO_PREFILTER_ALL_UP_TO: usize = 200;

/// `--prefilter`: a shortlist size, or `auto` (see the flag's help).
fn prefilter_size(arg: &str, images: usize) -> Result<usize> {
    if arg == "auto" {
        return Ok(if images <= AUTO_PREFILTER_ALL_UP_TO {
            0
        } else {
            100
        });
    }
    arg.parse().map_err(|_| {
        input(format!(
            "--prefilter: expected a number or `auto`, got {arg:?}"
        ))
    })
}

fn retrieve_config(
    a: &RetrieveArgs,
    seed: u64,
    embedder: &str,
    images: usize,
) -> Result<RetrieveConfig> {
    Ok(RetrieveConfig {
        prefilter: prefilter_size(&a.prefilter, images)?,
        top_k: a.top_k,
        mode: a.mode.parse().map_err(input)?,
        tfidf: match (a.no_tfidf, a.tfidf.as_str()) {
            (true, _) | (_, "off") => false,
            (_, "on" | "map") => true,
            _ => !embedder.starts_with("builtin-"),
        },
        map_weights: !a.no_tfidf && a.tfidf == "map",
        epsilon: a.epsilon,
        epsilon_quantile: a
            .epsilon_quantile
            .unwrap_or_else(|| default_quantile(embedder)),
        seed,
        search: a.search.parse().map_err(input)?,
        method: a.method.parse().map_err(input)?,
    })
}

fn run_retrieval(
    index: &Index,
    a: &RetrieveArgs,
    g: &GlobalArgs,
    queries: Option<&[usize]>,
) -> Result<CandidateList> {
    let cfg = retrieve_config(a, g.seed, &index.embedder().name, index.len())?;
    let n = queries.map_or(index.len(), <[usize]>::len);
    let pb = bar(n, "retrieve", g.quiet);
    let r = retrieve(index, &cfg, queries, &|| pb.inc(1)).map_err(input)?;
    pb.finish_and_clear();
    tracing::info!(epsilon = r.epsilon, "retrieval done");
    Ok(r.candidates)
}

fn cmd_retrieve(c: &RetrieveCmd, g: &GlobalArgs) -> Result<()> {
    let index = Index::open(&c.index).map_err(input)?;
    let queries = match &c.new_only {
        Some(old) => {
            let old = Index::open(old).map_err(input)?;
            index.check_same_embedder(old.embedder()).map_err(input)?;
            Some(
                (0..index.len())
                    .filter(|&i| old.position(&index.images()[i].name).is_none())
                    .collect::<Vec<_>>(),
            )
        }
        None => None,
    };
    let mut cands = run_retrieval(&index, &c.retrieve, g, queries.as_deref())?;
    if c.dedup {
        cands.dedup_unordered();
    }
    cands.write(&c.out).map_err(input)?;
    if !g.quiet {
        eprintln!(
            "vop: {} candidate pairs for {} images → {}",
            cands.pairs.len(),
            index.len(),
            c.out.display()
        );
    }
    Ok(())
}

fn builder_config(a: &GraphArgs, seed: u64) -> Result<BuilderConfig> {
    let mut cfg = if a.paper {
        BuilderConfig::paper(seed)
    } else {
        BuilderConfig {
            seed,
            ..Default::default()
        }
    };
    cfg.order = a.order.parse().map_err(input)?;
    cfg.early_stop = !a.no_early_stop;
    cfg.max_rank = a.max_rank;
    cfg.window = a.window.max(1);
    let dflt = |v: Option<usize>, normal: usize| v.unwrap_or(if a.paper { 0 } else { normal });
    cfg.min_inliers = a.min_inliers.unwrap_or(if a.paper { 10 } else { 15 });
    cfg.extra = dflt(a.extra, 1);
    cfg.densify = a.densify.parse().map_err(input)?;
    cfg.densify_min_inliers = dflt(a.densify_min_inliers, 200);
    // Relative floor 2: on sacre_coeur and drone_brighton 2–5 fewer pairs with the same models on
    // every seed, identical elsewhere (docs/evaluation.md, builder evaluation); off with --paper.
    cfg.densify_relative_floor =
        a.densify_relative_floor
            .unwrap_or(if a.paper { 0.0 } else { 2.0 });
    cfg.max_failures = dflt(a.max_failures, 4);
    cfg.bridge_min_size = dflt(a.bridge_min_size, 5);
    cfg.bridge_min_inliers = a.bridge_min_inliers;
    if !a.paper && !a.no_init_pair {
        let mut ic = vop_graph::init_pair::InitPairConfig {
            max_ransacs: a.init_max_ransacs,
            ..Default::default()
        };
        ic.criteria.min_inliers = a.init_min_inliers;
        ic.criteria.min_tri_angle_deg = a.init_min_angle;
        cfg.init_pair = Some(ic);
    }
    Ok(cfg)
}

/// Counts RANSACs on a progress bar.
struct Ticking<'a> {
    inner: &'a dyn Verifier,
    pb: indicatif::ProgressBar,
}

impl Verifier for Ticking<'_> {
    fn verify(&self, a: usize, b: usize, seed: u64) -> vop_graph::error::Result<Verification> {
        let r = self.inner.verify(a, b, seed);
        self.pb.inc(1);
        r
    }
    fn keypoints(&self, i: usize) -> Option<std::sync::Arc<vop_graph::features::Features>> {
        self.inner.keypoints(i)
    }
    fn exif_focal_px(&self, i: usize) -> Option<f64> {
        self.inner.exif_focal_px(i)
    }
}

fn run_graph(
    cands: &CandidateList,
    images: &Path,
    out: &Path,
    a: &GraphArgs,
    g: &GlobalArgs,
    skipped: Vec<SkippedEntry>,
    preloaded: Option<Preloaded>,
) -> Result<()> {
    let cfg = builder_config(a, g.seed)?;
    let mut vcfg = VerifyConfig::default();
    vcfg.ransac.threshold_px = a.ransac_threshold;
    vcfg.ransac.sprt = !a.no_sprt;
    vcfg.ransac.prosac = !a.no_prosac;
    vcfg.essential = !a.uncalibrated;
    vcfg.features.max_keypoints = a.max_keypoints;
    vcfg.features.upsample = !a.no_upsample;
    if !(a.contrast_threshold.is_finite() && a.contrast_threshold > 0.0) {
        return Err(input("--contrast-threshold must be a positive number"));
    }
    if a.max_side < 64 {
        return Err(input("--max-side must be at least 64 pixels"));
    }
    vcfg.features.contrast_threshold = a.contrast_threshold;
    vcfg.features.max_side = a.max_side;
    let format = a.format.parse().map_err(input)?;
    let select = a.select.parse().map_err(input)?;
    for n in &cands.names {
        vop_score::candidates::check_name(n).map_err(input)?;
    }
    let paths: Vec<PathBuf> = cands.names.iter().map(|n| images.join(n)).collect();
    let Spatial {
        fused,
        report: spatial,
        neighbours,
        positions,
    } = spatial_candidates(cands, images, a)?;
    let cands = fused.as_ref().unwrap_or(cands);
    let mut cfg = cfg;
    cfg.bridge_exempt = std::sync::Arc::new(neighbours.into_iter().collect());
    let verifier: Box<dyn Verifier> = match a.verifier.as_str() {
        "builtin" => {
            if let Some(p) = paths.iter().find(|p| !p.is_file()) {
                return Err(input(format!(
                    "{}: image listed in the candidates does not exist under --images",
                    p.display()
                )));
            }
            let mut v = BuiltinVerifier::new(paths.clone(), a.focal, vcfg);
            if let Some(dir) = &a.feature_cache {
                let cache = vop_graph::feature_cache::FeatureCache::new(dir, &vcfg.features)
                    .map_err(input)?;
                v = v.with_disk_cache(cache);
            }
            // Only features extracted with exactly the verifier's settings are handed over.
            if let Some(p) = preloaded.filter(|p| p.config == vcfg.features) {
                let mut handed = 0;
                for (i, n) in cands.names.iter().enumerate() {
                    if let (Some(f), Some(&focal)) = (p.memo.fetch(n), p.focal.get(n.as_str())) {
                        handed += usize::from(v.preload(i, f, focal));
                    }
                }
                tracing::info!("features: {handed} images handed over from the index stage");
            }
            let pb = bar(paths.len(), "features", g.quiet);
            v.warm_up(&|| pb.inc(1));
            pb.finish_and_clear();
            if a.feature_cache.is_some() {
                tracing::info!(
                    "features: {} of {} from the disk cache",
                    v.disk_hits(),
                    paths.len()
                );
            }
            Box::new(v)
        }
        "colmap" => {
            let db = a
                .colmap_db
                .as_ref()
                .ok_or_else(|| input("--verifier colmap needs --colmap-db DATABASE"))?;
            Box::new(ColmapVerifier::open(db, &cands.names, vcfg).map_err(input)?)
        }
        "replay" => {
            let f = a
                .replay
                .as_ref()
                .ok_or_else(|| input("--verifier replay needs --replay FILE"))?;
            let text =
                std::fs::read_to_string(f).map_err(|e| input(format!("{}: {e}", f.display())))?;
            Box::new(
                ReplayVerifier::parse(&text, &f.display().to_string(), &cands.names)
                    .map_err(input)?,
            )
        }
        other => {
            return Err(input(format!(
                "unknown verifier {other:?} (builtin, colmap, replay)"
            )))
        }
    };
    let ticking = Ticking {
        inner: verifier.as_ref(),
        pb: bar(0, "ransac", g.quiet),
    };
    ticking.pb.set_length(cands.pairs.len() as u64);
    let build = vop_graph::build(cands, &ticking, &cfg);
    ticking.pb.finish_and_clear();
    for ((x, y), r) in &build.verifications {
        if let Err(e) = r {
            eprintln!(
                "vop: could not verify {} {}: {e}",
                cands.names[*x], cands.names[*y]
            );
        }
    }
    let pairs = vop_export::pairs::select(cands, Some(&build), select);
    let written = vop_export::pairs::write_pairs(out, &cands.names, &pairs, format)?;
    if let Some(p) = &a.report {
        let mut report = Report::new(
            &cands.names,
            &build,
            &cfg,
            cands.settings.clone(),
            serde_json::json!({"kind": a.verifier, "config": vcfg}),
            skipped,
        );
        report.spatial = spatial;
        report.write(p)?;
    }
    if let Some(p) = &a.save_geometry {
        vop_export::report::write_replay(p, &cands.names, &build)?;
    }
    if let Some(db) = &a.database {
        write_database(db, &cands.names, &paths, &build, verifier.as_ref())?;
    }
    if a.verifier == "colmap" {
        if let Some(db) = &a.colmap_db {
            vop_export::colmap_db::add_verified(db, &cands.names, &build)?;
        }
    }
    log_rerun(a, &cands.names, &paths, &build, positions.as_deref())?;
    if !g.quiet {
        summary(&build, written, out);
    }
    Ok(())
}

/// What photo positions gave a run.
#[derive(Default)]
struct Spatial {
    /// The fused candidate list, when positions were found.
    fused: Option<CandidateList>,
    /// What the fusion did, with each photo's position (the report's `spatial`).
    report: Option<serde_json::Value>,
    /// Spatial-neighbour pairs (lo, hi).
    neighbours: Vec<(usize, usize)>,
    /// Each photo's local position, when positions were found (for the viewer's map layout).
    positions: Option<Vec<Option<[f64; 3]>>>,
}

/// Spatial candidates (`--gps`, `--pose-prior`).
fn spatial_candidates(cands: &CandidateList, images: &Path, a: &GraphArgs) -> Result<Spatial> {
    match a.gps.as_str() {
        "off" => return Ok(Spatial::default()),
        "auto" => {}
        other => return Err(input(format!("unknown --gps {other:?} (auto, off)"))),
    }
    let prior = match &a.pose_prior {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).map_err(|e| input(format!("{}: {e}", p.display())))?;
            Some(vop_score::gps::read_pose_prior(&text, &p.display().to_string()).map_err(input)?)
        }
        None => None,
    };
    let pos = vop_score::gps::positions(images, &cands.names, prior.as_ref());
    let points = &pos.local;
    if points.iter().filter(|p| p.is_some()).count() < 2 {
        return Ok(Spatial::default());
    }
    let cfg = vop_score::gps::SpatialConfig {
        k: a.gps_k,
        radius_factor: a.gps_radius_factor,
    };
    let mut fused = cands.clone();
    let stats = vop_score::gps::fuse_candidates(&mut fused, points, &cfg);
    tracing::info!(
        "positions: {} photos, {} without; candidates from overlap {}, space {}, both {}",
        stats.with_position,
        stats.without_position,
        stats.from_overlap,
        stats.from_space,
        stats.from_both
    );
    let per_image: Vec<serde_json::Value> = (0..cands.names.len())
        .map(|i| {
            let g = pos.geo[i];
            serde_json::json!({
                "name": cands.names[i],
                "enu": pos.local[i],
                "source": pos.source[i],
                "lat_deg": g.map(|g| g.lat_deg),
                "lon_deg": g.map(|g| g.lon_deg),
                "alt_m": g.map(|g| g.alt_m),
            })
        })
        .collect();
    let value = serde_json::json!({"config": cfg, "stats": stats, "positions": per_image});
    Ok(Spatial {
        fused: Some(fused),
        report: Some(value),
        neighbours: stats.neighbour_pairs,
        positions: Some(pos.local),
    })
}

fn write_database(
    db: &Path,
    names: &[String],
    paths: &[PathBuf],
    build: &BuildResult,
    v: &dyn Verifier,
) -> Result<()> {
    let mut imgs = Vec::with_capacity(names.len());
    for (n, p) in names.iter().zip(paths) {
        let feats = v.keypoints(imgs.len());
        let (w, h) = match &feats {
            Some(f) if f.width > 0 => (f.width, f.height),
            _ => image::image_dimensions(p).map_err(|e| input(format!("{}: {e}", p.display())))?,
        };
        // The verifier decoded every image already; reuse its EXIF reading.
        let focal = v.exif_focal_px(imgs.len());
        imgs.push(vop_export::colmap_db::DbImage {
            name: n.clone(),
            width: w,
            height: h,
            focal_px: focal,
        });
    }
    let s = vop_export::colmap_db::create_database(db, &imgs, &|i| v.keypoints(i), build)?;
    tracing::info!(
        images = s.images,
        geometries = s.geometries,
        "wrote {}",
        db.display()
    );
    Ok(())
}

#[cfg(feature = "rerun")]
fn log_rerun(
    a: &GraphArgs,
    names: &[String],
    paths: &[PathBuf],
    build: &BuildResult,
    positions: Option<&[Option<[f64; 3]>]>,
) -> Result<()> {
    use vop_export::rerun_log::{log_growth_at, Sink};
    let mut sinks = Vec::new();
    if let Some(p) = &a.rerun {
        sinks.push(Sink::File(p.clone()));
    }
    if a.rerun_spawn {
        sinks.push(Sink::Spawn);
    }
    if let Some(u) = &a.rerun_connect {
        sinks.push(Sink::Connect(u.clone()));
    }
    for s in sinks {
        log_growth_at(&s, names, build, &|i| thumbnail(&paths[i]), positions)?;
    }
    Ok(())
}

#[cfg(not(feature = "rerun"))]
fn log_rerun(
    a: &GraphArgs,
    _: &[String],
    _: &[PathBuf],
    _: &BuildResult,
    _: Option<&[Option<[f64; 3]>]>,
) -> Result<()> {
    if a.rerun.is_some() || a.rerun_spawn || a.rerun_connect.is_some() {
        return Err(input("this vop was built without the `rerun` feature"));
    }
    Ok(())
}

/// A 160-px JPEG thumbnail for the viewer.
#[cfg(feature = "rerun")]
fn thumbnail(p: &Path) -> Option<Vec<u8>> {
    let img =
        vop_score::image_io::load_image(p, vop_score::image_io::DEFAULT_MAX_ALLOC_BYTES).ok()?;
    let t = image::DynamicImage::ImageRgb8(img.rgb).thumbnail(160, 160);
    let mut buf = Vec::new();
    t.write_to(
        &mut std::io::Cursor::new(&mut buf),
        image::ImageFormat::Jpeg,
    )
    .ok()?;
    Some(buf)
}

fn summary(b: &BuildResult, written: usize, out: &Path) {
    let s = &b.stats;
    let (ps, pok, pf) = s.percentages();
    eprintln!(
        "vop: {} images, {} candidate edges; processed {} (skipped {:.0}%, successful {:.0}%, failed {:.0}%); \
         {} RANSACs ({} speculative wasted, {} densification) vs {} for verify-all",
        s.images, s.candidate_edges, s.processed, ps, pok, pf, s.ransac_runs, s.speculative_wasted, s.densify_ransacs, s.naive_ransacs
    );
    let singles = b.components.iter().filter(|c| c.len() == 1).count();
    eprintln!(
        "vop: {} components (largest {}, {} singletons); {} tree + {} extra + {} initial-pair edges; wrote {} pairs → {}",
        s.components,
        s.max_component,
        singles,
        b.tree_edges.len(),
        b.extra_edges.len(),
        b.init_edges.len(),
        written,
        out.display()
    );
    if b.inits.iter().any(|i| i.pair.is_some()) || s.init_missing > 0 {
        eprintln!(
            "vop: initial pairs: {} of {} scenes have one ({} added, {} RANSACs searched)",
            b.inits.iter().filter(|i| i.pair.is_some()).count(),
            b.inits.len(),
            s.init_added,
            s.init_ransacs
        );
    }
}

fn cmd_graph(c: &GraphCmd, g: &GlobalArgs) -> Result<()> {
    let cands = CandidateList::read(&c.candidates).map_err(input)?;
    if cands.names.len() < 2 {
        return Err(input(format!(
            "{}: fewer than two images",
            c.candidates.display()
        )));
    }
    run_graph(&cands, &c.images, &c.out, &c.graph, g, Vec::new(), None)
}

fn cmd_pairs(c: &PairsCmd, g: &GlobalArgs) -> Result<()> {
    // The bag-of-words index extracts the verifier's features: keep them for verification.
    let memo = Arc::new(FeatureMemo::new(true));
    let (index, skipped) = index_folder(&c.image_dir, &c.embed, g, None, None, memo.clone())?;
    if let Some(p) = &c.save_index {
        index.write(p)?;
    }
    let cands = run_retrieval(&index, &c.retrieve, g, None)?;
    if let Some(p) = &c.save_candidates {
        cands.write(p)?;
    }
    if !g.quiet && !skipped.is_empty() {
        eprintln!(
            "vop: {} files skipped, continuing with {} images",
            skipped.len(),
            index.len()
        );
    }
    let focal: std::collections::HashMap<&str, Option<f64>> = index
        .images()
        .iter()
        .map(|i| (i.name.as_str(), i.focal_px))
        .collect();
    let preloaded = Preloaded {
        memo: &memo,
        focal: &focal,
        config: vop_score::bow::BowEmbedder::feature_config(),
    };
    run_graph(
        &cands,
        &c.image_dir,
        &c.out,
        &c.graph,
        g,
        skipped,
        Some(preloaded),
    )
}

/// Features that an earlier stage of the same run extracted, with the settings they were
/// extracted with and each image's EXIF focal length.
struct Preloaded<'a> {
    memo: &'a FeatureMemo,
    focal: &'a std::collections::HashMap<&'a str, Option<f64>>,
    config: vop_score::features::FeatureConfig,
}
