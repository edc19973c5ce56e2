//! Two-channel filter banks and the periodised 1D transform applied along one axis of a volume.
//!
//! Conventions follow PyWavelets' `mode="periodization"`, so coefficients can be compared with
//! `pywt.dwt` / `pywt.wavedecn` directly:
//! analysis `c[o] = Σ_k f[k] · x[(F/2 + 2o − k) mod n]`, synthesis is the scatter
//! `x[(2o + k − F/2 + 1) mod n] += g[k] · c[o]` with the reconstruction filters `g`.
//! All filters of one wavelet are zero-padded to the same length `F` (as PyWavelets does).

use serde::{Deserialize, Serialize};

/// A wavelet family member with its four filters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Wavelet {
    /// Haar (db1): orthonormal, 2 taps.
    #[serde(rename = "haar")]
    Haar,
    /// Biorthogonal 1.5 (PyWavelets `bior1.5`): Haar high-pass, 10-tap analysis low-pass.
    #[serde(rename = "bior1.5")]
    Bior15,
    /// Biorthogonal 4.4 (PyWavelets `bior4.4`, the CDF 9/7 pair of JPEG 2000).
    #[serde(rename = "bior4.4")]
    Bior44,
}

const H: f64 = std::f64::consts::FRAC_1_SQRT_2;
// bior1.5 analysis low-pass is √2/256 · [3, −3, −22, 22, 128, 128, 22, −22, −3, 3].
const B15_A: f64 = 0.016_572_815_184_059_706;
const B15_B: f64 = 0.121_533_978_016_437_85;
// CDF 9/7 (bior4.4) taps.
const C97_L: [f64; 5] = [
    0.852_698_679_008_893_8,
    0.377_402_855_612_830_66,
    -0.110_624_404_418_437_18,
    -0.023_849_465_019_556_843,
    0.037_828_455_507_264_04,
];
const C97_H: [f64; 4] = [
    0.788_485_616_405_582_9,
    0.418_092_273_221_617_24,
    -0.040_689_417_609_164_06,
    -0.064_538_882_628_697_06,
];

/// The four filters of a wavelet: analysis (dec) and synthesis (rec), low and high pass.
#[derive(Clone, Debug, PartialEq)]
pub struct FilterBank {
    /// Analysis low-pass.
    pub dec_lo: Vec<f64>,
    /// Analysis high-pass.
    pub dec_hi: Vec<f64>,
    /// Synthesis low-pass.
    pub rec_lo: Vec<f64>,
    /// Synthesis high-pass.
    pub rec_hi: Vec<f64>,
}

impl Wavelet {
    /// The PyWavelets name of the wavelet.
    pub fn name(self) -> &'static str {
        match self {
            Wavelet::Haar => "haar",
            Wavelet::Bior15 => "bior1.5",
            Wavelet::Bior44 => "bior4.4",
        }
    }

    /// Whether analysis and synthesis are transposes of each other (orthonormal transform).
    pub fn is_orthonormal(self) -> bool {
        matches!(self, Wavelet::Haar)
    }

    /// The filter bank, identical to PyWavelets' `Wavelet(name).filter_bank`.
    pub fn filter_bank(self) -> FilterBank {
        match self {
            Wavelet::Haar => FilterBank {
                dec_lo: vec![H, H],
                dec_hi: vec![-H, H],
                rec_lo: vec![H, H],
                rec_hi: vec![H, -H],
            },
            Wavelet::Bior15 => FilterBank {
                dec_lo: vec![
                    B15_A, -B15_A, -B15_B, B15_B, H, H, B15_B, -B15_B, -B15_A, B15_A,
                ],
                dec_hi: vec![0.0, 0.0, 0.0, 0.0, -H, H, 0.0, 0.0, 0.0, 0.0],
                rec_lo: vec![0.0, 0.0, 0.0, 0.0, H, H, 0.0, 0.0, 0.0, 0.0],
                rec_hi: vec![
                    B15_A, B15_A, -B15_B, -B15_B, H, -H, B15_B, B15_B, -B15_A, -B15_A,
                ],
            },
            Wavelet::Bior44 => {
                let [l0, l1, l2, l3, l4] = C97_L;
                let [h0, h1, h2, h3] = C97_H;
                FilterBank {
                    dec_lo: vec![0.0, l4, l3, l2, l1, l0, l1, l2, l3, l4],
                    dec_hi: vec![0.0, h3, -h2, h1, -h0, h1, -h2, h3, 0.0, 0.0],
                    rec_lo: vec![0.0, h3, h2, h1, h0, h1, h2, h3, 0.0, 0.0],
                    rec_hi: vec![0.0, -l4, l3, -l2, l1, -l0, l1, -l2, l3, -l4],
                }
            }
        }
    }
}

