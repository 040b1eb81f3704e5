//! # vop-graph — verify only the edges that grow the reconstruction
//!
//! Turns ranked candidate pairs (from `vop-score`) into a verified, connected pose graph while
//! running as few RANSACs as possible ([`builder`]). Verification is a small trait ([`verify`])
//! with a pure-Rust feature pipeline behind it: DoG keypoints and SIFT-like descriptors
//! ([`features`]), mutual ratio-test matching ([`matching`]), and seeded RANSAC with local
//! optimisation and SPRT ([`ransac`]) on the 7-point fundamental matrix ([`geometry`])
//! or, with known focal lengths, the 5-point essential matrix ([`essential`]). Features can be
//! cached on disk ([`feature_cache`]).

pub mod builder;
pub mod error;
pub use vop_score::features;
pub mod essential;
pub mod feature_cache;
pub mod geometry;
pub mod init_pair;
pub mod matching;
pub mod pose;
pub mod ransac;
pub mod verify;

pub use builder::{build, BuildResult, BuilderConfig};
pub use error::GraphError;
pub use verify::{Verification, Verifier};
