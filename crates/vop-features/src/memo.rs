//! Features held in memory between two stages of one run, so that a photo is not run through the
//! detector twice: the bag-of-words vocabulary sample → the embedding pass, and in `vop pairs`
//! the embedding pass → verification, which wants features with its own settings
//! ([`FeatureMemo::handing_over`]): the embedding pass extracts those in the same pass
//! ([`crate::detect::extract_many`]) and leaves them here.
//!
//! Entries are keyed by image name *and* feature settings: a stage asks for the settings it
//! needs and gets nothing when the features were made differently, so no caller compares settings.
//! Every entry is taken out once used.

use crate::detect::{FeatureConfig, Features};
use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};

type Entries = HashMap<String, Vec<(FeatureConfig, Arc<Features>)>>;

/// A thread-safe map from image name and settings to the features extracted for them.
#[derive(Debug, Default)]
pub struct FeatureMemo {
    map: Mutex<Entries>,
    hand_over: Option<FeatureConfig>,
}

impl FeatureMemo {
    /// An empty memo between the stages of one embedding pass.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty memo that also collects features with `later`'s settings for a later stage (the
    /// verifier of `vop pairs`).
    pub fn handing_over(later: FeatureConfig) -> Self {
        FeatureMemo {
            map: Mutex::default(),
            hand_over: Some(later),
        }
    }

    /// What a stage extracting with `cfg` should extract in its pass: `cfg`, then the later
    /// stage's settings where they differ.
    pub fn wanted(&self, cfg: &FeatureConfig) -> Vec<FeatureConfig> {
        let mut v = vec![*cfg];
        v.extend(self.hand_over.filter(|h| h != cfg));
        v
    }

    /// Stores the features of `name`, extracted with `cfg` (replacing earlier ones with `cfg`).
    pub fn put(&self, name: &str, cfg: &FeatureConfig, f: Arc<Features>) {
        let mut m = self.lock();
        let list = m.entry(name.to_string()).or_default();
        list.retain(|(c, _)| c != cfg);
        list.push((*cfg, f));
    }

    /// Stores what one pass extracted for `name` with [`FeatureMemo::wanted`]`(cfg)`, except the
    /// features with `cfg` itself, which the caller uses now (unless a later stage wants them
    /// too). Returns those.
    pub fn put_pass(
        &self,
        name: &str,
        cfgs: &[FeatureConfig],
        feats: Vec<Features>,
    ) -> Arc<Features> {
        let mut now = None;
        for (i, (c, f)) in cfgs.iter().zip(feats).enumerate() {
            let f = Arc::new(f);
            if i == 0 {
                now = Some(f.clone());
                if self.hand_over.as_ref() != Some(c) {
                    continue;
                }
            }
            self.put(name, c, f);
        }
        now.unwrap_or_default()
    }

    /// Takes out the features of `name` if they were extracted with exactly `cfg`; `None` for
    /// another image or other settings.
    pub fn take(&self, name: &str, cfg: &FeatureConfig) -> Option<Arc<Features>> {
        let mut m = self.lock();
        let list = m.get_mut(name)?;
        let at = list.iter().position(|(c, _)| c == cfg)?;
        let (_, f) = list.swap_remove(at);
        if list.is_empty() {
            m.remove(name);
        }
        Some(f)
    }

    /// The features of `name` with `cfg` for a stage that uses them now: taken out, or left in
    /// place when the later stage wants the same settings.
    pub fn use_now(&self, name: &str, cfg: &FeatureConfig) -> Option<Arc<Features>> {
        let f = self.take(name, cfg)?;
        if self.hand_over.as_ref() == Some(cfg) {
            self.put(name, cfg, f.clone());
        }
        Some(f)
    }

    /// Number of entries held.
    pub fn len(&self) -> usize {
        self.lock().values().map(Vec::len).sum()
    }

    /// True when nothing is held.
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
        let memo = FeatureMemo::new();
        let cfg = FeatureConfig::default();
        let up = FeatureConfig {
            upsample: true,
            ..cfg
        };
        memo.put("a.jpg", &cfg, Arc::new(Features::default()));
        assert!(
            memo.take("a.jpg", &up).is_none(),
            "other settings: no hand-over"
        );
        assert!(memo.take("b.jpg", &cfg).is_none());
        assert!(memo.take("a.jpg", &cfg).is_some());
        assert!(memo.is_empty(), "taken out once used");
    }

    #[test]
    fn a_pass_leaves_the_later_stages_features() {
        let own = FeatureConfig::default();
        let up = FeatureConfig {
            upsample: true,
            ..own
        };
        let feats = |n: u32| Features {
            width: n,
            ..Features::default()
        };
        let memo = FeatureMemo::handing_over(up);
        let cfgs = memo.wanted(&own);
        assert_eq!(cfgs, vec![own, up]);
        let now = memo.put_pass("a.jpg", &cfgs, vec![feats(1), feats(2)]);
        assert_eq!(now.width, 1);
        assert!(memo.take("a.jpg", &own).is_none(), "used now, not kept");
        assert_eq!(memo.take("a.jpg", &up).map(|f| f.width), Some(2));
        // The later stage wants the same settings: they are used now and kept.
        let same = FeatureMemo::handing_over(own);
        let cfgs = same.wanted(&own);
        assert_eq!(cfgs, vec![own]);
        same.put_pass("b.jpg", &cfgs, vec![feats(3)]);
        assert_eq!(same.use_now("b.jpg", &own).map(|f| f.width), Some(3));
        assert_eq!(
            same.take("b.jpg", &own).map(|f| f.width),
            Some(3),
            "kept by use_now"
        );
        memo.put("c.jpg", &own, Arc::new(feats(5)));
        assert!(memo.use_now("c.jpg", &own).is_some());
        assert!(
            memo.take("c.jpg", &own).is_none(),
            "not wanted later: taken out"
        );
        // Nothing handed over: a plain memo keeps nothing of a pass.
        let plain = FeatureMemo::new();
        plain.put_pass("c.jpg", &plain.wanted(&own), vec![feats(4)]);
        assert!(plain.is_empty());
    }
}
