//! Every verification a build made, by unordered pair, within a memory budget.
//!
//! A verified edge carries its inlier matches and each inlier's triangulation angle: 12 bytes per
//! inlier, about 14 kB per edge on COLMAP's 8 192 keypoints (0.5 GiB at 10 000 photos, 5 GiB at
//! 10⁵, docs/scale.md). The builder needs them only for the initial-pair search and the exports
//! only for the edges they write, so past the budget they wait in an unnamed temporary file and
//! are read back when asked for; the rest of each verification (counts, models, pose) stays in
//! memory. Values are stored exactly, so a build that spills gives the same bits as one that does
//! not, and the order of insertion alone decides what spills.

use crate::error::{GraphError, Result, VerifyFailure};
use crate::verify::Verification;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fmt;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};
use vop_io::IoError;

/// A pair's key: image positions (lo, hi).
pub type Key = (usize, usize);

/// One pair's verification, or why it failed.
pub type Entry = std::result::Result<Verification, VerifyFailure>;

/// Bytes an entry's matches and per-point angles take.
fn payload_bytes(e: &Entry) -> usize {
    match e {
        Ok(v) => {
            v.inlier_matches.len() * 8 + v.pose.as_ref().map_or(0, |p| p.point_angles_deg.len() * 4)
        }
        Err(_) => 0,
    }
}

/// Every verification of a build, by unordered pair (lo, hi), the matches of those past the
/// budget in a temporary file. [`Verifications::default`] holds everything in memory.
#[derive(Clone)]
pub struct Verifications {
    map: BTreeMap<Key, Stored>,
    limit: usize,
    held: usize,
    spill: Option<Arc<SpillFile>>,
    /// Where the file goes, made on the first entry past the budget.
    parent: Option<PathBuf>,
}

#[derive(Clone)]
enum Stored {
    Resident(Entry),
    /// The verification with empty matches and angles; theirs at `at` in the file.
    Spilled {
        head: Verification,
        file: Arc<SpillFile>,
        at: u64,
        matches: usize,
        angles: usize,
    },
}

impl Stored {
    /// [`Verifications::head`] of this entry.
    fn head(&self) -> Cow<'_, Entry> {
        match self {
            Stored::Resident(e) => Cow::Borrowed(e),
            Stored::Spilled { head, .. } => Cow::Owned(Ok(head.clone())),
        }
    }
}

/// The temporary file spilled matches wait in: unnamed where the system allows, removed when the
/// last copy of the store is dropped, appended to by any of them. Reads and writes are positioned
/// (`pread`/`pwrite`), so the export's parallel readers never wait for each other; only an
/// append takes the lock, for the end offset.
struct SpillFile {
    parent: PathBuf,
    file: File,
    end: Mutex<u64>,
}

/// Reads `buf.len()` bytes at `at` without moving a shared cursor.
#[cfg(unix)]
fn read_at(f: &File, buf: &mut [u8], at: u64) -> std::io::Result<()> {
    std::os::unix::fs::FileExt::read_exact_at(f, buf, at)
}

/// Writes `buf` at `at` without moving a shared cursor.
#[cfg(unix)]
fn write_at(f: &File, buf: &[u8], at: u64) -> std::io::Result<()> {
    std::os::unix::fs::FileExt::write_all_at(f, buf, at)
}

