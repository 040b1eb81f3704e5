//! # vop-export — hand the pair graph to the tools that reconstruct
//!
//! - [`pairs`]: which pairs of a run go into the hloc / COLMAP `matches_importer` pairs file
//!   (the format is `vop_score::pairs_file`).
//! - [`colmap_db`]: which verified matches and two-view geometries go into a COLMAP `database.db`,
//!   either added to one that COLMAP's extractor filled, or a complete database from vop's own
//!   features (the database format is `vop_features::colmap_db`).
//! - [`report`]: the versioned JSON report of a run.
//! - [`mapper`]: the `colmap mapper` / pycolmap settings that start a scene COLMAP's default
//!   initial-pair rule cannot start.
//! - `rerun` (feature `rerun`): the graph growth as a rerun recording or live stream.
//!
//! Exporters consume `vop-graph` results and never feed back into scoring or building.

pub mod colmap_db;
pub mod error;
pub mod mapper;
pub mod pairs;
pub mod report;
#[cfg(feature = "rerun")]
pub mod rerun_log;
pub mod scenes;
pub mod viewer;

pub use error::ExportError;
