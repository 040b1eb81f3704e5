//! The embedder contract every backend implements: a preprocessed 224×224 input becomes 256
//! L2-normalised patch embeddings in row-major grid order, their centres in original pixels, and one
//! global descriptor used only by the prefilter.

use crate::error::Result;
use crate::preprocess::{Layout, Preprocessed};
use crate::{GRID, PATCHES};
use serde::{Deserialize, Serialize};

/// What produced an index. Retrieval refuses to compare embeddings of different identities.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EmbedderId {
    /// Backend name, e.g. `builtin-grad`, `histogram`, `onnx`.
    pub name: String,
    /// Version of the backend's algorithm; bumped whenever its output changes.
    pub version: u32,
    /// BLAKE3 hash of the model file for learned backends.
    pub model_hash: Option<String>,
    /// Patch embedding dimension D.
    pub dim: usize,
    /// Global descriptor dimension G.
    pub global_dim: usize,
    /// Preprocessing layout the backend expects.
    pub layout: Layout,
}

impl std::fmt::Display for EmbedderId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} v{} (D={}, G={}, layout={}",
            self.name, self.version, self.dim, self.global_dim, self.layout
        )?;
        if let Some(h) = &self.model_hash {
            write!(f, ", model {}", &h[..h.len().min(16)])?;
        }
        f.write_str(")")
    }
}

/// The embeddings of one image.
#[derive(Debug, Clone, PartialEq)]
pub struct Embedding {
    /// `PATCHES × dim` values, one L2-normalised row per patch, row-major grid order.
    pub patches: Vec<f32>,
    /// Global descriptor (length G), L2-normalised.
    pub global: Vec<f32>,
}

impl Embedding {
    /// Patch `p` as a slice of length `dim`.
    pub fn patch(&self, p: usize, dim: usize) -> &[f32] {
        &self.patches[p * dim..(p + 1) * dim]
    }
}

/// An image embedder backend.
pub trait Embedder: Send + Sync {
    /// Identity recorded in the index.
    fn id(&self) -> EmbedderId;
    /// Embeds a batch of inputs preprocessed with `self.id().layout`.
    fn embed_batch(&self, inputs: &[Preprocessed]) -> Result<Vec<Embedding>>;
    /// Preferred batch size (1 for per-image backends).
    fn batch_size(&self) -> usize {
        1
    }
    /// Embeds one image; backends that need more than the 224² input (local features) override
    /// this. Called instead of `embed_batch` when `batch_size()` is 1.
    fn embed_image(&self, _rgb: &image::RgbImage, input: &Preprocessed) -> Result<Embedding> {
        let mut v = self.embed_batch(std::slice::from_ref(input))?;
        v.pop()
            .ok_or_else(|| crate::ScoreError::Invalid("embedder returned no embedding".into()))
    }
    /// [`Embedder::embed_image`] for the image called `name` in the collection; backends that keep
    /// per-image state between stages (extracted local features) override this.
    fn embed_named(
        &self,
        _name: &str,
        rgb: &image::RgbImage,
        input: &Preprocessed,
    ) -> Result<Embedding> {
        self.embed_image(rgb, input)
    }
}

/// L2-normalises `v` in place; a zero vector stays zero.
pub fn l2_normalise(v: &mut [f32]) {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if n > 1e-12 {
        v.iter_mut().for_each(|x| *x /= n);
    }
}

/// Centre of grid patch `p` in original pixels, per [`Preprocessed::patch_centre`].
pub fn patch_centres(input: &Preprocessed) -> Vec<[f32; 2]> {
    (0..PATCHES)
        .map(|p| input.patch_centre(p / GRID, p % GRID))
        .collect()
}
