//! Where photos were taken: EXIF GPS or a pose-prior file, in a local metric frame, and the
//! spatial neighbours of each photo (kiddo k-d tree in 3-D).
//!
//! Drone surveys and phone photos carry GPS; two photos a few metres apart very likely overlap,
//! whatever their content says (repetitive ground, where patch voting is weakest). Positions are
//! converted with the closed-form WGS84 → ECEF → ENU transform around the collection's centroid
//! (no geodesy crate: the transform is a few lines and tested against published reference
//! points). Photos without a position simply have none: they fall back to overlap alone.

use crate::error::{Result, ScoreError};
use rayon::prelude::*;
use std::collections::HashMap;

mod geodesy;

pub use geodesy::{ecef_to_enu, exif_gps, local_frame, wgs84_to_ecef, GeoPosition};

/// Reads a pose-prior CSV (`name,x,y,z` in metres, optional further columns such as yaw and
/// pitch, `#` comments, an optional header line starting with `name`): positions by name.
/// Malformed lines are errors naming `origin:line`.
pub fn read_pose_prior(text: &str, origin: &str) -> Result<HashMap<String, [f64; 3]>> {
    let mut out = HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || (i == 0 && line.starts_with("name")) {
            continue;
        }
        let bad = |reason: String| ScoreError::PosePrior {
            path: origin.to_string(),
            line: i + 1,
            reason,
        };
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() < 4 {
            return Err(bad("expected `name,x,y,z[,yaw,pitch]`".into()));
        }
        let mut xyz = [0.0; 3];
        for (k, v) in xyz.iter_mut().enumerate() {
            *v = f[k + 1]
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| bad(format!("bad coordinate {:?}", f[k + 1])))?;
        }
        if out.insert(f[0].to_string(), xyz).is_some() {
            return Err(bad(format!("{} listed twice", f[0])));
        }
    }
    Ok(out)
}

/// For every photo with a position, its `k` nearest other photos within `max_dist` metres
/// (nearest first, ties by index), found with a kiddo k-d tree. Photos without a position get
/// no neighbours.
pub fn spatial_neighbours(
    points: &[Option<[f64; 3]>],
    k: usize,
    max_dist: f64,
) -> Vec<Vec<(usize, f64)>> {
    let idx: Vec<usize> = (0..points.len()).filter(|&i| points[i].is_some()).collect();
    let mut out = vec![Vec::new(); points.len()];
    if idx.len() < 2 || k == 0 {
        return out;
    }
    let pts: Vec<[f64; 3]> = idx.iter().filter_map(|&i| points[i]).collect();
    let tree: kiddo::ImmutableKdTree<f64, 3> = kiddo::ImmutableKdTree::new_from_slice(&pts);
    let want =
        std::num::NonZero::new((k + 1).min(pts.len())).unwrap_or(std::num::NonZero::<usize>::MIN);
    for (j, p) in pts.iter().enumerate() {
        let mut nn: Vec<(usize, f64)> = tree
            .nearest_n::<kiddo::SquaredEuclidean>(p, want)
            .into_iter()
            .map(|n| (idx[n.item as usize], n.distance.sqrt()))
            .filter(|&(i, d)| i != idx[j] && d <= max_dist)
            .collect();
        nn.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        nn.truncate(k);
        out[idx[j]] = nn;
    }
    out
}

/// Brute-force [`spatial_neighbours`], the baseline of the benchmark and of the tests.
pub fn spatial_neighbours_brute(
    points: &[Option<[f64; 3]>],
    k: usize,
    max_dist: f64,
) -> Vec<Vec<(usize, f64)>> {
    points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let Some(p) = p else { return Vec::new() };
            let mut nn: Vec<(usize, f64)> = points
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .filter_map(|(j, q)| {
                    let q = (*q)?;
                    let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2))
                        .sqrt();
                    (d <= max_dist).then_some((j, d))
                })
                .collect();
            nn.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
            nn.truncate(k);
            nn
        })
        .collect()
}

/// Where each photo's position came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PositionSource {
    /// EXIF GPS tags.
    Exif,
    /// The pose-prior file.
    PosePrior,
}

