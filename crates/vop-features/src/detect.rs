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

/// Revision of the extractor's arithmetic, part of every feature cache key: features cached by an
/// extractor that computes other bits are misses, never mixed with new ones. Revision 2: the
/// polynomial atan2 and separable window weights of the vectorised descriptor. Revision 3: the
/// upsampled pyramid's octaves ≥ 0 are the image's own pyramid ([`extract_many`]).
pub const EXTRACTOR_REVISION: u32 = 3;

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

/// Level buffers reused from one photo to the next on the same thread.
///
/// A 1024-px photo's pyramid is about 190 MB of levels; allocated fresh for every photo they cost
/// a memset (calloc of reused heap memory) or page faults (fresh mappings), about 30 ms per photo.
/// Every value of a level is written before it is read, so a reused buffer needs no clearing: a
/// buffer of the right length is taken as it is. [`release`](scratch::release) empties the
/// calling thread's pool (the stages that extract call it on every worker when they end).
pub mod scratch {
    use std::cell::RefCell;

    /// At most this many buffers are kept per thread: the upsampled octave's 11 levels and the
    /// next three octaves' (the smaller ones cost little to allocate).
    const KEEP: usize = 44;

    thread_local! {
        static POOL: RefCell<Vec<Vec<f32>>> = const { RefCell::new(Vec::new()) };
    }

    /// A buffer of `n` values whose every value the caller overwrites before reading it.
    pub(crate) fn plane(n: usize) -> Vec<f32> {
        POOL.with_borrow_mut(|pool| {
            let at = pool
                .iter()
                .position(|v| v.len() == n)
                .or_else(|| pool.iter().position(|v| v.capacity() >= n));
            at.map(|i| {
                let mut v = pool.swap_remove(i);
                // Same length: nothing written. Otherwise the new tail is zeroed once.
                v.resize(n, 0.0);
                v
            })
        })
        .unwrap_or_else(|| vec![0f32; n])
    }

    /// Gives buffers back to the calling thread's pool.
    pub(crate) fn recycle(buffers: impl Iterator<Item = Vec<f32>>) {
        POOL.with_borrow_mut(|pool| {
            for b in buffers {
                if pool.len() < KEEP && b.capacity() > 0 {
                    pool.push(b);
                }
            }
        });
    }

    /// Frees the calling thread's pool.
    pub fn release() {
        POOL.with_borrow_mut(Vec::clear);
    }

    /// Frees the pool of the calling thread and of every thread of the current rayon pool.
    pub fn release_all() {
        release();
        rayon::broadcast(|_| release());
    }

    /// Calls [`release_all`] when dropped: held by a stage that extracts, whichever way it ends.
    pub struct ReleaseOnDrop;

    impl Drop for ReleaseOnDrop {
        fn drop(&mut self) {
            release_all();
        }
    }
}

/// Rows per band of [`blur_and_dog`]: bands are the unit of parallel work, each recomputing the
/// 2r horizontal rows its neighbours also need.
const BLUR_BAND: usize = 64;

fn blur(p: &Plane, sigma: f32) -> Plane {
    blur_and_dog(p, sigma, false).0
}

