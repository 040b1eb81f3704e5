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

use crate::embed::EmbedderId;
use crate::error::{Result, ScoreError};
use crate::index::{ImportedFrom, Index, IndexedImage};
use crate::npy::{read_npy_header, read_strings, stream_floats, NpyError, NpyProblem};
use crate::preprocess::Layout;
use crate::PATCHES;
use half::f16;
use std::collections::{HashMap, HashSet};
use std::path::Path;

/// Name recorded as the embedder of an imported index. Retrieval treats it like a learned model
/// (TF-IDF on, ε at the median), since imported embeddings come from one.
pub const IMPORTED_EMBEDDER: &str = "imported";

/// Largest magnitude f16 storage holds.
pub const F16_MAX: f32 = 65_504.0;

/// Largest patch dimension D and global dimension G an embeddings file may declare: far above
/// any ViT's (DINOv2 ViT-g: 1 536), far below what would exhaust memory by itself.
pub const MAX_DIM: usize = 16_384;
fn bad(path: &Path, reason: impl Into<String>) -> ScoreError {
    ScoreError::Import {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

/// Imported embeddings, checked, in name order: the index's own storage (patches f16, globals
/// f32), so importing holds about the index's size, not the file's inflated f32 size.
#[derive(Debug)]
pub struct ImportedEmbeddings {
    /// Image names, sorted.
    pub names: Vec<String>,
    /// N × 256 × D patch values, image by image in name order.
    pub patches: Vec<f16>,
    /// N × G global values, in name order.
    pub globals: Vec<f32>,
    /// D.
    pub dim: usize,
    /// G.
    pub global_dim: usize,
    /// BLAKE3 of the file.
    pub blake3: String,
}

impl ImportedEmbeddings {
    /// The embeddings of rows `names`, whose values already sit in name order (`slot`).
    fn in_name_order(
        names: &[String],
        slot: &[usize],
        patches: Vec<f16>,
        globals: Vec<f32>,
        (dim, global_dim): (usize, usize),
        blake3: String,
    ) -> Self {
        ImportedEmbeddings {
            names: sorted_names(names, slot),
            patches,
            globals,
            dim,
            global_dim,
            blake3,
        }
    }
}

/// The order that sorts `names`, refusing duplicates and names vop cannot use; returns, for each
/// row of the file, its slot in name order.
fn slots_of(path: &Path, names: &[String]) -> Result<Vec<usize>> {
    let mut seen = HashSet::new();
    for name in names {
        vop_io::names::check_name(name)?;
        if !seen.insert(name.as_str()) {
            return Err(bad(path, format!("image {name} appears twice")));
        }
    }
    let mut order: Vec<usize> = (0..names.len()).collect();
    order.sort_by(|&a, &b| names[a].cmp(&names[b]));
    let mut slot = vec![0; names.len()];
    for (k, &row) in order.iter().enumerate() {
        slot[row] = k;
    }
    Ok(slot)
}

fn sorted_names(names: &[String], slot: &[usize]) -> Vec<String> {
    let mut out = vec![String::new(); names.len()];
    for (row, name) in names.iter().enumerate() {
        out[slot[row]].clone_from(name);
    }
    out
}

/// The patch value check: f16 storage holds finite values up to ±65504.
fn patch_value(
    names: &[String],
    k: usize,
    v: f32,
    per: usize,
    d: usize,
) -> std::result::Result<f16, NpyProblem> {
    if !v.is_finite() || v.abs() > F16_MAX {
        let (img, rest) = (k / per, k % per);
        return Err(NpyProblem::PatchValue {
            image: names[img].clone(),
            patch: rest / d,
            value: v,
        });
    }
    Ok(f16::from_f32(v))
}

/// Reads and checks an embeddings file (see the module documentation). Each array's shape is
/// checked against the others' and against [`MAX_DIM`] before any of its data is read, and the
/// data is streamed into the index's storage: a small file declaring a huge zero array is refused
/// at once.
pub fn read_npz(path: &Path) -> Result<ImportedEmbeddings> {
    let open = || std::fs::File::open(path).map_err(|e| ScoreError::read(path, e));
    let mut hasher = blake3::Hasher::new();
    hasher
        .update_reader(open()?)
        .map_err(|e| ScoreError::read(path, e))?;
    let hash = hasher.finalize().to_hex().to_string();
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(open()?))
        .map_err(|e| bad(path, format!("not an .npz (zip) file: {e}")))?;
    let mut member = |key: &str| {
        zip.by_name(&format!("{key}.npy"))
            .map(|e| e.size())
            .map_err(|_| {
                bad(
                    path,
                    format!("no array `{key}` (need names, patches, global)"),
                )
            })
    };
    for key in ["names", "patches", "global"] {
        member(key)?;
    }
    let b = |r: NpyError| bad(path, r.to_string());
    let zipped = |e: zip::result::ZipError| bad(path, e.to_string());
    let names = {
        let mut e = zip.by_name("names.npy").map_err(zipped)?;
        let h = read_npy_header(&mut e, "names").map_err(b)?;
        read_strings(&mut e, &h, "names").map_err(b)?
    };
    let n = names.len();
    let slot = slots_of(path, &names)?;
    let (patches, d) = {
        let mut e = zip.by_name("patches.npy").map_err(zipped)?;
        let h = read_npy_header(&mut e, "patches").map_err(b)?;
        let d = match h.shape[..] {
            [pn, p, d] if pn == n && p == PATCHES && (1..=MAX_DIM).contains(&d) => d,
            [pn, p, _] if pn == n && p != PATCHES => {
                return Err(bad(
                    path,
                    format!("patches has {p} patches per image; vop's grid is 16 × 16 = 256"),
                ))
            }
            _ => {
                return Err(bad(
                    path,
                    format!(
                        "patches has shape {:?}, expected [{n}, 256, D] with 1 ≤ D ≤ {MAX_DIM}",
                        h.shape
                    ),
                ))
            }
        };
        let width = h.float_width("patches").map_err(b)?;
        let per = PATCHES * d;
        let mut out = vec![f16::ZERO; n * per];
        stream_floats(&mut e, n * per, width, "patches", |k, v| {
            out[slot[k / per] * per + k % per] = patch_value(&names, k, v, per, d)?;
            Ok(())
        })
        .map_err(b)?;
        (out, d)
    };
    let (globals, g) = {
        let mut e = zip.by_name("global.npy").map_err(zipped)?;
        let h = read_npy_header(&mut e, "global").map_err(b)?;
        let g = match h.shape[..] {
            [gn, g] if gn == n && (1..=MAX_DIM).contains(&g) => g,
            _ => {
                return Err(bad(
                    path,
                    format!(
                        "global has shape {:?}, expected [{n}, G] with 1 ≤ G ≤ {MAX_DIM}",
                        h.shape
                    ),
                ))
            }
        };
        let width = h.float_width("global").map_err(b)?;
        let mut out = vec![0f32; n * g];
        stream_floats(&mut e, n * g, width, "global", |k, v| {
            if !v.is_finite() {
                return Err(NpyProblem::GlobalValue {
                    image: names[k / g].clone(),
                });
            }
            out[slot[k / g] * g + k % g] = v;
            Ok(())
        })
        .map_err(b)?;
        (out, g)
    };
    Ok(ImportedEmbeddings::in_name_order(
        &names,
        &slot,
        patches,
        globals,
        (d, g),
        hash,
    ))
}

/// The identity of embeddings given as arrays (their names, then every patch and global value,
/// little-endian): recorded as the index's model hash, so that an index knows which arrays made it.
pub fn arrays_hash(names: &[String], patches: &[f32], global: &[f32]) -> String {
    let mut h = blake3::Hasher::new();
    for n in names {
        h.update(n.as_bytes());
        h.update(b"\n");
    }
    for x in patches.iter().chain(global) {
        h.update(&x.to_le_bytes());
    }
    h.finalize().to_hex().to_string()
}

/// Checks embeddings given as arrays (flat values with their shapes: patches `[N, 256, D]`,
/// global `[N, G]`, one name per row) the way an `.npz` is checked; `origin` names them in
/// errors and `blake3` identifies them (the embedder's model hash).
pub fn embeddings_from_arrays(
    origin: &Path,
    names: &[String],
    (pv, patches_shape): (&[f32], &[usize]),
    (gv, global_shape): (&[f32], &[usize]),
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
    let slot = slots_of(path, names)?;
    let per = p * d;
    let mut patches = vec![f16::ZERO; n * per];
    for (k, &v) in pv.iter().enumerate() {
        patches[slot[k / per] * per + k % per] =
            patch_value(names, k, v, per, d).map_err(|r| bad(path, r.of("patches").to_string()))?;
    }
    let mut globals = vec![0f32; n * g];
    for (k, &v) in gv.iter().enumerate() {
        if !v.is_finite() {
            let problem = NpyProblem::GlobalValue {
                image: names[k / g].clone(),
            };
            return Err(bad(path, problem.of("global").to_string()));
        }
        globals[slot[k / g] * g + k % g] = v;
    }
    Ok(ImportedEmbeddings::in_name_order(
        names,
        &slot,
        patches,
        globals,
        (d, g),
        blake3,
    ))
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
/// are sorted by name (imported embeddings have no content key).
pub fn index_without_images(imp: ImportedEmbeddings, origin: &str) -> Result<Index> {
    let images = imp
        .names
        .iter()
        .map(|name| IndexedImage {
            name: name.clone(),
            width: 0,
            height: 0,
            focal_px: None,
            content: None,
        })
        .collect();
    into_index(imp, images, origin)
}

fn into_index(imp: ImportedEmbeddings, images: Vec<IndexedImage>, origin: &str) -> Result<Index> {
    let id = imported_id(&imp);
    Ok(
        Index::from_f16_parts(id, images, imp.patches, imp.globals)?.with_imported(ImportedFrom {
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
    // Names are only looked up here, and imported indexes stay in name order: no file is read.
    let by_name = vop_io::image_io::DiscoverOptions {
        name_order: true,
        ..Default::default()
    };
    let found = vop_io::image_io::discover_images(root, by_name)?;
    let on_disk: HashMap<&str, &Path> = found
        .images
        .iter()
        .map(|e| (e.name.as_str(), e.path.as_path()))
        .collect();
    let mut images = Vec::with_capacity(imp.names.len());
    for name in &imp.names {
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
            content: None,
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
    let index = into_index(imp, images, &file.display().to_string())?;
    Ok((index, skipped))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::npy::{NpyHeader, NpyResult};
    use std::io::Write;

    use crate::synthetic::npy;

    fn f32s(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn names_npy(names: &[&str]) -> Vec<u8> {
        let w = names.iter().map(|n| n.chars().count()).max().unwrap_or(1);
        let mut u = Vec::new();
        for s in names {
            let mut chars: Vec<u32> = s.chars().map(u32::from).collect();
            chars.resize(w, 0);
            u.extend(chars.iter().flat_map(|c| c.to_le_bytes()));
        }
        npy(&format!("<U{w}"), &format!("({},)", names.len()), &u)
    }

    /// An .npz of `members` (name, bytes), deflated like `np.savez_compressed`.
    fn npz(dir: &Path, members: &[(&str, Vec<u8>)]) -> std::path::PathBuf {
        let p = dir.join("e.npz");
        let mut z = zip::ZipWriter::new(std::fs::File::create(&p).unwrap());
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated)
            .large_file(true);
        for (name, bytes) in members {
            z.start_file(*name, opts).unwrap();
            z.write_all(bytes).unwrap();
        }
        z.finish().unwrap();
        p
    }

    fn header(bytes: &[u8], what: &'static str) -> NpyResult<NpyHeader> {
        read_npy_header(&mut std::io::Cursor::new(bytes), what)
    }

    #[test]
    fn npy_headers_and_strings_parse_and_bad_ones_are_refused() {
        let f = f32s(&[1.5, -2.0]);
        let h = header(&npy("<f4", "(2,)", &f), "x").unwrap();
        assert_eq!(
            h,
            NpyHeader {
                descr: "<f4".into(),
                shape: vec![2]
            }
        );
        let mut r = std::io::Cursor::new(names_npy(&["ab", "c"]));
        let h = read_npy_header(&mut r, "names").unwrap();
        assert_eq!(read_strings(&mut r, &h, "names").unwrap(), vec!["ab", "c"]);
        let mut r = std::io::Cursor::new(npy("|S3", "(1,)", b"ab\0"));
        let h = read_npy_header(&mut r, "names").unwrap();
        assert_eq!(read_strings(&mut r, &h, "names").unwrap(), vec!["ab"]);
        let mut r = std::io::Cursor::new(npy("|O", "(1,)", b"x"));
        let h = read_npy_header(&mut r, "names").unwrap();
        assert!(read_strings(&mut r, &h, "names")
            .unwrap_err()
            .to_string()
            .contains("fixed-width"));
        assert!(header(&npy("<i8", "(1,)", &[0; 8]), "x")
            .unwrap()
            .float_width("x")
            .is_err());
        assert!(header(b"garbage", "x").is_err());
        let fortran = String::from_utf8_lossy(&npy("<f4", "(2,)", &f))
            .replace("False", "True ")
            .into_bytes();
        assert!(header(&fortran, "x").is_err());
        // Data shorter or longer than its shape.
        let mut short = std::io::Cursor::new(f32s(&[1.0]));
        assert!(stream_floats(&mut short, 2, 4, "x", |_, _| Ok(()))
            .unwrap_err()
            .to_string()
            .contains("shorter than its shape (2 values)"));
        let mut long = std::io::Cursor::new(f32s(&[1.0, 2.0, 3.0]));
        assert!(stream_floats(&mut long, 2, 4, "x", |_, _| Ok(()))
            .unwrap_err()
            .to_string()
            .contains("more data"));
    }

    #[test]
    fn an_npz_is_read_in_name_order_into_f16_rows() {
        let d = tempfile::tempdir().unwrap();
        let (dim, n) = (4usize, 2usize);
        let patches: Vec<f32> = (0..n * PATCHES * dim)
            .map(|k| (k % 7) as f32 - 3.0)
            .collect();
        let p = npz(
            d.path(),
            &[
                ("names.npy", names_npy(&["b.jpg", "a.jpg"])),
                ("patches.npy", npy("<f4", "(2, 256, 4)", &f32s(&patches))),
                (
                    "global.npy",
                    npy("<f4", "(2, 3)", &f32s(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0])),
                ),
            ],
        );
        let imp = read_npz(&p).unwrap();
        assert_eq!(imp.names, vec!["a.jpg", "b.jpg"]);
        assert_eq!((imp.dim, imp.global_dim), (4, 3));
        // a.jpg was the file's second row.
        assert_eq!(imp.globals, vec![4.0, 5.0, 6.0, 1.0, 2.0, 3.0]);
        let per = PATCHES * dim;
        assert_eq!(
            imp.patches[..per],
            patches[per..]
                .iter()
                .map(|&v| f16::from_f32(v))
                .collect::<Vec<_>>()[..]
        );
        assert_eq!(
            imp.blake3,
            blake3::hash(&std::fs::read(&p).unwrap())
                .to_hex()
                .to_string()
        );
    }

    /// A 4 kB file whose `patches` declares 2 × 256 × 2 000 000 floats (4 GB of zeros inflated)
    /// is refused from its header, before any of that is read or allocated.
    #[test]
    fn a_huge_declared_shape_is_refused_before_its_data() {
        let d = tempfile::tempdir().unwrap();
        let mut bomb = npy("<f4", "(2, 256, 2000000)", &[]);
        bomb.extend(std::iter::repeat_n(0u8, 1 << 20)); // the start of the zeros
        let p = npz(
            d.path(),
            &[
                ("names.npy", names_npy(&["a.jpg", "b.jpg"])),
                ("patches.npy", bomb),
                ("global.npy", npy("<f4", "(2, 3)", &f32s(&[0.0; 6]))),
            ],
        );
        assert!(std::fs::metadata(&p).unwrap().len() < 16 * 1024);
        let e = read_npz(&p).unwrap_err().to_string();
        assert!(
            e.contains("e.npz") && e.contains("[2, 256, 2000000]"),
            "{e}"
        );
        // Shapes that disagree with the names, and a D within bounds whose data is missing.
        let mismatch = npz(
            d.path(),
            &[
                ("names.npy", names_npy(&["a.jpg", "b.jpg"])),
                ("patches.npy", npy("<f4", "(3, 256, 4)", &[])),
                ("global.npy", npy("<f4", "(2, 3)", &f32s(&[0.0; 6]))),
            ],
        );
        assert!(read_npz(&mismatch)
            .unwrap_err()
            .to_string()
            .contains("expected [2, 256, D]"));
        let truncated = npz(
            d.path(),
            &[
                ("names.npy", names_npy(&["a.jpg", "b.jpg"])),
                (
                    "patches.npy",
                    npy("<f4", "(2, 256, 4096)", &f32s(&[0.5; 100])),
                ),
                ("global.npy", npy("<f4", "(2, 3)", &f32s(&[0.0; 6]))),
            ],
        );
        assert!(read_npz(&truncated)
            .unwrap_err()
            .to_string()
            .contains("shorter than its shape"));
    }
}
