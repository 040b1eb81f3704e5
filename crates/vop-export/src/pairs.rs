//! Pairs files as hloc and COLMAP read them: `nameA nameB` per line, names relative to the image
//! root, `/`-separated. Names with whitespace cannot be expressed and are refused before anything
//! is written. Reading goes through [`vop_score::candidates::CandidateList::read`], which accepts
//! both formats (comments, CRLF, trailing spaces, no final newline).

use crate::error::Result;
use serde::{Deserialize, Serialize};
use std::path::Path;
use vop_graph::BuildResult;
use vop_score::atomic::write_atomic;
use vop_score::candidates::{check_name, CandidateList};

/// Line convention of the output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum PairFormat {
    /// hloc `pairs_from_retrieval`: one line per (query, retrieved) direction.
    Hloc,
    /// COLMAP `matches_importer --match_type pairs`: one line per unordered pair.
    #[default]
    Colmap,
}

impl std::str::FromStr for PairFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "hloc" => Ok(PairFormat::Hloc),
            "colmap" => Ok(PairFormat::Colmap),
            _ => Err(format!("unknown pairs format {s:?} (hloc, colmap)")),
        }
    }
}

/// Which pairs to write.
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

impl std::str::FromStr for PairSelection {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "candidates" => Ok(PairSelection::Candidates),
            "verified" => Ok(PairSelection::Verified),
            "verified-densified" => Ok(PairSelection::VerifiedDensified),
            _ => Err(format!(
                "unknown selection {s:?} (candidates, verified, verified-densified)"
            )),
        }
    }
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

/// Normalises pairs for `format`: drops self-pairs and repeats; COLMAP merges `a b` / `b a`.
pub fn normalise(pairs: &[(usize, usize)], format: PairFormat) -> Vec<(usize, usize)> {
    let mut seen = std::collections::HashSet::new();
    pairs
        .iter()
        .copied()
        .filter(|&(a, b)| a != b)
        .filter(|&(a, b)| match format {
            PairFormat::Hloc => seen.insert((a, b)),
            PairFormat::Colmap => seen.insert((a.min(b), a.max(b))),
        })
        .collect()
}

/// Writes `pairs` (positions into `names`) atomically; refuses unexpressible names first.
pub fn write_pairs(
    path: &Path,
    names: &[String],
    pairs: &[(usize, usize)],
    format: PairFormat,
) -> Result<usize> {
    let pairs = normalise(pairs, format);
    for &(a, b) in &pairs {
        check_name(&names[a])?;
        check_name(&names[b])?;
    }
    write_atomic(path, |w| {
        for &(a, b) in &pairs {
            writeln!(w, "{} {}", names[a], names[b])?;
        }
        Ok(())
    })?;
    Ok(pairs.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colmap_merges_directions_hloc_keeps_them() {
        let p = [(0, 1), (1, 0), (0, 0), (2, 1), (0, 1)];
        assert_eq!(normalise(&p, PairFormat::Colmap), vec![(0, 1), (2, 1)]);
        assert_eq!(
            normalise(&p, PairFormat::Hloc),
            vec![(0, 1), (1, 0), (2, 1)]
        );
    }

    #[test]
    fn written_file_reads_back_and_spaces_are_refused() {
        let d = tempfile::tempdir().unwrap();
        let names: Vec<String> = ["a.jpg", "sub/b.jpg", "c d.jpg"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let f = d.path().join("pairs.txt");
        assert_eq!(
            write_pairs(&f, &names, &[(0, 1), (1, 0)], PairFormat::Colmap).unwrap(),
            1
        );
        assert_eq!(std::fs::read_to_string(&f).unwrap(), "a.jpg sub/b.jpg\n");
        let back = CandidateList::read(&f).unwrap();
        assert_eq!(back.names, ["a.jpg", "sub/b.jpg"]);
        let e = write_pairs(&f, &names, &[(0, 2)], PairFormat::Colmap)
            .unwrap_err()
            .to_string();
        assert!(e.contains("c d.jpg"), "{e}");
        assert_eq!(
            std::fs::read_to_string(&f).unwrap(),
            "a.jpg sub/b.jpg\n",
            "old file intact"
        );
    }
}
