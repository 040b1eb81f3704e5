//! The calibrated case: Nistér's 5-point essential-matrix problem, solved as in Stewénius, Engels
//! & Nistér ("Recent developments on direct relative orientation", 2006): the 5 epipolar
//! constraints leave a 4-dimensional null space E = xX + yY + zZ + W; det E = 0 and
//! 2EEᵀE − tr(EEᵀ)E = 0 give 10 cubics in (x, y, z); Gauss–Jordan elimination of their 10 × 20
//! coefficient matrix is a Gröbner basis, and the eigenvectors of the 10 × 10 action matrix of
//! x hold the (up to 10) real solutions.
//!
//! With 5 instead of 8 points per sample, RANSAC needs far fewer samples (at 30 % inliers,
//! 0.3⁵ vs 0.3⁸ all-inlier probability: ~1 900 instead of ~70 000 for 99.9 % confidence), and an E
//! with 5 degrees of freedom fits unrelated photos much worse than an F with 7.

use crate::geometry::{
    epipolar_row, least_squares_null, null_space_9, null_vector, sampson_sq, Fundamental,
};
use crate::ransac::Estimator;
use nalgebra::{Matrix3, SMatrix, Vector3};

/// Monomials of degree ≤ 3 in (x, y, z), as exponent triples: the 10 cubics first (they lead the
/// Gröbner basis), then the 10 standard monomials x², xy, xz, y², yz, z², x, y, z, 1.
const MONOMIALS: [[u8; 3]; 20] = [
    [3, 0, 0],
    [2, 1, 0],
    [2, 0, 1],
    [1, 2, 0],
    [1, 1, 1],
    [1, 0, 2],
    [0, 3, 0],
    [0, 2, 1],
    [0, 1, 2],
    [0, 0, 3],
    [2, 0, 0],
    [1, 1, 0],
    [1, 0, 1],
    [0, 2, 0],
    [0, 1, 1],
    [0, 0, 2],
    [1, 0, 0],
    [0, 1, 0],
    [0, 0, 1],
    [0, 0, 0],
];

/// Position of each monomial in [`MONOMIALS`], by exponents (a lookup table: the polynomial
/// products below run it about 1 500 times per 5-point solve).
const MONOMIAL_INDEX: [[[u8; 4]; 4]; 4] = {
    let mut t = [[[u8::MAX; 4]; 4]; 4];
    let mut k = 0;
    while k < MONOMIALS.len() {
        let e = MONOMIALS[k];
        t[e[0] as usize][e[1] as usize][e[2] as usize] = k as u8;
        k += 1;
    }
    t
};

/// Position of a monomial in [`MONOMIALS`] (degree ≤ 3 by construction).
fn monomial(e: [u8; 3]) -> usize {
    usize::from(MONOMIAL_INDEX[usize::from(e[0])][usize::from(e[1])][usize::from(e[2])])
}

/// A polynomial of degree ≤ 3 in (x, y, z), coefficients in [`MONOMIALS`] order.
#[derive(Clone, Copy)]
struct Poly([f64; 20]);

impl Poly {
    const ZERO: Poly = Poly([0.0; 20]);

    fn linear(cx: f64, cy: f64, cz: f64, c1: f64) -> Poly {
        let mut p = Poly::ZERO;
        p.0[16] = cx;
        p.0[17] = cy;
        p.0[18] = cz;
        p.0[19] = c1;
        p
    }

    fn mul(&self, o: &Poly) -> Poly {
        let mut r = Poly::ZERO;
        for (i, &a) in self.0.iter().enumerate() {
            if a == 0.0 {
                continue;
            }
            for (j, &b) in o.0.iter().enumerate() {
                if b == 0.0 {
                    continue;
                }
                let (p, q) = (MONOMIALS[i], MONOMIALS[j]);
                r.0[monomial([p[0] + q[0], p[1] + q[1], p[2] + q[2]])] += a * b;
            }
        }
        r
    }

    fn add(&self, o: &Poly) -> Poly {
        let mut r = *self;
        for (x, y) in r.0.iter_mut().zip(o.0) {
            *x += y;
        }
        r
    }

    fn scale(&self, s: f64) -> Poly {
        let mut r = *self;
        for x in &mut r.0 {
            *x *= s;
        }
        r
    }
}

