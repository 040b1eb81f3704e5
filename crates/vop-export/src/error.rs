//! The one error type of the exporters.

use vop_io::ErrorKind;

/// Everything that can go wrong while exporting.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// A file could not be written, or a name cannot be expressed.
    #[error(transparent)]
    Io(#[from] vop_io::IoError),
    /// A pairs or candidates file could not be written.
    #[error(transparent)]
    Score(#[from] vop_score::ScoreError),
    /// The COLMAP database is unusable (other schema, locked, missing images).
    #[error(transparent)]
    Database(#[from] vop_features::FeatureError),
    /// The report could not be serialised.
    #[error("internal error: {0}")]
    Internal(String),
    /// The rerun sink failed.
    #[error("rerun: {0}")]
    Rerun(String),
}

impl ExportError {
    /// What kind of failure this is.
    pub fn kind(&self) -> ErrorKind {
        match self {
            ExportError::Io(e) => e.kind(),
            ExportError::Score(e) => e.kind(),
            ExportError::Database(e) => e.kind(),
            ExportError::Internal(_) => ErrorKind::Internal,
            ExportError::Rerun(_) => ErrorKind::External,
        }
    }
}

/// Result alias of this crate.
pub type Result<T, E = ExportError> = std::result::Result<T, E>;
