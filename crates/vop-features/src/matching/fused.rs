//! [`Nearest`]'s bests in one fused pass: AVX2 + FMA tiles of 6 descriptors of a × 16 of b (or
//! AVX-512 tiles of 6 × 32), each tile's similarities folded into the bests while in registers.
//!
//! Why the bits equal nalgebra's: each similarity is `fma(a_k, b_k, acc)` over k = 0..128 from
//! zero, which is what matrixmultiply's FMA (and AVX-512) kernels compute for k ≤ their 256-deep
//! blocks. The bests are then the same folds: each of the 16 lanes of a row sees its columns in
//! ascending order with the scalar path's strict `>`, and the lanes merge into the row's maximum
//! (lowest index among equals) and the multiset's second largest, which is what one left-to-right
//! scan keeps. The column bests take rows in ascending order, strict `>` again.

use super::Nearest;
use crate::detect::DESC_DIM;
use crate::kernels::{PackedI16, RowsI16, I16_BLOCK, I16_SCALE};

const _: () = assert!(I16_BLOCK == PANEL, "a packed block is one panel");

/// Columns of b per packed panel: two AVX2 registers.
const PANEL: usize = 16;

/// Rows of a per tile: 6 × 2 accumulators, 2 panel registers and a broadcast are 15 of the 16
/// registers.
const TILE_ROWS: usize = 6;

/// Panels per chunk of b that every tile of a walks before the next chunk: 32 × 16 columns ×
/// 128 components × 4 bytes = 256 KiB, half a Zen 3 core's L2.
const CHUNK_PANELS: usize = 32;

/// The fused f32 kernels of [`Nearest::of`]: every one gives the GEMM's bits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum F32Kernel {
    /// Tiles of 6 × 32 similarities in 512-bit registers: twice the FMAs per instruction where
    /// the CPU runs AVX-512 at full width.
    Avx512,
    /// Tiles of 6 × 16 in 256-bit registers.
    Avx2,
}

impl F32Kernel {
    /// The kernels this CPU runs, fastest first; none without AVX2 and FMA (then nalgebra's GEMM
    /// does every row).
    pub fn available() -> Vec<F32Kernel> {
        Self::ALL.into_iter().filter(|k| k.runs_here()).collect()
    }

    /// The fastest kernel this CPU runs, without collecting them: [`Nearest::of`] asks on
    /// every call.
    pub(super) fn best() -> Option<F32Kernel> {
        Self::ALL.into_iter().find(|k| k.runs_here())
    }

    const ALL: [F32Kernel; 2] = [F32Kernel::Avx512, F32Kernel::Avx2];

    /// Whether this CPU has the features the kernel needs (detection is cached by std).
    fn runs_here(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            has!("avx2")
                && has!("fma")
                && match self {
                    F32Kernel::Avx512 => has!("avx512f"),
                    F32Kernel::Avx2 => true,
                }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = self;
            false
        }
    }
}

