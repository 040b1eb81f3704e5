//! Where a run's embeddings gather before they become the index: rows in memory, or, for an
//! index larger than its memory budget, patches in a temporary file the index is written from.

use crate::bow::Vocabulary;
use crate::error::{Result, ScoreError};
use crate::index::Index;
use crate::Embedding;
use std::path::PathBuf;

/// Embeddings as the index stores them: N × 256 × D f16 patches and N × G f32 globals.
#[derive(Clone)]
pub(super) struct Rows {
    pub(super) patches: Vec<half::f16>,
    pub(super) globals: Vec<f32>,
}

/// Where the embeddings of a run are gathered: in memory, or — for an index larger than
/// [`OnDisk::above`] — their patches in a temporary file beside [`OnDisk::path`], from which the
/// index file is then written and memory-mapped (the globals, 1/64 of the patches for the bag of
/// words, stay in memory).
pub(super) enum RowSink {
    Memory(Rows),
    File {
        file: std::io::BufWriter<tempfile::NamedTempFile>,
        globals: Vec<f32>,
        rows: usize,
        path: PathBuf,
        /// One image's patches in f16, reused.
        scratch: Vec<half::f16>,
    },
}

/// Where an index too large for memory is built (`vop pairs --index-memory`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OnDisk {
    /// The index file to write and map (a temporary one, or the user's `--save-index`).
    pub path: PathBuf,
    /// Build in memory while the index's patches take at most this many bytes.
    pub above: u64,
}

impl RowSink {
    /// Memory for `n` images, or a file when `on_disk` says that `n` images are too many.
    pub(super) fn new(id: &crate::EmbedderId, n: usize, on_disk: Option<&OnDisk>) -> Result<Self> {
        let bytes = (n as u64).saturating_mul((crate::PATCHES * id.dim * 2) as u64);
        match on_disk.filter(|d| bytes > d.above) {
            None => Ok(RowSink::Memory(Rows::with_capacity(id, n))),
            Some(d) => {
                let write = |e| ScoreError::Io(vop_io::IoError::write(&d.path, e));
                let tmp = vop_io::atomic::temp_file_for(
                    &d.path,
                    vop_io::atomic::parent_dir(&d.path),
                    ".vop-rows-",
                    "",
                )
                .map_err(write)?;
                tracing::info!(
                    mib = bytes >> 20,
                    path = %d.path.display(),
                    "index built on disk and memory-mapped"
                );
                Ok(RowSink::File {
                    file: std::io::BufWriter::with_capacity(1 << 20, tmp),
                    globals: Vec::with_capacity(n * id.global_dim),
                    rows: 0,
                    path: d.path.clone(),
                    scratch: Vec::new(),
                })
            }
        }
    }

    /// Appends one image's embedding, checked against the embedder's sizes.
    pub(super) fn push(
        &mut self,
        id: &crate::EmbedderId,
        img: &crate::index::IndexedImage,
        e: &Embedding,
    ) -> Result<()> {
        check_sizes(id, img, e)?;
        match self {
            RowSink::Memory(r) => r.push(e),
            RowSink::File {
                file,
                globals,
                rows,
                path,
                scratch,
            } => {
                use std::io::Write;
                scratch.resize(e.patches.len(), half::f16::ZERO);
                half::slice::HalfFloatSliceExt::convert_from_f32_slice(
                    &mut scratch[..],
                    &e.patches,
                );
                file.write_all(bytemuck::cast_slice(scratch))
                    .map_err(|e| ScoreError::Io(vop_io::IoError::write(path, e)))?;
                globals.extend_from_slice(&e.global);
                *rows += 1;
            }
        }
        Ok(())
    }

    /// The index of `images` (in push order, which must be index order for a file).
    pub(super) fn into_index(
        self,
        id: crate::EmbedderId,
        images: Vec<crate::index::IndexedImage>,
        vocabulary: Option<Vocabulary>,
    ) -> Result<Index> {
        match self {
            RowSink::Memory(r) => Ok(r.into_index(id, images)?.with_vocabulary(vocabulary)),
            RowSink::File {
                file,
                globals,
                rows,
                path,
                ..
            } => {
                use std::io::{Read, Seek};
                let io = |e| ScoreError::Io(vop_io::IoError::write(&path, e));
                if rows != images.len() {
                    return Err(ScoreError::Internal(format!(
                        "{rows} embeddings on disk for {} images",
                        images.len()
                    )));
                }
                let mut tmp = file.into_inner().map_err(|e| io(e.into_error()))?;
                tmp.as_file_mut()
                    .seek(std::io::SeekFrom::Start(0))
                    .map_err(io)?;
                let mut read = std::io::BufReader::with_capacity(1 << 20, tmp.as_file());
                let per = crate::PATCHES * id.dim;
                let patches = (0..rows).map(|_| {
                    let mut p = vec![half::f16::ZERO; per];
                    read.read_exact(bytemuck::cast_slice_mut(&mut p))
                        .map_err(io)?;
                    Ok(p)
                });
                let g = id.global_dim.max(1);
                let globals = globals.chunks(g).map(<[f32]>::to_vec);
                Index::stream_to_file(&path, id, images, vocabulary, patches, globals)
            }
        }
    }

    /// The rows gathered so far in memory, for a checkpoint (none when they are on disk).
    pub(super) fn in_memory(&self) -> Option<&Rows> {
        match self {
            RowSink::Memory(r) => Some(r),
            RowSink::File { .. } => None,
        }
    }
}

/// An embedding of the embedder's sizes, or an error naming the image.
fn check_sizes(
    id: &crate::EmbedderId,
    img: &crate::index::IndexedImage,
    e: &Embedding,
) -> Result<()> {
    let per = crate::PATCHES * id.dim;
    if e.patches.len() != per || e.global.len() != id.global_dim {
        return Err(ScoreError::Invalid(format!(
            "{}: embedding has {} patch values and {} global values, expected {per} and {}",
            img.name,
            e.patches.len(),
            e.global.len(),
            id.global_dim
        )));
    }
    Ok(())
}

impl Rows {
    pub(super) fn with_capacity(id: &crate::EmbedderId, n: usize) -> Self {
        Rows {
            patches: Vec::with_capacity(n * crate::PATCHES * id.dim),
            globals: Vec::with_capacity(n * id.global_dim),
        }
    }

    pub(super) fn push_f16(&mut self, patches: &[half::f16], global: &[f32]) {
        self.patches.extend_from_slice(patches);
        self.globals.extend_from_slice(global);
    }

    /// Appends one image's embedding (sizes checked by [`check_sizes`]).
    pub(super) fn push(&mut self, e: &Embedding) {
        let start = self.patches.len();
        self.patches
            .resize(start + e.patches.len(), half::f16::ZERO);
        half::slice::HalfFloatSliceExt::convert_from_f32_slice(
            &mut self.patches[start..],
            &e.patches,
        );
        self.globals.extend_from_slice(&e.global);
    }

    /// The rows of images `order[0]`, `order[1]`, ….
    pub(super) fn permuted(self, id: &crate::EmbedderId, order: &[usize]) -> Self {
        let (per, g) = (crate::PATCHES * id.dim, id.global_dim);
        let mut out = Rows::with_capacity(id, order.len());
        for &i in order {
            out.push_f16(
                &self.patches[i * per..(i + 1) * per],
                &self.globals[i * g..(i + 1) * g],
            );
        }
        out
    }

    pub(super) fn into_index(
        self,
        id: crate::EmbedderId,
        images: Vec<crate::index::IndexedImage>,
    ) -> Result<Index> {
        Index::from_f16_parts(id, images, self.patches, self.globals)
    }
}
