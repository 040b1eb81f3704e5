//! Descriptor matching: mutual nearest neighbours with Lowe's ratio test.

use crate::detect::DESC_DIM;

mod fused;

use crate::kernels::{PackedI16, RowsI16};
pub use fused::{F32Kernel, I16Kernel};

/// Matching settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MatchConfig {
    /// Lowe ratio on descriptor distances (best / second best). Default 0.8.
    pub ratio: f32,
    /// Keep only mutual nearest neighbours. Default true.
    pub mutual: bool,
}

impl Default for MatchConfig {
    fn default() -> Self {
        MatchConfig {
            ratio: 0.8,
            mutual: true,
        }
    }
}

/// Rows of `a` per matrix product (256 × 2 048 similarities = 2 MB).
const MATCH_BLOCK: usize = 256;

/// nalgebra multiplies a matrix with a dimension up to this without matrixmultiply (by
/// matrix-vector products, other rounding).
const SMALL_DIM: usize = 5;

/// Tentative matches `(index in a, index in b)` between two sets of unit descriptors, with their
/// ratio (lower = more distinctive), sorted by index in a.
pub fn match_descriptors(a: &[f32], b: &[f32], cfg: &MatchConfig) -> Vec<(u32, u32, f32)> {
    Nearest::of(a, b).matches(cfg)
}

/// Each descriptor of a's two best similarities in b and each of b's best in a: everything the
/// ratio test and the mutual check read, so that matchings of one pair at several ratios (a
/// decision and a looser re-matching) share one matrix product.
#[derive(Debug, Clone, Default)]
pub struct Nearest {
    best1: Vec<f32>,
    best2: Vec<f32>,
    best_j: Vec<u32>,
    col_best: Vec<(f32, u32)>,
}

impl Nearest {
    /// The nearest neighbours of `a`'s descriptors in `b` and of `b`'s in `a`.
    ///
    /// With AVX2 and FMA, one fused pass ([`fused`], AVX-512 tiles where the CPU has them): each
    /// tile of similarities updates the bests while it is still in registers, so the similarity
    /// matrix is never written (the scan
    /// of the written product and nalgebra's packing were 29 % of `--colmap-db`). The bits are
    /// [`Nearest::of_gemm`]'s: every similarity is the same FMA chain over the 128 components
    /// from zero (matrixmultiply's FMA kernels'), and the bests are merged with the same strict
    /// comparisons. Rows that nalgebra multiplies without matrixmultiply (a last block of
    /// ≤ 5 rows, or ≤ 5 columns) still go through it, for the same reason.
    pub fn of(a: &[f32], b: &[f32]) -> Self {
        Nearest::of_with(F32Kernel::best(), a, b)
    }

    /// [`Nearest::of`] through one fused `kernel` of [`F32Kernel::available`] (benchmarks and
    /// tests put them side by side; every one gives the same bits).
    pub fn of_on(kernel: F32Kernel, a: &[f32], b: &[f32]) -> Self {
        Nearest::of_with(Some(kernel), a, b)
    }

    fn of_with(kernel: Option<F32Kernel>, a: &[f32], b: &[f32]) -> Self {
        let (na, nb) = (a.len() / DESC_DIM, b.len() / DESC_DIM);
        if na == 0 || nb < 2 {
            return Nearest::default();
        }
        let mut nn = Nearest::empty(na, nb);
        let tail = na % MATCH_BLOCK;
        let fusable = if tail > 0 && tail <= SMALL_DIM {
            na - tail
        } else {
            na
        };
        let done = match kernel {
            Some(k) if nb > SMALL_DIM && fusable > 0 => {
                fused::rows_on(k, a, b, fusable, &mut nn);
                fusable
            }
            _ => 0,
        };
        for start in (done..na).step_by(MATCH_BLOCK) {
            nn.gemm_block(a, b, start);
        }
        nn
    }

