//! The embedding index: one versioned, checksummed file holding every image's name, size, patch
//! embeddings (f16) and global descriptor (f32), plus the embedder identity, and for images whose
//! patches are mostly zeros (the bag-of-words embedder's) the same patches in the sparse form the
//! search reads ([`crate::sparse::encode_block`]).
//!
//! Layout (all integers little-endian, see `docs/formats.md`):
//! ```text
//! "VOPINDEX" | u32 format version | u32 0 | u64 header length | header JSON | zero pad to 16
//! patches: N × 256 × D f16 | globals: N × G f32 | zero pad to 16
//! sparse blocks (each a multiple of 16 bytes; none for a dense image)
//! sparse offsets: (N + 1) × u64, block i = [off[i], off[i + 1]) of the blocks
//! BLAKE3 of all preceding bytes (32 bytes)
//! ```
//! Version 1 files (no sparse section: it ends after the globals) are still read.
//! The file is memory-mapped for reading; embeddings are used in place, never copied whole.

use crate::embed::{Embedder, EmbedderId, Embedding};
use crate::error::{Result, ScoreError};
use crate::preprocess::{preprocess, Preprocessed};
use crate::PATCHES;
use half::f16;
use half::slice::HalfFloatSliceExt;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;
use vop_io::image_io::{load_image, ImageEntry, DEFAULT_MAX_ALLOC_BYTES};

mod file;
#[cfg(test)]
use file::file_prefix;
use file::{concat_blocks, map_readonly, release_around, release_pages, validate_with};
pub use file::{validate, write_streaming, Layout};

/// File magic.
pub const MAGIC: &[u8; 8] = b"VOPINDEX";
/// Current binary format version (the one written).
pub const FORMAT_VERSION: u32 = 2;
/// The first version with the sparse section; version 1 files are read without it.
pub(crate) const SPARSE_SINCE: u32 = 2;
pub(crate) const CHECKSUM_LEN: usize = 32;
/// Index files larger than this many bytes do not keep read pages resident: after an
/// image's patches are converted, its pages are released (they are re-read from the page cache
/// when needed again), so the resident set of an all-vs-all retrieval stays far below the file
/// size. Measured in docs/benchmarks.md (20 000 images at D = 256: a 2.6 GB file).
pub const RELEASE_ABOVE: usize = 512 * 1024 * 1024;
/// Linux's default `fault_around_bytes`.
pub(crate) const FAULT_AROUND: usize = 64 * 1024;
/// The checksum pass at open reads the file in windows of this size, releasing each.
pub(crate) const HASH_WINDOW: usize = 64 * 1024 * 1024;
pub(crate) const ALIGN: usize = 16;

/// One indexed image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IndexedImage {
    /// Name relative to the image root, `/`-separated.
    pub name: String,
    /// Width after EXIF orientation, pixels.
    pub width: u32,
    /// Height after EXIF orientation, pixels.
    pub height: u32,
    /// Focal length in pixels from EXIF, when known.
    pub focal_px: Option<f64>,
    /// The file's content key (`vop_io::image_io::content_key`, hex), which orders the index so
    /// that no choice downstream depends on the names; absent for imported embeddings and
    /// indexes written before it (ordered by name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub content: Option<String>,
}

impl IndexedImage {
    /// The index order: content key, then name (equal keys, and images without one).
    pub fn order_key(&self) -> (&str, &str) {
        (self.content.as_deref().unwrap_or(""), &self.name)
    }
}

/// The JSON header of an index file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IndexHeader {
    /// Always `vop-index`.
    pub format: String,
    /// Same as the binary format version.
    pub version: u32,
    /// Who made the embeddings.
    pub embedder: EmbedderId,
    /// Images in index order.
    pub images: Vec<IndexedImage>,
    /// Tool that wrote the file.
    pub created_by: String,
    /// Visual vocabulary of the bag-of-words embedder (so appended images use the same words).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vocabulary: Option<crate::bow::Vocabulary>,
    /// Precomputed map-side TF-IDF weights (`vop index --map-weights`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map_weights: Option<MapWeights>,
    /// Set when the embeddings were imported from a file (`vop index --embeddings`): patches and
    /// global descriptors are stored as given, not L2-normalised.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub imported: Option<ImportedFrom>,
}

