//! The bag-of-words index of photos COLMAP already extracted: the keypoints and descriptors of
//! its `database.db` stand in for vop's own, so nothing is decoded or extracted.

use super::rows::RowSink;
use super::{discover, skipped_in, vocab_sample, IndexOptions, Indexed};
use crate::bow::{BowEmbedder, Vocabulary, DEFAULT_WORDS};
use crate::embed::Embedder;
use crate::error::{Result, ScoreError};
use std::path::Path;
use vop_io::{Progress, Skipped};

/// The bag-of-words index of the images under `dir` from the keypoints and descriptors COLMAP
/// extracted into `db` (every image must be there): the vocabulary is learned from a seeded sample
/// of them, each image embedded from its own, and nothing is decoded or extracted.
pub(super) fn index_from_colmap(
    dir: &Path,
    db: &Path,
    opts: &IndexOptions,
    progress: &dyn Progress,
) -> Result<Indexed> {
    use rayon::prelude::*;
    // COLMAP's features key the photos here (below): the files are not read.
    let found = discover(dir, opts, true)?;
    let import = |e: vop_features::FeatureError| ScoreError::Import {
        path: db.display().to_string(),
        reason: e.to_string(),
    };
    // The photos' content here is COLMAP's features, not the files (which are never read, and
    // may be anything): the index is in the order of the features' keys.
    let listed: Vec<String> = found.images.iter().map(|e| e.name.clone()).collect();
    let by_name = vop_features::colmap_db::FeatureReader::open(db, &listed).map_err(import)?;
    let mut keyed = (0..listed.len())
        .map(|i| Ok((by_name.content_key(i)?, listed[i].clone())))
        .collect::<std::result::Result<Vec<_>, vop_features::FeatureError>>()
        .map_err(import)?;
    drop(by_name);
    keyed.sort();
    let (keys, names): (Vec<[u8; 16]>, Vec<String>) = keyed.into_iter().unzip();
    // One photo at a time (8 192 SIFT features are 4.3 MB): the vocabulary's sample, then each
    // photo's words.
    let reader = vop_features::colmap_db::FeatureReader::open(db, &names).map_err(import)?;
    let picked = vocab_sample((0..names.len()).collect(), opts.seed);
    progress.begin("COLMAP features", picked.len());
    let sample = picked
        .iter()
        .map(|&i| {
            let f = reader.read(i);
            progress.advance(1);
            f
        })
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(import)?;
    progress.end();
    let vocab = Vocabulary::learn(&sample, DEFAULT_WORDS, opts.seed);
    drop(sample);
    let bow = BowEmbedder::new(vocab)?;
    if names.len() < 2 {
        return Err(ScoreError::TooFewImages {
            path: dir.display().to_string(),
            found: names.len(),
            skipped: found.skipped.len(),
        });
    }
    let id = bow.id();
    let mut rows = RowSink::new(&id, names.len(), opts.on_disk.as_ref())?;
    let mut images = Vec::with_capacity(names.len());
    progress.begin("embed", names.len());
    // A chunk at a time in parallel, so that only a chunk's embeddings are ever in f32.
    let all: Vec<usize> = (0..names.len()).collect();
    for chunk in all.chunks(64 * rayon::current_num_threads().max(1)) {
        let embedded = chunk
            .par_iter()
            .map(|&i| {
                let f = reader.read(i)?;
                progress.advance(1);
                Ok((f.width, f.height, bow.embed_features(&f)))
            })
            .collect::<std::result::Result<Vec<_>, vop_features::FeatureError>>()
            .map_err(import)?;
        for (&i, (width, height, e)) in chunk.iter().zip(embedded) {
            let img = crate::index::IndexedImage {
                name: names[i].clone(),
                width,
                height,
                focal_px: None,
                content: Some(vop_io::image_io::content_hex(&keys[i])),
            };
            rows.push(&id, &img, &e)?;
            images.push(img);
        }
    }
    progress.end();
    let skipped: Vec<Skipped> = skipped_in(&found);
    for s in &skipped {
        progress.skipped(s);
    }
    let index = rows.into_index(id, images, Some(bow.vocabulary().clone()))?;
    Ok(Indexed {
        index,
        skipped,
        kept: 0,
    })
}