/// A filter reduced to its non-zero taps, in f32, ready for the hot loops.
#[derive(Clone, Debug)]
pub(crate) struct Taps {
    /// (tap index k, coefficient)
    pub taps: Vec<(usize, f32)>,
}

impl Taps {
    fn new(f: &[f64]) -> Self {
        Taps {
            taps: f
                .iter()
                .enumerate()
                .filter(|(_, c)| **c != 0.0)
                .map(|(k, c)| (k, *c as f32))
                .collect(),
        }
    }
}

/// A filter bank prepared for the periodised transform along one axis.
#[derive(Clone, Debug)]
pub(crate) struct AxisFilters {
    pub len: usize,
    /// Lifting form `(c1, c2)` when the wavelet is Haar plus a low-pass update from the Haar
    /// details: `cA[o] = s[o] + c1 (d[o+1] − d[o−1]) + c2 (d[o−2] − d[o+2])` with
    /// `s = (x[2o] + x[2o+1])/√2`, `d = cD = (x[2o] − x[2o+1])/√2` (indices mod n/2). Exactly
    /// the periodised filter bank of Haar (0, 0) and bior1.5 (11/64, 3/128), at half the cost.
    pub lifting: Option<(f32, f32)>,
    pub dec_lo: Taps,
    pub dec_hi: Taps,
    pub rec_lo: Taps,
    pub rec_hi: Taps,
}

impl AxisFilters {
    pub fn new(w: Wavelet) -> Self {
        let fb = w.filter_bank();
        let lifting = match w {
            Wavelet::Haar => Some((0.0, 0.0)),
            Wavelet::Bior15 => Some((11.0 / 64.0, 3.0 / 128.0)),
            Wavelet::Bior44 => None,
        };
        AxisFilters {
            len: fb.dec_lo.len(),
            lifting,
            dec_lo: Taps::new(&fb.dec_lo),
            dec_hi: Taps::new(&fb.dec_hi),
            rec_lo: Taps::new(&fb.rec_lo),
            rec_hi: Taps::new(&fb.rec_hi),
        }
    }
}

/// Index of the input sample read by tap `k` for output `o` (analysis).
#[inline]
fn src_index(half: isize, o: usize, k: usize, n: usize) -> usize {
    (half + 2 * o as isize - k as isize).rem_euclid(n as isize) as usize
}

/// Index of the output sample written by tap `k` of coefficient `o` (synthesis).
#[inline]
fn dst_index(half: isize, o: usize, k: usize, n: usize) -> usize {
    (2 * o as isize + k as isize - half + 1).rem_euclid(n as isize) as usize
}

/// Geometry of a set of lines: `n` samples per line, sample `i` of line group `g` is a contiguous
/// run of `width` values starting at `base + g * group_stride + i * stride`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Lines {
    pub n: usize,
    pub stride: usize,
    pub width: usize,
    pub groups: usize,
    pub group_stride: usize,
}

/// One analysis level along an axis whose samples are contiguous rows of `width` values
/// (vectorises over the row). `scratch` must hold `n * width` values.
pub(crate) fn analyze_rows(f: &AxisFilters, data: &mut [f32], l: Lines, scratch: &mut [f32]) {
    if let Some(c) = f.lifting {
        return lifting_rows(c, data, l, scratch, true);
    }
    let (n, w) = (l.n, l.width);
    let half = (f.len / 2) as isize;
    let m = n / 2;
    for g in 0..l.groups {
        let base = g * l.group_stride;
        for o in 0..m {
            let (lo, hi) = scratch.split_at_mut(m * w);
            let out_lo = &mut lo[o * w..(o + 1) * w];
            let out_hi = &mut hi[o * w..(o + 1) * w];
            out_lo.fill(0.0);
            out_hi.fill(0.0);
            for &(k, c) in &f.dec_lo.taps {
                let s = base + src_index(half, o, k, n) * l.stride;
                axpy(out_lo, c, &data[s..s + w]);
            }
            for &(k, c) in &f.dec_hi.taps {
                let s = base + src_index(half, o, k, n) * l.stride;
                axpy(out_hi, c, &data[s..s + w]);
            }
        }
        for i in 0..n {
            let d = base + i * l.stride;
            data[d..d + w].copy_from_slice(&scratch[i * w..(i + 1) * w]);
        }
    }
}

