//! Dense kernels shared by descriptor matching (here) and patch search (vop-score).

/// Dot product with eight independent accumulators (vectorises on any x86-64 / aarch64).
#[inline]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// Scale of the 16-bit quantisation of unit vectors: components in [−1, 1] map to
/// [−32767, 32767]. Dot products of quantised unit rows then stay near 2³⁰ in magnitude, below
/// 2³¹ for norms up to 1.25 (Cauchy–Schwarz, also for every partial sum), so i32 accumulation is
/// exact and needs no saturation, whatever the order of summation.
pub const I16_SCALE: f32 = 32767.0;

/// Rows per packed block of [`PackedI16`]: two AVX2 registers of eight i32 sums.
pub const I16_BLOCK: usize = 16;

/// Adding and subtracting 1.5·2²³ rounds an f32 below 2²² to the nearest integer (ties to
/// even) in plain SSE2/AVX arithmetic, where `f32::round` is a library call the compiler cannot
/// vectorise.
const ROUNDING: f32 = 12_582_912.0;

/// One component quantised: `x · 32767` rounded to the nearest integer, `x` clamped to [−1, 1].
#[inline]
pub fn quantise_i16(x: f32) -> i16 {
    let v = x.clamp(-1.0, 1.0) * I16_SCALE;
    ((v + ROUNDING) - ROUNDING) as i16
}

/// Worst case of |a_q·b_q − S²·a·b| in integer units for rows of dimension `dim` and norms at
/// most `norm_a`, `norm_b` (S = [`I16_SCALE`]): each rounding error is at most ½ per component,
/// so `S·(‖a‖‖δb‖ + ‖δa‖‖b‖) + ‖δa‖‖δb‖` with ‖δ‖ ≤ ½√dim.
pub fn i16_error_bound(dim: usize, norm_a: f32, norm_b: f32) -> f64 {
    let d = 0.5 * (dim as f64).sqrt();
    f64::from(I16_SCALE) * d * (f64::from(norm_a) + f64::from(norm_b)) + d * d
}

/// Rows quantised for [`dots_i16`], row-major, each row padded to an even length with a zero:
/// quantisation only, no reordering (the operand that changes with every chunk of the database).
#[derive(Debug, Clone, Default)]
pub struct RowsI16 {
    rows: usize,
    pairs: usize,
    data: Vec<i16>,
}

/// Rows quantised and packed for [`dots_i16`]: blocks of [`I16_BLOCK`] rows, each block stored
/// component pair by component pair (row r's pair t at `(t · 16 + r) · 2`), so one load gives a
/// pair of components of 8 rows. The last block is padded with zero rows. Packing reorders every
/// value, so it suits the operand that is reused (the query's 256 patches).
#[derive(Debug, Clone, Default)]
pub struct PackedI16 {
    rows: usize,
    pairs: usize,
    data: Vec<i16>,
}

fn pairs_of(dim: usize) -> usize {
    dim.div_ceil(2)
}

impl RowsI16 {
    /// An empty buffer, to be filled by [`RowsI16::quantise`] (reused across calls).
    pub fn new() -> Self {
        Self::default()
    }

    /// Quantises `rows` (row-major, `dim` columns, components in [−1, 1]).
    pub fn quantise(&mut self, rows: &[f32], dim: usize) {
        let pairs = pairs_of(dim);
        self.rows = rows.len() / dim;
        self.pairs = pairs;
        self.data.clear();
        self.data.resize(self.rows * pairs * 2, 0);
        for (row, out) in rows
            .chunks_exact(dim)
            .zip(self.data.chunks_exact_mut(pairs * 2))
        {
            for (o, &x) in out.iter_mut().zip(row) {
                *o = quantise_i16(x);
            }
        }
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Row `i`'s components (padded to an even count).
    pub(crate) fn row(&self, i: usize) -> &[i16] {
        &self.data[i * self.pairs * 2..(i + 1) * self.pairs * 2]
    }
}

impl PackedI16 {
    /// An empty buffer, to be filled by [`PackedI16::pack`] (reused across calls).
    pub fn new() -> Self {
        Self::default()
    }

    /// Quantises and packs `rows` (row-major, `dim` columns, components in [−1, 1]).
    pub fn pack(&mut self, rows: &[f32], dim: usize) {
        let pairs = pairs_of(dim);
        let n = rows.len() / dim;
        let blocks = n.div_ceil(I16_BLOCK);
        self.rows = n;
        self.pairs = pairs;
        self.data.clear();
        self.data.resize(blocks * pairs * I16_BLOCK * 2, 0);
        for (r, row) in rows.chunks_exact(dim).enumerate() {
            let block = &mut self.data[(r / I16_BLOCK) * pairs * I16_BLOCK * 2..];
            let lane = r % I16_BLOCK;
            for (k, &x) in row.iter().enumerate() {
                block[((k / 2) * I16_BLOCK + lane) * 2 + k % 2] = quantise_i16(x);
            }
        }
    }