#[cfg(windows)]
fn read_at(f: &File, mut buf: &mut [u8], mut at: u64) -> std::io::Result<()> {
    use std::os::windows::fs::FileExt;
    while !buf.is_empty() {
        let n = f.seek_read(buf, at)?;
        if n == 0 {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        buf = &mut buf[n..];
        at += n as u64;
    }
    Ok(())
}

#[cfg(windows)]
fn write_at(f: &File, mut buf: &[u8], mut at: u64) -> std::io::Result<()> {
    use std::os::windows::fs::FileExt;
    while !buf.is_empty() {
        let n = f.seek_write(buf, at)?;
        if n == 0 {
            return Err(std::io::ErrorKind::WriteZero.into());
        }
        buf = &buf[n..];
        at += n as u64;
    }
    Ok(())
}

impl Default for Verifications {
    fn default() -> Self {
        Verifications {
            map: BTreeMap::new(),
            limit: usize::MAX,
            held: 0,
            spill: None,
            parent: None,
        }
    }
}

impl Verifications {
    /// A store that holds at most `limit` bytes of matches and angles in memory; the rest go to a
    /// temporary file made inside `parent` when first needed.
    pub fn within(limit: usize, parent: &Path) -> Self {
        Verifications {
            limit,
            parent: Some(parent.to_path_buf()),
            ..Verifications::default()
        }
    }

    /// Records pair `k`'s verification, replacing any earlier one. Past the budget its matches go
    /// to the file; where the file cannot be written they stay in memory, with a warning.
    pub fn insert(&mut self, k: Key, e: Entry) {
        if let Some(Stored::Resident(old)) = self.map.remove(&k) {
            self.held -= payload_bytes(&old);
        }
        let bytes = payload_bytes(&e);
        let stored = match e {
            Ok(v) if bytes > 0 && self.held.saturating_add(bytes) > self.limit => {
                match self.write(&v) {
                    Ok(s) => s,
                    Err(err) => {
                        tracing::warn!("verifications: {err}; keeping them in memory");
                        // One warning: no further spill is tried.
                        self.limit = usize::MAX;
                        self.held += bytes;
                        Stored::Resident(Ok(v))
                    }
                }
            }
            e => {
                self.held += bytes;
                Stored::Resident(e)
            }
        };
        self.map.insert(k, stored);
    }

    /// `v`'s matches and angles appended to the file, made now if this is the first.
    fn write(&mut self, v: &Verification) -> Result<Stored> {
        let spill = if let Some(s) = &self.spill {
            s.clone()
        } else {
            let parent = self.parent.clone().unwrap_or_else(std::env::temp_dir);
            let file = tempfile::tempfile_in(&parent).map_err(|e| IoError::write(&parent, e))?;
            tracing::info!(
                "verifications: past {} MiB, their matches wait in a temporary file in {}",
                self.limit >> 20,
                parent.display()
            );
            let s = Arc::new(SpillFile {
                parent,
                file,
                end: Mutex::new(0),
            });
            self.spill = Some(s.clone());
            s
        };
        let angles: &[f32] = v.pose.as_ref().map_or(&[], |p| &p.point_angles_deg);
        let mut buf = Vec::with_capacity(v.inlier_matches.len() * 8 + angles.len() * 4);
        for m in &v.inlier_matches {
            buf.extend_from_slice(&m[0].to_le_bytes());
            buf.extend_from_slice(&m[1].to_le_bytes());
        }
        for a in angles {
            buf.extend_from_slice(&a.to_le_bytes());
        }
        let at = {
            // Reserve the bytes, then write them outside the lock.
            let mut end = spill.end.lock().unwrap_or_else(PoisonError::into_inner);
            let at = *end;
            *end = at + buf.len() as u64;
            at
        };
        write_at(&spill.file, &buf, at)
            .map_err(|e| GraphError::from(IoError::write(&spill.parent, e)))?;
        let mut head = v.clone();
        head.inlier_matches = Vec::new();
        if let Some(p) = head.pose.as_mut() {
            p.point_angles_deg = Vec::new();
        }
        Ok(Stored::Spilled {
            head,
            file: spill.clone(),
            at,
            matches: v.inlier_matches.len(),
            angles: angles.len(),
        })
    }

    /// Pair `k`'s entry without reading the file: where it was spilled, the verification's
    /// `inlier_matches` and its pose's `point_angles_deg` are empty ([`Self::verified`] has them).
    /// Everything else (counts, models, triangulation angle) is there.
    pub fn head(&self, k: &Key) -> Option<Cow<'_, Entry>> {
        self.map.get(k).map(Stored::head)
    }

    /// Pair `k`'s successful verification as [`Self::head`] has it (no file read: matches and
    /// angles empty where spilled); `None` where the pair was not verified or failed.
    pub fn verified_head(&self, k: &Key) -> Option<Cow<'_, Verification>> {
        match self.head(k)? {
            Cow::Borrowed(Ok(v)) => Some(Cow::Borrowed(v)),
            Cow::Owned(Ok(v)) => Some(Cow::Owned(v)),
            _ => None,
        }
    }

    /// Pair `k`'s successful verification, complete (matches read back where they were spilled);
    /// `None` where the pair was not verified or failed.
    pub fn verified(&self, k: &Key) -> Result<Option<Cow<'_, Verification>>, IoError> {
        match self.map.get(k) {
            Some(Stored::Resident(Ok(v))) => Ok(Some(Cow::Borrowed(v))),
            Some(Stored::Spilled {
                head,
                file: spill,
                at,
                matches,
                angles,
            }) => {
                let mut buf = vec![0u8; matches * 8 + angles * 4];
                read_at(&spill.file, &mut buf, *at).map_err(|e| IoError::read(&spill.parent, e))?;
                let word = |i: usize| [buf[i], buf[i + 1], buf[i + 2], buf[i + 3]];
                let mut v = head.clone();
                v.inlier_matches = (0..*matches)
                    .map(|j| {
                        [
                            u32::from_le_bytes(word(8 * j)),
                            u32::from_le_bytes(word(8 * j + 4)),
                        ]
                    })
                    .collect();
                if let Some(p) = v.pose.as_mut() {
                    let base = matches * 8;
                    p.point_angles_deg = (0..*angles)
                        .map(|j| f32::from_le_bytes(word(base + 4 * j)))
                        .collect();
                }
                Ok(Some(Cow::Owned(v)))
            }
            _ => Ok(None),
        }
    }

    /// Whether pair `k` was verified (successfully or not).
    pub fn contains_key(&self, k: &Key) -> bool {
        self.map.contains_key(k)
    }

    /// Number of pairs verified.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    /// True when nothing was verified.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }

    /// Pairs whose matches wait in the file.
    pub fn spilled(&self) -> usize {
        self.map
            .values()
            .filter(|s| matches!(s, Stored::Spilled { .. }))
            .count()
    }

    /// Every pair in key order with its [`Self::head`].
    pub fn heads(&self) -> impl Iterator<Item = (Key, Cow<'_, Entry>)> + '_ {
        self.map.iter().map(|(k, s)| (*k, s.head()))
    }
}

