//! Candidates → verified graph → exports: `vop graph`, and the graph stage of `vop pairs`. With
//! verifications made elsewhere (`vop graph --verified … --plan …`) the builder runs without a
//! verifier and lists the pairs its next round needs: the protocol a scheduler follows
//! (docs/scale.md).

use crate::error::{check_cancelled, usage, Result};
use crate::presets::{builder_config, graph_verify_config, verifier_kind, verifier_record};
use crate::recording::{record_growth, RunView};
use crate::requests::{GraphRequest, PositionsRequest};
use crate::run::Run;
use crate::settings::GraphSettings;
use crate::verification::{open_verifier, verification_store, FeatureSources, Preloaded, Ticking};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use vop_export::mapper::MapperStart;
use vop_export::report::Report;
use vop_features::colmap_db::DbSummary;
use vop_graph::builder::BuildResult;
use vop_graph::config::BuilderConfig;
use vop_graph::verify::{RecordedVerifier, Verifier, VerifierKind, VerifierRecord, VerifyConfig};
use vop_io::Skipped;
use vop_score::candidates::CandidateList;
use vop_score::gps::{GpsMode, SpatialPrior};
use vop_score::index::Index;

/// What a graph-building run did.
#[derive(Debug)]
pub enum GraphOutcome {
    /// Built and written.
    Built(Box<Built>),
    /// With `--verified`: the builder needs these many more pairs verified; they are in the plan.
    Planned {
        /// Pairs still to verify.
        pending: usize,
        /// Where they were listed.
        plan: PathBuf,
    },
}

/// A finished build and what was written from it.
#[derive(Debug)]
pub struct Built {
    /// The build (edges, components, counters).
    pub build: BuildResult,
    /// Pairs written to the pairs file.
    pub written: usize,
    /// The pairs file.
    pub out: PathBuf,
    /// The `--database` written, if any.
    pub database: Option<(PathBuf, DbSummary)>,
    /// Pairs whose verification failed (not "too few inliers": an error): one line each.
    pub could_not_verify: Vec<String>,
    /// The scenes COLMAP's default initial-pair rule cannot start, and how to start each.
    pub mapper_starts: Vec<MapperStart>,
    /// The report (written where `--report` says; here whether asked for or not).
    pub report: Report,
    /// Every photo with its scene label (`--scenes`' rows; `None`: an outlier), in index order.
    pub scenes: Vec<(String, Option<usize>)>,
}

/// What the index and retrieval stages of the same run hand to the graph stage.
#[derive(Default)]
pub(crate) struct Earlier<'a> {
    /// Files they passed over (for the report).
    pub skipped: Vec<Skipped>,
    /// Features they extracted.
    pub preloaded: Option<Preloaded>,
    /// The index (for the recording's heat maps).
    pub index: Option<&'a Index>,
    /// A verifier the caller built, and what the report says of it.
    pub given: Option<(Box<dyn Verifier>, vop_graph::verify::VerifierRecord)>,
}

/// Verifications made elsewhere.
pub(crate) enum External<'a> {
    /// `--verified` files, read now; the pairs still needed go to `plan`.
    Files {
        verified: &'a [PathBuf],
        plan: Option<&'a Path>,
    },
    /// A persistent planner's verifier, which hands each window it lacks to the planner
    /// and waits; `records` says, once the build is done, which verifier made them.
    Asked {
        verifier: Box<dyn Verifier>,
        records: Arc<Mutex<RecordedVerifier>>,
    },
}

/// `vop graph` with a verifier the caller built (features from another tool, hloc's local-feature
/// files say) in place of the one the settings choose; `record` is what the report says of it.
pub fn graph_with_verifier(
    req: &GraphRequest,
    verifier: Box<dyn Verifier>,
    record: vop_graph::verify::VerifierRecord,
    run: Run,
) -> Result<GraphOutcome> {
    let cands = read_candidates(req)?;
    graph_of(
        &cands,
        (&req.images, &req.out),
        &req.graph,
        (verifier, record),
        run,
    )
}

