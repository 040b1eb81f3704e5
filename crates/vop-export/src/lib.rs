//! # vop-export — hand the pair graph to the tools that reconstruct
//!
//! - [`pairs`]: hloc and COLMAP `matches_importer` pairs files (and readers for them).
//! - [`colmap_db`]: verified matches and two-view geometries in a COLMAP `database.db`, either
//!   added to one that COLMAP's extractor filled, or a complete database from vop's own features.
//! - [`report`]: the versioned JSON report of a run.
//! - `rerun` (feature `rerun`): the graph growth as a rerun recording or live stream.
//!
//! Exporters consume `vop-graph` results and never feed back into scoring or building.

pub mod colmap_db;
pub mod error;
pub mod pairs;
pub mod report;
#[cfg(feature = "rerun")]
pub mod rerun_log;

pub use error::ExportError;