/// Inverse of [`analyze_rows`].
pub(crate) fn synthesize_rows(f: &AxisFilters, data: &mut [f32], l: Lines, scratch: &mut [f32]) {
    if let Some(c) = f.lifting {
        return lifting_rows(c, data, l, scratch, false);
    }
    let (n, w) = (l.n, l.width);
    let half = (f.len / 2) as isize;
    let m = n / 2;
    for g in 0..l.groups {
        let base = g * l.group_stride;
        scratch[..n * w].fill(0.0);
        for o in 0..m {
            let sa = base + o * l.stride;
            let sd = base + (m + o) * l.stride;
            for &(k, c) in &f.rec_lo.taps {
                let d = dst_index(half, o, k, n) * w;
                axpy(&mut scratch[d..d + w], c, &data[sa..sa + w]);
            }
            for &(k, c) in &f.rec_hi.taps {
                let d = dst_index(half, o, k, n) * w;
                axpy(&mut scratch[d..d + w], c, &data[sd..sd + w]);
            }
        }
        for i in 0..n {
            let d = base + i * l.stride;
            data[d..d + w].copy_from_slice(&scratch[i * w..(i + 1) * w]);
        }
    }
}

/// Lifting implementation of one level (see [`AxisFilters::lifting`]); `scratch` holds `n·width`.
fn lifting_rows(
    (c1, c2): (f32, f32),
    data: &mut [f32],
    l: Lines,
    scratch: &mut [f32],
    forward: bool,
) {
    let (n, w) = (l.n, l.width);
    let m = n / 2;
    let lifted = c1 != 0.0 || c2 != 0.0;
    // rows of one group are one contiguous block when the stride equals the width
    let packed = l.stride == w;
    for g in 0..l.groups {
        let base = g * l.group_stride;
        let row = |i: usize| base + i * l.stride;
        let (lo, hi) = scratch[..n * w].split_at_mut(m * w);
        if forward {
            for o in 0..m {
                let (ra, rb) = (&data[row(2 * o)..][..w], &data[row(2 * o + 1)..][..w]);
                let (sl, dl) = (&mut lo[o * w..][..w], &mut hi[o * w..][..w]);
                haar_analyse(ra, rb, sl, dl);
            }
            if lifted {
                lift_update(lo, hi, m, w, (c1, c2), 1.0);
            }
            if packed {
                data[base..base + n * w].copy_from_slice(&scratch[..n * w]);
            } else {
                for i in 0..n {
                    data[row(i)..][..w].copy_from_slice(&scratch[i * w..][..w]);
                }
            }
        } else {
            if packed {
                scratch[..n * w].copy_from_slice(&data[base..base + n * w]);
            } else {
                for i in 0..n {
                    scratch[i * w..][..w].copy_from_slice(&data[row(i)..][..w]);
                }
            }
            let (lo, hi) = scratch[..n * w].split_at_mut(m * w);
            if lifted {
                lift_update(lo, hi, m, w, (c1, c2), -1.0);
            }
            for o in 0..m {
                let (sl, dl) = (&lo[o * w..][..w], &hi[o * w..][..w]);
                let (e, od) = (row(2 * o), row(2 * o + 1));
                // rows 2o and 2o+1 are disjoint (stride ≥ width)
                let (first, second) = data.split_at_mut(od);
                haar_synthesise(sl, dl, &mut first[e..e + w], &mut second[..w]);
            }
        }
    }
}

/// One Haar analysis step on two rows: `s = (a + b)/√2`, `d = (a − b)/√2`.
#[inline(always)]
pub(crate) fn haar_analyse(ra: &[f32], rb: &[f32], sl: &mut [f32], dl: &mut [f32]) {
    let h = std::f32::consts::FRAC_1_SQRT_2;
    for (((&a, &b), s), d) in ra.iter().zip(rb).zip(sl.iter_mut()).zip(dl.iter_mut()) {
        *s = h * (a + b);
        *d = h * (a - b);
    }
}

