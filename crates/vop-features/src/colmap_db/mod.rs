//! COLMAP's `database.db`, read and written in one place: the schema pycolmap 4.2.1 creates, the
//! keypoint/descriptor/match blobs, and the three ways vop touches a database:
//! - [`read_features`]: keypoints and descriptors that COLMAP's `feature_extractor` wrote (the
//!   COLMAP-verifier path);
//! - [`add_two_views`]: vop's verified geometries added to such a database in one transaction (all
//!   or nothing), so `colmap mapper` runs next with no matcher;
//! - [`create`]: a complete database (cameras, rigs, frames, images, keypoints, descriptors,
//!   matches, two-view geometries) from vop's own features, written to a temporary file and renamed
//!   into place, so an existing file is never touched half-way.
//!
//! Types here are plain (names, features, matches): the pose-graph results that decide *which*
//! geometries to write are turned into [`TwoView`]s by vop-export.

use crate::detect::{Features, DESC_DIM};
use crate::error::{FeatureError, Result};
use rusqlite::{params, Connection};
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

mod blobs;

pub use blobs::{decode_features, BlobError};
use blobs::{read_blob, read_blob_part};

/// COLMAP `TwoViewGeometry::ConfigurationType` codes that vop writes.
pub mod config_type {
    /// No geometry.
    pub const UNDEFINED: u32 = 0;
    /// Too few inliers.
    pub const DEGENERATE: u32 = 1;
    /// Essential matrix (focal lengths known).
    pub const CALIBRATED: u32 = 2;
    /// Fundamental matrix.
    pub const UNCALIBRATED: u32 = 3;
}

/// COLMAP's pair id for image ids `a`, `b` (order-independent) and whether they were swapped.
pub fn pair_id(a: i64, b: i64) -> (i64, bool) {
    if a < b {
        (a * 2_147_483_647 + b, false)
    } else {
        (b * 2_147_483_647 + a, true)
    }
}

/// Inverse of [`pair_id`].
pub fn image_ids(pair_id: i64) -> (i64, i64) {
    (pair_id / 2_147_483_647, pair_id % 2_147_483_647)
}

/// What was written.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct DbSummary {
    /// Images written (0 when adding to an existing database).
    pub images: usize,
    /// Two-view geometries written.
    pub geometries: usize,
    /// Inlier matches in them.
    pub matches: usize,
}

/// An image of a new database.
#[derive(Debug, Clone)]
pub struct DbImage {
    /// Name relative to the image root.
    pub name: String,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Focal length in pixels, when known (EXIF).
    pub focal_px: Option<f64>,
}

