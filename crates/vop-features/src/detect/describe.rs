//! Orientation assignment and the 128-d gradient-histogram descriptor (Lowe 2004): gradients by
//! row with a fast atan2, separable Gaussian weight tables, trilinear spreading into 4 × 4 × 8
//! bins kept in registers.

use super::pyramid::Plane;
use super::DESC_DIM;

/// Minimax coefficients of atan(t)/t as a polynomial in t² on [0, 1] (fitted for this crate):
/// the f32 evaluation below is within 3.3·10⁻⁷ rad of atan on [0, 1], and [`atan2_fast`] within
/// 6·10⁻⁷ rad of atan2 (about 2.5 ulps of π), tested.
pub(crate) const ATAN_COEFFS: [f32; 7] = [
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
pub(crate) fn atan2_fast(y: f32, x: f32) -> f32 {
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
pub(crate) fn mag_angle_of(gx: f32, gy: f32) -> (f32, f32) {
    ((gx * gx + gy * gy).sqrt(), atan2_fast(gy, gx))
}

/// Gradient magnitude and angle of level `g` at pixels `x0..x0 + mag.len()` of interior row `y`
/// (central differences): computed per window row when a keypoint needs them, vectorised (AVX2
/// where the CPU has it, the same expressions and bits either way), so no full-level gradient
/// planes (12 MB each in the first octave) are kept.
pub(crate) fn gradient_row(g: &Plane, y: usize, x0: usize, mag: &mut [f32], ang: &mut [f32]) {
    let n = mag.len();
    let w = g.w;
    let row = &g.v[y * w + x0 - 1..=y * w + x0 + n];
    let up = &g.v[(y - 1) * w + x0..(y - 1) * w + x0 + n];
    let down = &g.v[(y + 1) * w + x0..(y + 1) * w + x0 + n];
    #[cfg(target_arch = "x86_64")]
    if super::has_avx512() {
        // SAFETY: the CPU has the AVX-512 subsets (checked just above), the only requirement.
        #[allow(unsafe_code)]
        unsafe {
            gradient_row_avx512(row, up, down, mag, ang);
        }
        return;
    }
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

/// [`gradient_row_portable`] compiled for AVX-512 (16 lanes; elementwise, so the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx512f,avx512bw,avx512dq,avx512vl")]
pub(crate) fn gradient_row_avx512(
    row: &[f32],
    up: &[f32],
    down: &[f32],
    mag: &mut [f32],
    ang: &mut [f32],
) {
    gradient_row_portable(row, up, down, mag, ang);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(crate) fn gradient_row_avx2(
    row: &[f32],
    up: &[f32],
    down: &[f32],
    mag: &mut [f32],
    ang: &mut [f32],
) {
    gradient_row_portable(row, up, down, mag, ang);
}

#[allow(clippy::inline_always)] // inlined into the AVX2 twin, which must stay AVX2 code
#[inline(always)]
pub(crate) fn gradient_row_portable(
    row: &[f32],
    up: &[f32],
    down: &[f32],
    mag: &mut [f32],
    ang: &mut [f32],
) {
    let n = mag.len();
    let (left, right) = (&row[..n], &row[2..n + 2]);
    let (up, down, ang) = (&up[..n], &down[..n], &mut ang[..n]);
    for i in 0..n {
        (mag[i], ang[i]) = mag_angle_of(right[i] - left[i], down[i] - up[i]);
    }
}

/// `exp(−d² / (2σ²))` for d = −r..=r: the Gaussian window of a keypoint is separable, so the
/// window needs 2r + 1 exponentials instead of one per sample.
pub(crate) fn gauss_table(r: i32, offset: f32, sigma: f32) -> Vec<f32> {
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
pub(crate) fn wrap_tau(a: f32) -> f32 {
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
pub(crate) fn describe_radius(sigma: f32) -> i32 {
    (3.0 * sigma * std::f32::consts::SQRT_2 * 5.0 * 0.5).round() as i32
}

/// Dominant orientations: peaks of a 36-bin histogram ≥ 0.8 × max (at most two).
pub(crate) fn orientations(g: &Plane, x: f32, y: f32, sigma: f32) -> Vec<f32> {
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
pub(crate) fn rotated_span(c: f32, s: f32, fy: f32, half: f32, x_frac: f32) -> Option<(i32, i32)> {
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
pub(crate) struct RowBins {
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
pub(crate) fn floor_small(v: f32) -> i32 {
    let t = v as i32;
    if t as f32 > v {
        t - 1
    } else {
        t
    }
}

/// 4×4 spatial × 8 orientation histogram, trilinear interpolation, normalise–clip–normalise.
pub(crate) fn describe(g: &Plane, x: f32, y: f32, sigma: f32, ori: f32) -> [f32; DESC_DIM] {
    #[cfg(target_arch = "x86_64")]
    if super::has_avx512() {
        // SAFETY: the CPU has the AVX-512 subsets (checked just above), the only requirement.
        #[allow(unsafe_code)]
        return unsafe { describe_avx512(g, x, y, sigma, ori) };
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above), the only requirement of the call.
        #[allow(unsafe_code)]
        return unsafe { describe_avx2(g, x, y, sigma, ori) };
    }
    describe_portable(g, x, y, sigma, ori)
}

/// [`describe_portable`] compiled for AVX-512 (no fused multiply-add, no reordered sums: the
/// same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx512f,avx512bw,avx512dq,avx512vl")]
pub(crate) fn describe_avx512(g: &Plane, x: f32, y: f32, sigma: f32, ori: f32) -> [f32; DESC_DIM] {
    describe_portable(g, x, y, sigma, ori)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(crate) fn describe_avx2(g: &Plane, x: f32, y: f32, sigma: f32, ori: f32) -> [f32; DESC_DIM] {
    describe_portable(g, x, y, sigma, ori)
}

/// The descriptor, in two passes per window row: bin coordinates and weights of every sample
/// (branch-free, vectorised), then the trilinear spread into a histogram padded by one spatial
/// bin on each side, so the spread needs no bounds tests. No fused multiply-add, so the AVX2 and
/// portable builds give the same bits.
#[allow(clippy::inline_always)] // inlined into the AVX2 twin, which must stay AVX2 code
#[inline(always)]
pub(crate) fn describe_portable(
    g: &Plane,
    x: f32,
    y: f32,
    sigma: f32,
    ori: f32,
) -> [f32; DESC_DIM] {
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

/// Row `o` is 1 at lane `o`, 0 elsewhere.
static ONE_HOT: [[f32; 8]; 8] = {
    let mut t = [[0f32; 8]; 8];
    let mut o = 0;
    while o < 8 {
        t[o][o] = 1.0;
        o += 1;
    }
    t
};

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
pub(crate) fn spread_row(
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
        // From one-hot rows in a table, so the vector stays in a register: two scalar stores
        // into a zeroed stack array, read back as one vector, missed store forwarding on every
        // sample (44 % of the descriptor's time in `perf annotate`). The same values: the
        // other lane of each row adds 0 · f = +0.
        let (h0, h1) = (&ONE_HOT[o0], &ONE_HOT[o1]);
        let ov: [f32; 8] = std::array::from_fn(|l| h0[l] * (1.0 - fo) + h1[l] * fo);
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
pub(crate) fn row_bins(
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
