//! # vop-fuzz — every reader of an untrusted file, on arbitrary bytes
//!
//! Each target feeds bytes to one of vop's readers and checks what a reader may promise: no
//! panic, an error rather than a huge allocation, and, where the input is accepted, a result whose
//! parts fit together. The same functions run two ways:
//! - under libFuzzer with coverage (`fuzz/`, cargo-fuzz on a nightly toolchain), and
//! - in the stable test suite (`tests/corpus.rs`): seeds written by vop's own writers, then
//!   seeded mutations of them, under an allocator that records the peak (docs/reliability.md).
//!
//! A target panics only when a reader broke its promise; that is the finding.

use std::io::Write;
use std::path::Path;

/// The three names the position-indexed readers are given.
pub const NAMES: [&str; 3] = ["a.jpg", "b.jpg", "c.jpg"];

fn names() -> Vec<String> {
    NAMES.map(String::from).to_vec()
}

/// A fuzz target: one reader on arbitrary bytes; whether the reader accepted them (so that a
/// harness can check its seeds are valid inputs, and count the mutants that got through).
pub type Target = fn(&[u8]) -> bool;

/// Every target, by the name of its `fuzz/` binary.
pub const TARGETS: &[(&str, Target)] = &[
    ("index_reader", index_reader),
    ("pairs_reader", pairs_reader),
    ("colmap_blobs", colmap_blobs),
    ("npz_import", npz_import),
    ("verified_parts", verified_parts),
    ("positions_json", positions_json),
    ("pose_prior_csv", pose_prior_csv),
    ("feature_cache", feature_cache),
    ("exif_gps", exif_gps),
];

/// The index reader (`vop_score::index::validate`). Half the inputs get a valid BLAKE3 trailer
/// appended, so that the header and section checks behind the checksum are reached.
pub fn index_reader(data: &[u8]) -> bool {
    let path = Path::new("fuzz.vopi");
    let as_given = vop_score::index::validate(path, data).is_ok();
    let mut fixed = data.to_vec();
    fixed.extend_from_slice(blake3::hash(data).as_bytes());
    if let Ok(layout) = vop_score::index::validate(path, &fixed) {
        // Whatever validated must be addressable.
        assert!(layout.patches.end <= fixed.len() && layout.globals.end <= fixed.len());
        assert!(layout.sparse.end <= fixed.len());
    }
    as_given
}

/// The candidates / hloc / COLMAP pairs reader and the geometry (replay) file reader.
pub fn pairs_reader(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let parsed = vop_score::candidates::CandidateList::parse(text, "fuzz.txt");
    let accepted = parsed.is_ok();
    if let Ok(list) = parsed {
        for c in &list.pairs {
            assert!(c.query < list.names.len() && c.db < list.names.len());
        }
        if let Ok(records) = vop_graph::geometry_file::parse(text, "fuzz.txt", &list.names) {
            for &(a, b) in records.keys() {
                assert!(a <= b && b < list.names.len());
            }
        }
    }
    let _ = vop_graph::geometry_file::parse(text, "fuzz.txt", &names());
    accepted
}

fn i64_at(d: &[u8], k: usize) -> i64 {
    let mut b = [0u8; 8];
    for (i, x) in b.iter_mut().enumerate() {
        *x = d.get(k * 8 + i).copied().unwrap_or(0);
    }
    // Mostly small shapes (so the byte counts can match; 128 descriptor columns included),
    // sometimes anything.
    let v = i64::from_le_bytes(b);
    if b[7] & 0x80 == 0 {
        v % 256
    } else {
        v
    }
}

