//! Image names: `/`-separated paths relative to the image root, as COLMAP and hloc store them.

use crate::error::{IoError, Result};

/// Refuses names that the space-separated pair formats (pairs, candidates, geometry files) cannot
/// express: empty, containing whitespace, or starting with `#` (a comment there).
pub fn check_name(name: &str) -> Result<()> {
    if name.is_empty() || name.chars().any(char::is_whitespace) || name.starts_with('#') {
        return Err(IoError::Name {
            name: name.to_string(),
            reason: "contains whitespace or starts with '#', which pairs files cannot express; rename the file"
                .into(),
        });
    }
    Ok(())
}

/// Each name's position in `names`: how the files that name images (geometry, verified pairs,
/// pairs lists) are resolved against a run's image order.
pub fn positions(names: &[String]) -> std::collections::HashMap<&str, usize> {
    names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), i))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_pairs_files_cannot_hold_are_refused() {
        for bad in ["", "a b.jpg", "#a.jpg", "a\tb.jpg", "dir/a\u{a0}b.jpg"] {
            assert!(check_name(bad).is_err(), "{bad:?}");
        }
        for good in ["a.jpg", "dir/a#1.jpg", "ü/ß.png"] {
            assert!(check_name(good).is_ok(), "{good:?}");
        }
    }
}
