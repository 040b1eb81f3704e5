//! Keypoint detection and description: a DoG scale-space detector with SIFT-style orientation
//! assignment and 128-d gradient-histogram descriptors (Lowe 2004), in pure Rust.
//!
//! Scale- and rotation-aware, deterministic, and cached per image by the verifier. Keypoints are
//! in pixels of the original (upright) image with COLMAP's convention: the centre of the top-left
//! pixel is (0.5, 0.5).

use image::RgbImage;
use rayon::prelude::*;

/// Detector/descriptor settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FeatureConfig {
    /// Images are downscaled so that the long side is at most this many pixels. Default 1024.
    pub max_side: u32,
    /// Keep at most this many keypoints (strongest DoG response). Default 2048.
    pub max_keypoints: usize,
    /// DoG contrast threshold (Lowe: 0.04; COLMAP: 0.02). Default 0.02.
    pub contrast_threshold: f32,
    /// Edge threshold r on the Hessian ratio. Default 10.
    pub edge_threshold: f32,
    /// Start the pyramid at twice the resolution (Lowe's and COLMAP's first octave −1): about
    /// three times more small-scale keypoints, at about four times the extraction cost. Default false.
    pub upsample: bool,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        FeatureConfig {
            max_side: 1024,
            max_keypoints: 2048,
            contrast_threshold: 0.02,
            edge_threshold: 10.0,
            upsample: false,
        }
    }
}

impl FeatureConfig {
    /// Refuses settings the detector cannot work with; the message names the setting as the
    /// command line does.
    pub fn validate(&self) -> Result<(), &'static str> {
        if !(self.contrast_threshold.is_finite() && self.contrast_threshold > 0.0) {
            return Err("--contrast-threshold must be a positive number");
        }
        if self.max_side < 64 {
            return Err("--max-side must be at least 64 pixels");
        }
        if !(self.edge_threshold.is_finite() && self.edge_threshold > 1.0) {
            return Err("the edge threshold must be a number above 1");
        }
        if self.max_keypoints == 0 {
            return Err("--max-keypoints must be at least 1");
        }
        Ok(())
    }
}

/// A keypoint: position (pixels), scale (σ in pixels), orientation (radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoint {
    /// x in original-image pixels (COLMAP convention).
    pub x: f32,
    /// y in original-image pixels.
    pub y: f32,
    /// Blob scale σ in original-image pixels.
    pub scale: f32,
    /// Dominant gradient orientation in radians.
    pub orientation: f32,
    /// |DoG| response, for ranking.
    pub response: f32,
}

/// Features of one image: keypoints and unit-length 128-d descriptors (row-major).
#[derive(Debug, Clone, Default)]
pub struct Features {
    /// Keypoints.
    pub keypoints: Vec<Keypoint>,
    /// `keypoints.len() × 128` values, each row L2-normalised.
    pub descriptors: Vec<f32>,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

/// Descriptor length.
pub const DESC_DIM: usize = 128;

const SCALES: usize = 3;
const SIGMA0: f32 = 1.6;

#[derive(Clone)]
struct Plane {
    w: usize,
    h: usize,
    v: Vec<f32>,
}

impl Plane {
    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        self.v[y * self.w + x]
    }
}

fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    let r = (3.0 * sigma).ceil().max(1.0) as i32;
    let mut k: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f32 = k.iter().sum();
    k.iter_mut().for_each(|x| *x /= s);
    k
}

fn blur(p: &Plane, sigma: f32) -> Plane {
    let k = gaussian_kernel(sigma);
    let r = k.len() / 2;
    let (w, h) = (p.w, p.h);
    // Horizontal pass over a row padded with its edge values, then the vertical pass: both are
    // "output = Σ_tap k[tap] · shifted source row", summed tap by tap in the same order as a
    // per-pixel loop (bit-identical results), in register-sized blocks of the row.
    let mut tmp = vec![0f32; w * h];
    tmp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let src = &p.v[y * w..(y + 1) * w];
        let mut padded = Vec::with_capacity(w + 2 * r);
        padded.extend(std::iter::repeat_n(src[0], r));
        padded.extend_from_slice(src);
        padded.extend(std::iter::repeat_n(src[w - 1], r));
        let srcs: Vec<&[f32]> = (0..k.len()).map(|i| &padded[i..i + w]).collect();
        taps_into(row, &k, &srcs);
    });
    let mut out = vec![0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let srcs: Vec<&[f32]> = (0..k.len())
            .map(|i| {
                let yy = (y + i).saturating_sub(r).min(h - 1);
                &tmp[yy * w..(yy + 1) * w]
            })
            .collect();
        taps_into(row, &k, &srcs);
    });
    Plane { w, h, v: out }
}

