//! The verifiers' features in memory: the most recently used images', within the run's
//! [`Budget`]. The builder visits rank 1 of every query, then rank 2, …, so the images it needs
//! next are spread over the whole collection; what is evicted is read back (from the spill folder
//! or COLMAP's database) when asked for again. Which entries are evicted depends on the threads'
//! timing, what a verification gets never does: every read-back gives the same bits.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex, MutexGuard};
use vop_features::spill::feature_bytes;
use vop_features::{Budget, Features};

/// Bytes of an image's features and its decision's subset, counted once when they are the same.
pub(crate) fn held_bytes(all: &Arc<Features>, decide: &Arc<Features>) -> usize {
    let mut b = feature_bytes(all);
    if !Arc::ptr_eq(all, decide) {
        b += feature_bytes(decide);
    }
    b
}

struct Entry<V> {
    value: Arc<V>,
    bytes: usize,
    stamp: u64,
}

struct Inner<V> {
    map: HashMap<usize, Entry<V>>,
    /// Use stamp → image, oldest first.
    order: BTreeMap<u64, usize>,
    clock: u64,
}

/// Images' values, keyed by builder position; bounded by a [`Budget`] when one is given.
pub(crate) struct Recent<V> {
    inner: Mutex<Inner<V>>,
    budget: Option<Arc<Budget>>,
}

impl<V> Recent<V> {
    /// Holds everything (no budget) or the most recently used within `budget`.
    pub fn new(budget: Option<Arc<Budget>>) -> Self {
        Recent {
            inner: Mutex::new(Inner {
                map: HashMap::new(),
                order: BTreeMap::new(),
                clock: 0,
            }),
            budget,
        }
    }

    fn lock(&self) -> MutexGuard<'_, Inner<V>> {
        self.inner
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The value of image `i`, if held (it becomes the most recently used).
    pub fn get(&self, i: usize) -> Option<Arc<V>> {
        let mut g = self.lock();
        g.clock += 1;
        let now = g.clock;
        let e = g.map.get_mut(&i)?;
        let old = std::mem::replace(&mut e.stamp, now);
        let v = e.value.clone();
        g.order.remove(&old);
        g.order.insert(now, i);
        Some(v)
    }

    /// Holds `value` (`bytes` of it) for image `i`, evicting the least recently used others while
    /// the budget is exceeded. Returns what is held for `i` (an earlier value wins: a second
    /// thread that read the same image back meanwhile gets the same bits anyway).
    pub fn insert(&self, i: usize, value: Arc<V>, bytes: usize) -> Arc<V> {
        let mut g = self.lock();
        if let Some(v) = g.map.get(&i).map(|e| e.value.clone()) {
            return v;
        }
        g.clock += 1;
        let stamp = g.clock;
        g.order.insert(stamp, i);
        g.map.insert(
            i,
            Entry {
                value: value.clone(),
                bytes,
                stamp,
            },
        );
        if let Some(b) = &self.budget {
            b.take(bytes);
            while b.over() {
                let Some((&s, &j)) = g.order.iter().next() else {
                    break;
                };
                if j == i {
                    break;
                }
                g.order.remove(&s);
                if let Some(e) = g.map.remove(&j) {
                    b.give_back(e.bytes);
                }
            }
        }
        value
    }

    /// Number of images held.
    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.lock().map.len()
    }
}

impl<V> Drop for Recent<V> {
    fn drop(&mut self) {
        if let Some(b) = &self.budget {
            let held: usize = self.lock().map.values().map(|e| e.bytes).sum();
            b.give_back(held);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_least_recently_used_go_first_and_the_budget_holds() {
        let b = Arc::new(Budget::new(30));
        let r = Recent::new(Some(b.clone()));
        r.insert(0, Arc::new("a"), 10);
        r.insert(1, Arc::new("b"), 10);
        r.insert(2, Arc::new("c"), 10);
        assert!(r.get(0).is_some(), "0 is now the most recent");
        r.insert(3, Arc::new("d"), 10);
        assert!(r.get(1).is_none(), "1 was the least recently used");
        assert!(r.get(0).is_some() && r.get(2).is_some() && r.get(3).is_some());
        assert_eq!(b.held(), 30);
        // One value larger than the budget is still held while it is the newest.
        r.insert(4, Arc::new("huge"), 100);
        assert_eq!(r.len(), 1);
        assert_eq!(*r.get(4).unwrap(), "huge");
        // An image held already keeps its first value.
        assert_eq!(*r.insert(4, Arc::new("other"), 1), "huge");
        drop(r);
        assert_eq!(b.held(), 0, "dropped: the budget is free again");
        let all = Recent::new(None);
        for i in 0..100 {
            all.insert(i, Arc::new(i), 1 << 30);
        }
        assert_eq!(all.len(), 100, "no budget: nothing is evicted");
    }
}
