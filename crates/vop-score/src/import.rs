//! Embeddings from elsewhere: an `.npz` (numpy's `np.savez`) with
//!
//! | array | dtype | shape |
//! |---|---|---|
//! | `names` | fixed-width string (`<U…` or `|S…`) | [N] — relative image paths, as in every vop file |
//! | `patches` | float32 (or float64) | [N, 256, D] — patch embeddings, row-major 16 × 16 grid |
//! | `global` | float32 (or float64) | [N, G] — [CLS] / global descriptors |
//!
//! A user with a GPU runs DINOv2 + the VOP head (or any patch model) in PyTorch and hands vop the
//! result. Values are stored as given (patches f16, globals f32): retrieval normalises patches
//! before the radius search, and the reference prefilter uses the raw [CLS] dot products, as the
//! authors' code does. Every problem is a one-line error naming the file.

use crate::embed::{EmbedderId, Embedding};
use crate::error::{Result, ScoreError};
use crate::index::{ImportedFrom, Index, IndexedImage};
use crate::preprocess::Layout;
use crate::PATCHES;
use std::collections::{HashMap, HashSet};
use std::io::Read;
use std::path::Path;

/// Name recorded as the embedder of an imported index. Retrieval treats it like a learned model
/// (TF-IDF on, ε at the median), since imported embeddings come from one.
pub const IMPORTED_EMBEDDER: &str = "imported";

/// Largest magnitude f16 storage holds.
const F16_MAX: f32 = 65_504.0;

/// One array of an `.npy` file.
#[derive(Debug)]
struct Npy {
    descr: String,
    shape: Vec<usize>,
    data: Vec<u8>,
}

fn bad(path: &Path, reason: impl Into<String>) -> ScoreError {
    ScoreError::Import {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

/// Parses the `.npy` header (format versions 1–3) and returns the array.
fn parse_npy(bytes: Vec<u8>, what: &str) -> std::result::Result<Npy, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(format!("{what}: not an .npy array"));
    }
    let (hlen, start): (usize, usize) = match bytes[6] {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(format!("{what}: unsupported .npy version {v}")),
    };
    let end = start
        .checked_add(hlen)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| format!("{what}: truncated header"))?;
    let header = std::str::from_utf8(&bytes[start..end])
        .map_err(|_| format!("{what}: header is not text"))?;
    let field = |key: &str| -> Option<&str> {
        let k = header.find(&format!("'{key}'"))?;
        let rest = header[k + key.len() + 2..].trim_start().strip_prefix(':')?;
        Some(rest.trim_start())
    };
    let descr = field("descr")
        .and_then(|r| r.strip_prefix('\''))
        .and_then(|r| r.split('\'').next())
        .ok_or_else(|| format!("{what}: header has no dtype"))?
        .to_string();
    if field("fortran_order").is_some_and(|r| r.starts_with("True")) {
        return Err(format!(
            "{what}: Fortran-ordered array; save it with np.ascontiguousarray"
        ));
    }
    let shape_txt = field("shape")
        .and_then(|r| r.strip_prefix('('))
        .and_then(|r| r.split(')').next())
        .ok_or_else(|| format!("{what}: header has no shape"))?;
    let shape = shape_txt
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| format!("{what}: bad shape {shape_txt:?}"))
        })
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let mut data = bytes;
    data.drain(..end);
    Ok(Npy { descr, shape, data })
}