/// The schema pycolmap 4.2.1 creates (read off `pycolmap.Database.open` on an empty file).
const SCHEMA: &str = "
CREATE TABLE rigs (rig_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, ref_sensor_id INTEGER NOT NULL, ref_sensor_type INTEGER NOT NULL);
CREATE UNIQUE INDEX rig_ref_sensor_assignment ON rigs(ref_sensor_id, ref_sensor_type);
CREATE TABLE rig_sensors (rig_id INTEGER NOT NULL, sensor_id INTEGER NOT NULL, sensor_type INTEGER NOT NULL, sensor_from_rig BLOB, FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE);
CREATE UNIQUE INDEX rig_sensor_assignment ON rig_sensors(sensor_id, sensor_type);
CREATE TABLE cameras (camera_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, model INTEGER NOT NULL, width INTEGER NOT NULL, height INTEGER NOT NULL, params BLOB, prior_focal_length INTEGER NOT NULL);
CREATE TABLE frames (frame_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, rig_id INTEGER NOT NULL, FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE);
CREATE TABLE frame_data (frame_id INTEGER NOT NULL, data_id INTEGER NOT NULL, sensor_id INTEGER NOT NULL, sensor_type INTEGER NOT NULL, FOREIGN KEY(frame_id) REFERENCES frames(frame_id) ON DELETE CASCADE);
CREATE UNIQUE INDEX frame_sensor_assignment ON frame_data(data_id, sensor_type);
CREATE TABLE images (image_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, name TEXT NOT NULL UNIQUE, camera_id INTEGER NOT NULL, CONSTRAINT image_id_check CHECK(image_id >= 0 and image_id < 2147483647), FOREIGN KEY(camera_id) REFERENCES cameras(camera_id));
CREATE UNIQUE INDEX index_name ON images(name);
CREATE TABLE pose_priors (pose_prior_id INTEGER PRIMARY KEY NOT NULL, corr_data_id INTEGER NOT NULL, corr_sensor_id INTEGER NOT NULL, corr_sensor_type INTEGER NOT NULL, position BLOB, position_covariance BLOB, gravity BLOB, coordinate_system INTEGER NOT NULL);
CREATE UNIQUE INDEX pose_prior_data_assignment ON pose_priors(corr_data_id, corr_sensor_id, corr_sensor_type);
CREATE TABLE keypoints (image_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE descriptors (image_id INTEGER PRIMARY KEY NOT NULL, type INTEGER NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE matches (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB);
CREATE TABLE two_view_geometries (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, config INTEGER NOT NULL, F BLOB, E BLOB, H BLOB, qvec BLOB, tvec BLOB, camera1 BLOB, camera2 BLOB);
";

/// COLMAP camera model id of SIMPLE_RADIAL (f, cx, cy, k).
const SIMPLE_RADIAL: i64 = 2;
/// COLMAP sensor type CAMERA.
const SENSOR_CAMERA: i64 = 0;

fn read_err(path: &Path, reason: impl std::fmt::Display) -> FeatureError {
    FeatureError::DatabaseRead {
        path: path.display().to_string(),
        reason: reason.to_string(),
    }
}

fn db_err(path: &Path, reason: impl std::fmt::Display) -> FeatureError {
    FeatureError::DatabaseWrite {
        path: path.display().to_string(),
        reason: reason.to_string(),
    }
}

fn f64_blob(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn check_schema(conn: &Connection, path: &Path) -> Result<()> {
    let want: &[(&str, &[&str])] = &[
        ("images", &["image_id", "name", "camera_id"]),
        ("matches", &["pair_id", "rows", "cols", "data"]),
        (
            "two_view_geometries",
            &[
                "pair_id", "rows", "cols", "data", "config", "F", "E", "H", "qvec", "tvec",
            ],
        ),
    ];
    for (table, cols) in want {
        let mut st = conn
            .prepare(&format!("PRAGMA table_info({table})"))
            .map_err(|e| db_err(path, e))?;
        let have: Vec<String> = st
            .query_map([], |r| r.get::<_, String>(1))
            .map_err(|e| db_err(path, e))?
            .filter_map(std::result::Result::ok)
            .collect();
        for c in *cols {
            if !have.iter().any(|h| h == c) {
                return Err(read_err(
                    path,
                    format!("not a COLMAP database of the expected schema: table {table} lacks column {c}"),
                ));
            }
        }
    }
    Ok(())
}

fn write_geometry(
    tx: &rusqlite::Transaction,
    id_a: i64,
    id_b: i64,
    v: &TwoView,
) -> rusqlite::Result<()> {
    let (pid, swapped) = pair_id(id_a, id_b);
    let mut data = Vec::with_capacity(v.matches.len() * 8);
    for m in v.matches {
        let (x, y) = if swapped { (m[1], m[0]) } else { (m[0], m[1]) };
        data.extend_from_slice(&x.to_le_bytes());
        data.extend_from_slice(&y.to_le_bytes());
    }
    let rows = v.matches.len() as i64;
    // F maps a → b; swapping the images transposes it.
    let f = v.f.map(|f| {
        if swapped {
            [f[0], f[3], f[6], f[1], f[4], f[7], f[2], f[5], f[8]]
        } else {
            f
        }
    });
    let e = v.e.map(|e| {
        if swapped {
            [e[0], e[3], e[6], e[1], e[4], e[7], e[2], e[5], e[8]]
        } else {
            e
        }
    });
    // Written as UNCALIBRATED with F, as COLMAP's own matcher does; no relative pose (qvec/tvec
    // NULL): the mapper estimates it. A stored identity pose would be taken as zero baseline.
    tx.execute(
        "INSERT OR REPLACE INTO matches (pair_id, rows, cols, data) VALUES (?1, ?2, 2, ?3)",
        params![pid, rows, data],
    )?;
    tx.execute(
        "INSERT OR REPLACE INTO two_view_geometries (pair_id, rows, cols, data, config, F, E, H, qvec, tvec) \
         VALUES (?1, ?2, 2, ?3, ?4, ?5, ?6, NULL, NULL, NULL)",
        params![
            pid,
            rows,
            data,
            i64::from(if rows > 0 { config_type::UNCALIBRATED } else { config_type::DEGENERATE }),
            f.map(|f| f64_blob(&f)),
            e.map(|e| f64_blob(&e)),
        ],
    )?;
    Ok(())
}

/// A source of two-view geometries in batches: called once with a writer, it calls the writer
/// with each batch in turn (see [`add_two_views_in_batches`]).
pub type TwoViewBatches<'s> =
    dyn FnMut(&mut dyn FnMut(&[TwoView]) -> Result<()>) -> Result<()> + 's;

/// One verified image pair to write: positions `a`, `b` in the image list, inlier matches
/// (keypoint index in a, in b), and the fundamental / essential matrix (row-major, a → b).
#[derive(Debug, Clone, Copy)]
pub struct TwoView<'a> {
    /// First image (position in the names or images given).
    pub a: usize,
    /// Second image.
    pub b: usize,
    /// Inlier matches.
    pub matches: &'a [[u32; 2]],
    /// Fundamental matrix.
    pub f: Option<[f64; 9]>,
    /// Essential matrix (calibrated pairs).
    pub e: Option<[f64; 9]>,
}

/// Keypoints and descriptors of `names` from the COLMAP database at `db`, in the order given,
/// with each image's size from the cameras table.
pub fn read_features(db: &Path, names: &[String]) -> Result<Vec<Features>> {
    let r = FeatureReader::open(db, names)?;
    (0..names.len()).map(|i| r.read(i)).collect()
}

/// Reads the features of named images from a COLMAP database one image at a time, so that a
/// caller holds only those it needs (8 192 SIFT features are 4.3 MB as f32).
#[derive(Debug)]
pub struct FeatureReader {
    path: std::path::PathBuf,
    conn: std::sync::Mutex<Connection>,
    /// Image id, width and height of each name, in the order given.
    images: Vec<(i64, u32, u32)>,
    names: Vec<String>,
}

impl FeatureReader {
    /// Opens `db` read-only and finds every one of `names` in it (an image missing from the
    /// database is an error now, not at its first read).
    pub fn open(db: &Path, names: &[String]) -> Result<Self> {
        let err = |r: String| read_err(db, r);
        let conn =
            rusqlite::Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
                .map_err(|e| err(e.to_string()))?;
        let mut ids = HashMap::new();
        {
            // Image sizes from the cameras table: the relative pose of an F-only pair uses
            // COLMAP's prior focal length, which needs them.
            let mut st = conn
                .prepare(
                    "SELECT images.image_id, images.name, cameras.width, cameras.height \
                         FROM images LEFT JOIN cameras ON images.camera_id = cameras.camera_id",
                )
                .map_err(|e| err(format!("not a COLMAP database ({e})")))?;
            let rows = st
                .query_map([], |r| {
                    Ok((
                        r.get::<_, i64>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, Option<i64>>(2)?.unwrap_or(0),
                        r.get::<_, Option<i64>>(3)?.unwrap_or(0),
                    ))
                })
                .map_err(|e| err(e.to_string()))?;
            for row in rows {
                let (id, name, w, h) = row.map_err(|e| err(e.to_string()))?;
                let size = |v: i64| u32::try_from(v).unwrap_or(0);
                ids.insert(name, (id, size(w), size(h)));
            }
        }
        let images = names
            .iter()
            .map(|name| {
                ids.get(name)
                    .copied()
                    .ok_or_else(|| err(format!("image {name} is not in the database")))
            })
            .collect::<Result<_>>()?;
        Ok(FeatureReader {
            path: db.to_path_buf(),
            conn: std::sync::Mutex::new(conn),
            images,
            names: names.to_vec(),
        })
    }

    /// Number of images.
    pub fn len(&self) -> usize {
        self.images.len()
    }

    /// True when no image was named.
    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }

    /// A key of image `i`'s features, independent of its name: the first 16 bytes of BLAKE3 over
    /// the keypoint and descriptor shapes and the first 64 KiB of each blob (SQLite reads only
    /// those pages). With COLMAP's features as the input, these are the photo's content: the
    /// index is ordered by them, and the photo files are never read.
    pub fn content_key(&self, i: usize) -> Result<[u8; 16]> {
        let err = |r: String| read_err(&self.path, r);
        let &(id, _, _) = self
            .images
            .get(i)
            .ok_or_else(|| err(format!("no image {i}")))?;
        let conn = self
            .conn
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let mut h = blake3::Hasher::new();
        for table in ["keypoints", "descriptors"] {
            let (rows, cols, head) = read_blob_part(&conn, table, id, "substr(data, 1, 65536)")
                .map_err(|e| err(format!("{table} of image {id}: {e}")))?;
            h.update(&rows.to_le_bytes());
            h.update(&cols.to_le_bytes());
            h.update(&head);
        }
        let mut key = [0; 16];
        key.copy_from_slice(&h.finalize().as_bytes()[..16]);
        Ok(key)
    }

    /// The features of image `i` (of the names given), read now.
    pub fn read(&self, i: usize) -> Result<Features> {
        let err = |r: String| read_err(&self.path, r);
        let (&(id, width, height), name) = self
            .images
            .get(i)
            .zip(self.names.get(i))
            .ok_or_else(|| err(format!("no image {i}")))?;
        let ((rows, cols, kp), (drows, dcols, desc)) = {
            let conn = self
                .conn
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            (
                read_blob(&conn, "keypoints", id)
                    .map_err(|e| err(format!("keypoints of {name}: {e}")))?,
                read_blob(&conn, "descriptors", id)
                    .map_err(|e| err(format!("descriptors of {name}: {e}")))?,
            )
        };
        let mut f = decode_features(rows, cols, &kp, drows, dcols, &desc)
            .map_err(|r| err(format!("{name}: {r}")))?;
        (f.width, f.height) = (width, height);
        Ok(f)
    }
}

/// The image ids of `names` in the database at `path`, `None` for a name it does not hold (read
/// only: for the init image ids vop prints beside a scene's mapper settings).
pub fn image_ids_of(path: &Path, names: &[&str]) -> Result<Vec<Option<i64>>> {
    let conn = Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
        .map_err(|e| db_err(path, e))?;
    conn.busy_timeout(std::time::Duration::from_millis(500))
        .map_err(|e| db_err(path, e))?;
    let mut st = conn
        .prepare("SELECT image_id FROM images WHERE name = ?1")
        .map_err(|e| db_err(path, format!("not a COLMAP database ({e})")))?;
    names
        .iter()
        .map(|n| match st.query_row([n], |r| r.get::<_, i64>(0)) {
            Ok(id) => Ok(Some(id)),
            Err(rusqlite::Error::QueryReturnedNoRows) => Ok(None),
            Err(e) => Err(db_err(path, e)),
        })
        .collect()
}

/// Adds verified two-view geometries to an existing COLMAP database whose keypoints they index
/// (`names[i]` is image `i` of the geometries). One transaction; a locked database or another schema
/// is an error and leaves the file untouched.
pub fn add_two_views(path: &Path, names: &[String], views: &[TwoView]) -> Result<DbSummary> {
    add_two_views_in_batches(path, names, &mut |write| write(views))
}

/// [`add_two_views`] with the geometries given a batch at a time: `batches` calls the writer it
/// gets once per batch, all inside the one transaction, so that a caller computing them (the dense
/// re-matching of every exported edge) holds one batch, not all of them.
pub fn add_two_views_in_batches(
    path: &Path,
    names: &[String],
    batches: &mut TwoViewBatches<'_>,
) -> Result<DbSummary> {
    if !path.is_file() {
        return Err(read_err(path, "database does not exist"));
    }
    let mut conn = Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_WRITE)
        .map_err(|e| db_err(path, e))?;
    conn.busy_timeout(std::time::Duration::from_millis(500))
        .map_err(|e| db_err(path, e))?;
    check_schema(&conn, path)?;
    let mut ids = Vec::with_capacity(names.len());
    for n in names {
        let id: i64 = conn
            .query_row("SELECT image_id FROM images WHERE name = ?1", [n], |r| {
                r.get(0)
            })
            .map_err(|_| read_err(path, format!("image {n} is not in the database")))?;
        ids.push(id);
    }
    let tx = conn
        .transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)
        .map_err(|e| {
            db_err(
                path,
                format!("cannot lock for writing (in use by another process?): {e}"),
            )
        })?;
    let (mut geometries, mut matches) = (0, 0);
    batches(&mut |views: &[TwoView]| {
        for v in views {
            let id = |i: usize| {
                ids.get(i)
                    .copied()
                    .ok_or_else(|| read_err(path, format!("image position {i} out of range")))
            };
            write_geometry(&tx, id(v.a)?, id(v.b)?, v).map_err(|e| db_err(path, e))?;
            matches += v.matches.len();
        }
        geometries += views.len();
        Ok(())
    })?;
    tx.commit().map_err(|e| db_err(path, e))?;
    // COLMAP's databases are in WAL mode: the commit lands in `DB-wal`, and the last connection
    // to close folds it back only if it may write. The `--colmap-db` reader (read-only) outlives
    // this one, so without a checkpoint every geometry stayed in the WAL file after vop exited
    // and a copy of the database file alone had none of them. Folded in here; a reader that holds
    // a snapshot makes it incomplete, which leaves the data committed, in the WAL.
    let (busy, _, _): (i64, i64, i64) = conn
        .query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?))
        })
        .map_err(|e| db_err(path, e))?;
    if busy != 0 {
        tracing::warn!(
            "{}: another process holds the database; the geometries are committed in its -wal file",
            path.display()
        );
    }
    Ok(DbSummary {
        images: 0,
        geometries,
        matches,
    })
}