impl IndexHeader {
    /// The header of a new index of `images` made by `embedder`.
    fn new(embedder: EmbedderId, images: Vec<IndexedImage>) -> Self {
        IndexHeader {
            format: "vop-index".into(),
            version: FORMAT_VERSION,
            embedder,
            images,
            created_by: format!("vop {}", env!("CARGO_PKG_VERSION")),
            vocabulary: None,
            map_weights: None,
            imported: None,
        }
    }

    /// Whether the patches are stored raw (see [`Index::stores_raw`]).
    pub fn stores_raw(&self) -> bool {
        self.imported.is_some() || self.embedder.stores_raw_patches()
    }
}

/// Where imported embeddings came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImportedFrom {
    /// The file, as given.
    pub file: String,
    /// BLAKE3 of its bytes.
    pub blake3: String,
}

/// TF-IDF weights of every patch of every indexed image, computed once at index time against a
/// seeded sample of the database instead of at query time against the shortlist: with a global
/// prefilter, query-time weights only see images that already look alike, so a patch common to
/// the whole collection can look rare. Valid for one ε and one TF-IDF flavour.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapWeights {
    /// Voting mode whose TF-IDF flavour was used (paper or reference).
    pub mode: crate::config::VoteMode,
    /// The similarity threshold τ the neighbours were counted at.
    pub epsilon: f32,
    /// Database images sampled per image (all others when the index is smaller).
    pub sample: usize,
    /// Seed of the sampling.
    pub seed: u64,
    /// `N × 256` weights as f16 bit patterns, image by image.
    pub bits: Vec<u16>,
}

impl MapWeights {
    /// Whether the weights fit an index of `n` images: 256 finite values per image.
    fn fits(&self, n: usize) -> bool {
        Some(self.bits.len()) == n.checked_mul(PATCHES)
            && self.bits.iter().all(|&b| f16::from_bits(b).is_finite())
    }

    /// The 256 weights of image `i` (zeros when out of range).
    pub fn of(&self, i: usize) -> [f32; PATCHES] {
        let mut w = [0f32; PATCHES];
        if let Some(b) = self.bits.get(i * PATCHES..(i + 1) * PATCHES) {
            for (o, &v) in w.iter_mut().zip(b) {
                *o = f16::from_bits(v).to_f32();
            }
        }
        w
    }
}

enum Store {
    Mapped {
        map: memmap2::Mmap,
        patches: std::ops::Range<usize>,
        globals: std::ops::Range<usize>,
        /// Byte range of the sparse blocks (empty in a version 1 file).
        sparse: std::ops::Range<usize>,
        /// Hand read pages back to the kernel after use (large indexes, see [`RELEASE_ABOVE`]).
        release: bool,
    },
    Owned {
        patches: Vec<f16>,
        globals: Vec<f32>,
        sparse: Vec<u8>,
    },
}

/// An embedding index, in memory or memory-mapped from a file.
pub struct Index {
    header: IndexHeader,
    store: Store,
    /// N + 1 offsets into the sparse blocks: image i's is `[off[i], off[i + 1])`, empty for a
    /// dense image (and for every image of a version 1 file).
    sparse_offsets: Vec<u64>,
}

impl std::fmt::Debug for Index {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Index")
            .field("embedder", &self.header.embedder)
            .field("images", &self.header.images.len())
            .finish_non_exhaustive()
    }
}

impl Index {
    /// Builds an in-memory index from embeddings (one per image, same order).
    pub fn from_embeddings(
        embedder: EmbedderId,
        images: Vec<IndexedImage>,
        embeddings: &[Embedding],
    ) -> Result<Self> {
        if images.len() != embeddings.len() {
            return Err(ScoreError::Invalid(format!(
                "{} images but {} embeddings",
                images.len(),
                embeddings.len()
            )));
        }
        let (d, g) = (embedder.dim, embedder.global_dim);
        let per = PATCHES * d;
        let mut patches = Vec::with_capacity(embeddings.len() * per);
        let mut globals = Vec::with_capacity(embeddings.len() * g);
        for (e, img) in embeddings.iter().zip(&images) {
            if e.patches.len() != PATCHES * d || e.global.len() != g {
                return Err(ScoreError::Invalid(format!(
                    "{}: embedding has {} patch values and {} global values, expected {} and {}",
                    img.name,
                    e.patches.len(),
                    e.global.len(),
                    PATCHES * d,
                    g
                )));
            }
            let start = patches.len();
            patches.resize(start + e.patches.len(), f16::ZERO);
            patches[start..].convert_from_f32_slice(&e.patches);
            globals.extend_from_slice(&e.global);
        }
        Self::from_f16_parts(embedder, images, patches, globals)
    }

