//! The bag-of-visual-words embedder: patch embeddings from the local features that verification
//! extracts anyway. A vocabulary of SIFT-like words is learned from the collection itself (seeded
//! k-means); each of the 256 patches is described by the IDF-weighted histogram of the words of the
//! keypoints around it (Gaussian weights over a 3×3-patch neighbourhood), square-rooted and
//! L2-normalised (D = number of words). Two patches are similar when they share distinctive local
//! features — which is what makes a pair verify — so the voting ranks by predicted inliers.
//! Patches without keypoints embed to zero and never vote.
//!
//! Slower than the gradient-histogram embedder (it runs the feature detector at index time),
//! better on wide-baseline photos: see docs/evaluation.md.

use crate::embed::{l2_normalise, Embedder, EmbedderId, Embedding};
use crate::error::{Result, ScoreError};
use crate::features::{extract, FeatureConfig, Features, DESC_DIM};
use crate::preprocess::{Layout, Preprocessed};
use crate::{GRID, PATCHES};
use image::RgbImage;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Default number of visual words (= patch dimension D, the paper's 256).
pub const DEFAULT_WORDS: usize = 256;

/// Visual words and their inverse document frequencies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Vocabulary {
    /// `k × 128` unit-length word centres.
    pub words: Vec<f32>,
    /// IDF weight per word, ln(N / (1 + images containing the word)) clipped at ≥ 0.1.
    pub idf: Vec<f32>,
}

fn nearest(words: &[f32], d: &[f32]) -> usize {
    let mut best = (f32::MIN, 0);
    for (w, c) in words.chunks_exact(DESC_DIM).enumerate() {
        let s = crate::search::dot(c, d);
        if s > best.0 {
            best = (s, w);
        }
    }
    best.1
}

impl Vocabulary {
    /// Number of words.
    pub fn len(&self) -> usize {
        self.idf.len()
    }

    /// True when there is no word.
    pub fn is_empty(&self) -> bool {
        self.idf.is_empty()
    }

    /// Seeded spherical k-means (8 Lloyd iterations) on the descriptors of `images`.
    pub fn learn(images: &[Features], k: usize, seed: u64) -> Result<Self> {
        let all: Vec<&[f32]> = images
            .iter()
            .flat_map(|f| f.descriptors.chunks_exact(DESC_DIM))
            .collect();
        if all.len() < k {
            return Err(ScoreError::Invalid(format!(
                "only {} local features in the collection, need at least {k} to learn a vocabulary",
                all.len()
            )));
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut sample: Vec<&[f32]> = all.clone();
        sample.shuffle(&mut rng);
        sample.truncate(60_000);
        let mut words: Vec<f32> = sample[..k].iter().flat_map(|d| d.iter().copied()).collect();
        for _ in 0..8 {
            let assign: Vec<usize> = sample.par_iter().map(|d| nearest(&words, d)).collect();
            let mut sums = vec![0f32; k * DESC_DIM];
            let mut counts = vec![0usize; k];
            for (d, &w) in sample.iter().zip(&assign) {
                counts[w] += 1;
                for (s, v) in sums[w * DESC_DIM..(w + 1) * DESC_DIM]
                    .iter_mut()
                    .zip(d.iter())
                {
                    *s += v;
                }
            }
            for w in 0..k {
                if counts[w] > 0 {
                    let c = &mut sums[w * DESC_DIM..(w + 1) * DESC_DIM];
                    l2_normalise(c);
                    words[w * DESC_DIM..(w + 1) * DESC_DIM].copy_from_slice(c);
                }
            }
        }
        let mut df = vec![0usize; k];
        for f in images {
            let mut seen = vec![false; k];
            for d in f.descriptors.chunks_exact(DESC_DIM) {
                seen[nearest(&words, d)] = true;
            }
            for (c, s) in df.iter_mut().zip(seen) {
                *c += usize::from(s);
            }
        }
        let n = images.len() as f32;
        let idf = df
            .iter()
            .map(|&c| (n / (1.0 + c as f32)).ln().max(0.1))
            .collect();
        Ok(Vocabulary { words, idf })
    }

    /// BLAKE3 of the words and weights: the embedder identity.
    pub fn hash(&self) -> String {
        let mut h = blake3::Hasher::new();
        for v in self.words.iter().chain(&self.idf) {
            h.update(&v.to_le_bytes());
        }
        h.finalize().to_hex().to_string()
    }
}

/// Embeds images by the visual words of their local features.
#[derive(Debug, Clone)]
pub struct BowEmbedder {
    vocab: Vocabulary,
    features: FeatureConfig,
}

impl BowEmbedder {
    /// Feature settings used at index time: fewer, larger-scale keypoints than verification.
    pub fn feature_config() -> FeatureConfig {
        FeatureConfig {
            max_side: 640,
            max_keypoints: 1500,
            ..FeatureConfig::default()
        }
    }

    /// An embedder with a learned vocabulary.
    pub fn new(vocab: Vocabulary) -> Self {
        BowEmbedder {
            vocab,
            features: Self::feature_config(),
        }
    }

    /// The vocabulary (stored in the index so that appended images use the same words).
    pub fn vocabulary(&self) -> &Vocabulary {
        &self.vocab
    }

    /// Embedding of already extracted features of an image of size `w × h`.
    pub fn embed_features(&self, f: &Features) -> Embedding {
        let k = self.vocab.len();
        let (pw, ph) = (f.width as f32 / GRID as f32, f.height as f32 / GRID as f32);
        let mut patches = vec![0f32; PATCHES * k];
        let mut global = vec![0f32; k];
        for (kp, d) in f.keypoints.iter().zip(f.descriptors.chunks_exact(DESC_DIM)) {
            let w = nearest(&self.vocab.words, d);
            let idf = self.vocab.idf[w];
            global[w] += idf;
            let (gx, gy) = (kp.x / pw - 0.5, kp.y / ph - 0.5);
            let (cx, cy) = (gx.round() as i32, gy.round() as i32);
            for r in cy - 1..=cy + 1 {
                for c in cx - 1..=cx + 1 {
                    if r < 0 || c < 0 || r >= GRID as i32 || c >= GRID as i32 {
                        continue;
                    }
                    let d2 = (gx - c as f32).powi(2) + (gy - r as f32).powi(2);
                    let wt = (-d2 / 1.5).exp() * idf;
                    patches[(r as usize * GRID + c as usize) * k + w] += wt;
                }
            }
        }
        for p in patches.chunks_mut(k) {
            p.iter_mut().for_each(|v| *v = v.sqrt());
            l2_normalise(p);
        }
        global.iter_mut().for_each(|v| *v = v.sqrt());
        l2_normalise(&mut global);
        Embedding { patches, global }
    }
}

impl Embedder for BowEmbedder {
    fn id(&self) -> EmbedderId {
        EmbedderId {
            name: "builtin-bow".into(),
            version: 1,
            model_hash: Some(self.vocab.hash()),
            dim: self.vocab.len(),
            global_dim: self.vocab.len(),
            layout: Layout::Paper,
        }
    }

    fn embed_batch(&self, _inputs: &[Preprocessed]) -> Result<Vec<Embedding>> {
        Err(ScoreError::Invalid(
            "the bag-of-words embedder needs the full image (embed_image)".into(),
        ))
    }

    fn embed_image(&self, rgb: &RgbImage, _input: &Preprocessed) -> Result<Embedding> {
        Ok(self.embed_features(&extract(rgb, &self.features)))
    }
}
