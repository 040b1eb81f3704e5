//! Images → index, with everything a long run needs: the embedder chosen by kind, the
//! bag-of-words vocabulary learned from a seeded sample (or kept from the index being extended),
//! appending to an existing index, and checkpoints that let a killed run resume where it stopped.
//!
//! The index is always in content order (each file's `vop_io::image_io::content_key`, then its
//! name): renaming or moving the photos changes no position, so nothing downstream depends on
//! the names; and appending to an index (or resuming one) gives the same file as indexing
//! everything at once.

use crate::bow::{BowEmbedder, Vocabulary, DEFAULT_WORDS};
use crate::embed::Embedder;
use crate::error::{Result, ScoreError};
use crate::index::{embed_images, Index};
use crate::retrieve::{compute_map_weights, estimate_epsilon};
use crate::vote::VoteMode;
use crate::Embedding;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use vop_features::FeatureMemo;
use vop_io::image_io::DEFAULT_MAX_ALLOC_BYTES;
use vop_io::image_io::{discover_images, load_image, DiscoverOptions, ImageEntry};
use vop_io::{Progress, Skipped};

mod colmap;
mod rows;

pub use rows::OnDisk;
use rows::{RowSink, Rows};

/// Images sampled to learn the bag-of-words vocabulary.
pub const VOCAB_SAMPLE_IMAGES: usize = 100;

/// Which embedder makes the index.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum EmbedderChoice {
    /// Visual words of the local features that verification uses, vocabulary learned from the
    /// collection (no download). The default.
    #[default]
    Bow,
    /// Gradient histograms at 224 px: about 50× faster to index, less accurate.
    Grad,
    /// Colour histograms (a baseline).
    Histogram,
    /// The bag-of-words embedder over the SIFT features COLMAP's `feature_extractor` wrote into
    /// this database: vop extracts nothing, and the vocabulary is learned from COLMAP's descriptors.
    BowFromColmap {
        /// The COLMAP database.
        db: PathBuf,
    },
    /// Embeddings computed elsewhere, from an `.npz` file ([`crate::import`]).
    Imported {
        /// The file.
        file: PathBuf,
    },
    /// DINOv2 + the VOP head, or any model with the same contract, through ONNX Runtime.
    Onnx {
        /// The `.onnx` model.
        model: PathBuf,
        /// `libonnxruntime.so`; `None` = `$ORT_DYLIB_PATH`.
        ort_lib: Option<PathBuf>,
        /// Images per inference batch.
        batch_size: usize,
    },
}

/// How to index a folder.
#[derive(Debug, Clone, Default)]
pub struct IndexOptions {
    /// The embedder.
    pub embedder: EmbedderChoice,
    /// Refuse image names that differ only in case.
    pub reject_case_duplicates: bool,
    /// Seed of the vocabulary sample and of the map weights.
    pub seed: u64,
    /// Write a checkpoint after every this many embedded images; `None` = every 5 % of the images,
    /// at least 32.
    pub checkpoint_every: Option<usize>,
    /// Also precompute map-side TF-IDF weights against this many sampled images.
    pub map_weights: Option<usize>,
    /// The bag-of-words vocabulary to embed with, instead of learning one ([`learn_vocabulary`]):
    /// every shard of a collection must use the same words.
    pub vocabulary: Option<Vocabulary>,
    /// Embed only shard `i` of `n` (0-based): the `i`-th of `n` contiguous slices of the images,
    /// in content order. [`merge`] joins the shards into the index of the whole collection.
    pub shard: Option<(usize, usize)>,
    /// Which features a bag-of-words vocabulary is learned from (a given or existing vocabulary
    /// says which it was learned with, and must agree).
    pub bow_features: crate::bow::BowFeatures,
    /// Build an index larger than this in a file and memory-map it (one-go runs only: an append
    /// or a checkpointed run builds in memory). `None`: always in memory.
    pub on_disk: Option<OnDisk>,
}

