//! Descriptor matching: mutual nearest neighbours with Lowe's ratio test.

use crate::detect::DESC_DIM;

/// Matching settings.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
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

/// Tentative matches `(index in a, index in b)` between two sets of unit descriptors, with their
/// ratio (lower = more distinctive), sorted by index in a.
pub fn match_descriptors(a: &[f32], b: &[f32], cfg: &MatchConfig) -> Vec<(u32, u32, f32)> {
    match_gated(a, b, *cfg, None)
}

/// Which pairs of keypoints a two-view geometry allows: Sampson distance under a fundamental
/// matrix F (x_bᵀ F x_a = 0) of at most a threshold. Guided matching uses it to search each
/// keypoint's match along its epipolar line only, where the ratio test compares a few candidates
/// instead of the whole image: on a wide baseline that finds several times the inliers that
/// unguided matching followed by RANSAC keeps, and the mapper needs them for its first 3-D points.
pub struct EpipolarGate {
    /// Per keypoint of a: its epipolar line in b, F x_a (three components), and l₀² + l₁².
    lines_a: [Vec<f32>; 4],
    /// Per keypoint of b: x, y and the squared length of (Fᵀ x_b)₀,₁.
    points_b: Vec<[f32; 3]>,
    /// Squared threshold, pixels².
    t2: f32,
}

impl EpipolarGate {
    /// The gate of F (row-major, any scale) between keypoint positions `pa` of image a and `pb`
    /// of image b, admitting Sampson distances ≤ `threshold_px`.
    pub fn new(f: &[f64; 9], pa: &[[f32; 2]], pb: &[[f32; 2]], threshold_px: f64) -> Self {
        // Scale-free test; unit Frobenius norm keeps every product within f32's range.
        let n = f.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-300);
        let f: Vec<f64> = f.iter().map(|x| x / n).collect();
        let mut lines_a: [Vec<f32>; 4] = Default::default();
        for l in &mut lines_a {
            l.reserve(pa.len());
        }
        for p in pa {
            let (x, y) = (f64::from(p[0]), f64::from(p[1]));
            let l = [
                f[0] * x + f[1] * y + f[2],
                f[3] * x + f[4] * y + f[5],
                f[6] * x + f[7] * y + f[8],
            ];
            for (dst, v) in lines_a
                .iter_mut()
                .zip([l[0], l[1], l[2], l[0] * l[0] + l[1] * l[1]])
            {
                dst.push(v as f32);
            }
        }
        let points_b = pb
            .iter()
            .map(|p| {
                let (x, y) = (f64::from(p[0]), f64::from(p[1]));
                // Fᵀ x_b, first two components.
                let m0 = f[0] * x + f[3] * y + f[6];
                let m1 = f[1] * x + f[4] * y + f[7];
                [p[0], p[1], (m0 * m0 + m1 * m1) as f32]
            })
            .collect();
        EpipolarGate {
            lines_a,
            points_b,
            t2: (threshold_px * threshold_px) as f32,
        }
    }

    /// Sets the similarity of every disallowed pair in `col` (rows `start..` of a against
    /// keypoint `j` of b) to `f32::MIN`, which no comparison of the scan keeps.
    fn mask(&self, start: usize, j: usize, col: &mut [f32]) {
        let [x, y, m] = self.points_b[j];
        let end = start + col.len();
        let [l0, l1, l2, n] = [0, 1, 2, 3].map(|k| &self.lines_a[k][start..end]);
        for ((((s, &l0), &l1), &l2), &n) in col.iter_mut().zip(l0).zip(l1).zip(l2).zip(n) {
            let e = l0 * x + l1 * y + l2;
            *s = if e * e <= self.t2 * (n + m) {
                *s
            } else {
                f32::MIN
            };
        }
    }
}

