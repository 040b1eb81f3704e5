//! The colour-histogram baseline: a global RGB histogram descriptor (Hellinger-normalised), the
//! strong simple baseline the built-in embedder is measured against. Its patch embeddings are local
//! colour histograms, so the same index and retrieval code run on it.

use crate::embed::{l2_normalise, Embedder, EmbedderId, Embedding};
use crate::error::Result;
use crate::preprocess::{Layout, Preprocessed, INPUT_SIDE, PATCH_SIDE};
use crate::{GRID, PATCHES};

/// Bins per channel of the joint RGB histogram.
const PER_CHANNEL: usize = 4;
/// Histogram length.
pub const HIST_DIM: usize = PER_CHANNEL * PER_CHANNEL * PER_CHANNEL;

#[inline]
fn bin(input: &Preprocessed, x: usize, y: usize) -> usize {
    let q = |c| ((input.at(c, x, y) * PER_CHANNEL as f32) as usize).min(PER_CHANNEL - 1);
    (q(0) * PER_CHANNEL + q(1)) * PER_CHANNEL + q(2)
}

/// Square-rooted, L2-normalised joint RGB histogram of the image content.
pub fn rgb_histogram(input: &Preprocessed) -> Vec<f32> {
    let mut h = vec![0f32; HIST_DIM];
    for y in 0..input.content_height {
        for x in 0..input.content_width {
            h[bin(input, x, y)] += 1.0;
        }
    }
    h.iter_mut().for_each(|v| *v = v.sqrt());
    l2_normalise(&mut h);
    h
}

/// Embedder whose global descriptor is the colour histogram (baseline for evaluation).
#[derive(Debug, Clone, Copy, Default)]
pub struct HistogramEmbedder;

impl Embedder for HistogramEmbedder {
    fn id(&self) -> EmbedderId {
        EmbedderId {
            name: "histogram".into(),
            version: 1,
            model_hash: None,
            dim: HIST_DIM,
            global_dim: HIST_DIM,
            layout: Layout::Paper,
        }
    }

    fn embed_batch(&self, inputs: &[Preprocessed]) -> Result<Vec<Embedding>> {
        Ok(inputs
            .iter()
            .map(|input| {
                let mut patches = vec![0f32; PATCHES * HIST_DIM];
                for p in 0..PATCHES {
                    let (r, c) = (p / GRID, p % GRID);
                    let out = &mut patches[p * HIST_DIM..(p + 1) * HIST_DIM];
                    for y in r * PATCH_SIDE..((r + 1) * PATCH_SIDE).min(INPUT_SIDE) {
                        for x in c * PATCH_SIDE..((c + 1) * PATCH_SIDE).min(INPUT_SIDE) {
                            out[bin(input, x, y)] += 1.0;
                        }
                    }
                    out.iter_mut().for_each(|v| *v = v.sqrt());
                    l2_normalise(out);
                }
                Embedding {
                    patches,
                    global: rgb_histogram(input),
                }
            })
            .collect())
    }
}