impl fmt::Debug for Verifications {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Verifications")
            .field("pairs", &self.len())
            .field("spilled", &self.spilled())
            .field("held_bytes", &self.held)
            .finish_non_exhaustive()
    }
}

/// Equal when they hold the same pairs with the same complete entries, wherever those are kept.
impl PartialEq for Verifications {
    fn eq(&self, other: &Self) -> bool {
        self.map.len() == other.map.len()
            && self.map.keys().eq(other.map.keys())
            && self.map.keys().all(|k| {
                let full = |s: &Verifications| match s.head(k).as_deref() {
                    Some(Err(e)) => Some(Err(e.clone())),
                    _ => s.verified(k).ok().flatten().map(|v| Ok(v.into_owned())),
                };
                full(self) == full(other)
            })
    }
}

impl FromIterator<(Key, Entry)> for Verifications {
    fn from_iter<I: IntoIterator<Item = (Key, Entry)>>(iter: I) -> Self {
        let mut s = Verifications::default();
        for (k, e) in iter {
            s.insert(k, e);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::TwoViewPose;

    fn verification(n: u32) -> Verification {
        Verification {
            tentative: n as usize + 3,
            inlier_matches: (0..n).map(|i| [i, 7 * i + 1]).collect(),
            inliers: n as usize,
            f: Some([f64::from(n); 9]),
            pose: Some(TwoViewPose {
                tri_angle_deg: 2.5,
                point_angles_deg: (0..n).map(|i| i as f32 / 3.0).collect(),
                ..TwoViewPose::default()
            }),
            ..Verification::default()
        }
    }

    #[test]
    fn parallel_readers_of_spilled_entries_each_get_their_own_bytes() {
        // Positioned reads share no cursor: 8 threads reading 64 spilled entries in different
        // orders each get every entry exactly (a shared seek would hand one thread another's).
        let dir = tempfile::tempdir().unwrap();
        let mut s = Verifications::within(0, dir.path());
        for i in 0..64u32 {
            s.insert((i as usize, 99), Ok(verification(11 + i % 29)));
        }
        assert_eq!(s.spilled(), 64);
        std::thread::scope(|scope| {
            for t in 0..8usize {
                let s = &s;
                scope.spawn(move || {
                    for round in 0..4usize {
                        for k in 0..64usize {
                            let i = (k * (2 * t + 1) + round * 7) % 64;
                            let got = s.verified(&(i, 99)).unwrap().unwrap();
                            assert_eq!(*got, verification(11 + i as u32 % 29), "entry {i}");
                        }
                    }
                });
            }
        });
    }

    #[test]
    fn spilled_entries_read_back_exactly_and_keep_their_heads() {
        let dir = tempfile::tempdir().unwrap();
        // Room for the first entry (40 × 12 bytes) only.
        let mut s = Verifications::within(500, dir.path());
        let mut all = Verifications::default();
        let fail = VerifyFailure {
            kind: vop_io::ErrorKind::Input,
            message: "unreadable".into(),
        };
        for (i, n) in [40u32, 30, 0, 25].into_iter().enumerate() {
            for t in [&mut s, &mut all] {
                t.insert((i, 9), Ok(verification(n)));
            }
        }
        for t in [&mut s, &mut all] {
            t.insert((5, 9), Err(fail.clone()));
        }
        assert_eq!(
            s.spilled(),
            2,
            "the 30- and 25-inlier entries, not the empty one"
        );
        assert_eq!(all.spilled(), 0);
        assert_eq!(s, all);
        let head = s.head(&(1, 9)).unwrap();
        let head = head.as_ref().as_ref().unwrap();
        assert!(head.inlier_matches.is_empty());
        assert_eq!(head.inliers, 30);
        assert_eq!(head.tri_angle_deg(), Some(2.5));
        let full = s.verified(&(1, 9)).unwrap().unwrap();
        assert_eq!(*full, verification(30));
        assert!(matches!(full, Cow::Owned(_)));
        assert!(matches!(
            s.verified(&(0, 9)).unwrap(),
            Some(Cow::Borrowed(_))
        ));
        assert!(
            s.verified(&(5, 9)).unwrap().is_none(),
            "a failure is no verification"
        );
        assert!(s.verified(&(6, 9)).unwrap().is_none());
        // A copy shares the file and appends after what is there.
        let mut c = s.clone();
        c.insert((7, 9), Ok(verification(11)));
        assert_eq!(*c.verified(&(7, 9)).unwrap().unwrap(), verification(11));
        assert_eq!(*s.verified(&(3, 9)).unwrap().unwrap(), verification(25));
        // Replacing an entry frees its share of the budget.
        s.insert((0, 9), Ok(verification(1)));
        s.insert((8, 9), Ok(verification(20)));
        assert!(matches!(
            s.verified(&(8, 9)).unwrap(),
            Some(Cow::Borrowed(_))
        ));
        assert_ne!(s, all);
        // Nothing visible is left in the folder: the file is unnamed or removed.
        drop((s, c));
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn an_unwritable_folder_keeps_them_in_memory() {
        let mut s = Verifications::within(0, Path::new("/nonexistent/vop-spill"));
        s.insert((0, 1), Ok(verification(12)));
        s.insert((1, 2), Ok(verification(13)));
        assert_eq!(s.spilled(), 0);
        assert_eq!(*s.verified(&(1, 2)).unwrap().unwrap(), verification(13));
    }
}
