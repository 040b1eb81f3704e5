//! `vop pairs`: images → embeddings → candidates → verified graph → pairs file, in one process,
//! each photo's features extracted once for both the embedder and the verifier.

use crate::error::{check_cancelled, Result};
use crate::graph::{build_and_write, Earlier, GraphOutcome};
use crate::presets::{database_preset, index_options, verifier_kind, verify_config};
use crate::requests::PairsRequest;
use crate::run::Run;
use crate::verification::{spill_for, Preloaded};
use std::sync::Arc;
use vop_features::FeatureMemo;
use vop_graph::verify::VerifierKind;
use vop_score::indexer::{EmbedderChoice, OnDisk};

/// What `vop pairs` did.
#[derive(Debug)]
pub struct PairsOutcome {
    /// Images indexed.
    pub images: usize,
    /// Files the index stage passed over.
    pub skipped: usize,
    /// The graph stage.
    pub graph: GraphOutcome,
}

/// The index's default memory, in MiB (`--index-memory`): about 3 300 photos of the bag of words.
pub const DEFAULT_INDEX_MEMORY_MIB: u64 = 512;

/// Where an index past `--index-memory` is built, and the temporary folder that holds it when
/// the user keeps none (`None` with `--save-index`).
fn index_file(req: &PairsRequest) -> Result<(OnDisk, Option<tempfile::TempDir>)> {
    let mib = req.index_memory.unwrap_or(DEFAULT_INDEX_MEMORY_MIB);
    let above = mib.saturating_mul(1 << 20); // the index's own u64 bound, not bytes_of's usize
    if let Some(p) = &req.save_index {
        return Ok((
            OnDisk {
                path: p.clone(),
                above,
            },
            None,
        ));
    }
    let parent = crate::presets::spill_parent(&req.graph.verify, &req.out);
    // Made now, empty, so that an unwritable folder fails before any photo is embedded.
    let dir = tempfile::Builder::new()
        .prefix(".vop-index-")
        .tempdir_in(&parent)
        .map_err(|e| vop_io::IoError::write(&parent, e))?;
    Ok((
        OnDisk {
            path: dir.path().join("index.vopi"),
            above,
        },
        Some(dir),
    ))
}

/// `vop pairs`: the whole pipeline on `req.image_dir`.
pub fn pairs(req: &PairsRequest, run: Run) -> Result<PairsOutcome> {
    crate::recording::check_available(&req.graph)?;
    // The bag-of-words index extracts the built-in verifier's features in the same pass as its
    // own and hands them over, within the run's feature budget (`--feature-memory`; the rest
    // waits on disk).
    let spill = spill_for(&req.graph.verify, &req.out);
    let memo = Arc::new(match verifier_kind(&req.graph.verify) {
        VerifierKind::Builtin => FeatureMemo::handing_over(
            verify_config(&req.graph.verify, database_preset(&req.graph).as_ref())?.features,
        )
        .with_spill(spill.clone()),
        _ => FeatureMemo::new(),
    });
    let mut opts = index_options(&req.embed, run.seed)?;
    // COLMAP's features as the input: the embedder reads them too (nothing is extracted).
    if let (Some(db), EmbedderChoice::Bow) = (&req.graph.verify.colmap_db, &opts.embedder) {
        opts.embedder = EmbedderChoice::BowFromColmap { db: db.clone() };
    }
    // An index past --index-memory is written as it is embedded and memory-mapped: into
    // --save-index, or a temporary folder beside the spill (removed when the run ends).
    let (on_disk, _scratch) = index_file(req)?;
    opts.on_disk = Some(on_disk);
    let indexed = vop_score::indexer::index_folder(
        &req.image_dir,
        &opts,
        None,
        None,
        memo.clone(),
        run.progress,
    )?;
    let index = indexed.index;
    if let Some(p) = req.save_index.as_ref().filter(|_| !index.is_mapped()) {
        index.write(p)?;
    }
    check_cancelled(run.progress)?;
    let (cands, _) = crate::retrieval::rank(&index, &req.retrieve, run, None)?;
    check_cancelled(run.progress)?;
    if let Some(p) = &req.save_candidates {
        cands.write(p)?;
    }
    let skipped = indexed.skipped.len();
    if skipped > 0 {
        run.progress.note(&format!(
            "{skipped} files skipped, continuing with {} images",
            index.len()
        ));
    }
    // Only the recording reads the embeddings after retrieval: without one the index (≈ 160 kB
    // per photo) is freed before the verifier's features take its place.
    let focal = index
        .images()
        .iter()
        .map(|i| (i.name.clone(), i.focal_px))
        .collect();
    let images = index.len();
    let index = req.graph.records().then_some(index);
    let preloaded = Preloaded { memo, focal, spill };
    let graph = build_and_write(
        &cands,
        &req.image_dir,
        &req.out,
        &req.graph,
        run,
        Earlier {
            skipped: indexed.skipped,
            preloaded: Some(preloaded),
            index: index.as_ref(),
            given: None,
        },
        None,
    )?;
    Ok(PairsOutcome {
        images,
        skipped,
        graph,
    })
}