    /// Builds an in-memory index from its storage: `patches` N × 256 × D f16 and `globals`
    /// N × G f32, image by image in the order of `images`.
    pub fn from_f16_parts(
        embedder: EmbedderId,
        images: Vec<IndexedImage>,
        patches: Vec<f16>,
        globals: Vec<f32>,
    ) -> Result<Self> {
        let (d, g) = (embedder.dim, embedder.global_dim);
        let per = PATCHES * d;
        if Some(patches.len()) != images.len().checked_mul(per)
            || Some(globals.len()) != images.len().checked_mul(g)
        {
            return Err(ScoreError::Invalid(format!(
                "{} patch and {} global values for {} images of D = {d}, G = {g}",
                patches.len(),
                globals.len(),
                images.len()
            )));
        }
        // Raw patches are normalised when read: a block of the stored values would differ.
        let raw = embedder.stores_raw_patches();
        let blocks: Vec<Option<Vec<u8>>> = (0..images.len())
            .into_par_iter()
            .map(|i| {
                let p = &patches[i * per..(i + 1) * per];
                if raw {
                    None
                } else {
                    crate::sparse::encode_block(p, d)
                }
            })
            .collect();
        let (sparse, sparse_offsets) = concat_blocks(&blocks);
        Ok(Index {
            header: IndexHeader::new(embedder, images),
            store: Store::Owned {
                patches,
                globals,
                sparse,
            },
            sparse_offsets,
        })
    }

    /// Writes a new index to `path` from one image's f16 patches at a time and memory-maps it,
    /// so that an index larger than memory is never held whole (`vop pairs --index-memory`). The
    /// file is the one [`Index::from_f16_parts`] + [`Index::with_vocabulary`] + [`Index::write`]
    /// give, and reads back the same embeddings.
    pub fn stream_to_file(
        path: &Path,
        embedder: EmbedderId,
        images: Vec<IndexedImage>,
        vocabulary: Option<crate::bow::Vocabulary>,
        patches: impl Iterator<Item = Result<Vec<f16>>>,
        globals: impl Iterator<Item = Vec<f32>>,
    ) -> Result<Self> {
        let header = IndexHeader {
            vocabulary,
            ..IndexHeader::new(embedder, images)
        };
        write_streaming(path, &header, patches, globals)?;
        Index::open(path)
    }

    /// Marks the embeddings as imported from a file (stored as given, see [`ImportedFrom`]).
    /// Imported patches are normalised when read, so they get no sparse blocks.
    pub fn with_imported(mut self, from: ImportedFrom) -> Self {
        self.header.imported = Some(from);
        if let Store::Owned { sparse, .. } = &mut self.store {
            sparse.clear();
        }
        self.sparse_offsets.fill(0);
        self
    }

    /// Attaches the vocabulary of a bag-of-words embedder.
    pub fn with_vocabulary(mut self, v: Option<crate::bow::Vocabulary>) -> Self {
        self.header.vocabulary = v;
        self
    }

    /// Attaches precomputed map-side TF-IDF weights (`None` drops them, e.g. after an append).
    pub fn with_map_weights(mut self, w: Option<MapWeights>) -> Result<Self> {
        if let Some(m) = w.as_ref().filter(|m| !m.fits(self.len())) {
            return Err(ScoreError::Invalid(format!(
                "map weights: {} values (or non-finite ones) for an index of {} images",
                m.bits.len(),
                self.len()
            )));
        }
        self.header.map_weights = w;
        Ok(self)
    }

    /// The header (embedder, images).
    pub fn header(&self) -> &IndexHeader {
        &self.header
    }
    /// Embedder identity.
    pub fn embedder(&self) -> &EmbedderId {
        &self.header.embedder
    }
    /// Images in index order.
    pub fn images(&self) -> &[IndexedImage] {
        &self.header.images
    }
    /// Number of images.
    pub fn len(&self) -> usize {
        self.header.images.len()
    }
    /// True when the index holds no image.
    pub fn is_empty(&self) -> bool {
        self.header.images.is_empty()
    }
    /// Whether the embeddings are read from a memory-mapped file (else they are in memory).
    pub fn is_mapped(&self) -> bool {
        matches!(self.store, Store::Mapped { .. })
    }
    /// Patch dimension D.
    pub fn dim(&self) -> usize {
        self.header.embedder.dim
    }

