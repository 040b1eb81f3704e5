//! The sub-commands: flags → library settings, library calls, progress and printing. Every rule
//! (defaults, validation, resume, hand-over of features) lives in the library that owns it.

use crate::cli::{
    Cli, Command, EmbedArgs, EmbedderKind, FeaturesCmd, GlobalArgs, GraphArgs, GraphCmd, IndexCmd,
    PairsCmd, RetrieveArgs, RetrieveCmd, VerifierArgs, VerifyCmd,
};
use crate::exit::UsageError;
use crate::progress::{bar, Bars};
use anyhow::Result;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use vop_export::report::Report;
use vop_features::cache::FeatureCache;
use vop_features::FeatureMemo;
use vop_graph::builder::{BuildResult, BuilderConfig};
use vop_graph::verified_file::Recorded;
use vop_graph::verify::{
    pair_seed, BuiltinVerifier, ColmapVerifier, RecordedVerifier, ReplayVerifier, Verification,
    Verifier, VerifierKind, VerifyConfig,
};
use vop_io::Skipped;
use vop_score::candidates::CandidateList;
use vop_score::gps::{GpsMode, SpatialConfig, SpatialPrior};
use vop_score::index::Index;
use vop_score::indexer::{EmbedderChoice, IndexOptions};
use vop_score::retrieve::{retrieve, RetrieveOptions, Tfidf};

/// Dispatches the parsed command line.
pub fn run(cli: &Cli) -> Result<()> {
    let g = &cli.global;
    match &cli.command {
        Command::Index(c) => cmd_index(c, g),
        Command::Retrieve(c) => cmd_retrieve(c, g),
        Command::Graph(c) => cmd_graph(c, g),
        Command::Pairs(c) => cmd_pairs(c, g),
        Command::Verify(c) => cmd_verify(c, g),
        Command::Features(c) => cmd_features(c, g),
        Command::Vocab(c) => {
            let opts = IndexOptions {
                seed: g.seed,
                bow_features: c.bow_features,
                ..Default::default()
            };
            let v = vop_score::indexer::learn_vocabulary(&c.image_dir, &opts, &Bars::new(g.quiet))?;
            v.write(&c.out)?;
            if !g.quiet {
                eprintln!("vop: vocabulary of {} words → {}", v.len(), c.out.display());
            }
            Ok(())
        }
        Command::Merge(c) if is_candidates(&c.shards[0]) => {
            let lists = c
                .shards
                .iter()
                .map(|p| CandidateList::read(p))
                .collect::<std::result::Result<Vec<_>, _>>()?;
            let merged = CandidateList::merge(&lists)?;
            merged.write(&c.out)?;
            if !g.quiet {
                eprintln!(
                    "vop: {} candidates files, {} pairs → {}",
                    lists.len(),
                    merged.pairs.len(),
                    c.out.display()
                );
            }
            Ok(())
        }
        Command::Merge(c) => {
            let shards = c
                .shards
                .iter()
                .map(|p| Index::open(p))
                .collect::<std::result::Result<Vec<_>, _>>()?;
            let index = vop_score::indexer::merge(&shards)?;
            index.write(&c.out)?;
            if !g.quiet {
                eprintln!(
                    "vop: {} shards, {} images → {}",
                    shards.len(),
                    index.len(),
                    c.out.display()
                );
            }
            Ok(())
        }
    }
}

fn index_options(a: &EmbedArgs, g: &GlobalArgs) -> Result<IndexOptions> {
    let embedder = match (a.embedder, &a.embeddings) {
        (EmbedderKind::Bow, Some(file)) => EmbedderChoice::Imported { file: file.clone() },
        (_, Some(_)) => {
            return Err(
                UsageError::new("--embeddings replaces the embedder; drop --embedder").into(),
            )
        }
        (kind, None) => match kind {
            EmbedderKind::Bow => EmbedderChoice::Bow,
            EmbedderKind::Grad => EmbedderChoice::Grad,
            EmbedderKind::Histogram => EmbedderChoice::Histogram,
            EmbedderKind::Onnx => EmbedderChoice::Onnx {
                model: a
                    .model
                    .clone()
                    .ok_or_else(|| UsageError::new("--embedder onnx needs --model MODEL.onnx"))?,
                ort_lib: a.ort_lib.clone(),
                batch_size: a.batch_size,
            },
        },
    };
    Ok(IndexOptions {
        embedder,
        reject_case_duplicates: a.reject_case_duplicates,
        seed: g.seed,
        bow_features: a.bow_features,
        ..Default::default()
    })
}

