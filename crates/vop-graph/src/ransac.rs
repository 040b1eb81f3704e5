//! Seeded RANSAC with SPRT early rejection, local optimisation and an adaptive iteration count.
//!
//! The traits are as small as rust-cv's `sample-consensus`: an [`Estimator`] fits models to a
//! minimal sample (possibly several, as the 5-point solver does) or a larger one (for local
//! optimisation) and scores residuals; [`ransac`] draws seeded samples, keeps the model with most
//! inliers, re-fits it on its inliers (LO), and stops when the inlier ratio says that another
//! sample is unlikely to do better (capped at 10 000 iterations, as in the paper).
//!
//! Scoring is where uniform RANSAC spends its time: almost every hypothesis is wrong, yet each is
//! checked against all matches. The sequential probability ratio test of Chum & Matas
//! ("Optimal randomized RANSAC", PAMI 2008) checks matches in a random order and drops a
//! hypothesis as soon as the likelihood ratio says it is bad — typically after a few dozen
//! matches instead of thousands. A good model is wrongly dropped with probability ≈ 1/A, which the
//! stopping rule accounts for.

use crate::geometry::{eight_point, sampson_sq, seven_point, Fundamental};
use rand::{Rng, SeedableRng};

/// Something RANSAC can fit.
pub trait Estimator {
    /// The model type.
    type Model: Clone;
    /// Size of a minimal sample.
    const MIN_SAMPLES: usize;
    /// Cost of one minimal fit in units of one residual evaluation (sets the SPRT threshold).
    const FIT_COST: f64 = 200.0;
    /// Number of data points.
    fn len(&self) -> usize;
    /// True when there is no data.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Fits one model to the points `indices` (≥ MIN_SAMPLES, least squares); `None` when
    /// degenerate. Used for local optimisation.
    fn fit(&self, indices: &[usize]) -> Option<Self::Model>;
    /// Fits every model consistent with a minimal sample (`MIN_SAMPLES` points) into `out`.
    fn fit_minimal(&self, indices: &[usize], out: &mut Vec<Self::Model>) {
        out.extend(self.fit(indices));
    }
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
    /// SPRT early rejection of bad hypotheses. Default on.
    #[serde(default = "default_true")]
    pub sprt: bool,
    /// Inlier ratio assumed for a good model before one is found (SPRT's initial ε). Low on
    /// purpose: a pair with 15 inliers among 1 000 matches must not be rejected. Default 0.02.
    #[serde(default = "default_eps")]
    pub sprt_initial_inlier_ratio: f64,
}

fn default_true() -> bool {
    true
}
fn default_eps() -> f64 {
    0.02
}