    fn all_patches(&self) -> &[f16] {
        match &self.store {
            Store::Mapped { map, patches, .. } => bytemuck::cast_slice(&map[patches.clone()]),
            Store::Owned { patches, .. } => patches,
        }
    }

    fn all_globals(&self) -> &[f32] {
        match &self.store {
            Store::Mapped { map, globals, .. } => bytemuck::cast_slice(&map[globals.clone()]),
            Store::Owned { globals, .. } => globals,
        }
    }

    /// The 256 × D patch embeddings of image `i`, f16, in place.
    pub fn patches_f16(&self, i: usize) -> &[f16] {
        let n = PATCHES * self.dim();
        &self.all_patches()[i * n..(i + 1) * n]
    }

    /// Whether patches are stored as their embedder gave them, not L2-normalised: imported ones
    /// and an ONNX model's (embedder version ≥ 3). They are normalised when read.
    pub fn stores_raw(&self) -> bool {
        self.header.stores_raw()
    }

    /// Image `i`'s patches converted to f32 into `out` (length 256 × D), each row of unit length
    /// (raw patches, [`Index::stores_raw`], are normalised here, as the reference does before its
    /// radius search).
    pub fn patches_into(&self, i: usize, out: &mut [f32]) {
        self.raw_patches_into(i, out);
        if self.stores_raw() {
            for row in out.chunks_exact_mut(self.dim()) {
                crate::embed::l2_normalise(row);
            }
        }
    }

    /// Image `i`'s patches as stored (un-normalised for imported embeddings).
    pub fn raw_patches_into(&self, i: usize, out: &mut [f32]) {
        self.patches_f16(i).convert_to_f32_slice(out);
        if let Store::Mapped {
            map,
            patches,
            release: true,
            ..
        } = &self.store
        {
            let n = PATCHES * self.dim() * 2;
            release_around(
                map,
                patches.start + i * n..patches.start + (i + 1) * n,
                patches,
            );
        }
    }

    /// Byte range of image `i`'s sparse block within the sparse blocks (empty when it has none).
    fn sparse_range(&self, i: usize) -> std::ops::Range<usize> {
        self.sparse_offsets[i] as usize..self.sparse_offsets[i + 1] as usize
    }

    /// Image `i`'s sparse block (empty when it has none).
    fn sparse_block(&self, i: usize) -> &[u8] {
        let r = self.sparse_range(i);
        match &self.store {
            Store::Mapped { map, sparse, .. } => &map[sparse.start + r.start..sparse.start + r.end],
            Store::Owned { sparse, .. } => &sparse[r],
        }
    }

    /// Whether image `i` has its patches stored in sparse form.
    pub fn has_sparse(&self, i: usize) -> bool {
        self.sparse_offsets[i] != self.sparse_offsets[i + 1]
    }

    /// Image `i`'s patches in pairs for the sparse search: read from its stored block, or
    /// paired from its dense patches (converted into `buf`) when it has none. Both give the same
    /// groups.
    pub fn sparse_groups_into(
        &self,
        i: usize,
        groups: &mut crate::sparse::SparseGroups,
        buf: &mut Vec<f32>,
    ) {
        if !self.stores_raw()
            && self.has_sparse(i)
            && groups.fill_from_block(self.sparse_block(i), self.dim())
        {
            if let Store::Mapped {
                map,
                sparse,
                release: true,
                ..
            } = &self.store
            {
                let r = self.sparse_range(i);
                release_around(map, sparse.start + r.start..sparse.start + r.end, sparse);
            }
            return;
        }
        buf.resize(PATCHES * self.dim(), 0.0);
        self.patches_into(i, buf);
        groups.fill(buf, self.dim());
    }

    /// Image `i`'s patches as a new f32 vector.
    pub fn patches_f32(&self, i: usize) -> Vec<f32> {
        let mut v = vec![0f32; PATCHES * self.dim()];
        self.patches_into(i, &mut v);
        v
    }

    /// Whether global descriptors are unit length: the built-in embedders' are; an ONNX model's
    /// [CLS] token (embedder version 2) and imported ones are stored as given, for the reference
    /// prefilter's raw dot product.
    pub fn globals_are_unit(&self) -> bool {
        let e = &self.header.embedder;
        self.header.imported.is_none() && !(e.name == "onnx" && e.version >= 2)
    }