fn cmd_index(c: &IndexCmd, g: &GlobalArgs) -> Result<()> {
    let opts = IndexOptions {
        checkpoint_every: c.checkpoint_every,
        map_weights: c.map_weights.then_some(c.map_sample),
        shard: c.shard,
        vocabulary: match &c.vocab {
            Some(p) => Some(vop_score::bow::Vocabulary::read(p)?),
            None => None,
        },
        ..index_options(&c.embed, g)?
    };
    let bars = Bars::new(g.quiet);
    let run = vop_score::indexer::index_to_file(&c.image_dir, &c.out, c.append, &opts, &bars)?;
    if !g.quiet {
        eprintln!(
            "vop: indexed {} images ({} new, {} skipped) with {} → {}",
            run.index.len(),
            run.index.len() - run.kept,
            run.skipped.len(),
            run.index.embedder(),
            c.out.display()
        );
    }
    Ok(())
}

fn retrieve_options(a: &RetrieveArgs, seed: u64) -> RetrieveOptions {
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
    }
}

fn run_retrieval(
    index: &Index,
    a: &RetrieveArgs,
    g: &GlobalArgs,
    queries: Option<&[usize]>,
) -> Result<CandidateList> {
    let cfg = retrieve_options(a, g.seed).resolve(index)?;
    let n = queries.map_or(index.len(), <[usize]>::len);
    let pb = bar(n, "retrieve", g.quiet);
    let r = retrieve(index, &cfg, queries, &|| pb.inc(1))?;
    pb.finish_and_clear();
    tracing::info!(epsilon = r.epsilon, "retrieval done");
    Ok(r.candidates)
}

fn cmd_retrieve(c: &RetrieveCmd, g: &GlobalArgs) -> Result<()> {
    let index = Index::open(&c.index)?;
    let queries = match (&c.new_only, c.queries) {
        (Some(old), _) => Some(index.new_since(&Index::open(old)?)?),
        (None, Some((i, n))) => Some(vop_score::indexer::shard_range(index.len(), i, n).collect()),
        (None, None) => None,
    };
    let mut cands = run_retrieval(&index, &c.retrieve, g, queries.as_deref())?;
    if c.dedup {
        cands.dedup_unordered();
    }
    cands.write(&c.out)?;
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

/// Whether `p` is a candidates file (text starting with its header) rather than an index.
fn is_candidates(p: &Path) -> bool {
    use std::io::Read;
    let mut head = [0u8; 16];
    std::fs::File::open(p)
        .and_then(|mut f| f.read_exact(&mut head))
        .is_ok_and(|()| head.starts_with(b"# vop-candidates"))
}

/// Outside verification for `vop graph --verified … --plan …`.
struct External<'a> {
    verified: &'a [PathBuf],
    plan: Option<&'a Path>,
}

/// The `--verified` arguments as files: a folder stands for its `*.jsonl` files, sorted.
fn verified_files(args: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for p in args {
        if p.is_dir() {
            let mut inside: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|e| vop_io::IoError::read(p, e))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "jsonl") && f.is_file())
                .collect();
            inside.sort();
            files.extend(inside);
        } else {
            files.push(p.clone());
        }
    }
    Ok(files)
}