/// Spatial-candidate settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SpatialConfig {
    /// Spatial neighbours per photo. Default 6.
    pub k: usize,
    /// Neighbours farther than this many times the collection's median nearest-neighbour
    /// distance are not candidates (scale-free: drone and phone collections differ by orders of
    /// magnitude in spacing). Default 4.
    pub radius_factor: f64,
}

impl Default for SpatialConfig {
    fn default() -> Self {
        SpatialConfig {
            k: 6,
            radius_factor: 4.0,
        }
    }
}

impl SpatialConfig {
    /// Refuses settings that cannot work, naming the flag.
    pub fn validate(&self) -> Result<()> {
        if self.k == 0 {
            return Err(ScoreError::Invalid("--gps-k must be at least 1".into()));
        }
        if !(self.radius_factor.is_finite() && self.radius_factor > 0.0) {
            return Err(ScoreError::Invalid(
                "--gps-radius-factor must be a positive number".into(),
            ));
        }
        Ok(())
    }
}

/// What the fusion did, for the report.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct FusionStats {
    /// Photos with a position.
    pub with_position: usize,
    /// Photos without one (overlap ranking only).
    pub without_position: usize,
    /// Radius used, metres (ENU) or pose-prior units.
    pub radius: f64,
    /// Candidate pairs (query, db) found by overlap only.
    pub from_overlap: usize,
    /// Found by position only (added to the ranking).
    pub from_space: usize,
    /// Found by both.
    pub from_both: usize,
    /// Every spatial-neighbour pair (lo, hi): photos whose positions say they overlap.
    #[serde(skip)]
    pub neighbour_pairs: Vec<(usize, usize)>,
}

/// Median distance of each positioned photo to its nearest other one.
fn median_nn(points: &[Option<[f64; 3]>]) -> Option<f64> {
    let nn = spatial_neighbours(points, 1, f64::INFINITY);
    let mut d: Vec<f64> = nn.iter().filter_map(|v| v.first().map(|x| x.1)).collect();
    if d.is_empty() {
        return None;
    }
    d.sort_by(f64::total_cmp);
    Some(d[d.len() / 2])
}

/// Fuses spatial neighbours into the overlap ranking by reciprocal-rank fusion: a candidate
/// scores 1/(overlap rank) + 1/(spatial rank) (a missing rank adds nothing), highest first, ties by
/// overlap rank then index. A pair both rankings agree on rises to the top; a photo's overlap
/// candidates keep their order among themselves, so a wrong position only adds candidates.
/// Photos without a position keep the overlap ranking. Spatial-only candidates get score 0 (no
/// predicted overlap). Ranks are renumbered from 1. Measured against interleaving and
/// position-first orders in docs/evaluation.md (spatial candidates).
pub fn fuse_candidates(
    cands: &mut crate::candidates::CandidateList,
    points: &[Option<[f64; 3]>],
    cfg: &SpatialConfig,
) -> FusionStats {
    use crate::candidates::Candidate;
    let n = cands.names.len();
    let mut st = FusionStats {
        with_position: points.iter().filter(|p| p.is_some()).count(),
        without_position: points.iter().filter(|p| p.is_none()).count(),
        ..Default::default()
    };
    let Some(scale) = median_nn(points) else {
        st.from_overlap = cands.pairs.len();
        return st;
    };
    st.radius = cfg.radius_factor * scale;
    let near = spatial_neighbours(points, cfg.k, st.radius);
    let mut pairs: Vec<(usize, usize)> = near
        .iter()
        .enumerate()
        .flat_map(|(q, v)| v.iter().map(move |&(d, _)| (q.min(d), q.max(d))))
        .collect();
    pairs.sort_unstable();
    pairs.dedup();
    st.neighbour_pairs = pairs;
    let mut by_query: Vec<Vec<Candidate>> = vec![Vec::new(); n];
    for c in cands.pairs.drain(..) {
        if c.query < n {
            by_query[c.query].push(c);
        }
    }
    for (q, list) in by_query.iter_mut().enumerate() {
        list.sort_by_key(|c| c.rank);
        // (db, overlap position, spatial position, score)
        let mut all: Vec<(usize, Option<usize>, Option<usize>, f32)> = list
            .iter()
            .enumerate()
            .map(|(i, c)| (c.db, Some(i), None, c.score))
            .collect();
        for (j, &(d, _)) in near[q].iter().enumerate() {
            match all.iter_mut().find(|e| e.0 == d) {
                Some(e) => e.2 = Some(j),
                None => all.push((d, None, Some(j), 0.0)),
            }
        }
        st.from_both += all
            .iter()
            .filter(|e| e.1.is_some() && e.2.is_some())
            .count();
        st.from_overlap += all
            .iter()
            .filter(|e| e.1.is_some() && e.2.is_none())
            .count();
        st.from_space += all.iter().filter(|e| e.1.is_none()).count();
        let rrf = |e: &(usize, Option<usize>, Option<usize>, f32)| {
            e.1.map_or(0.0, |i| 1.0 / (i + 1) as f64) + e.2.map_or(0.0, |j| 1.0 / (j + 1) as f64)
        };
        all.sort_by(|x, y| {
            rrf(y)
                .total_cmp(&rrf(x))
                .then(x.1.unwrap_or(usize::MAX).cmp(&y.1.unwrap_or(usize::MAX)))
                .then(x.0.cmp(&y.0))
        });
        *list = all
            .iter()
            .enumerate()
            .map(|(r, e)| Candidate {
                query: q,
                db: e.0,
                score: e.3,
                rank: r + 1,
            })
            .collect();
    }
    cands.pairs = by_query.into_iter().flatten().collect();
    st
}

