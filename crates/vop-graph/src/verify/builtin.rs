//! The built-in verifier: vop's own features, extracted once per image and cached.

use super::recent::{held_bytes, Recent};
use super::{dense_export, verify_features, Verification, Verifier, VerifyConfig};
use crate::error::{GraphError, Result, VerifyFailure};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use vop_features::cache::FeatureCache;
use vop_features::{extract, Budget, FeatureMemo, Features, Spill};
use vop_io::image_io::{decode_image, DEFAULT_MAX_ALLOC_BYTES};
use vop_io::IoError;

/// Each image, once its features were first obtained: its EXIF focal length (pixels), or why the
/// image could not be read.
type State = std::result::Result<Option<f64>, VerifyFailure>;

/// One image's features in memory: all of them and the decision's prefix.
struct Held {
    all: Arc<Features>,
    decide: Arc<Features>,
}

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

/// The EXIF focal length (pixels) an earlier stage read from a photo: `Exif(None)` when the
/// photo has none.
#[derive(Clone, Copy)]
struct Exif(Option<f64>);

/// Features an earlier stage of the same run left in a [`FeatureMemo`], taken on first use.
struct Handed {
    memo: Arc<FeatureMemo>,
    /// Each image's EXIF focal as that stage read it; `None` where it read no such image.
    focal: Vec<Option<Exif>>,
}

/// The built-in verifier: features extracted once per image (lazily, thread-safe). Held in
/// memory, all of them or, with a [`Spill`], the most recently used within its budget.
pub struct BuiltinVerifier {
    paths: Vec<PathBuf>,
    /// Each image's key in the memo and the spill: its name when a memo hands features over,
    /// else its path.
    keys: Vec<String>,
    focal_override: Option<f64>,
    cfg: VerifyConfig,
    state: Vec<OnceLock<State>>,
    held: Recent<Held>,
    spill: Option<Arc<Spill>>,
    handed: Option<Handed>,
    disk: Option<FeatureCache>,
    disk_hits: AtomicUsize,
}