/// What indexing produced.
#[derive(Debug)]
pub struct Indexed {
    /// The index, in content order.
    pub index: Index,
    /// Files passed over, with the reason.
    pub skipped: Vec<Skipped>,
    /// Images that were in the index already (appended to or resumed from).
    pub kept: usize,
}

/// The seeded sample of at most [`VOCAB_SAMPLE_IMAGES`] items a vocabulary is learned from.
fn vocab_sample<T>(mut items: Vec<T>, seed: u64) -> Vec<T> {
    use rand::seq::SliceRandom;
    use rand::SeedableRng;
    items.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed));
    items.truncate(VOCAB_SAMPLE_IMAGES);
    items
}

/// Positions of slice `i` of `n` contiguous slices of `len` items (shards of images, of queries).
pub fn shard_range(len: usize, i: usize, n: usize) -> std::ops::Range<usize> {
    i * len / n..(i + 1) * len / n
}

/// The images under `dir`, as `opts` asks to find them.
fn discover(
    dir: &Path,
    opts: &IndexOptions,
    name_order: bool,
) -> Result<vop_io::image_io::Discovery> {
    Ok(discover_images(
        dir,
        DiscoverOptions {
            reject_case_duplicates: opts.reject_case_duplicates,
            name_order,
        },
    )?)
}

/// What discovery passed over, as skipped files.
fn skipped_in(found: &vop_io::image_io::Discovery) -> Vec<Skipped> {
    found
        .skipped
        .iter()
        .map(|(p, r)| Skipped {
            name: p.display().to_string(),
            reason: r.clone(),
        })
        .collect()
}

/// The non-bag-of-words embedders, made from their choice.
fn plain_embedder(choice: &EmbedderChoice) -> Result<Box<dyn Embedder>> {
    match choice {
        EmbedderChoice::Bow => Err(ScoreError::Internal(
            "the bag-of-words embedder is made from a vocabulary".into(),
        )),
        EmbedderChoice::Imported { .. } | EmbedderChoice::BowFromColmap { .. } => Err(
            ScoreError::Internal("this embedder is made from its input file".into()),
        ),
        EmbedderChoice::Grad => Ok(Box::new(crate::builtin::BuiltinEmbedder)),
        EmbedderChoice::Histogram => Ok(Box::new(crate::histogram::HistogramEmbedder)),
        #[cfg(feature = "onnx")]
        EmbedderChoice::Onnx {
            model,
            ort_lib,
            batch_size,
        } => Ok(Box::new(crate::onnx::OnnxEmbedder::load(
            model,
            ort_lib.as_deref(),
            *batch_size,
        )?)),
        #[cfg(not(feature = "onnx"))]
        EmbedderChoice::Onnx { .. } => Err(ScoreError::Invalid(
            "this vop was built without the `onnx` feature".into(),
        )),
    }
}

/// The bag-of-words embedder: the vocabulary of `existing` (append, resume), else one learned from
/// a seeded sample of `todo`. The sample's features go into `memo` so the embedding pass does not
/// extract them again.
fn bow_embedder(
    todo: &[ImageEntry],
    existing: Option<&Index>,
    given: Option<&Vocabulary>,
    seed: u64,
    features: crate::bow::BowFeatures,
    memo: Arc<FeatureMemo>,
    progress: &dyn Progress,
) -> Result<BowEmbedder> {
    use rayon::prelude::*;
    if let Some(v) = existing
        .and_then(|i| i.header().vocabulary.clone())
        .or_else(|| given.cloned())
    {
        if v.upsampled != (features == crate::bow::BowFeatures::Verifier) {
            return Err(ScoreError::Invalid(format!(
                "the vocabulary was learned from {} features; --bow-features must say the same",
                if v.upsampled {
                    "the verifier's"
                } else {
                    "its own"
                }
            )));
        }
        return Ok(BowEmbedder::new(v)?.with_memo(memo));
    }
    // `todo` is in content order, and so is the sample: the words do not depend on the names.
    let mut sample = vocab_sample(todo.iter().collect(), seed);
    sample.sort_by(|x, y| x.content.cmp(&y.content).then_with(|| x.name.cmp(&y.name)));
    progress.begin("vocabulary", sample.len());
    let cfg = features.config();
    let feats: Vec<_> = sample
        .par_iter()
        .filter_map(|e| {
            if progress.cancelled() {
                return None;
            }
            let r = load_image(&e.path, DEFAULT_MAX_ALLOC_BYTES).ok();
            progress.advance(1);
            r.map(|img| {
                // One pass for the embedder and whatever the memo hands over later.
                let cfgs = memo.wanted(&cfg);
                let mut feats = vop_features::extract_many(&img.rgb, &cfgs).into_iter();
                let f = Arc::new(feats.next().unwrap_or_default());
                memo.put(&e.name, &cfg, f.clone());
                for (c, g) in cfgs[1..].iter().zip(feats) {
                    memo.put(&e.name, c, Arc::new(g));
                }
                f
            })
        })
        .collect();
    progress.end();
    if progress.cancelled() {
        return Err(ScoreError::Cancelled);
    }
    let mut vocab = Vocabulary::learn(&feats, DEFAULT_WORDS, seed);
    vocab.upsampled = features == crate::bow::BowFeatures::Verifier;
    Ok(BowEmbedder::new(vocab)?.with_memo(memo))
}

