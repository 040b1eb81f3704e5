//! COLMAP's keypoint and descriptor blobs, read and checked: a blob whose size does not match its
//! rows and columns, or keypoints of a width COLMAP never writes, is a typed error.

use crate::detect::{Features, Keypoint, DESC_DIM};

/// `(rows, cols, data)` of image `id` in a COLMAP blob table (`keypoints`, `descriptors`).
pub(super) fn read_blob(
    conn: &rusqlite::Connection,
    table: &str,
    id: i64,
) -> rusqlite::Result<(i64, i64, Vec<u8>)> {
    read_blob_part(conn, table, id, "data")
}

/// `rows`, `cols` and the SQL expression `data` (the blob, or a part of it) of image `id`.
pub(super) fn read_blob_part(
    conn: &rusqlite::Connection,
    table: &str,
    id: i64,
    data: &str,
) -> rusqlite::Result<(i64, i64, Vec<u8>)> {
    conn.query_row(
        &format!("SELECT rows, cols, {data} FROM {table} WHERE image_id = ?1"),
        [id],
        |r| {
            Ok((
                r.get(0)?,
                r.get(1)?,
                r.get::<_, Option<Vec<u8>>>(2)?.unwrap_or_default(),
            ))
        },
    )
}

/// Why a pair of COLMAP feature blobs cannot be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum BlobError {
    /// Keypoint rows other than 2, 4 or 6 columns, or a negative row count.
    #[error("keypoints blob has shape {rows}×{cols}")]
    KeypointShape {
        /// Rows the database says.
        rows: i64,
        /// Columns the database says.
        cols: i64,
    },
    /// The declared keypoint shape does not fit in memory.
    #[error("keypoint size overflows")]
    KeypointOverflow,
    /// The keypoint blob is not rows × cols float32s.
    #[error("keypoints blob has {got} bytes, expected {expected}")]
    KeypointBytes {
        /// Bytes in the blob.
        got: usize,
        /// rows × cols × 4.
        expected: usize,
    },
    /// The descriptors are not rows × 128 bytes.
    #[error("descriptors blob has shape {rows}×{cols}, {bytes} bytes")]
    DescriptorShape {
        /// Rows the database says.
        rows: i64,
        /// Columns the database says.
        cols: i64,
        /// Bytes in the blob.
        bytes: usize,
    },
}

/// Decodes COLMAP keypoint (float32, 2/4/6 columns) and descriptor (uint8, 128 columns) blobs.
pub fn decode_features(
    rows: i64,
    cols: i64,
    kp: &[u8],
    drows: i64,
    dcols: i64,
    desc: &[u8],
) -> std::result::Result<Features, BlobError> {
    if rows < 0 || !(cols == 2 || cols == 4 || cols == 6) {
        return Err(BlobError::KeypointShape { rows, cols });
    }
    let (rows, cols) = (rows as usize, cols as usize);
    let expected = rows
        .checked_mul(cols * 4)
        .ok_or(BlobError::KeypointOverflow)?;
    if kp.len() != expected {
        return Err(BlobError::KeypointBytes {
            got: kp.len(),
            expected,
        });
    }
    if usize::try_from(drows) != Ok(rows)
        || usize::try_from(dcols) != Ok(DESC_DIM)
        || rows.checked_mul(DESC_DIM) != Some(desc.len())
    {
        return Err(BlobError::DescriptorShape {
            rows: drows,
            cols: dcols,
            bytes: desc.len(),
        });
    }
    let mut f = Features::default();
    for r in 0..rows {
        let at = |c: usize| {
            let o = (r * cols + c) * 4;
            f32::from_le_bytes([kp[o], kp[o + 1], kp[o + 2], kp[o + 3]])
        };
        // COLMAP's keypoint rows: x y, x y scale orientation, or x y a11 a12 a21 a22 (the
        // affine shape, whose scale is the mean length of its columns, as COLMAP computes it).
        let (scale, orientation) = match cols {
            4 => (at(2), at(3)),
            6 => (
                0.5 * (at(2).hypot(at(4)) + at(3).hypot(at(5))),
                at(4).atan2(at(2)),
            ),
            _ => (1.0, 0.0),
        };
        f.keypoints.push(Keypoint {
            x: at(0),
            y: at(1),
            scale,
            orientation,
            response: 0.0,
        });
        let d = &desc[r * DESC_DIM..(r + 1) * DESC_DIM];
        let n = d
            .iter()
            .map(|&v| f32::from(v).powi(2))
            .sum::<f32>()
            .sqrt()
            .max(1e-6);
        f.descriptors.extend(d.iter().map(|&v| f32::from(v) / n));
    }
    Ok(f)
}
