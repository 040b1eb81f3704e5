//! The bag-of-visual-words embedder: patch embeddings from the local features that verification
//! extracts anyway (same detector: `vop pairs` takes both from one pyramid per photo,
//! [`vop_features::extract_many`], the embedder's own-resolution set and the verifier's upsampled
//! one). A
//! vocabulary of 1 024 SIFT-like words is learned from the collection itself (seeded spherical
//! k-means); each of the 256 patches is described by the IDF-weighted histogram of the words of the
//! keypoints around it (Gaussian weights over a 3×3-patch neighbourhood), square-rooted, folded into
//! D = 256 dimensions by a fixed hash of the word id, and L2-normalised. Two patches are similar when
//! they share distinctive local features — which is what makes a pair verify — so the voting ranks by
//! predicted inliers. Patches without keypoints embed to zero and never vote.
//!
//! Why 1 024 words folded to 256 rather than 256 words: a fine vocabulary separates descriptors
//! that a coarse one lumps together, and folding four unrelated words into one dimension keeps
//! that separation far better than merging four neighbouring words (inlier gain@5 on the real sets
//! 0.77–0.94 with 256 learned words, 0.89–0.99 folded; docs/evaluation.md), at the index size and
//! search cost of D = 256.

use crate::embed::{l2_normalise, Embedder, EmbedderId, Embedding};
use crate::error::{Result, ScoreError};
use crate::preprocess::{Layout, Preprocessed};
use crate::{GRID, PATCHES};
use image::RgbImage;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use vop_features::matching::Nearest;
use vop_features::{extract, extract_many, FeatureConfig, FeatureMemo, Features, DESC_DIM};

/// Default number of visual words.
pub const DEFAULT_WORDS: usize = 1024;
/// Patch and global descriptor dimension D after folding the words (the paper's 256).
pub const DIM: usize = 256;
/// Descriptors sampled for k-means (≈ 30 per word).
const KMEANS_SAMPLE: usize = 30_000;
/// Lloyd iterations of the k-means.
const KMEANS_ITERS: usize = 8;

/// Visual words and their inverse document frequencies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Vocabulary {
    /// `k × 128` unit-length word centres.
    pub words: Vec<f32>,
    /// IDF weight per word, ln(N / (1 + images containing the word)) clipped at ≥ 0.1.
    pub idf: Vec<f32>,
    /// Learned from (and embedding with) upsampled features: the verifier's own settings, so one
    /// extraction per photo serves both ([`BowFeatures::Verifier`]). Absent in older files: false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub upsampled: bool,
}

/// Which local features the bag-of-words embedder reads.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BowFeatures {
    /// Its own, at the image's resolution: the octaves ≥ 0 of the verifier's pyramid, so `vop
    /// pairs` extracts both in one pass (what every retrieval figure of docs/evaluation.md was
    /// measured with).
    #[default]
    Own,
    /// The verifier's upsampled features, octave −1 included (its small scales cost ranking
    /// quality: docs/evaluation.md).
    Verifier,
}

impl BowFeatures {
    /// The feature settings.
    pub fn config(self) -> FeatureConfig {
        FeatureConfig {
            upsample: self == BowFeatures::Verifier,
            ..FeatureConfig::default()
        }
    }
}

/// Version of the vocabulary file (`vop vocab`).
pub const VOCABULARY_VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
struct VocabularyFile {
    format: String,
    version: u32,
    vocabulary: Vocabulary,
}

impl Vocabulary {
    /// Writes the vocabulary file (`{"format":"vop-vocabulary","version":1,"vocabulary":…}`) atomically.
    pub fn write(&self, path: &std::path::Path) -> Result<()> {
        let text = serde_json::to_string(&VocabularyFile {
            format: "vop-vocabulary".into(),
            version: VOCABULARY_VERSION,
            vocabulary: self.clone(),
        })
        .map_err(|e| ScoreError::Internal(e.to_string()))?;
        Ok(vop_io::atomic::write_string_atomic(path, &text)?)
    }

