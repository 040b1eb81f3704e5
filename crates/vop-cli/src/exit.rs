//! Exit codes, chosen in one place from the kind of the error that ended the run:
//! 0 success; 1 the input was wrong (a flag, a setting, a missing or corrupt file: fix it and run
//! again); 2 vop could not finish with valid input (an output could not be written, a library
//! failed, a bug).

use vop_io::ErrorKind;

/// A command-line problem found by the binary itself (a flag that needs another).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(String);

impl UsageError {
    /// An error with this message.
    pub fn new(message: impl Into<String>) -> Self {
        UsageError(message.into())
    }
}

/// The kind of the first error in the chain that has one.
pub fn kind(e: &anyhow::Error) -> Option<ErrorKind> {
    e.chain().find_map(|c| {
        if c.is::<UsageError>() {
            Some(ErrorKind::Usage)
        } else if let Some(x) = c.downcast_ref::<vop_io::IoError>() {
            Some(x.kind())
        } else if let Some(x) = c.downcast_ref::<vop_features::FeatureError>() {
            Some(x.kind())
        } else if let Some(x) = c.downcast_ref::<vop_score::ScoreError>() {
            Some(x.kind())
        } else if let Some(x) = c.downcast_ref::<vop_graph::GraphError>() {
            Some(x.kind())
        } else {
            c.downcast_ref::<vop_export::ExportError>()
                .map(vop_export::ExportError::kind)
        }
    })
}

/// The exit code of a failed run. An error of no known kind is a failure (2).
pub fn code(e: &anyhow::Error) -> u8 {
    match kind(e) {
        Some(ErrorKind::Usage | ErrorKind::Input) => 1,
        // ErrorKind is non_exhaustive: a kind added later is a failure until mapped here.
        Some(_) | None => 2,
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
        let cases: Vec<(anyhow::Error, u8)> = vec![
            (UsageError::new("--embedder onnx needs --model").into(), 1),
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
            (anyhow::anyhow!("something else"), 2),
        ];
        for (e, want) in cases {
            assert_eq!(code(&e), want, "{e:#}");
            // Context added on the way up keeps the kind.
            let wrapped = e.context("while writing");
            assert_eq!(code(&wrapped), want, "{wrapped:#}");
        }
    }
}
