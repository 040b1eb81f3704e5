//! Radius search: for every query patch, every database patch whose cosine similarity exceeds the
//! threshold τ. The paper insists on a radius search, not kNN: TF-IDF needs *all* neighbours.
//!
//! Search results are folded at once into [`NeighbourStats`] per (database image, query patch): the
//! number of neighbours, the sum of their similarities and the best one. That is all that either
//! voting mode and the TF-IDF weights need, and it keeps memory at 12 bytes per (image, patch).
//!
//! Two backends with one contract: [`BruteForce`] (blocked dot products, the default: it measured
//! faster on real embeddings, see `docs/benchmarks.md`) and [`KdTree`] (kiddo, exact).

use crate::error::{Result, ScoreError};
use crate::index::Index;
use crate::PATCHES;
use vop_features::kernels::dot;

/// Neighbours of one query patch within one database image.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NeighbourStats {
    /// Number of database patches with similarity > τ.
    pub count: u32,
    /// Sum of their similarities.
    pub sum: f32,
    /// Largest of their similarities (0 when `count == 0`).
    pub max: f32,
}

impl NeighbourStats {
    #[inline]
    pub(crate) fn add(&mut self, sim: f32) {
        self.count += 1;
        self.sum += sim;
        if sim > self.max {
            self.max = sim;
        }
    }
}

/// Stats for one query: `stats[j][p]` for shortlisted database image slot `j` and query patch `p`.
pub type QueryStats = Vec<[NeighbourStats; PATCHES]>;

/// A radius-search backend.
pub trait RadiusSearch: Send + Sync {
    /// Neighbour stats of the query patches `query` (256 × D, f32, unit rows) in each of the
    /// database images `shortlist` (positions in the index), threshold `tau` on cosine similarity.
    fn search(&self, query: &[f32], shortlist: &[usize], tau: f32) -> QueryStats;
}

/// All similarities of 256 query patches against 256 database patches, folded into stats.
/// Four query rows share each database row load.
pub fn fold_block(query: &[f32], db: &[f32], dim: usize, tau: f32, out: &mut [NeighbourStats]) {
    let rows = query.len() / dim;
    let dbn = db.len() / dim;
    let mut p = 0;
    while p + 4 <= rows {
        let q0 = &query[p * dim..(p + 1) * dim];
        let q1 = &query[(p + 1) * dim..(p + 2) * dim];
        let q2 = &query[(p + 2) * dim..(p + 3) * dim];
        let q3 = &query[(p + 3) * dim..(p + 4) * dim];
        for r in 0..dbn {
            let d = &db[r * dim..(r + 1) * dim];
            let mut acc = [[0f32; 8]; 4];
            let chunks = dim / 8;
            for c in 0..chunks {
                let o = c * 8;
                for k in 0..8 {
                    let v = d[o + k];
                    acc[0][k] += q0[o + k] * v;
                    acc[1][k] += q1[o + k] * v;
                    acc[2][k] += q2[o + k] * v;
                    acc[3][k] += q3[o + k] * v;
                }
            }
            for (i, a) in acc.iter().enumerate() {
                let mut s: f32 = a.iter().sum();
                let q = &query[(p + i) * dim..(p + i + 1) * dim];
                for o in chunks * 8..dim {
                    s += q[o] * d[o];
                }
                if s > tau {
                    out[p + i].add(s);
                }
            }
        }
        p += 4;
    }
    for p in p..rows {
        let q = &query[p * dim..(p + 1) * dim];
        for r in 0..dbn {
            let s = dot(q, &db[r * dim..(r + 1) * dim]);
            if s > tau {
                out[p].add(s);
            }
        }
    }
}

/// Exhaustive scan of the shortlisted images: f16 storage is converted a chunk of images at a time
/// and the similarities come from one matrix product per chunk (nalgebra's GEMM, which dispatches
/// to AVX2/FMA kernels at run time), chunks in parallel with rayon. Chunking is fixed, so results
/// do not depend on the thread count.
pub struct BruteForce<'a> {
    index: &'a Index,
    kernel: BruteKernel,
}

/// How [`BruteForce`] computes the similarity block.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BruteKernel {
    /// Matrix product per chunk of images (the default).
    #[default]
    Gemm,
    /// The portable 4-row dot-product kernel [`fold_block`], one image at a time, sequential
    /// (kept as the benchmark baseline and as a reference for tests).
    Blocked,
}

