//! The one error type of the scorer. Messages name the file they are about and, where possible, the fix.

use std::path::Path;

/// Everything that can go wrong while embedding, indexing or retrieving.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ScoreError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What the OS said.
        source: std::io::Error,
    },
    /// An image could not be decoded (empty, truncated, corrupt, unsupported, too large).
    #[error("{path}: cannot read image: {reason}")]
    Image {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// An index file is not a valid vop index (truncated, corrupt, other version).
    #[error("{path}: invalid index: {reason}")]
    Index {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// Two things that must come from the same embedder do not.
    #[error("embedder mismatch: {0}")]
    EmbedderMismatch(String),
    /// A candidates file is malformed.
    #[error("{path}:{line}: {reason}")]
    Candidates {
        /// The file.
        path: String,
        /// 1-based line number.
        line: usize,
        /// Why.
        reason: String,
    },
    /// The ONNX backend failed (library, model contract, inference).
    #[error("onnx: {0}")]
    Onnx(String),
    /// A parameter is out of range.
    #[error("invalid argument: {0}")]
    Invalid(String),
}

impl ScoreError {
    /// An I/O error about `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        ScoreError::Io {
            path: path.display().to_string(),
            source,
        }
    }

    /// A decode error about `path`.
    pub fn image(path: &Path, reason: impl Into<String>) -> Self {
        ScoreError::Image {
            path: path.display().to_string(),
            reason: reason.into(),
        }
    }

    /// An index error about `path`.
    pub fn index(path: &Path, reason: impl Into<String>) -> Self {
        ScoreError::Index {
            path: path.display().to_string(),
            reason: reason.into(),
        }
    }
}

/// Result alias of this crate.
pub type Result<T, E = ScoreError> = std::result::Result<T, E>;