/// Positions of `names` under `root`: from `prior` where it lists the photo, else from EXIF GPS
/// (converted to ENU around the centroid of the EXIF positions). A prior's coordinates are used
/// as given (metres in the user's frame), so a collection mixes the two sources only as a prior
/// that lists some photos and EXIF for the rest, which would put them in different frames: EXIF
/// is then ignored for the photos the prior does not list.
pub fn positions(
    root: &std::path::Path,
    names: &[String],
    prior: Option<&HashMap<String, [f64; 3]>>,
) -> Positions {
    if let Some(prior) = prior {
        let local: Vec<Option<[f64; 3]>> = names.iter().map(|n| prior.get(n).copied()).collect();
        let source = local
            .iter()
            .map(|p| p.map(|_| PositionSource::PosePrior))
            .collect();
        return Positions {
            geo: vec![None; names.len()],
            local,
            source,
        };
    }
    let geo: Vec<Option<GeoPosition>> = names
        .par_iter()
        .map(|n| std::fs::read(root.join(n)).ok().and_then(|b| exif_gps(&b)))
        .collect();
    Positions {
        source: geo
            .iter()
            .map(|g| g.map(|_| PositionSource::Exif))
            .collect(),
        local: local_frame(&geo),
        geo,
    }
}

/// Each photo's position: local metric coordinates, the EXIF position they came from (if any)
/// and the source.
#[derive(Debug, Clone, Default)]
pub struct Positions {
    /// ENU metres (EXIF) or the pose prior's coordinates.
    pub local: Vec<Option<[f64; 3]>>,
    /// The EXIF GPS position.
    pub geo: Vec<Option<GeoPosition>>,
    /// Where the position came from.
    pub source: Vec<Option<PositionSource>>,
}

/// Where photo positions come from in a run.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum GpsMode {
    /// EXIF GPS (and a pose-prior file, when given) wherever photos have it.
    #[default]
    Auto,
    /// Ignore positions: overlap ranking only.
    Off,
}

/// What photo positions add to a run: the fused candidate list, the spatial-neighbour pairs
/// (exempt from the bridge rule) and each photo's position, with a report of it all.
#[derive(Debug, Clone)]
pub struct SpatialPrior {
    /// The candidates with the spatial neighbours fused in.
    pub fused: crate::candidates::CandidateList,
    /// Spatial-neighbour pairs (lo, hi).
    pub neighbours: Vec<(usize, usize)>,
    /// Each photo's local position.
    pub positions: Vec<Option<[f64; 3]>>,
    /// The report's `spatial` section: settings, fusion counts, every photo's position.
    pub report: SpatialReport,
}

/// The report's `spatial` section.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SpatialReport {
    /// The settings of the fusion.
    pub config: SpatialConfig,
    /// What the fusion did.
    pub stats: FusionStats,
    /// Every photo's position, in image order.
    pub positions: Vec<PhotoPosition>,
}

