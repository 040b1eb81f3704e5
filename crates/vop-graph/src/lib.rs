//! # vop-graph — verify only the edges that grow the reconstruction
//!
//! Turns ranked candidate pairs (from `vop-score`) into a verified, connected pose graph while
//! running as few RANSACs as possible ([`builder`]), with a start pair for COLMAP's mapper in
//! every scene ([`init_pair`]). Verification is a small trait ([`verify`], one file per verifier)
//! over the local features of `vop-features`: seeded RANSAC with local optimisation and SPRT
//! ([`ransac`]) on the 7-point fundamental matrix ([`geometry`]) or, with known focal lengths, the
//! 5-point essential matrix ([`essential`]); the relative pose and triangulation angle of each
//! verified pair ([`pose`]). Every verification can be saved and replayed ([`geometry_file`]),
//! or made elsewhere and handed back complete ([`verified_file`]), so any scheduler can run the
//! verification rounds.

pub mod builder;
pub mod config;
mod densify;
pub mod edges;
pub mod error;
pub mod essential;
pub mod geometry;
pub mod geometry_file;
pub mod init_pair;
pub mod pose;
pub mod ransac;
pub mod result;
#[cfg(any(test, feature = "synthetic"))]
pub mod synthetic;
pub mod verifications;
pub mod verify;

pub use builder::{build, build_in, BuildResult, BuilderConfig};
pub use error::{GraphError, VerifyFailure};
pub use verifications::Verifications;
pub use verify::verified_file;
pub use verify::{Verification, Verifier};