    /// Number of rows (without the padding).
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Block `b`: component pair t of its row r at `(t · 16 + r) · 2`.
    pub(crate) fn block(&self, b: usize) -> &[i16] {
        let n = self.pairs * I16_BLOCK * 2;
        &self.data[b * n..(b + 1) * n]
    }
}

/// Rows per tile of [`dots_i16`]: 6 rows × 16 packed rows are 12 accumulator registers.
pub const I16_TILE_ROWS: usize = 6;

/// All dot products of `a`'s rows with `b`'s rows, in exact integer arithmetic (the same values on
/// every CPU and in every order), handed out tile by tile: `visit(i0, j0, tile)` with
/// `tile[r][c] = a[i0 + r] · b[j0 + c]` for up to [`I16_TILE_ROWS`] rows and [`I16_BLOCK`]
/// columns (columns past `b.rows()` are padding: 0).
/// AVX2's `vpmaddwd` where the CPU has it (16 multiply-adds per instruction, twice an f32 FMA);
/// elsewhere a scalar loop the compiler vectorises.
pub fn dots_i16(
    rows: &RowsI16,
    packed: &PackedI16,
    mut visit: impl FnMut(usize, usize, &[[i32; 16]]),
) {
    assert_eq!(
        rows.pairs, packed.pairs,
        "the two operands' dimensions differ"
    );
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above), the only requirement of the call.
        #[allow(unsafe_code)]
        unsafe {
            avx2::dots(rows, packed, &mut visit);
        }
        return;
    }
    dots_portable(rows, packed, &mut visit);
}

/// The reference: the same integers as the AVX2 path, one dot product at a time.
pub fn dots_portable(
    rows: &RowsI16,
    packed: &PackedI16,
    visit: &mut impl FnMut(usize, usize, &[[i32; 16]]),
) {
    let mut tile = [[0i32; 16]; I16_TILE_ROWS];
    for_each_tile(rows, packed, |i0, m, k| {
        let block = packed.block(k);
        for (r, t_row) in tile[..m].iter_mut().enumerate() {
            let a = rows.row(i0 + r);
            for (c, out) in t_row.iter_mut().enumerate() {
                let mut s = 0i32;
                for (t, ap) in a.chunks_exact(2).enumerate() {
                    let o = (t * I16_BLOCK + c) * 2;
                    s = s.wrapping_add(
                        i32::from(ap[0]) * i32::from(block[o])
                            + i32::from(ap[1]) * i32::from(block[o + 1]),
                    );
                }
                *out = s;
            }
        }
        visit(i0, k * I16_BLOCK, &tile[..m]);
    });
}

