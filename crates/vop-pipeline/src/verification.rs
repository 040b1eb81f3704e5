//! Verifiers: which one a run opens and how (features handed over from the index stage, a disk
//! cache, COLMAP's database, recorded results), `vop verify` (one builder round anywhere) and
//! `vop features` (the verifier's features of a shard into the shared cache).

use crate::error::{usage, Result};
use crate::presets::{bytes_of, spill_parent};
use crate::presets::{verifier_kind, verifier_record, verify_config};
use crate::requests::{check_shard, FeaturesRequest, VerifyRequest};
use crate::run::Run;
use crate::settings::VerifierSettings;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use vop_features::cache::FeatureCache;
use vop_features::spill::bytes_for_keypoints;
use vop_features::{Budget, FeatureMemo, Spill};
use vop_graph::verified_file::Recorded;
use vop_graph::verify::{
    pair_seed, BuiltinVerifier, ColmapVerifier, ReplayVerifier, Verification, Verifier,
    VerifierKind, VerifyConfig,
};
use vop_graph::Verifications;
use vop_io::Progress;
use vop_score::candidates::CandidateList;

/// Features an earlier stage of the same run extracted (the memo hands out only those made with
/// the verifier's settings), with each image's EXIF focal length and the spill that bounds them.
pub(crate) struct Preloaded {
    pub memo: Arc<FeatureMemo>,
    pub focal: HashMap<String, Option<f64>>,
    pub spill: Arc<Spill>,
}

/// What a verifier is fed from besides the photos, and where its features wait past the budget.
pub(crate) struct FeatureSources<'a> {
    /// Features an earlier stage of the same run handed over.
    pub preloaded: Option<Preloaded>,
    /// The run's output file: the spill folder goes beside it unless `--spill-dir` is given.
    pub out: &'a Path,
}

/// Default of `--feature-memory`, MiB.
pub const DEFAULT_FEATURE_MEMORY_MIB: u64 = 512;

/// The spill that bounds a run's verifier features (`--feature-memory`), made inside
/// `--spill-dir` or else the folder of `out`, the run's output file.
pub(crate) fn spill_for(a: &VerifierSettings, out: &Path) -> Arc<Spill> {
    let limit = bytes_of(a.feature_memory.unwrap_or(DEFAULT_FEATURE_MEMORY_MIB));
    Arc::new(Spill::new(
        Some(&spill_parent(a, out)),
        Arc::new(Budget::new(limit)),
    ))
}

/// Default of `--verification-memory`, MiB.
pub const DEFAULT_VERIFICATION_MEMORY_MIB: u64 = 256;

/// Where a build keeps its verifications (`--verification-memory`): their inlier matches past
/// the budget wait in a temporary file inside `--spill-dir`, else the folder of `out`.
pub(crate) fn verification_store(a: &VerifierSettings, out: &Path) -> Verifications {
    let limit = bytes_of(
        a.verification_memory
            .unwrap_or(DEFAULT_VERIFICATION_MEMORY_MIB),
    );
    Verifications::within(limit, &spill_parent(a, out))
}

/// Opens the verifier; the built-in one extracts every image's features now unless `lazy`.
pub(crate) fn open_verifier(
    a: &VerifierSettings,
    names: &[String],
    paths: &[PathBuf],
    vcfg: VerifyConfig,
    sources: FeatureSources,
    lazy: bool,
    progress: &dyn Progress,
) -> Result<Box<dyn Verifier>> {
    let FeatureSources { preloaded, out } = sources;
    // One budget for the run: the one the memo was given, else a new one.
    let spill = preloaded
        .as_ref()
        .map_or_else(|| spill_for(a, out), |p| p.spill.clone());
    Ok(match verifier_kind(a) {
        VerifierKind::Builtin => {
            let mut v = BuiltinVerifier::open(paths.to_vec(), a.focal, vcfg)?;
            if let Some(dir) = &a.feature_cache {
                v = v.with_disk_cache(FeatureCache::new(dir, &vcfg.features)?);
            }
            // Bounded only where all of them might not fit: otherwise nothing is written twice.
            let most = vcfg.features.max_keypoints + vcfg.decide_keypoints.unwrap_or(0);
            if paths.len().saturating_mul(bytes_for_keypoints(most)) > spill.budget().limit() {
                // The disk cache holds every image's features already: nothing to spill.
                v = if a.feature_cache.is_some() {
                    v.with_budget(spill.budget().clone())
                } else {
                    v.with_spill(spill)
                };
            }
            if let Some(p) = preloaded {
                let handed;
                (v, handed) = v.with_memo(names, p.memo, &|n| p.focal.get(n).copied());
                tracing::info!("features: {handed} images handed over from the index stage");
            }
            if !lazy {
                progress.begin("features", paths.len());
                v.warm_up(&|| progress.advance(1));
                progress.end();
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
                .ok_or_else(|| usage("--verifier colmap needs --colmap-db DATABASE"))?;
            Box::new(ColmapVerifier::open(db, names, vcfg)?.with_budget(spill.budget().clone()))
        }
        VerifierKind::Replay => {
            let f = a
                .replay
                .as_ref()
                .ok_or_else(|| usage("--verifier replay needs --replay FILE"))?;
            Box::new(ReplayVerifier::read(f, names)?)
        }
    })
}

/// A verifier that advances the current progress stage once per verification.
pub(crate) struct Ticking<'a> {
    pub inner: &'a dyn Verifier,
    pub progress: &'a dyn Progress,
}

