//! The built-in verifier: vop's own features, extracted once per image and cached.

use super::{dense_export, verify_features, Verification, Verifier, VerifyConfig};
use crate::error::{GraphError, Result, VerifyFailure};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use vop_features::cache::FeatureCache;
use vop_features::{extract, FeatureMemo, Features};
use vop_io::image_io::{decode_image, DEFAULT_MAX_ALLOC_BYTES};
use vop_io::IoError;

/// Features of one image and its EXIF focal length (pixels), or why the image could not be read.
type Cached = std::result::Result<(Arc<Features>, Option<f64>), VerifyFailure>;

/// The strongest `n` keypoints of `f` (a prefix: the detector orders them by response), or `f`
/// itself when it has no more.
fn strongest(f: &Arc<Features>, n: Option<usize>) -> Arc<Features> {
    match n {
        Some(n) if n < f.keypoints.len() => Arc::new(Features {
            keypoints: f.keypoints[..n].to_vec(),
            descriptors: f.descriptors[..n * vop_features::DESC_DIM].to_vec(),
            width: f.width,
            height: f.height,
        }),
        _ => f.clone(),
    }
}

/// The built-in verifier: features extracted once per image (lazily, thread-safe) and cached.
pub struct BuiltinVerifier {
    paths: Vec<PathBuf>,
    focal_override: Option<f64>,
    cfg: VerifyConfig,
    cache: Vec<OnceLock<Cached>>,
    /// The decision's prefix of each image's features (`cfg.decide_keypoints`).
    decide: Vec<OnceLock<Arc<Features>>>,
    disk: Option<FeatureCache>,
    disk_hits: AtomicUsize,
}

impl BuiltinVerifier {
    /// A verifier over `paths` (builder positions). Focal lengths come from EXIF unless
    /// `focal_override` (pixels) is given for all images.
    pub fn new(paths: Vec<PathBuf>, focal_override: Option<f64>, cfg: VerifyConfig) -> Self {
        let cache = (0..paths.len()).map(|_| OnceLock::new()).collect();
        let decide = (0..paths.len()).map(|_| OnceLock::new()).collect();
        BuiltinVerifier {
            paths,
            focal_override,
            cfg,
            cache,
            decide,
            disk: None,
            disk_hits: AtomicUsize::new(0),
        }
    }