/// [`graph_with_verifier`] on candidates in memory (ranked by the caller: another tool's
/// retrieval, say) instead of a candidates file; `images` and `out` are the request's.
pub fn graph_of(
    cands: &CandidateList,
    (images, out): (&Path, &Path),
    settings: &GraphSettings,
    given: (Box<dyn Verifier>, vop_graph::verify::VerifierRecord),
    run: Run,
) -> Result<GraphOutcome> {
    if cands.names.len() < 2 {
        return Err(usage("the candidates hold fewer than two images"));
    }
    build_and_write(
        cands,
        images,
        out,
        settings,
        run,
        Earlier {
            given: Some(given),
            ..Earlier::default()
        },
        None,
    )
}

/// The request's candidates, refused below two images.
pub(crate) fn read_candidates(req: &GraphRequest) -> Result<CandidateList> {
    let cands = CandidateList::read(&req.candidates)?;
    if cands.names.len() < 2 {
        return Err(vop_score::ScoreError::Candidates {
            path: req.candidates.display().to_string(),
            line: 0,
            reason: "fewer than two images".into(),
        }
        .into());
    }
    Ok(cands)
}

/// `vop graph` without `--each-round` (which [`crate::graph`] hands to the planner): verifies the
/// candidates of `req.candidates` into a pose graph and writes its pairs (and the report,
/// geometry, database, recording asked for).
pub(crate) fn graph(req: &GraphRequest, run: Run) -> Result<GraphOutcome> {
    if req.plan.is_some() && req.verified.is_empty() {
        return Err(usage("--plan needs --verified"));
    }
    let cands = read_candidates(req)?;
    let index = match &req.index {
        Some(p) => Some(crate::index::open(p)?),
        None => None,
    };
    let earlier = Earlier {
        index: index.as_ref(),
        ..Earlier::default()
    };
    let external = (!req.verified.is_empty()).then(|| External::Files {
        verified: &req.verified,
        plan: req.plan.as_deref(),
    });
    build_and_write(
        &cands,
        &req.images,
        &req.out,
        &req.graph,
        run,
        earlier,
        external,
    )
}