/// `row[x] = Σ_i k[i] · srcs[i][x]`, summed in tap order from 0, with AVX2 where the CPU has it.
/// No fused multiply-add on either path, so both give the same bits.
fn taps_into(row: &mut [f32], k: &[f32], srcs: &[&[f32]]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above), the only requirement of the call.
        #[allow(unsafe_code)]
        unsafe {
            taps_into_avx2(row, k, srcs);
        }
        return;
    }
    taps_into_portable(row, k, srcs);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn taps_into_avx2(row: &mut [f32], k: &[f32], srcs: &[&[f32]]) {
    taps_into_portable(row, k, srcs);
}

/// Blocks of 16 outputs held in registers across all taps: one store per block instead of one
/// load and store per tap.
#[inline(always)]
fn taps_into_portable(row: &mut [f32], k: &[f32], srcs: &[&[f32]]) {
    const B: usize = 16;
    let w = row.len();
    let mut x = 0;
    while x + B <= w {
        let mut acc = [0f32; B];
        for (&kv, s) in k.iter().zip(srcs) {
            let s = &s[x..x + B];
            for l in 0..B {
                acc[l] += kv * s[l];
            }
        }
        row[x..x + B].copy_from_slice(&acc);
        x += B;
    }
    for (o, xx) in row[x..].iter_mut().zip(x..) {
        let mut a = 0f32;
        for (&kv, s) in k.iter().zip(srcs) {
            a += kv * s[xx];
        }
        *o = a;
    }
}

fn downsample(p: &Plane) -> Plane {
    let (w, h) = (p.w / 2, p.h / 2);
    let mut v = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            v.push(p.at(2 * x, 2 * y));
        }
    }
    Plane { w, h, v }
}

/// Grayscale plane in [0, 1], area-downscaled so the long side ≤ `max_side`; returns the scale
/// factor from plane pixels to original pixels.
fn gray_plane(rgb: &RgbImage, max_side: u32) -> (Plane, f32) {
    let (w0, h0) = (rgb.width() as usize, rgb.height() as usize);
    let f = (w0.max(h0) as f32 / max_side as f32).max(1.0).ceil() as usize;
    let (w, h) = ((w0 / f).max(1), (h0 / f).max(1));
    let raw = rgb.as_raw();
    let mut v = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for dy in 0..f {
                for dx in 0..f {
                    let i = ((y * f + dy) * w0 + x * f + dx) * 3;
                    acc += 0.299 * f32::from(raw[i])
                        + 0.587 * f32::from(raw[i + 1])
                        + 0.114 * f32::from(raw[i + 2]);
                }
            }
            v[y * w + x] = acc / (255.0 * (f * f) as f32);
        }
    }
    (Plane { w, h, v }, f as f32)
}

struct Octave {
    gauss: Vec<Plane>,
    dog: Vec<Plane>,
}

/// Bilinear 2× upsampling; output pixel centre (x + 0.5)/2 − 0.5 in input coordinates.
/// Separable: each input row is interpolated horizontally once, then output rows blend two of
/// those rows. Every output value is the same expression in the same order as the direct 2-D
/// formula (`top·(1 − fy) + bottom·fy` of two horizontal interpolations), so the result is
/// bit-identical to it, at a quarter of the horizontal work.
fn upsample(p: &Plane) -> Plane {
    let (w, h) = (p.w * 2, p.h * 2);
    // Source column and weight of every output column (the same for every row).
    let taps: Vec<(usize, usize, f32)> = (0..w)
        .map(|x| {
            let sx = ((x as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (p.w - 1) as f32);
            let (x0, fx) = (sx.floor() as usize, sx - sx.floor());
            (x0, (x0 + 1).min(p.w - 1), fx)
        })
        .collect();
    let rows: Vec<Vec<f32>> = (0..p.h)
        .into_par_iter()
        .map(|y| {
            let src = &p.v[y * p.w..(y + 1) * p.w];
            taps.iter()
                .map(|&(x0, x1, fx)| src[x0] * (1.0 - fx) + src[x1] * fx)
                .collect()
        })
        .collect();
    let mut v = vec![0f32; w * h];
    v.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
        let sy = ((y as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (p.h - 1) as f32);
        let (y0, fy) = (sy.floor() as usize, sy - sy.floor());
        let y1 = (y0 + 1).min(p.h - 1);
        for ((o, &top), &bot) in out.iter_mut().zip(&rows[y0]).zip(&rows[y1]) {
            *o = top * (1.0 - fy) + bot * fy;
        }
    });
    Plane { w, h, v }
}

