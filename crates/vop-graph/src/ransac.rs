//! Seeded RANSAC with local optimisation and an adaptive iteration count.
//!
//! The traits are as small as rust-cv's `sample-consensus`: an [`Estimator`] fits a model to a
//! sample (minimal or not) and scores residuals; [`ransac`] draws seeded samples, keeps the model
//! with most inliers, re-fits it on its inliers (LO), and stops when the inlier ratio says that
//! another sample is unlikely to do better (capped at 10 000 iterations, as in the paper).

use crate::geometry::{eight_point, sampson_sq, Fundamental};
use rand::{Rng, SeedableRng};

/// Something RANSAC can fit.
pub trait Estimator {
    /// The model type.
    type Model: Clone;
    /// Size of a minimal sample.
    const MIN_SAMPLES: usize;
    /// Number of data points.
    fn len(&self) -> usize;
    /// True when there is no data.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Fits a model to the points `indices` (≥ MIN_SAMPLES); `None` when degenerate.
    fn fit(&self, indices: &[usize]) -> Option<Self::Model>;
    /// Squared residual of point `i` (lower = more likely an inlier).
    fn residual_sq(&self, model: &Self::Model, i: usize) -> f64;
}

/// RANSAC settings.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct RansacConfig {
    /// Inlier threshold on the Sampson distance, pixels. Default 1.5.
    pub threshold_px: f64,
    /// Probability of having drawn an all-inlier sample when stopping. Default 0.999.
    pub confidence: f64,
    /// Iteration cap. Default 10 000 (the paper's setting).
    pub max_iterations: usize,
    /// Local-optimisation re-fits of each new best model. Default 3.
    pub lo_steps: usize,
}

impl Default for RansacConfig {
    fn default() -> Self {
        RansacConfig {
            threshold_px: 1.5,
            confidence: 0.999,
            max_iterations: 10_000,
            lo_steps: 3,
        }
    }
}

/// The winning model and its support.
#[derive(Debug, Clone)]
pub struct Consensus<M> {
    /// Best model after local optimisation.
    pub model: M,
    /// Indices of its inliers, ascending.
    pub inliers: Vec<usize>,
    /// Samples drawn.
    pub iterations: usize,
}

fn inliers_of<E: Estimator>(est: &E, m: &E::Model, thr2: f64) -> Vec<usize> {
    (0..est.len())
        .filter(|&i| est.residual_sq(m, i) < thr2)
        .collect()
}

fn needed_iterations(inlier_ratio: f64, sample: usize, confidence: f64, cap: usize) -> usize {
    let w = inlier_ratio.powi(sample as i32);
    if w >= 1.0 - 1e-12 {
        return 1;
    }
    if w <= 1e-12 {
        return cap;
    }
    let n = (1.0 - confidence).ln() / (1.0 - w).ln();
    (n.ceil() as usize).clamp(1, cap)
}

/// Runs RANSAC with `seed`; `None` when no model with at least `MIN_SAMPLES` inliers exists.
pub fn ransac<E: Estimator>(est: &E, cfg: &RansacConfig, seed: u64) -> Option<Consensus<E::Model>> {
    let n = est.len();
    let k = E::MIN_SAMPLES;
    if n < k {
        return None;
    }
    let thr2 = cfg.threshold_px * cfg.threshold_px;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut pool: Vec<usize> = (0..n).collect();
    let mut best: Option<(E::Model, Vec<usize>)> = None;
    let mut needed = cfg.max_iterations;
    let mut it = 0;
    while it < needed {
        it += 1;
        for s in 0..k {
            let j = rng.random_range(s..n);
            pool.swap(s, j);
        }
        let Some(m) = est.fit(&pool[..k]) else {
            continue;
        };
        let inl = inliers_of(est, &m, thr2);
        if inl.len() < k || best.as_ref().is_some_and(|b| inl.len() <= b.1.len()) {
            continue;
        }
        // Local optimisation: re-fit on the inliers while that grows the support.
        let (mut bm, mut bi) = (m, inl);
        for _ in 0..cfg.lo_steps {
            let Some(m2) = est.fit(&bi) else { break };
            let i2 = inliers_of(est, &m2, thr2);
            if i2.len() <= bi.len() {
                break;
            }
            bm = m2;
            bi = i2;
        }
        needed = needed_iterations(
            bi.len() as f64 / n as f64,
            k,
            cfg.confidence,
            cfg.max_iterations,
        );
        best = Some((bm, bi));
    }
    best.map(|(model, inliers)| Consensus {
        model,
        inliers,
        iterations: it,
    })
}

/// Fundamental-matrix estimation from pixel correspondences.
pub struct FundamentalEstimator<'a> {
    /// Points in image a.
    pub a: &'a [[f64; 2]],
    /// Matching points in image b.
    pub b: &'a [[f64; 2]],
}