/// Images per matrix product (4 × 256 database rows): small enough to spread a 20-image
/// shortlist over the cores, large enough for the GEMM kernel to run at full speed.
const GEMM_CHUNK: usize = 4;

impl<'a> BruteForce<'a> {
    /// A brute-force searcher over `index` with the default kernel.
    pub fn new(index: &'a Index) -> Self {
        Self::with_kernel(index, BruteKernel::Gemm)
    }

    /// A brute-force searcher with an explicit kernel.
    pub fn with_kernel(index: &'a Index, kernel: BruteKernel) -> Self {
        BruteForce { index, kernel }
    }

    /// `q`: the query as an owned 256 × D matrix (contiguous, column-major).
    fn search_gemm(&self, q: &nalgebra::DMatrix<f32>, chunk: &[usize], tau: f32) -> QueryStats {
        let dim = self.index.dim();
        let rows = chunk.len() * PATCHES;
        let mut buf = vec![0f32; rows * dim];
        for (k, &j) in chunk.iter().enumerate() {
            self.index
                .patches_into(j, &mut buf[k * PATCHES * dim..(k + 1) * PATCHES * dim]);
        }
        // Row-major database patches are a D × rows column-major matrix (column r = patch r).
        // Only contiguous operands are multiplied: nalgebra's small-matrix fallback (taken when a
        // dimension is ≤ 5) mis-indexes strided views.
        let db = nalgebra::DMatrixView::from_slice(&buf, dim, rows);
        let sims = q * db; // 256 × rows: column r holds patch r's similarity to every query patch
        let mut out = vec![[NeighbourStats::default(); PATCHES]; chunk.len()];
        for (r, col) in sims.column_iter().enumerate() {
            let stats = &mut out[r / PATCHES];
            for (st, &s) in stats.iter_mut().zip(col.iter()) {
                if s > tau {
                    st.add(s);
                }
            }
        }
        out
    }
}

impl RadiusSearch for BruteForce<'_> {
    fn search(&self, query: &[f32], shortlist: &[usize], tau: f32) -> QueryStats {
        let dim = self.index.dim();
        match self.kernel {
            BruteKernel::Gemm => {
                use rayon::prelude::*;
                let q = nalgebra::DMatrix::from_row_slice(PATCHES, dim, query);
                let parts: Vec<QueryStats> = shortlist
                    .par_chunks(GEMM_CHUNK)
                    .map(|c| self.search_gemm(&q, c, tau))
                    .collect();
                parts.into_iter().flatten().collect()
            }
            BruteKernel::Blocked => {
                let mut buf = vec![0f32; PATCHES * dim];
                shortlist
                    .iter()
                    .map(|&j| {
                        self.index.patches_into(j, &mut buf);
                        let mut stats = [NeighbourStats::default(); PATCHES];
                        fold_block(query, &buf, dim, tau, &mut stats);
                        stats
                    })
                    .collect()
            }
        }
    }
}

/// Exact radius search in a kiddo k-d tree over all database patches (squared Euclidean distance
/// on unit vectors: ‖a − b‖² = 2 − 2 cos). Dimension is a compile-time constant in kiddo, so
/// this backend supports the dimensions listed in [`KdTree::SUPPORTED_DIMS`].
pub struct KdTree {
    inner: KdInner,
}

enum KdInner {
    D64(Box<kiddo::ImmutableKdTree<f32, 64>>),
    D112(Box<kiddo::ImmutableKdTree<f32, 112>>),
    D128(Box<kiddo::ImmutableKdTree<f32, 128>>),
    D256(Box<kiddo::ImmutableKdTree<f32, 256>>),
}

fn build_tree<const K: usize>(index: &Index) -> kiddo::ImmutableKdTree<f32, K> {
    let mut pts: Vec<[f32; K]> = Vec::with_capacity(index.len() * PATCHES);
    for i in 0..index.len() {
        let v = index.patches_f32(i);
        for p in 0..PATCHES {
            let mut a = [0f32; K];
            a.copy_from_slice(&v[p * K..(p + 1) * K]);
            pts.push(a);
        }
    }
    kiddo::ImmutableKdTree::new_from_slice(&pts)
}

