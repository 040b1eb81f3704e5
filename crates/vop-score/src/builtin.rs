//! The built-in embedder: no weights, no download, deterministic, a few milliseconds per image.
//!
//! Each of the 256 patches is described by oriented-gradient histograms at three scales around it
//! (the patch itself, 3×3 and 5×5 patches of context) plus a chroma histogram of its neighbourhood.
//! Each block is normalised and clipped like SIFT (robust to contrast and illumination changes), then
//! square-rooted (Hellinger kernel, as RootSIFT). Context blocks make a patch distinctive enough to be
//! recognised in another view; the fine block keeps it local. The global descriptor is the mean patch
//! descriptor joined with a whole-image colour histogram.
//!
//! What was measured against what is in `docs/evaluation.md`.

use crate::embed::{l2_normalise, Embedder, EmbedderId, Embedding};
use crate::error::Result;
use crate::preprocess::{Layout, Preprocessed, INPUT_SIDE};
use crate::{GRID, PATCHES};

/// Orientation bins of the gradient histograms (signed gradients, 0..2π).
const BINS: usize = 8;
/// Cell side in input pixels (half a patch).
const CELL: usize = 7;
/// Cells per input side.
const CELLS: usize = INPUT_SIDE / CELL;
/// Chroma histogram bins per axis.
const CHROMA: usize = 4;
/// Patch descriptor dimension: three gradient levels of 2×2 blocks × 8 bins, plus chroma.
pub const DIM: usize = 3 * 4 * BINS + CHROMA * CHROMA;
/// Global descriptor dimension: mean patch descriptor + 4×4×4 RGB histogram.
pub const GLOBAL_DIM: usize = DIM + 64;

/// Weights of the descriptor parts (fine, context, wide context, chroma).
const WEIGHTS: [f32; 4] = [0.8, 1.0, 1.0, 0.6];

/// The default, download-free embedder.
#[derive(Debug, Clone, Copy, Default)]
pub struct BuiltinEmbedder;

impl Embedder for BuiltinEmbedder {
    fn id(&self) -> EmbedderId {
        EmbedderId {
            name: "builtin-grad".into(),
            version: 1,
            model_hash: None,
            dim: DIM,
            global_dim: GLOBAL_DIM,
            layout: Layout::Paper,
        }
    }

    fn embed_batch(&self, inputs: &[Preprocessed]) -> Result<Vec<Embedding>> {
        Ok(inputs.iter().map(embed_one).collect())
    }
}

/// Per-cell orientation histograms and per-cell chroma histograms of one input.
struct CellMaps {
    grad: Vec<[f32; BINS]>,
    chroma: Vec<[f32; CHROMA * CHROMA]>,
}

fn cell_maps(input: &Preprocessed) -> CellMaps {
    let n = INPUT_SIDE;
    let mut lum = vec![0f32; n * n];
    for y in 0..n {
        for x in 0..n {
            lum[y * n + x] =
                0.299 * input.at(0, x, y) + 0.587 * input.at(1, x, y) + 0.114 * input.at(2, x, y);
        }
    }
    let mut grad = vec![[0f32; BINS]; CELLS * CELLS];
    let mut chroma = vec![[0f32; CHROMA * CHROMA]; CELLS * CELLS];
    let two_pi = std::f32::consts::TAU;
    for y in 0..n {
        let (ym, yp) = (y.saturating_sub(1), (y + 1).min(n - 1));
        for x in 0..n {
            let (xm, xp) = (x.saturating_sub(1), (x + 1).min(n - 1));
            let gx = lum[y * n + xp] - lum[y * n + xm];
            let gy = lum[yp * n + x] - lum[ym * n + x];
            let mag = (gx * gx + gy * gy).sqrt();
            let cell = (y / CELL) * CELLS + x / CELL;
            if mag > 1e-6 {
                let mut a = gy.atan2(gx);
                if a < 0.0 {
                    a += two_pi;
                }
                let f = a / two_pi * BINS as f32;
                let b0 = (f.floor() as usize) % BINS;
                let w1 = f - f.floor();
                grad[cell][b0] += mag * (1.0 - w1);
                grad[cell][(b0 + 1) % BINS] += mag * w1;
            }
            // Opponent chroma, brightness-invariant up to saturation: r/(r+g+b), g/(r+g+b).
            let (r, g, b) = (input.at(0, x, y), input.at(1, x, y), input.at(2, x, y));
            let s = r + g + b + 1e-3;
            let cr = ((r / s) * 1.5 * CHROMA as f32).min(CHROMA as f32 - 1.0) as usize;
            let cg = ((g / s) * 1.5 * CHROMA as f32).min(CHROMA as f32 - 1.0) as usize;
            chroma[cell][cr * CHROMA + cg] += 1.0;
        }
    }
    CellMaps { grad, chroma }
}

/// Sum of cell histograms over cells [c0, c1) × [r0, r1), clamped to the grid.
fn sum_cells<const N: usize>(cells: &[[f32; N]], r0: i32, r1: i32, c0: i32, c1: i32) -> [f32; N] {
    let mut acc = [0f32; N];
    for r in r0.max(0)..r1.min(CELLS as i32) {
        for c in c0.max(0)..c1.min(CELLS as i32) {
            for (a, v) in acc
                .iter_mut()
                .zip(cells[r as usize * CELLS + c as usize].iter())
            {
                *a += v;
            }
        }
    }
    acc
}

