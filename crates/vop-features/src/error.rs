//! The one error type of local features.

use vop_io::ErrorKind;

/// Everything that can go wrong while caching features or reading/writing a COLMAP database.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FeatureError {
    /// A file could not be read or written.
    #[error(transparent)]
    Io(#[from] vop_io::IoError),
    /// The feature cache folder cannot be used.
    #[error("{path}: feature cache: {reason}")]
    Cache {
        /// The folder.
        path: String,
        /// Why.
        reason: String,
    },
    /// A COLMAP database could not be read (missing, other schema, damaged blobs, unknown image).
    #[error("{path}: {reason}")]
    DatabaseRead {
        /// The database.
        path: String,
        /// Why.
        reason: String,
    },
    /// A COLMAP database could not be written (locked, read-only, disk full).
    #[error("{path}: {reason}")]
    DatabaseWrite {
        /// The database.
        path: String,
        /// Why.
        reason: String,
    },
}

impl FeatureError {
    /// What kind of failure this is.
    pub fn kind(&self) -> ErrorKind {
        match self {
            FeatureError::Io(e) => e.kind(),
            FeatureError::DatabaseRead { .. } => ErrorKind::Input,
            FeatureError::Cache { .. } | FeatureError::DatabaseWrite { .. } => ErrorKind::Output,
        }
    }
}

/// Result alias of this crate.
pub type Result<T, E = FeatureError> = std::result::Result<T, E>;