/// Discovers and embeds the images of `dir`; images already in `existing` are kept as they are.
/// With `checkpoint`, an index of everything done so far is written there (atomically) after
/// every chunk. `memo` receives the bag-of-words features when it keeps them (for the verifier of
/// the same run). Needs at least two readable images.
pub fn index_folder(
    dir: &Path,
    opts: &IndexOptions,
    existing: Option<&Index>,
    checkpoint: Option<&Path>,
    memo: Arc<FeatureMemo>,
    progress: &dyn Progress,
) -> Result<Indexed> {
    // The extractor's level buffers are kept per thread for the next photo until the pass ends.
    let _release = vop_features::detect::scratch::ReleaseOnDrop;
    if let EmbedderChoice::Imported { file } = &opts.embedder {
        if existing.is_some() {
            return Err(ScoreError::Invalid(
                "imported embeddings replace an index; they cannot be appended or resumed".into(),
            ));
        }
        let (index, skipped) = crate::import::index_from_npz(file, dir)?;
        for s in &skipped {
            progress.skipped(s);
        }
        return Ok(Indexed {
            index,
            skipped,
            kept: 0,
        });
    }
    if let EmbedderChoice::BowFromColmap { db } = &opts.embedder {
        if existing.is_some() {
            return Err(ScoreError::Invalid(
                "an index from a COLMAP database is made in one go; it cannot be appended or resumed"
                    .into(),
            ));
        }
        return colmap::index_from_colmap(dir, db, opts, progress);
    }
    let found = discover(dir, opts, false)?;
    let mut vocabulary = None;
    let mut found = found;
    if let Some((i, n)) = opts.shard {
        if n == 0 || i >= n {
            return Err(ScoreError::Invalid(format!(
                "shard {i}/{n}: need 0 ≤ i < n"
            )));
        }
        if opts.embedder == EmbedderChoice::Bow && opts.vocabulary.is_none() && existing.is_none() {
            return Err(ScoreError::Invalid(
                "a shard of a bag-of-words index needs the collection's vocabulary (`vop vocab`), \
                 so that every shard embeds with the same words"
                    .into(),
            ));
        }
        found.images = found.images[shard_range(found.images.len(), i, n)].to_vec();
    }
    let embedder: Box<dyn Embedder> = if opts.embedder == EmbedderChoice::Bow {
        let e = bow_embedder(
            &found.images,
            existing,
            opts.vocabulary.as_ref(),
            opts.seed,
            opts.bow_features,
            memo,
            progress,
        )?;
        vocabulary = Some(e.vocabulary().clone());
        Box::new(e)
    } else {
        plain_embedder(&opts.embedder)?
    };
    let mut skipped: Vec<Skipped> = skipped_in(&found);
    let id = embedder.id();
    let mut todo = found.images;
    let mut images = Vec::new();
    if let Some(old) = existing {
        old.check_same_embedder(&id)?;
        todo.retain(|e| old.position(&e.name).is_none());
    }
    // Embeddings go straight into the index's storage (f16 patches, reserved once): their f32
    // form is 2× that (256 kB per photo for the bag of words) and a growing buffer 1.5–2×.
    // An append or a checkpointed run gathers them in memory (they write the whole index
    // again and again); only a one-go run may build a large index on disk.
    let mut rows = if existing.is_some() || checkpoint.is_some() {
        let mut rows = Rows::with_capacity(&id, existing.map_or(0, Index::len) + todo.len());
        if let Some(old) = existing {
            for i in 0..old.len() {
                images.push(old.images()[i].clone());
                rows.push_f16(old.patches_f16(i), old.global(i));
            }
        }
        RowSink::Memory(rows)
    } else {
        RowSink::new(&id, todo.len(), opts.on_disk.as_ref())?
    };
    let kept = images.len();
    progress.begin("embed", todo.len());
    // A chunk's embeddings wait in f32 (256 kB per photo for the bag of words) until they are
    // stored: chunks are the checkpoints' interval when there are checkpoints, else at most 64
    // photos per thread, so that this memory does not grow with the collection (5 % of 10 000
    // photos was 128 MB).
    let every = match checkpoint {
        Some(_) => opts.checkpoint_every.unwrap_or((todo.len() / 20).max(32)),
        None => (todo.len() / 20)
            .max(32)
            .min(64 * rayon::current_num_threads().max(1)),
    }
    .max(1);
    let mut bad = Vec::new();
    for chunk in todo.chunks(every) {
        if progress.cancelled() {
            return Err(ScoreError::Cancelled);
        }
        let (i, e, b) = embed_images(embedder.as_ref(), chunk, &|n| progress.advance(n))?;
        for (img, emb) in i.iter().zip(&e) {
            rows.push(&id, img, emb)?;
        }
        images.extend(i);
        bad.extend(b);
        if let (Some(cp), Some(r)) = (checkpoint, rows.in_memory()) {
            if images.len() - kept < todo.len() {
                r.clone()
                    .into_index(id.clone(), images.clone())?
                    .with_vocabulary(vocabulary.clone())
                    .write(cp)?;
            }
        }
    }
    progress.end();
    // The extractor's level buffers (≈ 0.4 GB per thread at 1024 px) are not needed to build the
    // index: freed now, not after it.
    vop_features::detect::scratch::release_all();
    for s in bad {
        skipped.push(Skipped {
            name: dir.join(&s.name).display().to_string(),
            reason: s.reason,
        });
    }
    for s in &skipped {
        progress.skipped(s);
    }
    // A shard may hold a single image; a whole collection needs two.
    if images.len() < if opts.shard.is_some() { 1 } else { 2 } {
        return Err(ScoreError::TooFewImages {
            path: dir.display().to_string(),
            found: images.len(),
            skipped: skipped.len(),
        });
    }
    // Discovery sorts by content, so only an append interleaves old and new images.
    let mut order: Vec<usize> = (0..images.len()).collect();
    order.sort_by(|&x, &y| images[x].order_key().cmp(&images[y].order_key()));
    if order.iter().enumerate().any(|(k, &i)| k != i) {
        let RowSink::Memory(r) = rows else {
            return Err(ScoreError::Internal(
                "an index built on disk must be embedded in index order".into(),
            ));
        };
        rows = RowSink::Memory(r.permuted(&id, &order));
        images = order.iter().map(|&i| images[i].clone()).collect();
    }
    let index = rows.into_index(id, images, vocabulary)?;
    Ok(Indexed {
        index,
        skipped,
        kept,
    })
}

