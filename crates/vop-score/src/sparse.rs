//! Radius search over sparse database patches: the bag-of-words embedder's patch embeddings hold
//! about 50 non-zero values of 256 (each patch sees a few dozen visual words), so a database
//! patch's similarities to the query's 256 patches are a sum of ~50 scaled rows of the query's
//! transposed patch matrix: a fifth of the dense product's multiply-adds, all of them in
//! contiguous, vectorised row updates.
//!
//! The products are fused multiply-adds (`f32::mul_add`, correctly rounded everywhere, so every
//! CPU gives the same bits; AVX2 + FMA where the CPU has them). The values differ from the dense
//! GEMM's in the last bits (another order of the same terms), so a similarity that sits within a
//! rounding error of τ can fall on the other side: `docs/benchmarks.md` measures what that does to
//! the rankings.

use crate::search::{fold_kept, NeighbourStats, QueryStats};
use crate::PATCHES;

/// Query patches per register block: 16 similarities in two 8-wide registers per sum; the
/// block's slice of the transposed query is 16 KB at D = 256, which stays in L1 (at 32 patches,
/// 32 KB, it did not, and the kernel ran at half the speed).
const BLOCK: usize = 16;

/// A query prepared for sparse database patches: its patches transposed block by block (block b,
/// row k: component k of query patches 16b..16b + 16), so one block's rows are contiguous; built
/// once for all database images.
pub struct SparseSearchQuery {
    qt: Vec<f32>,
    dim: usize,
}

impl SparseSearchQuery {
    /// `rows`: the query's 256 patches (256 × `dim`, row-major).
    pub fn new(rows: &[f32], dim: usize) -> Self {
        let mut qt = vec![0f32; dim * PATCHES];
        for (p, row) in rows.chunks_exact(dim).enumerate() {
            let (blk, l) = (p / BLOCK, p % BLOCK);
            for (k, &v) in row.iter().enumerate() {
                qt[(blk * dim + k) * BLOCK + l] = v;
            }
        }
        SparseSearchQuery { qt, dim }
    }
}

/// Mean non-zero components per patch of `rows` (rows of `dim`).
pub fn mean_nonzeros(rows: &[f32], dim: usize) -> f64 {
    let n = rows.iter().filter(|&&v| v != 0.0).count();
    n as f64 / (rows.len() / dim.max(1)).max(1) as f64
}

/// One database image's patches as non-zero entries, patch by patch (CSR); buffers reused.
#[derive(Default)]
pub struct SparseRows {
    /// Components per row: every entry of `dims` is below it.
    dim: usize,
    starts: Vec<usize>,
    dims: Vec<u32>,
    vals: Vec<f32>,
}

impl SparseRows {
    /// Refills with the non-zeros of `rows` (rows of `dim`), found eight at a time through a bit
    /// mask (a fifth of the values, at random: a branch per value would mispredict on most).
    pub fn fill(&mut self, rows: &[f32], dim: usize) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above), the only requirement.
            #[allow(unsafe_code)]
            unsafe {
                self.fill_avx2(rows, dim);
            }
            return;
        }
        self.fill_with(rows, dim, false);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn fill_avx2(&mut self, rows: &[f32], dim: usize) {
        self.fill_with(rows, dim, true);
    }

    /// `avx`: the CPU has AVX (for the masks).
    #[allow(clippy::inline_always)] // inlined into the AVX2 twin, which must stay AVX2 code
    #[inline(always)]
    fn fill_with(&mut self, rows: &[f32], dim: usize, avx: bool) {
        self.dim = dim;
        self.starts.clear();
        self.dims.resize(rows.len(), 0);
        self.vals.resize(rows.len(), 0.0);
        self.starts.push(0);
        let mut n = 0;
        for row in rows.chunks_exact(dim) {
            let mut eights = row.chunks_exact(8);
            let mut base = 0;
            for c in &mut eights {
                let mut mask = nonzero_mask8(c, avx);
                while mask != 0 {
                    let i = mask.trailing_zeros() as usize;
                    self.dims[n] = (base + i) as u32;
                    self.vals[n] = c[i];
                    n += 1;
                    mask &= mask - 1;
                }
                base += 8;
            }
            for (i, &v) in eights.remainder().iter().enumerate() {
                if v != 0.0 {
                    self.dims[n] = (base + i) as u32;
                    self.vals[n] = v;
                    n += 1;
                }
            }
            self.starts.push(n);
        }
        self.dims.truncate(n);
        self.vals.truncate(n);
    }
}