    /// Global descriptor of image `i`.
    pub fn global(&self, i: usize) -> &[f32] {
        let g = self.header.embedder.global_dim;
        &self.all_globals()[i * g..(i + 1) * g]
    }

    /// Position of image `name`, if indexed.
    pub fn position(&self, name: &str) -> Option<usize> {
        self.header.images.iter().position(|i| i.name == name)
    }

    /// Writes the index to `path` atomically (temp file, fsync, rename).
    pub fn write(&self, path: &Path) -> Result<()> {
        let g = self.header.embedder.global_dim;
        let patches = self.all_patches();
        let per = PATCHES * self.dim();
        write_streaming(
            path,
            &self.header,
            (0..self.len()).map(|i| Ok(patches[i * per..(i + 1) * per].to_vec())),
            self.all_globals().chunks(g.max(1)).map(<[f32]>::to_vec),
        )
    }

    /// Memory-maps and validates the index at `path` (magic, version, checksum, sizes).
    pub fn open(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(|e| ScoreError::read(path, e))?;
        let map = map_readonly(&file).map_err(|e| ScoreError::read(path, e))?;
        let release = map.len() > RELEASE_ABOVE;
        let layout = if release {
            validate_with(path, &map, &|off, len| release_pages(&map, off, len))?
        } else {
            validate(path, &map)?
        };
        Ok(Index {
            header: layout.header,
            store: Store::Mapped {
                map,
                patches: layout.patches,
                globals: layout.globals,
                sparse: layout.sparse,
                release,
            },
            sparse_offsets: layout.sparse_offsets,
        })
    }

    /// Positions of the images that are not in `old` (queries after an append); `old` must come
    /// from the same embedder.
    pub fn new_since(&self, old: &Index) -> Result<Vec<usize>> {
        self.check_same_embedder(old.embedder())?;
        Ok((0..self.len())
            .filter(|&i| old.position(&self.images()[i].name).is_none())
            .collect())
    }

    /// Checks that `other` comes from the same embedder as this index.
    pub fn check_same_embedder(&self, other: &EmbedderId) -> Result<()> {
        if &self.header.embedder != other {
            return Err(ScoreError::EmbedderMismatch(format!(
                "index was built with {}, but {} was requested; rebuild the index or pick the same embedder",
                self.header.embedder, other
            )));
        }
        Ok(())
    }
}

/// One image that could not be embedded, with the reason.
#[derive(Debug, Clone)]
pub struct SkippedImage {
    /// Name relative to the root.
    pub name: String,
    /// One-line reason naming the file.
    pub reason: String,
}