/// Creates a complete COLMAP database at `path` from vop's features (`features(i)` for image
/// `i`) and verified two-view geometries. Built in a temporary file, then renamed over `path`.
pub fn create(
    path: &Path,
    images: &[DbImage],
    features: &dyn Fn(usize) -> Option<Arc<Features>>,
    views: &[TwoView],
) -> Result<DbSummary> {
    create_in_batches(path, images, features, &mut |write| write(views))
}

/// [`create`] with the geometries given a batch at a time, as [`add_two_views_in_batches`].
pub fn create_in_batches(
    path: &Path,
    images: &[DbImage],
    features: &dyn Fn(usize) -> Option<Arc<Features>>,
    batches: &mut TwoViewBatches<'_>,
) -> Result<DbSummary> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp =
        vop_io::atomic::temp_file_for(path, dir, ".vop-db-", ".db").map_err(|e| db_err(path, e))?;
    let (geometries, matches);
    {
        let mut conn = Connection::open(tmp.path()).map_err(|e| db_err(path, e))?;
        conn.execute_batch(SCHEMA).map_err(|e| db_err(path, e))?;
        let tx = conn.transaction().map_err(|e| db_err(path, e))?;
        let cams = shared_cameras(images);
        for (i, img) in images.iter().enumerate() {
            vop_io::names::check_name(&img.name)?;
            let id = (i + 1) as i64;
            let cam = cams[i];
            let insert = || -> rusqlite::Result<()> {
                if cam == id {
                    // First image of its camera: the camera and its rig (COLMAP 4 keeps one
                    // rig per camera, its only sensor).
                    let f = img
                        .focal_px
                        .unwrap_or(1.2 * f64::from(img.width.max(img.height)));
                    let params_blob = f64_blob(&[
                        f,
                        f64::from(img.width) / 2.0,
                        f64::from(img.height) / 2.0,
                        0.0,
                    ]);
                    tx.execute(
                        "INSERT INTO cameras (camera_id, model, width, height, params, prior_focal_length) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                        params![cam, SIMPLE_RADIAL, img.width, img.height, params_blob, i64::from(img.focal_px.is_some())],
                    )?;
                    tx.execute(
                        "INSERT INTO rigs (rig_id, ref_sensor_id, ref_sensor_type) VALUES (?1, ?1, ?2)",
                        params![cam, SENSOR_CAMERA],
                    )?;
                }
                tx.execute(
                    "INSERT INTO images (image_id, name, camera_id) VALUES (?1, ?2, ?3)",
                    params![id, img.name, cam],
                )?;
                tx.execute(
                    "INSERT INTO frames (frame_id, rig_id) VALUES (?1, ?2)",
                    params![id, cam],
                )?;
                tx.execute(
                    "INSERT INTO frame_data (frame_id, data_id, sensor_id, sensor_type) VALUES (?1, ?1, ?2, ?3)",
                    params![id, cam, SENSOR_CAMERA],
                )?;
                let feats = features(i).unwrap_or_default();
                let kp: Vec<u8> = feats
                    .keypoints
                    .iter()
                    .flat_map(|k| [k.x, k.y])
                    .flat_map(f32::to_le_bytes)
                    .collect();
                let desc: Vec<u8> = feats
                    .descriptors
                    .iter()
                    .map(|&d| (d * 512.0).round().clamp(0.0, 255.0) as u8)
                    .collect();
                let n = feats.keypoints.len() as i64;
                tx.execute(
                    "INSERT INTO keypoints (image_id, rows, cols, data) VALUES (?1, ?2, 2, ?3)",
                    params![id, n, kp],
                )?;
                tx.execute(
                    "INSERT INTO descriptors (image_id, type, rows, cols, data) VALUES (?1, 0, ?2, ?3, ?4)",
                    params![id, n, DESC_DIM as i64, desc],
                )?;
                Ok(())
            };
            insert().map_err(|e| db_err(path, format!("{}: {e}", img.name)))?;
        }
        let (mut written, mut inliers) = (0, 0);
        batches(&mut |views: &[TwoView]| {
            for v in views {
                write_geometry(&tx, (v.a + 1) as i64, (v.b + 1) as i64, v)
                    .map_err(|e| db_err(path, e))?;
                inliers += v.matches.len();
            }
            written += views.len();
            Ok(())
        })?;
        (geometries, matches) = (written, inliers);
        tx.commit().map_err(|e| db_err(path, e))?;
    }
    let file = std::fs::File::open(tmp.path()).map_err(|e| db_err(path, e))?;
    file.sync_all().map_err(|e| db_err(path, e))?;
    tmp.persist(path).map_err(|e| db_err(path, e.error))?;
    Ok(DbSummary {
        images: images.len(),
        geometries,
        matches,
    })
}