impl Default for RansacConfig {
    fn default() -> Self {
        RansacConfig {
            threshold_px: 1.5,
            confidence: 0.999,
            max_iterations: 10_000,
            lo_steps: 3,
            sprt: true,
            sprt_initial_inlier_ratio: default_eps(),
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
    /// Hypotheses dropped early by SPRT.
    pub rejected_early: usize,
    /// Residuals evaluated in total (the cost SPRT cuts).
    pub residuals_evaluated: usize,
}

fn inliers_of<E: Estimator>(est: &E, m: &E::Model, thr2: f64) -> Vec<usize> {
    (0..est.len())
        .filter(|&i| est.residual_sq(m, i) < thr2)
        .collect()
}

fn needed_iterations(p_good: f64, confidence: f64, cap: usize) -> usize {
    if p_good >= 1.0 - 1e-12 {
        return 1;
    }
    if p_good <= 1e-12 {
        return cap;
    }
    let n = (1.0 - confidence).ln() / (1.0 - p_good).ln();
    (n.ceil() as usize).clamp(1, cap)
}

/// SPRT state: ε (inlier ratio of a good model), δ (of a bad one) and the decision threshold A.
#[derive(Debug, Clone, Copy)]
struct Sprt {
    eps: f64,
    delta: f64,
    a: f64,
    /// Likelihood-ratio factors for an inlier and an outlier.
    up_in: f64,
    up_out: f64,
}

impl Sprt {
    fn new(eps: f64, delta: f64, fit_cost: f64) -> Self {
        let eps = eps.clamp(1e-4, 0.999);
        let delta = delta.clamp(1e-5, eps * 0.9);
        // A solves A = K + ln A with K = t_M · C + 1 (Chum & Matas, eq. 17; one model per sample).
        let c = (1.0 - delta) * ((1.0 - delta) / (1.0 - eps)).ln() + delta * (delta / eps).ln();
        let k = fit_cost * c + 1.0;
        let mut a = k;
        for _ in 0..20 {
            a = k + a.ln();
        }
        Sprt {
            eps,
            delta,
            a: a.max(1.0 + 1e-9),
            up_in: delta / eps,
            up_out: (1.0 - delta) / (1.0 - eps),
        }
    }
}

/// Result of scoring one hypothesis.
enum Score {
    /// Evaluated on every point: the inlier count.
    Full(usize),
    /// Dropped by SPRT after `tested` points of which `inliers` fitted.
    Rejected { inliers: usize, tested: usize },
    /// Stopped because it can no longer beat the best model (says nothing about δ).
    Beaten,
}

fn score<E: Estimator>(
    est: &E,
    m: &E::Model,
    order: &[usize],
    thr2: f64,
    sprt: Option<&Sprt>,
    best: usize,
    evaluated: &mut usize,
) -> Score {
    let n = order.len();
    let mut inl = 0;
    let mut lambda = 1.0;
    for (t, &i) in order.iter().enumerate() {
        let is_in = est.residual_sq(m, i) < thr2;
        inl += usize::from(is_in);
        if let Some(s) = sprt {
            lambda *= if is_in { s.up_in } else { s.up_out };
            if lambda > s.a {
                *evaluated += t + 1;
                return Score::Rejected {
                    inliers: inl,
                    tested: t + 1,
                };
            }
        }
        // Exact bail-out: even if every remaining point fitted, this model could not win.
        if inl + (n - t - 1) <= best {
            *evaluated += t + 1;
            return Score::Beaten;
        }
    }
    *evaluated += n;
    Score::Full(inl)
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
    // Scoring order: one random permutation per run, so SPRT sees an unbiased sequence.
    let mut order: Vec<usize> = (0..n).collect();
    for s in 0..n {
        let j = rng.random_range(s..n);
        order.swap(s, j);
    }
    let mut pool: Vec<usize> = (0..n).collect();
    let mut best: Option<(E::Model, Vec<usize>)> = None;
    let mut sprt = Sprt::new(cfg.sprt_initial_inlier_ratio, 0.01, E::FIT_COST);
    let (mut delta_sum, mut delta_n) = (0.0, 0usize);
    let mut needed = cfg.max_iterations;
    let (mut it, mut rejected, mut evaluated) = (0, 0, 0);
    let mut models = Vec::new();
    while it < needed {
        it += 1;
        for s in 0..k {
            let j = rng.random_range(s..n);
            pool.swap(s, j);
        }
        models.clear();
        est.fit_minimal(&pool[..k], &mut models);
        for m in models.drain(..) {
            let best_n = best.as_ref().map_or(k - 1, |b| b.1.len());
            let inl = match score(
                est,
                &m,
                &order,
                thr2,
                cfg.sprt.then_some(&sprt),
                best_n,
                &mut evaluated,
            ) {
                Score::Full(c) => c,
                Score::Beaten => continue,
                Score::Rejected { inliers, tested } => {
                    rejected += 1;
                    // δ: running mean of the support of rejected (bad) models.
                    delta_sum += inliers as f64 / tested as f64;
                    delta_n += 1;
                    let d = delta_sum / delta_n as f64;
                    if delta_n % 50 == 0 && (d / sprt.delta - 1.0).abs() > 0.1 {
                        sprt = Sprt::new(sprt.eps, d, E::FIT_COST);
                    }
                    continue;
                }
            };
            if inl <= best_n {
                continue;
            }
            let mut bi = inliers_of(est, &m, thr2);
            let mut bm = m;
            // Local optimisation: re-fit on the inliers while that grows the support.
            for _ in 0..cfg.lo_steps {
                let Some(m2) = est.fit(&bi) else { break };
                let i2 = inliers_of(est, &m2, thr2);
                evaluated += n;
                if i2.len() <= bi.len() {
                    break;
                }
                bm = m2;
                bi = i2;
            }
            let ratio = bi.len() as f64 / n as f64;
            if ratio > sprt.eps {
                sprt = Sprt::new(ratio, sprt.delta, E::FIT_COST);
            }
            // A good sample's model survives SPRT with probability 1 − 1/A.
            let survive = if cfg.sprt { 1.0 - 1.0 / sprt.a } else { 1.0 };
            needed = needed_iterations(
                ratio.powi(k as i32) * survive,
                cfg.confidence,
                cfg.max_iterations,
            );
            best = Some((bm, bi));
        }
    }
    best.map(|(model, inliers)| Consensus {
        model,
        inliers,
        iterations: it,
        rejected_early: rejected,
        residuals_evaluated: evaluated,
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
    const MIN_SAMPLES: usize = 7;
    const FIT_COST: f64 = 300.0;
    fn len(&self) -> usize {
        self.a.len()
    }
    fn fit(&self, idx: &[usize]) -> Option<Fundamental> {
        let pa: Vec<_> = idx.iter().map(|&i| self.a[i]).collect();
        let pb: Vec<_> = idx.iter().map(|&i| self.b[i]).collect();
        eight_point(&pa, &pb)
    }
    fn fit_minimal(&self, idx: &[usize], out: &mut Vec<Fundamental>) {
        let pa: [[f64; 2]; 7] = std::array::from_fn(|k| self.a[idx[k]]);
        let pb: [[f64; 2]; 7] = std::array::from_fn(|k| self.b[idx[k]]);
        out.extend(seven_point(&pa, &pb));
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
    fn recovers_e_with_half_outliers_and_sprt_changes_little() {
        let k = Matrix3::new(800.0, 0.0, 320.0, 0.0, 800.0, 240.0, 0.0, 0.0, 1.0);
        for seed in 0..5 {
            let (a, b, truth) = scene(seed, 400, 0.5, 0.3, false);
            let est = crate::essential::EssentialEstimator::new(&a, &b, &k, &k).unwrap();
            let c = ransac(&est, &RansacConfig::default(), seed).unwrap();
            let true_in: Vec<usize> = (0..a.len()).filter(|&i| truth[i]).collect();
            let mean: f64 = true_in
                .iter()
                .map(|&i| sampson_sq(&c.model, a[i], b[i]).sqrt())
                .sum::<f64>()
                / true_in.len() as f64;
            assert!(mean < 1.0, "seed {seed}: mean Sampson {mean}");
            let found_true = c.inliers.iter().filter(|&&i| truth[i]).count();
            assert!(
                found_true as f64 >= 0.95 * true_in.len() as f64,
                "seed {seed}: {found_true}/{}",
                true_in.len()
            );
            // 5-point samples: far fewer iterations than the 7-point F needs at this ratio
            // (0.999 confidence at 50 %: ~220 vs ~880).
            let f = ransac(
                &FundamentalEstimator { a: &a, b: &b },
                &RansacConfig::default(),
                seed,
            )
            .unwrap();
            assert!(
                c.iterations * 3 < f.iterations,
                "seed {seed}: {} vs {} iterations",
                c.iterations,
                f.iterations
            );
            // SPRT drops bad hypotheses early; without it every hypothesis sees every point.
            let plain = RansacConfig {
                sprt: false,
                ..Default::default()
            };
            let p = ransac(&est, &plain, seed).unwrap();
            assert!(p.inliers.len().abs_diff(c.inliers.len()) <= 5);
            assert!(c.residuals_evaluated < p.residuals_evaluated);
        }
    }

    #[test]
    fn sprt_rejects_most_hypotheses_on_pure_outliers_early() {
        let (a, _, _) = scene(3, 1000, 0.0, 0.0, false);
        let (b, _, _) = scene(4, 1000, 0.0, 0.0, false);
        let est = FundamentalEstimator { a: &a, b: &b };
        let cfg = RansacConfig {
            max_iterations: 500,
            ..Default::default()
        };
        let c = ransac(&est, &cfg, 1).unwrap();
        let plain = ransac(&est, &RansacConfig { sprt: false, ..cfg }, 1).unwrap();
        // 500 samples of 7 points give up to 1 500 hypotheses; most are dropped early.
        assert!(
            c.rejected_early > 500,
            "{} rejected early",
            c.rejected_early
        );
        // Under half the residuals of plain scoring. With no good model in sight SPRT must tell
        // a 1 % support from the 2 % it assumes for a good one, which takes a few hundred points;
        // once a good model sets ε, rejection takes a few dozen.
        assert!(
            c.residuals_evaluated * 2 < plain.residuals_evaluated,
            "{} vs {}",
            c.residuals_evaluated,
            plain.residuals_evaluated
        );
    }

    #[test]
    fn seven_exact_points_give_the_true_f() {
        let (a, b, _) = scene(12, 50, 0.0, 0.0, false);
        let pa: [[f64; 2]; 7] = std::array::from_fn(|k| a[k]);
        let pb: [[f64; 2]; 7] = std::array::from_fn(|k| b[k]);
        let sols = crate::geometry::seven_point(&pa, &pb);
        assert!((1..=3).contains(&sols.len()), "{} solutions", sols.len());
        // The true F explains all 50 noise-free points, not only the 7 it was fitted to.
        let best = sols
            .iter()
            .map(|f| {
                a.iter()
                    .zip(&b)
                    .map(|(x, y)| sampson_sq(f, *x, *y).sqrt())
                    .fold(0.0, f64::max)
            })
            .fold(f64::INFINITY, f64::min);
        assert!(
            best < 1e-6,
            "worst Sampson error of the best solution: {best}"
        );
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
        let (a, b, _) = scene(1, 6, 0.0, 0.0, false);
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
