//! The AVX-512 tiles of the fused pass: 6 descriptors of a × 32 of b, folded as the AVX2 path
//! folds (the same bits).

use super::avx2::{fold, Lanes};
use super::{
    Nearest, PackedI16, RowsI16, CHUNK_PANELS, DESC_DIM, INV_SCALE2, PAIRS, PANEL, TILE_ROWS,
};
use std::arch::x86_64::{
    __m256, __m512, __m512i, _mm256_castpd_ps, _mm512_castps512_ps256, _mm512_castps_pd,
    _mm512_cvtepi32_ps, _mm512_dpwssd_epi32, _mm512_extractf64x4_pd, _mm512_fmadd_ps,
    _mm512_loadu_ps, _mm512_loadu_si512, _mm512_mul_ps, _mm512_set1_epi32, _mm512_set1_ps,
    _mm512_setzero_ps, _mm512_setzero_si512,
};

/// The order of `tiles!`, two panels per tile where a chunk has them: each b load then
/// serves twice the rows' broadcasts. `$tile::<R, W>($a, $b, nb, i0, p, st)` for W panels
/// from p.
macro_rules! wide_tiles {
    ($tile:ident, $a:expr, $b:expr, $na:expr, $nb:expr, $st:expr) => {{
        let (na, nb) = ($na, $nb);
        let panels = nb.div_ceil(PANEL);
        for c0 in (0..panels).step_by(CHUNK_PANELS) {
            let c1 = (c0 + CHUNK_PANELS).min(panels);
            let mut i0 = 0;
            while i0 < na {
                let m = (na - i0).min(TILE_ROWS);
                let mut p = c0;
                while p < c1 {
                    let w = (c1 - p).min(2);
                    match (m, w) {
                        (6, 2) => $tile::<6, 2>($a, $b, nb, i0, p, $st),
                        (5, 2) => $tile::<5, 2>($a, $b, nb, i0, p, $st),
                        (4, 2) => $tile::<4, 2>($a, $b, nb, i0, p, $st),
                        (3, 2) => $tile::<3, 2>($a, $b, nb, i0, p, $st),
                        (2, 2) => $tile::<2, 2>($a, $b, nb, i0, p, $st),
                        (_, 2) => $tile::<1, 2>($a, $b, nb, i0, p, $st),
                        (6, _) => $tile::<6, 1>($a, $b, nb, i0, p, $st),
                        (5, _) => $tile::<5, 1>($a, $b, nb, i0, p, $st),
                        (4, _) => $tile::<4, 1>($a, $b, nb, i0, p, $st),
                        (3, _) => $tile::<3, 1>($a, $b, nb, i0, p, $st),
                        (2, _) => $tile::<2, 1>($a, $b, nb, i0, p, $st),
                        _ => $tile::<1, 1>($a, $b, nb, i0, p, $st),
                    }
                    p += w;
                }
                i0 += m;
            }
        }
    }};
}

/// The 512-bit halves of `s` as the two 256-bit registers the AVX2 fold takes.
#[target_feature(enable = "avx2,fma,avx512f")]
#[inline]
unsafe fn halves(s: __m512) -> [__m256; 2] {
    [
        _mm512_castps512_ps256(s),
        _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(s))),
    ]
}

/// # Safety
/// The CPU must have AVX2, FMA and AVX-512F; `packed` is [`super::pack`] of `nb` descriptors.
#[target_feature(enable = "avx2,fma,avx512f")]
pub(super) unsafe fn nearest(a: &[f32], packed: &[f32], nb: usize, nn: &mut Nearest) {
    let na = a.len() / DESC_DIM;
    let panels = nb.div_ceil(PANEL);
    assert!(packed.len() >= panels * DESC_DIM * PANEL);
    assert!(nn.best1.len() >= na && nn.col_best.len() >= nb);
    let mut st = Lanes::new(na, panels);
    wide_tiles!(tile, a, packed, na, nb, &mut st);
    st.finish(na, nb, nn);
}