/// The builder settings: the library's recommended (or paper) preset with the flags given on top.
fn builder_config(a: &GraphArgs, seed: u64) -> Result<BuilderConfig> {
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
        cfg = vop_export::colmap_db::MAPPER_PRESET.builder(cfg);
    }
    let set = |slot: &mut usize, v: Option<usize>| *slot = v.unwrap_or(*slot);
    set(&mut cfg.min_inliers, a.min_inliers);
    set(&mut cfg.extra, a.extra);
    set(&mut cfg.densify_min_inliers, a.densify_min_inliers);
    set(&mut cfg.weak_extra, a.weak_extra);
    set(&mut cfg.weak_inliers, a.weak_inliers);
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

/// Whether the run writes geometries for COLMAP's mapper (`--database`, or `--colmap-db` with
/// COLMAP's verifier): then [`vop_export::colmap_db::MAPPER_PRESET`] fills the flags not given.
fn feeds_mapper(a: &GraphArgs) -> bool {
    a.database.is_some()
        || (a.verify.colmap_db.is_some() && verifier_kind(&a.verify) == VerifierKind::Colmap)
}

/// The mapper preset of `--database`.
fn mapper_preset(a: &GraphArgs) -> Option<vop_export::colmap_db::MapperPreset> {
    a.database.as_ref().map(|_| {
        let p = vop_export::colmap_db::MAPPER_PRESET;
        vop_export::colmap_db::MapperPreset {
            max_keypoints: a.database_keypoints.unwrap_or(p.max_keypoints),
            ..p
        }
    })
}

/// The verifier settings: the library's defaults and the flags given on top. With a `database`
/// preset (`--database`), the built-in verifier extracts its `max_keypoints` per image but
/// decides on the usual `--max-keypoints` strongest of them, so each decision is that of a run
/// without `--database`, and the rest (and the re-matching) give the database its dense matches.
fn verify_config(
    a: &VerifierArgs,
    database: Option<&vop_export::colmap_db::MapperPreset>,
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

/// Photo positions for this run (`--gps`, `--pose-prior`), when at least two photos have one.
fn spatial(cands: &CandidateList, images: &Path, a: &GraphArgs) -> Result<Option<SpatialPrior>> {
    if a.gps == GpsMode::Off {
        return Ok(None);
    }
    let prior = match &a.pose_prior {
        Some(p) => Some(vop_score::gps::read_pose_prior_file(p)?),
        None => None,
    };
    let d = SpatialConfig::default();
    let cfg = SpatialConfig {
        k: a.gps_k.unwrap_or(d.k),
        radius_factor: a.gps_radius_factor.unwrap_or(d.radius_factor),
    };
    cfg.validate()?;
    Ok(vop_score::gps::spatial_prior(
        cands,
        images,
        prior.as_ref(),
        &cfg,
    ))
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
    fn keypoints(&self, i: usize) -> Option<Arc<vop_features::Features>> {
        self.inner.keypoints(i)
    }
    fn exif_focal_px(&self, i: usize) -> Option<f64> {
        self.inner.exif_focal_px(i)
    }
}

/// What the index and retrieval stages of the same run hand to the graph stage.
#[derive(Default)]
struct Earlier<'a> {
    /// Files they passed over (for the report).
    skipped: Vec<Skipped>,
    /// Features they extracted.
    preloaded: Option<Preloaded<'a>>,
    /// The index (for the recording's heat maps).
    index: Option<&'a Index>,
}

/// Features an earlier stage of the same run extracted (the memo hands out only those made with
/// the verifier's settings), with each image's EXIF focal length.
struct Preloaded<'a> {
    memo: &'a FeatureMemo,
    focal: HashMap<&'a str, Option<f64>>,
}

/// `--verifier`, or `colmap` when a COLMAP database is given, else `builtin`.
fn verifier_kind(a: &VerifierArgs) -> VerifierKind {
    a.verifier.unwrap_or(if a.colmap_db.is_some() {
        VerifierKind::Colmap
    } else {
        VerifierKind::Builtin
    })
}