/// The bag-of-words vocabulary `index_folder` would learn for the images under `dir` (the same
/// seeded sample), to share between the shards of one collection.
pub fn learn_vocabulary(
    dir: &Path,
    opts: &IndexOptions,
    progress: &dyn Progress,
) -> Result<Vocabulary> {
    let found = discover(dir, opts, false)?;
    let e = bow_embedder(
        &found.images,
        None,
        None,
        opts.seed,
        opts.bow_features,
        Arc::new(FeatureMemo::new()),
        progress,
    )?;
    Ok(e.vocabulary().clone())
}

/// The index of a whole collection from its shards (any order): same embedder (and vocabulary),
/// no image twice; images in index order (content, then name), so the result is the index a
/// single run writes.
pub fn merge(shards: &[Index]) -> Result<Index> {
    let first = shards
        .first()
        .ok_or_else(|| ScoreError::Invalid("nothing to merge".into()))?;
    let mut entries = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for s in shards {
        s.check_same_embedder(first.embedder())?;
        if s.header().imported.is_some() {
            return Err(ScoreError::Invalid(
                "imported embeddings are one file already; re-import them instead of merging"
                    .into(),
            ));
        }
        if s.header().vocabulary != first.header().vocabulary {
            return Err(ScoreError::EmbedderMismatch(
                "the shards were embedded with different vocabularies".into(),
            ));
        }
        for i in 0..s.len() {
            let img = &s.images()[i];
            if !seen.insert(img.name.clone()) {
                return Err(ScoreError::Invalid(format!(
                    "image {} is in more than one shard",
                    img.name
                )));
            }
            let mut patches = vec![0f32; crate::PATCHES * s.dim()];
            s.raw_patches_into(i, &mut patches);
            entries.push((
                img.clone(),
                Embedding {
                    patches,
                    global: s.global(i).to_vec(),
                },
            ));
        }
    }
    entries.sort_by(|a, b| a.0.order_key().cmp(&b.0.order_key()));
    let (images, embs): (Vec<_>, Vec<_>) = entries.into_iter().unzip();
    Ok(
        Index::from_embeddings(first.embedder().clone(), images, &embs)?
            .with_vocabulary(first.header().vocabulary.clone()),
    )
}

