//! The one error type of the exporters.

/// Everything that can go wrong while exporting.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// Writing a file failed, or a name cannot be expressed.
    #[error(transparent)]
    Score(#[from] vop_score::ScoreError),
    /// The COLMAP database is unusable (other schema, locked, missing images).
    #[error("{path}: {reason}")]
    Database {
        /// The database.
        path: String,
        /// Why.
        reason: String,
    },
    /// The rerun sink failed.
    #[error("rerun: {0}")]
    Rerun(String),
}

/// Result alias of this crate.
pub type Result<T, E = ExportError> = std::result::Result<T, E>;