/// The verifier and its settings, as the report and verified-pairs files record them.
fn verifier_settings(a: &VerifierArgs, vcfg: &VerifyConfig) -> serde_json::Value {
    serde_json::json!({"kind": verifier_kind(a), "config": vcfg})
}

/// Opens the verifier; the built-in one extracts every image's features now unless `lazy`.
fn open_verifier(
    a: &VerifierArgs,
    g: &GlobalArgs,
    names: &[String],
    paths: &[PathBuf],
    vcfg: VerifyConfig,
    preloaded: Option<Preloaded>,
    lazy: bool,
) -> Result<Box<dyn Verifier>> {
    Ok(match verifier_kind(a) {
        VerifierKind::Builtin => {
            let mut v = BuiltinVerifier::open(paths.to_vec(), a.focal, vcfg)?;
            if let Some(dir) = &a.feature_cache {
                v = v.with_disk_cache(FeatureCache::new(dir, &vcfg.features)?);
            }
            if let Some(p) = preloaded {
                let handed = v.preload_memo(names, p.memo, &|n| p.focal.get(n).copied());
                tracing::info!("features: {handed} images handed over from the index stage");
            }
            if !lazy {
                let pb = bar(paths.len(), "features", g.quiet);
                v.warm_up(&|| pb.inc(1));
                pb.finish_and_clear();
            }
            if a.feature_cache.is_some() {
                tracing::info!(
                    "features: {} of {} from the disk cache",
                    v.disk_hits(),
                    paths.len()
                );
            }
            Box::new(v)
        }
        VerifierKind::Colmap => {
            let db = a
                .colmap_db
                .as_ref()
                .ok_or_else(|| UsageError::new("--verifier colmap needs --colmap-db DATABASE"))?;
            Box::new(ColmapVerifier::open(db, names, vcfg)?)
        }
        VerifierKind::Replay => {
            let f = a
                .replay
                .as_ref()
                .ok_or_else(|| UsageError::new("--verifier replay needs --replay FILE"))?;
            Box::new(ReplayVerifier::read(f, names)?)
        }
    })
}