/// Decodes, preprocesses and embeds `entries` in parallel (rayon), in input order. Images that fail
/// are returned as skipped; `progress` is called once per image handled.
pub fn embed_images(
    embedder: &dyn Embedder,
    entries: &[ImageEntry],
    progress: &(dyn Fn(usize) + Sync),
) -> Result<(Vec<IndexedImage>, Vec<Embedding>, Vec<SkippedImage>)> {
    let layout = embedder.id().layout;
    let batch = embedder.batch_size().max(1);
    let mut images = Vec::new();
    let mut embeddings = Vec::new();
    let mut skipped = Vec::new();
    // Chunks bound memory: decoded pixels live only for one chunk.
    let chunk = (batch * rayon::current_num_threads()).max(16);
    for group in entries.chunks(chunk) {
        // Decode + preprocess in parallel; per-image backends embed right there (full image at hand).
        let decoded: Vec<Result<(IndexedImage, Preprocessed, Option<Embedding>)>> = group
            .par_iter()
            .map(|e| {
                let img = load_image(&e.path, DEFAULT_MAX_ALLOC_BYTES)?;
                let meta = IndexedImage {
                    name: e.name.clone(),
                    width: img.rgb.width(),
                    height: img.rgb.height(),
                    focal_px: img.focal_px,
                    content: Some(vop_io::image_io::content_hex(&e.content)),
                };
                let input = preprocess(&img.rgb, layout);
                let emb = if batch == 1 {
                    let r = embedder.embed_named(&e.name, &img.rgb, &input)?;
                    progress(1);
                    Some(r)
                } else {
                    None
                };
                Ok((meta, input, emb))
            })
            .collect();
        let mut pending = Vec::new();
        for (e, r) in group.iter().zip(decoded) {
            match r {
                Ok((meta, _, Some(emb))) => {
                    images.push(meta);
                    embeddings.push(emb);
                }
                Ok((meta, input, None)) => pending.push((meta, input)),
                Err(err @ ScoreError::Io(_)) => {
                    skipped.push(SkippedImage {
                        name: e.name.clone(),
                        reason: err.to_string(),
                    });
                    progress(1);
                }
                Err(err) => return Err(err),
            }
        }
        // Batched backends (ONNX): the runtime has its own threads; batches run one after another.
        for c in pending.chunks(batch) {
            let inputs: Vec<Preprocessed> = c.iter().map(|(_, p)| p.clone()).collect();
            let out = embedder.embed_batch(&inputs)?;
            progress(c.len());
            for ((meta, _), e) in c.iter().zip(out) {
                images.push(meta.clone());
                embeddings.push(e);
            }
        }
    }
    Ok((images, embeddings, skipped))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn toy_index(n: usize, dim: usize) -> Index {
        let embs: Vec<_> = (0..n)
            .map(|i| Embedding {
                patches: (0..PATCHES * dim)
                    .map(|k| ((k * 31 + i * 7) % 17) as f32 / 17.0)
                    .collect(),
                global: vec![i as f32, 1.0, 0.5],
            })
            .collect();
        index_of(&embs, dim)
    }

    /// An index of a "toy" embedder (D = `dim`, G = 3) over `embs`, images `img{i}.jpg`.
    pub(crate) fn index_of(embs: &[Embedding], dim: usize) -> Index {
        let images = (0..embs.len())
            .map(|i| IndexedImage {
                name: format!("img{i}.jpg"),
                width: 100,
                height: 80,
                focal_px: None,
                content: None,
            })
            .collect();
        crate::synthetic::index_of(crate::synthetic::embedder_id("toy", dim, 3), images, embs)
    }

    #[test]
    fn round_trip_is_identical() {
        let idx = toy_index(3, 8);
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("x.vopi");
        idx.write(&p).unwrap();
        let back = Index::open(&p).unwrap();
        assert_eq!(back.header(), idx.header());
        for i in 0..3 {
            assert_eq!(back.patches_f16(i), idx.patches_f16(i));
            assert_eq!(back.global(i), idx.global(i));
        }
    }

    #[test]
    fn truncated_and_bitflipped_files_are_refused() {
        let idx = toy_index(2, 8);
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("x.vopi");
        idx.write(&p).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 100]).unwrap();
        let e = Index::open(&p).unwrap_err().to_string();
        assert!(e.contains("x.vopi") && e.contains("checksum"), "{e}");
        let mut flipped = bytes.clone();
        let k = flipped.len() / 2;
        flipped[k] ^= 0x10;
        std::fs::write(&p, &flipped).unwrap();
        assert!(Index::open(&p).is_err());
        std::fs::write(&p, b"").unwrap();
        assert!(Index::open(&p)
            .unwrap_err()
            .to_string()
            .contains("too short"));
    }

    #[test]
    fn f16_storage_fits_the_budget() {
        // 256 patches × 256 dims × 2 bytes = 128 kB per image at the paper's D.
        assert_eq!(PATCHES * 256 * std::mem::size_of::<f16>(), 128 * 1024);
    }

    /// A header whose sizes overflow `usize` behind a *valid* checksum (what the fuzz target
    /// builds): an error, not a panic.
    #[test]
    fn header_with_overflowing_sizes_is_refused() {
        let mut header = toy_index(1, 4).header().clone();
        header.embedder.dim = usize::MAX / 3;
        let mut body = file_prefix(&serde_json::to_vec(&header).unwrap());
        body.extend_from_slice(&[0u8; 64]);
        let hash = blake3::hash(&body);
        body.extend_from_slice(hash.as_bytes());
        let e = validate(Path::new("o.vopi"), &body)
            .unwrap_err()
            .to_string();
        assert!(e.contains("o.vopi") && e.contains("overflow"), "{e}");
    }

    #[test]
    fn streaming_writer_equals_in_memory_writer_and_checks_counts() {
        let idx = toy_index(3, 8);
        let d = tempfile::tempdir().unwrap();
        let (a, b) = (d.path().join("a.vopi"), d.path().join("b.vopi"));
        idx.write(&a).unwrap();
        let per = PATCHES * 8;
        write_streaming(
            &b,
            idx.header(),
            (0..3).map(|i| Ok(idx.all_patches()[i * per..(i + 1) * per].to_vec())),
            (0..3).map(|i| idx.global(i).to_vec()),
        )
        .unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        // One image short: refused, and nothing is left behind.
        let c = d.path().join("c.vopi");
        let e = write_streaming(
            &c,
            idx.header(),
            (0..2).map(|i| Ok(idx.all_patches()[i * per..(i + 1) * per].to_vec())),
            (0..3).map(|i| idx.global(i).to_vec()),
        )
        .unwrap_err();
        assert!(e.to_string().contains("3 images"), "{e}");
        assert!(!c.exists());
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 2);
    }

    /// A bag-of-words-like index: 256 patches of 6 non-zeros in 32.
    fn sparse_toy(n: usize) -> Index {
        let dim = 32;
        let embs: Vec<_> = (0..n)
            .map(|i| Embedding {
                patches: (0..PATCHES * dim)
                    .map(|k| {
                        if (k * 7 + i * 3) % 11 < 2 {
                            ((k + i) % 5 + 1) as f32 / 5.0
                        } else {
                            0.0
                        }
                    })
                    .collect(),
                global: vec![i as f32, 1.0, 0.5],
            })
            .collect();
        index_of(&embs, dim)
    }

    fn groups(idx: &Index, i: usize) -> crate::sparse::SparseGroups {
        let (mut g, mut buf) = (crate::sparse::SparseGroups::default(), Vec::new());
        idx.sparse_groups_into(i, &mut g, &mut buf);
        g
    }

    fn paired_from_dense(idx: &Index, i: usize) -> crate::sparse::SparseGroups {
        let mut g = crate::sparse::SparseGroups::default();
        g.fill(&idx.patches_f32(i), idx.dim());
        g
    }

    #[test]
    fn sparse_blocks_are_written_read_and_equal_the_dense_pairing() {
        let idx = sparse_toy(3);
        assert!((0..3).all(|i| idx.has_sparse(i)));
        // Dense patches get none.
        assert!(!toy_index(2, 8).has_sparse(0));
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("s.vopi");
        idx.write(&p).unwrap();
        let back = Index::open(&p).unwrap();
        for i in 0..3 {
            assert!(back.has_sparse(i));
            assert_eq!(groups(&back, i), paired_from_dense(&idx, i));
            assert_eq!(groups(&idx, i), paired_from_dense(&idx, i));
            assert_eq!(back.patches_f16(i), idx.patches_f16(i));
        }
        // Imported patches are normalised when read: no blocks, the dense pairing instead.
        let imp = sparse_toy(2).with_imported(ImportedFrom {
            file: "x.npz".into(),
            blake3: "0".into(),
        });
        assert!(!imp.has_sparse(0));
        let q = d.path().join("i.vopi");
        imp.write(&q).unwrap();
        let back = Index::open(&q).unwrap();
        assert!(!back.has_sparse(1));
        assert_eq!(groups(&back, 1), paired_from_dense(&imp, 1));
    }

    /// `body` with its BLAKE3 trailer appended: a file that passes the checksum, whatever it holds.
    fn sealed(mut body: Vec<u8>) -> Vec<u8> {
        let hash = blake3::hash(&body);
        body.extend_from_slice(hash.as_bytes());
        body
    }

    /// `sparse_toy(2)` written to `dir/name`: its path and its bytes.
    fn sparse_file(dir: &Path, name: &str) -> (std::path::PathBuf, Vec<u8>) {
        let p = dir.join(name);
        sparse_toy(2).write(&p).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        (p, bytes)
    }

    /// The bytes of a version 1 file of `idx` (no sparse section).
    fn version1_bytes(idx: &Index) -> Vec<u8> {
        let mut header = idx.header().clone();
        header.version = 1;
        let mut body = file_prefix(&serde_json::to_vec(&header).unwrap());
        body[8..12].copy_from_slice(&1u32.to_le_bytes());
        body.extend_from_slice(bytemuck::cast_slice(idx.all_patches()));
        body.extend_from_slice(bytemuck::cast_slice(idx.all_globals()));
        sealed(body)
    }

    #[test]
    fn version_1_files_are_read_without_blocks_and_rewritten_as_the_current_version() {
        let idx = sparse_toy(2);
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("v1.vopi");
        std::fs::write(&p, version1_bytes(&idx)).unwrap();
        let back = Index::open(&p).unwrap();
        assert_eq!(back.header().version, 1);
        assert!(!back.has_sparse(0));
        assert_eq!(groups(&back, 0), paired_from_dense(&idx, 0));
        let q = d.path().join("v2.vopi");
        back.write(&q).unwrap();
        let again = Index::open(&q).unwrap();
        assert_eq!(again.header().version, FORMAT_VERSION);
        assert!(again.has_sparse(0));
        assert_eq!(std::fs::read(&q).unwrap(), {
            idx.write(&p).unwrap();
            std::fs::read(&p).unwrap()
        });
    }

    /// A malformed sparse section behind a *valid* checksum: refused, naming the image.
    #[test]
    fn malformed_sparse_sections_are_refused() {
        let d = tempfile::tempdir().unwrap();
        let (p, good) = sparse_file(d.path(), "s.vopi");
        let body = good.len() - CHECKSUM_LEN;
        let table = body - 3 * 8;
        let reseal = |b: Vec<u8>| sealed(b[..body].to_vec());
        // A component index of image 1 beyond D.
        let layout = validate(&p, &good).unwrap();
        let second = layout.sparse.start + layout.sparse_offsets[1] as usize;
        let mut bad_dim = good.clone();
        let dims_at = second + 4 * (crate::sparse::GROUPS + 1);
        bad_dim[dims_at..dims_at + 2].copy_from_slice(&999u16.to_le_bytes());
        let e = validate(&p, &reseal(bad_dim)).unwrap_err().to_string();
        assert!(e.contains("img1.jpg") && e.contains("beyond D"), "{e}");
        // Offsets that leave the section.
        let mut bad_off = good.clone();
        bad_off[table + 8..table + 16].copy_from_slice(&(1u64 << 40).to_le_bytes());
        let e = validate(&p, &reseal(bad_off)).unwrap_err().to_string();
        assert!(e.contains("sparse offsets"), "{e}");
        // A table cut short (and sealed again).
        assert!(validate(&p, &sealed(good[..table + 8].to_vec())).is_err());
    }

    /// Seeded byte flips anywhere in a sparse index, sealed with a valid checksum: every one is
    /// refused or opens, and every image of an opened one is read, paired and scored without a
    /// panic.
    #[test]
    fn flipped_bytes_behind_a_valid_checksum_never_panic() {
        use rand::{Rng, SeedableRng};
        let idx = sparse_toy(2);
        let d = tempfile::tempdir().unwrap();
        let (p, good) = sparse_file(d.path(), "f.vopi");
        let body = good.len() - CHECKSUM_LEN;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (mut opened, mut refused) = (0, 0);
        for _ in 0..300 {
            let mut b = good[..body].to_vec();
            // Flips in the sparse section and table (the last quarter) more often than elsewhere.
            let at = if rng.random_range(0..2) == 0 {
                rng.random_range(body * 3 / 4..body)
            } else {
                rng.random_range(0..body)
            };
            b[at] ^= 1 << rng.random_range(0..8);
            std::fs::write(&p, sealed(b)).unwrap();
            match Index::open(&p) {
                Ok(back) => {
                    opened += 1;
                    // Scored too: the kernel's loads trust the pairs' component indices (checked
                    // by a debug assertion in test builds).
                    let q = crate::sparse::SparseSearchQuery::new(&idx.patches_f32(0), idx.dim());
                    for i in 0..back.len() {
                        let _ = crate::sparse::image_stats(&q, &groups(&back, i), 0.1);
                    }
                }
                Err(_) => refused += 1,
            }
        }
        assert!(
            opened > 0 && refused > 0,
            "{opened} opened, {refused} refused"
        );
    }

    #[test]
    fn released_pages_read_back_identically() {
        let idx = toy_index(4, 64);
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("r.vopi");
        idx.write(&p).unwrap();
        let mut back = Index::open(&p).unwrap();
        // Force the large-index path on a small file.
        if let Store::Mapped { release, .. } = &mut back.store {
            *release = true;
        }
        for _ in 0..2 {
            for i in 0..4 {
                assert_eq!(back.patches_f32(i), idx.patches_f32(i));
            }
        }
    }
}