/// `assumed_blur`: blur already in `base` (0.5 for a camera image, 1.0 after 2× upsampling).
fn build_octaves(base: &Plane, assumed_blur: f32) -> Vec<Octave> {
    let k = 2f32.powf(1.0 / SCALES as f32);
    let mut octaves = Vec::new();
    let mut first = blur(base, (SIGMA0 * SIGMA0 - assumed_blur * assumed_blur).sqrt());
    while first.w >= 24 && first.h >= 24 {
        let mut gauss = vec![first.clone()];
        for s in 1..SCALES + 3 {
            let prev = SIGMA0 * k.powi(s as i32 - 1);
            let inc = ((prev * k).powi(2) - prev * prev).sqrt();
            let next = blur(&gauss[s - 1], inc);
            gauss.push(next);
        }
        let dog = gauss
            .windows(2)
            .map(|g| Plane {
                w: g[0].w,
                h: g[0].h,
                v: g[1].v.iter().zip(&g[0].v).map(|(a, b)| a - b).collect(),
            })
            .collect();
        let next_first = downsample(&gauss[SCALES]);
        octaves.push(Octave { gauss, dog });
        first = next_first;
    }
    octaves
}

/// Detects and describes features in `rgb`.
pub fn extract(rgb: &RgbImage, cfg: &FeatureConfig) -> Features {
    let (plane, plane_to_orig) = gray_plane(rgb, cfg.max_side);
    let (base, assumed_blur, scale_to_orig) = if cfg.upsample && plane.w >= 2 && plane.h >= 2 {
        (upsample(&plane), 1.0, plane_to_orig / 2.0)
    } else {
        (plane, 0.5, plane_to_orig)
    };
    let octaves = build_octaves(&base, assumed_blur);
    let thr = 0.5 * cfg.contrast_threshold / SCALES as f32;
    let mut kps: Vec<(Keypoint, usize, usize, f32, f32, f32)> = Vec::new(); // kp, octave, scale idx, ox, oy, σ_oct
    for (o, oct) in octaves.iter().enumerate() {
        let octave_scale = (1usize << o) as f32;
        for s in 1..=SCALES {
            let (d0, d1, d2) = (&oct.dog[s - 1], &oct.dog[s], &oct.dog[s + 1]);
            let (w, h) = (d1.w, d1.h);
            let found: Vec<_> = (5..h.saturating_sub(5))
                .into_par_iter()
                .flat_map_iter(|y| {
                    let mut out = Vec::new();
                    let mask = row_candidates(&d1.v[y * w..(y + 1) * w], thr);
                    for (x, &m) in mask.iter().enumerate() {
                        if !m {
                            continue;
                        }
                        let v = d1.at(x, y);
                        if !is_extremum(d0, d1, d2, x, y, v) {
                            continue;
                        }
                        if let Some(r) = refine(oct, s, x, y, cfg) {
                            out.push(r);
                        }
                    }
                    out.into_iter()
                })
                .collect();
            for (x, y, si, resp) in found {
                let sigma_oct = SIGMA0 * 2f32.powf(si / SCALES as f32);
                // Octave pixel x samples base pixel x·2^o (decimation keeps even pixels), whose
                // centre is at x·2^o + 0.5 in base coordinates; `scale_to_orig` maps base to
                // original pixel units (area downscale ×f, upsampling ×½).
                let kp = Keypoint {
                    x: (x * octave_scale + 0.5) * scale_to_orig,
                    y: (y * octave_scale + 0.5) * scale_to_orig,
                    scale: sigma_oct * octave_scale * scale_to_orig,
                    orientation: 0.0,
                    response: resp,
                };
                kps.push((kp, o, s, x, y, sigma_oct));
            }
        }
    }
    // Strongest first; stable order for determinism.
    kps.sort_by(|a, b| {
        b.0.response
            .total_cmp(&a.0.response)
            .then(a.0.x.total_cmp(&b.0.x))
            .then(a.0.y.total_cmp(&b.0.y))
    });
    kps.truncate(cfg.max_keypoints);
    // Keypoints level by level, so each Gaussian level's gradients can be computed once when
    // its keypoints' windows cover it several times over (dense keypoints); results go back to
    // the strongest-first order.
    let mut levels: std::collections::BTreeMap<(usize, usize), Vec<usize>> =
        std::collections::BTreeMap::new();
    for (i, k) in kps.iter().enumerate() {
        levels.entry((k.1, k.2)).or_default().push(i);
    }
    let mut described: Vec<Vec<(Keypoint, [f32; DESC_DIM])>> = vec![Vec::new(); kps.len()];
    for ((o, s), idx) in levels {
        let g = &octaves[o].gauss[s];
        let cover: usize = idx
            .iter()
            .map(|&i| (2 * describe_radius(kps[i].5) as usize + 1).pow(2))
            .sum();
        let grads = if cover > 2 * g.w * g.h {
            Gradients::planes(g)
        } else {
            Gradients::OnTheFly(g)
        };
        let out: Vec<Vec<(Keypoint, [f32; DESC_DIM])>> = idx
            .par_iter()
            .map(|&i| {
                let (kp, _, _, x, y, sigma) = &kps[i];
                orientations(&grads, *x, *y, *sigma)
                    .into_iter()
                    .map(|ori| {
                        let mut k = *kp;
                        k.orientation = ori;
                        (k, describe(&grads, *x, *y, *sigma, ori))
                    })
                    .collect()
            })
            .collect();
        for (&i, d) in idx.iter().zip(out) {
            described[i] = d;
        }
    }
    let mut feats = Features {
        width: rgb.width(),
        height: rgb.height(),
        ..Default::default()
    };
    for (k, d) in described.into_iter().flatten() {
        if feats.keypoints.len() >= cfg.max_keypoints {
            break;
        }
        feats.keypoints.push(k);
        feats.descriptors.extend_from_slice(&d);
    }
    feats
}