/// Bit i set where `c[i] != 0` (eight values; NaN counts, as `!=` says). `avx`: the CPU has AVX.
#[allow(clippy::inline_always)] // inlined into the AVX2 twin, which must stay AVX2 code
#[inline(always)]
fn nonzero_mask8(c: &[f32], avx: bool) -> u32 {
    #[cfg(target_arch = "x86_64")]
    if avx {
        // SAFETY: `avx` is true only where the CPU has AVX (the caller's check).
        #[allow(unsafe_code)]
        return unsafe { nonzero_mask8_avx(c) };
    }
    let _ = avx;
    c[..8]
        .iter()
        .enumerate()
        .fold(0u32, |m, (i, &v)| m | (u32::from(v != 0.0) << i))
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn nonzero_mask8_avx(c: &[f32]) -> u32 {
    use std::arch::x86_64::{
        _mm256_cmp_ps, _mm256_loadu_ps, _mm256_movemask_ps, _mm256_setzero_ps, _CMP_NEQ_UQ,
    };
    let c = &c[..8];
    // SAFETY: `c` holds eight values (a bounds-checked slice).
    #[allow(unsafe_code)]
    let v = unsafe { _mm256_loadu_ps(c.as_ptr()) };
    let nz = _mm256_cmp_ps::<_CMP_NEQ_UQ>(v, _mm256_setzero_ps());
    _mm256_movemask_ps(nz) as u32
}

/// Interleaved sums over a database patch's non-zeros: non-zero i goes to sum i mod 4, so four
/// sums of two registers keep eight FMA chains in flight.
const SUMS: usize = 4;
/// 8-wide registers per block.
const REGS: usize = BLOCK / 8;

/// Similarities of one database patch (`dims`, `vals`: its non-zeros) to one block of query
/// patches (`qt`: the block's transposed rows): [`SUMS`] interleaved sums, then
/// `(s0 + s1) + (s2 + s3)`.
#[inline]
fn block_sims(qt: &[f32], dims: &[u32], vals: &[f32]) -> [f32; BLOCK] {
    let row = |k: u32| &qt[k as usize * BLOCK..][..BLOCK];
    let mut acc = [[0f32; BLOCK]; SUMS];
    for (i, (&k, &v)) in dims.iter().zip(vals).enumerate() {
        let (r, a) = (row(k), &mut acc[i % SUMS]);
        for l in 0..BLOCK {
            a[l] = v.mul_add(r[l], a[l]);
        }
    }
    std::array::from_fn(|l| (acc[0][l] + acc[1][l]) + (acc[2][l] + acc[3][l]))
}

/// Count, sum and maximum of the kept similarities of one block of query patches over every
/// database patch, in database order.
type BlockStats = ([u32; BLOCK], [f32; BLOCK], [f32; BLOCK]);

/// [`block_sims`] and the fold of every database patch, portable.
fn block_stats_portable(qt: &[f32], db: &SparseRows, tau: f32) -> BlockStats {
    assert!(
        qt.len() >= db.dim * BLOCK,
        "query and database dimensions differ"
    );
    let (mut count, mut sum, mut max) = ([0u32; BLOCK], [0f32; BLOCK], [0f32; BLOCK]);
    for r in 0..db.starts.len() - 1 {
        let (a, b) = (db.starts[r], db.starts[r + 1]);
        let sims = block_sims(qt, &db.dims[a..b], &db.vals[a..b]);
        fold_kept(&sims, tau, &mut count, &mut sum, &mut max);
    }
    (count, sum, max)
}

/// [`block_stats_portable`] in AVX2 + FMA registers, the fold's state kept in registers across
/// the database patches: the same operations in the same order, so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn block_stats_avx2_fma(qt: &[f32], db: &SparseRows, tau: f32) -> BlockStats {
    use std::arch::x86_64::{
        __m256, _mm256_add_ps, _mm256_and_ps, _mm256_blendv_ps, _mm256_castps_si256, _mm256_cmp_ps,
        _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_set1_ps, _mm256_setzero_ps, _mm256_setzero_si256,
        _mm256_storeu_ps, _mm256_storeu_si256, _mm256_sub_epi32, _CMP_GT_OQ,
    };
    // Every entry of `db.dims` is below `db.dim`, and `qt` holds `db.dim` rows of BLOCK values:
    // checked once here, so the loads below need no check per non-zero.
    assert!(
        qt.len() >= db.dim * BLOCK,
        "query and database dimensions differ"
    );
    let row = |k: u32| {
        debug_assert!((k as usize) < db.dim);
        // SAFETY: k < db.dim (filled from rows of db.dim), so the row lies inside `qt`.
        #[allow(unsafe_code)]
        unsafe {
            qt.as_ptr().add(k as usize * BLOCK)
        }
    };
    let zero = _mm256_setzero_ps();
    let t = _mm256_set1_ps(tau);
    let (mut count, mut sum, mut max) =
        ([_mm256_setzero_si256(); REGS], [zero; REGS], [zero; REGS]);
    for r in 0..db.starts.len() - 1 {
        let (a, b) = (db.starts[r], db.starts[r + 1]);
        let (dims, vals) = (&db.dims[a..b], &db.vals[a..b]);
        let mut acc = [[zero; REGS]; SUMS];
        let step = |a: &mut [__m256; REGS], k: u32, v: f32| {
            let (r, v) = (row(k), _mm256_set1_ps(v));
            for (l, a) in a.iter_mut().enumerate() {
                // SAFETY: `r` points at BLOCK = 8 · REGS values inside `qt` (see `row`).
                #[allow(unsafe_code)]
                let x = unsafe { _mm256_loadu_ps(r.add(8 * l)) };
                *a = _mm256_fmadd_ps(v, x, *a);
            }
        };
        let mut quads = dims.chunks_exact(SUMS).zip(vals.chunks_exact(SUMS));
        for (k, v) in &mut quads {
            for s in 0..SUMS {
                step(&mut acc[s], k[s], v[s]);
            }
        }
        let done = dims.len() - dims.len() % SUMS;
        for (s, (&k, &v)) in dims[done..].iter().zip(&vals[done..]).enumerate() {
            step(&mut acc[s], k, v);
        }
        for l in 0..REGS {
            let v = _mm256_add_ps(
                _mm256_add_ps(acc[0][l], acc[1][l]),
                _mm256_add_ps(acc[2][l], acc[3][l]),
            );
            let keep = _mm256_cmp_ps::<_CMP_GT_OQ>(v, t);
            count[l] = _mm256_sub_epi32(count[l], _mm256_castps_si256(keep));
            sum[l] = _mm256_add_ps(sum[l], _mm256_and_ps(keep, v));
            let higher = _mm256_and_ps(keep, _mm256_cmp_ps::<_CMP_GT_OQ>(v, max[l]));
            max[l] = _mm256_blendv_ps(max[l], v, higher);
        }
    }
    let (mut c, mut s, mut m) = ([0u32; BLOCK], [0f32; BLOCK], [0f32; BLOCK]);
    for l in 0..REGS {
        // SAFETY: each output holds BLOCK = 8 · REGS values.
        #[allow(unsafe_code)]
        unsafe {
            _mm256_storeu_si256(c.as_mut_ptr().add(8 * l).cast(), count[l]);
            _mm256_storeu_ps(s.as_mut_ptr().add(8 * l), sum[l]);
            _mm256_storeu_ps(m.as_mut_ptr().add(8 * l), max[l]);
        }
    }
    (c, s, m)
}