/// The inverse of [`haar_analyse`]: `a = (s + d)/√2`, `b = (s − d)/√2`.
#[inline(always)]
pub(crate) fn haar_synthesise(sl: &[f32], dl: &[f32], de: &mut [f32], dd: &mut [f32]) {
    let h = std::f32::consts::FRAC_1_SQRT_2;
    for (((&s, &d), a), b) in sl.iter().zip(dl).zip(de.iter_mut()).zip(dd.iter_mut()) {
        *a = h * (s + d);
        *b = h * (s - d);
    }
}

/// [`lifting_rows`] on packed lines (`stride == width`), from `src` into `dst` (same geometry),
/// without the copy through a scratch: the caller alternates the two buffers between passes.
/// Forward leaves `src` unchanged; the inverse first undoes the update in place in the low half of
/// each group of `src`, then synthesises into `dst`. Same arithmetic as [`lifting_rows`].
pub(crate) fn lifting_rows_into(
    (c1, c2): (f32, f32),
    src: &mut [f32],
    dst: &mut [f32],
    l: Lines,
    forward: bool,
) {
    let (n, w) = (l.n, l.width);
    debug_assert_eq!(l.stride, w);
    let m = n / 2;
    let lifted = c1 != 0.0 || c2 != 0.0;
    for g in 0..l.groups {
        let base = g * l.group_stride;
        let s = &mut src[base..base + n * w];
        let d = &mut dst[base..base + n * w];
        if forward {
            let (lo, hi) = d.split_at_mut(m * w);
            for ((pair, sl), dl) in s
                .chunks_exact(2 * w)
                .zip(lo.chunks_exact_mut(w))
                .zip(hi.chunks_exact_mut(w))
            {
                let (ra, rb) = pair.split_at(w);
                haar_analyse(ra, rb, sl, dl);
            }
            if lifted {
                lift_update(lo, hi, m, w, (c1, c2), 1.0);
            }
        } else {
            let (lo, hi) = s.split_at_mut(m * w);
            if lifted {
                lift_update(lo, hi, m, w, (c1, c2), -1.0);
            }
            for ((pair, sl), dl) in d
                .chunks_exact_mut(2 * w)
                .zip(lo.chunks_exact(w))
                .zip(hi.chunks_exact(w))
            {
                let (de, dd) = pair.split_at_mut(w);
                haar_synthesise(sl, dl, de, dd);
            }
        }
    }
}

/// One Haar level (forward: `[h·(a + b) … | h·(a − b) …]` from the pairs; inverse: back) on
/// every run of `k` values of `data` (nothing for an odd `k`).
pub(crate) fn haar_runs(data: &mut [f32], k: usize, forward: bool) {
    if k < 2 || !k.is_multiple_of(2) {
        return;
    }
    let mut scratch = vec![0f32; k];
    haar_lines(data, k, data.len() / k, k, &mut scratch, forward);
}

/// Haar level along contiguous lines (the lifting form with no update).
fn haar_lines(
    data: &mut [f32],
    n: usize,
    lines: usize,
    line_stride: usize,
    scratch: &mut [f32],
    forward: bool,
) {
    // fixed lengths (the usual group depths) compile to straight-line vector code
    match n {
        #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
        16 => haar16_avx2::lines(data, lines, line_stride, forward),
        #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
        16 => haar_lines_fixed::<16>(data, lines, line_stride, forward),
        8 => haar_lines_fixed::<8>(data, lines, line_stride, forward),
        4 => haar_lines_fixed::<4>(data, lines, line_stride, forward),
        2 => haar_lines_fixed::<2>(data, lines, line_stride, forward),
        _ => {
            let tmp = &mut scratch[..n];
            for j in 0..lines {
                let line = &mut data[j * line_stride..j * line_stride + n];
                haar_line(line, tmp, forward);
                line.copy_from_slice(tmp);
            }
        }
    }
}