impl Verifier for Ticking<'_> {
    fn verify(&self, a: usize, b: usize, seed: u64) -> vop_graph::error::Result<Verification> {
        // Cancelled: every remaining pair fails at once, and the caller discards the build.
        if self.progress.cancelled() {
            return Err(vop_graph::GraphError::Invalid("cancelled".into()));
        }
        let r = self.inner.verify(a, b, seed);
        self.progress.advance(1);
        r
    }
    fn keypoints(&self, i: usize) -> Option<Arc<vop_features::Features>> {
        self.inner.keypoints(i)
    }
    fn exif_focal_px(&self, i: usize) -> Option<f64> {
        self.inner.exif_focal_px(i)
    }
}

/// What `vop verify` wrote.
#[derive(Debug, Clone, Copy)]
pub struct VerifyOutcome {
    /// Pairs verified.
    pub verified: usize,
    /// Of which could not be verified (an unreadable photo, say).
    pub failed: usize,
}

/// `vop verify`: verifies the pairs of `req.pairs` (names of `req.candidates`, whose order sets
/// each pair's RANSAC seed) into the verified-pairs file `req.out`.
pub fn verify(req: &VerifyRequest, run: Run) -> Result<VerifyOutcome> {
    let cands = CandidateList::read(&req.candidates)?;
    for n in &cands.names {
        vop_io::names::check_name(n)?;
    }
    let (names, pairs) = vop_score::pairs_file::read(&req.pairs)?;
    let pos = vop_io::names::positions(&cands.names);
    let mut todo: Vec<(usize, usize)> = Vec::with_capacity(pairs.len());
    for (a, b) in pairs {
        let at = |i: usize| {
            pos.get(names[i].as_str()).copied().ok_or_else(|| {
                usage(format!(
                    "{}: image {} is not in {}",
                    req.pairs.display(),
                    names[i],
                    req.candidates.display()
                ))
            })
        };
        let (a, b) = (at(a)?, at(b)?);
        todo.push((a.min(b), a.max(b)));
    }
    if let Some((i, n)) = req.shard {
        check_shard((i, n))?;
        todo = todo[vop_score::indexer::shard_range(todo.len(), i, n)].to_vec();
    }
    let vcfg = verify_config(&req.verify, None)?;
    let paths: Vec<PathBuf> = cands.names.iter().map(|n| req.images.join(n)).collect();
    let verifier = open_verifier(
        &req.verify,
        &cands.names,
        &paths,
        vcfg,
        FeatureSources {
            preloaded: None,
            out: &req.out,
        },
        true,
        run.progress,
    )?;
    run.progress.begin("verify", todo.len());
    let results: Vec<((usize, usize), Recorded)> = {
        use rayon::prelude::*;
        todo.par_iter()
            .map(|&(a, b)| {
                let seed = pair_seed(run.seed, a, b);
                let result = Ticking {
                    inner: verifier.as_ref(),
                    progress: run.progress,
                }
                .verify(a, b, seed)
                .map_err(|e| vop_graph::VerifyFailure::from(&e));
                ((a, b), Recorded { seed, result })
            })
            .collect()
    };
    run.progress.end();
    crate::error::check_cancelled(run.progress)?;
    let record = verifier_record(&req.verify, &vcfg);
    vop_graph::verified_file::write(&req.out, &cands.names, &record, &results)?;
    Ok(VerifyOutcome {
        verified: results.len(),
        failed: results.iter().filter(|r| r.1.result.is_err()).count(),
    })
}

/// What `vop features` did.
#[derive(Debug, Clone)]
pub struct FeaturesOutcome {
    /// Images of the shard.
    pub images: usize,
    /// Of which the cache held before.
    pub cached_before: usize,
    /// Images whose features could not be extracted: one line each, naming the file.
    pub skipped: Vec<String>,
}

/// `vop features`: extracts the built-in verifier's features of `req.image_dir` (or one shard of
/// it) into the feature cache.
pub fn features(req: &FeaturesRequest, run: Run) -> Result<FeaturesOutcome> {
    let Some(cache_dir) = &req.verify.feature_cache else {
        return Err(usage("vop features needs --feature-cache DIR"));
    };
    if verifier_kind(&req.verify) != VerifierKind::Builtin {
        return Err(usage(
            "vop features extracts the built-in verifier's features",
        ));
    }
    let found = vop_io::image_io::discover_images(
        &req.image_dir,
        vop_io::image_io::DiscoverOptions::default(),
    )?;
    let mut images = found.images;
    if let Some((i, n)) = req.shard {
        check_shard((i, n))?;
        images = images
            .drain(vop_score::indexer::shard_range(images.len(), i, n))
            .collect();
    }
    let names: Vec<String> = images.iter().map(|e| e.name.clone()).collect();
    let paths: Vec<PathBuf> = images.into_iter().map(|e| e.path).collect();
    let vcfg = verify_config(&req.verify, None)?;
    // Every image's features go to the cache; none needs to stay in memory.
    let v = BuiltinVerifier::open(paths.clone(), req.verify.focal, vcfg)?
        .with_disk_cache(FeatureCache::new(cache_dir, &vcfg.features)?)
        .with_budget(Arc::new(Budget::new(0)));
    run.progress.begin("features", paths.len());
    v.warm_up(&|| run.progress.advance(1));
    run.progress.end();
    let skipped = (0..names.len())
        .filter_map(|i| v.failure(i).map(|e| format!("{}: {}", names[i], e.message)))
        .collect();
    Ok(FeaturesOutcome {
        images: names.len(),
        cached_before: v.disk_hits(),
        skipped,
    })
}