    /// The nearest neighbours from descriptors quantised to 16 bits: exact integer dot products
    /// (AVX2's `vpmaddwd`, or AVX-512 VNNI's `vpdpwssd` where the CPU has it), then one
    /// conversion and scale per similarity, so every CPU gives the same bits.
    ///
    /// For the dense matchings of an exported edge (8 192 × 8 192 descriptors: `--colmap-db` and
    /// `--database` spend most of their time there, at the f32 FMA limit with [`Nearest::of`]).
    /// Each similarity is within about 3·10⁻⁴ of the f32 one (the bound of
    /// [`crate::kernels::i16_error_bound`], typically 10⁻⁵), so only near-ties can change;
    /// decisions stay on [`Nearest::of`].
    pub fn of_quantised(a: &[f32], b: &[f32]) -> Self {
        Nearest::of_quantised_on(I16Kernel::best(), a, b)
    }

    /// [`Nearest::of_quantised`] through one `kernel` of [`I16Kernel::available`] (benchmarks
    /// and tests put them side by side; every one gives the same bits).
    pub fn of_quantised_on(kernel: I16Kernel, a: &[f32], b: &[f32]) -> Self {
        let (na, nb) = (a.len() / DESC_DIM, b.len() / DESC_DIM);
        if na == 0 || nb < 2 {
            return Nearest::default();
        }
        let mut nn = Nearest::empty(na, nb);
        let (mut qa, mut qb) = (RowsI16::new(), PackedI16::new());
        qa.quantise(a, DESC_DIM);
        qb.pack(b, DESC_DIM);
        fused::rows_i16_on(kernel, &qa, &qb, &mut nn);
        nn
    }

    /// The same bests from nalgebra's GEMM, block by block: the path on CPUs without AVX2 and
    /// FMA, and the baseline `vop-bench hot` times [`Nearest::of`] against.
    pub fn of_gemm(a: &[f32], b: &[f32]) -> Self {
        let (na, nb) = (a.len() / DESC_DIM, b.len() / DESC_DIM);
        if na == 0 || nb < 2 {
            return Nearest::default();
        }
        let mut nn = Nearest::empty(na, nb);
        for start in (0..na).step_by(MATCH_BLOCK) {
            nn.gemm_block(a, b, start);
        }
        nn
    }

    fn empty(na: usize, nb: usize) -> Self {
        Nearest {
            best1: vec![f32::MIN; na],
            best2: vec![f32::MIN; na],
            best_j: vec![0u32; na],
            col_best: vec![(f32::MIN, 0u32); nb],
        }
    }

    /// Rows `start..start + MATCH_BLOCK` (at most) of `a` against all of `b`: best two
    /// similarities per row of a, best per column of b (for the mutual check), from one matrix
    /// product (nalgebra's GEMM, AVX2/FMA at run time). Row bests as three flat arrays and a
    /// branch-free update per column: the compiler turns the scan into vector compares and
    /// selects (it was 44 % of a run with 8 192 keypoints when written as branches). Same strict
    /// `>` as the reference, so the same (first) index wins ties.
    fn gemm_block(&mut self, a: &[f32], b: &[f32], start: usize) {
        let (na, nb) = (a.len() / DESC_DIM, b.len() / DESC_DIM);
        let bt = nalgebra::DMatrixView::from_slice(b, DESC_DIM, nb); // column j = descriptor j of b
        let rows = MATCH_BLOCK.min(na - start);
        let blk = &a[start * DESC_DIM..(start + rows) * DESC_DIM];
        // Both operands contiguous column-major: nalgebra's small-matrix fallback (used when
        // a dimension is ≤ 5) mis-indexes strided views, so no row-major view is multiplied.
        let am = nalgebra::DMatrix::from_row_slice(rows, DESC_DIM, blk);
        let sims = am * bt; // rows × nb, column-major
        let (b1, b2, bj) = (
            &mut self.best1[start..start + rows],
            &mut self.best2[start..start + rows],
            &mut self.best_j[start..start + rows],
        );
        for (j, col) in sims.as_slice().chunks_exact(rows).enumerate() {
            let ju = j as u32;
            for (((&s, o1), o2), oj) in col
                .iter()
                .zip(b1.iter_mut())
                .zip(b2.iter_mut())
                .zip(bj.iter_mut())
            {
                let gt1 = s > *o1;
                let second = if s > *o2 { s } else { *o2 };
                *o2 = if gt1 { *o1 } else { second };
                *oj = if gt1 { ju } else { *oj };
                *o1 = if gt1 { s } else { *o1 };
            }
            let m = column_max(col);
            let cb = &mut self.col_best[j];
            if m > cb.0 {
                let r = col.iter().position(|&s| s == m).unwrap_or(0);
                *cb = (m, (start + r) as u32);
            }
        }
    }