/// One photo's position in the report and in a positions file.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PhotoPosition {
    /// Image name.
    pub name: String,
    /// Local position (ENU metres, or the pose prior's coordinates).
    pub enu: Option<[f64; 3]>,
    /// Where it came from.
    pub source: Option<PositionSource>,
    /// EXIF latitude, degrees.
    pub lat_deg: Option<f64>,
    /// EXIF longitude, degrees.
    pub lon_deg: Option<f64>,
    /// EXIF altitude, metres.
    pub alt_m: Option<f64>,
}

/// Reads a pose-prior file (see [`read_pose_prior`]).
pub fn read_pose_prior_file(path: &std::path::Path) -> Result<HashMap<String, [f64; 3]>> {
    let text = std::fs::read_to_string(path).map_err(|e| ScoreError::read(path, e))?;
    read_pose_prior(&text, &path.display().to_string())
}

/// Version of the positions file (`vop positions`).
pub const POSITIONS_VERSION: u32 = 1;

/// A positions file: what [`positions`] found for a run's photos, so that the builder's planning
/// rounds of a sharded run read no photo (docs/formats.md).
#[derive(serde::Serialize, serde::Deserialize)]
struct PositionsFile {
    format: String,
    version: u32,
    photos: Vec<PhotoPosition>,
}

/// Writes the positions of `names` atomically to `path` (JSON; values exact).
pub fn write_positions(path: &std::path::Path, names: &[String], pos: &Positions) -> Result<()> {
    let file = PositionsFile {
        format: "vop-positions".into(),
        version: POSITIONS_VERSION,
        photos: photo_positions(names, pos),
    };
    let text = serde_json::to_string_pretty(&file)
        .map_err(|e| ScoreError::Invalid(format!("{}: {e}", path.display())))?;
    vop_io::atomic::write_string_atomic(path, &(text + "\n"))?;
    Ok(())
}

/// Reads the positions of `names` from a file [`write_positions`] wrote for exactly these photos
/// (their local frame depends on all of them): another set of names is an error.
pub fn read_positions(path: &std::path::Path, names: &[String]) -> Result<Positions> {
    let bad = |why: String| ScoreError::Invalid(format!("{}: {why}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| ScoreError::read(path, e))?;
    let f: PositionsFile =
        serde_json::from_str(&text).map_err(|e| bad(format!("not a positions file ({e})")))?;
    if f.format != "vop-positions" || f.version != POSITIONS_VERSION {
        return Err(bad(format!(
            "format {} version {}, expected vop-positions version {POSITIONS_VERSION}",
            f.format, f.version
        )));
    }
    let mut by_name: HashMap<&str, &PhotoPosition> = HashMap::new();
    for p in &f.photos {
        if by_name.insert(p.name.as_str(), p).is_some() {
            return Err(bad(format!("photo {} is listed twice", p.name)));
        }
    }
    if by_name.len() != names.len() {
        return Err(bad(format!(
            "written for {} photos, this run has {}: write it again for these candidates",
            by_name.len(),
            names.len()
        )));
    }
    let mut pos = Positions::default();
    for n in names {
        let p = by_name.get(n.as_str()).ok_or_else(|| {
            bad(format!(
                "photo {n} is not in it: write it again for these candidates"
            ))
        })?;
        pos.local.push(p.enu);
        pos.source.push(p.source);
        pos.geo.push(match (p.lat_deg, p.lon_deg, p.alt_m) {
            (Some(lat_deg), Some(lon_deg), Some(alt_m)) => Some(GeoPosition {
                lat_deg,
                lon_deg,
                alt_m,
            }),
            _ => None,
        });
    }
    Ok(pos)
}

/// Each photo's position as the report and the positions file list it.
fn photo_positions(names: &[String], pos: &Positions) -> Vec<PhotoPosition> {
    names
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let geo = pos.geo[i];
            PhotoPosition {
                name: name.clone(),
                enu: pos.local[i],
                source: pos.source[i],
                lat_deg: geo.map(|g| g.lat_deg),
                lon_deg: geo.map(|g| g.lon_deg),
                alt_m: geo.map(|g| g.alt_m),
            }
        })
        .collect()
}