/// Pixels 5..w−5 of a DoG row that pass the contrast threshold and beat both horizontal
/// neighbours: a necessary condition of [`is_extremum`] (two of its 26 comparisons, with the same
/// strictness), computed for the whole row without branches, so the per-pixel test runs only on
/// the few pixels that pass it. The keypoints found are the same, in the same order.
#[allow(clippy::needless_bitwise_bool)] // `&` keeps the loop free of branches
fn row_candidates(row: &[f32], thr: f32) -> Vec<bool> {
    let w = row.len();
    let mut mask = vec![false; w];
    if w < 11 {
        return mask;
    }
    let (left, mid, right) = (&row[4..w - 6], &row[5..w - 5], &row[6..w - 4]);
    for (((m, &v), &l), &r) in mask[5..w - 5].iter_mut().zip(mid).zip(left).zip(right) {
        let max = (v > 0.0) & (v > l) & (v > r);
        let min = (v <= 0.0) & (v < l) & (v < r);
        *m = (v.abs() > thr) & (max | min);
    }
    mask
}

fn is_extremum(d0: &Plane, d1: &Plane, d2: &Plane, x: usize, y: usize, v: f32) -> bool {
    // Same-level neighbours first: they are the most correlated with v, so most candidates fail
    // there after a comparison or two. The answer does not depend on the order.
    let beaten = |u: f32| if v > 0.0 { u >= v } else { u <= v };
    for yy in y - 1..=y + 1 {
        for xx in x - 1..=x + 1 {
            if (xx != x || yy != y) && beaten(d1.at(xx, yy)) {
                return false;
            }
        }
    }
    for p in [d0, d2] {
        for yy in y - 1..=y + 1 {
            for xx in x - 1..=x + 1 {
                if beaten(p.at(xx, yy)) {
                    return false;
                }
            }
        }
    }
    true
}

