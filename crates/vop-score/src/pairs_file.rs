//! Pairs files as hloc and COLMAP read them: `nameA nameB` per line, names relative to the image
//! root, `/`-separated. The writer and the reader of the format, side by side. Names with
//! whitespace cannot be expressed and are refused before anything is written. A pairs file is a
//! candidates file without scores, so reading goes through the candidates parser (comments, CRLF,
//! trailing spaces, no final newline).

use crate::candidates::CandidateList;
use crate::error::Result;
use serde::{Deserialize, Serialize};
use std::path::Path;
use vop_io::atomic::write_atomic;
use vop_io::names::check_name;

/// Line convention of the output.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum PairFormat {
    /// hloc `pairs_from_retrieval`: one line per (query, retrieved) direction.
    Hloc,
    /// COLMAP `matches_importer --match_type pairs`: one line per unordered pair.
    #[default]
    Colmap,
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
pub fn write(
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

/// A pairs file read back: the names, and the pairs as positions into them.
pub type PairsFile = (Vec<String>, Vec<(usize, usize)>);

/// Reads a pairs file (either convention, or a candidates file): the names in order of first
/// appearance and the pairs as positions into them, in file order.
pub fn read(path: &Path) -> Result<PairsFile> {
    let list = CandidateList::read(path)?;
    let pairs = list.pairs.iter().map(|c| (c.query, c.db)).collect();
    Ok((list.names, pairs))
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
            .map(std::string::ToString::to_string)
            .collect();
        let f = d.path().join("pairs.txt");
        assert_eq!(
            write(&f, &names, &[(0, 1), (1, 0)], PairFormat::Colmap).unwrap(),
            1
        );
        assert_eq!(std::fs::read_to_string(&f).unwrap(), "a.jpg sub/b.jpg\n");
        let (back, pairs) = read(&f).unwrap();
        assert_eq!(back, ["a.jpg", "sub/b.jpg"]);
        assert_eq!(pairs, [(0, 1)]);
        let e = write(&f, &names, &[(0, 2)], PairFormat::Colmap)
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
