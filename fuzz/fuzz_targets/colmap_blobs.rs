//! COLMAP's keypoint and descriptor blobs as read from a database: shapes and bytes both come
//! from the file, so both are fuzzed. Also the pair-id codec.
#![no_main]
use libfuzzer_sys::fuzz_target;

fn i64_at(d: &[u8], k: usize) -> i64 {
    let mut b = [0u8; 8];
    for (i, x) in b.iter_mut().enumerate() {
        *x = d.get(k * 8 + i).copied().unwrap_or(0);
    }
    // Mostly small shapes (so the byte counts can match), sometimes anything.
    let v = i64::from_le_bytes(b);
    if b[7] & 0x80 == 0 {
        v % 64
    } else {
        v
    }
}

fuzz_target!(|data: &[u8]| {
    let (rows, cols, drows, dcols) = (
        i64_at(data, 0),
        i64_at(data, 1),
        i64_at(data, 2),
        i64_at(data, 3),
    );
    let rest = data.get(32..).unwrap_or(&[]);
    let split = rest
        .first()
        .map_or(0, |&b| usize::from(b) * rest.len() / 256);
    let (kp, desc) = rest.split_at(split);
    if let Ok(f) = vop_features::colmap_db::decode_features(rows, cols, kp, drows, dcols, desc) {
        assert_eq!(f.descriptors.len(), f.keypoints.len() * 128);
    }
    // COLMAP image ids lie in 1..2^31 - 1 (kMaxNumImages).
    let a = 1 + i64_at(data, 4).rem_euclid(2_147_483_646);
    let b = 1 + i64_at(data, 5).rem_euclid(2_147_483_646);
    let (id, _) = vop_features::colmap_db::pair_id(a, b);
    let (x, y) = vop_features::colmap_db::image_ids(id);
    assert_eq!((x, y), (a.min(b), a.max(b)));
});