    /// Reads and checks a vocabulary file.
    pub fn read(path: &std::path::Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| ScoreError::read(path, e))?;
        let bad = |reason: String| ScoreError::Import {
            path: path.display().to_string(),
            reason,
        };
        let f: VocabularyFile =
            serde_json::from_str(&text).map_err(|e| bad(format!("not a vop vocabulary: {e}")))?;
        if f.format != "vop-vocabulary" || f.version != VOCABULARY_VERSION {
            return Err(bad(format!(
                "format {} version {}, expected vop-vocabulary 1",
                f.format, f.version
            )));
        }
        f.vocabulary.check()?;
        Ok(f.vocabulary)
    }
}

/// Dimension that word `w` folds into: a fixed multiplicative hash, so that the words sharing a
/// dimension are unrelated (k-means numbers its words in no meaningful order, the hash makes sure).
pub fn fold(w: usize) -> usize {
    ((w as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 48) as usize % DIM
}

/// Index of the most similar word for every descriptor of `descs` (the first among equals; 0 when
/// there is none). Empty when there are no words.
///
/// The descriptors' nearest words by [`Nearest::of`]: one fused pass (AVX2 + FMA) that keeps each
/// descriptor's best while the similarities are in registers, with the bits of the
/// words × descriptors GEMM and first-max scan it replaced (tested against it below).
pub fn assign(words: &[f32], descs: &[f32]) -> Vec<usize> {
    let (k, n) = (words.len() / DESC_DIM, descs.len() / DESC_DIM);
    match k {
        0 => Vec::new(),
        1 => vec![0; n],
        _ => Nearest::of(descs, words)
            .best()
            .iter()
            .map(|&w| w as usize)
            .collect(),
    }
}

/// [`assign`] on all threads, in chunks of whole 256-descriptor blocks (so each chunk's rows fall
/// into the blocks they would fall into in one call: the same bits): k-means' assignment of
/// its 30 000-descriptor sample, which ran on one thread.
fn assign_parallel(words: &[f32], descs: &[f32]) -> Vec<usize> {
    const CHUNK: usize = 16 * 256 * DESC_DIM;
    descs
        .par_chunks(CHUNK)
        .flat_map_iter(|c| assign(words, c))
        .collect()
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

    /// Checks that words and weights fit together (an index file could say anything).
    pub fn check(&self) -> Result<()> {
        if self.words.len() != self.idf.len() * DESC_DIM
            || !self.words.iter().chain(&self.idf).all(|v| v.is_finite())
        {
            return Err(ScoreError::Invalid(format!(
                "bag-of-words vocabulary: {} word values for {} weights, or non-finite values",
                self.words.len(),
                self.idf.len()
            )));
        }
        Ok(())
    }

    /// Seeded spherical k-means on the descriptors of `images`: at most `k` words, fewer when the
    /// collection has fewer than 8 descriptors per word (tiny or blank images), none when it has no
    /// local feature at all (then every patch embeds to zero and retrieval scores every pair 0).
    pub fn learn<F: std::borrow::Borrow<Features> + Sync>(
        images: &[F],
        k: usize,
        seed: u64,
    ) -> Self {
        let all: Vec<&[f32]> = images
            .iter()
            .flat_map(|f| f.borrow().descriptors.chunks_exact(DESC_DIM))
            .collect();
        let k = k.min(all.len() / 8);
        if k == 0 {
            return Vocabulary {
                words: Vec::new(),
                idf: Vec::new(),
                upsampled: false,
            };
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut sample: Vec<&[f32]> = all;
        sample.shuffle(&mut rng);
        sample.truncate(KMEANS_SAMPLE.max(k));
        let flat: Vec<f32> = sample.iter().flat_map(|d| d.iter().copied()).collect();
        let mut words: Vec<f32> = flat[..k * DESC_DIM].to_vec();
        for _ in 0..KMEANS_ITERS {
            let assigned = assign_parallel(&words, &flat);
            let mut sums = vec![0f32; k * DESC_DIM];
            let mut counts = vec![0usize; k];
            for (d, &w) in sample.iter().zip(&assigned) {
                counts[w] += 1;
                for (s, v) in sums[w * DESC_DIM..(w + 1) * DESC_DIM]
                    .iter_mut()
                    .zip(d.iter())
                {
                    *s += v;
                }
            }
            // Empty clusters keep their centre.
            for w in 0..k {
                if counts[w] > 0 {
                    let c = &mut sums[w * DESC_DIM..(w + 1) * DESC_DIM];
                    l2_normalise(c);
                    words[w * DESC_DIM..(w + 1) * DESC_DIM].copy_from_slice(c);
                }
            }
        }
        let mut df = vec![0usize; k];
        let seen: Vec<Vec<bool>> = images
            .par_iter()
            .map(|f| {
                let mut seen = vec![false; k];
                for w in assign(&words, &f.borrow().descriptors) {
                    seen[w] = true;
                }
                seen
            })
            .collect();
        for seen in seen {
            for (c, s) in df.iter_mut().zip(seen) {
                *c += usize::from(s);
            }
        }
        let n = images.len() as f32;
        let idf = df
            .iter()
            .map(|&c| (n / (1.0 + c as f32)).ln().max(0.1))
            .collect();
        Vocabulary {
            words,
            idf,
            upsampled: false,
        }
    }

    /// BLAKE3 of the words and weights: the embedder identity.
    pub fn hash(&self) -> String {
        let mut h = blake3::Hasher::new();
        for v in self.words.iter().chain(&self.idf) {
            h.update(&v.to_le_bytes());
        }
        if self.upsampled {
            h.update(b"upsampled");
        }
        h.finalize().to_hex().to_string()
    }
}

/// Embeds images by the visual words of their local features.
#[derive(Debug, Clone)]
pub struct BowEmbedder {
    vocab: Vocabulary,
    features: FeatureConfig,
    memo: Option<std::sync::Arc<FeatureMemo>>,
}

impl BowEmbedder {
    /// Feature settings: [`FeatureConfig::default`] (not upsampled: the vocabulary and every
    /// retrieval figure were measured with these; `vop pairs` gets them in the verifier's pass).
    pub fn feature_config() -> FeatureConfig {
        BowFeatures::Own.config()
    }

    /// An embedder with a learned vocabulary; refuses one whose words and weights disagree.
    pub fn new(vocab: Vocabulary) -> Result<Self> {
        vocab.check()?;
        let features = if vocab.upsampled {
            BowFeatures::Verifier.config()
        } else {
            Self::feature_config()
        };
        Ok(BowEmbedder {
            vocab,
            features,
            memo: None,
        })
    }

    /// Takes features from `memo` instead of extracting them where it has them, and puts the
    /// extracted ones there when it keeps them (see [`FeatureMemo`]).
    pub fn with_memo(mut self, memo: std::sync::Arc<FeatureMemo>) -> Self {
        self.memo = Some(memo);
        self
    }

    /// The vocabulary (stored in the index so that appended images use the same words).
    pub fn vocabulary(&self) -> &Vocabulary {
        &self.vocab
    }

    /// Embedding of already extracted features (`f.width × f.height` pixels, keypoints in those
    /// pixels).
    pub fn embed_features(&self, f: &Features) -> Embedding {
        let k = self.vocab.len();
        let (pw, ph) = (
            f.width.max(1) as f32 / GRID as f32,
            f.height.max(1) as f32 / GRID as f32,
        );
        // Word histograms first (square roots are taken per word, before folding).
        let mut hist = vec![0f32; PATCHES * k];
        let mut global = vec![0f32; k];
        let words = assign(&self.vocab.words, &f.descriptors);
        for (kp, &w) in f.keypoints.iter().zip(&words) {
            let idf = self.vocab.idf[w];
            global[w] += idf;
            let (gx, gy) = (kp.x / pw - 0.5, kp.y / ph - 0.5);
            if !(gx.is_finite() && gy.is_finite()) {
                continue;
            }
            let (cx, cy) = (gx.round() as i32, gy.round() as i32);
            for r in cy - 1..=cy + 1 {
                for c in cx - 1..=cx + 1 {
                    if r < 0 || c < 0 || r >= GRID as i32 || c >= GRID as i32 {
                        continue;
                    }
                    let d2 = (gx - c as f32).powi(2) + (gy - r as f32).powi(2);
                    hist[(r as usize * GRID + c as usize) * k + w] += (-d2 / 1.5).exp() * idf;
                }
            }
        }
        let mut patches = vec![0f32; PATCHES * DIM];
        if k > 0 {
            for (h, p) in hist.chunks_mut(k).zip(patches.chunks_mut(DIM)) {
                h.iter_mut().for_each(|v| *v = v.sqrt());
                l2_normalise(h);
                fold_into(h, p);
                l2_normalise(p);
            }
        }
        let mut g = vec![0f32; DIM];
        global.iter_mut().for_each(|v| *v = v.sqrt());
        fold_into(&global, &mut g);
        l2_normalise(&mut g);
        Embedding { patches, global: g }
    }
}

/// Adds word histogram `h` into the D folded dimensions `out`.
fn fold_into(h: &[f32], out: &mut [f32]) {
    for (w, &v) in h.iter().enumerate() {
        out[fold(w)] += v;
    }
}

impl Embedder for BowEmbedder {
    fn id(&self) -> EmbedderId {
        EmbedderId {
            name: "builtin-bow".into(),
            // 2: 1 024 words folded into 256 dimensions, verifier feature settings.
            version: 2,
            model_hash: Some(self.vocab.hash()),
            dim: DIM,
            global_dim: DIM,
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

    fn embed_named(&self, name: &str, rgb: &RgbImage, _input: &Preprocessed) -> Result<Embedding> {
        let Some(memo) = &self.memo else {
            return Ok(self.embed_features(&extract(rgb, &self.features)));
        };
        let f = memo.use_now(name, &self.features).unwrap_or_else(|| {
            // One pass for this embedder and the later stage (the verifier).
            let cfgs = memo.wanted(&self.features);
            memo.put_pass(name, &cfgs, extract_many(rgb, &cfgs))
        });
        Ok(self.embed_features(&f))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;
    use vop_features::Keypoint;

    fn unit_rows(n: usize, rng: &mut impl Rng) -> Vec<f32> {
        let mut v: Vec<f32> = (0..n * DESC_DIM)
            .map(|_| rng.random::<f32>() - 0.5)
            .collect();
        v.chunks_mut(DESC_DIM).for_each(l2_normalise);
        v
    }

    fn features(descs: Vec<f32>, at: &[(f32, f32)]) -> Features {
        Features {
            keypoints: at
                .iter()
                .map(|&(x, y)| Keypoint {
                    x,
                    y,
                    scale: 2.0,
                    orientation: 0.0,
                    response: 1.0,
                })
                .collect(),
            descriptors: descs,
            width: 1600,
            height: 1600,
        }
    }

    /// Rows per matrix product when assigning descriptors to words.
    const ASSIGN_BLOCK: usize = 256;

    /// The assignment before the fused pass, the reference [`assign`] keeps the bits of: index of the most similar word for every descriptor of `descs` (one matrix product per block of
    /// descriptors: nalgebra's GEMM). Empty when there are no words.
    ///
    /// The product is words × descriptors, so each descriptor's k similarities are one contiguous
    /// column and its best word a vectorised scan (a row of the descriptors × words product was a
    /// strided walk that cost about as much as the product).
    fn assign_gemm(words: &[f32], descs: &[f32]) -> Vec<usize> {
        let (k, n) = (words.len() / DESC_DIM, descs.len() / DESC_DIM);
        if k == 0 {
            return Vec::new();
        }
        // Row w = word w, as a column-major k × 128 matrix.
        let wt = nalgebra::DMatrixView::from_slice(words, DESC_DIM, k).transpose();
        let mut out = Vec::with_capacity(n);
        for start in (0..n).step_by(ASSIGN_BLOCK) {
            let rows = ASSIGN_BLOCK.min(n - start);
            // Contiguous column-major operands only: nalgebra's small-matrix fallback (a dimension
            // ≤ 5) mis-indexes strided views.
            let dm = nalgebra::DMatrix::from_column_slice(
                DESC_DIM,
                rows,
                &descs[start * DESC_DIM..(start + rows) * DESC_DIM],
            );
            let sims = &wt * dm; // k × rows, column j = descriptor start + j
            out.extend(sims.as_slice().chunks_exact(k).map(first_max));
        }
        out
    }

    /// Position of the first largest value (NaNs never win; 0 when there is none): the largest value
    /// in eight lanes, then the first position holding it, which is what a strict `>` scan from the
    /// left finds.
    fn first_max(s: &[f32]) -> usize {
        let mut lanes = [f32::MIN; 8];
        let mut blocks = s.chunks_exact(8);
        for b in &mut blocks {
            for (l, &v) in lanes.iter_mut().zip(b) {
                *l = l.max(v);
            }
        }
        let m = blocks
            .remainder()
            .iter()
            .fold(lanes.iter().copied().fold(f32::MIN, f32::max), |a, &v| {
                a.max(v)
            });
        s.iter().position(|&v| v == m).unwrap_or(0)
    }

    #[test]
    fn the_fused_assignment_keeps_the_gemm_bits() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        // Word counts below and above nalgebra's small-matrix threshold; descriptor counts with
        // a last block of ≤ 5 rows and of more; repeated words (ties).
        for (k, n) in [(2, 7), (5, 300), (6, 261), (40, 262), (1024, 4100)] {
            let mut words = unit_rows(k, &mut rng);
            if k > 3 {
                let (x, y) = words.split_at_mut(3 * DESC_DIM);
                y[..DESC_DIM].copy_from_slice(&x[..DESC_DIM]);
            }
            let mut descs = unit_rows(n, &mut rng);
            descs[..DESC_DIM].copy_from_slice(&words[..DESC_DIM]);
            assert_eq!(
                assign(&words, &descs),
                assign_gemm(&words, &descs),
                "{k} × {n}"
            );
        }
        let (words, descs) = (unit_rows(300, &mut rng), unit_rows(70_000, &mut rng));
        assert_eq!(assign_parallel(&words, &descs), assign_gemm(&words, &descs));
    }

    #[test]
    fn assignment_by_matrix_product_equals_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // 3 words: below nalgebra's small-matrix threshold; 600 rows: a partial last block.
        for k in [3, 40] {
            let words = unit_rows(k, &mut rng);
            let descs = unit_rows(600, &mut rng);
            let got = assign(&words, &descs);
            for (d, &g) in descs.chunks(DESC_DIM).zip(&got) {
                let sims: Vec<f32> = words
                    .chunks(DESC_DIM)
                    .map(|w| vop_features::kernels::dot(w, d))
                    .collect();
                let best = (0..k).max_by(|&a, &b| sims[a].total_cmp(&sims[b])).unwrap();
                assert!((sims[g] - sims[best]).abs() < 1e-5, "k {k}: {g} vs {best}");
            }
        }
        assert!(assign(&[], &unit_rows(4, &mut rng)).is_empty());
    }

    #[test]
    fn first_max_is_the_strict_left_to_right_scan() {
        let scan = |s: &[f32]| {
            let mut best = (f32::MIN, 0);
            for (i, &v) in s.iter().enumerate() {
                if v > best.0 {
                    best = (v, i);
                }
            }
            best.1
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for n in [1, 7, 8, 9, 31, 1024] {
            // Few distinct values: ties everywhere, in and across the eight lanes.
            let s: Vec<f32> = (0..n)
                .map(|_| f32::from(rng.random_range(0u8..4)))
                .collect();
            assert_eq!(first_max(&s), scan(&s), "{s:?}");
            let mut with_nan = s.clone();
            with_nan[n / 2] = f32::NAN;
            assert_eq!(first_max(&with_nan), scan(&with_nan));
        }
        assert_eq!(first_max(&[f32::NAN, f32::NAN]), 0);
        assert_eq!(first_max(&[]), 0);
    }

    #[test]
    fn folding_spreads_the_words_over_every_dimension() {
        let mut count = vec![0usize; DIM];
        for w in 0..DEFAULT_WORDS {
            count[fold(w)] += 1;
        }
        assert!(count.iter().all(|&c| (2..=8).contains(&c)), "{count:?}");
    }

    #[test]
    fn vocabulary_shrinks_with_few_features_and_is_empty_without_any() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let f = features(unit_rows(80, &mut rng), &[(10.0, 10.0); 80]);
        let v = Vocabulary::learn(std::slice::from_ref(&f), DEFAULT_WORDS, 0);
        assert_eq!(v.len(), 10, "80 descriptors → 10 words");
        assert!(v.check().is_ok());
        assert_eq!(v, Vocabulary::learn(&[f], DEFAULT_WORDS, 0), "seeded");
        let blank = features(Vec::new(), &[]);
        let empty = Vocabulary::learn(std::slice::from_ref(&blank), DEFAULT_WORDS, 0);
        assert!(empty.is_empty());
        let e = BowEmbedder::new(empty).unwrap().embed_features(&blank);
        assert_eq!(e.patches.len(), PATCHES * DIM);
        assert!(e.patches.iter().chain(&e.global).all(|&x| x == 0.0));
    }

    #[test]
    fn inconsistent_vocabulary_is_refused() {
        let v = Vocabulary {
            words: vec![0.0; DESC_DIM * 2],
            idf: vec![1.0; 3],
            upsampled: false,
        };
        assert!(BowEmbedder::new(v).is_err());
        let v = Vocabulary {
            words: vec![f32::NAN; DESC_DIM],
            idf: vec![1.0],
            upsampled: false,
        };
        assert!(BowEmbedder::new(v).is_err());
    }

    #[test]
    fn a_keypoint_describes_its_own_patch_and_its_neighbours_only() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let train = features(unit_rows(400, &mut rng), &[(10.0, 10.0); 400]);
        let e = BowEmbedder::new(Vocabulary::learn(std::slice::from_ref(&train), 64, 0)).unwrap();
        // 1600 px / 16 = 100 px per patch: (550, 250) is the centre of patch row 2, column 5.
        let one = features(train.descriptors[..DESC_DIM].to_vec(), &[(550.0, 250.0)]);
        let emb = e.embed_features(&one);
        let norm = |p: usize| vop_features::kernels::dot(emb.patch(p, DIM), emb.patch(p, DIM));
        assert!((norm(2 * GRID + 5) - 1.0).abs() < 1e-5);
        assert!((norm(GRID + 4) - 1.0).abs() < 1e-5, "3×3 neighbourhood");
        assert_eq!(norm(4 * GRID + 5), 0.0, "two patches away");
        // The same word in another image's patch: cosine 1; the global descriptor too.
        let moved = features(train.descriptors[..DESC_DIM].to_vec(), &[(1250.0, 850.0)]);
        let other = e.embed_features(&moved);
        let cos = vop_features::kernels::dot(
            emb.patch(2 * GRID + 5, DIM),
            other.patch(8 * GRID + 12, DIM),
        );
        assert!((cos - 1.0).abs() < 1e-5);
        assert!((vop_features::kernels::dot(&emb.global, &other.global) - 1.0).abs() < 1e-5);
    }
}
