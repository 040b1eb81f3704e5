//! Which pairs of a run go to the matcher: the selection policy of the exported pairs file. The
//! file format itself is `vop_score::pairs_file`.

use crate::error::Result;
use serde::{Deserialize, Serialize};
use std::path::Path;
use vop_graph::BuildResult;
use vop_score::candidates::CandidateList;
use vop_score::pairs_file::{self, PairFormat};

/// Which pairs to write.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum PairSelection {
    /// Every candidate up to top-k, unverified.
    Candidates,
    /// Spanning-forest edges that passed verification.
    Verified,
    /// Verified edges plus densification edges.
    #[default]
    VerifiedDensified,
}

/// The directed pairs of a selection, in a deterministic order.
pub fn select(
    cands: &CandidateList,
    build: Option<&BuildResult>,
    sel: PairSelection,
) -> Vec<(usize, usize)> {
    match (sel, build) {
        (PairSelection::Candidates, _) | (_, None) => {
            cands.pairs.iter().map(|c| (c.query, c.db)).collect()
        }
        (PairSelection::Verified, Some(b)) => b.tree_edges.iter().map(|e| (e.a, e.b)).collect(),
        (PairSelection::VerifiedDensified, Some(b)) => b.edges().map(|e| (e.a, e.b)).collect(),
    }
}

/// Writes the pairs of `sel` in `format` atomically; returns how many lines were written.
pub fn export(
    path: &Path,
    cands: &CandidateList,
    build: Option<&BuildResult>,
    sel: PairSelection,
    format: PairFormat,
) -> Result<usize> {
    Ok(pairs_file::write(
        path,
        &cands.names,
        &select(cands, build, sel),
        format,
    )?)
}
