//! Two-view geometry: the normalised 8-point fundamental matrix (Hartley), rank-2 enforcement,
//! Sampson distance, and the essential matrix from F and known focal lengths.

use nalgebra::{Matrix3, SMatrix, Vector3};

/// A 3×3 fundamental matrix, x_bᵀ F x_a = 0 for pixel coordinates.
pub type Fundamental = Matrix3<f64>;

/// Hartley normalisation: centroid to the origin, mean distance √2.
fn normaliser(pts: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    let n = pts.len() as f64;
    let (mx, my) = pts.iter().fold((0.0, 0.0), |a, p| (a.0 + p[0], a.1 + p[1]));
    let (mx, my) = (mx / n, my / n);
    let md = pts
        .iter()
        .map(|p| ((p[0] - mx).powi(2) + (p[1] - my).powi(2)).sqrt())
        .sum::<f64>()
        / n;
    if md < 1e-9 {
        return None; // all points coincide
    }
    let s = std::f64::consts::SQRT_2 / md;
    Some(Matrix3::new(
        s,
        0.0,
        -s * mx,
        0.0,
        s,
        -s * my,
        0.0,
        0.0,
        1.0,
    ))
}

/// One epipolar constraint x_bᵀ M x_a = 0 as a row over M's entries (row-major).
#[inline]
pub(crate) fn epipolar_row(pa: [f64; 2], pb: [f64; 2]) -> [f64; 9] {
    [
        pb[0] * pa[0],
        pb[0] * pa[1],
        pb[0],
        pb[1] * pa[0],
        pb[1] * pa[1],
        pb[1],
        pa[0],
        pa[1],
        1.0,
    ]
}

/// The 3 × 3 matrix M minimising Σ (rowᵀ m)² with ‖m‖ = 1: the eigenvector of the smallest
/// eigenvalue of AᵀA (A stacks the rows).
pub(crate) fn least_squares_null(rows: impl Iterator<Item = [f64; 9]>) -> Option<Matrix3<f64>> {
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for row in rows {
        for i in 0..9 {
            for j in i..9 {
                ata[(i, j)] += row[i] * row[j];
            }
        }
    }
    for i in 0..9 {
        for j in 0..i {
            ata[(i, j)] = ata[(j, i)];
        }
    }
    let eig = ata.symmetric_eigen();
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))?;
    let v = eig.eigenvectors.column(k);
    Some(Matrix3::new(
        v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8],
    ))
}

fn normalised(t: &Matrix3<f64>, p: [f64; 2]) -> [f64; 2] {
    let v = t * Vector3::new(p[0], p[1], 1.0);
    [v[0], v[1]]
}

/// Least-squares F from ≥ 8 correspondences (normalised 8-point, rank 2 enforced).
/// Returns `None` for degenerate input (too few points, all points identical).
pub fn eight_point(a: &[[f64; 2]], b: &[[f64; 2]]) -> Option<Fundamental> {
    if a.len() < 8 || a.len() != b.len() {
        return None;
    }
    let (ta, tb) = (normaliser(a)?, normaliser(b)?);
    let f = least_squares_null(
        a.iter()
            .zip(b)
            .map(|(p, q)| epipolar_row(normalised(&ta, *p), normalised(&tb, *q))),
    )?;
    denormalise_rank2(f, &ta, &tb)
}

/// F from exactly 8 correspondences, fast path for RANSAC hypotheses: the null vector of the
/// normalised 8 × 9 system by Gaussian elimination with partial pivoting (no eigen-decomposition),
/// then rank 2 enforced. `None` when the sample is degenerate.
pub fn eight_point_minimal(a: &[[f64; 2]; 8], b: &[[f64; 2]; 8]) -> Option<Fundamental> {
    let (ta, tb) = (normaliser(a)?, normaliser(b)?);
    let m: [[f64; 9]; 8] =
        std::array::from_fn(|k| epipolar_row(normalised(&ta, a[k]), normalised(&tb, b[k])));
    // Rank < 8 (or f9 = 0) gives `None`: let the next sample try.
    let v = null_vector::<8, 9>(m)?;
    let f = Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8]);
    denormalise_rank2(f, &ta, &tb)
}

/// Null vector of an n × (n+1) system by Gaussian elimination with partial pivoting, the last
/// unknown fixed to 1. `None` when the leading n × n block is (numerically) singular.
pub(crate) fn null_vector<const N: usize, const M: usize>(
    mut m: [[f64; M]; N],
) -> Option<[f64; M]> {
    debug_assert_eq!(M, N + 1);
    for c in 0..N {
        let piv = (c..N).max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))?;
        if m[piv][c].abs() < 1e-12 {
            return None;
        }
        m.swap(c, piv);
        let pivot = m[c];
        for row in m.iter_mut().skip(c + 1) {
            let f = row[c] / pivot[c];
            if f != 0.0 {
                for (x, p) in row[c..].iter_mut().zip(&pivot[c..]) {
                    *x -= f * p;
                }
            }
        }
    }
    let mut v = [0.0; M];
    v[N] = 1.0;
    for c in (0..N).rev() {
        let s: f64 = (c + 1..M).map(|k| m[c][k] * v[k]).sum();
        v[c] = -s / m[c][c];
    }
    Some(v)
}

/// Enforces rank 2 on a normalised F and undoes the normalisations; unit Frobenius norm.
fn denormalise_rank2(f: Matrix3<f64>, ta: &Matrix3<f64>, tb: &Matrix3<f64>) -> Option<Fundamental> {
    let svd = f.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut s = svd.singular_values;
    if s[0] <= 1e-12 {
        return None;
    }
    // nalgebra sorts singular values in descending order.
    s[2] = 0.0;
    let f2 = u * Matrix3::from_diagonal(&s) * vt;
    let f = tb.transpose() * f2 * ta;
    let n = f.norm();
    if !n.is_finite() || n < 1e-15 {
        return None;
    }
    Some(f / n)
}

/// Squared Sampson distance (pixels²) of the correspondence (a, b) under F.
#[inline]
pub fn sampson_sq(f: &Fundamental, a: [f64; 2], b: [f64; 2]) -> f64 {
    let xa = Vector3::new(a[0], a[1], 1.0);
    let xb = Vector3::new(b[0], b[1], 1.0);
    let fa = f * xa;
    let ftb = f.transpose() * xb;
    let e = xb.dot(&fa);
    let d = fa[0] * fa[0] + fa[1] * fa[1] + ftb[0] * ftb[0] + ftb[1] * ftb[1];
    if d <= 1e-300 {
        return f64::INFINITY;
    }
    e * e / d
}

/// Essential matrix from F and the calibration matrices: E = K_bᵀ F K_a.
pub fn essential_from_fundamental(
    f: &Fundamental,
    ka: &Matrix3<f64>,
    kb: &Matrix3<f64>,
) -> Matrix3<f64> {
    let e = kb.transpose() * f * ka;
    let svd = e.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(vt)) => {
            let s = (svd.singular_values[0] + svd.singular_values[1]) / 2.0;
            u * Matrix3::from_diagonal(&Vector3::new(s, s, 0.0)) * vt
        }
        _ => e,
    }
}

/// Simple pinhole calibration with the principal point at the image centre.
pub fn calibration(focal_px: f64, width: u32, height: u32) -> Matrix3<f64> {
    Matrix3::new(
        focal_px,
        0.0,
        f64::from(width) / 2.0,
        0.0,
        focal_px,
        f64::from(height) / 2.0,
        0.0,
        0.0,
        1.0,
    )
}
