//! The one error type of the pose-graph builder.

/// Everything that can go wrong while verifying pairs and building the graph.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GraphError {
    /// An image could not be read for feature extraction.
    #[error(transparent)]
    Score(#[from] vop_score::ScoreError),
    /// A COLMAP database could not be read or has an unexpected schema.
    #[error("{path}: {reason}")]
    Database {
        /// The database file.
        path: String,
        /// Why.
        reason: String,
    },
    /// A replay file is malformed.
    #[error("{path}:{line}: {reason}")]
    Replay {
        /// The file.
        path: String,
        /// 1-based line.
        line: usize,
        /// Why.
        reason: String,
    },
    /// An argument is out of range or inconsistent.
    #[error("invalid argument: {0}")]
    Invalid(String),
}

/// Result alias of this crate.
pub type Result<T, E = GraphError> = std::result::Result<T, E>;
