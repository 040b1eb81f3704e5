//! Two-view geometry: the normalised 7- and 8-point fundamental matrix (Hartley), rank-2 enforcement,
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

/// Basis of the null space of an R × 9 system (F = 9 − R vectors), by Gauss–Jordan elimination
/// with full pivoting: Q = [I | B] (columns permuted) → basis [−B; I]. `None` when the rows are
/// (numerically) dependent.
pub(crate) fn null_space_9<const R: usize, const F: usize>(
    mut q: [[f64; 9]; R],
) -> Option<[[f64; 9]; F]> {
    debug_assert_eq!(R + F, 9);
    let mut perm: [usize; 9] = std::array::from_fn(|i| i);
    for c in 0..R {
        let (mut pr, mut pc, mut best) = (c, c, 0.0);
        for (r, row) in q.iter().enumerate().skip(c) {
            for (k, v) in row.iter().enumerate().skip(c) {
                if v.abs() > best {
                    (pr, pc, best) = (r, k, v.abs());
                }
            }
        }
        if best < 1e-12 {
            return None;
        }
        q.swap(c, pr);
        for row in &mut q {
            row.swap(c, pc);
        }
        perm.swap(c, pc);
        let d = q[c][c];
        for x in &mut q[c] {
            *x /= d;
        }
        let pivot = q[c];
        for (r, row) in q.iter_mut().enumerate() {
            if r != c && row[c] != 0.0 {
                let f = row[c];
                for (x, p) in row.iter_mut().zip(&pivot) {
                    *x -= f * p;
                }
            }
        }
    }
    // Basis vector j (free column R + j): entry perm[R + j] = 1, entries perm[i] = −q[i][R + j].
    Some(std::array::from_fn(|j| {
        let mut v = [0.0; 9];
        v[perm[R + j]] = 1.0;
        for i in 0..R {
            v[perm[i]] = -q[i][R + j];
        }
        v
    }))
}

/// F from exactly 7 correspondences (Hartley & Zisserman 11.1.2): the 2-dimensional null space
/// F₁, F₂ of the normalised 7 × 9 system, then det(F₂ + α(F₁ − F₂)) = 0, a cubic in α: up to three
/// fundamental matrices. Seven points instead of eight make an all-inlier sample 1/w times likelier.
pub fn seven_point(a: &[[f64; 2]; 7], b: &[[f64; 2]; 7]) -> Vec<Fundamental> {
    let (Some(ta), Some(tb)) = (normaliser(a), normaliser(b)) else {
        return Vec::new();
    };
    let rows: [[f64; 9]; 7] =
        std::array::from_fn(|k| epipolar_row(normalised(&ta, a[k]), normalised(&tb, b[k])));
    let Some([v1, v2]) = null_space_9::<7, 2>(rows) else {
        return Vec::new();
    };
    let f1 = Matrix3::from_row_slice(&v1);
    let f2 = Matrix3::from_row_slice(&v2);
    let d = f1 - f2;
    // det(F₂ + αD) = c₃α³ + c₂α² + c₁α + c₀, from its values at α = 0, 1, −1, 2.
    let p = |x: f64| (f2 + d * x).determinant();
    let (p0, p1, pm1, p2) = (p(0.0), p(1.0), p(-1.0), p(2.0));
    let c0 = p0;
    let c2 = (p1 + pm1) / 2.0 - c0;
    let odd = (p1 - pm1) / 2.0; // c₁ + c₃
    let c3 = (p2 - c0 - 4.0 * c2 - 2.0 * odd) / 6.0;
    let c1 = odd - c3;
    real_cubic_roots(c3, c2, c1, c0)
        .into_iter()
        .filter_map(|x| denormalise_rank2(f2 + d * x, &ta, &tb))
        .collect()
}