/// The order both paths visit tiles in: each tile of up to [`I16_TILE_ROWS`] rows (a few KiB,
/// in L1) against every packed block (the query's 256 rows: 128 KiB at D = 256, in L2);
/// `f(i0, rows in the tile, block)`.
#[inline(always)]
#[allow(clippy::inline_always)] // inlined into the AVX2 path, which must stay AVX2 code
fn for_each_tile(rows: &RowsI16, packed: &PackedI16, mut f: impl FnMut(usize, usize, usize)) {
    let blocks = packed.rows.div_ceil(I16_BLOCK);
    let mut i0 = 0;
    while i0 < rows.rows {
        let m = (rows.rows - i0).min(I16_TILE_ROWS);
        for k in 0..blocks {
            f(i0, m, k);
        }
        i0 += m;
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
// Every access through the cast pointers is an unaligned load or store (`loadu`, `storeu`,
// `read_unaligned`), which is what the lint asks for.
#[allow(clippy::cast_ptr_alignment)]
mod avx2 {
    use super::{PackedI16, RowsI16, I16_BLOCK, I16_TILE_ROWS};
    use std::arch::x86_64::{
        __m256i, _mm256_add_epi32, _mm256_loadu_si256, _mm256_madd_epi16, _mm256_set1_epi32,
        _mm256_setzero_si256, _mm256_storeu_si256,
    };

    /// # Safety
    /// The CPU must have AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn dots(
        rows: &RowsI16,
        packed: &PackedI16,
        visit: &mut impl FnMut(usize, usize, &[[i32; 16]]),
    ) {
        let mut tile = [[0i32; 16]; I16_TILE_ROWS];
        super::for_each_tile(rows, packed, |i0, m, k| {
            let block = packed.block(k);
            match m {
                I16_TILE_ROWS => tile_rows::<I16_TILE_ROWS>(rows, i0, block, &mut tile),
                // 256 rows per image: 42 tiles of 6 and one of 4 (per chunk of four images:
                // 170 of 6 and one of 4).
                4 => tile_rows::<4>(rows, i0, block, &mut tile),
                _ => {
                    for r in 0..m {
                        tile_rows::<1>(rows, i0 + r, block, &mut tile[r..]);
                    }
                }
            }
            visit(i0, k * I16_BLOCK, &tile[..m]);
        });
    }

    /// `MR` rows from `i0` against one packed block, into `tile[..MR]`.
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn tile_rows<const MR: usize>(
        rows: &RowsI16,
        i0: usize,
        block: &[i16],
        tile: &mut [[i32; 16]],
    ) {
        let pairs = rows.pairs;
        assert!(block.len() >= pairs * I16_BLOCK * 2 && tile.len() >= MR);
        assert!((i0 + MR) * pairs * 2 <= rows.data.len());
        // Row r's component pair t as one i32 (little-endian: component 2t in the low half).
        let a = rows.data.as_ptr().add(i0 * pairs * 2).cast::<i32>();
        let bp = block.as_ptr();
        let mut acc = [[_mm256_setzero_si256(); 2]; MR];
        for t in 0..pairs {
            // SAFETY: t < pairs and the asserts above bound every offset.
            let v0 = _mm256_loadu_si256(bp.add(t * I16_BLOCK * 2).cast::<__m256i>());
            let v1 = _mm256_loadu_si256(bp.add(t * I16_BLOCK * 2 + 16).cast::<__m256i>());
            for (r, acc_r) in acc.iter_mut().enumerate() {
                let av = _mm256_set1_epi32(a.add(r * pairs + t).read_unaligned());
                acc_r[0] = _mm256_add_epi32(acc_r[0], _mm256_madd_epi16(av, v0));
                acc_r[1] = _mm256_add_epi32(acc_r[1], _mm256_madd_epi16(av, v1));
            }
        }
        for (acc_r, out) in acc.iter().zip(tile.iter_mut()) {
            _mm256_storeu_si256(out.as_mut_ptr().cast::<__m256i>(), acc_r[0]);
            _mm256_storeu_si256(out.as_mut_ptr().add(8).cast::<__m256i>(), acc_r[1]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rows with components spread over [−1, 1], including the extremes.
    fn rows(n: usize, dim: usize, salt: usize) -> Vec<f32> {
        (0..n * dim)
            .map(|k| {
                let v = ((k * 7919 + salt * 104_729) % 2001) as f32 / 1000.0 - 1.0;
                v / (dim as f32).sqrt()
            })
            .collect()
    }

    fn all_dots(q: &RowsI16, db: &PackedI16, avx: bool) -> Vec<Vec<i32>> {
        let mut out = vec![vec![i32::MIN; db.rows()]; q.rows()];
        let mut visit = |i0: usize, j0: usize, tile: &[[i32; 16]]| {
            for (r, t) in tile.iter().enumerate() {
                for (c, &v) in t.iter().enumerate() {
                    if j0 + c < db.rows() {
                        assert_eq!(out[i0 + r][j0 + c], i32::MIN, "visited twice");
                        out[i0 + r][j0 + c] = v;
                    }
                }
            }
        };
        if avx {
            dots_i16(q, db, &mut visit);
        } else {
            dots_portable(q, db, &mut visit);
        }
        out
    }

    #[test]
    fn integer_dots_are_exact_on_every_path() {
        // 256 rows (tiles of 6 and a remainder of 4), 7 rows (a remainder of 1), odd and even
        // dimensions, a database that does not fill its last block.
        for (nq, nd, dim) in [(256, 37, 64), (7, 16, 33), (13, 5, 1)] {
            let (qf, df) = (rows(nq, dim, 1), rows(nd, dim, 2));
            let mut q = RowsI16::new();
            q.quantise(&qf, dim);
            let mut db = PackedI16::new();
            db.pack(&df, dim);
            let fast = all_dots(&q, &db, true);
            let slow = all_dots(&q, &db, false);
            assert_eq!(fast, slow, "{nq}×{nd}, D {dim}");
            for i in 0..nq {
                for j in 0..nd {
                    let want: i64 = (0..dim)
                        .map(|k| {
                            i64::from(quantise_i16(qf[i * dim + k]))
                                * i64::from(quantise_i16(df[j * dim + k]))
                        })
                        .sum();
                    assert_eq!(i64::from(fast[i][j]), want);
                    // And within the documented bound of the f32 product.
                    let f: f64 = (0..dim)
                        .map(|k| f64::from(qf[i * dim + k]) * f64::from(df[j * dim + k]))
                        .sum();
                    let s2 = f64::from(I16_SCALE).powi(2);
                    let bound = i16_error_bound(dim, 1.0, 1.0);
                    assert!((want as f64 - f * s2).abs() <= bound);
                }
            }
        }
    }

    #[test]
    fn quantisation_covers_the_unit_range() {
        assert_eq!(quantise_i16(1.0), 32767);
        assert_eq!(quantise_i16(-1.0), -32767);
        assert_eq!(quantise_i16(0.0), 0);
        assert_eq!(quantise_i16(2.0), 32767);
    }
}