fn run_graph(
    cands: &CandidateList,
    images: &Path,
    out: &Path,
    a: &GraphArgs,
    g: &GlobalArgs,
    earlier: Earlier,
    external: Option<&External>,
) -> Result<()> {
    let Earlier {
        skipped,
        preloaded,
        index,
    } = earlier;
    let mut cfg = builder_config(a, g.seed)?;
    let mut vcfg = verify_config(&a.verify, mapper_preset(a).as_ref())?;
    // Every database written for the mapper (`--database`, `--colmap-db` with COLMAP's
    // verifier) gets the preset's re-matching unless `--no-rematch`.
    vcfg.export_ratio = if feeds_mapper(a) && !a.no_rematch {
        vop_export::colmap_db::MAPPER_PRESET.export_ratio
    } else {
        None
    };
    for n in &cands.names {
        vop_io::names::check_name(n)?;
    }
    let paths: Vec<PathBuf> = cands.names.iter().map(|n| images.join(n)).collect();
    let spatial = spatial(cands, images, a)?;
    let cands = spatial.as_ref().map_or(cands, |s| &s.fused);
    if let Some(s) = &spatial {
        cfg.bridge_exempt = Arc::new(s.neighbours.iter().copied().collect());
    }
    let (verifier, settings): (Box<dyn Verifier>, _) = match external {
        None => (
            open_verifier(&a.verify, g, &cands.names, &paths, vcfg, preloaded, false)?,
            verifier_settings(&a.verify, &vcfg),
        ),
        Some(x) => {
            if a.database.is_some() {
                return Err(UsageError::new(
                    "--database needs the features: write it from an in-process run, not --verified",
                )
                .into());
            }
            let r = RecordedVerifier::read(&verified_files(x.verified)?, &cands.names)?;
            r.check_seed(g.seed, &cands.names)?;
            let settings = r
                .settings()
                .cloned()
                .unwrap_or_else(|| verifier_settings(&a.verify, &vcfg));
            (Box::new(r), settings)
        }
    };
    let ticking = Ticking {
        inner: verifier.as_ref(),
        pb: bar(cands.pairs.len(), "ransac", g.quiet),
    };
    let build = vop_graph::build(cands, &ticking, &cfg);
    ticking.pb.finish_and_clear();
    if let Some(x) = external {
        let todo = &build.pending;
        if let Some(plan) = x.plan {
            vop_score::pairs_file::write(
                plan,
                &cands.names,
                todo,
                vop_score::pairs_file::PairFormat::Colmap,
            )?;
        }
        if !todo.is_empty() {
            if x.plan.is_none() {
                return Err(UsageError::new(format!(
                    "{} pairs still need verifying: give --plan FILE to have them listed",
                    todo.len()
                ))
                .into());
            }
            if !g.quiet {
                eprintln!(
                    "vop: {} pairs to verify before the graph is complete → {}",
                    todo.len(),
                    x.plan.map_or(String::new(), |p| p.display().to_string())
                );
            }
            return Ok(());
        }
    }
    for ((x, y), r) in &build.verifications {
        if let Err(e) = r {
            eprintln!(
                "vop: could not verify {} {}: {e}",
                cands.names[*x], cands.names[*y]
            );
        }
    }
    let written = vop_export::pairs::export(out, cands, Some(&build), a.select, a.format)?;
    if let Some(p) = &a.report {
        let mut report = Report::new(
            &cands.names,
            &build,
            &cfg,
            cands.settings.clone(),
            settings,
            skipped,
        );
        report.spatial = spatial.as_ref().map(|s| s.report.clone());
        report.write(p)?;
    }
    if let Some(p) = &a.save_geometry {
        vop_graph::geometry_file::write(p, &cands.names, &build)?;
    }
    if let Some(db) = &a.database {
        let s = vop_export::colmap_db::write_run(
            db,
            &cands.names,
            &paths,
            &build,
            verifier.as_ref(),
            g.seed,
            &Bars::new(g.quiet),
        )?;
        if !g.quiet {
            eprintln!(
                "vop: database {}: {} images, {} two-view geometries, {} inlier matches",
                db.display(),
                s.images,
                s.geometries,
                s.matches
            );
        }
    }
    if let (VerifierKind::Colmap, Some(db), None) =
        (verifier_kind(&a.verify), &a.verify.colmap_db, external)
    {
        vop_export::colmap_db::add_verified(
            db,
            &cands.names,
            &build,
            verifier.as_ref(),
            g.seed,
            &Bars::new(g.quiet),
        )?;
    }
    let positions = spatial.as_ref().map(|s| s.positions.as_slice());
    let view = RunView {
        cands,
        paths: &paths,
        build: &build,
        verifier: verifier.as_ref(),
        positions,
        index,
    };
    log_rerun(a, &view)?;
    if !g.quiet {
        summary(&build, written, out);
    }
    Ok(())
}

/// What a run hands to its rerun recording.
#[cfg_attr(not(feature = "rerun"), allow(dead_code))] // read only by the recording
struct RunView<'a> {
    cands: &'a CandidateList,
    paths: &'a [PathBuf],
    build: &'a BuildResult,
    verifier: &'a dyn Verifier,
    positions: Option<&'a [Option<[f64; 3]>]>,
    index: Option<&'a Index>,
}