/// The camera id of each image (1-based; an image's own id when it opens a camera). Images share
/// a camera when size and known focal length (EXIF or `--focal`) are equal, as COLMAP's
/// `feature_extractor` groups them: bundle adjustment then refines one focal length for a
/// whole drone flight instead of one per photo. Without a known focal length every image keeps
/// its own camera (internet photos: same size, different lenses).
fn shared_cameras(images: &[DbImage]) -> Vec<i64> {
    let mut first: HashMap<(u32, u32, u64), i64> = HashMap::new();
    images
        .iter()
        .enumerate()
        .map(|(i, img)| {
            let id = (i + 1) as i64;
            match img.focal_px {
                Some(f) => *first
                    .entry((img.width, img.height, f.to_bits()))
                    .or_insert(id),
                None => id,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_ids_follow_colmap() {
        assert_eq!(pair_id(1, 2), (2_147_483_649, false));
        assert_eq!(pair_id(2, 1), (2_147_483_649, true));
        assert_eq!(image_ids(pair_id(7, 3).0), (3, 7));
    }

    #[test]
    fn foreign_schema_is_refused_and_untouched() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("other.db");
        let c = Connection::open(&p).unwrap();
        c.execute_batch("CREATE TABLE images (id INTEGER, title TEXT);")
            .unwrap();
        drop(c);
        let before = std::fs::read(&p).unwrap();
        let e = add_two_views(&p, &[], &[]).unwrap_err().to_string();
        assert!(e.contains("other.db") && e.contains("schema"), "{e}");
        assert_eq!(std::fs::read(&p).unwrap(), before);
    }

    #[test]
    fn locked_database_is_an_error_not_a_hang() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("db.db");
        let c = Connection::open(&p).unwrap();
        c.execute_batch(SCHEMA).unwrap();
        c.execute("INSERT INTO cameras VALUES (1, 2, 10, 10, NULL, 0)", [])
            .unwrap();
        c.execute("INSERT INTO images VALUES (1, 'a.jpg', 1)", [])
            .unwrap();
        c.execute_batch("BEGIN EXCLUSIVE; INSERT INTO matches VALUES (5, 0, 2, NULL);")
            .unwrap();
        let e = add_two_views(&p, &["a.jpg".into()], &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("db.db"), "{e}");
        c.execute_batch("ROLLBACK").unwrap();
    }

    /// A WAL-mode database (as COLMAP writes them) with one camera and `names` as images 1, 2, ….
    fn wal_database(p: &Path, names: &[String]) -> Connection {
        let c = Connection::open(p).unwrap();
        c.execute_batch("PRAGMA journal_mode=WAL;").unwrap();
        c.execute_batch(SCHEMA).unwrap();
        c.execute("INSERT INTO cameras VALUES (1, 2, 10, 10, NULL, 0)", [])
            .unwrap();
        for (i, name) in names.iter().enumerate() {
            c.execute(
                "INSERT INTO images VALUES (?1, ?2, 1)",
                params![i as i64 + 1, name],
            )
            .unwrap();
        }
        c
    }

    #[test]
    fn geometries_reach_the_database_file_while_a_reader_is_open() {
        // COLMAP writes its databases in WAL mode; `--colmap-db` keeps its read-only feature
        // connection open while the geometries are written.
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("colmap.db");
        let names = ["a.jpg".to_string(), "b.jpg".to_string()];
        drop(wal_database(&p, &names));
        let reader = FeatureReader::open(&p, &names).unwrap();
        let matches = [[0u32, 1u32], [2, 3]];
        let view = TwoView {
            a: 0,
            b: 1,
            matches: &matches,
            f: Some([0.0, 0.0, 0.1, 0.0, 0.0, -0.2, -0.1, 0.2, 1.0]),
            e: None,
        };
        add_two_views(&p, &names, &[view]).unwrap();
        drop(reader);
        // What a user copying the database file (and not its -wal) gets.
        let copy = d.path().join("copy.db");
        std::fs::copy(&p, &copy).unwrap();
        let c = Connection::open(&copy).unwrap();
        let n: i64 = c
            .query_row("SELECT COUNT(*) FROM two_view_geometries", [], |r| r.get(0))
            .unwrap();
        assert_eq!(n, 1, "the geometry is in the database file itself");
    }

    #[test]
    fn batches_are_one_transaction_beside_a_reader() {
        // `--colmap-db` re-matches each batch of exported edges from features it reads through
        // its read-only connection while the geometries' transaction is open.
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("colmap.db");
        let names: Vec<String> = (0..4).map(|i| format!("{i}.jpg")).collect();
        let c = wal_database(&p, &names);
        for id in 1..=names.len() as i64 {
            let kp: Vec<u8> = [1.0f32, 2.0].iter().flat_map(|v| v.to_le_bytes()).collect();
            c.execute(
                "INSERT INTO keypoints VALUES (?1, 1, 2, ?2)",
                params![id, kp],
            )
            .unwrap();
            c.execute(
                "INSERT INTO descriptors VALUES (?1, 0, 1, 128, ?2)",
                params![id, vec![7u8; 128]],
            )
            .unwrap();
        }
        drop(c);
        let matches: Vec<[u32; 2]> = (0..6).map(|k| [k, k + 1]).collect();
        let views: Vec<TwoView> = [(0, 1), (1, 2), (2, 3), (0, 3), (1, 3)]
            .iter()
            .enumerate()
            .map(|(k, &(a, b))| TwoView {
                a,
                b,
                matches: &matches[..=k],
                f: Some([0.0, 0.0, 0.1, 0.0, 0.0, -0.2, -0.1, 0.2, k as f64]),
                e: None,
            })
            .collect();
        let rows = |path: &Path| -> Vec<(i64, Vec<u8>, Option<Vec<u8>>)> {
            let c = Connection::open(path).unwrap();
            let mut st = c
                .prepare("SELECT pair_id, data, F FROM two_view_geometries ORDER BY pair_id")
                .unwrap();
            let r = st
                .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
                .unwrap()
                .map(Result::unwrap)
                .collect();
            r
        };
        let whole = d.path().join("whole.db");
        std::fs::copy(&p, &whole).unwrap();
        let s = add_two_views(&whole, &names, &views).unwrap();

        let reader = FeatureReader::open(&p, &names).unwrap();
        // A batch that fails leaves nothing written.
        let e = add_two_views_in_batches(&p, &names, &mut |write| {
            write(&views[..2])?;
            Err(db_err(&p, "the third batch failed"))
        })
        .unwrap_err();
        assert!(e.to_string().contains("third batch"), "{e}");
        assert!(rows(&p).is_empty(), "a failed run wrote geometries");
        let mut read = 0;
        let b = add_two_views_in_batches(&p, &names, &mut |write| {
            for batch in views.chunks(2) {
                for v in batch {
                    read += reader.read(v.a)?.keypoints.len() + reader.read(v.b)?.keypoints.len();
                }
                write(batch)?;
            }
            Ok(())
        })
        .unwrap();
        drop(reader);
        assert_eq!(read, 2 * views.len());
        assert_eq!((b.geometries, b.matches), (s.geometries, s.matches));
        assert_eq!((b.geometries, b.matches), (5, 15));
        assert_eq!(
            rows(&p),
            rows(&whole),
            "batches wrote other rows than one call"
        );
    }

    #[test]
    fn colmap_blob_shapes_that_overflow_are_errors() {
        // 2-column keypoints whose descriptor size (rows × 128) overflows usize.
        let rows = (usize::MAX / 128 + 1) as i64;
        assert!(decode_features(0, 2, &[], rows, 128, &[]).is_err());
        assert!(decode_features(1, 2, &[0; 8], -1, 128, &[]).is_err());
        assert!(decode_features(1, 2, &[0; 8], 1, 128, &[0; 127]).is_err());
        assert!(decode_features(-3, 2, &[], 0, 128, &[]).is_err());
        let f = decode_features(1, 4, &[0; 16], 1, 128, &[1; 128]).unwrap();
        assert_eq!((f.keypoints.len(), f.descriptors.len()), (1, 128));
    }

    #[test]
    fn images_of_one_camera_share_its_intrinsics() {
        let img = |name: &str, w, h, f| DbImage {
            name: name.into(),
            width: w,
            height: h,
            focal_px: f,
        };
        // A drone flight (same size, same EXIF focal), one frame of another size, and two
        // photos without EXIF: four cameras for six images.
        let images = [
            img("a.jpg", 1024, 576, Some(650.0)),
            img("b.jpg", 1024, 576, Some(650.0)),
            img("c.jpg", 576, 1024, Some(650.0)),
            img("d.jpg", 1024, 576, Some(650.0)),
            img("e.jpg", 800, 600, None),
            img("f.jpg", 800, 600, None),
        ];
        assert_eq!(shared_cameras(&images), vec![1, 1, 3, 1, 5, 6]);
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("new.db");
        create(&p, &images, &|_| None, &[]).unwrap();
        let c = Connection::open(&p).unwrap();
        let col = |sql: &str| -> Vec<i64> {
            let mut st = c.prepare(sql).unwrap();
            st.query_map([], |r| r.get(0))
                .unwrap()
                .map(|v| v.unwrap())
                .collect()
        };
        assert_eq!(
            col("SELECT camera_id FROM cameras ORDER BY camera_id"),
            vec![1, 3, 5, 6]
        );
        assert_eq!(
            col("SELECT rig_id FROM rigs ORDER BY rig_id"),
            vec![1, 3, 5, 6]
        );
        let want = vec![1, 1, 3, 1, 5, 6];
        assert_eq!(col("SELECT camera_id FROM images ORDER BY image_id"), want);
        assert_eq!(col("SELECT rig_id FROM frames ORDER BY frame_id"), want);
        assert_eq!(
            col("SELECT sensor_id FROM frame_data ORDER BY frame_id"),
            want
        );
        assert_eq!(
            col("SELECT prior_focal_length FROM cameras ORDER BY camera_id"),
            vec![1, 1, 0, 0]
        );
    }
}