/// The AVX2 tile with 16 columns per register, two panels wide: each lane is the same
/// `fma(a_k, b_k, acc)` chain over k from zero, so the same bits; folded by the AVX2 fold.
#[target_feature(enable = "avx2,fma,avx512f")]
#[inline]
unsafe fn tile<const R: usize, const W: usize>(
    a: &[f32],
    packed: &[f32],
    nb: usize,
    i0: usize,
    p: usize,
    st: &mut Lanes,
) {
    assert!((i0 + R) * DESC_DIM <= a.len());
    assert!((p + W) * DESC_DIM * PANEL <= packed.len());
    let ap = a.as_ptr().add(i0 * DESC_DIM);
    let bp: [*const f32; W] =
        std::array::from_fn(|w| packed.as_ptr().add((p + w) * DESC_DIM * PANEL));
    let mut acc = [[_mm512_setzero_ps(); W]; R];
    for k in 0..DESC_DIM {
        // SAFETY: k < 128 and the asserts above bound every offset.
        let v: [__m512; W] = std::array::from_fn(|w| _mm512_loadu_ps(bp[w].add(k * PANEL)));
        for (r, acc_r) in acc.iter_mut().enumerate() {
            let x = _mm512_set1_ps(*ap.add(r * DESC_DIM + k));
            for (acc_rw, &vw) in acc_r.iter_mut().zip(&v) {
                *acc_rw = _mm512_fmadd_ps(x, vw, *acc_rw);
            }
        }
    }
    #[allow(clippy::needless_range_loop)] // w picks the panel in every row's accumulators
    for w in 0..W {
        let sims: [[__m256; 2]; R] = std::array::from_fn(|r| halves(acc[r][w]));
        fold(&sims, nb, i0, p + w, st);
    }
}

/// # Safety
/// The CPU must have AVX2, FMA, AVX-512F and AVX-512 VNNI.
#[target_feature(enable = "avx2,fma,avx512f,avx512vnni")]
pub(super) unsafe fn nearest_i16(a: &RowsI16, b: &PackedI16, nn: &mut Nearest) {
    let (na, nb) = (a.rows(), b.rows());
    assert!(nn.best1.len() >= na && nn.col_best.len() >= nb);
    let mut st = Lanes::new(na, nb.div_ceil(PANEL));
    wide_tiles!(tile_i16, a, b, na, nb, &mut st);
    st.finish(na, nb, nn);
}

/// The AVX2 tile's integers with one 512-bit register per row: a panel's 16 columns of a
/// component pair are one load, and `vpdpwssd` adds both products to the lane as
/// `vpmaddwd` + `vpaddd` do (wrapping i32, the same value). The halves then go through the
/// AVX2 fold, so the bests are folded exactly as there.
#[target_feature(enable = "avx2,fma,avx512f,avx512vnni")]
#[inline]
unsafe fn tile_i16<const R: usize, const W: usize>(
    a: &RowsI16,
    packed: &PackedI16,
    nb: usize,
    i0: usize,
    p: usize,
    st: &mut Lanes,
) {
    let blocks: [&[i16]; W] = std::array::from_fn(|w| packed.block(p + w));
    assert!(blocks.iter().all(|b| b.len() >= PAIRS * PANEL * 2));
    let rows: [&[i16]; R] = std::array::from_fn(|r| a.row(i0 + r));
    assert!(rows.iter().all(|r| r.len() >= PAIRS * 2));
    let mut acc = [[_mm512_setzero_si512(); W]; R];
    for t in 0..PAIRS {
        // SAFETY: t < 64 and the asserts above bound every offset.
        let v: [__m512i; W] = std::array::from_fn(|w| {
            _mm512_loadu_si512(blocks[w].as_ptr().add(t * PANEL * 2).cast::<__m512i>())
        });
        for (row, acc_r) in rows.iter().zip(acc.iter_mut()) {
            let av = _mm512_set1_epi32(row.as_ptr().add(2 * t).cast::<i32>().read_unaligned());
            for (acc_rw, &vw) in acc_r.iter_mut().zip(&v) {
                *acc_rw = _mm512_dpwssd_epi32(*acc_rw, av, vw);
            }
        }
    }
    let scale = _mm512_set1_ps(INV_SCALE2);
    #[allow(clippy::needless_range_loop)] // w picks the panel in every row's accumulators
    for w in 0..W {
        let sims: [[__m256; 2]; R] =
            std::array::from_fn(|r| halves(_mm512_mul_ps(_mm512_cvtepi32_ps(acc[r][w]), scale)));
        fold(&sims, nb, i0, p + w, st);
    }
}
