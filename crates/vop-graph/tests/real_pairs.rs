//! The built-in verifier on real fixture photos: an overlapping pair verifies, a pair of two
//! different scenes does not.

// Test helpers may unwrap, as the tests themselves do (clippy.toml): a panic fails the test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use vop_graph::verify::{BuiltinVerifier, Verifier, VerifyConfig};

#[test]
fn overlapping_pair_verifies_and_unrelated_pair_fails() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures");
    let paths = vec![
        root.join("sacre_coeur/93341989_396310999.jpg"),
        root.join("sacre_coeur/71295362_4051449754.jpg"),
        root.join("fountain/0005.jpg"),
    ];
    let v = BuiltinVerifier::new(paths, None, VerifyConfig::default());
    let good = v.verify(0, 1, 1).unwrap();
    assert!(
        good.inliers > 10,
        "overlapping pair: {} inliers of {} tentative",
        good.inliers,
        good.tentative
    );
    assert!(good.f.is_some());
    let bad = v.verify(0, 2, 1).unwrap();
    // vop's default rule is > 15 inliers: with only ~30 tentative matches, a fundamental matrix fitted to
    // unrelated photos reaches 10–11 inliers by chance (measured on this very pair), so the
    // paper's > 10 would accept it.
    assert!(
        bad.inliers <= 15,
        "different scenes: {} inliers of {} tentative",
        bad.inliers,
        bad.tentative
    );
    // Deterministic per (pair, seed).
    assert_eq!(v.verify(0, 1, 1).unwrap(), good);
}

#[test]
fn disk_feature_cache_gives_identical_results_and_is_used() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures");
    let paths = vec![
        root.join("fountain/0003.jpg"),
        root.join("fountain/0004.jpg"),
    ];
    let d = tempfile::tempdir().unwrap();
    let cfg = VerifyConfig::default();
    let cache = || vop_features::cache::FeatureCache::new(d.path(), &cfg.features).unwrap();
    let plain = BuiltinVerifier::new(paths.clone(), None, cfg)
        .verify(0, 1, 3)
        .unwrap();
    let first = BuiltinVerifier::new(paths.clone(), None, cfg).with_disk_cache(cache());
    assert_eq!(first.verify(0, 1, 3).unwrap(), plain);
    assert_eq!(first.disk_hits(), 0);
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 2);
    let second = BuiltinVerifier::new(paths, None, cfg).with_disk_cache(cache());
    assert_eq!(second.verify(0, 1, 3).unwrap(), plain);
    assert_eq!(
        second.disk_hits(),
        2,
        "both images must come from the cache"
    );
    assert!(plain.inliers > 15, "{} inliers", plain.inliers);
}