impl Npy {
    fn count(&self) -> Option<usize> {
        self.shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d))
    }

    /// The values as f32 (from little-endian float32 or float64).
    fn floats(&self, what: &str) -> std::result::Result<Vec<f32>, String> {
        let n = self
            .count()
            .ok_or_else(|| format!("{what}: shape overflows"))?;
        let width = match self.descr.as_str() {
            "<f4" => 4,
            "<f8" => 8,
            d => return Err(format!("{what}: dtype {d}, expected float32 (<f4)")),
        };
        if n.checked_mul(width) != Some(self.data.len()) {
            return Err(format!(
                "{what}: {} bytes of data for shape {:?}",
                self.data.len(),
                self.shape
            ));
        }
        Ok(if width == 4 {
            self.data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        } else {
            self.data
                .chunks_exact(8)
                .map(|c| {
                    let mut b = [0u8; 8];
                    b.copy_from_slice(c);
                    f64::from_le_bytes(b) as f32
                })
                .collect()
        })
    }

    /// The values as strings (fixed-width `<U` UTF-32 or `|S` bytes, NUL-padded).
    fn strings(&self, what: &str) -> std::result::Result<Vec<String>, String> {
        let n = self
            .count()
            .ok_or_else(|| format!("{what}: shape overflows"))?;
        let d = self.descr.as_str();
        let (unicode, chars) = if let Some(w) = d.strip_prefix("<U") {
            (true, w)
        } else if let Some(w) = d.strip_prefix("|S") {
            (false, w)
        } else {
            return Err(format!(
                "{what}: dtype {d}; save names as fixed-width strings (np.array(names, dtype=str)), \
                 not objects"
            ));
        };
        let chars: usize = chars
            .parse()
            .map_err(|_| format!("{what}: bad string dtype {d}"))?;
        let item = if unicode { chars * 4 } else { chars };
        if item == 0 || n.checked_mul(item) != Some(self.data.len()) {
            return Err(format!(
                "{what}: data does not fit dtype {d} and shape {:?}",
                self.shape
            ));
        }
        self.data
            .chunks_exact(item)
            .map(|c| {
                if unicode {
                    c.chunks_exact(4)
                        .map(|u| u32::from_le_bytes([u[0], u[1], u[2], u[3]]))
                        .take_while(|&u| u != 0)
                        .map(|u| {
                            char::from_u32(u).ok_or_else(|| format!("{what}: invalid character"))
                        })
                        .collect()
                } else {
                    let end = c.iter().position(|&b| b == 0).unwrap_or(c.len());
                    String::from_utf8(c[..end].to_vec())
                        .map_err(|_| format!("{what}: a name is not UTF-8"))
                }
            })
            .collect()
    }
}

/// The three arrays of an embeddings file.
#[derive(Debug)]
pub struct ImportedEmbeddings {
    /// Image names.
    pub names: Vec<String>,
    /// Per image, 256 × D patch values and G global values.
    pub embeddings: Vec<Embedding>,
    /// D.
    pub dim: usize,
    /// G.
    pub global_dim: usize,
    /// BLAKE3 of the file.
    pub blake3: String,
}

/// Reads and checks an embeddings file (see the module documentation).
pub fn read_npz(path: &Path) -> Result<ImportedEmbeddings> {
    let bytes = std::fs::read(path).map_err(|e| ScoreError::read(path, e))?;
    let hash = blake3::hash(&bytes).to_hex().to_string();
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(bytes))
        .map_err(|e| bad(path, format!("not an .npz (zip) file: {e}")))?;
    let mut arrays = HashMap::new();
    for key in ["names", "patches", "global"] {
        let mut entry = zip.by_name(&format!("{key}.npy")).map_err(|_| {
            bad(
                path,
                format!("no array `{key}` (need names, patches, global)"),
            )
        })?;
        let mut buf = Vec::new();
        entry
            .read_to_end(&mut buf)
            .map_err(|e| bad(path, format!("{key}: {e}")))?;
        arrays.insert(key, parse_npy(buf, key).map_err(|r| bad(path, r))?);
    }
    let (names, patches, global) = (&arrays["names"], &arrays["patches"], &arrays["global"]);
    let names = names.strings("names").map_err(|r| bad(path, r))?;
    let pv = patches.floats("patches").map_err(|r| bad(path, r))?;
    let gv = global.floats("global").map_err(|r| bad(path, r))?;
    embeddings_from_arrays(path, names, (pv, &patches.shape), (gv, &global.shape), hash)
}