/// Rows `0..rows` of `a` against all of `b` into `nn` through `kernel`, which must be one of
/// [`F32Kernel::available`].
pub(super) fn rows_on(kernel: F32Kernel, a: &[f32], b: &[f32], rows: usize, nn: &mut Nearest) {
    assert!(kernel.runs_here(), "{kernel:?} on this CPU");
    #[cfg(target_arch = "x86_64")]
    {
        let packed = pack(b);
        let (a, nb) = (&a[..rows * DESC_DIM], b.len() / DESC_DIM);
        // SAFETY: `runs_here` checked the CPU features each kernel needs.
        #[allow(unsafe_code)]
        match kernel {
            F32Kernel::Avx512 => unsafe { avx512::nearest(a, &packed, nb, nn) },
            F32Kernel::Avx2 => unsafe { avx2::nearest(a, &packed, nb, nn) },
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (a, b, rows, nn);
}

/// Component pairs of a descriptor (16-bit components, two per i32 lane).
const PAIRS: usize = DESC_DIM / 2;

/// Quantised dot products to similarities: 1 / 32767².
const INV_SCALE2: f32 = 1.0 / (I16_SCALE * I16_SCALE);

/// The kernels of [`Nearest::of_quantised`]: every one gives the same bits (exact integer dot
/// products, each converted and scaled once).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum I16Kernel {
    /// 16 columns per register and `vpdpwssd`'s fused multiply-add of component pairs: about
    /// twice the AVX2 path where the CPU runs 512-bit vectors at full width (Zen 4/5, Intel
    /// servers).
    Avx512Vnni,
    /// `vpmaddwd` then `vpaddd`, 8 columns per register.
    Avx2,
    /// One dot product at a time.
    Portable,
}

impl I16Kernel {
    /// The paths this CPU runs, fastest first.
    pub fn available() -> Vec<I16Kernel> {
        Self::ALL.into_iter().filter(|k| k.runs_here()).collect()
    }

    /// The fastest path this CPU runs (the portable one at worst), without collecting them.
    pub(super) fn best() -> I16Kernel {
        Self::ALL
            .into_iter()
            .find(|k| k.runs_here())
            .unwrap_or(I16Kernel::Portable)
    }

    const ALL: [I16Kernel; 3] = [I16Kernel::Avx512Vnni, I16Kernel::Avx2, I16Kernel::Portable];

    /// Whether this CPU has the features the path needs (detection is cached by std).
    fn runs_here(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            let avx2 = has!("avx2") && has!("fma");
            match self {
                I16Kernel::Avx512Vnni => avx2 && has!("avx512f") && has!("avx512vnni"),
                I16Kernel::Avx2 => avx2,
                I16Kernel::Portable => true,
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            self == I16Kernel::Portable
        }
    }
}

/// `nn` from the quantised operands through `path`, which must be one of
/// [`I16Kernel::available`].
pub(super) fn rows_i16_on(path: I16Kernel, qa: &RowsI16, qb: &PackedI16, nn: &mut Nearest) {
    assert!(path.runs_here(), "{path:?} on this CPU");
    match path {
        // SAFETY: `runs_here` checked the CPU features each path needs.
        #[cfg(target_arch = "x86_64")]
        #[allow(unsafe_code)]
        I16Kernel::Avx512Vnni => unsafe { avx512::nearest_i16(qa, qb, nn) },
        #[cfg(target_arch = "x86_64")]
        #[allow(unsafe_code)]
        I16Kernel::Avx2 => unsafe { avx2::nearest_i16(qa, qb, nn) },
        _ => rows_i16_portable(qa, qb, nn),
    }
}

/// [`Nearest::of_quantised`] one dot product at a time, folded in plain order (the reference the AVX2 path is
/// tested against).
pub(super) fn rows_i16_portable(a: &RowsI16, b: &PackedI16, nn: &mut Nearest) {
    for j in 0..b.rows() {
        let block = b.block(j / PANEL);
        let lane = j % PANEL;
        for i in 0..a.rows() {
            let row = a.row(i);
            let mut dot = 0i32;
            for t in 0..PAIRS {
                let o = (t * PANEL + lane) * 2;
                dot = dot.wrapping_add(
                    i32::from(row[2 * t]) * i32::from(block[o])
                        + i32::from(row[2 * t + 1]) * i32::from(block[o + 1]),
                );
            }
            let s = dot as f32 * INV_SCALE2;
            let (o1, o2) = (nn.best1[i], nn.best2[i]);
            let second = if s > o2 { s } else { o2 };
            if s > o1 {
                nn.best2[i] = o1;
                nn.best1[i] = s;
                nn.best_j[i] = j as u32;
            } else {
                nn.best2[i] = second;
            }
            if s > nn.col_best[j].0 {
                nn.col_best[j] = (s, i as u32);
            }
        }
    }
}

/// `b`'s descriptors in panels of [`PANEL`]: panel p holds component k of its 16 descriptors
/// contiguously at `(p · 128 + k) · 16`, so one load gives 8 columns' component k. The last
/// panel is padded with zeros (those columns are masked out of every best).
fn pack(b: &[f32]) -> Vec<f32> {
    let nb = b.len() / DESC_DIM;
    let mut packed = vec![0f32; nb.div_ceil(PANEL) * DESC_DIM * PANEL];
    for (j, d) in b.chunks_exact(DESC_DIM).enumerate() {
        let panel = &mut packed[(j / PANEL) * DESC_DIM * PANEL..];
        for (k, &x) in d.iter().enumerate() {
            panel[k * PANEL + j % PANEL] = x;
        }
    }
    packed
}

/// Each row's 16 lane bests merged: the maximum with its lowest column index, and the second
/// largest value of all the lanes' kept values (two per lane).
fn merge_lanes(b1: &[f32], b2: &[f32], bj: &[i32]) -> (f32, f32, u32) {
    let (mut g1, mut g2, mut gj) = (f32::MIN, f32::MIN, 0u32);
    for ((&x, &y), &j) in b1.iter().zip(b2).zip(bj) {
        let j = j as u32;
        if x > g1 {
            g2 = g1;
            g1 = x;
            gj = j;
        } else {
            if x > g2 {
                g2 = x;
            }
            if x == g1 && j < gj {
                gj = j;
            }
        }
        if y > g2 {
            g2 = y;
        }
    }
    (g1, g2, gj)
}

#[cfg(target_arch = "x86_64")]
/// Every tile of `na` rows × `panels` panels through `$tile::<R>($a, $b, nb, i0, p, st)`:
/// chunks of [`CHUNK_PANELS`] panels (in L2), within each every group of [`TILE_ROWS`]
/// rows, within each the chunk's panels in ascending order.
macro_rules! tiles {
    ($tile:ident, $a:expr, $b:expr, $na:expr, $nb:expr, $st:expr) => {{
        let (na, nb) = ($na, $nb);
        let panels = nb.div_ceil(PANEL);
        for c0 in (0..panels).step_by(CHUNK_PANELS) {
            let c1 = (c0 + CHUNK_PANELS).min(panels);
            let mut i0 = 0;
            while i0 < na {
                let m = (na - i0).min(TILE_ROWS);
                for p in c0..c1 {
                    match m {
                        6 => $tile::<6>($a, $b, nb, i0, p, $st),
                        5 => $tile::<5>($a, $b, nb, i0, p, $st),
                        4 => $tile::<4>($a, $b, nb, i0, p, $st),
                        3 => $tile::<3>($a, $b, nb, i0, p, $st),
                        2 => $tile::<2>($a, $b, nb, i0, p, $st),
                        _ => $tile::<1>($a, $b, nb, i0, p, $st),
                    }
                }
                i0 += m;
            }
        }
    }};
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
// Every access through the cast pointers is an unaligned load or store.
#[allow(clippy::cast_ptr_alignment)]
mod avx2 {
    use super::{
        merge_lanes, Nearest, PackedI16, RowsI16, CHUNK_PANELS, DESC_DIM, INV_SCALE2, PAIRS, PANEL,
        TILE_ROWS,
    };
    use std::arch::x86_64::{
        __m256, __m256i, _mm256_add_epi32, _mm256_blendv_ps, _mm256_broadcast_ss,
        _mm256_castps_si256, _mm256_castsi256_ps, _mm256_cmp_ps, _mm256_cmpgt_epi32,
        _mm256_cvtepi32_ps, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_loadu_si256,
        _mm256_madd_epi16, _mm256_mul_ps, _mm256_set1_epi32, _mm256_set1_ps, _mm256_setr_epi32,
        _mm256_setzero_ps, _mm256_setzero_si256, _mm256_storeu_ps, _mm256_storeu_si256, _CMP_GT_OQ,
    };

    /// The per-lane state of every row and column while the tiles run.
    pub(super) struct Lanes {
        /// Per row of a, 16 lanes each: best, second best, best's column.
        b1: Vec<f32>,
        b2: Vec<f32>,
        bj: Vec<i32>,
        /// Per (padded) column of b: best similarity and its row.
        cv: Vec<f32>,
        ci: Vec<i32>,
    }

    impl Lanes {
        pub(super) fn new(na: usize, panels: usize) -> Self {
            Lanes {
                b1: vec![f32::MIN; na * PANEL],
                b2: vec![f32::MIN; na * PANEL],
                bj: vec![0; na * PANEL],
                cv: vec![f32::MIN; panels * PANEL],
                ci: vec![0; panels * PANEL],
            }
        }

        /// The lanes merged into `nn`'s first `na` rows and `nb` columns.
        pub(super) fn finish(self, na: usize, nb: usize, nn: &mut Nearest) {
            for i in 0..na {
                let l = i * PANEL..(i + 1) * PANEL;
                let (g1, g2, gj) =
                    merge_lanes(&self.b1[l.clone()], &self.b2[l.clone()], &self.bj[l]);
                nn.best1[i] = g1;
                nn.best2[i] = g2;
                nn.best_j[i] = gj;
            }
            for (j, cb) in nn.col_best[..nb].iter_mut().enumerate() {
                *cb = (self.cv[j], self.ci[j] as u32);
            }
        }
    }

    /// # Safety
    /// The CPU must have AVX2 and FMA; `packed` is [`super::pack`] of `nb` descriptors.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn nearest(a: &[f32], packed: &[f32], nb: usize, nn: &mut Nearest) {
        let na = a.len() / DESC_DIM;
        let panels = nb.div_ceil(PANEL);
        assert!(packed.len() >= panels * DESC_DIM * PANEL);
        assert!(nn.best1.len() >= na && nn.col_best.len() >= nb);
        let mut st = Lanes::new(na, panels);
        tiles!(tile, a, packed, na, nb, &mut st);
        st.finish(na, nb, nn);
    }

    /// # Safety
    /// The CPU must have AVX2 and FMA; `a` and `b` hold 128-component rows.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn nearest_i16(a: &RowsI16, b: &PackedI16, nn: &mut Nearest) {
        let (na, nb) = (a.rows(), b.rows());
        assert!(nn.best1.len() >= na && nn.col_best.len() >= nb);
        let mut st = Lanes::new(na, nb.div_ceil(PANEL));
        tiles!(tile_i16, a, b, na, nb, &mut st);
        st.finish(na, nb, nn);
    }

    /// Rows `i0..i0 + R` of a against panel `p`: 16 × R similarities, folded into the lanes.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn tile<const R: usize>(
        a: &[f32],
        packed: &[f32],
        nb: usize,
        i0: usize,
        p: usize,
        st: &mut Lanes,
    ) {
        assert!((i0 + R) * DESC_DIM <= a.len());
        assert!((p + 1) * DESC_DIM * PANEL <= packed.len());
        let ap = a.as_ptr().add(i0 * DESC_DIM);
        let bp = packed.as_ptr().add(p * DESC_DIM * PANEL);
        let mut acc = [[_mm256_setzero_ps(); 2]; R];
        for k in 0..DESC_DIM {
            // SAFETY: k < 128 and the asserts above bound every offset.
            let v0 = _mm256_loadu_ps(bp.add(k * PANEL));
            let v1 = _mm256_loadu_ps(bp.add(k * PANEL + 8));
            for (r, acc_r) in acc.iter_mut().enumerate() {
                let x = _mm256_broadcast_ss(&*ap.add(r * DESC_DIM + k));
                acc_r[0] = _mm256_fmadd_ps(x, v0, acc_r[0]);
                acc_r[1] = _mm256_fmadd_ps(x, v1, acc_r[1]);
            }
        }
        fold(&acc, nb, i0, p, st);
    }

    /// Quantised rows `i0..i0 + R` against packed block `p`: exact i32 dot products, scaled to
    /// similarities (one conversion and one multiply, as the portable path), folded into the lanes.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn tile_i16<const R: usize>(
        a: &RowsI16,
        packed: &PackedI16,
        nb: usize,
        i0: usize,
        p: usize,
        st: &mut Lanes,
    ) {
        let block = packed.block(p);
        assert!(block.len() >= PAIRS * PANEL * 2);
        let rows: [&[i16]; R] = std::array::from_fn(|r| a.row(i0 + r));
        assert!(rows.iter().all(|r| r.len() >= PAIRS * 2));
        let bp = block.as_ptr();
        let mut acc = [[_mm256_setzero_si256(); 2]; R];
        for t in 0..PAIRS {
            // SAFETY: t < 64 and the asserts above bound every offset.
            let v0 = _mm256_loadu_si256(bp.add(t * PANEL * 2).cast::<__m256i>());
            let v1 = _mm256_loadu_si256(bp.add(t * PANEL * 2 + 16).cast::<__m256i>());
            for (row, acc_r) in rows.iter().zip(acc.iter_mut()) {
                // Component pair t as one i32 (little-endian: component 2t in the low half).
                let av = _mm256_set1_epi32(row.as_ptr().add(2 * t).cast::<i32>().read_unaligned());
                acc_r[0] = _mm256_add_epi32(acc_r[0], _mm256_madd_epi16(av, v0));
                acc_r[1] = _mm256_add_epi32(acc_r[1], _mm256_madd_epi16(av, v1));
            }
        }
        let scale = _mm256_set1_ps(INV_SCALE2);
        let sims: [[__m256; 2]; R] = std::array::from_fn(|r| {
            [
                _mm256_mul_ps(_mm256_cvtepi32_ps(acc[r][0]), scale),
                _mm256_mul_ps(_mm256_cvtepi32_ps(acc[r][1]), scale),
            ]
        });
        fold(&sims, nb, i0, p, st);
    }

    /// One tile's similarities (rows `i0..i0 + R`, columns of panel `p`) into the row lanes and
    /// the column bests.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(super) unsafe fn fold<const R: usize>(
        acc: &[[__m256; 2]; R],
        nb: usize,
        i0: usize,
        p: usize,
        st: &mut Lanes,
    ) {
        assert!((i0 + R) * PANEL <= st.b1.len() && (p + 1) * PANEL <= st.cv.len());
        let j0 = p * PANEL;
        let min = _mm256_set1_ps(f32::MIN);
        for h in 0..2 {
            let jh = (j0 + 8 * h) as i32;
            let cols =
                _mm256_setr_epi32(jh, jh + 1, jh + 2, jh + 3, jh + 4, jh + 5, jh + 6, jh + 7);
            // Padding columns (j ≥ nb) take no part: their similarities become f32::MIN, which
            // no strict comparison lets in.
            let valid = _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(nb as i32), cols));
            // SAFETY: the assert above bounds the lane and column offsets.
            let cvp = st.cv.as_mut_ptr().add(j0 + 8 * h);
            let cip = st.ci.as_mut_ptr().add(j0 + 8 * h).cast::<__m256i>();
            let mut cv = _mm256_loadu_ps(cvp);
            let mut ci = _mm256_castsi256_ps(_mm256_loadu_si256(cip));
            for (r, acc_r) in acc.iter().enumerate() {
                let s: __m256 = _mm256_blendv_ps(min, acc_r[h], valid);
                let o = (i0 + r) * PANEL + 8 * h;
                let (p1, p2) = (st.b1.as_mut_ptr().add(o), st.b2.as_mut_ptr().add(o));
                let pj = st.bj.as_mut_ptr().add(o).cast::<__m256i>();
                let (o1, o2) = (_mm256_loadu_ps(p1), _mm256_loadu_ps(p2));
                let oj = _mm256_castsi256_ps(_mm256_loadu_si256(pj));
                let gt1 = _mm256_cmp_ps::<_CMP_GT_OQ>(s, o1);
                let gt2 = _mm256_cmp_ps::<_CMP_GT_OQ>(s, o2);
                let second = _mm256_blendv_ps(o2, s, gt2);
                _mm256_storeu_ps(p2, _mm256_blendv_ps(second, o1, gt1));
                _mm256_storeu_ps(p1, _mm256_blendv_ps(o1, s, gt1));
                let nj = _mm256_blendv_ps(oj, _mm256_castsi256_ps(cols), gt1);
                _mm256_storeu_si256(pj, _mm256_castps_si256(nj));
                // The column bests, rows in ascending order.
                let gc = _mm256_cmp_ps::<_CMP_GT_OQ>(s, cv);
                cv = _mm256_blendv_ps(cv, s, gc);
                let row = _mm256_castsi256_ps(_mm256_set1_epi32((i0 + r) as i32));
                ci = _mm256_blendv_ps(ci, row, gc);
            }
            _mm256_storeu_ps(cvp, cv);
            _mm256_storeu_si256(cip, _mm256_castps_si256(ci));
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
// Every access through the cast pointers is an unaligned load.
#[allow(clippy::cast_ptr_alignment)]
mod avx512;