/// Neighbour stats of the query's 256 patches in one database image (`db`: its patches' non-zeros),
/// threshold `tau`, block of query patches by block: for each database patch in order, its
/// similarities to the block ([`block_sims`]) are folded at once as [`NeighbourStats::add`] does
/// (each sum adds in database order, as the dense path's fold does). AVX2 + FMA where the CPU has
/// them, with the same bits as the portable code.
pub fn image_stats(q: &SparseSearchQuery, db: &SparseRows, tau: f32) -> [NeighbourStats; PATCHES] {
    #[cfg(target_arch = "x86_64")]
    let fast =
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma");
    #[cfg(not(target_arch = "x86_64"))]
    let fast = false;
    image_stats_with(q, db, tau, fast)
}

/// `avx2_fma`: the CPU has AVX2 and FMA.
fn image_stats_with(
    q: &SparseSearchQuery,
    db: &SparseRows,
    tau: f32,
    avx2_fma: bool,
) -> [NeighbourStats; PATCHES] {
    let mut out = [NeighbourStats::default(); PATCHES];
    for (blk, out) in out.chunks_exact_mut(BLOCK).enumerate() {
        let qt = &q.qt[blk * q.dim * BLOCK..(blk + 1) * q.dim * BLOCK];
        #[cfg(target_arch = "x86_64")]
        let (count, sum, max) = if avx2_fma {
            // SAFETY: `avx2_fma` is true only where the CPU has AVX2 and FMA.
            #[allow(unsafe_code)]
            unsafe {
                block_stats_avx2_fma(qt, db, tau)
            }
        } else {
            block_stats_portable(qt, db, tau)
        };
        #[cfg(not(target_arch = "x86_64"))]
        let (count, sum, max) = {
            let _ = avx2_fma;
            block_stats_portable(qt, db, tau)
        };
        for (l, o) in out.iter_mut().enumerate() {
            *o = NeighbourStats {
                count: count[l],
                sum: sum[l],
                max: max[l],
            };
        }
    }
    out
}

