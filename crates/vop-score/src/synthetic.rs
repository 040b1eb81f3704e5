//! Seeded synthetic embeddings and indexes, shared by this crate's tests and the retrieval
//! benchmarks (`crates/vop-bench`). Compiled for tests and with the `synthetic` feature.
//!
//! Patch embeddings are unit vectors drawn around a few hundred cluster centres: real patch
//! embeddings are clustered, and uniform noise would flatter neither search backend.

use crate::embed::{l2_normalise, EmbedderId, Embedding};
use crate::index::{Index, IndexedImage};
use crate::preprocess::Layout;
use crate::PATCHES;
use rand::{Rng, SeedableRng};

/// Identity of synthetic embeddings: D = `dim`, G = `global_dim`.
pub fn embedder_id(name: &str, dim: usize, global_dim: usize) -> EmbedderId {
    EmbedderId {
        name: name.into(),
        version: 1,
        model_hash: None,
        dim,
        global_dim,
        layout: Layout::Paper,
    }
}

/// `n` made-up images named with `prefix` and a zero-padded number, `width` × `height` pixels.
pub fn images(n: usize, prefix: &str, width: u32, height: u32) -> Vec<IndexedImage> {
    let digits = n.saturating_sub(1).to_string().len();
    (0..n)
        .map(|i| IndexedImage {
            name: format!("{prefix}{i:0digits$}.jpg"),
            width,
            height,
            focal_px: None,
            content: None,
        })
        .collect()
}

/// Random unit vectors of dimension `dim`.
pub fn unit_vectors(rng: &mut rand_chacha::ChaCha8Rng, count: usize, dim: usize) -> Vec<Vec<f32>> {
    (0..count)
        .map(|_| {
            let mut c: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            l2_normalise(&mut c);
            c
        })
        .collect()
}

/// One image's patches: each a random centre plus uniform noise of half-width `spread`, normalised.
pub fn clustered_patches(
    rng: &mut rand_chacha::ChaCha8Rng,
    centres: &[Vec<f32>],
    spread: f32,
) -> Vec<f32> {
    let dim = centres[0].len();
    let mut out = Vec::with_capacity(PATCHES * dim);
    for _ in 0..PATCHES {
        let c = &centres[rng.random_range(0..centres.len())];
        let mut v: Vec<f32> = c
            .iter()
            .map(|x| x + spread * rng.random_range(-1.0f32..1.0))
            .collect();
        l2_normalise(&mut v);
        out.extend(v);
    }
    out
}

/// An in-memory index of `n` images with clustered patches around 512 centres (D = `dim`,
/// spread 0.7/√D) and random 64-d global descriptors.
pub fn clustered_index(n: usize, dim: usize, seed: u64) -> Index {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let centres = unit_vectors(&mut rng, 512, dim);
    let spread = 0.7 / (dim as f32).sqrt();
    index_drawn("synthetic", n, dim, &mut rng, |rng| {
        clustered_patches(rng, &centres, spread)
    })
}

/// An index of `n` images whose patches `patches` draws, each with a random 64-d global
/// descriptor drawn after them.
fn index_drawn(
    name: &str,
    n: usize,
    dim: usize,
    rng: &mut rand_chacha::ChaCha8Rng,
    mut patches: impl FnMut(&mut rand_chacha::ChaCha8Rng) -> Vec<f32>,
) -> Index {
    let embs: Vec<Embedding> = (0..n)
        .map(|_| {
            let patches = patches(rng);
            let global = unit_vectors(rng, 1, 64).remove(0);
            Embedding { patches, global }
        })
        .collect();
    index_of(embedder_id(name, dim, 64), images(n, "s", 640, 480), &embs)
}

/// Like [`clustered_index`], with patches as sparse as the bag-of-words embedder's: each of 512
/// centres is `nnz` of the `dim` components with positive weights (the words around a patch);
/// a patch keeps its centre's components with weights jittered by ±50 %, swaps a fifth of them
/// for random ones, and is normalised. Non-negative, about `nnz` non-zeros per patch. With
/// `neighbours_share`, as on real photos, neighbouring patches see mostly the same words: a patch
/// takes the previous patch's centre three times in four (a pair's union then holds about
/// 1.4 × `nnz` components, the mixed folder's real index 1.25 ×: `vop-bench hot` prints both);
/// without, every patch draws its own centre (about 1.8 × `nnz`, the worst case for the pairs
/// of [`crate::sparse`]).
pub fn sparse_clustered_index(
    n: usize,
    dim: usize,
    nnz: usize,
    neighbours_share: bool,
    seed: u64,
) -> Index {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let centres: Vec<Vec<(usize, f32)>> = (0..512)
        .map(|_| {
            (0..nnz)
                .map(|_| (rng.random_range(0..dim), rng.random_range(0.1f32..1.0)))
                .collect()
        })
        .collect();
    index_drawn("synthetic-sparse", n, dim, &mut rng, |rng| {
        let mut patches = vec![0f32; PATCHES * dim];
        let mut centre = usize::MAX;
        for row in patches.chunks_exact_mut(dim) {
            if !neighbours_share || centre == usize::MAX || rng.random_range(0..4) == 0 {
                centre = rng.random_range(0..centres.len());
            }
            for &(k, w) in &centres[centre] {
                let k = if rng.random_range(0..5) == 0 {
                    rng.random_range(0..dim)
                } else {
                    k
                };
                row[k] += w * rng.random_range(0.5f32..1.5);
            }
            l2_normalise(row);
        }
        patches
    })
}

/// An index of the given identity, images and embeddings (which must fit each other: a
/// generator bug, so it panics).
#[allow(clippy::panic)] // test support: a misfit is a bug in the generator, not an input error
pub fn index_of(id: EmbedderId, images: Vec<IndexedImage>, embs: &[Embedding]) -> Index {
    match Index::from_embeddings(id, images, embs) {
        Ok(i) => i,
        Err(e) => panic!("synthetic embeddings do not fit their index: {e}"),
    }
}

/// An `.npy` file (format 1.0) of `data` with numpy's header for `descr` and `shape` (written as
/// numpy writes them, e.g. `"<f4"`, `"(2, 256, 8)"`): the importer's tests and fuzz seeds.
pub fn npy(descr: &str, shape: &str, data: &[u8]) -> Vec<u8> {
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