    /// [`BuiltinVerifier::new`], after checking that every image exists: a missing photo is an
    /// input error naming it, before any work is done.
    pub fn open(
        paths: Vec<PathBuf>,
        focal_override: Option<f64>,
        cfg: VerifyConfig,
    ) -> Result<Self> {
        if let Some(p) = paths.iter().find(|p| !p.is_file()) {
            return Err(GraphError::Io(IoError::read(
                p,
                std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "image listed in the candidates does not exist under the image folder",
                ),
            )));
        }
        Ok(Self::new(paths, focal_override, cfg))
    }

    /// Takes over the features of `names[i]` that an earlier stage of the same run left in
    /// `memo`, where they were extracted with exactly this verifier's settings (the memo only
    /// hands those out), with each image's EXIF focal length from `focal`. Returns how many.
    pub fn preload_memo(
        &self,
        names: &[String],
        memo: &FeatureMemo,
        focal: &dyn Fn(&str) -> Option<Option<f64>>,
    ) -> usize {
        let mut handed = 0;
        for (i, n) in names.iter().enumerate() {
            if let (Some(f), Some(fp)) = (memo.take(n, &self.cfg.features), focal(n)) {
                handed += usize::from(self.preload(i, f, fp));
            }
        }
        handed
    }

    /// Also keeps features in `cache` on disk: read from there when present, written after
    /// extraction otherwise.
    pub fn with_disk_cache(mut self, cache: FeatureCache) -> Self {
        self.disk = Some(cache);
        self
    }

    /// Hands over features of image `i` that were extracted earlier in the same run with this
    /// verifier's settings (and writes them to the disk cache, if one is set). Returns false, and
    /// changes nothing, when image `i` already has features or is out of range.
    pub fn preload(&self, i: usize, f: Arc<Features>, focal_px: Option<f64>) -> bool {
        let Some(slot) = self.cache.get(i) else {
            return false;
        };
        if slot.get().is_some() {
            return false;
        }
        if let Some(d) = &self.disk {
            let path = &self.paths[i];
            match std::fs::read(path) {
                Ok(bytes) if !d.path_for(&bytes).exists() => {
                    if let Err(e) = d.store(&bytes, &f, focal_px) {
                        tracing::warn!("{}: features not cached: {e}", path.display());
                    }
                }
                _ => {}
            }
        }
        slot.set(Ok((f, focal_px))).is_ok()
    }

    /// Images whose features came from the disk cache so far.
    pub fn disk_hits(&self) -> usize {
        self.disk_hits.load(Ordering::Relaxed)
    }

    fn load(&self, i: usize) -> Result<(Arc<Features>, Option<f64>)> {
        let path = &self.paths[i];
        let bytes = std::fs::read(path).map_err(|e| IoError::read(path, e))?;
        if let Some((f, focal)) = self.disk.as_ref().and_then(|d| d.load(&bytes)) {
            self.disk_hits.fetch_add(1, Ordering::Relaxed);
            return Ok((Arc::new(f), focal));
        }
        let img = decode_image(path, &bytes, DEFAULT_MAX_ALLOC_BYTES)?;
        let f = extract(&img.rgb, &self.cfg.features);
        if let Some(Err(e)) = self
            .disk
            .as_ref()
            .map(|d| d.store(&bytes, &f, img.focal_px))
        {
            tracing::warn!("{}: features not cached: {e}", path.display());
        }
        Ok((Arc::new(f), img.focal_px))
    }

    fn cached(&self, i: usize) -> Result<(Arc<Features>, Option<f64>)> {
        let slot = self
            .cache
            .get(i)
            .ok_or_else(|| GraphError::Invalid(format!("image position {i} out of range")))?;
        slot.get_or_init(|| self.load(i).map_err(|e| VerifyFailure::from(&e)))
            .clone()
            .map_err(GraphError::Verify)
    }

    /// The features the decision of image `i` uses (all, or the strongest `decide_keypoints`).
    fn deciding(&self, i: usize) -> Result<(Arc<Features>, Option<f64>)> {
        let (f, focal) = self.cached(i)?;
        let d = self.decide[i].get_or_init(|| strongest(&f, self.cfg.decide_keypoints));
        Ok((d.clone(), focal))
    }

    /// The focal lengths a pair is verified with: `--focal` for all, else each image's EXIF.
    fn focals(&self, exif_a: Option<f64>, exif_b: Option<f64>) -> (Option<f64>, Option<f64>) {
        (
            self.focal_override.or(exif_a),
            self.focal_override.or(exif_b),
        )
    }

    /// Features of image `i`, extracted on first use.
    pub fn features(&self, i: usize) -> Result<Arc<Features>> {
        self.cached(i).map(|c| c.0)
    }

    /// Extracts the features of every image now (in parallel), e.g. to time extraction.
    pub fn warm_up(&self, progress: &(dyn Fn() + Sync)) {
        use rayon::prelude::*;
        (0..self.paths.len()).into_par_iter().for_each(|i| {
            let _ = self.cached(i);
            progress();
        });
        vop_features::detect::scratch::release_all();
    }
}

impl Verifier for BuiltinVerifier {
    fn verify(&self, a: usize, b: usize, seed: u64) -> Result<Verification> {
        let ((fa, exif_a), (fb, exif_b)) = (self.deciding(a)?, self.deciding(b)?);
        Ok(verify_features(
            &fa,
            &fb,
            self.focals(exif_a, exif_b),
            &self.cfg,
            seed,
        ))
    }
    /// For the database: [`dense_export`] on all extracted keypoints when the decision used the
    /// strongest `decide_keypoints` of them (a prefix, so the decision's matches index both).
    fn export_verification(
        &self,
        a: usize,
        b: usize,
        v: &Verification,
        seed: u64,
    ) -> Option<Verification> {
        let ((fa, exif_a), (fb, exif_b)) = (self.cached(a).ok()?, self.cached(b).ok()?);
        let denser = self
            .cfg
            .decide_keypoints
            .is_some_and(|n| fa.keypoints.len() > n || fb.keypoints.len() > n);
        dense_export(
            &fa,
            &fb,
            self.focals(exif_a, exif_b),
            v,
            &self.cfg,
            seed,
            denser,
        )
    }
    fn keypoints(&self, i: usize) -> Option<Arc<Features>> {
        self.features(i).ok()
    }
    fn exif_focal_px(&self, i: usize) -> Option<f64> {
        self.cached(i).ok().and_then(|c| c.1)
    }
}
