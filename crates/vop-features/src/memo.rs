//! Features held in memory between two stages of one run, so that a photo is not run through the
//! detector twice: the bag-of-words vocabulary sample → the embedding pass (taken out once used),
//! and in `vop pairs` the embedding pass → verification (`keep`: every image stays).
//!
//! Entries are keyed by image name *and* feature settings: a stage asks for the settings it
//! needs and gets nothing when the features were made differently, so no caller compares settings.

use crate::detect::{FeatureConfig, Features};
use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};

type Entries = HashMap<String, (FeatureConfig, Arc<Features>)>;

/// A thread-safe map from image name to the features extracted for it, with their settings.
#[derive(Debug, Default)]
pub struct FeatureMemo {
    map: Mutex<Entries>,
    keep: bool,
}

impl FeatureMemo {
    /// An empty memo; with `keep`, [`FeatureMemo::fetch`] leaves entries in place and the embedding
    /// pass adds every image it extracts.
    pub fn new(keep: bool) -> Self {
        FeatureMemo {
            map: Mutex::default(),
            keep,
        }
    }

    /// Whether entries are kept after use.
    pub fn keeps(&self) -> bool {
        self.keep
    }

    /// Stores the features of `name`, extracted with `cfg`.
    pub fn put(&self, name: &str, cfg: &FeatureConfig, f: Arc<Features>) {
        self.lock().insert(name.to_string(), (*cfg, f));
    }

    /// The features of `name` if they were extracted with exactly `cfg` (removed from the memo
    /// unless it keeps them); `None` for another image or other settings.
    pub fn fetch(&self, name: &str, cfg: &FeatureConfig) -> Option<Arc<Features>> {
        let mut m = self.lock();
        match m.get(name) {
            Some((c, f)) if c == cfg => {
                let f = f.clone();
                if !self.keep {
                    m.remove(name);
                }
                Some(f)
            }
            _ => None,
        }
    }

    /// Number of images held.
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    /// True when no image is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn lock(&self) -> MutexGuard<'_, Entries> {
        // A panic elsewhere cannot leave a half-inserted entry: recover the map.
        self.map
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn features_are_handed_over_only_with_the_same_settings() {
        let memo = FeatureMemo::new(true);
        let cfg = FeatureConfig::default();
        let up = FeatureConfig {
            upsample: true,
            ..cfg
        };
        memo.put("a.jpg", &cfg, Arc::new(Features::default()));
        assert!(
            memo.fetch("a.jpg", &up).is_none(),
            "other settings: no hand-over"
        );
        assert!(memo.fetch("b.jpg", &cfg).is_none());
        assert!(memo.fetch("a.jpg", &cfg).is_some());
        assert_eq!(memo.len(), 1, "a keeping memo keeps the entry");
        let once = FeatureMemo::new(false);
        once.put("a.jpg", &cfg, Arc::new(Features::default()));
        assert!(once.fetch("a.jpg", &cfg).is_some());
        assert!(once.is_empty(), "taken out once used");
    }
}