/// Stats of the query in every image of a chunk: `load(j, buf)` fills `buf` with image j's
/// patches.
pub fn chunk_stats(
    q: &SparseSearchQuery,
    chunk: &[usize],
    tau: f32,
    load: &dyn Fn(usize, &mut [f32]),
    scratch: &mut (Vec<f32>, SparseRows),
) -> QueryStats {
    let (buf, rows) = scratch;
    buf.resize(PATCHES * q.dim, 0.0);
    chunk
        .iter()
        .map(|&j| {
            load(j, buf);
            rows.fill(buf, q.dim);
            image_stats(q, rows, tau)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::search::fold_block as dense_fold;

    /// Sparse non-negative unit rows like the bag-of-words embedder's: `nnz` of `dim` set.
    fn sparse_rows(seed: u64, dim: usize, nnz: usize) -> Vec<f32> {
        let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let mut rows = vec![0f32; PATCHES * dim];
        for (p, row) in rows.chunks_exact_mut(dim).enumerate() {
            if p % 37 == 5 {
                continue; // some patches without keypoints
            }
            for _ in 0..nnz {
                row[(next() % dim as u64) as usize] += (next() % 1000) as f32 / 1000.0 + 0.01;
            }
            let n = row.iter().map(|v| v * v).sum::<f32>().sqrt();
            row.iter_mut().for_each(|v| *v /= n);
        }
        rows
    }

    #[test]
    fn sparse_stats_equal_the_dense_ones_up_to_rounding() {
        let dim = 256;
        let (qrows, db) = (sparse_rows(1, dim, 40), sparse_rows(2, dim, 60));
        let q = SparseSearchQuery::new(&qrows, dim);
        let nz = mean_nonzeros(&db, dim);
        assert!(nz > 30.0 && nz < 65.0, "{nz}");
        let mut rows = SparseRows::default();
        rows.fill(&db, dim);
        for tau in [0.02f32, 0.1, 0.3] {
            let got = image_stats(&q, &rows, tau);
            let mut want = [NeighbourStats::default(); PATCHES];
            dense_fold(&qrows, &db, dim, tau, &mut want);
            let (mut kept, mut flips) = (0, 0);
            for (g, w) in got.iter().zip(&want) {
                kept += w.count;
                flips += g.count.abs_diff(w.count);
                assert!(
                    (g.sum - w.sum).abs() <= 1e-4 * (1.0 + w.sum),
                    "{g:?} vs {w:?}"
                );
                if g.count == w.count && w.count > 0 {
                    assert!((g.max - w.max).abs() <= 1e-6, "{g:?} vs {w:?}");
                }
            }
            assert!(
                kept > 100,
                "τ {tau}: {kept} neighbours, the test proves little"
            );
            assert!(
                flips * 10_000 <= kept,
                "τ {tau}: {flips} of {kept} counts differ"
            );
        }
    }

    #[test]
    fn vectorised_and_portable_sparse_stats_are_bit_identical() {
        let dim = 256;
        let (qrows, db) = (sparse_rows(3, dim, 50), sparse_rows(4, dim, 51));
        let q = SparseSearchQuery::new(&qrows, dim);
        let mut rows = SparseRows::default();
        rows.fill(&db, dim);
        let bits = |s: &[NeighbourStats; PATCHES]| {
            s.iter()
                .map(|n| (n.count, n.sum.to_bits(), n.max.to_bits()))
                .collect::<Vec<_>>()
        };
        assert_eq!(
            bits(&image_stats(&q, &rows, 0.1)),
            bits(&image_stats_with(&q, &rows, 0.1, false))
        );
    }

    #[test]
    fn masked_fill_finds_every_nonzero_on_every_path() {
        for dim in [256usize, 13] {
            let mut rows = sparse_rows(9, dim, 7);
            rows[3] = -0.0;
            rows[5] = f32::NAN;
            let (mut a, mut b) = (SparseRows::default(), SparseRows::default());
            a.fill(&rows, dim);
            b.fill_with(&rows, dim, false);
            let want: Vec<(u32, u32)> = rows
                .chunks_exact(dim)
                .flat_map(|r| {
                    r.iter()
                        .enumerate()
                        .filter(|(_, v)| **v != 0.0)
                        .map(|(k, v)| (k as u32, v.to_bits()))
                })
                .collect();
            for s in [&a, &b] {
                let got: Vec<(u32, u32)> = s
                    .dims
                    .iter()
                    .zip(&s.vals)
                    .map(|(&k, v)| (k, v.to_bits()))
                    .collect();
                assert_eq!(got, want, "dim {dim}");
                assert_eq!(s.starts.len(), PATCHES + 1);
            }
        }
    }

    #[test]
    fn zero_patches_count_only_under_a_negative_threshold() {
        let dim = 16;
        let q = SparseSearchQuery::new(&sparse_rows(5, dim, 4), dim);
        let mut rows = SparseRows::default();
        rows.fill(&vec![0f32; PATCHES * dim], dim);
        assert_eq!(mean_nonzeros(&vec![0f32; PATCHES * dim], dim), 0.0);
        assert!(image_stats(&q, &rows, 0.0).iter().all(|s| s.count == 0));
        // Every similarity is 0, above a negative τ: all 256 count, as in the dense path.
        let mut want = [NeighbourStats::default(); PATCHES];
        dense_fold(
            &sparse_rows(5, dim, 4),
            &vec![0f32; PATCHES * dim],
            dim,
            -0.1,
            &mut want,
        );
        assert_eq!(image_stats(&q, &rows, -0.1), want);
    }
}
