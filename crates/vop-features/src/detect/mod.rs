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

mod describe;
mod extrema;
mod pyramid;

pub use pyramid::scratch;

use describe::{describe, orientations};
use extrema::extrema_in_row;
use pyramid::{build_octaves, gray_plane, upsample, Octave, Plane, SCALES, SIGMA0};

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

/// Whether the CPU has the AVX-512 subsets the detector's 16-lane twins are compiled for.
#[cfg(target_arch = "x86_64")]
pub(crate) fn has_avx512() -> bool {
    use std::arch::is_x86_feature_detected as has;
    has!("avx512f") && has!("avx512bw") && has!("avx512dq") && has!("avx512vl")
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

#[cfg(test)]
mod tests {
    use super::describe::*;
    use super::extrema::*;
    use super::pyramid::*;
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
            // Every twin this CPU runs, not only the one `describe` picks.
            #[cfg(target_arch = "x86_64")]
            #[allow(unsafe_code)]
            {
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: AVX2 checked just above.
                    let c = unsafe { describe_avx2(&g, x, y, sigma, ori) };
                    assert_eq!(c.map(f32::to_bits), b.map(f32::to_bits), "AVX2");
                }
                if super::has_avx512() {
                    // SAFETY: the AVX-512 subsets checked just above.
                    let c = unsafe { describe_avx512(&g, x, y, sigma, ori) };
                    assert_eq!(c.map(f32::to_bits), b.map(f32::to_bits), "AVX-512");
                }
            }
        }
    }

    #[test]
    fn every_blur_and_gradient_twin_gives_the_portable_bits() {
        let g = gray_plane(&texture(), 1024).0;
        let w = g.w;
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        // Rows of odd lengths (blocks of 64 and 8 and the one-by-one rest), 7 and 13 taps.
        for (n, taps) in [(g.w, 7), (203, 13), (9, 7)] {
            let k = gaussian_kernel(taps as f32 / 6.0);
            let k = &k[..taps.min(k.len())];
            let srcs: Vec<&[f32]> = (0..k.len()).map(|i| &g.v[(i + 3) * w..][..n]).collect();
            let mut want = vec![0f32; n];
            taps_into_portable(&mut want, k, &srcs);
            let (mut m1, mut a1) = (vec![0f32; n - 2], vec![0f32; n - 2]);
            let (row, up, down) = (
                &g.v[5 * w..][..n],
                &g.v[4 * w + 1..][..n - 2],
                &g.v[6 * w + 1..][..n - 2],
            );
            gradient_row_portable(row, up, down, &mut m1, &mut a1);
            #[cfg(target_arch = "x86_64")]
            #[allow(unsafe_code)]
            {
                let (mut got, mut m0, mut a0) =
                    (vec![0f32; n], vec![0f32; n - 2], vec![0f32; n - 2]);
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: AVX2 checked just above.
                    unsafe {
                        taps_into_avx2(&mut got, k, &srcs);
                        gradient_row_avx2(row, up, down, &mut m0, &mut a0);
                    }
                    assert_eq!(bits(&got), bits(&want), "AVX2 blur, {n} × {taps}");
                    assert_eq!(
                        (bits(&m0), bits(&a0)),
                        (bits(&m1), bits(&a1)),
                        "AVX2 gradients"
                    );
                }
                if super::has_avx512() {
                    // SAFETY: the AVX-512 subsets checked just above.
                    unsafe {
                        taps_into_avx512(&mut got, k, &srcs);
                        gradient_row_avx512(row, up, down, &mut m0, &mut a0);
                    }
                    assert_eq!(bits(&got), bits(&want), "AVX-512 blur, {n} × {taps}");
                    assert_eq!(
                        (bits(&m0), bits(&a0)),
                        (bits(&m1), bits(&a1)),
                        "AVX-512 gradients"
                    );
                }
            }
            assert!(want.iter().any(|&v| v > 0.0));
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
                    // Every vector path this CPU runs, not only the one `row_extrema` picks.
                    #[cfg(target_arch = "x86_64")]
                    #[allow(unsafe_code)]
                    {
                        let plus5 =
                            |v: Vec<usize>| v.into_iter().map(|i| i + 5).collect::<Vec<_>>();
                        if std::arch::is_x86_feature_detected!("avx2") {
                            // SAFETY: AVX2 checked just above.
                            let v = unsafe { extrema_avx2(&srcs, mid, thr) };
                            assert_eq!(plus5(v), portable, "AVX2");
                        }
                        if super::has_avx512() {
                            // SAFETY: the AVX-512 subsets checked just above.
                            let v = unsafe { extrema_avx512(&srcs, mid, thr) };
                            assert_eq!(plus5(v), portable, "AVX-512");
                        }
                    }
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
    fn blur_is_bit_identical_to_the_per_pixel_sums() {
        // The per-pixel definition: horizontal taps over the edge-clamped row, then vertical taps
        // over the edge-clamped column of horizontal values, each summed in tap order from 0.
        let reference = |p: &Plane, sigma: f32| -> (Vec<f32>, Vec<f32>) {
            let k = gaussian_kernel(sigma);
            let r = (k.len() / 2) as isize;
            let (w, h) = (p.w as isize, p.h as isize);
            let at =
                |x: isize, y: isize| p.at(x.clamp(0, w - 1) as usize, y.clamp(0, h - 1) as usize);
            let mut horiz = vec![0f32; (w * h) as usize];
            for y in 0..h {
                for x in 0..w {
                    let mut a = 0f32;
                    for (i, &kv) in k.iter().enumerate() {
                        a += kv * at(x + i as isize - r, y);
                    }
                    horiz[(y * w + x) as usize] = a;
                }
            }
            let mut blurred = vec![0f32; (w * h) as usize];
            for y in 0..h {
                for x in 0..w {
                    let mut a = 0f32;
                    for (i, &kv) in k.iter().enumerate() {
                        let yy = (y + i as isize - r).clamp(0, h - 1);
                        a += kv * horiz[(yy * w + x) as usize];
                    }
                    blurred[(y * w + x) as usize] = a;
                }
            }
            let dog = blurred.iter().zip(&p.v).map(|(a, b)| a - b).collect();
            (blurred, dog)
        };
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        // Wider than the blocks of 64 with a partial block, exactly four blocks, narrower than
        // the kernel; bands of 64 rows and a partial one.
        for (w, h, sigma) in [(600, 150, 1.6f32), (256, 70, 3.1), (9, 5, 2.0)] {
            let v: Vec<f32> = (0..w * h)
                .map(|i| ((i * 7919 + i / w * 31) % 1009) as f32 / 1009.0)
                .collect();
            let p = Plane { w, h, v };
            let (got, dog) = blur_and_dog(&p, sigma, true);
            let (want, want_dog) = reference(&p, sigma);
            assert_eq!(bits(&got.v), bits(&want), "{w} × {h}, σ {sigma}");
            assert_eq!(bits(&dog.map(|d| d.v).unwrap_or_default()), bits(&want_dog));
        }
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