/// The Gaussian blur of `p` and, with `dog`, the difference `blur − p` (the next DoG level),
/// computed row by row while both rows are in cache.
///
/// Horizontal pass over a row padded with its edge values, then the vertical pass: both are
/// "output = Σ_tap k[tap] · shifted source row", summed tap by tap in the same order as a
/// per-pixel loop (bit-identical results), in register-sized blocks of the row. The horizontal
/// rows live in a ring of 2r + 1 rows instead of a whole intermediate plane, with a row stride
/// padded off the power of two: the vertical taps of a 2048-pixel plane's rows, 8 KB apart, all
/// fell into the same L1 cache sets.
fn blur_and_dog(p: &Plane, sigma: f32, dog: bool) -> (Plane, Option<Plane>) {
    let k = gaussian_kernel(sigma);
    let r = k.len() / 2;
    let (w, h) = (p.w, p.h);
    let stride = w + 16;
    let mut out = scratch::plane(w * h);
    let mut diff = if dog {
        scratch::plane(w * h)
    } else {
        Vec::new()
    };
    let band = BLUR_BAND * w;
    let work = |(b, (chunk, dchunk)): (usize, (&mut [f32], &mut [f32]))| {
        let y0 = b * BLUR_BAND;
        let mut ring = vec![0f32; stride * k.len()];
        let mut padded = Vec::with_capacity(w + 2 * r);
        // Horizontal row of source row t (clamped to the plane) into its ring slot.
        let mut horizontal = |t: isize, ring: &mut [f32]| {
            let yy = t.clamp(0, h as isize - 1) as usize;
            let src = &p.v[yy * w..(yy + 1) * w];
            padded.clear();
            padded.extend(std::iter::repeat_n(src[0], r));
            padded.extend_from_slice(src);
            padded.extend(std::iter::repeat_n(src[w - 1], r));
            let srcs: Vec<&[f32]> = (0..k.len()).map(|i| &padded[i..i + w]).collect();
            let slot = (t + r as isize).rem_euclid(k.len() as isize) as usize;
            taps_into(&mut ring[slot * stride..slot * stride + w], &k, &srcs);
        };
        for t in y0 as isize - r as isize..y0 as isize + r as isize {
            horizontal(t, &mut ring);
        }
        for (j, row) in chunk.chunks_mut(w).enumerate() {
            let y = y0 + j;
            horizontal((y + r) as isize, &mut ring);
            let srcs: Vec<&[f32]> = (0..k.len())
                .map(|i| {
                    let slot = (y + i) % k.len(); // t = y − r + i, slot (t + r) mod (2r + 1)
                    &ring[slot * stride..slot * stride + w]
                })
                .collect();
            taps_into(row, &k, &srcs);
            if dog {
                let prev = &p.v[y * w..(y + 1) * w];
                for ((d, &a), &b) in dchunk[j * w..(j + 1) * w].iter_mut().zip(&*row).zip(prev) {
                    *d = a - b;
                }
            }
        }
    };
    if dog {
        out.par_chunks_mut(band)
            .zip(diff.par_chunks_mut(band))
            .enumerate()
            .for_each(work);
    } else {
        out.par_chunks_mut(band)
            .map(|c| (c, &mut [][..]))
            .enumerate()
            .for_each(work);
    }
    let dog = dog.then_some(Plane { w, h, v: diff });
    (Plane { w, h, v: out }, dog)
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

/// Blocks of outputs held in registers across all taps: one store per block instead of one load
/// and store per tap. Blocks of 64 (eight AVX2 registers) keep eight independent sums in flight,
/// so the adds' latency is hidden (blocks of 16 waited on it: two sums per three cycles); the
/// row's rest goes in blocks of 8, then one by one. Every output is the same tap-order sum.
#[allow(clippy::inline_always)] // inlined into the AVX2 twin, which must stay AVX2 code
#[inline(always)]
fn taps_into_portable(row: &mut [f32], k: &[f32], srcs: &[&[f32]]) {
    let mut x = taps_blocks::<64>(row, k, srcs, 0);
    x = taps_blocks::<8>(row, k, srcs, x);
    for (o, xx) in row[x..].iter_mut().zip(x..) {
        let mut a = 0f32;
        for (&kv, s) in k.iter().zip(srcs) {
            a += kv * s[xx];
        }
        *o = a;
    }
}

/// [`taps_into_portable`]'s blocks of `B` outputs from `x`; returns where they end.
#[allow(clippy::inline_always)] // as above
#[inline(always)]
fn taps_blocks<const B: usize>(row: &mut [f32], k: &[f32], srcs: &[&[f32]], mut x: usize) -> usize {
    let w = row.len();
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
    x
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
/// With `one`, only the first octave (the upsampled octave −1 of [`extract_many`]).
fn build_octaves(base: &Plane, assumed_blur: f32, one: bool) -> Vec<Octave> {
    let k = 2f32.powf(1.0 / SCALES as f32);
    let mut octaves = Vec::new();
    let mut first = blur(base, (SIGMA0 * SIGMA0 - assumed_blur * assumed_blur).sqrt());
    while first.w >= 24 && first.h >= 24 {
        let mut gauss = vec![first];
        let mut dog = Vec::with_capacity(SCALES + 2);
        for s in 1..SCALES + 3 {
            let prev = SIGMA0 * k.powi(s as i32 - 1);
            let inc = ((prev * k).powi(2) - prev * prev).sqrt();
            let (next, d) = blur_and_dog(&gauss[s - 1], inc, true);
            gauss.push(next);
            dog.extend(d);
        }
        first = downsample(&gauss[SCALES]);
        octaves.push(Octave { gauss, dog });
        if one {
            break;
        }
    }
    octaves
}

/// Detects and describes features in `rgb`.
pub fn extract(rgb: &RgbImage, cfg: &FeatureConfig) -> Features {
    extract_many(rgb, std::slice::from_ref(cfg))
        .pop()
        .unwrap_or_default()
}

/// Whether [`extract_many`] computes `a` and `b` from one pyramid: they may differ only in
/// `upsample` and `max_keypoints`.
fn shares_pyramid(a: &FeatureConfig, b: &FeatureConfig) -> bool {
    a.max_side == b.max_side
        && a.contrast_threshold == b.contrast_threshold
        && a.edge_threshold == b.edge_threshold
}

/// The features of `rgb` for each of `cfgs`, from one pass where they allow it: one pyramid per
/// photo feeds both the bag-of-words embedder (own resolution) and the verifier (upsampled).
///
/// Why that is exact, not an approximation: the upsampled pyramid is the image's own pyramid
/// (octaves 0, 1, …, built from the photo at its resolution) plus one octave −1 built from the 2×
/// bilinear upsampling. A setting without `upsample` keeps the strongest detections of octaves
/// ≥ 0, one with it the strongest of all; a keypoint that both keep is described once, with the
/// same bits in both. So the own-resolution features are those [`extract`] gives alone, and the
/// verifier's are too (it is the same function of the pyramid). Settings that differ in anything
/// but `upsample` and `max_keypoints` are extracted separately.
pub fn extract_many(rgb: &RgbImage, cfgs: &[FeatureConfig]) -> Vec<Features> {
    let Some(first) = cfgs.first() else {
        return Vec::new();
    };
    if !cfgs.iter().all(|c| shares_pyramid(first, c)) {
        return cfgs
            .iter()
            .flat_map(|c| extract_many(rgb, std::slice::from_ref(c)))
            .collect();
    }
    let (plane, plane_to_orig) = gray_plane(rgb, first.max_side);
    let can_upsample = plane.w >= 2 && plane.h >= 2;
    let upsampled = (can_upsample && cfgs.iter().any(|c| c.upsample))
        .then(|| build_octaves(&upsample(&plane), 1.0, true));
    let own = build_octaves(&plane, 0.5, false);
    // (octave number, octave, octave-to-base scale 2^o, base-to-original scale): octave −1 is
    // the upsampled one, its base the 2× plane.
    let mut pyramid: Vec<(i32, &Octave, f32, f32)> = Vec::new();
    if let Some(u) = &upsampled {
        pyramid.extend(u.iter().map(|o| (-1, o, 1.0, plane_to_orig / 2.0)));
    }
    pyramid.extend(
        own.iter()
            .enumerate()
            .map(|(o, oct)| (o as i32, oct, (1usize << o) as f32, plane_to_orig)),
    );
    // Thresholds are the same for all settings (`shares_pyramid`).
    let thr = 0.5 * first.contrast_threshold / SCALES as f32;
    let mut kps: Vec<Detection> = Vec::new();
    for (p, &(_, oct, octave_scale, scale_to_orig)) in pyramid.iter().enumerate() {
        for s in 1..=SCALES {
            let h = oct.dog[s].h;
            let found: Vec<_> = (5..h.saturating_sub(5))
                .into_par_iter()
                .flat_map_iter(|y| extrema_in_row(oct, s, y, thr, first))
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
                kps.push((kp, p, s, x, y, sigma_oct));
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
    // Each setting's detections: the strongest of the octaves it sees.
    let chosen: Vec<Vec<usize>> = cfgs
        .iter()
        .map(|c| {
            let all = c.upsample && can_upsample;
            (0..kps.len())
                .filter(|&i| all || pyramid[kps[i].1].0 >= 0)
                .take(c.max_keypoints)
                .collect()
        })
        .collect();
    let mut wanted = vec![false; kps.len()];
    chosen.iter().flatten().for_each(|&i| wanted[i] = true);
    // Described in the order of their level and row, so consecutive windows share the level's
    // rows in cache (strongest-first order jumps across a 12 MB level), then put back in order.
    let mut order: Vec<usize> = (0..kps.len()).filter(|&i| wanted[i]).collect();
    order.sort_by(|&a, &b| {
        let (ka, kb) = (&kps[a], &kps[b]);
        (ka.1, ka.2)
            .cmp(&(kb.1, kb.2))
            .then(ka.4.total_cmp(&kb.4))
            .then(ka.3.total_cmp(&kb.3))
    });
    let mut described: Vec<Vec<(Keypoint, [f32; DESC_DIM])>> = vec![Vec::new(); kps.len()];
    let out: Vec<_> = order
        .par_iter()
        .map(|&i| {
            let (kp, p, s, x, y, sigma) = &kps[i];
            describe_keypoint(&pyramid[*p].1.gauss[*s], kp, *x, *y, *sigma)
        })
        .collect();
    for (&i, d) in order.iter().zip(out) {
        described[i] = d;
    }
    drop(pyramid);
    // The largest levels first: the pool keeps a bounded number.
    for oct in upsampled.into_iter().flatten().chain(own) {
        scratch::recycle(oct.gauss.into_iter().chain(oct.dog).map(|p| p.v));
    }
    cfgs.iter()
        .zip(&chosen)
        .map(|(c, chosen)| {
            let mut feats = Features {
                width: rgb.width(),
                height: rgb.height(),
                ..Default::default()
            };
            for (k, d) in chosen.iter().flat_map(|&i| &described[i]) {
                if feats.keypoints.len() >= c.max_keypoints {
                    break;
                }
                feats.keypoints.push(*k);
                feats.descriptors.extend_from_slice(d);
            }
            feats
        })
        .collect()
}

/// A keypoint before description: keypoint, position in the pyramid, scale index, x and y in
/// octave pixels, σ in octave pixels.
type Detection = (Keypoint, usize, usize, f32, f32, f32);

/// A keypoint's orientations, each with its descriptor, from Gaussian level `g`.
fn describe_keypoint(
    g: &Plane,
    kp: &Keypoint,
    x: f32,
    y: f32,
    sigma: f32,
) -> Vec<(Keypoint, [f32; DESC_DIM])> {
    orientations(g, x, y, sigma)
        .into_iter()
        .map(|ori| {
            let mut k = *kp;
            k.orientation = ori;
            (k, describe(g, x, y, sigma, ori))
        })
        .collect()
}

/// Refined extrema of DoG level `s` in row `y` (5 ≤ y < h − 5), left to right.
#[inline(never)] // a row is the unit of work, and a named frame in profiles
fn extrema_in_row(
    oct: &Octave,
    s: usize,
    y: usize,
    thr: f32,
    cfg: &FeatureConfig,
) -> Vec<(f32, f32, f32, f32)> {
    let w = oct.dog[s].w;
    let rows = [s - 1, s, s + 1].map(|l| {
        let d = &oct.dog[l].v;
        [y - 1, y, y + 1].map(|r| &d[r * w..(r + 1) * w])
    });
    let mut out = Vec::new();
    for x in row_extrema(rows, thr) {
        out.extend(refine(oct, s, x, y, cfg));
    }
    out
}

/// Pixels 5..w−5 of a DoG row that pass the contrast threshold and are extrema among their 26
/// neighbours (`rows[level][dy]`: the levels below, at and above, the rows above, at and below).
/// A maximum (v > 0) must beat every neighbour strictly, a minimum (v ≤ 0) too: against the
/// neighbours' maximum or minimum, which for finite values is the same as 26 comparisons, computed
/// for the whole row without branches (AVX2 where the CPU has it; only comparisons, so the same
/// pixels on every path).
fn row_extrema(rows: [[&[f32]; 3]; 3], thr: f32) -> Vec<usize> {
    if rows[1][1].len() < 11 {
        return Vec::new();
    }
    let (srcs, mid) = neighbour_rows(&rows);
    #[cfg(target_arch = "x86_64")]
    let found = if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above), the only requirement of the call.
        #[allow(unsafe_code)]
        unsafe {
            extrema_avx2(&srcs, mid, thr)
        }
    } else {
        extrema_from(&srcs, mid, thr, 0)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let found = extrema_from(&srcs, mid, thr, 0);
    found.into_iter().map(|i| i + 5).collect()
}

/// The 26 neighbour rows of interior pixel i (`srcs[j][i]`) and the pixels themselves, each cut
/// to the n = w − 10 interior pixels.
fn neighbour_rows<'a>(rows: &[[&'a [f32]; 3]; 3]) -> ([&'a [f32]; 26], &'a [f32]) {
    let n = rows[1][1].len() - 10;
    let mut srcs: [&[f32]; 26] = [&[]; 26];
    let mut j = 0;
    for (l, level) in rows.iter().enumerate() {
        for (dy, row) in level.iter().enumerate() {
            for dx in 0..3 {
                if (l, dy, dx) != (1, 1, 1) {
                    srcs[j] = &row[4 + dx..4 + dx + n];
                    j += 1;
                }
            }
        }
    }
    (srcs, &rows[1][1][5..5 + n])
}

/// [`extrema_from`] eight pixels at a time in registers: the 26 neighbours' maximum and minimum
/// (`max_ps(u, h)` is `u > h ? u : h`, so a NaN neighbour is skipped as the comparisons skip
/// it), then the tests as bit masks; the rest of the row one pixel at a time.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn extrema_avx2(srcs: &[&[f32]; 26], mid: &[f32], thr: f32) -> Vec<usize> {
    use std::arch::x86_64::{
        _mm256_and_ps, _mm256_castsi256_ps, _mm256_cmp_ps, _mm256_loadu_ps, _mm256_max_ps,
        _mm256_min_ps, _mm256_movemask_ps, _mm256_or_ps, _mm256_set1_epi32, _mm256_set1_ps,
        _mm256_setzero_ps, _CMP_GT_OQ, _CMP_LE_OQ, _CMP_LT_OQ,
    };
    let n = mid.len();
    let mut found = Vec::new();
    let (zero, tv) = (_mm256_setzero_ps(), _mm256_set1_ps(thr));
    let abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff));
    let mut x = 0;
    while x + 8 <= n {
        let (mut hi, mut lo) = (_mm256_set1_ps(f32::MIN), _mm256_set1_ps(f32::MAX));
        for s in srcs {
            // SAFETY: every neighbour row has n values and x + 8 ≤ n; loadu needs no alignment.
            #[allow(unsafe_code)]
            let u = unsafe { _mm256_loadu_ps(s.as_ptr().add(x)) };
            hi = _mm256_max_ps(u, hi);
            lo = _mm256_min_ps(u, lo);
        }
        // SAFETY: as above, `mid` has n values.
        #[allow(unsafe_code)]
        let v = unsafe { _mm256_loadu_ps(mid.as_ptr().add(x)) };
        let max = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GT_OQ>(v, zero),
            _mm256_cmp_ps::<_CMP_GT_OQ>(v, hi),
        );
        let min = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_LE_OQ>(v, zero),
            _mm256_cmp_ps::<_CMP_LT_OQ>(v, lo),
        );
        let strong = _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_and_ps(v, abs_mask), tv);
        let mut bits = _mm256_movemask_ps(_mm256_and_ps(strong, _mm256_or_ps(max, min))) as u32;
        while bits != 0 {
            found.push(x + bits.trailing_zeros() as usize);
            bits &= bits - 1;
        }
        x += 8;
    }
    found.extend(extrema_from(srcs, mid, thr, x));
    found
}

