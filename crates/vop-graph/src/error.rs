//! The one error type of the pose-graph builder, and the cloneable record of a failed verification.

use vop_io::ErrorKind;

/// Everything that can go wrong while verifying pairs and building the graph.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GraphError {
    /// A file could not be read or written.
    #[error(transparent)]
    Io(#[from] vop_io::IoError),
    /// Features could not be read (COLMAP database, feature cache).
    #[error(transparent)]
    Features(#[from] vop_features::FeatureError),
    /// A replay (geometry) file is malformed.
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
    /// The verifier has no result for this pair yet: it is verified elsewhere
    /// ([`crate::verify::RecordedVerifier`]), and the builder asks for it ([`crate::BuildResult::pending`]).
    #[error("pair ({a}, {b}) has not been verified yet")]
    NotVerified {
        /// Lower image position.
        a: usize,
        /// Higher image position.
        b: usize,
    },
    /// A verification failed earlier in this run (recorded, replayed from the builder's cache).
    #[error(transparent)]
    Verify(#[from] VerifyFailure),
}

impl GraphError {
    /// What kind of failure this is.
    pub fn kind(&self) -> ErrorKind {
        match self {
            GraphError::Io(e) => e.kind(),
            GraphError::Features(e) => e.kind(),
            GraphError::Replay { .. } | GraphError::NotVerified { .. } => ErrorKind::Input,
            GraphError::Invalid(_) => ErrorKind::Usage,
            GraphError::Verify(f) => f.kind,
        }
    }
}

/// Why one pair could not be verified (its image unreadable, say), kept in the build results
/// with its kind so that a report or a caller can tell a bad photo from a bad argument.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct VerifyFailure {
    /// What kind of failure it was.
    pub kind: ErrorKind,
    /// The one-line message.
    pub message: String,
}

impl From<&GraphError> for VerifyFailure {
    fn from(e: &GraphError) -> Self {
        VerifyFailure {
            kind: e.kind(),
            message: e.to_string(),
        }
    }
}

/// Result alias of this crate.
pub type Result<T, E = GraphError> = std::result::Result<T, E>;
