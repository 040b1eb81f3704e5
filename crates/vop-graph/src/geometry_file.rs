//! The geometry file (`vop-geometry`, version 2): every verification of a run, one pair per line,
//! written by `--save-geometry` and read back by the replay verifier, both here.
//!
//! ```text
//! # vop-geometry 2: nameA nameB inliers tri_angle_deg forward_motion rotation_deg config
//! a.jpg b.jpg 812 7.412 0.3310 9.871 2
//! a.jpg c.jpg 0 - - - 1                       `-`: unknown (no geometry)
//! ```
//! Version 1's three columns (`nameA nameB inliers`) are still read.

use crate::error::{GraphError, Result};
use crate::BuildResult;
use std::collections::HashMap;
use std::path::Path;

/// Header line of version 2.
pub const HEADER: &str =
    "# vop-geometry 2: nameA nameB inliers tri_angle_deg forward_motion rotation_deg config";

/// One recorded verification.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct GeometryRecord {
    /// Inlier count.
    pub inliers: usize,
    /// Median triangulation angle of the inliers, degrees.
    pub tri_angle_deg: Option<f64>,
    /// |t_z| of the relative pose.
    pub forward_motion: Option<f64>,
    /// Relative rotation, degrees.
    pub rotation_deg: Option<f64>,
    /// COLMAP configuration type.
    pub config: Option<u32>,
}

/// Writes every verification of `build` atomically.
pub fn write(path: &Path, names: &[String], build: &BuildResult) -> Result<()> {
    vop_io::atomic::write_atomic(path, |w| {
        writeln!(w, "{HEADER}")?;
        for ((a, b), v) in build.verifications.heads() {
            if let Ok(v) = v.as_ref() {
                let (angle, fwd, rot) = match &v.pose {
                    Some(p) => (
                        format!("{:.3}", p.tri_angle_deg),
                        format!("{:.4}", p.forward_motion),
                        format!("{:.3}", p.rotation_deg()),
                    ),
                    None => ("-".into(), "-".into(), "-".into()),
                };
                writeln!(
                    w,
                    "{} {} {} {angle} {fwd} {rot} {}",
                    names[a], names[b], v.inliers, v.config
                )?;
            }
        }
        Ok(())
    })?;
    Ok(())
}

/// Reads a geometry file; names are resolved against `names` (builder order), pairs keyed (lo, hi).
pub fn read(path: &Path, names: &[String]) -> Result<HashMap<(usize, usize), GeometryRecord>> {
    let text = std::fs::read_to_string(path).map_err(|e| vop_io::IoError::read(path, e))?;
    parse(&text, &path.display().to_string(), names)
}

/// Parses the text of a geometry file (`origin` names it in errors).
pub fn parse(
    text: &str,
    origin: &str,
    names: &[String],
) -> Result<HashMap<(usize, usize), GeometryRecord>> {
    let pos = vop_io::names::positions(names);
    let mut out = HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let bad = |r: String| GraphError::Replay {
            path: origin.into(),
            line: i + 1,
            reason: r,
        };
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() != 3 && f.len() != 7 {
            return Err(bad(
                "expected `nameA nameB inliers [tri_angle_deg forward_motion rotation_deg config]`"
                    .into(),
            ));
        }
        let a = *pos
            .get(f[0])
            .ok_or_else(|| bad(format!("unknown image {}", f[0])))?;
        let b = *pos
            .get(f[1])
            .ok_or_else(|| bad(format!("unknown image {}", f[1])))?;
        let mut r = GeometryRecord {
            inliers: f[2]
                .parse()
                .map_err(|_| bad(format!("bad inlier count {:?}", f[2])))?,
            ..Default::default()
        };
        if f.len() == 7 {
            let num = |s: &str, what: &str| -> Result<Option<f64>> {
                if s == "-" {
                    return Ok(None);
                }
                match s.parse::<f64>() {
                    Ok(x) if x.is_finite() => Ok(Some(x)),
                    _ => Err(bad(format!("bad {what} {s:?}"))),
                }
            };
            r.tri_angle_deg = num(f[3], "triangulation angle")?;
            r.forward_motion = num(f[4], "forward motion")?;
            r.rotation_deg = num(f[5], "rotation")?;
            r.config = match f[6] {
                "-" => None,
                c => Some(c.parse().map_err(|_| bad(format!("bad config {c:?}")))?),
            };
        }
        out.insert((a.min(b), a.max(b)), r);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_versions_parse_and_bad_lines_name_file_and_line() {
        let names: Vec<String> = ["a.jpg", "b.jpg", "c.jpg"].map(String::from).to_vec();
        let t = format!("{HEADER}\nb.jpg a.jpg 812 7.412 0.3310 9.871 2\na.jpg c.jpg 0 - - - 1\nb.jpg c.jpg 40\n");
        let r = parse(&t, "g.txt", &names).unwrap();
        assert_eq!(r[&(0, 1)].inliers, 812);
        assert_eq!(r[&(0, 1)].tri_angle_deg, Some(7.412));
        assert_eq!(r[&(0, 1)].config, Some(2));
        assert_eq!(r[&(0, 2)].tri_angle_deg, None);
        assert_eq!(r[&(1, 2)].inliers, 40);
        for (bad, what) in [
            ("a.jpg x.jpg 3", "unknown image"),
            ("a.jpg b.jpg many", "inlier count"),
            ("a.jpg b.jpg 3 4", "expected"),
            ("a.jpg b.jpg 3 NaN 0 0 2", "triangulation angle"),
        ] {
            let e = parse(&format!("# c\n{bad}\n"), "g.txt", &names)
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("g.txt:2:") && e.contains(what), "{e}");
        }
    }
}