/// Checks embeddings given as arrays (flat values with their shapes: patches `[N, 256, D]`,
/// global `[N, G]`, one name per row) the way an `.npz` is checked; `origin` names them in
/// errors and `blake3` identifies them (the embedder's model hash).
pub fn embeddings_from_arrays(
    origin: &Path,
    names: Vec<String>,
    (pv, patches_shape): (Vec<f32>, &[usize]),
    (gv, global_shape): (Vec<f32>, &[usize]),
    blake3: String,
) -> Result<ImportedEmbeddings> {
    let path = origin;
    let n = names.len();
    let (p, d) = match patches_shape[..] {
        [pn, p, d] if pn == n => (p, d),
        _ => {
            return Err(bad(
                path,
                format!("patches has shape {patches_shape:?}, expected [{n}, 256, D]"),
            ))
        }
    };
    if p != PATCHES || d == 0 {
        return Err(bad(
            path,
            format!(
                "patches has {p} patches of dimension {d} per image; vop's grid is 16 × 16 = 256"
            ),
        ));
    }
    let g = match global_shape[..] {
        [gn, g] if gn == n && g > 0 => g,
        _ => {
            return Err(bad(
                path,
                format!("global has shape {global_shape:?}, expected [{n}, G]"),
            ))
        }
    };
    if pv.len() != n * p * d || gv.len() != n * g {
        return Err(bad(path, "array values do not match their shapes"));
    }
    if let Some(k) = pv.iter().position(|x| !x.is_finite() || x.abs() > F16_MAX) {
        let (img, rest) = (k / (p * d), k % (p * d));
        return Err(bad(
            path,
            format!(
                "patches of {} (patch {}, value {}) is not finite or beyond ±65504, which f16 storage cannot hold",
                names[img],
                rest / d,
                pv[k]
            ),
        ));
    }
    if let Some(k) = gv.iter().position(|x| !x.is_finite()) {
        return Err(bad(
            path,
            format!("global of {} is not finite", names[k / g]),
        ));
    }
    let mut seen = HashSet::new();
    for name in &names {
        vop_io::names::check_name(name)?;
        if !seen.insert(name.as_str()) {
            return Err(bad(path, format!("image {name} appears twice")));
        }
    }
    let embeddings = (0..n)
        .map(|i| Embedding {
            patches: pv[i * p * d..(i + 1) * p * d].to_vec(),
            global: gv[i * g..(i + 1) * g].to_vec(),
        })
        .collect();
    Ok(ImportedEmbeddings {
        names,
        embeddings,
        dim: d,
        global_dim: g,
        blake3,
    })
}

/// The embedder identity of imported embeddings.
fn imported_id(imp: &ImportedEmbeddings) -> EmbedderId {
    EmbedderId {
        name: IMPORTED_EMBEDDER.into(),
        version: 1,
        model_hash: Some(imp.blake3.clone()),
        dim: imp.dim,
        global_dim: imp.global_dim,
        layout: Layout::Reference,
    }
}

/// An in-memory index of embeddings with no image files behind them (sizes and focal lengths
/// unknown): for retrieval alone, e.g. from Python with a model's own patch embeddings. Images
/// are sorted by name, as every index is.
pub fn index_without_images(imp: ImportedEmbeddings, origin: &str) -> Result<Index> {
    let mut order: Vec<usize> = (0..imp.names.len()).collect();
    order.sort_by(|&a, &b| imp.names[a].cmp(&imp.names[b]));
    let images = order
        .iter()
        .map(|&i| IndexedImage {
            name: imp.names[i].clone(),
            width: 0,
            height: 0,
            focal_px: None,
        })
        .collect();
    let embs: Vec<Embedding> = order.iter().map(|&i| imp.embeddings[i].clone()).collect();
    Ok(
        Index::from_embeddings(imported_id(&imp), images, &embs)?.with_imported(ImportedFrom {
            file: origin.into(),
            blake3: imp.blake3,
        }),
    )
}

