//! A run's features held within a memory budget: what does not fit is written once to a folder
//! that lives as long as the run and read back when it is needed again.
//!
//! `vop pairs` extracts every photo's verifier features in the embedding pass and verifies long
//! after; at about 1.1 MB per photo (2 048 keypoints × 128 f32) holding them all outgrows one
//! machine near 10⁴ photos. The [`crate::FeatureMemo`] and the verifier's cache both charge one
//! [`Budget`]; past it the memo spills new entries here and the verifier keeps only the most
//! recently used. Values are stored exactly (the feature cache's file layout), so a run that
//! spills gives the same bits as one that does not.

use crate::cache::{decode, encode};
use crate::detect::{Features, Keypoint, DESC_DIM};
use crate::error::{FeatureError, Result};
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use vop_io::IoError;

/// Bytes one image's features take in memory.
pub fn feature_bytes(f: &Features) -> usize {
    f.keypoints.len() * std::mem::size_of::<Keypoint>()
        + f.descriptors.len() * std::mem::size_of::<f32>()
}

/// Bytes of `keypoints` features with 128-d descriptors, before any is extracted.
pub fn bytes_for_keypoints(keypoints: usize) -> usize {
    keypoints * (std::mem::size_of::<Keypoint>() + DESC_DIM * std::mem::size_of::<f32>())
}

/// The least given back between two releases of the allocator's free pages.
const RELEASE_AT_LEAST: usize = 16 << 20;

/// Memory that features may take, shared by everyone who holds them in one run.
#[derive(Debug)]
pub struct Budget {
    limit: usize,
    held: AtomicUsize,
    /// Bytes given back since the allocator last returned its free pages ([`crate::heap`]).
    since_release: AtomicUsize,
}

impl Budget {
    /// A budget of `limit` bytes.
    pub fn new(limit: usize) -> Self {
        Budget {
            limit,
            held: AtomicUsize::new(0),
            since_release: AtomicUsize::new(0),
        }
    }

    /// Takes `bytes` from the budget if they fit; false (and nothing taken) otherwise.
    pub fn try_take(&self, bytes: usize) -> bool {
        self.held
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |h| {
                h.checked_add(bytes).filter(|&t| t <= self.limit)
            })
            .is_ok()
    }

    /// Takes `bytes` whether or not they fit (something in use now must be held).
    pub fn take(&self, bytes: usize) {
        self.held.fetch_add(bytes, Ordering::AcqRel);
    }

    /// Gives back `bytes` taken earlier. After each quarter of the limit (at least 16 MiB) given
    /// back, the allocator returns its free pages, so that what the budget frees leaves the
    /// resident set ([`crate::heap`]).
    pub fn give_back(&self, bytes: usize) {
        let _ = self
            .held
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |h| {
                Some(h.saturating_sub(bytes))
            });
        let every = (self.limit / 4).max(RELEASE_AT_LEAST);
        let before = self.since_release.fetch_add(bytes, Ordering::AcqRel);
        if before < every && before + bytes >= every {
            self.since_release.store(0, Ordering::Release);
            crate::heap::release_freed();
        }
    }

    /// True while more than the limit is held.
    pub fn over(&self) -> bool {
        self.held() > self.limit
    }

    /// Bytes held now.
    pub fn held(&self) -> usize {
        self.held.load(Ordering::Acquire)
    }

    /// The limit in bytes.
    pub fn limit(&self) -> usize {
        self.limit
    }
}

/// A folder of spilled features, keyed by image name, made on the first write and removed when
/// dropped.
#[derive(Debug)]
pub struct Spill {
    parent: PathBuf,
    dir: OnceLock<tempfile::TempDir>,
    written: Mutex<HashSet<String>>,
    budget: Arc<Budget>,
}

impl Spill {
    /// A spill folder to be made inside `parent` (the system's temporary folder when `None`) for
    /// what does not fit `budget`.
    pub fn new(parent: Option<&Path>, budget: Arc<Budget>) -> Self {
        Spill {
            parent: parent.map_or_else(std::env::temp_dir, Path::to_path_buf),
            dir: OnceLock::new(),
            written: Mutex::default(),
            budget,
        }
    }

    /// The folder, made now if this is the first write.
    fn dir(&self) -> Result<&Path> {
        if let Some(d) = self.dir.get() {
            return Ok(d.path());
        }
        let d = tempfile::Builder::new()
            .prefix(".vop-spill-")
            .tempdir_in(&self.parent)
            .map_err(|e| IoError::write(&self.parent, e))?;
        tracing::info!(
            "features: past the memory budget of {} MiB, spilling to {}",
            self.budget.limit() >> 20,
            d.path().display()
        );
        // A second thread that made one meanwhile: its folder wins, this one is removed.
        Ok(self.dir.get_or_init(|| d).path())
    }