/// Photo positions of the images `cands.names` under `root` (EXIF GPS, or `prior` where given)
/// fused into the candidates. `None` when fewer than two photos have a position.
pub fn spatial_prior(
    cands: &crate::candidates::CandidateList,
    root: &std::path::Path,
    prior: Option<&HashMap<String, [f64; 3]>>,
    cfg: &SpatialConfig,
) -> Option<SpatialPrior> {
    spatial_prior_from(cands, positions(root, &cands.names, prior), cfg)
}

/// [`spatial_prior`] from positions found earlier ([`positions`], [`read_positions`]).
pub fn spatial_prior_from(
    cands: &crate::candidates::CandidateList,
    pos: Positions,
    cfg: &SpatialConfig,
) -> Option<SpatialPrior> {
    if pos.local.iter().filter(|p| p.is_some()).count() < 2 {
        return None;
    }
    let mut fused = cands.clone();
    let stats = fuse_candidates(&mut fused, &pos.local, cfg);
    tracing::info!(
        "positions: {} photos, {} without; candidates from overlap {}, space {}, both {}",
        stats.with_position,
        stats.without_position,
        stats.from_overlap,
        stats.from_space,
        stats.from_both
    );
    let positions = photo_positions(&cands.names, &pos);
    let report = SpatialReport {
        config: *cfg,
        stats: stats.clone(),
        positions,
    };
    Some(SpatialPrior {
        fused,
        neighbours: stats.neighbour_pairs,
        positions: pos.local,
        report,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ecef_matches_published_reference_points() {
        // Equator / prime meridian: (a, 0, 0).
        let e = wgs84_to_ecef(&GeoPosition {
            lat_deg: 0.0,
            lon_deg: 0.0,
            alt_m: 0.0,
        });
        assert!((e[0] - 6_378_137.0).abs() < 1e-6 && e[1].abs() < 1e-6 && e[2].abs() < 1e-6);
        // North pole: z = b = a (1 − f) = 6 356 752.314 245 m.
        let p = wgs84_to_ecef(&GeoPosition {
            lat_deg: 90.0,
            lon_deg: 0.0,
            alt_m: 0.0,
        });
        assert!((p[2] - 6_356_752.314_245).abs() < 1e-3, "{p:?}");
        // Latitude 30°, longitude 60°, 1 000 m: the radius of the parallel is (N + h) cos φ with
        // N = a / √(1 − e² sin² φ) = 6 383 480.918 m (published WGS84 e² = 6.694 379 990 14e-3).
        let n = 6_383_480.918;
        let q = wgs84_to_ecef(&GeoPosition {
            lat_deg: 30.0,
            lon_deg: 60.0,
            alt_m: 1000.0,
        });
        let r = (n + 1000.0) * 30f64.to_radians().cos();
        assert!(
            (q[0] - r * 0.5).abs() < 0.01 && (q[1] - r * 3f64.sqrt() / 2.0).abs() < 0.01,
            "{q:?}"
        );
        let z = (n * (1.0 - 6.694_379_990_14e-3) + 1000.0) * 0.5;
        assert!((q[2] - z).abs() < 0.01, "{q:?}");
    }

    #[test]
    fn enu_axes_point_east_north_up() {
        let o = GeoPosition {
            lat_deg: 50.0,
            lon_deg: -1.0,
            alt_m: 10.0,
        };
        let up = ecef_to_enu(wgs84_to_ecef(&GeoPosition { alt_m: 110.0, ..o }), &o);
        assert!((up[2] - 100.0).abs() < 1e-6 && up[0].abs() < 1e-6 && up[1].abs() < 1e-6);
        // 0.001° of latitude ≈ 111.2 m north at 50°; 0.001° of longitude ≈ 71.7 m east.
        let n = ecef_to_enu(
            wgs84_to_ecef(&GeoPosition {
                lat_deg: 50.001,
                ..o
            }),
            &o,
        );
        assert!((n[1] - 111.25).abs() < 0.1 && n[0].abs() < 1e-6, "{n:?}");
        let e = ecef_to_enu(
            wgs84_to_ecef(&GeoPosition {
                lon_deg: -0.999,
                ..o
            }),
            &o,
        );
        assert!((e[0] - 71.70).abs() < 0.1 && e[1].abs() < 0.01, "{e:?}");
    }

    #[test]
    fn fusion_ranks_by_reciprocal_rank_and_leaves_photos_without_position_alone() {
        use crate::candidates::{Candidate, CandidateList};
        // Photos 0..5 on a line 10 m apart; photo 5 has no position. Overlap ranks 0 → 4, 3, 1.
        let pts: Vec<Option<[f64; 3]>> = (0..5)
            .map(|i| Some([10.0 * f64::from(i), 0.0, 0.0]))
            .chain([None])
            .collect();
        let c = |q, d, rank| Candidate {
            query: q,
            db: d,
            score: 1.0 / rank as f32,
            rank,
        };
        let mut cands = CandidateList {
            names: (0..6).map(|i| format!("i{i}")).collect(),
            pairs: vec![c(0, 4, 1), c(0, 3, 2), c(0, 1, 3), c(5, 0, 1)],
            settings: None,
        };
        let cfg = SpatialConfig {
            k: 2,
            radius_factor: 4.0,
        };
        let st = fuse_candidates(&mut cands, &pts, &cfg);
        let q0: Vec<(usize, usize)> = cands
            .pairs
            .iter()
            .filter(|c| c.query == 0)
            .map(|c| (c.db, c.rank))
            .collect();
        // 1: overlap 3rd + nearest = 1/3 + 1 = 1.33; 4: 1; 2: spatial 2nd = 0.5; 3: overlap 2nd = 0.5
        // (tie: the overlap candidate first).
        assert_eq!(q0, vec![(1, 1), (4, 2), (3, 3), (2, 4)]);
        let spatial_only = cands
            .pairs
            .iter()
            .find(|c| c.query == 0 && c.db == 2)
            .unwrap();
        assert_eq!(spatial_only.score, 0.0);
        let q5: Vec<usize> = cands
            .pairs
            .iter()
            .filter(|c| c.query == 5)
            .map(|c| c.db)
            .collect();
        assert_eq!(q5, vec![0], "no position: overlap only");
        assert_eq!((st.with_position, st.without_position), (5, 1));
        assert!((st.radius - 40.0).abs() < 1e-9);
        assert_eq!((st.from_both, st.from_overlap), (1, 3));
        // Query 0 adds 2; queries 1..4 add their 2 neighbours each.
        assert_eq!(st.from_space, 9);
    }

    #[test]
    fn pose_prior_errors_name_the_line() {
        let ok = read_pose_prior(
            "name,x,y,z\na.jpg, 1, 2, 3, 90, -10\n# c\nb.jpg,4,5,6\n",
            "p.csv",
        )
        .unwrap();
        assert_eq!(ok["a.jpg"], [1.0, 2.0, 3.0]);
        assert_eq!(ok.len(), 2);
        let e = read_pose_prior("a.jpg,1,2,3\nb.jpg,1,x,3\n", "p.csv").unwrap_err();
        assert!(e.to_string().contains("p.csv:2"), "{e}");
        assert!(read_pose_prior("a.jpg,1,2\n", "p.csv")
            .unwrap_err()
            .to_string()
            .contains("p.csv:1"));
        assert!(
            read_pose_prior("a.jpg,1,2,3\na.jpg,1,2,3\n", "p").is_err(),
            "duplicate"
        );
        assert!(read_pose_prior("a.jpg,1,NaN,3\n", "p").is_err());
    }

    #[test]
    fn kd_tree_neighbours_equal_brute_force_and_skip_photos_without_position() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let pts: Vec<Option<[f64; 3]>> = (0..500)
            .map(|i| {
                (i % 7 != 0).then(|| {
                    [
                        rng.random_range(0.0..300.0),
                        rng.random_range(0.0..300.0),
                        rng.random_range(0.0..5.0),
                    ]
                })
            })
            .collect();
        let a = spatial_neighbours(&pts, 6, 40.0);
        let b = spatial_neighbours_brute(&pts, 6, 40.0);
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            let xi: Vec<usize> = x.iter().map(|e| e.0).collect();
            let yi: Vec<usize> = y.iter().map(|e| e.0).collect();
            assert_eq!(xi, yi);
        }
        assert!(
            a[0].is_empty() && a[7].is_empty(),
            "no position, no neighbours"
        );
        assert!(a.iter().flatten().all(|&(j, d)| j % 7 != 0 && d <= 40.0));
    }
}