    /// Each row of a's most similar row of b (the first among equals).
    pub fn best(&self) -> &[u32] {
        &self.best_j
    }

    /// The matches passing `cfg`'s ratio test (and mutual check), with their ratios, by index
    /// in a.
    pub fn matches(&self, cfg: &MatchConfig) -> Vec<(u32, u32, f32)> {
        let r2 = cfg.ratio * cfg.ratio;
        let mut out = Vec::new();
        for (i, ((&s1, &s2), &j)) in self
            .best1
            .iter()
            .zip(&self.best2)
            .zip(&self.best_j)
            .enumerate()
        {
            // Unit vectors: squared distance = 2 − 2 cos.
            let (d1, d2) = ((2.0 - 2.0 * s1).max(0.0), (2.0 - 2.0 * s2).max(1e-12));
            if d1 > r2 * d2 {
                continue;
            }
            if cfg.mutual && self.col_best[j as usize].1 != i as u32 {
                continue;
            }
            out.push((i as u32, j, (d1 / d2).sqrt()));
        }
        out
    }
}

/// Largest value of `v` (`f32::MIN` when empty), in eight lanes the compiler vectorises.
fn column_max(v: &[f32]) -> f32 {
    let mut lanes = [f32::MIN; 8];
    let chunks = v.chunks_exact(8);
    let tail = chunks.remainder();
    for c in chunks {
        for (l, &x) in lanes.iter_mut().zip(c) {
            *l = if x > *l { x } else { *l };
        }
    }
    let mut m = f32::MIN;
    for &x in lanes.iter().chain(tail) {
        m = if x > m { x } else { m };
    }
    m
}

