//! On-disk cache of the built-in verifier's features, so re-running `vop graph` / `vop pairs` with
//! other builder settings (or after adding photos) never extracts an image twice.
//!
//! One file per image, named by the BLAKE3 hash of the image's bytes, the feature settings and the
//! extractor's revision, so an edited photo, a changed setting or a new extractor is simply a miss. Values are stored exactly (f32), so a
//! run from the cache gives byte-identical results to a run without it. Layout (little-endian):
//! ```text
//! "VOPFEAT\0" | u32 version | u32 0 | u64 header length | header JSON
//! keypoints: n × (x, y, scale, orientation, response) f32 | descriptors: n × 128 f32
//! BLAKE3 of all preceding bytes (32 bytes)
//! ```
//! A damaged or foreign cache file is a miss (logged), never an error: the cache only saves time.

use crate::detect::{FeatureConfig, Features, Keypoint, DESC_DIM};
use crate::error::{FeatureError, Result};
use std::path::{Path, PathBuf};
use vop_io::IoError;

const MAGIC: &[u8; 8] = b"VOPFEAT\0";
/// Version of the cache file layout.
pub const CACHE_VERSION: u32 = 1;

#[derive(serde::Serialize, serde::Deserialize)]
struct Header {
    format: String,
    version: u32,
    width: u32,
    height: u32,
    keypoints: usize,
    focal_px: Option<f64>,
}

/// A folder of cached feature files.
#[derive(Debug, Clone)]
pub struct FeatureCache {
    dir: PathBuf,
    settings: Vec<u8>,
}

impl FeatureCache {
    /// Opens (creating it if needed) the cache folder `dir` for features made with `cfg`.
    pub fn new(dir: &Path, cfg: &FeatureConfig) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| IoError::write(dir, e))?;
        let settings = serde_json::to_vec(cfg).map_err(|e| FeatureError::Cache {
            path: dir.display().to_string(),
            reason: e.to_string(),
        })?;
        Ok(FeatureCache {
            dir: dir.to_path_buf(),
            settings,
        })
    }

    /// Cache file of an image with these bytes.
    pub fn path_for(&self, image_bytes: &[u8]) -> PathBuf {
        let mut h = blake3::Hasher::new();
        h.update(image_bytes);
        h.update(&self.settings);
        h.update(&CACHE_VERSION.to_le_bytes());
        h.update(&crate::detect::EXTRACTOR_REVISION.to_le_bytes());
        self.dir
            .join(format!("{}.vopf", &h.finalize().to_hex()[..32]))
    }

    /// Cached features and EXIF focal of an image with these bytes; `None` on a miss.
    pub fn load(&self, image_bytes: &[u8]) -> Option<(Features, Option<f64>)> {
        let path = self.path_for(image_bytes);
        let bytes = std::fs::read(&path).ok()?;
        match decode(&bytes) {
            Ok(v) => Some(v),
            Err(why) => {
                tracing::warn!("{}: ignoring feature cache file: {why}", path.display());
                None
            }
        }
    }

    /// Stores features atomically (temp file + rename).
    pub fn store(&self, image_bytes: &[u8], f: &Features, focal_px: Option<f64>) -> Result<()> {
        let path = self.path_for(image_bytes);
        let bytes = encode(f, focal_px);
        Ok(vop_io::atomic::write_atomic(&path, |w| {
            w.write_all(&bytes)
        })?)
    }
}

pub(crate) fn encode(f: &Features, focal_px: Option<f64>) -> Vec<u8> {
    let header = Header {
        format: "vop-features".into(),
        version: CACHE_VERSION,
        width: f.width,
        height: f.height,
        keypoints: f.keypoints.len(),
        focal_px,
    };
    let json = serde_json::to_vec(&header).unwrap_or_default();
    let mut out = Vec::with_capacity(24 + json.len() + f.keypoints.len() * (20 + DESC_DIM * 4));
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&CACHE_VERSION.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    for k in &f.keypoints {
        for v in [k.x, k.y, k.scale, k.orientation, k.response] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    for v in &f.descriptors {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let hash = blake3::hash(&out);
    out.extend_from_slice(hash.as_bytes());
    out
}

/// Parses a cache file; every inconsistency is an error message, never a panic.
pub fn decode(bytes: &[u8]) -> std::result::Result<(Features, Option<f64>), String> {
    if bytes.len() < 24 + 32 || &bytes[..8] != MAGIC {
        return Err("not a vop feature file".into());
    }
    let body = bytes.len() - 32;
    if blake3::hash(&bytes[..body]).as_bytes() != &bytes[body..] {
        return Err("checksum mismatch".into());
    }
    let word = |o: usize| u32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
    if word(8) != CACHE_VERSION {
        return Err(format!("version {}", word(8)));
    }
    let hlen = u64::from_le_bytes(bytes[16..24].try_into().map_err(|_| "header")?);
    let hlen = usize::try_from(hlen).map_err(|_| "header length")?;
    let hend = 24usize
        .checked_add(hlen)
        .filter(|&e| e <= body)
        .ok_or("header length")?;
    let h: Header = serde_json::from_slice(&bytes[24..hend]).map_err(|e| e.to_string())?;
    let n = h.keypoints;
    let need = n
        .checked_mul(20 + DESC_DIM * 4)
        .and_then(|x| x.checked_add(hend))
        .ok_or("sizes overflow")?;
    if need != body || h.format != "vop-features" {
        return Err("sizes do not match the header".into());
    }
    let f32_at =
        |o: usize| f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
    let keypoints = (0..n)
        .map(|i| {
            let o = hend + i * 20;
            Keypoint {
                x: f32_at(o),
                y: f32_at(o + 4),
                scale: f32_at(o + 8),
                orientation: f32_at(o + 12),
                response: f32_at(o + 16),
            }
        })
        .collect();
    let dstart = hend + n * 20;
    let descriptors = (0..n * DESC_DIM).map(|i| f32_at(dstart + i * 4)).collect();
    Ok((
        Features {
            keypoints,
            descriptors,
            width: h.width,
            height: h.height,
        },
        h.focal_px,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_exact_and_damage_is_a_miss() {
        let d = tempfile::tempdir().unwrap();
        let cache = FeatureCache::new(&d.path().join("fc"), &FeatureConfig::default()).unwrap();
        let f = Features {
            keypoints: vec![Keypoint {
                x: 1.5,
                y: -2.25,
                scale: 3.0,
                orientation: 0.1,
                response: 7.0,
            }],
            descriptors: (0..DESC_DIM).map(|i| i as f32 / 1000.0).collect(),
            width: 640,
            height: 480,
        };
        assert!(cache.load(b"image").is_none());
        cache.store(b"image", &f, Some(812.5)).unwrap();
        let (g, focal) = cache.load(b"image").unwrap();
        assert_eq!(focal, Some(812.5));
        assert_eq!(g.descriptors, f.descriptors);
        assert_eq!((g.keypoints[0].x, g.keypoints[0].y), (1.5, -2.25));
        // Other bytes or other settings: a different file.
        assert!(cache.load(b"image2").is_none());
        let other = FeatureCache::new(
            &d.path().join("fc"),
            &FeatureConfig {
                max_keypoints: 7,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(other.load(b"image").is_none());
        // A flipped byte: ignored, not trusted.
        let p = cache.path_for(b"image");
        let mut bytes = std::fs::read(&p).unwrap();
        let k = bytes.len() / 2;
        bytes[k] ^= 1;
        std::fs::write(&p, &bytes).unwrap();
        assert!(cache.load(b"image").is_none());
        assert!(decode(&bytes[..10]).is_err());
    }
}