/// The `--verified` arguments as files: a folder stands for its `*.jsonl` files, sorted.
pub(crate) fn verified_files(args: &[PathBuf]) -> Result<Vec<PathBuf>> {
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

/// Photo positions for this run (`--gps`, `--pose-prior`), when at least two photos have one.
fn spatial(
    cands: &CandidateList,
    images: &Path,
    a: &GraphSettings,
) -> Result<Option<SpatialPrior>> {
    if a.gps == GpsMode::Off {
        return Ok(None);
    }
    let pos = match &a.positions {
        Some(f) => vop_score::gps::read_positions(f, &cands.names)?,
        None => found_positions(&cands.names, images, a.pose_prior.as_deref())?,
    };
    let cfg = crate::presets::spatial_config(a)?;
    Ok(vop_score::gps::spatial_prior_from(cands, pos, &cfg))
}

/// The positions of `names` under `images`: EXIF GPS, or the pose-prior file where given.
fn found_positions(
    names: &[String],
    images: &Path,
    pose_prior: Option<&Path>,
) -> Result<vop_score::gps::Positions> {
    let prior = match pose_prior {
        Some(p) => Some(vop_score::gps::read_pose_prior_file(p)?),
        None => None,
    };
    Ok(vop_score::gps::positions(images, names, prior.as_ref()))
}

/// What `vop positions` wrote.
#[derive(Debug, Clone, Copy)]
pub struct PositionsOutcome {
    /// Photos in the candidates.
    pub photos: usize,
    /// Of which have a position.
    pub with_position: usize,
}

/// `vop positions`: the positions of the candidates' photos (EXIF GPS or `--pose-prior`), read
/// once into a file for `vop graph --positions`.
pub fn positions(req: &PositionsRequest) -> Result<PositionsOutcome> {
    let cands = CandidateList::read(&req.candidates)?;
    for n in &cands.names {
        vop_io::names::check_name(n)?;
    }
    let pos = found_positions(&cands.names, &req.images, req.pose_prior.as_deref())?;
    vop_score::gps::write_positions(&req.out, &cands.names, &pos)?;
    Ok(PositionsOutcome {
        photos: cands.names.len(),
        with_position: pos.local.iter().filter(|p| p.is_some()).count(),
    })
}

/// The graph stage: builds the graph of `cands` (photos under `images`) and writes every
/// output `a` asks for.
pub(crate) fn build_and_write(
    cands: &CandidateList,
    images: &Path,
    out: &Path,
    a: &GraphSettings,
    run: Run,
    earlier: Earlier,
    external: Option<External>,
) -> Result<GraphOutcome> {
    let Earlier {
        skipped,
        preloaded,
        index,
        given,
    } = earlier;
    crate::recording::check_available(a)?;
    let mut cfg = builder_config(a, run.seed)?;
    let vcfg = graph_verify_config(a)?;
    for n in &cands.names {
        vop_io::names::check_name(n)?;
    }
    let paths: Vec<PathBuf> = cands.names.iter().map(|n| images.join(n)).collect();
    let spatial = spatial(cands, images, a)?;
    let cands = spatial.as_ref().map_or(cands, |s| &s.fused);
    if let Some(s) = &spatial {
        cfg.bridge_exempt = Arc::new(s.neighbours.iter().copied().collect());
    }
    let plan = match &external {
        Some(External::Files { plan, .. }) => Some(*plan),
        _ => None,
    };
    let in_process = external.is_none();
    let sources = FeatureSources { preloaded, out };
    let chosen = choose_verifier(a, cands, &paths, vcfg, sources, external, given, run)?;
    let build = build_graph(cands, &chosen, &cfg, a, out, run)?;
    let record = chosen.final_record(&build)?;
    if let Some(plan) = plan {
        if let Some(planned) = write_plan(plan, cands, &build)? {
            return Ok(planned);
        }
    }
    let verifier = chosen.verifier.as_ref();
    let written = vop_export::pairs::export(out, cands, Some(&build), a.select, a.format)?;
    let (labels, scene_labels) = scene_labels(a, cands, &build)?;
    if let Some(p) = &a.save_geometry {
        vop_graph::geometry_file::write(p, &cands.names, &build)?;
    }
    let database = write_databases(a, cands, &paths, &build, verifier, in_process, run)?;
    // After the database writes: the start pairs' image ids are those of the database.
    let mapper_starts = starts(
        &cands.names,
        &build,
        &labels,
        a,
        database.as_ref(),
        verifier,
    )?;
    let mut report = Report::new(
        &cands.names,
        &build,
        &cfg,
        cands.settings.clone(),
        record,
        skipped,
    );
    report.spatial = spatial.as_ref().map(|s| s.report.clone());
    report.scene_labels = Some(scene_labels);
    report.mapper_starts.clone_from(&mapper_starts);
    if let Some(p) = &a.report {
        report.write(p)?;
    }
    record_growth(
        a,
        &RunView {
            cands,
            paths: &paths,
            build: &build,
            verifier,
            positions: spatial.as_ref().map(|s| s.positions.as_slice()),
            index,
        },
    )?;
    Ok(GraphOutcome::Built(Box::new(Built {
        could_not_verify: could_not_verify(cands, &build),
        report,
        scenes: cands.names.iter().cloned().zip(labels).collect(),
        build,
        written,
        out: out.to_path_buf(),
        database,
        mapper_starts,
    })))
}

/// The verifier a build uses and what the report says of it.
struct Chosen {
    verifier: Box<dyn Verifier>,
    record: VerifierRecord,
    /// A planner's records, when its windows are answered from outside.
    asked: Option<Arc<Mutex<RecordedVerifier>>>,
}

impl Chosen {
    /// The record the report gives: a planner's says which verifier made its records.
    fn final_record(&self, build: &BuildResult) -> Result<VerifierRecord> {
        let Some(records) = &self.asked else {
            return Ok(self.record);
        };
        if !build.pending.is_empty() {
            // The planner went away before the graph was complete.
            return Err(crate::error::PipelineError::Cancelled);
        }
        let records = records
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        Ok(records.settings().copied().unwrap_or(self.record))
    }
}

/// The verifier given by the caller, the one the settings open, recorded verifications, or a
/// planner's.
#[allow(clippy::too_many_arguments)] // the stage's inputs, each used once
fn choose_verifier(
    a: &GraphSettings,
    cands: &CandidateList,
    paths: &[PathBuf],
    vcfg: VerifyConfig,
    sources: FeatureSources,
    external: Option<External>,
    given: Option<(Box<dyn Verifier>, VerifierRecord)>,
    run: Run,
) -> Result<Chosen> {
    let chosen = |verifier, record| Chosen {
        verifier,
        record,
        asked: None,
    };
    Ok(match (external, given) {
        (None, Some((verifier, record))) => chosen(verifier, record),
        (None, None) => chosen(
            open_verifier(
                &a.verify,
                &cands.names,
                paths,
                vcfg,
                sources,
                false,
                run.progress,
            )?,
            verifier_record(&a.verify, &vcfg),
        ),
        (Some(_), _) if a.database.is_some() => {
            return Err(usage(
                "--database needs the features: write it from an in-process run, not --verified",
            ));
        }
        (Some(External::Files { verified, .. }), _) => {
            let r = RecordedVerifier::read(&verified_files(verified)?, &cands.names)?;
            r.check_seed(run.seed, &cands.names)?;
            let record = r
                .settings()
                .copied()
                .unwrap_or_else(|| verifier_record(&a.verify, &vcfg));
            chosen(Box::new(r), record)
        }
        (Some(External::Asked { verifier, records }), _) => Chosen {
            verifier,
            record: verifier_record(&a.verify, &vcfg),
            asked: Some(records),
        },
    })
}

/// The builder's run, with a progress bar (per pair, except for a planner, whose windows go to it
/// whole: ticking would split them into single pairs).
fn build_graph(
    cands: &CandidateList,
    chosen: &Chosen,
    cfg: &BuilderConfig,
    a: &GraphSettings,
    out: &Path,
    run: Run,
) -> Result<BuildResult> {
    check_cancelled(run.progress)?;
    run.progress.begin("ransac", cands.pairs.len());
    let store = verification_store(&a.verify, out);
    let verifier = chosen.verifier.as_ref();
    let build = if chosen.asked.is_some() {
        vop_graph::build_in(cands, verifier, cfg, store)
    } else {
        let ticking = Ticking {
            inner: verifier,
            progress: run.progress,
        };
        vop_graph::build_in(cands, &ticking, cfg, store)
    };
    run.progress.end();
    check_cancelled(run.progress)?;
    Ok(build)
}

/// With `--verified`: the pairs still to verify written to `plan`; the outcome when there are
/// some (the run stops there), `None` when the graph is complete.
fn write_plan(
    plan: Option<&Path>,
    cands: &CandidateList,
    build: &BuildResult,
) -> Result<Option<GraphOutcome>> {
    let todo = &build.pending;
    if let Some(plan) = plan {
        vop_score::pairs_file::write(
            plan,
            &cands.names,
            todo,
            vop_score::pairs_file::PairFormat::Colmap,
        )?;
    }
    if todo.is_empty() {
        return Ok(None);
    }
    let Some(plan) = plan else {
        return Err(usage(format!(
            "{} pairs still need verifying: give --plan FILE to have them listed",
            todo.len()
        )));
    };
    Ok(Some(GraphOutcome::Planned {
        pending: todo.len(),
        plan: plan.to_path_buf(),
    }))
}

/// "nameA nameB: why" of every pair whose verification failed.
fn could_not_verify(cands: &CandidateList, build: &BuildResult) -> Vec<String> {
    build
        .verifications
        .heads()
        .filter_map(|((x, y), r)| {
            r.as_ref()
                .as_ref()
                .err()
                .map(|e| format!("{} {}: {e}", cands.names[x], cands.names[y]))
        })
        .collect()
}

/// Every photo's scene label (written as CSV with `--scenes`) and the report's summary of them.
fn scene_labels(
    a: &GraphSettings,
    cands: &CandidateList,
    build: &BuildResult,
) -> Result<(Vec<Option<usize>>, vop_export::report::SceneLabels)> {
    let min_size = a
        .scene_min_size
        .unwrap_or(vop_export::scenes::DEFAULT_MIN_SIZE);
    let labels = vop_export::scenes::labels(cands.names.len(), &build.components, min_size);
    if let Some(p) = &a.scenes {
        vop_export::scenes::write_csv(p, &cands.names, &labels)?;
    }
    let mut outliers: Vec<String> = labels
        .iter()
        .zip(&cands.names)
        .filter(|(l, _)| l.is_none())
        .map(|(_, n)| n.clone())
        .collect();
    outliers.sort();
    let summary = vop_export::report::SceneLabels {
        min_size,
        scenes: labels.iter().flatten().max().map_or(0, |k| k + 1),
        outliers,
    };
    Ok((labels, summary))
}

/// `--database` written, and with COLMAP's verifier in process the verified edges added to
/// `--colmap-db`; the written database's summary.
fn write_databases(
    a: &GraphSettings,
    cands: &CandidateList,
    paths: &[PathBuf],
    build: &BuildResult,
    verifier: &dyn Verifier,
    in_process: bool,
    run: Run,
) -> Result<Option<(PathBuf, DbSummary)>> {
    let mut database = None;
    if let Some(db) = &a.database {
        let s = vop_export::colmap_db::write_run(
            db,
            &cands.names,
            paths,
            build,
            verifier,
            run.seed,
            run.progress,
        )?;
        database = Some((db.clone(), s));
    }
    if let (VerifierKind::Colmap, Some(db), true) =
        (verifier_kind(&a.verify), &a.verify.colmap_db, in_process)
    {
        vop_export::colmap_db::add_verified(
            db,
            &cands.names,
            build,
            verifier,
            run.seed,
            run.progress,
        )?;
    }
    Ok(database)
}

/// The start of every scene COLMAP's default initial-pair rule cannot start, with the image ids
/// of the database the run wrote (`--database`) or added to (`--colmap-db`), when there is one.
fn starts(
    names: &[String],
    build: &BuildResult,
    labels: &[Option<usize>],
    a: &GraphSettings,
    written: Option<&(PathBuf, DbSummary)>,
    verifier: &dyn Verifier,
) -> Result<Vec<MapperStart>> {
    let db = written
        .map(|(p, _)| p.as_path())
        .or(a.verify.colmap_db.as_deref());
    let mut starts = vop_export::mapper::mapper_starts(names, build, labels);
    let at: std::collections::HashMap<&str, usize> = names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), i))
        .collect();
    vop_export::mapper::with_known_focal(&mut starts, &|n| {
        at.get(n)
            .is_some_and(|&i| verifier.exif_focal_px(i).is_some())
    });
    if let (Some(db), false) = (db, starts.is_empty()) {
        let wanted: Vec<String> = starts.iter().flat_map(|s| s.images.clone()).collect();
        let refs: Vec<&str> = wanted.iter().map(String::as_str).collect();
        let got = vop_features::colmap_db::image_ids_of(db, &refs)?;
        let ids: std::collections::HashMap<&str, i64> = refs
            .into_iter()
            .zip(got)
            .filter_map(|(n, id)| Some((n, id?)))
            .collect();
        vop_export::mapper::with_image_ids(&mut starts, &|n| ids.get(n).copied());
    }
    Ok(starts)
}
