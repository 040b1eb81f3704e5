//! # vop-score — which images overlap?
//!
//! The overlap scorer of vop, after "Breaking the Frame: Visual Place Recognition by Overlap
//! Prediction" (VOP, WACV 2025). An image becomes 16×16 = 256 L2-normalised patch embeddings plus one
//! global descriptor ([`embed`]). The embeddings of a collection are stored in a versioned,
//! checksummed, memory-mapped [`index`]. Retrieval ([`retrieve`]) shortlists database images by their
//! global descriptors, finds every database patch within a similarity radius of each query patch
//! ([`search`], with [`sparse`] for mostly-zero patches), and lets the patches vote with TF-IDF weights ([`vote`]).
//!
//! The data path is strictly one way: images (`vop-io`) → [`preprocess`] → [`embed`] → [`index`] →
//! [`retrieve`] → [`candidates`]. The default embedder ([`bow`]) is built from the local features of
//! `vop-features`; nothing here knows about geometry, which lives in `vop-graph`.

pub mod bow;
pub mod builtin;
pub mod candidates;
pub mod config;
pub mod embed;
pub mod error;
pub mod gps;
pub mod histogram;
pub mod import;
pub mod index;
pub mod indexer;
mod npy;
#[cfg(feature = "onnx")]
pub mod onnx;
pub mod pairs_file;
pub mod preprocess;
pub mod resample;
pub mod retrieve;
pub mod search;
pub mod sparse;
pub mod stats;
#[cfg(any(test, feature = "synthetic"))]
pub mod synthetic;
pub mod torch_perm;
pub mod vote;

pub use embed::{Embedder, EmbedderId, Embedding};
pub use error::ScoreError;

/// Patches per side of the VOP grid (224 px input / 14 px patches).
pub const GRID: usize = 16;
/// Patches per image.
pub const PATCHES: usize = GRID * GRID;