/// Quadratic refinement; returns (x, y, fractional scale index, |response|) in octave pixels.
fn refine(
    oct: &Octave,
    s: usize,
    x: usize,
    y: usize,
    cfg: &FeatureConfig,
) -> Option<(f32, f32, f32, f32)> {
    let (d0, d1, d2) = (&oct.dog[s - 1], &oct.dog[s], &oct.dog[s + 1]);
    let dx = (d1.at(x + 1, y) - d1.at(x - 1, y)) / 2.0;
    let dy = (d1.at(x, y + 1) - d1.at(x, y - 1)) / 2.0;
    let ds = (d2.at(x, y) - d0.at(x, y)) / 2.0;
    let v2 = 2.0 * d1.at(x, y);
    let dxx = d1.at(x + 1, y) + d1.at(x - 1, y) - v2;
    let dyy = d1.at(x, y + 1) + d1.at(x, y - 1) - v2;
    let dss = d2.at(x, y) + d0.at(x, y) - v2;
    let dxy = (d1.at(x + 1, y + 1) - d1.at(x - 1, y + 1) - d1.at(x + 1, y - 1)
        + d1.at(x - 1, y - 1))
        / 4.0;
    let dxs = (d2.at(x + 1, y) - d2.at(x - 1, y) - d0.at(x + 1, y) + d0.at(x - 1, y)) / 4.0;
    let dys = (d2.at(x, y + 1) - d2.at(x, y - 1) - d0.at(x, y + 1) + d0.at(x, y - 1)) / 4.0;
    let hm = nalgebra::Matrix3::new(dxx, dxy, dxs, dxy, dyy, dys, dxs, dys, dss);
    let off = hm.lu().solve(&nalgebra::Vector3::new(-dx, -dy, -ds))?;
    if off.iter().any(|v| v.abs() > 0.6) {
        // Keep the integer location but trust only small offsets.
        return None;
    }
    let resp = d1.at(x, y) + 0.5 * (dx * off[0] + dy * off[1] + ds * off[2]);
    if resp.abs() < cfg.contrast_threshold / SCALES as f32 {
        return None;
    }
    let tr = dxx + dyy;
    let det = dxx * dyy - dxy * dxy;
    let r = cfg.edge_threshold;
    if det <= 0.0 || tr * tr * r >= (r + 1.0) * (r + 1.0) * det {
        return None;
    }
    Some((
        x as f32 + off[0],
        y as f32 + off[1],
        s as f32 + off[2],
        resp.abs(),
    ))
}

#[inline]
fn grad(g: &Plane, x: usize, y: usize) -> (f32, f32) {
    (
        g.at(x + 1, y) - g.at(x - 1, y),
        g.at(x, y + 1) - g.at(x, y - 1),
    )
}

/// Gradient magnitude and angle (`atan2`, radians) at interior pixel (x, y): the one expression
/// both [`Gradients`] variants use.
#[inline]
fn mag_angle(g: &Plane, x: usize, y: usize) -> (f32, f32) {
    let (gx, gy) = grad(g, x, y);
    ((gx * gx + gy * gy).sqrt(), gy.atan2(gx))
}

/// Gradient magnitude and angle (`atan2`, radians) of a Gaussian level's interior pixels:
/// computed per sample, or read from planes computed once for the level. The same expressions
/// either way, so the features are identical bit for bit; planes pay off when keypoint windows
/// overlap (8 192 keypoints cover the first octave about seven times over).
enum Gradients<'a> {
    OnTheFly(&'a Plane),
    Planes {
        w: usize,
        h: usize,
        mag: Vec<f32>,
        ang: Vec<f32>,
    },
}

impl Gradients<'_> {
    fn planes(g: &Plane) -> Gradients<'static> {
        let (w, h) = (g.w, g.h);
        let mut mag = vec![0f32; w * h];
        let mut ang = vec![0f32; w * h];
        mag.par_chunks_mut(w)
            .zip(ang.par_chunks_mut(w))
            .enumerate()
            .filter(|(y, _)| *y >= 1 && *y + 1 < h)
            .for_each(|(y, (m, a))| {
                for x in 1..w.saturating_sub(1) {
                    (m[x], a[x]) = mag_angle(g, x, y);
                }
            });
        Gradients::Planes { w, h, mag, ang }
    }

    /// Width and height of the level.
    fn size(&self) -> (usize, usize) {
        match self {
            Gradients::OnTheFly(g) => (g.w, g.h),
            Gradients::Planes { w, h, .. } => (*w, *h),
        }
    }

    /// (magnitude, angle) at interior pixel (x, y).
    #[inline]
    fn at(&self, x: usize, y: usize) -> (f32, f32) {
        match self {
            Gradients::OnTheFly(g) => mag_angle(g, x, y),
            Gradients::Planes { w, mag, ang, .. } => (mag[y * w + x], ang[y * w + x]),
        }
    }
}

/// `x.floor()`, inline: the baseline x86-64 target has no SSE4.1 `roundss`, so `f32::floor` is a
/// library call per descriptor sample. Floor is exact, so this gives the same bits (the sign of
/// zero included) for |x| < 2²³; beyond that every f32 is an integer and the library is asked.
#[inline]
fn floor(x: f32) -> f32 {
    if x.is_nan() || x.abs() >= 8_388_608.0 {
        return x.floor();
    }
    let t = x as i32 as f32; // toward zero, exact here
    (if t > x { t - 1.0 } else { t }).copysign(x)
}