/// SIFT-style block normalisation: L2, clip at 0.2, L2 again, then square root (Hellinger).
fn normalise_block(block: &mut [f32], weight: f32) {
    let n = block.iter().map(|x| x * x).sum::<f32>().sqrt() + 1e-3;
    block.iter_mut().for_each(|x| *x = (*x / n).min(0.2));
    let n = block.iter().map(|x| x * x).sum::<f32>().sqrt() + 1e-6;
    block.iter_mut().for_each(|x| *x = (*x / n).sqrt() * weight);
}

fn embed_one(input: &Preprocessed) -> Embedding {
    let maps = cell_maps(input);
    let mut patches = vec![0f32; PATCHES * DIM];
    for p in 0..PATCHES {
        let (pr, pc) = ((p / GRID) as i32, (p % GRID) as i32);
        // Patch p spans cells [2pr, 2pr+2) × [2pc, 2pc+2). Level l spans (2l+1) patches.
        let out = &mut patches[p * DIM..(p + 1) * DIM];
        for level in 0..3 {
            let half = level as i32 * 2; // cells of context on each side
            let span = 2 + 2 * half; // cells per side of the region
            let (r0, c0) = (2 * pr - half, 2 * pc - half);
            let sub = span / 2;
            let mut block = [0f32; 4 * BINS];
            for q in 0..4 {
                let (qr, qc) = (q as i32 / 2, q as i32 % 2);
                let h = sum_cells(
                    &maps.grad,
                    r0 + qr * sub,
                    r0 + (qr + 1) * sub,
                    c0 + qc * sub,
                    c0 + (qc + 1) * sub,
                );
                block[q * BINS..(q + 1) * BINS].copy_from_slice(&h);
            }
            normalise_block(&mut block, WEIGHTS[level]);
            out[level * 4 * BINS..(level + 1) * 4 * BINS].copy_from_slice(&block);
        }
        let mut ch = sum_cells(&maps.chroma, 2 * pr - 2, 2 * pr + 4, 2 * pc - 2, 2 * pc + 4);
        let s: f32 = ch.iter().sum::<f32>() + 1e-6;
        ch.iter_mut()
            .for_each(|x| *x = (*x / s).sqrt() * WEIGHTS[3]);
        out[3 * 4 * BINS..].copy_from_slice(&ch);
        l2_normalise(out);
    }
    let mut global = vec![0f32; GLOBAL_DIM];
    for p in 0..PATCHES {
        for d in 0..DIM {
            global[d] += patches[p * DIM + d];
        }
    }
    l2_normalise(&mut global[..DIM]);
    let hist = crate::histogram::rgb_histogram(input);
    global[DIM..].copy_from_slice(&hist);
    l2_normalise(&mut global);
    Embedding { patches, global }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::preprocess::preprocess;
    use image::RgbImage;

    fn textured(seed: u32) -> RgbImage {
        RgbImage::from_fn(320, 240, |x, y| {
            let v = ((x * 7 + y * 13 + seed * 101) ^ (x * y / 7 + seed)) % 255;
            image::Rgb([v as u8, (v / 2) as u8, (255 - v) as u8])
        })
    }

    #[test]
    fn patches_are_unit_length_and_deterministic() {
        let e = BuiltinEmbedder;
        let input = preprocess(&textured(1), Layout::Paper);
        let a = e.embed_batch(std::slice::from_ref(&input)).unwrap();
        let b = e.embed_batch(&[input]).unwrap();
        assert_eq!(a, b);
        assert_eq!(a[0].patches.len(), PATCHES * DIM);
        for p in 0..PATCHES {
            let n: f32 = a[0].patch(p, DIM).iter().map(|x| x * x).sum();
            assert!((n - 1.0).abs() < 1e-4, "patch {p} norm {n}");
        }
        let g: f32 = a[0].global.iter().map(|x| x * x).sum();
        assert!((g - 1.0).abs() < 1e-4);
    }

    #[test]
    fn brightness_change_barely_moves_patches() {
        let img = textured(3);
        let darker = RgbImage::from_fn(320, 240, |x, y| {
            let p = img.get_pixel(x, y).0;
            image::Rgb([p[0] / 2 + 10, p[1] / 2 + 10, p[2] / 2 + 10])
        });
        let e = BuiltinEmbedder;
        let a = &e.embed_batch(&[preprocess(&img, Layout::Paper)]).unwrap()[0];
        let b = &e
            .embed_batch(&[preprocess(&darker, Layout::Paper)])
            .unwrap()[0];
        let mean_cos: f32 = (0..PATCHES)
            .map(|p| {
                a.patch(p, DIM)
                    .iter()
                    .zip(b.patch(p, DIM))
                    .map(|(x, y)| x * y)
                    .sum::<f32>()
            })
            .sum::<f32>()
            / PATCHES as f32;
        assert!(mean_cos > 0.9, "mean cosine {mean_cos}");
    }
}