/// COLMAP's keypoint and descriptor blobs as read from a database (shapes and bytes both come
/// from the file), and the pair-id codec.
pub fn colmap_blobs(data: &[u8]) -> bool {
    let (rows, cols, drows, dcols) = (
        i64_at(data, 0),
        i64_at(data, 1),
        i64_at(data, 2),
        i64_at(data, 3),
    );
    // Bytes 0..32: the four shapes; 32..48: two image ids; 48: where the keypoint blob ends in
    // the rest (as a fraction of 256); then the blobs.
    let rest = data.get(49..).unwrap_or(&[]);
    let split = data
        .get(48)
        .map_or(0, |&b| usize::from(b) * rest.len() / 256);
    let (kp, desc) = rest.split_at(split);
    let decoded = vop_features::colmap_db::decode_features(rows, cols, kp, drows, dcols, desc);
    let accepted = decoded.is_ok();
    if let Ok(f) = decoded {
        assert_eq!(f.descriptors.len(), f.keypoints.len() * 128);
    }
    // COLMAP image ids lie in 1..2^31 - 1 (kMaxNumImages).
    let a = 1 + i64_at(data, 4).rem_euclid(2_147_483_646);
    let b = 1 + i64_at(data, 5).rem_euclid(2_147_483_646);
    let (id, _) = vop_features::colmap_db::pair_id(a, b);
    assert_eq!(vop_features::colmap_db::image_ids(id), (a.min(b), a.max(b)));
    accepted
}

/// `data` as a file named `name` in a fresh temporary folder, for the readers that take a path.
fn with_file(name: &str, data: &[u8], read: impl FnOnce(&Path) -> bool) -> bool {
    let Ok(dir) = tempfile::tempdir() else {
        return false;
    };
    let path = dir.path().join(name);
    let written = std::fs::File::create(&path).and_then(|mut f| f.write_all(data));
    written.is_ok() && read(&path)
}

/// The `.npz` embeddings importer (numpy's zip of `.npy` arrays: names, patches, global).
pub fn npz_import(data: &[u8]) -> bool {
    with_file("e.npz", data, |p| {
        let Ok(e) = vop_score::import::read_npz(p) else {
            return false;
        };
        let n = e.names.len();
        assert_eq!(e.patches.len(), n * vop_score::PATCHES * e.dim);
        assert_eq!(e.globals.len(), n * e.global_dim);
        true
    })
}

/// A verified-pairs part (`.jsonl` of `vop verify`), against three names.
pub fn verified_parts(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let Ok(f) = vop_graph::verified_file::parse(text, "fuzz.jsonl", &names()) else {
        return false;
    };
    for &(a, b) in f.records.keys() {
        assert!(a <= b && b < NAMES.len());
    }
    true
}

/// The positions file (`--positions`, JSON), for three names.
pub fn positions_json(data: &[u8]) -> bool {
    with_file("positions.json", data, |p| {
        let Ok(pos) = vop_score::gps::read_positions(p, &names()) else {
            return false;
        };
        assert_eq!(pos.local.len(), NAMES.len());
        assert_eq!(pos.geo.len(), NAMES.len());
        assert_eq!(pos.source.len(), NAMES.len());
        true
    })
}

/// The pose-prior CSV (`--pose-prior`).
pub fn pose_prior_csv(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let Ok(prior) = vop_score::gps::read_pose_prior(text, "fuzz.csv") else {
        return false;
    };
    for v in prior.values() {
        assert!(v.iter().all(|x| x.is_finite()));
    }
    true
}

/// A feature-cache entry (`--feature-cache`): damage must be a miss, never a panic.
pub fn feature_cache(data: &[u8]) -> bool {
    let Ok((f, _)) = vop_features::cache::decode(data) else {
        return false;
    };
    assert_eq!(
        f.descriptors.len(),
        f.keypoints.len() * vop_features::detect::DESC_DIM
    );
    true
}

/// The EXIF GPS reader, on a photo's bytes.
pub fn exif_gps(data: &[u8]) -> bool {
    let Some(g) = vop_score::gps::exif_gps(data) else {
        return false;
    };
    assert!(g.lat_deg.is_finite() && g.lon_deg.is_finite() && g.alt_m.is_finite());
    true
}