/// `a.rem_euclid(TAU)`, inline for |a| < 2·TAU (gradient angles, and their difference to an
/// orientation): the same bits as `fmodf`, whose result `a ∓ TAU` is exact in that range
/// (Sterbenz) and carries the sign of `a`; then the same `r + TAU` for a negative remainder.
#[inline]
fn wrap_tau(a: f32) -> f32 {
    use std::f32::consts::TAU;
    let r = if a.abs() < TAU {
        a
    } else if a.abs() < 2.0 * TAU {
        (if a > 0.0 { a - TAU } else { a + TAU }).copysign(a)
    } else {
        return a.rem_euclid(TAU);
    };
    if r < 0.0 {
        r + TAU
    } else {
        r
    }
}

/// Half-size of the descriptor's sampling window for blob scale `sigma` (octave pixels).
fn describe_radius(sigma: f32) -> i32 {
    (3.0 * sigma * std::f32::consts::SQRT_2 * 5.0 * 0.5).round() as i32
}

/// Dominant orientations: peaks of a 36-bin histogram ≥ 0.8 × max (at most two).
fn orientations(g: &Gradients, x: f32, y: f32, sigma: f32) -> Vec<f32> {
    let (gw, gh) = g.size();
    let sw = 1.5 * sigma;
    let r = (3.0 * sw).round() as i32;
    let (cx, cy) = (x.round() as i32, y.round() as i32);
    let mut hist = [0f32; 36];
    for dy in -r..=r {
        for dx in -r..=r {
            let (xx, yy) = (cx + dx, cy + dy);
            if xx < 1 || yy < 1 || xx >= gw as i32 - 1 || yy >= gh as i32 - 1 {
                continue;
            }
            let (mag, ang) = g.at(xx as usize, yy as usize);
            let wgt = (-((dx * dx + dy * dy) as f32) / (2.0 * sw * sw)).exp();
            let a = wrap_tau(ang);
            let b = ((a / std::f32::consts::TAU * 36.0) as usize).min(35);
            hist[b] += wgt * mag;
        }
    }
    // Smooth twice with [1 1 1]/3.
    for _ in 0..2 {
        let h0 = hist;
        for i in 0..36 {
            hist[i] = (h0[(i + 35) % 36] + h0[i] + h0[(i + 1) % 36]) / 3.0;
        }
    }
    let max = hist.iter().copied().fold(0.0, f32::max);
    if max <= 0.0 {
        return vec![0.0];
    }
    let mut peaks: Vec<(f32, f32)> = Vec::new();
    for i in 0..36 {
        let (l, c, rr) = (hist[(i + 35) % 36], hist[i], hist[(i + 1) % 36]);
        if c > l && c > rr && c >= 0.8 * max {
            let off = 0.5 * (l - rr) / (l - 2.0 * c + rr);
            let bin = (i as f32 + off + 0.5).rem_euclid(36.0);
            peaks.push((c, bin / 36.0 * std::f32::consts::TAU));
        }
    }
    peaks.sort_by(|a, b| b.0.total_cmp(&a.0));
    peaks.truncate(2);
    peaks.into_iter().map(|p| p.1).collect()
}