/// The checkpoint file of an index being written to `out`: `OUT.partial`.
pub fn checkpoint_path(out: &Path) -> PathBuf {
    let mut p = out.as_os_str().to_owned();
    p.push(".partial");
    PathBuf::from(p)
}

/// Indexes `dir` into the file `out`: resumes from `OUT.partial` when an interrupted run left one,
/// else extends the index at `out` with `append`, else starts afresh; checkpoints as it goes,
/// adds map weights when asked, writes `out` atomically and removes the checkpoint.
pub fn index_to_file(
    dir: &Path,
    out: &Path,
    append: bool,
    opts: &IndexOptions,
    progress: &dyn Progress,
) -> Result<Indexed> {
    let partial = checkpoint_path(out);
    let imported = matches!(
        opts.embedder,
        EmbedderChoice::Imported { .. } | EmbedderChoice::BowFromColmap { .. }
    );
    let existing = if imported {
        None
    } else if partial.exists() {
        let cp = Index::open(&partial)?;
        progress.note(&format!(
            "resuming from {} ({} images done)",
            partial.display(),
            cp.len()
        ));
        Some(cp)
    } else if append && out.exists() {
        Some(Index::open(out)?)
    } else {
        None
    };
    let mut run = index_folder(
        dir,
        opts,
        existing.as_ref(),
        Some(&partial),
        Arc::new(FeatureMemo::new()),
        progress,
    )?;
    if let Some(sample) = opts.map_weights {
        let index = run.index;
        // The ε and TF-IDF flavour that retrieval uses by default with the same seed.
        let mode = VoteMode::default();
        let q = index.embedder().default_epsilon_quantile();
        let tau = estimate_epsilon(&index, mode, q, opts.seed);
        progress.begin("map weights", index.len());
        let w = compute_map_weights(&index, mode, tau, sample, opts.seed, &|| {
            progress.advance(1);
        });
        progress.end();
        run.index = index.with_map_weights(Some(w))?;
    }
    run.index.write(out)?;
    let _ = std::fs::remove_file(&partial);
    Ok(run)
}