/// [`haar_line`] on lines of 16 values with explicit AVX2 shuffles (two in-lane shuffles and
/// two lane permutes per line, where the compiler's own code needs about twice as many). The
/// arithmetic is that of [`haar_line`]: `h·(a + b)` and `h·(a − b)` per pair.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
mod haar16_avx2 {
    use std::arch::x86_64::*;

    pub(super) fn lines(data: &mut [f32], lines: usize, line_stride: usize, forward: bool) {
        for j in 0..lines {
            let line: &mut [f32; 16] = (&mut data[j * line_stride..j * line_stride + 16])
                .try_into()
                .expect("16 values");
            let p = line.as_mut_ptr();
            // SAFETY: AVX and AVX2 are enabled for the whole build (the `cfg` of this module),
            // so the intrinsics can run; `line` is a `&mut [f32; 16]`: the two unaligned 8-value
            // loads and stores at offsets 0 and 8 stay inside it, and nothing else aliases it.
            unsafe {
                let h = _mm256_set1_ps(std::f32::consts::FRAC_1_SQRT_2);
                let a = _mm256_loadu_ps(p);
                let b = _mm256_loadu_ps(p.add(8));
                let (lo, hi) = if forward {
                    // even / odd samples: [x0 x2 x8 x10 | x4 x6 x12 x14] and the odd ones
                    let e = _mm256_shuffle_ps::<0x88>(a, b);
                    let o = _mm256_shuffle_ps::<0xDD>(a, b);
                    let s = _mm256_mul_ps(h, _mm256_add_ps(e, o));
                    let d = _mm256_mul_ps(h, _mm256_sub_ps(e, o));
                    // 64-bit quarters 0 2 1 3: back to the order 0..8
                    let fix = |v: __m256| {
                        _mm256_castpd_ps(_mm256_permute4x64_pd::<0xD8>(_mm256_castps_pd(v)))
                    };
                    (fix(s), fix(d))
                } else {
                    let s = _mm256_mul_ps(h, _mm256_add_ps(a, b));
                    let d = _mm256_mul_ps(h, _mm256_sub_ps(a, b));
                    // interleave: [s0 d0 s1 d1 | s4 d4 s5 d5] and [s2 d2 s3 d3 | s6 d6 s7 d7]
                    let u = _mm256_unpacklo_ps(s, d);
                    let v = _mm256_unpackhi_ps(s, d);
                    (
                        _mm256_permute2f128_ps::<0x20>(u, v),
                        _mm256_permute2f128_ps::<0x31>(u, v),
                    )
                };
                _mm256_storeu_ps(p, lo);
                _mm256_storeu_ps(p.add(8), hi);
            }
        }
    }
}

fn haar_lines_fixed<const N: usize>(
    data: &mut [f32],
    lines: usize,
    line_stride: usize,
    forward: bool,
) {
    let mut tmp = [0f32; N];
    for j in 0..lines {
        let line: &mut [f32; N] = (&mut data[j * line_stride..j * line_stride + N])
            .try_into()
            .expect("N values");
        haar_line(line, &mut tmp, forward);
        *line = tmp;
    }
}

#[inline(always)]
fn haar_line(line: &[f32], tmp: &mut [f32], forward: bool) {
    let n = line.len();
    let m = n / 2;
    let h = std::f32::consts::FRAC_1_SQRT_2;
    if forward {
        for o in 0..m {
            let (a, b) = (line[2 * o], line[2 * o + 1]);
            tmp[o] = h * (a + b);
            tmp[m + o] = h * (a - b);
        }
    } else {
        for o in 0..m {
            let (s, d) = (line[o], line[m + o]);
            tmp[2 * o] = h * (s + d);
            tmp[2 * o + 1] = h * (s - d);
        }
    }
}

/// One row of [`lift_update`]: `out = lo + sign · (c1 (r1 − r2) + c2 (r3 − r4))` with `r1..r4`
/// the detail rows o+1, o−1, o−2, o+2 (the same arithmetic, written to another row).
#[inline]
pub(crate) fn lift_update_row(
    out: &mut [f32],
    lo: &[f32],
    [r1, r2, r3, r4]: [&[f32]; 4],
    (c1, c2): (f32, f32),
    sign: f32,
) {
    let w = out.len();
    let (lo, r1, r2, r3, r4) = (&lo[..w], &r1[..w], &r2[..w], &r3[..w], &r4[..w]);
    // `sign` is ±1: `lo + sign·u` is exactly `lo + u` or `lo − u`
    if sign > 0.0 {
        for i in 0..w {
            out[i] = lo[i] + (c1 * (r1[i] - r2[i]) + c2 * (r3[i] - r4[i]));
        }
    } else {
        for i in 0..w {
            out[i] = lo[i] - (c1 * (r1[i] - r2[i]) + c2 * (r3[i] - r4[i]));
        }
    }
}