/// Every essential matrix consistent with 5 correspondences in normalised camera coordinates
/// (x_bᵀ E x_a = 0), up to 10. Empty for degenerate samples.
pub fn five_point(a: &[[f64; 2]; 5], b: &[[f64; 2]; 5]) -> Vec<Matrix3<f64>> {
    // 5 × 9 epipolar constraints → a 4-dimensional null space X, Y, Z, W.
    let q: [[f64; 9]; 5] = std::array::from_fn(|k| epipolar_row(a[k], b[k]));
    let Some(basis) = null_space_9::<5, 4>(q) else {
        return Vec::new();
    };
    // E entries as linear polynomials x·X + y·Y + z·Z + W.
    let e: [[Poly; 3]; 3] = std::array::from_fn(|r| {
        std::array::from_fn(|c| {
            let k = r * 3 + c;
            Poly::linear(basis[0][k], basis[1][k], basis[2][k], basis[3][k])
        })
    });
    let mut eqs = [Poly::ZERO; 10];
    // det E.
    let minor = |r1: usize, r2: usize, c1: usize, c2: usize| {
        e[r1][c1]
            .mul(&e[r2][c2])
            .add(&e[r1][c2].mul(&e[r2][c1]).scale(-1.0))
    };
    eqs[0] = e[0][0]
        .mul(&minor(1, 2, 1, 2))
        .add(&e[0][1].mul(&minor(1, 2, 0, 2)).scale(-1.0))
        .add(&e[0][2].mul(&minor(1, 2, 0, 1)));
    // 2 E Eᵀ E − tr(E Eᵀ) E.
    let eet: [[Poly; 3]; 3] = std::array::from_fn(|r| {
        std::array::from_fn(|c| (0..3).fold(Poly::ZERO, |acc, k| acc.add(&e[r][k].mul(&e[c][k]))))
    });
    let trace = eet[0][0].add(&eet[1][1]).add(&eet[2][2]);
    for r in 0..3 {
        for c in 0..3 {
            let lhs = (0..3).fold(Poly::ZERO, |acc, k| acc.add(&eet[r][k].mul(&e[k][c])));
            eqs[1 + r * 3 + c] = lhs.scale(2.0).add(&trace.mul(&e[r][c]).scale(-1.0));
        }
    }
    // Gauss–Jordan: [C | D] → [I | C⁻¹D].
    let cm = SMatrix::<f64, 10, 10>::from_fn(|r, c| eqs[r].0[c]);
    let dm = SMatrix::<f64, 10, 10>::from_fn(|r, c| eqs[r].0[10 + c]);
    let Some(g) = cm.lu().solve(&dm) else {
        return Vec::new();
    };
    if !g.iter().all(|v| v.is_finite()) {
        return Vec::new();
    }
    // Action matrix of x on the basis [x², xy, xz, y², yz, z², x, y, z, 1].
    let mut act = SMatrix::<f64, 10, 10>::zeros();
    for r in 0..6 {
        // x·(x², xy, xz, y², yz, z²) = x³, x²y, x²z, xy², xyz, xz²: the first six cubics.
        for c in 0..10 {
            act[(r, c)] = -g[(r, c)];
        }
    }
    act[(6, 0)] = 1.0; // x·x = x²
    act[(7, 1)] = 1.0; // x·y = xy
    act[(8, 2)] = 1.0; // x·z = xz
    act[(9, 6)] = 1.0; // x·1 = x
    let Some(schur) = nalgebra::Schur::try_new(act, 1e-12, 500) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for l in schur.complex_eigenvalues().iter() {
        if l.im.abs() > 1e-6 * (1.0 + l.re.abs()) {
            continue;
        }
        // Eigenvector: null vector of (A − λI), normalised so that its last entry (monomial 1)
        // is 1; (x, y, z) are then entries 6, 7, 8.
        let bmat = act - SMatrix::<f64, 10, 10>::identity() * l.re;
        // Drop one equation: rank is 9. Keep the 9 rows with the largest norms.
        let weakest = (0..10)
            .min_by(|&i, &j| bmat.row(i).norm().total_cmp(&bmat.row(j).norm()))
            .unwrap_or(0);
        let mut sys = [[0.0; 10]; 9];
        let mut k = 0;
        for r in 0..10 {
            if r == weakest {
                continue;
            }
            for c in 0..10 {
                sys[k][c] = bmat[(r, c)];
            }
            k += 1;
        }
        let Some(v) = null_vector::<9, 10>(sys) else {
            continue;
        };
        let (x, y, z) = (v[6], v[7], v[8]);
        let em: [f64; 9] = std::array::from_fn(|k| {
            x * basis[0][k] + y * basis[1][k] + z * basis[2][k] + basis[3][k]
        });
        let m = Matrix3::from_row_slice(&em);
        let n = m.norm();
        if n.is_finite() && n > 1e-12 {
            out.push(m / n);
        }
    }
    out
}

/// Projects a 3 × 3 matrix onto the essential manifold (singular values σ, σ, 0).
pub fn project_essential(e: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let svd = e.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let s = (svd.singular_values[0] + svd.singular_values[1]) / 2.0;
    if s <= 1e-15 {
        return None;
    }
    Some(u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0)) * vt)
}

/// Essential-matrix estimation from pixel correspondences and known calibrations. Models are
/// returned as pixel fundamental matrices F = K_b⁻ᵀ E K_a⁻¹, so residuals are Sampson distances in
/// pixels, the same threshold as the uncalibrated case.
pub struct EssentialEstimator<'a> {
    /// Points in image a, pixels.
    pub a: &'a [[f64; 2]],
    /// Matching points in image b, pixels.
    pub b: &'a [[f64; 2]],
    na: Vec<[f64; 2]>,
    nb: Vec<[f64; 2]>,
    ka_inv: Matrix3<f64>,
    kb_inv: Matrix3<f64>,
}