/// 4×4 spatial × 8 orientation histogram, trilinear interpolation, normalise–clip–normalise.
fn describe(g: &Gradients, x: f32, y: f32, sigma: f32, ori: f32) -> [f32; DESC_DIM] {
    let (gw, gh) = g.size();
    let hist_w = 3.0 * sigma;
    let radius = describe_radius(sigma);
    let (c, s) = (ori.cos(), ori.sin());
    let (cx, cy) = (x.round() as i32, y.round() as i32);
    let mut h = [0f32; DESC_DIM];
    for dy in -radius..=radius {
        for dx in -radius..=radius {
            let (xx, yy) = (cx + dx, cy + dy);
            if xx < 1 || yy < 1 || xx >= gw as i32 - 1 || yy >= gh as i32 - 1 {
                continue;
            }
            let (fx, fy) = (xx as f32 - x, yy as f32 - y);
            let rx = (c * fx + s * fy) / hist_w;
            let ry = (-s * fx + c * fy) / hist_w;
            let (bx, by) = (rx + 1.5, ry + 1.5);
            if bx <= -1.0 || bx >= 4.0 || by <= -1.0 || by >= 4.0 {
                continue;
            }
            let (mag, ang) = g.at(xx as usize, yy as usize);
            let a = wrap_tau(ang - ori);
            let bo = a / std::f32::consts::TAU * 8.0;
            let wgt = (-(rx * rx + ry * ry) / 8.0).exp() * mag;
            let (x0, y0, o0) = (floor(bx), floor(by), floor(bo));
            let (fxr, fyr, fo) = (bx - x0, by - y0, bo - o0);
            for (iy, wy) in [(y0 as i32, 1.0 - fyr), (y0 as i32 + 1, fyr)] {
                if !(0..4).contains(&iy) {
                    continue;
                }
                for (ix, wx) in [(x0 as i32, 1.0 - fxr), (x0 as i32 + 1, fxr)] {
                    if !(0..4).contains(&ix) {
                        continue;
                    }
                    for (io, wo) in [(o0 as i32, 1.0 - fo), (o0 as i32 + 1, fo)] {
                        let io = io.rem_euclid(8) as usize;
                        h[(iy as usize * 4 + ix as usize) * 8 + io] += wgt * wy * wx * wo;
                    }
                }
            }
        }
    }
    let n = h.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
    h.iter_mut().for_each(|v| *v = (*v / n).min(0.2));
    let n = h.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
    h.iter_mut().for_each(|v| *v /= n);
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A test image with many keypoints: 150 blobs of several sizes at pseudo-random places.
    fn texture() -> RgbImage {
        let blobs: Vec<(f32, f32, f32, f32)> = (0..150u32)
            .map(|i| {
                let h = i.wrapping_mul(2_654_435_761);
                let (x, y) = ((h % 320) as f32, ((h >> 9) % 240) as f32);
                let sigma = 1.5 + (i % 5) as f32;
                let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
                (x, y, sigma, sign)
            })
            .collect();
        RgbImage::from_fn(320, 240, |x, y| {
            let mut v = 128.0f32;
            for &(cx, cy, s, sign) in &blobs {
                let (dx, dy) = (x as f32 - cx, y as f32 - cy);
                v += sign * 90.0 * (-(dx * dx + dy * dy) / (2.0 * s * s)).exp();
            }
            let v = v.clamp(0.0, 255.0) as u8;
            image::Rgb([v, v, v])
        })
    }

    #[test]
    fn inline_floor_and_angle_wrap_give_the_library_bits() {
        let mut xs: Vec<f32> = vec![0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 3.999_999_8, -3.999_999_8];
        xs.extend([
            8_388_607.5,
            -8_388_607.5,
            1e9,
            -1e9,
            f32::INFINITY,
            f32::NEG_INFINITY,
        ]);
        let tau = std::f32::consts::TAU;
        xs.extend([
            tau,
            -tau,
            2.0 * tau,
            -2.0 * tau,
            tau.next_up(),
            (-tau).next_down(),
        ]);
        // A dense sweep over the range descriptors use.
        xs.extend((0..200_000).map(|i| (i as f32 - 100_000.0) * 2.5e-4 * 1.37));
        for &x in &xs {
            assert_eq!(floor(x).to_bits(), x.floor().to_bits(), "floor({x})");
            assert_eq!(
                wrap_tau(x).to_bits(),
                x.rem_euclid(tau).to_bits(),
                "wrap_tau({x})"
            );
        }
        assert!(floor(f32::NAN).is_nan() && wrap_tau(f32::NAN).is_nan());
    }

    #[test]
    fn gradient_planes_equal_per_sample_gradients() {
        let g = gray_plane(&texture(), 1024).0;
        let (fly, planes) = (Gradients::OnTheFly(&g), Gradients::planes(&g));
        for y in 1..g.h - 1 {
            for x in 1..g.w - 1 {
                let (a, b) = (fly.at(x, y), planes.at(x, y));
                assert_eq!(
                    (a.0.to_bits(), a.1.to_bits()),
                    (b.0.to_bits(), b.1.to_bits())
                );
            }
        }
    }

    #[test]
    fn row_candidates_keep_every_extremum_and_only_pixels_above_threshold() {
        let base = gray_plane(&texture(), 1024).0;
        let octaves = build_octaves(&base, 0.5);
        let thr = 0.5 * 0.02 / SCALES as f32;
        let (mut extrema, mut kept, mut pixels) = (0, 0, 0);
        for oct in &octaves {
            for s in 1..=SCALES {
                let (d0, d1, d2) = (&oct.dog[s - 1], &oct.dog[s], &oct.dog[s + 1]);
                for y in 5..d1.h.saturating_sub(5) {
                    let mask = row_candidates(&d1.v[y * d1.w..(y + 1) * d1.w], thr);
                    for (x, &m) in mask.iter().enumerate() {
                        let inside = (5..d1.w.saturating_sub(5)).contains(&x);
                        let v = d1.at(x, y);
                        let full = inside && v.abs() > thr && is_extremum(d0, d1, d2, x, y, v);
                        assert!(!full || m, "extremum at ({x}, {y}) dropped");
                        assert!(!m || (inside && v.abs() > thr));
                        extrema += usize::from(full);
                        kept += usize::from(m);
                        pixels += 1;
                    }
                }
            }
        }
        assert!(extrema > 50, "{extrema} extrema: the test proves little");
        // The point of the mask: most pixels never reach the 26-neighbour test.
        assert!(kept * 4 < pixels, "{kept} of {pixels} pixels kept");
    }

    #[test]
    fn more_keypoints_extend_the_strongest_ones() {
        // The verifier decides on a prefix of a denser extraction (`--database`): that prefix must
        // be exactly the sparser extraction, bit for bit.
        let img = texture();
        let few = FeatureConfig {
            max_keypoints: 60,
            upsample: true,
            ..FeatureConfig::default()
        };
        let many = FeatureConfig {
            max_keypoints: 600,
            ..few
        };
        let (a, b) = (extract(&img, &few), extract(&img, &many));
        assert_eq!(a.keypoints.len(), 60);
        assert!(
            b.keypoints.len() > 3 * a.keypoints.len(),
            "{}",
            b.keypoints.len()
        );
        assert_eq!(a.keypoints[..], b.keypoints[..60]);
        let bits = |d: &[f32]| d.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.descriptors), bits(&b.descriptors[..60 * DESC_DIM]));
    }

    #[test]
    fn separable_upsampling_is_bit_identical_to_the_direct_formula() {
        for (w, h) in [(7usize, 5usize), (1, 3), (32, 17)] {
            let p = Plane {
                w,
                h,
                v: (0..w * h)
                    .map(|k| ((k * 7919) % 97) as f32 / 97.0)
                    .collect(),
            };
            let up = upsample(&p);
            for y in 0..2 * h {
                let sy = ((y as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (h - 1) as f32);
                let (y0, fy) = (sy.floor() as usize, sy - sy.floor());
                let y1 = (y0 + 1).min(h - 1);
                for x in 0..2 * w {
                    let sx = ((x as f32 + 0.5) / 2.0 - 0.5).clamp(0.0, (w - 1) as f32);
                    let (x0, fx) = (sx.floor() as usize, sx - sx.floor());
                    let x1 = (x0 + 1).min(w - 1);
                    let top = p.at(x0, y0) * (1.0 - fx) + p.at(x1, y0) * fx;
                    let bot = p.at(x0, y1) * (1.0 - fx) + p.at(x1, y1) * fx;
                    let want = top * (1.0 - fy) + bot * fy;
                    assert_eq!(
                        up.at(x, y).to_bits(),
                        want.to_bits(),
                        "{w}×{h} at ({x}, {y})"
                    );
                }
            }
        }
    }

    fn blobs(shift: u32) -> RgbImage {
        RgbImage::from_fn(300, 240, |x, y| {
            let mut v = 40.0f32;
            for (i, (cx, cy)) in [(60u32, 50u32), (150, 120), (230, 80), (90, 180), (200, 200)]
                .iter()
                .enumerate()
            {
                let (dx, dy) = (x as f32 - (cx + shift) as f32, y as f32 - *cy as f32);
                v += 180.0 * (-(dx * dx + dy * dy) / (2.0 * (4.0 + i as f32 * 2.0).powi(2))).exp();
            }
            let v = v.min(255.0) as u8;
            image::Rgb([v, v, v])
        })
    }

    #[test]
    fn detects_blobs_and_follows_a_shift() {
        let cfg = FeatureConfig::default();
        let a = extract(&blobs(0), &cfg);
        let b = extract(&blobs(10), &cfg);
        assert!(a.keypoints.len() >= 5, "{} keypoints", a.keypoints.len());
        // The strongest keypoints of b sit 10 px right of a's.
        let k = &a.keypoints[0];
        let moved = b
            .keypoints
            .iter()
            .any(|q| (q.x - k.x - 10.0).abs() < 1.5 && (q.y - k.y).abs() < 1.5);
        assert!(moved, "{k:?} not found shifted in b");
        for d in a.descriptors.chunks(DESC_DIM) {
            let n: f32 = d.iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-3);
        }
    }

    #[test]
    fn flat_image_has_no_features() {
        let img = RgbImage::from_pixel(100, 100, image::Rgb([128, 128, 128]));
        assert!(extract(&img, &FeatureConfig::default())
            .keypoints
            .is_empty());
        let tiny = RgbImage::from_pixel(1, 1, image::Rgb([0, 0, 0]));
        assert!(extract(&tiny, &FeatureConfig::default())
            .keypoints
            .is_empty());
    }
}
