//! The built-in verifier on real fixture photos: an overlapping pair verifies, a pair of two
//! different scenes does not.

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
    // vop's default rule is > 15 inliers: with only ~30 tentative matches, an 8-point F fitted to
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
