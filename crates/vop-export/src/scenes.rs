//! Scene labels: which scene each photo of a mixed folder belongs to, or none (an outlier), from
//! the verified graph's components. The same question the Image Matching Challenge 2025 asks;
//! file format in docs/formats.md ("Scene labels").
//!
//! A scene is a component of at least `min_size` photos ([`DEFAULT_MIN_SIZE`]); its id is
//! `scene_K`, K counting components from the largest (ties: the first image name). Every photo
//! of a scene is connected to the others by verified edges, so COLMAP's mapper, given the pairs
//! file, builds at most one model per scene id (it never joins two components: no pair between
//! them is written) and possibly fewer, or a scene split in two, where registration fails.

use crate::error::Result;
use std::path::Path;
use vop_io::atomic::write_string_atomic;

/// Components smaller than this are outliers. Two photos are one verified edge, what a single
/// false verification between two unrelated photos (repeated structure, a shared logo) makes; a
/// third photo needs a second verified edge to the pair. A choice, not a measurement.
pub const DEFAULT_MIN_SIZE: usize = 3;

/// Each image's scene (`Some(K)` for `scene_K`) or `None`, from `components` (image positions,
/// largest first, as the builder returns them).
pub fn labels(n: usize, components: &[Vec<usize>], min_size: usize) -> Vec<Option<usize>> {
    let mut out = vec![None; n];
    let mut sorted: Vec<&Vec<usize>> = components
        .iter()
        .filter(|c| c.len() >= min_size.max(1))
        .collect();
    sorted.sort_by(|a, b| {
        b.len()
            .cmp(&a.len())
            .then(a.iter().min().cmp(&b.iter().min()))
    });
    for (k, c) in sorted.iter().enumerate() {
        for &i in *c {
            if i < n {
                out[i] = Some(k);
            }
        }
    }
    out
}

/// The name of scene `k` in `--scenes` files and Python's labels: `scene_K`.
pub fn label_name(k: usize) -> String {
    format!("scene_{k}")
}

/// Writes `image,scene` lines (names sorted; the scene empty for an outlier) atomically.
pub fn write_csv(path: &Path, names: &[String], labels: &[Option<usize>]) -> Result<usize> {
    let mut rows: Vec<(&str, Option<usize>)> = names
        .iter()
        .map(String::as_str)
        .zip(labels.iter().copied())
        .collect();
    rows.sort_unstable();
    let mut text = String::from("image,scene\n");
    for (name, label) in &rows {
        text.push_str(name);
        text.push(',');
        if let Some(k) = label {
            text.push_str(&label_name(*k));
        }
        text.push('\n');
    }
    write_string_atomic(path, &text)?;
    Ok(rows.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn components_below_the_size_are_outliers_and_ids_count_from_the_largest() {
        // 0–2 a scene of 3, 3–6 a scene of 4, 7–8 a pair, 9 alone.
        let comps = vec![vec![3, 4, 5, 6], vec![0, 1, 2], vec![7, 8], vec![9]];
        let l = labels(10, &comps, 3);
        assert_eq!(l[3], Some(0));
        assert_eq!(l[0], Some(1));
        assert_eq!((l[7], l[9]), (None, None));
        assert_eq!(labels(10, &comps, 2)[8], Some(2));
        let names: Vec<String> = (0..10).map(|i| format!("p{i}.jpg")).collect();
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("s.csv");
        assert_eq!(write_csv(&p, &names, &l).unwrap(), 10);
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.starts_with("image,scene\np0.jpg,scene_1\n"), "{text}");
        assert!(text.contains("p7.jpg,\n") && text.contains("p3.jpg,scene_0\n"));
    }
}
