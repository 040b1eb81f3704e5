//! The pipeline's error: a library's error passed on with its kind, or a request that cannot
//! run (a setting that needs another). The kind decides the exit code of `vop` and the `code` of
//! Python's `VopError`, in one place ([`PipelineError::code`]).

use vop_io::ErrorKind;

/// Why a request did not run to the end.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PipelineError {
    /// The request is inconsistent (a setting needs another, or excludes it).
    #[error("{0}")]
    Usage(String),
    /// Reading or writing a file.
    #[error(transparent)]
    Io(#[from] vop_io::IoError),
    /// Local features.
    #[error(transparent)]
    Features(#[from] vop_features::FeatureError),
    /// Embedding, indexing, retrieval.
    #[error(transparent)]
    Score(#[from] vop_score::ScoreError),
    /// Verification and the pose graph.
    #[error(transparent)]
    Graph(#[from] vop_graph::GraphError),
    /// Exports.
    #[error(transparent)]
    Export(#[from] vop_export::ExportError),
    /// The caller asked the call to stop (`Progress::cancelled`); nothing was written.
    #[error("cancelled")]
    Cancelled,
    /// A `--each-round` command did not succeed.
    #[error("round {round}: `{command}` {status}")]
    RoundCommand {
        /// The round (0, 1, …).
        round: usize,
        /// The command.
        command: String,
        /// How it ended ("exited with status 1", "could not start: …").
        status: String,
    },
    /// The thread pool of `threads` could not be set up.
    #[error("cannot set up {threads} threads: {reason}")]
    Threads {
        /// Threads asked for.
        threads: usize,
        /// Why not.
        reason: String,
    },
}

/// Short for the pipeline's results.
pub type Result<T> = std::result::Result<T, PipelineError>;

/// [`PipelineError::Cancelled`] when `progress` says the caller asked to stop: the check between
/// stages.
pub fn check_cancelled(progress: &dyn vop_io::Progress) -> Result<()> {
    if progress.cancelled() {
        return Err(PipelineError::Cancelled);
    }
    Ok(())
}

/// A usage error with this message.
pub fn usage(message: impl Into<String>) -> PipelineError {
    PipelineError::Usage(message.into())
}

impl PipelineError {
    /// What kind of failure this is.
    pub fn kind(&self) -> ErrorKind {
        match self {
            PipelineError::Usage(_) => ErrorKind::Usage,
            PipelineError::Io(e) => e.kind(),
            PipelineError::Features(e) => e.kind(),
            PipelineError::Score(e) => e.kind(),
            PipelineError::Graph(e) => e.kind(),
            PipelineError::Export(e) => e.kind(),
            PipelineError::RoundCommand { .. } => ErrorKind::External,
            PipelineError::Threads { .. } => ErrorKind::Internal,
            PipelineError::Cancelled => ErrorKind::Cancelled,
        }
    }

    /// 1: the input was wrong (a setting, a missing or corrupt file: fix it and run again);
    /// 2: vop could not finish with valid input (an output could not be written, a bug).
    pub fn code(&self) -> u8 {
        code_of(self.kind())
    }

    /// The one line a user reads: the error and its sources, joined by `: ` (the `vop` binary's
    /// message and `VopError`'s).
    pub fn message(&self) -> String {
        let mut m = self.to_string();
        let mut source = std::error::Error::source(self);
        while let Some(s) = source {
            m.push_str(": ");
            m.push_str(&s.to_string());
            source = s.source();
        }
        m
    }
}

/// The exit code of an error of `kind` (see [`PipelineError::code`]).
pub fn code_of(kind: ErrorKind) -> u8 {
    match kind {
        ErrorKind::Usage | ErrorKind::Input => 1,
        // ErrorKind is non_exhaustive: a kind added later is a failure until mapped here.
        _ => 2,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;
    use vop_io::IoError;

    fn io(kind: std::io::ErrorKind) -> std::io::Error {
        std::io::Error::new(kind, "x")
    }

    #[test]
    fn every_library_error_kind_maps_to_its_code() {
        let p = Path::new("f");
        let cases: Vec<(PipelineError, u8)> = vec![
            (usage("--embedder onnx needs --model"), 1),
            (IoError::read(p, io(std::io::ErrorKind::NotFound)).into(), 1),
            (IoError::image(p, "truncated").into(), 1),
            (
                IoError::write(p, io(std::io::ErrorKind::PermissionDenied)).into(),
                2,
            ),
            (vop_score::ScoreError::Invalid("top-k".into()).into(), 1),
            (vop_score::ScoreError::index(p, "checksum").into(), 1),
            (vop_score::ScoreError::Internal("header".into()).into(), 2),
            // Wrapped: a write failure stays a write failure whichever crate passes it on.
            (
                vop_score::ScoreError::Io(IoError::write(p, io(std::io::ErrorKind::Other))).into(),
                2,
            ),
            (vop_graph::GraphError::Invalid("window".into()).into(), 1),
            (
                vop_graph::GraphError::Io(IoError::read(p, io(std::io::ErrorKind::NotFound)))
                    .into(),
                1,
            ),
            (
                vop_export::ExportError::Io(IoError::write(p, io(std::io::ErrorKind::Other)))
                    .into(),
                2,
            ),
            (
                vop_export::ExportError::Database(vop_features::FeatureError::DatabaseWrite {
                    path: "db".into(),
                    reason: "locked".into(),
                })
                .into(),
                2,
            ),
            (
                vop_features::FeatureError::DatabaseRead {
                    path: "db".into(),
                    reason: "schema".into(),
                }
                .into(),
                1,
            ),
            (vop_export::ExportError::Rerun("sink".into()).into(), 2),
            (
                PipelineError::Threads {
                    threads: 3,
                    reason: "x".into(),
                },
                2,
            ),
        ];
        for (e, want) in cases {
            assert_eq!(e.code(), want, "{e}");
        }
    }
}
