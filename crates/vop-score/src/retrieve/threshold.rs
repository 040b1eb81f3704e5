//! The similarity threshold τ = 1 − ε of the radius search: estimated from a seeded sample of
//! patch pairs at a quantile (paper Sec. 3.3: 100 samples), or the authors' reference channel
//! radius, or given.

use crate::config::{EpsilonEstimate, RetrieveConfig, VoteMode};
use crate::index::Index;
use crate::PATCHES;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use vop_features::kernels::dot;

/// Number of random samples behind the ε estimate (paper: 100).
pub const EPSILON_SAMPLES: usize = 100;

fn quantile(mut v: Vec<f32>, q: f32) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    let k = ((v.len() - 1) as f32 * q.clamp(0.0, 1.0)).round() as usize;
    // The k-th in the total order, as a full sort would place it, in linear time (6.5 million
    // similarities for the ε estimate).
    *v.select_nth_unstable_by(k, f32::total_cmp).1
}

/// Estimates the similarity threshold τ from 100 seeded random samples, rounded to 0.1.
///
/// - paper modes: 100 random pairs of different images; τ = round(q-quantile of all their
///   patch-to-patch similarities).
/// - reference modes: vop's `within-image` reading: 100 random images; radius r = round(q-quantile
///   of the similarities between patches *within* each image) and τ = 1 − r (a neighbour is kept
///   when cos > 1 − r). The reference modes' default is the authors' estimate instead,
///   [`reference_channel_radius`] (see [`threshold`]).
pub fn estimate_epsilon(index: &Index, mode: VoteMode, q: f32, seed: u64) -> f32 {
    let v = sampled_quantile(index, mode.is_reference(), q, seed);
    if mode.is_reference() {
        1.0 - v
    } else {
        v
    }
}

/// τ as `cfg` asks for it: given, or estimated by `cfg.epsilon_estimate`.
pub fn threshold(index: &Index, cfg: &RetrieveConfig) -> f32 {
    if let Some(e) = cfg.epsilon {
        return e;
    }
    let (q, seed) = (cfg.epsilon_quantile, cfg.seed);
    match cfg.epsilon_estimate {
        EpsilonEstimate::Auto if cfg.mode.is_reference() => 1.0 - reference_channel_radius(index),
        EpsilonEstimate::Auto => estimate_epsilon(index, cfg.mode, q, seed),
        EpsilonEstimate::Pairs => sampled_quantile(index, false, q, seed),
        EpsilonEstimate::WithinImage => 1.0 - sampled_quantile(index, true, q, seed),
        EpsilonEstimate::ReferenceChannelMedian => 1.0 - reference_channel_radius(index),
    }
}

/// The rounded `q`-quantile of sampled patch similarities: between patches of 100 random pairs of
/// different images, or (`within`) between the patches of 100 random images.
pub(crate) fn sampled_quantile(index: &Index, within: bool, q: f32, seed: u64) -> f32 {
    let n = index.len();
    if n < 2 {
        return 0.5;
    }
    let dim = index.dim();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let draws: Vec<(usize, usize)> = (0..EPSILON_SAMPLES)
        .map(|_| {
            let a = rng.random_range(0..n);
            let b = if within {
                a
            } else {
                let b = rng.random_range(0..n - 1);
                if b >= a {
                    b + 1
                } else {
                    b
                }
            };
            (a, b)
        })
        .collect();
    // The samples in parallel: the same dot products in any order give the same quantile.
    let sims: Vec<f32> = draws
        .par_iter()
        .flat_map_iter(|&(a, b)| {
            let (pa, pb) = (index.patches_f32(a), index.patches_f32(b));
            let mut sims = Vec::with_capacity(PATCHES * PATCHES);
            for p in 0..PATCHES {
                for r in 0..PATCHES {
                    if a == b && p == r {
                        continue;
                    }
                    sims.push(dot(
                        &pa[p * dim..(p + 1) * dim],
                        &pb[r * dim..(r + 1) * dim],
                    ));
                }
            }
            sims
        })
        .collect();
    (quantile(sims, q) * 10.0).round() / 10.0
}

/// Keeps a random `k` of `v` (all when fewer), drawn by a partial Fisher–Yates shuffle.
pub(crate) fn seeded_prefix(v: &mut Vec<usize>, k: usize, rng: &mut rand_chacha::ChaCha8Rng) {
    let k = k.min(v.len());
    for s in 0..k {
        let j = rng.random_range(s..v.len());
        v.swap(s, j);
    }
    v.truncate(k);
}

/// The seed `register.py` fixes before its radius sample (`torch.manual_seed(42)`).
pub const REFERENCE_SAMPLE_SEED: u64 = 42;

/// The reference code's radius estimate (see [`EpsilonEstimate::ReferenceChannelMedian`]) over
/// the raw patches of 100 images: `torch.randperm(N)[:100]` after `torch.manual_seed(42)`, as
/// `register.py` draws them (all images up to 100), reproduced by [`crate::torch_perm`]. Raw
/// patches are what ONNX (embedder version ≥ 3) and imported indexes store; older ONNX indexes
/// hold normalised ones, whose estimate can differ.
pub fn reference_channel_radius(index: &Index) -> f32 {
    let n = index.len();
    let dim = index.dim();
    let mut picks = crate::torch_perm::randperm(n, REFERENCE_SAMPLE_SEED);
    picks.truncate(EPSILON_SAMPLES);
    let mut vals = Vec::with_capacity(picks.len() * PATCHES * dim);
    let mut x = vec![0f32; PATCHES * dim];
    for &i in &picks {
        index.raw_patches_into(i, &mut x);
        for d in 0..dim {
            // Σ_i x_id and ‖x_·d‖ over the patch axis, in f64 as the sum of 256 terms.
            let (sum, sq) = (0..PATCHES).fold((0f64, 0f64), |(s, q), p| {
                let v = f64::from(x[p * dim + d]);
                (s + v, q + v * v)
            });
            let norm = sq.sqrt();
            for p in 0..PATCHES {
                let v = f64::from(x[p * dim + d]);
                // torch: x1·x2 / (max(‖x1‖, ε)·max(‖x2‖, ε)), x2 = the constant vector x_jd·1.
                let denom = norm.max(1e-8) * (v.abs() * (PATCHES as f64).sqrt()).max(1e-8);
                vals.push((v * sum / denom) as f32);
            }
        }
    }
    if vals.is_empty() {
        return 0.5;
    }
    vals.sort_by(f32::total_cmp);
    // torch.median: the lower of the two middle values.
    let median = vals[(vals.len() - 1) / 2];
    (median * 10.0).round_ties_even() / 10.0
}
