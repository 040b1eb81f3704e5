//! # vop-features — local features, wherever they come from
//!
//! Keypoints and descriptors are used twice in vop: the default embedder (`bow`, in vop-score)
//! turns them into visual words, and the verifier (vop-graph) matches them. Both use this crate:
//! - [`detect`]: a DoG scale-space detector with SIFT-style 128-d descriptors, in pure Rust.
//! - [`matching`]: mutual nearest neighbours with Lowe's ratio test ([`kernels`]: the dot product
//!   it shares with patch search, and patch search's opt-in 16-bit integer kernel).
//! - [`cache`]: features on disk, keyed by image bytes and settings.
//! - [`memo`]: features in memory between two stages of one run, keyed by name and settings.
//! - [`spill`]: the run's memory budget for features, and the folder that takes what exceeds it.
//! - [`hloc`]: features another tool extracted, in hloc's layout, in vop's convention.
//! - [`colmap_db`]: COLMAP's `database.db`: its schema, keypoint/descriptor/match blobs, read and
//!   written side by side.

pub mod cache;
pub mod colmap_db;
pub mod detect;
pub mod error;
pub mod heap;
pub mod hloc;
pub mod kernels;
pub mod matching;
pub mod memo;
pub mod spill;

pub use detect::{
    extract, extract_many, FeatureConfig, Features, Keypoint, DESC_DIM, EXTRACTOR_REVISION,
};
pub use error::FeatureError;
pub use memo::FeatureMemo;
pub use spill::{Budget, Spill};