impl Estimator for FundamentalEstimator<'_> {
    type Model = Fundamental;
    const MIN_SAMPLES: usize = 8;
    fn len(&self) -> usize {
        self.a.len()
    }
    fn fit(&self, idx: &[usize]) -> Option<Fundamental> {
        let pa: Vec<_> = idx.iter().map(|&i| self.a[i]).collect();
        let pb: Vec<_> = idx.iter().map(|&i| self.b[i]).collect();
        eight_point(&pa, &pb)
    }
    fn residual_sq(&self, f: &Fundamental, i: usize) -> f64 {
        sampson_sq(f, self.a[i], self.b[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3, Vector3};

    /// Random 3D points seen by two cameras; returns pixels and the true inlier flags.
    fn scene(
        seed: u64,
        n: usize,
        outlier_frac: f64,
        noise_px: f64,
        planar: bool,
    ) -> (Vec<[f64; 2]>, Vec<[f64; 2]>, Vec<bool>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let k = Matrix3::new(800.0, 0.0, 320.0, 0.0, 800.0, 240.0, 0.0, 0.0, 1.0);
        let r = Rotation3::from_euler_angles(0.05, -0.2, 0.03);
        let t = Vector3::new(-1.0, 0.1, 0.2);
        let (mut a, mut b, mut truth) = (Vec::new(), Vec::new(), Vec::new());
        let gauss = |rng: &mut rand_chacha::ChaCha8Rng| {
            let (u, v): (f64, f64) = (rng.random_range(1e-9..1.0), rng.random_range(0.0..1.0));
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        while a.len() < n {
            let z = if planar {
                6.0
            } else {
                rng.random_range(4.0..10.0)
            };
            let p = Vector3::new(rng.random_range(-3.0..3.0), rng.random_range(-2.0..2.0), z);
            let pa = k * p;
            let pb = k * (r * p + t);
            if pb[2] <= 0.0 {
                continue;
            }
            let inlier = rng.random_range(0.0..1.0) >= outlier_frac;
            let xa = [
                pa[0] / pa[2] + noise_px * gauss(&mut rng),
                pa[1] / pa[2] + noise_px * gauss(&mut rng),
            ];
            let xb = if inlier {
                [
                    pb[0] / pb[2] + noise_px * gauss(&mut rng),
                    pb[1] / pb[2] + noise_px * gauss(&mut rng),
                ]
            } else {
                [rng.random_range(0.0..640.0), rng.random_range(0.0..480.0)]
            };
            a.push(xa);
            b.push(xb);
            truth.push(inlier);
        }
        (a, b, truth)
    }

    #[test]
    fn recovers_f_with_half_outliers() {
        for seed in 0..5 {
            let (a, b, truth) = scene(seed, 400, 0.5, 0.3, false);
            let est = FundamentalEstimator { a: &a, b: &b };
            let c = ransac(&est, &RansacConfig::default(), seed).unwrap();
            // Sub-pixel Sampson error on the true inliers.
            let true_in: Vec<usize> = (0..a.len()).filter(|&i| truth[i]).collect();
            let mean: f64 = true_in
                .iter()
                .map(|&i| sampson_sq(&c.model, a[i], b[i]).sqrt())
                .sum::<f64>()
                / true_in.len() as f64;
            assert!(mean < 1.0, "seed {seed}: mean Sampson {mean}");
            // The inlier set is the true one, up to outliers that fall near their epipolar line.
            let found_true = c.inliers.iter().filter(|&&i| truth[i]).count();
            assert!(
                found_true as f64 >= 0.95 * true_in.len() as f64,
                "seed {seed}: {found_true}/{}",
                true_in.len()
            );
            let false_pos = c.inliers.len() - found_true;
            assert!(
                false_pos as f64 <= 0.05 * (a.len() - true_in.len()) as f64 + 3.0,
                "seed {seed}: {false_pos} false inliers"
            );
        }
    }

    #[test]
    fn same_seed_same_result() {
        let (a, b, _) = scene(9, 300, 0.6, 0.5, false);
        let est = FundamentalEstimator { a: &a, b: &b };
        let x = ransac(&est, &RansacConfig::default(), 7).unwrap();
        let y = ransac(&est, &RansacConfig::default(), 7).unwrap();
        assert_eq!(x.inliers, y.inliers);
        assert_eq!(x.model, y.model);
    }

    #[test]
    fn degenerate_inputs_are_handled() {
        let (a, b, _) = scene(1, 7, 0.0, 0.0, false);
        assert!(ransac(
            &FundamentalEstimator { a: &a, b: &b },
            &RansacConfig::default(),
            1
        )
        .is_none());
        let same = vec![[10.0, 10.0]; 50];
        assert!(ransac(
            &FundamentalEstimator { a: &same, b: &same },
            &RansacConfig::default(),
            1
        )
        .is_none());
        // Coplanar points: F is not unique, but RANSAC must still terminate with a consistent model.
        let (a, b, _) = scene(2, 200, 0.0, 0.2, true);
        let c = ransac(
            &FundamentalEstimator { a: &a, b: &b },
            &RansacConfig::default(),
            1,
        )
        .unwrap();
        assert!(c.inliers.len() > 150);
    }
}