/// Interior pixels from `x0` on that are extrema (indices into `mid`), one pixel at a time.
#[allow(clippy::needless_bitwise_bool)] // `&`: the same tests as the vector code
fn extrema_from(srcs: &[&[f32]; 26], mid: &[f32], thr: f32, x0: usize) -> Vec<usize> {
    (x0..mid.len())
        .filter(|&i| {
            let (hi, lo) = srcs.iter().fold((f32::MIN, f32::MAX), |(h, l), s| {
                let u = s[i];
                (if u > h { u } else { h }, if u < l { u } else { l })
            });
            let v = mid[i];
            let max = (v > 0.0) & (v > hi);
            let min = (v <= 0.0) & (v < lo);
            (v.abs() > thr) & (max | min)
        })
        .collect()
}

/// The 26-neighbour test, one pixel at a time: the reference [`row_extrema`] is tested against.
#[cfg(test)]
fn is_extremum(d0: &Plane, d1: &Plane, d2: &Plane, x: usize, y: usize, v: f32) -> bool {
    let beaten = |u: f32| if v > 0.0 { u >= v } else { u <= v };
    for (p, centre) in [(d0, false), (d1, true), (d2, false)] {
        for yy in y - 1..=y + 1 {
            for xx in x - 1..=x + 1 {
                if !(centre && xx == x && yy == y) && beaten(p.at(xx, yy)) {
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

/// Minimax coefficients of atan(t)/t as a polynomial in t² on [0, 1] (fitted for this crate):
/// the f32 evaluation below is within 3.3·10⁻⁷ rad of atan on [0, 1], and [`atan2_fast`] within
/// 6·10⁻⁷ rad of atan2 (about 2.5 ulps of π), tested.
const ATAN_COEFFS: [f32; 7] = [
    0.999_996_1,
    -0.333_173_7,
    0.198_078_16,
    -0.132_333_43,
    0.079_623_67,
    -0.033_604_22,
    0.006_811_792_5,
];

/// `y.atan2(x)` for finite arguments, without a library call and without branches (selects
/// only), so the gradient rows vectorise: glibc's atan2f was the largest single cost of
/// extraction (28 %). Plain multiplies and adds (no fused multiply-add), so every CPU and the
/// vectorised loop give the same bits. Range [−π, π]; (0, 0) gives 0 as atan2 does.
#[inline(always)]
fn atan2_fast(y: f32, x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let swap = ay > ax;
    let (num, den) = if swap { (ax, ay) } else { (ay, ax) };
    let t = if den > 0.0 { num / den } else { 0.0 };
    let z = t * t;
    let c = &ATAN_COEFFS;
    let p = (((((c[6] * z + c[5]) * z + c[4]) * z + c[3]) * z + c[2]) * z + c[1]) * z + c[0];
    let r = p * t;
    let r = if swap { FRAC_PI_2 - r } else { r };
    let r = if x < 0.0 { PI - r } else { r };
    if y < 0.0 {
        -r
    } else {
        r
    }
}

/// Gradient magnitude and angle (radians, [`atan2_fast`]) of central differences: the one
/// expression every gradient source uses.
#[allow(clippy::inline_always)] // inlined into the AVX2 twin, which must stay AVX2 code
#[inline(always)]
fn mag_angle_of(gx: f32, gy: f32) -> (f32, f32) {
    ((gx * gx + gy * gy).sqrt(), atan2_fast(gy, gx))
}

/// Gradient magnitude and angle of level `g` at pixels `x0..x0 + mag.len()` of interior row `y`
/// (central differences): computed per window row when a keypoint needs them, vectorised (AVX2
/// where the CPU has it, the same expressions and bits either way), so no full-level gradient
/// planes (12 MB each in the first octave) are kept.
fn gradient_row(g: &Plane, y: usize, x0: usize, mag: &mut [f32], ang: &mut [f32]) {
    let n = mag.len();
    let w = g.w;
    let row = &g.v[y * w + x0 - 1..=y * w + x0 + n];
    let up = &g.v[(y - 1) * w + x0..(y - 1) * w + x0 + n];
    let down = &g.v[(y + 1) * w + x0..(y + 1) * w + x0 + n];
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above), the only requirement of the call.
        #[allow(unsafe_code)]
        unsafe {
            gradient_row_avx2(row, up, down, mag, ang);
        }
        return;
    }
    gradient_row_portable(row, up, down, mag, ang);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn gradient_row_avx2(row: &[f32], up: &[f32], down: &[f32], mag: &mut [f32], ang: &mut [f32]) {
    gradient_row_portable(row, up, down, mag, ang);
}

#[allow(clippy::inline_always)] // inlined into the AVX2 twin, which must stay AVX2 code
#[inline(always)]
fn gradient_row_portable(row: &[f32], up: &[f32], down: &[f32], mag: &mut [f32], ang: &mut [f32]) {
    let n = mag.len();
    let (left, right) = (&row[..n], &row[2..n + 2]);
    let (up, down, ang) = (&up[..n], &down[..n], &mut ang[..n]);
    for i in 0..n {
        (mag[i], ang[i]) = mag_angle_of(right[i] - left[i], down[i] - up[i]);
    }
}

/// `exp(−d² / (2σ²))` for d = −r..=r: the Gaussian window of a keypoint is separable, so the
/// window needs 2r + 1 exponentials instead of one per sample.
fn gauss_table(r: i32, offset: f32, sigma: f32) -> Vec<f32> {
    let k = 1.0 / (2.0 * sigma * sigma);
    (-r..=r)
        .map(|d| {
            let f = d as f32 + offset;
            (-(f * f) * k).exp()
        })
        .collect()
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
fn orientations(g: &Plane, x: f32, y: f32, sigma: f32) -> Vec<f32> {
    use std::f32::consts::TAU;
    let sw = 1.5 * sigma;
    let r = (3.0 * sw).round() as i32;
    let (cx, cy) = (x.round() as i32, y.round() as i32);
    let win = gauss_table(r, 0.0, sw);
    // The window's rows and columns inside the level's interior.
    let (x_lo, x_hi) = ((1 - cx).max(-r), (g.w as i32 - 2 - cx).min(r));
    let (y_lo, y_hi) = ((1 - cy).max(-r), (g.h as i32 - 2 - cy).min(r));
    let n = (x_hi - x_lo + 1).max(0) as usize;
    let (mut mag, mut ang) = (vec![0f32; n], vec![0f32; n]);
    let wx = &win[(x_lo + r).max(0) as usize..][..n];
    let mut hist = [0f32; 36];
    for dy in y_lo..=y_hi {
        if n == 0 {
            break;
        }
        gradient_row(
            g,
            (cy + dy) as usize,
            (cx + x_lo) as usize,
            &mut mag,
            &mut ang,
        );
        let wy = win[(dy + r) as usize];
        for ((&m, &a), &wxv) in mag.iter().zip(&ang).zip(wx) {
            let b = ((wrap_tau(a) / TAU * 36.0) as usize).min(35);
            hist[b] += wy * wxv * m;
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
            peaks.push((c, bin / 36.0 * TAU));
        }
    }
    peaks.sort_by(|a, b| b.0.total_cmp(&a.0));
    peaks.truncate(2);
    peaks.into_iter().map(|p| p.1).collect()
}

/// Columns `dx` of window row `fy` (offset from the keypoint) whose rotated coordinates can fall
/// inside the descriptor's (−2.5, 2.5)·hist_w square: `|c·fx + s·fy| < L` and
/// `|−s·fx + c·fy| < L` bound fx to an interval. Widened by a pixel, so it only skips samples the
/// exact test would reject; about half of the square window lies outside the rotated one.
fn rotated_span(c: f32, s: f32, fy: f32, half: f32, x_frac: f32) -> Option<(i32, i32)> {
    let (mut lo, mut hi) = (f32::NEG_INFINITY, f32::INFINITY);
    // a·fx + b ∈ (−half, half)
    for (a, b) in [(c, s * fy), (-s, c * fy)] {
        if a.abs() < 1e-6 {
            if b.abs() >= half {
                return None;
            }
            continue;
        }
        let (e0, e1) = ((-half - b) / a, (half - b) / a);
        lo = lo.max(e0.min(e1));
        hi = hi.min(e0.max(e1));
    }
    if lo > hi {
        return None;
    }
    // fx = dx − x_frac, with x_frac = x − round(x).
    Some((
        (lo + x_frac).floor() as i32 - 1,
        (hi + x_frac).ceil() as i32 + 1,
    ))
}

/// Per-sample bin coordinates of one descriptor row, computed for the whole row before the
/// histogram is touched, so that part vectorises.
#[derive(Default)]
struct RowBins {
    /// First of the sample's 2×2 padded spatial cells: ((y0 + 1)·6 + x0 + 1)·8.
    cell: Vec<u32>,
    /// Lower orientation bin, 0..=8 (8 wraps to 0).
    o0: Vec<u32>,
    /// Fractions toward the upper spatial and orientation bins.
    fx: Vec<f32>,
    fy: Vec<f32>,
    fo: Vec<f32>,
    /// Gaussian × magnitude weight, 0 for samples outside the rotated square.
    wgt: Vec<f32>,
}

/// `floor` of a value in (−2, 9], branch-free (truncation, then one down where it rounded up).
#[inline]
fn floor_small(v: f32) -> i32 {
    let t = v as i32;
    if t as f32 > v {
        t - 1
    } else {
        t
    }
}

/// 4×4 spatial × 8 orientation histogram, trilinear interpolation, normalise–clip–normalise.
fn describe(g: &Plane, x: f32, y: f32, sigma: f32, ori: f32) -> [f32; DESC_DIM] {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above), the only requirement of the call.
        #[allow(unsafe_code)]
        return unsafe { describe_avx2(g, x, y, sigma, ori) };
    }
    describe_portable(g, x, y, sigma, ori)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn describe_avx2(g: &Plane, x: f32, y: f32, sigma: f32, ori: f32) -> [f32; DESC_DIM] {
    describe_portable(g, x, y, sigma, ori)
}

/// The descriptor, in two passes per window row: bin coordinates and weights of every sample
/// (branch-free, vectorised), then the trilinear spread into a histogram padded by one spatial
/// bin on each side, so the spread needs no bounds tests. No fused multiply-add, so the AVX2 and
/// portable builds give the same bits.
#[allow(clippy::inline_always)] // inlined into the AVX2 twin, which must stay AVX2 code
#[inline(always)]
fn describe_portable(g: &Plane, x: f32, y: f32, sigma: f32, ori: f32) -> [f32; DESC_DIM] {
    let hist_w = 3.0 * sigma;
    let radius = describe_radius(sigma);
    let (c, s) = (ori.cos(), ori.sin());
    let (cx, cy) = (x.round() as i32, y.round() as i32);
    let (x_frac, y_frac) = (x - cx as f32, y - cy as f32);
    // Rotation and scaling to histogram units in one: a multiply per sample, not a division.
    let (cw, sw) = (c / hist_w, s / hist_w);
    // exp(−(rx² + ry²)/8) with r the rotated offset in hist_w units: rotation keeps the length,
    // so the weight is exp(−fx²/(8·hist_w²)) · exp(−fy²/(8·hist_w²)).
    let gauss_sigma = 2.0 * hist_w;
    let wx_tab = gauss_table(radius, -x_frac, gauss_sigma);
    let wy_tab = gauss_table(radius, -y_frac, gauss_sigma);
    let mut h = [0f32; 6 * 6 * 8];
    let n_max = (2 * radius + 1) as usize;
    let (mut mag, mut ang) = (vec![0f32; n_max], vec![0f32; n_max]);
    let mut bins = RowBins::default();
    let (y_lo, y_hi) = ((1 - cy).max(-radius), (g.h as i32 - 2 - cy).min(radius));
    for dy in y_lo..=y_hi {
        let fy = dy as f32 - y_frac;
        let Some((span_lo, span_hi)) = rotated_span(c, s, fy, 2.5 * hist_w, x_frac) else {
            continue;
        };
        let x_lo = span_lo.max(1 - cx).max(-radius);
        let x_hi = span_hi.min(g.w as i32 - 2 - cx).min(radius);
        if x_lo > x_hi {
            continue;
        }
        let n = (x_hi - x_lo + 1) as usize;
        let (mag, ang) = (&mut mag[..n], &mut ang[..n]);
        gradient_row(g, (cy + dy) as usize, (cx + x_lo) as usize, mag, ang);
        let wy = wy_tab[(dy + radius) as usize];
        let wx = &wx_tab[(x_lo + radius) as usize..][..n];
        row_bins(
            &mut bins,
            n,
            (cw, sw, fy, x_lo as f32 - x_frac),
            ori,
            wy,
            wx,
            mag,
            ang,
        );
        let RowBins {
            cell,
            o0,
            fx,
            fy,
            fo,
            wgt,
        } = &bins;
        spread_row(&mut h, n, cell, o0, fx, fy, fo, wgt);
    }
    let mut d = [0f32; DESC_DIM];
    for iy in 0..4 {
        for ix in 0..4 {
            let src = ((iy + 1) * 6 + ix + 1) * 8;
            d[(iy * 4 + ix) * 8..(iy * 4 + ix + 1) * 8].copy_from_slice(&h[src..src + 8]);
        }
    }
    let n = d.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
    d.iter_mut().for_each(|v| *v = (*v / n).min(0.2));
    let n = d.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
    d.iter_mut().for_each(|v| *v /= n);
    d
}

/// Pass two of a descriptor row: the trilinear spread of its `n` samples into the padded
/// histogram `h`.
///
/// Each sample's two orientation bins form one 8-wide vector, added to its four spatial cells:
/// four vector adds instead of eight scattered ones; the other lanes add wxy · 0 = +0, which
/// leaves a sum of non-negative terms unchanged. The four cells of the current sample stay in
/// registers while consecutive samples share them (most do: a cell is 3σ pixels wide) and are
/// stored back when the cell changes, so each cell receives the same adds in the same order as
/// a scalar spread (the same bits) without a store-to-load round trip per sample.
#[allow(clippy::too_many_arguments, clippy::inline_always)] // inlined into the AVX2 twin
#[inline(always)]
fn spread_row(
    h: &mut [f32; 6 * 6 * 8],
    n: usize,
    cell: &[u32],
    o0: &[u32],
    fx: &[f32],
    fy: &[f32],
    fo: &[f32],
    wgt: &[f32],
) {
    const OFFSETS: [usize; 4] = [0, 8, 48, 56];
    let mut cur = usize::MAX;
    let mut acc = [[0f32; 8]; 4];
    let store = |h: &mut [f32; 6 * 6 * 8], at: usize, acc: &[[f32; 8]; 4]| {
        for (a, o) in acc.iter().zip(OFFSETS) {
            h[at + o..at + o + 8].copy_from_slice(a);
        }
    };
    for i in 0..n {
        let (base, o0, wgt) = (cell[i] as usize, o0[i] as usize, wgt[i]);
        if base != cur {
            if cur != usize::MAX {
                store(h, cur, &acc);
            }
            for (a, o) in acc.iter_mut().zip(OFFSETS) {
                a.copy_from_slice(&h[base + o..base + o + 8]);
            }
            cur = base;
        }
        let (o0, o1) = (o0 & 7, (o0 + 1) & 7);
        let (fxr, fyr, fo) = (fx[i], fy[i], fo[i]);
        let mut ov = [0f32; 8];
        ov[o0] = 1.0 - fo;
        ov[o1] = fo;
        let (w0, w1) = (wgt * (1.0 - fyr), wgt * fyr);
        let w = [w0 * (1.0 - fxr), w0 * fxr, w1 * (1.0 - fxr), w1 * fxr];
        for (a, &wxy) in acc.iter_mut().zip(&w) {
            for (c, &o) in a.iter_mut().zip(&ov) {
                *c += wxy * o;
            }
        }
    }
    if cur != usize::MAX {
        store(h, cur, &acc);
    }
}

/// Pass one of a descriptor row: `rot` = (cos/hist_w, sin/hist_w, fy, fx of the first sample).
#[allow(clippy::too_many_arguments, clippy::needless_bitwise_bool)] // `&`: no branches
#[inline(always)]
fn row_bins(
    bins: &mut RowBins,
    n: usize,
    rot: (f32, f32, f32, f32),
    ori: f32,
    wy: f32,
    wx: &[f32],
    mag: &[f32],
    ang: &[f32],
) {
    use std::f32::consts::TAU;
    let (cw, sw, fy, fx0) = rot;
    for v in [&mut bins.fx, &mut bins.fy, &mut bins.fo, &mut bins.wgt] {
        v.resize(n, 0.0);
    }
    bins.cell.resize(n, 0);
    bins.o0.resize(n, 0);
    let (wx, mag, ang) = (&wx[..n], &mag[..n], &ang[..n]);
    let RowBins {
        cell,
        o0,
        fx,
        fy: fyv,
        fo,
        wgt,
    } = bins;
    let (cell, o0, fx, fyv, fo, wgt) = (
        &mut cell[..n],
        &mut o0[..n],
        &mut fx[..n],
        &mut fyv[..n],
        &mut fo[..n],
        &mut wgt[..n],
    );
    for i in 0..n {
        let f = fx0 + i as f32;
        let bx = cw * f + sw * fy + 1.5;
        let by = cw * fy - sw * f + 1.5;
        let inside = (bx > -1.0) & (bx < 4.0) & (by > -1.0) & (by < 4.0);
        // Outside samples get weight 0 and a harmless cell.
        let (bx, by) = if inside { (bx, by) } else { (0.0, 0.0) };
        let a = ang[i] - ori; // (−3π, π]
        let a = if a < 0.0 { a + TAU } else { a };
        let a = if a < 0.0 { a + TAU } else { a };
        let bo = a * (8.0 / TAU);
        let (x0, y0, q0) = (floor_small(bx), floor_small(by), floor_small(bo));
        fx[i] = bx - x0 as f32;
        fyv[i] = by - y0 as f32;
        fo[i] = bo - q0 as f32;
        cell[i] = (((y0 + 1) * 6 + x0 + 1) * 8) as u32;
        o0[i] = q0 as u32;
        wgt[i] = if inside { wy * wx[i] * mag[i] } else { 0.0 };
    }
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
    fn inline_angle_wrap_gives_the_library_bits() {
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
            assert_eq!(
                wrap_tau(x).to_bits(),
                x.rem_euclid(tau).to_bits(),
                "wrap_tau({x})"
            );
        }
        assert!(wrap_tau(f32::NAN).is_nan());
    }

    #[test]
    fn fast_atan2_is_within_0_6_microradians_of_atan2() {
        let mut worst = 0f64;
        let mut x = 0x2545_F491_4F6C_DD1Du64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 40) as f32 / (1u64 << 23) as f32 * 2.0 - 1.0
        };
        let mut cases: Vec<(f32, f32)> = (0..200_000).map(|_| (next(), next())).collect();
        // Axes, diagonals, tiny and zero gradients.
        for v in [0.0f32, 1.0, -1.0, 1e-30, -1e-30, 0.5] {
            for u in [0.0f32, 1.0, -1.0, 1e-30, -1e-30, 0.5] {
                cases.push((v, u));
            }
        }
        for (y, x) in cases {
            let (fast, want) = (atan2_fast(y, x), f64::from(y).atan2(f64::from(x)));
            assert!((-std::f32::consts::PI..=std::f32::consts::PI).contains(&fast));
            worst = worst.max((f64::from(fast) - want).abs());
        }
        assert!(worst < 6e-7, "worst error {worst:e} rad");
        assert_eq!(atan2_fast(0.0, 0.0), 0.0);
    }

    #[test]
    fn vectorised_gradients_and_descriptors_equal_the_portable_ones() {
        let g = gray_plane(&texture(), 1024).0;
        let n = g.w - 2;
        let (mut m0, mut a0, mut m1, mut a1) =
            (vec![0f32; n], vec![0f32; n], vec![0f32; n], vec![0f32; n]);
        for y in [1, 17, g.h - 2] {
            gradient_row(&g, y, 1, &mut m0, &mut a0);
            let w = g.w;
            let row = &g.v[y * w..(y + 1) * w];
            let (up, down) = (
                &g.v[(y - 1) * w + 1..y * w - 1],
                &g.v[(y + 1) * w + 1..(y + 2) * w - 1],
            );
            gradient_row_portable(row, up, down, &mut m1, &mut a1);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!((bits(&m0), bits(&a0)), (bits(&m1), bits(&a1)), "row {y}");
        }
        for (i, &(x, y, sigma)) in [
            (60.3f32, 40.7f32, 1.9f32),
            (160.0, 120.0, 3.5),
            (3.2, 5.0, 2.4),
        ]
        .iter()
        .enumerate()
        {
            let ori = i as f32 * 2.1;
            let (a, b) = (
                describe(&g, x, y, sigma, ori),
                describe_portable(&g, x, y, sigma, ori),
            );
            assert_eq!(a.map(f32::to_bits), b.map(f32::to_bits));
            assert!(a.iter().any(|&v| v > 0.0));
        }
    }

    #[test]
    fn rotated_span_keeps_every_sample_inside_the_rotated_square() {
        let (mut inside, mut skipped) = (0, 0);
        for k in 0..400 {
            let ori = k as f32 * 0.0157 + if k % 50 == 0 { 0.0 } else { 1e-3 };
            let (c, s) = (ori.cos(), ori.sin());
            let (sigma, x_frac) = (1.6 + (k % 7) as f32 * 0.3, (k % 11) as f32 / 11.0 - 0.5);
            let hist_w = 3.0 * sigma;
            let (cw, sw) = (c / hist_w, s / hist_w);
            let radius = describe_radius(sigma);
            for dy in -radius..=radius {
                let fy = dy as f32 - (k % 5) as f32 * 0.2;
                let span = rotated_span(c, s, fy, 2.5 * hist_w, x_frac);
                for dx in -radius..=radius {
                    let f = dx as f32 - x_frac;
                    let (bx, by) = (cw * f + sw * fy + 1.5, cw * fy - sw * f + 1.5);
                    if bx > -1.0 && bx < 4.0 && by > -1.0 && by < 4.0 {
                        inside += 1;
                        assert!(
                            span.is_some_and(|(lo, hi)| (lo..=hi).contains(&dx)),
                            "ori {ori} dy {dy} dx {dx} outside {span:?}"
                        );
                    } else if span.is_none_or(|(lo, hi)| !(lo..=hi).contains(&dx)) {
                        skipped += 1;
                    }
                }
            }
        }
        // The point of the span: most of the outside samples are never visited.
        assert!(
            inside > 100_000 && skipped * 2 > inside / 2,
            "{inside} inside, {skipped} skipped"
        );
    }

    #[test]
    fn row_extrema_are_the_26_neighbour_extrema_above_threshold() {
        let base = gray_plane(&texture(), 1024).0;
        let octaves = build_octaves(&base, 0.5, false);
        let thr = 0.5 * 0.02 / SCALES as f32;
        let mut extrema = 0;
        for oct in &octaves {
            for s in 1..=SCALES {
                let (d0, d1, d2) = (&oct.dog[s - 1], &oct.dog[s], &oct.dog[s + 1]);
                let w = d1.w;
                for y in 5..d1.h.saturating_sub(5) {
                    let rows =
                        [d0, d1, d2].map(|d| [y - 1, y, y + 1].map(|r| &d.v[r * w..(r + 1) * w]));
                    let fast = row_extrema(rows, thr);
                    let (srcs, mid) = neighbour_rows(&rows);
                    let portable: Vec<usize> = extrema_from(&srcs, mid, thr, 0)
                        .into_iter()
                        .map(|i| i + 5)
                        .collect();
                    assert_eq!(fast, portable);
                    let slow: Vec<usize> = (5..w.saturating_sub(5))
                        .filter(|&x| {
                            let v = d1.at(x, y);
                            v.abs() > thr && is_extremum(d0, d1, d2, x, y, v)
                        })
                        .collect();
                    assert_eq!(fast, slow, "row {y} of level {s}");
                    extrema += slow.len();
                }
            }
        }
        assert!(extrema > 50, "{extrema} extrema: the test proves little");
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
    fn one_pass_gives_each_setting_what_it_gives_alone() {
        let img = texture();
        let own = FeatureConfig::default();
        let up = FeatureConfig {
            upsample: true,
            max_keypoints: 700,
            ..own
        };
        let both = extract_many(&img, &[own, up]);
        for (cfg, f) in [own, up].iter().zip(&both) {
            let alone = extract(&img, cfg);
            assert!(!alone.keypoints.is_empty());
            assert_eq!(f.keypoints, alone.keypoints, "{cfg:?}");
            assert_eq!(f.descriptors, alone.descriptors, "{cfg:?}");
        }
        // The upsampled setting sees octave −1 (small scales the own one cannot have) and shares
        // the own one's keypoints of octaves ≥ 0.
        let min_own = both[0]
            .keypoints
            .iter()
            .map(|k| k.scale)
            .fold(f32::MAX, f32::min);
        assert!(both[1].keypoints.iter().any(|k| k.scale < min_own));
        let shared = both[1]
            .keypoints
            .iter()
            .filter(|k| both[0].keypoints.contains(k))
            .count();
        assert!(
            shared > 0,
            "no keypoint of octaves ≥ 0 in the upsampled set"
        );
        // Settings that cannot share a pyramid are extracted one by one.
        let other = FeatureConfig {
            contrast_threshold: 0.04,
            ..own
        };
        let apart = extract_many(&img, &[own, other]);
        assert_eq!(apart[1].keypoints, extract(&img, &other).keypoints);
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