fn query_tree<const K: usize>(
    tree: &kiddo::ImmutableKdTree<f32, K>,
    query: &[f32],
    slot_of: &std::collections::HashMap<usize, usize>,
    tau: f32,
    out: &mut QueryStats,
) {
    let r2 = 2.0 - 2.0 * tau;
    for p in 0..PATCHES {
        let mut q = [0f32; K];
        q.copy_from_slice(&query[p * K..(p + 1) * K]);
        for nb in tree.within_unsorted::<kiddo::SquaredEuclidean>(&q, r2) {
            let image = nb.item as usize / PATCHES;
            if let Some(&slot) = slot_of.get(&image) {
                let sim = 1.0 - nb.distance / 2.0;
                if sim > tau {
                    out[slot][p].add(sim);
                }
            }
        }
    }
}

impl KdTree {
    /// Dimensions this backend is compiled for.
    pub const SUPPORTED_DIMS: &'static [usize] = &[64, 112, 128, 256];

    /// Builds the tree over every patch of `index`.
    pub fn build(index: &Index) -> Result<Self> {
        let inner = match index.dim() {
            64 => KdInner::D64(Box::new(build_tree(index))),
            112 => KdInner::D112(Box::new(build_tree(index))),
            128 => KdInner::D128(Box::new(build_tree(index))),
            256 => KdInner::D256(Box::new(build_tree(index))),
            d => {
                return Err(ScoreError::Invalid(format!(
                    "kd-tree search supports D in {:?}, the index has D = {d}; use --search brute",
                    Self::SUPPORTED_DIMS
                )))
            }
        };
        Ok(KdTree { inner })
    }
}

impl RadiusSearch for KdTree {
    fn search(&self, query: &[f32], shortlist: &[usize], tau: f32) -> QueryStats {
        let slot_of: std::collections::HashMap<usize, usize> =
            shortlist.iter().enumerate().map(|(s, &j)| (j, s)).collect();
        let mut out = vec![[NeighbourStats::default(); PATCHES]; shortlist.len()];
        match &self.inner {
            KdInner::D64(t) => query_tree(t, query, &slot_of, tau, &mut out),
            KdInner::D112(t) => query_tree(t, query, &slot_of, tau, &mut out),
            KdInner::D128(t) => query_tree(t, query, &slot_of, tau, &mut out),
            KdInner::D256(t) => query_tree(t, query, &slot_of, tau, &mut out),
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fold_block_matches_naive() {
        let dim = 13;
        let q: Vec<f32> = (0..7 * dim)
            .map(|k| ((k * 37) % 11) as f32 / 11.0 - 0.4)
            .collect();
        let d: Vec<f32> = (0..5 * dim)
            .map(|k| ((k * 17) % 7) as f32 / 7.0 - 0.3)
            .collect();
        let mut out = vec![NeighbourStats::default(); 7];
        fold_block(&q, &d, dim, 0.1, &mut out);
        for p in 0..7 {
            let mut want = NeighbourStats::default();
            for r in 0..5 {
                let s: f32 = (0..dim).map(|k| q[p * dim + k] * d[r * dim + k]).sum();
                if s > 0.1 {
                    want.add(s);
                }
            }
            assert_eq!(out[p].count, want.count);
            assert!((out[p].sum - want.sum).abs() < 1e-4);
        }
    }

    #[test]
    fn gemm_kernel_matches_blocked_kernel() {
        for dim in [32, 3] {
            gemm_vs_blocked(dim);
        }
    }

    /// D = 3 takes nalgebra's small-matrix path.
    fn gemm_vs_blocked(dim: usize) {
        // 19 images: several full chunks and a partial one.
        let index = crate::index::tests::toy_index(19, dim);
        let query = index.patches_f32(3);
        let shortlist: Vec<usize> = (0..19).rev().collect();
        for tau in [0.2f32, 0.6, 0.95] {
            let a =
                BruteForce::with_kernel(&index, BruteKernel::Gemm).search(&query, &shortlist, tau);
            let b = BruteForce::with_kernel(&index, BruteKernel::Blocked)
                .search(&query, &shortlist, tau);
            assert_eq!(a.len(), shortlist.len());
            let mut total = 0;
            for (x, y) in a.iter().zip(&b) {
                for (s, t) in x.iter().zip(y) {
                    assert!(s.count.abs_diff(t.count) <= 1, "{s:?} vs {t:?}");
                    assert!((s.max - t.max).abs() < 1e-4);
                    total += s.count;
                }
            }
            assert!(
                total > 0,
                "tau {tau}: no neighbours at all, the test proves nothing"
            );
        }
    }
}