#[cfg(feature = "rerun")]
fn log_rerun(a: &GraphArgs, v: &RunView) -> Result<()> {
    use vop_export::rerun_log::{record, RecordingInputs, Sink};
    use vop_export::viewer::thumbnail;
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
    if sinks.is_empty() {
        return Ok(());
    }
    let layout = v.index.map_or(vop_score::preprocess::Layout::Paper, |i| {
        i.embedder().layout
    });
    // The heat maps need the embeddings and the run's threshold and voting mode.
    let tau = v
        .cands
        .settings
        .get("epsilon")
        .and_then(serde_json::Value::as_f64);
    let mode: vop_score::vote::VoteMode = v
        .cands
        .settings
        .get("mode")
        .and_then(|m| serde_json::from_value(m.clone()).ok())
        .unwrap_or_default();
    let votes = |q: usize, d: usize| {
        let (index, tau) = (v.index?, tau?);
        Some(vop_score::retrieve::patch_votes(
            index, q, d, tau as f32, mode,
        ))
    };
    let inputs = RecordingInputs {
        names: &v.cands.names,
        build: v.build,
        candidates: v.cands,
        thumbnail: &|i| thumbnail(&v.paths[i], layout),
        keypoints: &|i| v.verifier.keypoints(i),
        patch_votes: &votes,
        positions: v.positions,
        level: a.rerun_level,
        stop_at: a.rerun_stop_at,
    };
    for s in sinks {
        record(&s, &inputs)?;
    }
    Ok(())
}

#[cfg(not(feature = "rerun"))]
fn log_rerun(a: &GraphArgs, _: &RunView) -> Result<()> {
    if a.rerun.is_some() || a.rerun_spawn || a.rerun_connect.is_some() {
        return Err(UsageError::new("this vop was built without the `rerun` feature").into());
    }
    Ok(())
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
    let cands = CandidateList::read(&c.candidates)?;
    if cands.names.len() < 2 {
        return Err(vop_score::ScoreError::Candidates {
            path: c.candidates.display().to_string(),
            line: 0,
            reason: "fewer than two images".into(),
        }
        .into());
    }
    let index = match &c.index {
        Some(p) => Some(Index::open(p)?),
        None => None,
    };
    let earlier = Earlier {
        index: index.as_ref(),
        ..Earlier::default()
    };
    let external = (!c.verified.is_empty()).then(|| External {
        verified: &c.verified,
        plan: c.plan.as_deref(),
    });
    run_graph(
        &cands,
        &c.images,
        &c.out,
        &c.graph,
        g,
        earlier,
        external.as_ref(),
    )
}

fn cmd_verify(c: &VerifyCmd, g: &GlobalArgs) -> Result<()> {
    let cands = CandidateList::read(&c.candidates)?;
    for n in &cands.names {
        vop_io::names::check_name(n)?;
    }
    let (names, pairs) = vop_score::pairs_file::read(&c.pairs)?;
    let pos = vop_io::names::positions(&cands.names);
    let mut todo: Vec<(usize, usize)> = Vec::with_capacity(pairs.len());
    for (a, b) in pairs {
        let at = |i: usize| {
            pos.get(names[i].as_str()).copied().ok_or_else(|| {
                UsageError::new(format!(
                    "{}: image {} is not in {}",
                    c.pairs.display(),
                    names[i],
                    c.candidates.display()
                ))
            })
        };
        let (a, b) = (at(a)?, at(b)?);
        todo.push((a.min(b), a.max(b)));
    }
    if let Some((i, n)) = c.shard {
        todo = todo[vop_score::indexer::shard_range(todo.len(), i, n)].to_vec();
    }
    let vcfg = verify_config(&c.verify, None)?;
    let paths: Vec<PathBuf> = cands.names.iter().map(|n| c.images.join(n)).collect();
    let verifier = open_verifier(&c.verify, g, &cands.names, &paths, vcfg, None, true)?;
    let pb = bar(todo.len(), "verify", g.quiet);
    let results: Vec<((usize, usize), Recorded)> = {
        use rayon::prelude::*;
        todo.par_iter()
            .map(|&(a, b)| {
                let seed = pair_seed(g.seed, a, b);
                let result = verifier
                    .verify(a, b, seed)
                    .map_err(|e| vop_graph::VerifyFailure::from(&e));
                pb.inc(1);
                ((a, b), Recorded { seed, result })
            })
            .collect()
    };
    pb.finish_and_clear();
    let settings = verifier_settings(&c.verify, &vcfg);
    vop_graph::verified_file::write(&c.out, &cands.names, &settings, &results)?;
    if !g.quiet {
        let failed = results.iter().filter(|r| r.1.result.is_err()).count();
        eprintln!(
            "vop: verified {} pairs ({failed} could not be verified) → {}",
            results.len(),
            c.out.display()
        );
    }
    Ok(())
}