/// Rows `o+1, o−1, o−2, o+2` (mod `m`) read by the update of row `o` in [`lift_update`].
#[inline]
pub(crate) fn update_rows(o: usize, m: usize) -> [usize; 4] {
    [
        (o + 1) % m,
        (o + m - 1) % m,
        (o + 2 * m - 2) % m,
        (o + 2) % m,
    ]
}

/// `lo[o] += sign · (c1 (hi[o+1] − hi[o−1]) + c2 (hi[o−2] − hi[o+2]))` on rows of `w` values
/// (indices mod `m`); `sign` = 1 analyses, −1 undoes it exactly.
fn lift_update(lo: &mut [f32], hi: &[f32], m: usize, w: usize, (c1, c2): (f32, f32), sign: f32) {
    // equal-length zipped slices: no bounds checks, one vectorised loop
    // `sign` is ±1: `s + sign·u` is exactly `s + u` or `s − u`
    let add = sign > 0.0;
    let update = |sl: &mut [f32], r1: &[f32], r2: &[f32], r3: &[f32], r4: &[f32]| {
        let zipped = sl.iter_mut().zip(r1).zip(r2).zip(r3).zip(r4);
        if add {
            for ((((s, a), b), c), d) in zipped {
                *s += c1 * (a - b) + c2 * (c - d);
            }
        } else {
            for ((((s, a), b), c), d) in zipped {
                *s -= c1 * (a - b) + c2 * (c - d);
            }
        }
    };
    // rows 2..m−2 have no periodic wrap: one long loop over all of them
    let (a, b) = if m >= 5 { (2, m - 2) } else { (0, 0) };
    if b > a {
        let (s, e) = (a * w, b * w);
        update(
            &mut lo[s..e],
            &hi[s + w..e + w],
            &hi[s - w..e - w],
            &hi[s - 2 * w..e - 2 * w],
            &hi[s + 2 * w..e + 2 * w],
        );
    }
    let wrap = |i: usize| i % m;
    // the rows with a periodic wrap: 0..a and b..m (all of them when m < 5)
    let wrapped = if b > a {
        (0..a).chain(b..m)
    } else {
        (0..m).chain(m..m)
    };
    for o in wrapped {
        let (p1, m1) = (wrap(o + 1), wrap(o + m - 1));
        let (p2, m2) = (wrap(o + 2), wrap(o + 2 * m - 2));
        update(
            &mut lo[o * w..][..w],
            &hi[p1 * w..][..w],
            &hi[m1 * w..][..w],
            &hi[m2 * w..][..w],
            &hi[p2 * w..][..w],
        );
    }
}

/// Lifting level (see [`AxisFilters::lifting`]) along contiguous lines: `lines` lines of `n`
/// samples, line `j` at `j * line_stride`. `scratch` holds `n` values.
pub(crate) fn lifting_lines(
    (c1, c2): (f32, f32),
    data: &mut [f32],
    n: usize,
    lines: usize,
    line_stride: usize,
    scratch: &mut [f32],
    forward: bool,
) {
    let m = n / 2;
    let h = std::f32::consts::FRAC_1_SQRT_2;
    if c1 == 0.0 && c2 == 0.0 {
        return haar_lines(data, n, lines, line_stride, scratch, forward);
    }
    // lo: m values; hx: the m details with two periodic guard values on each side
    let (lo, hx) = scratch[..2 * m + 4].split_at_mut(m);
    let guard = |hx: &mut [f32]| {
        hx[0] = hx[2 + (2 * m - 2) % m];
        hx[1] = hx[2 + (m - 1) % m];
        hx[m + 2] = hx[2];
        hx[m + 3] = hx[2 + 1 % m];
    };
    for j in 0..lines {
        let line = &mut data[j * line_stride..j * line_stride + n];
        if forward {
            for o in 0..m {
                let (a, b) = (line[2 * o], line[2 * o + 1]);
                lo[o] = h * (a + b);
                hx[o + 2] = h * (a - b);
            }
            guard(hx);
            for o in 0..m {
                line[o] = lo[o] + (c1 * (hx[o + 3] - hx[o + 1]) + c2 * (hx[o] - hx[o + 4]));
            }
            line[m..].copy_from_slice(&hx[2..m + 2]);
        } else {
            hx[2..m + 2].copy_from_slice(&line[m..]);
            guard(hx);
            for o in 0..m {
                lo[o] = line[o] - (c1 * (hx[o + 3] - hx[o + 1]) + c2 * (hx[o] - hx[o + 4]));
            }
            for o in 0..m {
                let (s, d) = (lo[o], hx[o + 2]);
                line[2 * o] = h * (s + d);
                line[2 * o + 1] = h * (s - d);
            }
        }
    }
}

