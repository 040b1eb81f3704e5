//! Descriptor matching: mutual nearest neighbours with Lowe's ratio test.

use crate::features::DESC_DIM;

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

/// Tentative matches `(index in a, index in b)` between two sets of unit descriptors, with their
/// ratio (lower = more distinctive), sorted by index in a.
pub fn match_descriptors(a: &[f32], b: &[f32], cfg: &MatchConfig) -> Vec<(u32, u32, f32)> {
    let (na, nb) = (a.len() / DESC_DIM, b.len() / DESC_DIM);
    if na == 0 || nb < 2 {
        return Vec::new();
    }
    // Best two similarities per row of a; best per column of b (for the mutual check). Four rows
    // of a share each load of a row of b (the same blocking as the patch search kernel).
    let mut row_best = vec![(f32::MIN, f32::MIN, 0u32); na];
    let mut col_best = vec![(f32::MIN, 0u32); nb];
    let mut update = |i: usize, j: usize, s: f32, row_best: &mut [(f32, f32, u32)]| {
        let rb = &mut row_best[i];
        if s > rb.0 {
            *rb = (s, rb.0, j as u32);
        } else if s > rb.1 {
            rb.1 = s;
        }
        if s > col_best[j].0 {
            col_best[j] = (s, i as u32);
        }
    };
    let mut i = 0;
    while i < na {
        let rows = (na - i).min(4);
        let q: Vec<&[f32]> = (0..4)
            .map(|r| &a[(i + r.min(rows - 1)) * DESC_DIM..(i + r.min(rows - 1) + 1) * DESC_DIM])
            .collect();
        for j in 0..nb {
            let d = &b[j * DESC_DIM..(j + 1) * DESC_DIM];
            let mut acc = [[0f32; 8]; 4];
            for c in 0..DESC_DIM / 8 {
                let o = c * 8;
                for k in 0..8 {
                    let v = d[o + k];
                    acc[0][k] += q[0][o + k] * v;
                    acc[1][k] += q[1][o + k] * v;
                    acc[2][k] += q[2][o + k] * v;
                    acc[3][k] += q[3][o + k] * v;
                }
            }
            for (r, ac) in acc.iter().enumerate().take(rows) {
                update(i + r, j, ac.iter().sum(), &mut row_best);
            }
        }
        i += rows;
    }
    let r2 = cfg.ratio * cfg.ratio;
    let mut out = Vec::new();
    for (i, &(s1, s2, j)) in row_best.iter().enumerate() {
        // Unit vectors: squared distance = 2 − 2 cos.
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

#[cfg(test)]
mod tests {
    use super::*;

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