/// Real roots of c₃x³ + c₂x² + c₁x + c₀ (eigenvalues of the companion matrix; lower degrees when
/// the leading coefficients vanish).
fn real_cubic_roots(c3: f64, c2: f64, c1: f64, c0: f64) -> Vec<f64> {
    let scale = c3.abs().max(c2.abs()).max(c1.abs()).max(c0.abs());
    if !(scale.is_finite() && scale > 0.0) {
        return Vec::new();
    }
    if c3.abs() > 1e-12 * scale {
        let m = Matrix3::new(-c2 / c3, -c1 / c3, -c0 / c3, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
        let Some(schur) = nalgebra::Schur::try_new(m, 1e-14, 200) else {
            return Vec::new();
        };
        schur
            .complex_eigenvalues()
            .iter()
            .filter(|z| z.im.abs() <= 1e-8 * (1.0 + z.re.abs()))
            .map(|z| z.re)
            .collect()
    } else if c2.abs() > 1e-12 * scale {
        let disc = c1 * c1 - 4.0 * c2 * c0;
        if disc < 0.0 {
            return Vec::new();
        }
        let r = disc.sqrt();
        vec![(-c1 + r) / (2.0 * c2), (-c1 - r) / (2.0 * c2)]
    } else if c1.abs() > 1e-12 * scale {
        vec![-c0 / c1]
    } else {
        Vec::new()
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{two_view, SceneSpec};

    /// The true F of a scene: K⁻ᵀ [t]ₓ R K⁻¹, unit norm.
    fn true_f(s: &SceneSpec) -> Fundamental {
        let t = s.translation;
        let tx = Matrix3::new(0.0, -t[2], t[1], t[2], 0.0, -t[0], -t[1], t[0], 0.0);
        let kinv = s.k.try_inverse().unwrap();
        let f = kinv.transpose() * tx * s.rotation * kinv;
        f / f.norm()
    }

    /// F up to sign.
    fn same_f(a: &Fundamental, b: &Fundamental) -> f64 {
        (a - b).norm().min((a + b).norm())
    }

    #[test]
    fn normaliser_centres_and_scales_to_sqrt_two() {
        let pts = [[10.0, 20.0], [30.0, 20.0], [10.0, 60.0], [50.0, 40.0]];
        let t = normaliser(&pts).unwrap();
        let n: Vec<[f64; 2]> = pts.iter().map(|p| normalised(&t, *p)).collect();
        let c = n.iter().fold([0.0, 0.0], |a, p| [a[0] + p[0], a[1] + p[1]]);
        assert!(c[0].abs() < 1e-12 && c[1].abs() < 1e-12, "centroid {c:?}");
        let md = n.iter().map(|p| p[0].hypot(p[1])).sum::<f64>() / 4.0;
        assert!((md - std::f64::consts::SQRT_2).abs() < 1e-12, "{md}");
        assert!(normaliser(&[[3.0, 3.0]; 5]).is_none(), "coincident points");
    }

    #[test]
    fn eight_point_recovers_f_from_exact_matches_and_refuses_too_few() {
        let spec = SceneSpec {
            n: 40,
            ..Default::default()
        };
        let s = two_view(&spec, 3);
        let f = eight_point(&s.a, &s.b).unwrap();
        assert!(same_f(&f, &true_f(&spec)) < 1e-6);
        assert!((f.norm() - 1.0).abs() < 1e-12, "unit norm");
        assert!(f.determinant().abs() < 1e-12, "rank 2");
        for (a, b) in s.a.iter().zip(&s.b) {
            assert!(sampson_sq(&f, *a, *b) < 1e-12);
        }
        assert!(eight_point(&s.a[..7], &s.b[..7]).is_none());
        assert!(
            eight_point(&s.a[..9], &s.b[..8]).is_none(),
            "length mismatch"
        );
    }

    #[test]
    fn one_of_the_seven_point_solutions_is_the_true_f() {
        let spec = SceneSpec {
            n: 7,
            ..Default::default()
        };
        let s = two_view(&spec, 11);
        let a: [[f64; 2]; 7] = std::array::from_fn(|i| s.a[i]);
        let b: [[f64; 2]; 7] = std::array::from_fn(|i| s.b[i]);
        let fs = seven_point(&a, &b);
        assert!((1..=3).contains(&fs.len()), "{} solutions", fs.len());
        let best = fs
            .iter()
            .map(|f| same_f(f, &true_f(&spec)))
            .fold(f64::INFINITY, f64::min);
        assert!(best < 1e-6, "closest solution {best}");
        for f in &fs {
            assert!(f.determinant().abs() < 1e-9, "every solution has rank 2");
        }
    }

    #[test]
    fn cubic_roots_of_known_polynomials() {
        let mut r = real_cubic_roots(1.0, -6.0, 11.0, -6.0); // (x−1)(x−2)(x−3)
        r.sort_by(f64::total_cmp);
        assert_eq!(r.len(), 3);
        for (x, want) in r.iter().zip([1.0, 2.0, 3.0]) {
            assert!((x - want).abs() < 1e-9, "{r:?}");
        }
        assert_eq!(
            real_cubic_roots(1.0, 0.0, 1.0, 0.0).len(),
            1,
            "x³ + x: one real root"
        );
        let q = real_cubic_roots(0.0, 1.0, 0.0, -4.0); // degree 2: ±2
        assert!(
            q.iter().any(|x| (x - 2.0).abs() < 1e-12) && q.iter().any(|x| (x + 2.0).abs() < 1e-12)
        );
        assert_eq!(real_cubic_roots(0.0, 0.0, 2.0, -1.0), vec![0.5]);
        assert!(real_cubic_roots(0.0, 0.0, 0.0, 0.0).is_empty());
        assert!(real_cubic_roots(f64::NAN, 1.0, 1.0, 1.0).is_empty());
    }

    #[test]
    fn sampson_distance_is_the_first_order_distance_to_the_epipolar_line() {
        // F = [e₂]ₓ of a pure horizontal translation: epipolar lines are rows y = const, so the
        // Sampson distance of a vertical offset d is (d²)/2 (split between the two images).
        let f = Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
        assert!(sampson_sq(&f, [5.0, 7.0], [9.0, 7.0]) < 1e-24);
        let d = sampson_sq(&f, [5.0, 7.0], [9.0, 10.0]);
        assert!((d - 4.5).abs() < 1e-12, "{d}");
        assert_eq!(
            sampson_sq(&Matrix3::zeros(), [0.0, 0.0], [1.0, 1.0]),
            f64::INFINITY
        );
    }

    #[test]
    fn essential_from_f_has_two_equal_singular_values_and_calibration_centres() {
        let spec = SceneSpec::default();
        let f = true_f(&spec);
        let e = essential_from_fundamental(&f, &spec.k, &spec.k);
        let sv = e.svd(false, false).singular_values;
        let mut s: Vec<f64> = sv.iter().copied().collect();
        s.sort_by(|x, y| y.total_cmp(x));
        assert!(
            (s[0] - s[1]).abs() < 1e-12 * s[0] && s[2].abs() < 1e-12 * s[0],
            "{s:?}"
        );
        // E ∝ [t]ₓ R.
        let t = spec.translation;
        let tx = Matrix3::new(0.0, -t[2], t[1], t[2], 0.0, -t[0], -t[1], t[0], 0.0);
        let want = tx * spec.rotation;
        assert!(same_f(&(e / e.norm()), &(want / want.norm())) < 1e-9);
        let k = calibration(800.0, 640, 480);
        assert_eq!(
            (k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]),
            (800.0, 800.0, 320.0, 240.0)
        );
    }

    #[test]
    fn null_vector_solves_the_system_and_refuses_a_singular_one() {
        let m = [[2.0, 1.0, -3.0], [1.0, 3.0, -5.0]]; // 2x + y = 3, x + 3y = 5 → (0.8, 1.4)
        let v = null_vector::<2, 3>(m).unwrap();
        assert!((v[0] - 0.8).abs() < 1e-12 && (v[1] - 1.4).abs() < 1e-12 && v[2] == 1.0);
        assert!(null_vector::<2, 3>([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0]]).is_none());
    }
}