/// Guided matching's bound on the best candidate's descriptor angle: 0.7 rad, COLMAP's
/// `max_distance` (cos 0.7 = 0.7648). A keypoint with a single candidate in its epipolar band
/// passes any ratio test; this keeps it from matching a descriptor that merely lies on the line.
pub const GUIDED_MIN_COS: f32 = 0.7648;

/// Guided matching: [`match_descriptors`] among the pairs `gate` allows only (best, second best
/// and the mutual check all within the allowed pairs). `gate` holds the keypoints of a and b in
/// the descriptors' order.
pub fn match_descriptors_guided(
    a: &[f32],
    b: &[f32],
    cfg: &MatchConfig,
    gate: &EpipolarGate,
) -> Vec<(u32, u32, f32)> {
    match_gated(a, b, *cfg, Some(gate))
}

fn match_gated(
    a: &[f32],
    b: &[f32],
    cfg: MatchConfig,
    gate: Option<&EpipolarGate>,
) -> Vec<(u32, u32, f32)> {
    let (na, nb) = (a.len() / DESC_DIM, b.len() / DESC_DIM);
    if na == 0 || nb < 2 {
        return Vec::new();
    }
    if let Some(g) = gate {
        assert!(
            g.lines_a[0].len() == na && g.points_b.len() == nb,
            "the gate's keypoints must be the descriptors'"
        );
    }
    // Best two similarities per row of a; best per column of b (for the mutual check). The
    // similarities come from one matrix product per block of rows of a (nalgebra's GEMM, AVX2/FMA
    // at run time): 2 048 × 2 048 descriptors are 0.5 G multiply-adds per pair.
    // Row bests as three flat arrays and a branch-free update per column: the compiler turns
    // the scan into vector compares and selects (it was 44 % of a run with 8 192 keypoints when
    // written as branches). Same strict `>` as the reference, so the same (first) index wins ties.
    let mut best1 = vec![f32::MIN; na];
    let mut best2 = vec![f32::MIN; na];
    let mut best_j = vec![0u32; na];
    let mut col_best = vec![(f32::MIN, 0u32); nb];
    let bt = nalgebra::DMatrixView::from_slice(b, DESC_DIM, nb); // column j = descriptor j of b
    for start in (0..na).step_by(MATCH_BLOCK) {
        let rows = MATCH_BLOCK.min(na - start);
        let blk = &a[start * DESC_DIM..(start + rows) * DESC_DIM];
        // Both operands contiguous column-major: nalgebra's small-matrix fallback (used when a
        // dimension is ≤ 5) mis-indexes strided views, so no row-major view is ever multiplied.
        let am = nalgebra::DMatrix::from_row_slice(rows, DESC_DIM, blk);
        let mut sims = am * bt; // rows × nb, column-major
        if let Some(g) = gate {
            for (j, col) in sims.as_mut_slice().chunks_exact_mut(rows).enumerate() {
                g.mask(start, j, col);
            }
        }
        let (b1, b2, bj) = (
            &mut best1[start..start + rows],
            &mut best2[start..start + rows],
            &mut best_j[start..start + rows],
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
            let cb = &mut col_best[j];
            if m > cb.0 {
                let r = col.iter().position(|&s| s == m).unwrap_or(0);
                *cb = (m, (start + r) as u32);
            }
        }
    }
    let r2 = cfg.ratio * cfg.ratio;
    let mut out = Vec::new();
    for (i, ((&s1, &s2), &j)) in best1.iter().zip(&best2).zip(&best_j).enumerate() {
        if s1 == f32::MIN || (gate.is_some() && s1 < GUIDED_MIN_COS) {
            continue; // guided: no allowed candidate, or the best is no likely match at all
        }
        // Unit vectors: squared distance = 2 − 2 cos. A single allowed candidate has no second
        // best (`f32::MIN`, an infinite distance) and passes the ratio test.
        let (d1, d2) = ((2.0 - 2.0 * s1).max(0.0), (2.0 - 2.0 * s2).max(1e-12));
        if d1 > r2 * d2 {
            continue;
        }
        if cfg.mutual && col_best[j as usize].1 != i as u32 {
            continue;
        }
        out.push((i as u32, j, (d1 / d2).sqrt()));
    }
    out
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
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let mut desc = |n: usize| -> Vec<f32> {
            (0..n)
                .flat_map(|_| {
                    let mut v: Vec<f32> =
                        (0..DESC_DIM).map(|_| rng.random_range(0.0..1.0)).collect();
                    let s = v.iter().map(|x| x * x).sum::<f32>().sqrt();
                    v.iter_mut().for_each(|x| *x /= s);
                    v
                })
                .collect()
        };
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

    /// Guided matching by brute force: for each row, the best and second best among the columns
    /// within the Sampson threshold (f64), the mutual check among the allowed rows.
    fn guided_reference(
        a: &[f32],
        b: &[f32],
        pa: &[[f32; 2]],
        pb: &[[f32; 2]],
        f: &[f64; 9],
        t: f64,
        cfg: MatchConfig,
    ) -> Vec<(u32, u32)> {
        let (na, nb) = (a.len() / DESC_DIM, b.len() / DESC_DIM);
        let ok = |i: usize, j: usize| {
            let (xa, ya) = (f64::from(pa[i][0]), f64::from(pa[i][1]));
            let (xb, yb) = (f64::from(pb[j][0]), f64::from(pb[j][1]));
            let l = [
                f[0] * xa + f[1] * ya + f[2],
                f[3] * xa + f[4] * ya + f[5],
                f[6] * xa + f[7] * ya + f[8],
            ];
            let m = [f[0] * xb + f[3] * yb + f[6], f[1] * xb + f[4] * yb + f[7]];
            let e = l[0] * xb + l[1] * yb + l[2];
            e * e <= t * t * (l[0] * l[0] + l[1] * l[1] + m[0] * m[0] + m[1] * m[1])
        };
        let sim = |i: usize, j: usize| {
            crate::kernels::dot(
                &a[i * DESC_DIM..(i + 1) * DESC_DIM],
                &b[j * DESC_DIM..(j + 1) * DESC_DIM],
            )
        };
        let r2 = cfg.ratio * cfg.ratio;
        let mut out = Vec::new();
        for i in 0..na {
            let mut c: Vec<(f32, usize)> = (0..nb)
                .filter(|&j| ok(i, j))
                .map(|j| (sim(i, j), j))
                .collect();
            c.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
            let Some(&(s1, j)) = c.first() else { continue };
            if s1 < GUIDED_MIN_COS {
                continue;
            }
            let d1 = (2.0 - 2.0 * s1).max(0.0);
            if let Some(&(s2, _)) = c.get(1) {
                if d1 > r2 * (2.0 - 2.0 * s2).max(1e-12) {
                    continue;
                }
            }
            let back = (0..na).filter(|&k| ok(k, j)).map(|k| (sim(k, j), k)).fold(
                (f32::MIN, usize::MAX),
                |acc, x| if x.0 > acc.0 { x } else { acc },
            );
            if !cfg.mutual || back.1 == i {
                out.push((i as u32, j as u32));
            }
        }
        out
    }

    #[test]
    fn guided_matching_finds_repeated_structure_along_the_epipolar_line() {
        use rand::{Rng, SeedableRng};
        // Horizontal epipolar lines (F = [e]ₓ with e = (1, 0, 0)): x_b matches x_a iff y_b = y_a.
        let f = [0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0];
        // 40 keypoints in a; b holds each one's copy on its row and a second copy 50 px lower:
        // unguided, the ratio test rejects every one of them.
        let n = 40;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut around = |u: &[f32], eps: f32| -> Vec<f32> {
            let w: Vec<f32> = u
                .iter()
                .map(|x| x + eps * rng.random_range(-1.0..1.0))
                .collect();
            let s = w.iter().map(|x| x * x).sum::<f32>().sqrt();
            w.iter().map(|x| x / s).collect()
        };
        let zero = vec![0.5f32; DESC_DIM];
        let originals: Vec<Vec<f32>> = (0..n).map(|_| around(&zero, 1.0)).collect();
        let pa: Vec<[f32; 2]> = (0..n).map(|i| [10.0 + i as f32, 5.0 * i as f32]).collect();
        let a: Vec<f32> = originals.concat();
        // Each copy slightly perturbed, in different directions: about equally far from the
        // original, so the best-to-second ratio is near 1.
        let mut pb = Vec::new();
        let mut b = Vec::new();
        for i in 0..n {
            let j = (i * 7) % n;
            pb.push([300.0 + j as f32, 5.0 * j as f32 + 0.5]);
            pb.push([300.0 + j as f32, 5.0 * j as f32 + 50.0]);
            b.extend(around(&originals[j], 0.02));
            b.extend(around(&originals[j], 0.02));
        }
        let cfg = MatchConfig::default();
        let unguided = match_descriptors(&a, &b, &cfg);
        assert!(
            unguided.is_empty(),
            "the ratio test rejects the twins: {unguided:?}"
        );
        let gate = EpipolarGate::new(&f, &pa, &pb, 1.0);
        let m = match_descriptors_guided(&a, &b, &cfg, &gate);
        assert_eq!(m.len(), n);
        for &(i, j, _) in &m {
            assert_eq!(j % 2, 0, "the copy on the epipolar line, not its twin");
            assert_eq!((j as usize / 2 * 7) % n, i as usize);
        }
        // Sampson distance of a copy 0.5 px below its line: 0.5 / √2 ≈ 0.35 px. The twins 50 px
        // lower lie exactly on other keypoints' lines, alone there, with unrelated descriptors.
        let tight = EpipolarGate::new(&f, &pa, &pb, 0.3);
        assert!(match_descriptors_guided(&a, &b, &cfg, &tight).is_empty());
    }

    #[test]
    fn guided_matching_equals_the_brute_force_reference() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut desc = |n: usize| -> Vec<f32> {
            (0..n)
                .flat_map(|_| {
                    let mut v: Vec<f32> =
                        (0..DESC_DIM).map(|_| rng.random_range(0.0..1.0)).collect();
                    let s = v.iter().map(|x| x * x).sum::<f32>().sqrt();
                    v.iter_mut().for_each(|x| *x /= s);
                    v
                })
                .collect()
        };
        let (na, nb) = (300, 260);
        let a = desc(na);
        let mut b = desc(nb);
        for k in 0..80 {
            for d in 0..DESC_DIM {
                b[k * DESC_DIM + d] = a[(k * 3) * DESC_DIM + d] * 0.99 + 0.01 / 16.0;
            }
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        let mut pts = |n: usize| -> Vec<[f32; 2]> {
            (0..n)
                .map(|_| [rng.random_range(0.0..1000.0), rng.random_range(0.0..800.0)])
                .collect()
        };
        let (pa, pb) = (pts(na), pts(nb));
        // A general rank-2 F: [e]ₓ R for some rotation-like matrix, in pixel scale.
        let f = [1e-6, -2e-5, 3e-3, 2.2e-5, 1e-6, -1.1e-2, -4e-3, 1.2e-2, 1.0];
        for t in [2.0, 20.0, 200.0] {
            for mutual in [true, false] {
                let cfg = MatchConfig { ratio: 0.8, mutual };
                let gate = EpipolarGate::new(&f, &pa, &pb, t);
                let fast: Vec<(u32, u32)> = match_descriptors_guided(&a, &b, &cfg, &gate)
                    .into_iter()
                    .map(|m| (m.0, m.1))
                    .collect();
                let slow = guided_reference(&a, &b, &pa, &pb, &f, t, cfg);
                assert_eq!(fast, slow, "threshold {t}, mutual {mutual}");
                if t >= 200.0 {
                    assert!(!fast.is_empty());
                }
            }
        }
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
