//! Scale-space extrema: the 26-neighbour test over three DoG levels (AVX2 where the CPU has it)
//! and the sub-pixel refinement of each extremum (Lowe's quadratic fit, edge test).

#[cfg(test)]
use super::pyramid::Plane;
use super::pyramid::{Octave, SCALES};
use super::FeatureConfig;

/// Refined extrema of DoG level `s` in row `y` (5 ≤ y < h − 5), left to right.
#[inline(never)] // a row is the unit of work, and a named frame in profiles
pub(crate) fn extrema_in_row(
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
pub(crate) fn row_extrema(rows: [[&[f32]; 3]; 3], thr: f32) -> Vec<usize> {
    if rows[1][1].len() < 11 {
        return Vec::new();
    }
    let (srcs, mid) = neighbour_rows(&rows);
    #[cfg(target_arch = "x86_64")]
    let found = if super::has_avx512() {
        // SAFETY: the CPU has the AVX-512 subsets (checked just above), the only requirement.
        #[allow(unsafe_code)]
        unsafe {
            extrema_avx512(&srcs, mid, thr)
        }
    } else if std::arch::is_x86_feature_detected!("avx2") {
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
pub(crate) fn neighbour_rows<'a>(rows: &[[&'a [f32]; 3]; 3]) -> ([&'a [f32]; 26], &'a [f32]) {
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
pub(crate) fn extrema_avx2(srcs: &[&[f32]; 26], mid: &[f32], thr: f32) -> Vec<usize> {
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

/// [`extrema_avx2`] sixteen pixels at a time: the same max/min (`max_ps` skips a NaN neighbour
/// the same way) and tests, as mask registers; the rest of the row through the AVX2 path.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx512f,avx512bw,avx512dq,avx512vl")]
pub(crate) fn extrema_avx512(srcs: &[&[f32]; 26], mid: &[f32], thr: f32) -> Vec<usize> {
    use std::arch::x86_64::{
        _mm512_abs_ps, _mm512_cmp_ps_mask, _mm512_loadu_ps, _mm512_max_ps, _mm512_min_ps,
        _mm512_set1_ps, _mm512_setzero_ps, _CMP_GT_OQ, _CMP_LE_OQ, _CMP_LT_OQ,
    };
    let n = mid.len();
    let mut found = Vec::new();
    let (zero, tv) = (_mm512_setzero_ps(), _mm512_set1_ps(thr));
    let mut x = 0;
    while x + 16 <= n {
        let (mut hi, mut lo) = (_mm512_set1_ps(f32::MIN), _mm512_set1_ps(f32::MAX));
        for s in srcs {
            // SAFETY: every neighbour row has n values and x + 16 ≤ n; loadu needs no alignment.
            #[allow(unsafe_code)]
            let u = unsafe { _mm512_loadu_ps(s.as_ptr().add(x)) };
            hi = _mm512_max_ps(u, hi);
            lo = _mm512_min_ps(u, lo);
        }
        // SAFETY: as above, `mid` has n values.
        #[allow(unsafe_code)]
        let v = unsafe { _mm512_loadu_ps(mid.as_ptr().add(x)) };
        let max =
            _mm512_cmp_ps_mask::<_CMP_GT_OQ>(v, zero) & _mm512_cmp_ps_mask::<_CMP_GT_OQ>(v, hi);
        let min =
            _mm512_cmp_ps_mask::<_CMP_LE_OQ>(v, zero) & _mm512_cmp_ps_mask::<_CMP_LT_OQ>(v, lo);
        let strong = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(_mm512_abs_ps(v), tv);
        let mut bits = u32::from(strong & (max | min));
        while bits != 0 {
            found.push(x + bits.trailing_zeros() as usize);
            bits &= bits - 1;
        }
        x += 16;
    }
    // The rest (under 16 pixels) as the AVX2 path does it, from x on.
    let tail: [&[f32]; 26] = std::array::from_fn(|j| &srcs[j][x..]);
    found.extend(
        extrema_avx2(&tail, &mid[x..], thr)
            .into_iter()
            .map(|i| i + x),
    );
    found
}

/// Interior pixels from `x0` on that are extrema (indices into `mid`), one pixel at a time.
#[allow(clippy::needless_bitwise_bool)] // `&`: the same tests as the vector code
pub(crate) fn extrema_from(srcs: &[&[f32]; 26], mid: &[f32], thr: f32, x0: usize) -> Vec<usize> {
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
pub(crate) fn is_extremum(d0: &Plane, d1: &Plane, d2: &Plane, x: usize, y: usize, v: f32) -> bool {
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
pub(crate) fn refine(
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