    /// The memory budget the spill's users share.
    pub fn budget(&self) -> &Arc<Budget> {
        &self.budget
    }

    /// The spill folder, once something was written.
    pub fn path(&self) -> Option<&Path> {
        self.dir.get().map(tempfile::TempDir::path)
    }

    fn file_in(dir: &Path, name: &str) -> PathBuf {
        let h = blake3::hash(name.as_bytes());
        dir.join(format!("{}.vopf", &h.to_hex()[..32]))
    }

    fn written(&self) -> std::sync::MutexGuard<'_, HashSet<String>> {
        self.written
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// True when `name`'s features are on disk here.
    pub fn holds(&self, name: &str) -> bool {
        self.written().contains(name)
    }

    /// Writes `name`'s features (once: a second write of the same name does nothing).
    pub fn write(&self, name: &str, f: &Features, focal_px: Option<f64>) -> Result<()> {
        if self.holds(name) {
            return Ok(());
        }
        let path = Self::file_in(self.dir()?, name);
        let bytes = encode(f, focal_px);
        vop_io::atomic::write_atomic(&path, |w| w.write_all(&bytes))?;
        self.written().insert(name.to_string());
        Ok(())
    }

    /// `name`'s features and EXIF focal, read back; `None` when they were never written.
    pub fn read(&self, name: &str) -> Option<Result<(Features, Option<f64>)>> {
        if !self.holds(name) {
            return None;
        }
        let path = Self::file_in(self.path()?, name);
        Some(
            std::fs::read(&path)
                .map_err(|e| IoError::read(&path, e).into())
                .and_then(|bytes| {
                    decode(&bytes).map_err(|reason| FeatureError::Cache {
                        path: path.display().to_string(),
                        reason,
                    })
                }),
        )
    }
}

impl Drop for Spill {
    fn drop(&mut self) {
        if let Some(d) = self.dir.get() {
            let n = self.written().len();
            let bytes: u64 = std::fs::read_dir(d.path()).map_or(0, |r| {
                r.flatten()
                    .filter_map(|e| e.metadata().ok())
                    .map(|m| m.len())
                    .sum()
            });
            tracing::info!(
                "features: {n} images spilled ({} MiB on disk), removing {}",
                bytes >> 20,
                d.path().display()
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feats(n: usize) -> Features {
        Features {
            keypoints: (0..n)
                .map(|i| Keypoint {
                    x: i as f32,
                    y: 0.5,
                    scale: 2.0,
                    orientation: 0.25,
                    response: 1.0 / (i + 1) as f32,
                })
                .collect(),
            descriptors: (0..n * DESC_DIM).map(|i| (i as f32).sin()).collect(),
            width: 64,
            height: 48,
        }
    }

    #[test]
    fn spilled_features_come_back_exactly_and_the_folder_goes_with_the_run() {
        let parent = tempfile::tempdir().unwrap();
        let s = Spill::new(Some(parent.path()), Arc::new(Budget::new(1 << 20)));
        assert!(s.path().is_none(), "no folder before the first write");
        assert!(s.read("a.jpg").is_none(), "never written");
        let f = feats(5);
        s.write("a.jpg", &f, Some(700.0)).unwrap();
        let dir = s.path().unwrap().to_path_buf();
        assert!(dir.starts_with(parent.path()));
        s.write("a.jpg", &feats(1), None).unwrap();
        let (g, focal) = s.read("a.jpg").unwrap().unwrap();
        assert_eq!(focal, Some(700.0), "the first write is kept");
        assert_eq!(g.descriptors, f.descriptors);
        assert_eq!(g.keypoints.len(), 5);
        assert_eq!(feature_bytes(&g), bytes_for_keypoints(5));
        // Damage is an error naming the file, not a panic.
        let p = Spill::file_in(&dir, "a.jpg");
        std::fs::write(&p, b"junk").unwrap();
        let e = s.read("a.jpg").unwrap().unwrap_err().to_string();
        assert!(e.contains(&p.display().to_string()), "{e}");
        drop(s);
        assert!(!dir.exists(), "removed with the run");
    }

    #[test]
    fn the_budget_takes_only_what_fits() {
        let b = Budget::new(100);
        assert!(b.try_take(60));
        assert!(!b.try_take(60), "would pass the limit");
        b.take(60);
        assert!(b.over());
        b.give_back(60);
        assert!(!b.over());
        assert_eq!(b.held(), 60);
        b.give_back(1000);
        assert_eq!(b.held(), 0, "never below zero");
    }
}