fn cmd_features(c: &FeaturesCmd, g: &GlobalArgs) -> Result<()> {
    let Some(cache_dir) = &c.verify.feature_cache else {
        return Err(UsageError::new("vop features needs --feature-cache DIR").into());
    };
    if verifier_kind(&c.verify) != VerifierKind::Builtin {
        return Err(
            UsageError::new("vop features extracts the built-in verifier's features").into(),
        );
    }
    let found = vop_io::image_io::discover_images(
        &c.image_dir,
        vop_io::image_io::DiscoverOptions::default(),
    )?;
    let mut images = found.images;
    if let Some((i, n)) = c.shard {
        images = images
            .drain(vop_score::indexer::shard_range(images.len(), i, n))
            .collect();
    }
    let names: Vec<String> = images.iter().map(|e| e.name.clone()).collect();
    let paths: Vec<PathBuf> = images.into_iter().map(|e| e.path).collect();
    let vcfg = verify_config(&c.verify, None)?;
    let v = BuiltinVerifier::open(paths.clone(), c.verify.focal, vcfg)?
        .with_disk_cache(FeatureCache::new(cache_dir, &vcfg.features)?);
    let pb = bar(paths.len(), "features", g.quiet);
    v.warm_up(&|| pb.inc(1));
    pb.finish_and_clear();
    let failed: Vec<String> = (0..names.len())
        .filter_map(|i| v.features(i).err().map(|e| format!("{}: {e}", names[i])))
        .collect();
    for f in &failed {
        eprintln!("vop: skipped {f}");
    }
    if !g.quiet {
        eprintln!(
            "vop: features of {} images ({} from the cache before, {} skipped)",
            names.len(),
            v.disk_hits(),
            failed.len()
        );
    }
    Ok(())
}

fn cmd_pairs(c: &PairsCmd, g: &GlobalArgs) -> Result<()> {
    // The bag-of-words index extracts the built-in verifier's features in the same pass as its
    // own and hands them over.
    let memo = Arc::new(match verifier_kind(&c.graph.verify) {
        VerifierKind::Builtin => FeatureMemo::handing_over(
            verify_config(&c.graph.verify, mapper_preset(&c.graph).as_ref())?.features,
        ),
        _ => FeatureMemo::new(),
    });
    let bars = Bars::new(g.quiet);
    let mut opts = index_options(&c.embed, g)?;
    // COLMAP's features as the input: the embedder reads them too (nothing is extracted).
    if let (Some(db), EmbedderChoice::Bow) = (&c.graph.verify.colmap_db, &opts.embedder) {
        opts.embedder = EmbedderChoice::BowFromColmap { db: db.clone() };
    }
    let run =
        vop_score::indexer::index_folder(&c.image_dir, &opts, None, None, memo.clone(), &bars)?;
    let index = run.index;
    if let Some(p) = &c.save_index {
        index.write(p)?;
    }
    let cands = run_retrieval(&index, &c.retrieve, g, None)?;
    if let Some(p) = &c.save_candidates {
        cands.write(p)?;
    }
    if !g.quiet && !run.skipped.is_empty() {
        eprintln!(
            "vop: {} files skipped, continuing with {} images",
            run.skipped.len(),
            index.len()
        );
    }
    let preloaded = Preloaded {
        memo: &memo,
        focal: index
            .images()
            .iter()
            .map(|i| (i.name.as_str(), i.focal_px))
            .collect(),
    };
    run_graph(
        &cands,
        &c.image_dir,
        &c.out,
        &c.graph,
        g,
        Earlier {
            skipped: run.skipped,
            preloaded: Some(preloaded),
            index: Some(&index),
        },
        None,
    )
}
