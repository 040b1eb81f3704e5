//! `vop-bench matching`: the descriptor nearest-neighbour pass, fused against nalgebra's GEMM
//! (the path before it and the one on CPUs without AVX2 + FMA), alternated in one run, same bits
//! checked.

use std::fmt::Write as _;
use std::time::Instant;

use anyhow::{ensure, Result};
use clap::Args;
use rand::{Rng, SeedableRng};
use vop_features::matching::{F32Kernel, I16Kernel, MatchConfig, Nearest};

use crate::{ms, OutArgs};

#[derive(Debug, Args)]
pub struct MatchingArgs {
    #[command(flatten)]
    pub out: OutArgs,
    /// Descriptor counts per side (a decision's 2 048, a COLMAP export's 8 192).
    #[arg(long, value_delimiter = ',', default_value = "2048,8192")]
    sizes: Vec<usize>,
    /// Alternated runs of each path; the fastest is reported.
    #[arg(long, default_value_t = 5)]
    repeats: usize,
}

/// `n` unit SIFT-like descriptors (non-negative components); the second set's first half are
/// noisy copies of the first's, so that matches pass the ratio test.
fn sets(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let unit = |v: &mut [f32]| {
        let s = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter_mut().for_each(|x| *x /= s);
    };
    let mut desc = |n: usize| -> Vec<f32> {
        let mut d: Vec<f32> = (0..n * 128).map(|_| rng.random_range(0.0..1.0)).collect();
        d.chunks_exact_mut(128).for_each(unit);
        d
    };
    let a = desc(n);
    let mut b = desc(n);
    for (j, row) in b.chunks_exact_mut(128).take(n / 2).enumerate() {
        for (x, y) in row.iter_mut().zip(&a[2 * j * 128..(2 * j + 1) * 128]) {
            *x = y + 0.05 * (*x - 0.5);
        }
        unit(row);
    }
    (a, b)
}

pub fn run(c: &MatchingArgs) -> Result<String> {
    let mut md = String::new();
    writeln!(md, "Descriptor nearest neighbours (best two per row, best per column), one thread, fastest of {} alternated runs:\n", c.repeats)?;
    writeln!(
        md,
        "| descriptors | nalgebra GEMM + scan ms | fused f32 ms | ratio | GFLOP/s fused | matches | 16-bit quantised ms | ratio to GEMM | its matches (same as f32) | fused f32 kernels, each (same bits) | 16-bit kernels, each (same bits) |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|")?;
    let kernels = I16Kernel::available();
    let f32_kernels = F32Kernel::available();
    for &n in &c.sizes {
        let (a, b) = sets(n, 7);
        let (mut gemm, mut fused, mut quant) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let (mut g, mut f, mut q) = (Nearest::default(), Nearest::default(), Nearest::default());
        let mut each = vec![f64::INFINITY; kernels.len()];
        let mut each_nn = vec![Nearest::default(); kernels.len()];
        let mut each_f = vec![f64::INFINITY; f32_kernels.len()];
        let mut each_f_nn = vec![Nearest::default(); f32_kernels.len()];
        for _ in 0..c.repeats.max(1) {
            for ((k, t_k), nn) in f32_kernels.iter().zip(&mut each_f).zip(&mut each_f_nn) {
                let t = Instant::now();
                *nn = Nearest::of_on(*k, &a, &b);
                *t_k = t_k.min(ms(t));
            }
            for ((k, t_k), nn) in kernels.iter().zip(&mut each).zip(&mut each_nn) {
                let t = Instant::now();
                *nn = Nearest::of_quantised_on(*k, &a, &b);
                *t_k = t_k.min(ms(t));
            }
            let t = Instant::now();
            g = Nearest::of_gemm(&a, &b);
            gemm = gemm.min(ms(t));
            let t = Instant::now();
            f = Nearest::of(&a, &b);
            fused = fused.min(ms(t));
            let t = Instant::now();
            q = Nearest::of_quantised(&a, &b);
            quant = quant.min(ms(t));
        }
        let cfg = MatchConfig::default();
        let (mg, mf) = (g.matches(&cfg), f.matches(&cfg));
        ensure!(
            mg.len() == mf.len()
                && mg
                    .iter()
                    .zip(&mf)
                    .all(|(x, y)| (x.0, x.1, x.2.to_bits()) == (y.0, y.1, y.2.to_bits())),
            "{n} × {n}: the fused pass's matches differ from the GEMM's"
        );
        let mq = q.matches(&cfg);
        let same = mq
            .iter()
            .filter(|x| mf.binary_search_by_key(&(x.0, x.1), |y| (y.0, y.1)).is_ok())
            .count();
        let mq_bits = |nn: &Nearest| {
            nn.matches(&cfg)
                .iter()
                .map(|x| (x.0, x.1, x.2.to_bits()))
                .collect::<Vec<_>>()
        };
        ensure!(
            each_nn.iter().all(|nn| mq_bits(nn) == mq_bits(&q)),
            "{n} × {n}: the 16-bit kernels' matches differ"
        );
        ensure!(
            each_f_nn.iter().all(|nn| mq_bits(nn) == mq_bits(&f)),
            "{n} × {n}: the fused f32 kernels' matches differ"
        );
        let (f32_md, kernels_md) = (
            kernel_cells(&f32_kernels, &each_f),
            kernel_cells(&kernels, &each),
        );
        let flop = 2.0 * (n * n * 128) as f64;
        writeln!(
            md,
            "| {n} × {n} | {gemm:.1} | {fused:.1} | {:.2} | {:.1} | {} (same bits) | {quant:.1} | {:.2} | {} ({same}) | {f32_md} | {kernels_md} |",
            fused / gemm,
            flop / (fused * 1e6),
            mf.len(),
            quant / gemm,
            mq.len()
        )?;
    }
    Ok(md)
}

/// "Kernel t ms, …" for one table cell.
fn kernel_cells<K: std::fmt::Debug>(kernels: &[K], ms: &[f64]) -> String {
    kernels
        .iter()
        .zip(ms)
        .map(|(k, t)| format!("{k:?} {t:.1} ms"))
        .collect::<Vec<_>>()
        .join(", ")
}
