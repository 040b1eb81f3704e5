//! The DoG scale space: the grey base image, its Gaussian levels (separable blur in register
//! blocks, AVX2 where the CPU has it) and their differences, octave by octave, with the level
//! buffers reused per thread.

use image::RgbImage;
use rayon::prelude::*;

pub(crate) const SCALES: usize = 3;
pub(crate) const SIGMA0: f32 = 1.6;

#[derive(Clone)]
pub(crate) struct Plane {
    pub(crate) w: usize,
    pub(crate) h: usize,
    pub(crate) v: Vec<f32>,
}

impl Plane {
    #[inline]
    pub(crate) fn at(&self, x: usize, y: usize) -> f32 {
        self.v[y * self.w + x]
    }
}

pub(crate) fn gaussian_kernel(sigma: f32) -> Vec<f32> {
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
pub(crate) const BLUR_BAND: usize = 64;

pub(crate) fn blur(p: &Plane, sigma: f32) -> Plane {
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
pub(crate) fn blur_and_dog(p: &Plane, sigma: f32, dog: bool) -> (Plane, Option<Plane>) {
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
pub(crate) fn taps_into(row: &mut [f32], k: &[f32], srcs: &[&[f32]]) {
    #[cfg(target_arch = "x86_64")]
    if super::has_avx512() {
        // SAFETY: the CPU has the AVX-512 subsets (checked just above), the only requirement.
        #[allow(unsafe_code)]
        unsafe {
            taps_into_avx512(row, k, srcs);
        }
        return;
    }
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

/// [`taps_into_portable`] compiled for AVX-512 (the same tap-order sums: the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx512f,avx512bw,avx512dq,avx512vl")]
pub(crate) fn taps_into_avx512(row: &mut [f32], k: &[f32], srcs: &[&[f32]]) {
    taps_into_portable(row, k, srcs);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(crate) fn taps_into_avx2(row: &mut [f32], k: &[f32], srcs: &[&[f32]]) {
    taps_into_portable(row, k, srcs);
}

/// Blocks of outputs held in registers across all taps: one store per block instead of one load
/// and store per tap. Blocks of 64 (eight AVX2 registers) keep eight independent sums in flight,
/// so the adds' latency is hidden (blocks of 16 waited on it: two sums per three cycles); the
/// row's rest goes in blocks of 8, then one by one. Every output is the same tap-order sum.
#[allow(clippy::inline_always)] // inlined into the AVX2 twin, which must stay AVX2 code
#[inline(always)]
pub(crate) fn taps_into_portable(row: &mut [f32], k: &[f32], srcs: &[&[f32]]) {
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
pub(crate) fn taps_blocks<const B: usize>(
    row: &mut [f32],
    k: &[f32],
    srcs: &[&[f32]],
    mut x: usize,
) -> usize {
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

pub(crate) fn downsample(p: &Plane) -> Plane {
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
pub(crate) fn gray_plane(rgb: &RgbImage, max_side: u32) -> (Plane, f32) {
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

pub(crate) struct Octave {
    pub(crate) gauss: Vec<Plane>,
    pub(crate) dog: Vec<Plane>,
}

/// Bilinear 2× upsampling; output pixel centre (x + 0.5)/2 − 0.5 in input coordinates.
/// Separable: each input row is interpolated horizontally once, then output rows blend two of
/// those rows. Every output value is the same expression in the same order as the direct 2-D
/// formula (`top·(1 − fy) + bottom·fy` of two horizontal interpolations), so the result is
/// bit-identical to it, at a quarter of the horizontal work.
pub(crate) fn upsample(p: &Plane) -> Plane {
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
pub(crate) fn build_octaves(base: &Plane, assumed_blur: f32, one: bool) -> Vec<Octave> {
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