impl<'a> EssentialEstimator<'a> {
    /// `ka`, `kb`: calibration matrices of images a and b. `None` when one is not invertible.
    pub fn new(
        a: &'a [[f64; 2]],
        b: &'a [[f64; 2]],
        ka: &Matrix3<f64>,
        kb: &Matrix3<f64>,
    ) -> Option<Self> {
        let (ka_inv, kb_inv) = (ka.try_inverse()?, kb.try_inverse()?);
        Some(EssentialEstimator {
            na: crate::pose::normalise(&ka_inv, a),
            nb: crate::pose::normalise(&kb_inv, b),
            a,
            b,
            ka_inv,
            kb_inv,
        })
    }

    fn to_pixel_f(&self, e: &Matrix3<f64>) -> Option<Fundamental> {
        let f = self.kb_inv.transpose() * e * self.ka_inv;
        let n = f.norm();
        (n.is_finite() && n > 1e-300).then(|| f / n)
    }
}

impl Estimator for EssentialEstimator<'_> {
    type Model = Fundamental;
    const MIN_SAMPLES: usize = 5;
    const FIT_COST: f64 = 2_000.0;
    fn len(&self) -> usize {
        self.a.len()
    }
    /// Least squares over ≥ 8 points (linear, in normalised coordinates), projected to an
    /// essential matrix: the local-optimisation step.
    fn fit(&self, idx: &[usize]) -> Option<Fundamental> {
        if idx.len() < 8 {
            return None;
        }
        let e = least_squares_null(idx.iter().map(|&i| epipolar_row(self.na[i], self.nb[i])))?;
        self.to_pixel_f(&project_essential(&e)?)
    }
    fn fit_minimal(&self, idx: &[usize], out: &mut Vec<Fundamental>) {
        let pa: [[f64; 2]; 5] = std::array::from_fn(|k| self.na[idx[k]]);
        let pb: [[f64; 2]; 5] = std::array::from_fn(|k| self.nb[idx[k]]);
        out.extend(
            five_point(&pa, &pb)
                .iter()
                .filter_map(|e| self.to_pixel_f(e)),
        );
    }
    fn residual_sq(&self, f: &Fundamental, i: usize) -> f64 {
        sampson_sq(f, self.a[i], self.b[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn cross(t: &Vector3<f64>) -> Matrix3<f64> {
        Matrix3::new(0.0, -t[2], t[1], t[2], 0.0, -t[0], -t[1], t[0], 0.0)
    }

    #[test]
    fn five_exact_points_give_the_true_essential_matrix() {
        let r = Rotation3::from_euler_angles(0.1, -0.25, 0.05);
        let t = Vector3::new(-1.0, 0.2, 0.3);
        let e_true = cross(&t) * r.matrix();
        let e_true = e_true / e_true.norm();
        let pts = [
            Vector3::new(0.3, -0.2, 5.0),
            Vector3::new(-1.1, 0.7, 6.5),
            Vector3::new(1.4, 1.0, 4.2),
            Vector3::new(-0.6, -1.3, 7.9),
            Vector3::new(0.9, 0.4, 9.1),
        ];
        let a: [[f64; 2]; 5] =
            std::array::from_fn(|k| [pts[k][0] / pts[k][2], pts[k][1] / pts[k][2]]);
        let b: [[f64; 2]; 5] = std::array::from_fn(|k| {
            let q = r * pts[k] + t;
            [q[0] / q[2], q[1] / q[2]]
        });
        let sols = five_point(&a, &b);
        assert!(
            !sols.is_empty() && sols.len() <= 10,
            "{} solutions",
            sols.len()
        );
        let best = sols
            .iter()
            .map(|e| (e - e_true).norm().min((e + e_true).norm()))
            .fold(f64::INFINITY, f64::min);
        assert!(best < 1e-6, "closest solution is {best} away");
        // Every solution satisfies the 5 constraints and is essential (σ₁ = σ₂, σ₃ = 0).
        for e in &sols {
            for k in 0..5 {
                let r = Vector3::new(b[k][0], b[k][1], 1.0)
                    .dot(&(e * Vector3::new(a[k][0], a[k][1], 1.0)));
                assert!(r.abs() < 1e-8, "constraint residual {r}");
            }
            let s = e.svd(false, false).singular_values;
            assert!((s[0] - s[1]).abs() < 1e-6 && s[2].abs() < 1e-6, "{s}");
        }
    }

    #[test]
    fn degenerate_sample_gives_no_solution_rather_than_garbage() {
        let a = [[0.1, 0.1]; 5];
        assert!(five_point(&a, &a).is_empty());
    }
}