#[inline]
fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// Multi-level 1D periodised DWT of a signal (f64 reference path, used for noise gains and
/// tests). Output is packed `[cA_L, cD_L, cD_{L−1}, …, cD_1]` like `np.concatenate(pywt.wavedec)`.
pub fn wavedec_1d(w: Wavelet, x: &[f64], levels: usize) -> Vec<f64> {
    let fb = w.filter_bank();
    let half = (fb.dec_lo.len() / 2) as isize;
    let mut out = x.to_vec();
    let mut n = x.len();
    for _ in 0..levels {
        let m = n / 2;
        let src = out[..n].to_vec();
        for o in 0..m {
            let (mut lo, mut hi) = (0.0, 0.0);
            for k in 0..fb.dec_lo.len() {
                let s = src[src_index(half, o, k, n)];
                lo += fb.dec_lo[k] * s;
                hi += fb.dec_hi[k] * s;
            }
            out[o] = lo;
            out[m + o] = hi;
        }
        n = m;
    }
    out
}

/// Inverse of [`wavedec_1d`].
pub fn waverec_1d(w: Wavelet, c: &[f64], levels: usize) -> Vec<f64> {
    let fb = w.filter_bank();
    let half = (fb.dec_lo.len() / 2) as isize;
    let mut out = c.to_vec();
    let mut n = c.len() >> levels;
    for _ in 0..levels {
        let m = n;
        n *= 2;
        let mut x = vec![0.0; n];
        for o in 0..m {
            for k in 0..fb.rec_lo.len() {
                let d = dst_index(half, o, k, n);
                x[d] += fb.rec_lo[k] * out[o] + fb.rec_hi[k] * out[m + o];
            }
        }
        out[..n].copy_from_slice(&x);
    }
    out
}

/// Exact noise gains of a periodised multi-level 1D transform of length `n`: for each level
/// `l = 0..=levels`, the ℓ2 norm of the level-`l` approximation atoms (`approx[0] = 1`), and for
/// `l = 1..=levels` the norm of the level-`l` detail atoms (`detail[0]` unused, 0). For unit white
/// noise these are the standard deviations of the coefficients.
#[derive(Clone, Debug, PartialEq)]
pub struct AxisGains {
    /// Approximation-atom norms per level.
    pub approx: Vec<f64>,
    /// Detail-atom norms per level.
    pub detail: Vec<f64>,
}

/// Compute [`AxisGains`] by transforming every unit impulse (exact for the periodised
/// transform; all atoms of one band have the same norm by shift invariance, the mean is taken).
pub fn axis_gains(w: Wavelet, n: usize, levels: usize) -> AxisGains {
    let mut approx = vec![1.0; levels + 1];
    let mut detail = vec![0.0; levels + 1];
    for l in 1..=levels {
        let mut row_sq = vec![0.0; n];
        let mut e = vec![0.0; n];
        for m in 0..n {
            e.fill(0.0);
            e[m] = 1.0;
            let c = wavedec_1d(w, &e, l);
            for (r, v) in row_sq.iter_mut().zip(&c) {
                *r += v * v;
            }
        }
        let na = n >> l;
        approx[l] = (row_sq[..na].iter().sum::<f64>() / na as f64).sqrt();
        detail[l] = (row_sq[na..2 * na].iter().sum::<f64>() / na as f64).sqrt();
    }
    AxisGains { approx, detail }
}
