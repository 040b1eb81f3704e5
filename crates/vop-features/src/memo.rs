//! Features held in memory between two stages of one run, so that a photo is not run through the
//! detector twice: the bag-of-words vocabulary sample → the embedding pass, and in `vop pairs`
//! the embedding pass → verification, which wants features with its own settings
//! ([`FeatureMemo::handing_over`]): the embedding pass extracts those in the same pass
//! ([`crate::detect::extract_many`]) and leaves them here.
//!
//! Entries are keyed by image name *and* feature settings: a stage asks for the settings it
//! needs and gets nothing when the features were made differently, so no caller compares settings.
//! Every entry is taken out once used. With a [`Spill`] ([`FeatureMemo::with_spill`]) the
//! handed-over features stay within its budget: past it they wait on disk.

use crate::detect::{FeatureConfig, Features};
use crate::spill::{feature_bytes, Spill};
use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};

/// Where one entry's features are.
#[derive(Debug)]
enum Held {
    Memory(Arc<Features>),
    /// In the spill folder, under the image's name.
    Spilled,
}

type Entries = HashMap<String, Vec<(FeatureConfig, Held)>>;

/// A thread-safe map from image name and settings to the features extracted for them.
#[derive(Debug, Default)]
pub struct FeatureMemo {
    map: Mutex<Entries>,
    hand_over: Option<FeatureConfig>,
    spill: Option<Arc<Spill>>,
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
            hand_over: Some(later),
            ..Self::default()
        }
    }

    /// Keeps the handed-over features within `spill`'s budget, writing the rest there.
    pub fn with_spill(mut self, spill: Arc<Spill>) -> Self {
        self.spill = Some(spill);
        self
    }

    /// What a stage extracting with `cfg` should extract in its pass: `cfg`, then the later
    /// stage's settings where they differ.
    pub fn wanted(&self, cfg: &FeatureConfig) -> Vec<FeatureConfig> {
        let mut v = vec![*cfg];
        v.extend(self.hand_over.filter(|h| h != cfg));
        v
    }

    /// The spill that bounds the handed-over features, when `cfg` is theirs.
    fn spill_for(&self, cfg: &FeatureConfig) -> Option<&Spill> {
        self.spill
            .as_deref()
            .filter(|_| self.hand_over.as_ref() == Some(cfg))
    }

    /// Gives back the budget of an entry leaving the memo.
    fn release(&self, cfg: &FeatureConfig, held: &Held) {
        if let (Some(s), Held::Memory(f)) = (self.spill_for(cfg), held) {
            s.budget().give_back(feature_bytes(f));
        }
    }

    /// Stores the features of `name`, extracted with `cfg` (replacing earlier ones with `cfg`).
    pub fn put(&self, name: &str, cfg: &FeatureConfig, f: Arc<Features>) {
        let held = match self.spill_for(cfg) {
            Some(s) if !s.budget().try_take(feature_bytes(&f)) => match s.write(name, &f, None) {
                Ok(()) => Held::Spilled,
                Err(e) => {
                    // Kept in memory: a full disk costs memory, not the run.
                    tracing::warn!("{name}: features not spilled: {e}");
                    s.budget().take(feature_bytes(&f));
                    Held::Memory(f)
                }
            },
            _ => Held::Memory(f),
        };
        let mut m = self.lock();
        let list = m.entry(name.to_string()).or_default();
        if let Some(at) = list.iter().position(|(c, _)| c == cfg) {
            let (c, old) = list.swap_remove(at);
            self.release(&c, &old);
        }
        list.push((*cfg, held));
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
    /// another image or other settings (or spilled features that cannot be read back: logged,
    /// and the caller extracts them again).
    pub fn take(&self, name: &str, cfg: &FeatureConfig) -> Option<Arc<Features>> {
        let held = {
            let mut m = self.lock();
            let list = m.get_mut(name)?;
            let at = list.iter().position(|(c, _)| c == cfg)?;
            let (_, held) = list.swap_remove(at);
            if list.is_empty() {
                m.remove(name);
            }
            held
        };
        self.release(cfg, &held);
        match held {
            Held::Memory(f) => Some(f),
            Held::Spilled => match self.spill.as_ref()?.read(name)? {
                Ok((f, _)) => Some(Arc::new(f)),
                Err(e) => {
                    tracing::warn!("{name}: spilled features lost, extracting again: {e}");
                    None
                }
            },
        }
    }

    /// True when the memo holds features of `name` made with `cfg`.
    pub fn has(&self, name: &str, cfg: &FeatureConfig) -> bool {
        self.lock()
            .get(name)
            .is_some_and(|l| l.iter().any(|(c, _)| c == cfg))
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

    /// Number of entries held (in memory or spilled).
    pub fn len(&self) -> usize {
        self.lock().values().map(Vec::len).sum()
    }

    /// Number of entries that wait in the spill folder.
    pub fn spilled(&self) -> usize {
        self.lock()
            .values()
            .flatten()
            .filter(|(_, h)| matches!(h, Held::Spilled))
            .count()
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

    #[test]
    fn past_the_budget_hand_overs_wait_on_disk_and_come_back_exactly() {
        use crate::spill::{bytes_for_keypoints, Budget};
        use crate::{Keypoint, DESC_DIM};
        let own = FeatureConfig::default();
        let up = FeatureConfig {
            upsample: true,
            ..own
        };
        let feats = |n: usize| Features {
            keypoints: vec![
                Keypoint {
                    x: 1.0,
                    y: 2.0,
                    scale: 3.0,
                    orientation: 0.0,
                    response: 1.0,
                };
                n
            ],
            descriptors: (0..n * DESC_DIM).map(|i| i as f32 * 0.5).collect(),
            width: n as u32,
            height: 1,
        };
        let parent = tempfile::tempdir().unwrap();
        let budget = Arc::new(Budget::new(bytes_for_keypoints(3)));
        let spill = Arc::new(Spill::new(Some(parent.path()), budget.clone()));
        let memo = FeatureMemo::handing_over(up).with_spill(spill.clone());
        memo.put("a.jpg", &up, Arc::new(feats(2)));
        memo.put("b.jpg", &up, Arc::new(feats(2)));
        memo.put("big.jpg", &own, Arc::new(feats(50)));
        assert_eq!(memo.spilled(), 1, "b does not fit beside a");
        assert!(spill.holds("b.jpg") && !spill.holds("a.jpg"));
        assert!(
            !spill.holds("big.jpg"),
            "the embedder's own features are not bounded"
        );
        assert_eq!(budget.held(), bytes_for_keypoints(2));
        let b = memo.take("b.jpg", &up).unwrap();
        assert_eq!(b.descriptors, feats(2).descriptors);
        assert_eq!(memo.take("a.jpg", &up).map(|f| f.width), Some(2));
        assert_eq!(budget.held(), 0, "taken out: the budget is free again");
        assert!(memo.has("big.jpg", &own) && !memo.has("big.jpg", &up));
    }
}