impl BuiltinVerifier {
    /// A verifier over `paths` (builder positions). Focal lengths come from EXIF unless
    /// `focal_override` (pixels) is given for all images.
    pub fn new(paths: Vec<PathBuf>, focal_override: Option<f64>, cfg: VerifyConfig) -> Self {
        BuiltinVerifier {
            keys: paths.iter().map(|p| p.display().to_string()).collect(),
            state: (0..paths.len()).map(|_| OnceLock::new()).collect(),
            paths,
            focal_override,
            cfg,
            held: Recent::new(None),
            spill: None,
            handed: None,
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

    /// Takes the features of `names[i]` that an earlier stage of the same run left in `memo`
    /// (it hands out only those extracted with exactly this verifier's settings) when image `i`
    /// is first verified, with its EXIF focal length from `focal`. Returns the verifier and how
    /// many images the memo has features for.
    pub fn with_memo(
        mut self,
        names: &[String],
        memo: Arc<FeatureMemo>,
        focal: &dyn Fn(&str) -> Option<Option<f64>>,
    ) -> (Self, usize) {
        let n = self.paths.len().min(names.len());
        let handed = names[..n]
            .iter()
            .filter(|k| memo.has(k, &self.cfg.features))
            .count();
        self.keys[..n].clone_from_slice(&names[..n]);
        self.handed = Some(Handed {
            focal: names[..n].iter().map(|k| focal(k).map(Exif)).collect(),
            memo,
        });
        (self, handed)
    }

    /// Holds features within `spill`'s budget: the least recently used are dropped and read
    /// back from `spill` (where every image's features are written once) when needed again.
    pub fn with_spill(mut self, spill: Arc<Spill>) -> Self {
        self.held = Recent::new(Some(spill.budget().clone()));
        self.spill = Some(spill);
        self
    }

    /// Holds features within `budget`, with no spill: the least recently used are read again
    /// from the disk cache ([`Self::with_disk_cache`], which holds them all) or extracted again.
    pub fn with_budget(mut self, budget: Arc<Budget>) -> Self {
        self.held = Recent::new(Some(budget));
        self.spill = None;
        self
    }

    /// Also keeps features in `cache` on disk: read from there when present, written after
    /// extraction otherwise.
    pub fn with_disk_cache(mut self, cache: FeatureCache) -> Self {
        self.disk = Some(cache);
        self
    }

    /// Images whose features came from the disk cache so far.
    pub fn disk_hits(&self) -> usize {
        self.disk_hits.load(Ordering::Relaxed)
    }

    /// Features of image `i` from the disk cache or the detector.
    fn load(&self, i: usize) -> Result<(Features, Option<f64>)> {
        let path = &self.paths[i];
        let bytes = std::fs::read(path).map_err(|e| IoError::read(path, e))?;
        if let Some((f, focal)) = self.disk.as_ref().and_then(|d| d.load(&bytes)) {
            self.disk_hits.fetch_add(1, Ordering::Relaxed);
            return Ok((f, focal));
        }
        let img = decode_image(path, &bytes, DEFAULT_MAX_ALLOC_BYTES)?;
        let f = extract(&img.rgb, &self.cfg.features);
        self.store_on_disk(i, &bytes, &f, img.focal_px);
        Ok((f, img.focal_px))
    }

    fn store_on_disk(&self, i: usize, bytes: &[u8], f: &Features, focal_px: Option<f64>) {
        if let Some(Err(e)) = self.disk.as_ref().map(|d| d.store(bytes, f, focal_px)) {
            tracing::warn!("{}: features not cached: {e}", self.paths[i].display());
        }
    }

    /// Features of image `i` the first time they are needed: handed over by the memo (and then
    /// written to the disk cache, if one is set), else [`Self::load`].
    fn obtain(&self, i: usize) -> Result<(Arc<Features>, Option<f64>)> {
        if let Some(h) = &self.handed {
            let handed = match h.focal.get(i) {
                Some(Some(Exif(focal))) => h
                    .memo
                    .take(&self.keys[i], &self.cfg.features)
                    .map(|f| (f, focal)),
                _ => None,
            };
            if let Some((f, focal)) = handed {
                if let Some(d) = &self.disk {
                    match std::fs::read(&self.paths[i]) {
                        Ok(bytes) if !d.path_for(&bytes).exists() => {
                            self.store_on_disk(i, &bytes, &f, *focal);
                        }
                        _ => {}
                    }
                }
                return Ok((f, *focal));
            }
        }
        self.load(i).map(|(f, focal)| (Arc::new(f), focal))
    }

    /// Holds `f` as image `i`'s features (written to the spill first, when there is one).
    fn hold(&self, i: usize, f: Arc<Features>, focal_px: Option<f64>) -> Arc<Held> {
        if let Some(s) = &self.spill {
            if let Err(e) = s.write(&self.keys[i], &f, focal_px) {
                tracing::warn!("{}: features not spilled: {e}", self.paths[i].display());
            }
        }
        let decide = strongest(&f, self.cfg.decide_keypoints);
        let bytes = held_bytes(&f, &decide);
        self.held
            .insert(i, Arc::new(Held { all: f, decide }), bytes)
    }

    /// Image `i`'s EXIF focal length, obtaining its features the first time.
    fn state(&self, i: usize) -> Result<(Option<f64>, Option<Arc<Held>>)> {
        let slot = self
            .state
            .get(i)
            .ok_or_else(|| GraphError::Invalid(format!("image position {i} out of range")))?;
        let mut first = None;
        let focal = slot
            .get_or_init(|| match self.obtain(i) {
                Ok((f, focal)) => {
                    first = Some(self.hold(i, f, focal));
                    Ok(focal)
                }
                Err(e) => Err(VerifyFailure::from(&e)),
            })
            .clone()
            .map_err(GraphError::Verify)?;
        Ok((focal, first))
    }

    /// Image `i`'s features and EXIF focal: held, or read back after eviction.
    fn cached(&self, i: usize) -> Result<(Arc<Held>, Option<f64>)> {
        let (focal, first) = self.state(i)?;
        if let Some(h) = first.or_else(|| self.held.get(i)) {
            return Ok((h, focal));
        }
        let back = match self.spill.as_ref().and_then(|s| s.read(&self.keys[i])) {
            Some(Ok((f, _))) => Arc::new(f),
            other => {
                if let Some(Err(e)) = other {
                    tracing::warn!("{e}; extracting again");
                }
                Arc::new(self.load(i)?.0)
            }
        };
        Ok((self.hold(i, back, focal), focal))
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
        self.cached(i).map(|c| c.0.all.clone())
    }

    /// Why image `i` could not be read, once its features were asked for; `None` otherwise.
    pub fn failure(&self, i: usize) -> Option<VerifyFailure> {
        self.state.get(i)?.get()?.clone().err()
    }

    /// Extracts the features of every image now (in parallel), e.g. to time extraction.
    pub fn warm_up(&self, progress: &(dyn Fn() + Sync)) {
        use rayon::prelude::*;
        (0..self.paths.len()).into_par_iter().for_each(|i| {
            let _ = self.state(i);
            progress();
        });
        vop_features::detect::scratch::release_all();
    }
}

impl Verifier for BuiltinVerifier {
    fn verify(&self, a: usize, b: usize, seed: u64) -> Result<Verification> {
        let ((ha, exif_a), (hb, exif_b)) = (self.cached(a)?, self.cached(b)?);
        Ok(verify_features(
            &ha.decide,
            &hb.decide,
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
        let ((ha, exif_a), (hb, exif_b)) = (self.cached(a).ok()?, self.cached(b).ok()?);
        let (fa, fb) = (&ha.all, &hb.all);
        let denser = self
            .cfg
            .decide_keypoints
            .is_some_and(|n| fa.keypoints.len() > n || fb.keypoints.len() > n);
        dense_export(
            fa,
            fb,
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
        self.state(i).ok().and_then(|c| c.0)
    }
}