/// An index of the embeddings in `file` for the images under `root`: every name must be an image
/// there (its size and EXIF focal length are read from it). Images under `root` without an
/// embedding are returned as skipped.
pub fn index_from_npz(file: &Path, root: &Path) -> Result<(Index, Vec<vop_io::Skipped>)> {
    let imp = read_npz(file)?;
    let found =
        vop_io::image_io::discover_images(root, vop_io::image_io::DiscoverOptions::default())?;
    let on_disk: HashMap<&str, &Path> = found
        .images
        .iter()
        .map(|e| (e.name.as_str(), e.path.as_path()))
        .collect();
    let mut order: Vec<usize> = (0..imp.names.len()).collect();
    order.sort_by(|&a, &b| imp.names[a].cmp(&imp.names[b]));
    let mut images = Vec::with_capacity(order.len());
    for &i in &order {
        let name = &imp.names[i];
        let p = on_disk.get(name.as_str()).ok_or_else(|| {
            bad(
                file,
                format!("image {name} is not under {}", root.display()),
            )
        })?;
        let img = vop_io::image_io::load_image(p, vop_io::image_io::DEFAULT_MAX_ALLOC_BYTES)?;
        images.push(IndexedImage {
            name: name.clone(),
            width: img.rgb.width(),
            height: img.rgb.height(),
            focal_px: img.focal_px,
        });
    }
    let named: HashSet<&str> = imp.names.iter().map(String::as_str).collect();
    let skipped = found
        .images
        .iter()
        .filter(|e| !named.contains(e.name.as_str()))
        .map(|e| vop_io::Skipped {
            name: e.path.display().to_string(),
            reason: format!("no embedding in {}", file.display()),
        })
        .chain(found.skipped.iter().map(|(p, r)| vop_io::Skipped {
            name: p.display().to_string(),
            reason: r.clone(),
        }))
        .collect();
    let id = imported_id(&imp);
    let embs: Vec<Embedding> = order.iter().map(|&i| imp.embeddings[i].clone()).collect();
    let index = Index::from_embeddings(id, images, &embs)?.with_imported(ImportedFrom {
        file: file.display().to_string(),
        blake3: imp.blake3,
    });
    Ok((index, skipped))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(descr: &str, shape: &str, data: &[u8]) -> Vec<u8> {
        let mut h = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + h.len() + 1) % 64 != 0 {
            h.push(' ');
        }
        h.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(h.len() as u16).to_le_bytes());
        out.extend_from_slice(h.as_bytes());
        out.extend_from_slice(data);
        out
    }

    #[test]
    fn npy_headers_strings_and_floats_parse_and_bad_ones_are_refused() {
        let f: Vec<u8> = [1.5f32, -2.0]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let a = parse_npy(npy("<f4", "(2,)", &f), "x").unwrap();
        assert_eq!(a.shape, vec![2]);
        assert_eq!(a.floats("x").unwrap(), vec![1.5, -2.0]);
        let mut u = Vec::new();
        for s in ["ab", "c"] {
            let mut chars: Vec<u32> = s.chars().map(u32::from).collect();
            chars.resize(2, 0);
            u.extend(chars.iter().flat_map(|c| c.to_le_bytes()));
        }
        let s = parse_npy(npy("<U2", "(2,)", &u), "names").unwrap();
        assert_eq!(s.strings("names").unwrap(), vec!["ab", "c"]);
        let b = parse_npy(npy("|S3", "(1,)", b"ab\0"), "names").unwrap();
        assert_eq!(b.strings("names").unwrap(), vec!["ab"]);
        assert!(parse_npy(npy("|O", "(1,)", b"x"), "names")
            .unwrap()
            .strings("names")
            .unwrap_err()
            .contains("fixed-width"));
        assert!(
            parse_npy(npy("<f4", "(3,)", &f), "x")
                .unwrap()
                .floats("x")
                .is_err(),
            "short data"
        );
        assert!(parse_npy(npy("<i8", "(1,)", &[0; 8]), "x")
            .unwrap()
            .floats("x")
            .is_err());
        assert!(parse_npy(b"garbage".to_vec(), "x").is_err());
        let fortran = npy("<f4", "(2,)", &f);
        let fortran = String::from_utf8_lossy(&fortran)
            .replace("False", "True ")
            .into_bytes();
        assert!(parse_npy(fortran, "x").is_err());
    }
}