/// The same matching by plain double loop over dot products: the obviously-correct reference for
/// tests and the baseline that `vop-bench hot` times the GEMM path against.
pub fn match_descriptors_reference(
    a: &[f32],
    b: &[f32],
    cfg: &MatchConfig,
) -> Vec<(u32, u32, f32)> {
    let (na, nb) = (a.len() / DESC_DIM, b.len() / DESC_DIM);
    if na == 0 || nb < 2 {
        return Vec::new();
    }
    let sim = |i: usize, j: usize| {
        crate::kernels::dot(
            &a[i * DESC_DIM..(i + 1) * DESC_DIM],
            &b[j * DESC_DIM..(j + 1) * DESC_DIM],
        )
    };
    let best_in_b = |i: usize| {
        let mut s: Vec<(f32, usize)> = (0..nb).map(|j| (sim(i, j), j)).collect();
        s.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
        (s[0], s[1].0)
    };
    let best_in_a = |j: usize| {
        (0..na)
            .map(|i| (sim(i, j), i))
            .fold((f32::MIN, 0), |acc, x| if x.0 > acc.0 { x } else { acc })
            .1
    };
    let r2 = cfg.ratio * cfg.ratio;
    (0..na)
        .filter_map(|i| {
            let ((s1, j), s2) = best_in_b(i);
            let (d1, d2) = ((2.0 - 2.0 * s1).max(0.0), (2.0 - 2.0 * s2).max(1e-12));
            let ok = d1 <= r2 * d2 && (!cfg.mutual || best_in_a(j) == i);
            ok.then(|| (i as u32, j as u32, (d1 / d2).sqrt()))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiny_sets_take_the_small_matrix_path_and_still_agree() {
        // ≤ 5 rows in a block is nalgebra's non-BLAS path (a stride bug there once corrupted the
        // heap with row-major views).
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut random_unit = || -> Vec<f32> {
            let mut v: Vec<f32> = (0..DESC_DIM).map(|_| rng.random_range(0.0..1.0)).collect();
            let s = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.iter_mut().for_each(|x| *x /= s);
            v
        };
        for (na, nb) in [(1, 2), (3, 7), (5, 5), (6, 3), (257, 4)] {
            let a: Vec<Vec<f32>> = (0..na).map(|_| random_unit()).collect();
            // A permutation of a's descriptors where they exist, unrelated ones after.
            let b: Vec<f32> = (0..nb)
                .flat_map(|j| {
                    if j < na {
                        a[(j * 7 + 1) % na].clone()
                    } else {
                        random_unit()
                    }
                })
                .collect();
            let a: Vec<f32> = a.concat();
            let cfg = MatchConfig::default();
            let fast = match_descriptors(&a, &b, &cfg);
            let slow = match_descriptors_reference(&a, &b, &cfg);
            let key = |m: &[(u32, u32, f32)]| m.iter().map(|x| (x.0, x.1)).collect::<Vec<_>>();
            assert_eq!(key(&fast), key(&slow), "{na} × {nb}: {fast:?} vs {slow:?}");
            assert_eq!(
                fast.len(),
                na.min(nb),
                "{na} × {nb}: every copy matches back"
            );
        }
    }

    #[test]
    fn gemm_matching_equals_the_reference_on_random_descriptors() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let mut desc = |n: usize| random_units(n, &mut rng);
        // 300 rows: one full block of 256 and a partial one.
        let a = desc(300);
        let mut b = desc(200);
        // Plant 50 near-copies so that some matches pass the ratio test.
        for k in 0..50 {
            for d in 0..DESC_DIM {
                b[k * DESC_DIM + d] =
                    a[(k * 5) * DESC_DIM + d] * 0.999 + 0.001 / (DESC_DIM as f32).sqrt();
            }
        }
        let cfg = MatchConfig::default();
        let fast = match_descriptors(&a, &b, &cfg);
        let slow = match_descriptors_reference(&a, &b, &cfg);
        assert!(fast.len() >= 50, "{} matches", fast.len());
        assert_eq!(fast.len(), slow.len());
        for (x, y) in fast.iter().zip(&slow) {
            assert_eq!((x.0, x.1), (y.0, y.1));
            assert!((x.2 - y.2).abs() < 1e-3);
        }
    }

    #[test]
    fn the_fused_pass_keeps_the_gemm_bits() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut desc = |n: usize| random_units(n, &mut rng);
        // Tails of a past 256-row blocks (≤ 5 rows: nalgebra's own path; more: the fused one),
        // b with ≤ 5 columns, partial panels and chunks, and repeated descriptors (ties).
        for (na, nb) in [
            (7, 3),
            (300, 5),
            (261, 600),
            (262, 17),
            (512, 513),
            (1031, 2050),
        ] {
            let a = desc(na);
            let mut b = desc(nb);
            plant_copies(&a, &mut b);
            if nb > 10 {
                // The same column twice: equal similarities in one row, the first must win.
                let (x, y) = b.split_at_mut(9 * DESC_DIM);
                y[..DESC_DIM].copy_from_slice(&x[..DESC_DIM]);
            }
            let (f, g) = (Nearest::of(&a, &b), Nearest::of_gemm(&a, &b));
            assert_eq!(bits(&f), bits(&g), "{na} × {nb}");
            // Every fused kernel this CPU runs, not only the one `of` picks.
            for k in F32Kernel::available() {
                assert_eq!(
                    bits(&Nearest::of_on(k, &a, &b)),
                    bits(&g),
                    "{k:?}: {na} × {nb}"
                );
            }
        }
    }

    #[test]
    fn quantised_nearest_is_the_same_on_every_path_and_close_to_f32() {
        use crate::kernels::{PackedI16, RowsI16};
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        let mut desc = |n: usize| random_units(n, &mut rng);
        for (na, nb) in [(1, 2), (7, 3), (300, 37), (1031, 600)] {
            let a = desc(na);
            let mut b = desc(nb);
            // Copies (ties and true matches) in every third column.
            plant_copies(&a, &mut b);
            let fast = Nearest::of_quantised(&a, &b);
            let (mut qa, mut qb) = (RowsI16::new(), PackedI16::new());
            qa.quantise(&a, DESC_DIM);
            qb.pack(&b, DESC_DIM);
            let mut slow = Nearest::empty(na, nb);
            fused::rows_i16_portable(&qa, &qb, &mut slow);
            assert_eq!(bits(&fast), bits(&slow), "{na} × {nb}");
            // Every kernel this CPU runs, not only the one `of_quantised` picks.
            for k in I16Kernel::available() {
                let nn = Nearest::of_quantised_on(k, &a, &b);
                assert_eq!(bits(&nn), bits(&slow), "{k:?}: {na} × {nb}");
            }
            let f32_nn = Nearest::of(&a, &b);
            for (x, y) in fast.best1.iter().zip(&f32_nn.best1) {
                assert!((x - y).abs() < 3e-4, "{na} × {nb}: {x} against {y}");
            }
            let cfg = MatchConfig::default();
            let (q, f) = (fast.matches(&cfg), f32_nn.matches(&cfg));
            let key = |m: &[(u32, u32, f32)]| m.iter().map(|x| (x.0, x.1)).collect::<Vec<_>>();
            assert_eq!(
                key(&q),
                key(&f),
                "{na} × {nb}: the copies match back either way"
            );
        }
    }

    /// Copies of a's rows into every third row of b (true matches, and ties where a row is
    /// copied twice).
    fn plant_copies(a: &[f32], b: &mut [f32]) {
        let (na, nb) = (a.len() / DESC_DIM, b.len() / DESC_DIM);
        for j in (0..nb).step_by(3) {
            let i = (j * 7) % na;
            b[j * DESC_DIM..(j + 1) * DESC_DIM]
                .copy_from_slice(&a[i * DESC_DIM..(i + 1) * DESC_DIM]);
        }
    }

    /// Everything a [`Nearest`] holds, as bits.
    #[allow(clippy::type_complexity)]
    fn bits(n: &Nearest) -> (Vec<u32>, Vec<u32>, Vec<u32>, Vec<(u32, u32)>) {
        (
            n.best1.iter().map(|x| x.to_bits()).collect(),
            n.best2.iter().map(|x| x.to_bits()).collect(),
            n.best_j.clone(),
            n.col_best.iter().map(|c| (c.0.to_bits(), c.1)).collect(),
        )
    }

    /// `n` unit descriptors with components uniform in [0, 1) before normalisation.
    fn random_units(n: usize, rng: &mut impl rand::Rng) -> Vec<f32> {
        (0..n)
            .flat_map(|_| {
                let mut v: Vec<f32> = (0..DESC_DIM).map(|_| rng.random_range(0.0..1.0)).collect();
                let s = v.iter().map(|x| x * x).sum::<f32>().sqrt();
                v.iter_mut().for_each(|x| *x /= s);
                v
            })
            .collect()
    }

    fn unit(seed: usize) -> Vec<f32> {
        let mut v: Vec<f32> = (0..DESC_DIM)
            .map(|k| (((k + 1) * (seed + 3) * 7919) % 101) as f32)
            .collect();
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter_mut().for_each(|x| *x /= n);
        v
    }

    #[test]
    fn permuted_descriptors_match_back() {
        let a: Vec<f32> = (0..20).flat_map(unit).collect();
        let perm: Vec<usize> = (0..20).map(|i| (i * 7) % 20).collect();
        let b: Vec<f32> = perm.iter().flat_map(|&i| unit(i)).collect();
        let m = match_descriptors(&a, &b, &MatchConfig::default());
        assert_eq!(m.len(), 20);
        for (i, j, _) in m {
            assert_eq!(perm[j as usize], i as usize);
        }
    }
}
