//! The AVX-512F kernels of block matching (x86-64 only; a matcher plans them when the CPU has
//! the feature, detected at run time): the 8×8 inner products of the direct path, the bound of
//! the selection (16 lanes merged into the portable 8-lane lists, its k-th value by a bitonic
//! network) and the shortlist of the candidates within the bound (vector compares and
//! compressed stores). Each is checked against the portable code by a test: the same results,
//! bit for bit.

use super::direct::{Window, inner_products_impl};
use super::select::{DEPTH, LANES, Shortlist};

/// [`inner_products`] for 8×8 blocks with AVX-512: blocks of 8 window rows × 32 columns by
/// [`dot_rows8x32_avx512`], the remaining rows by [`inner_products_impl`] compiled with 512-bit
/// FMAs (four window rows at a time). The same fused multiply-adds in the same order, so the
/// same results.
///
/// [`inner_products`]: super::direct::inner_products
#[target_feature(enable = "avx512f")]
pub(super) fn inner_products_8_avx512(r: &[f32], win: Window<'_>, ip: &mut [f32]) {
    let Window {
        ext,
        ew,
        py,
        px,
        my,
        mx,
    } = win;
    // blocks of 8 window rows × 32 columns, then the rest as before
    let mut i = 0;
    if mx.is_multiple_of(32) {
        while i + 8 <= my {
            for j0 in (0..mx).step_by(32) {
                dot_rows8x32_avx512(r, ext, ew, py + i, px + j0, &mut ip[i * mx + j0..], mx);
            }
            i += 8;
        }
    }
    let rest = Window {
        py: py + i,
        my: my - i,
        ..win
    };
    inner_products_impl::<8, true>(r, 8, rest, &mut ip[i * mx..])
}

/// Inner products of an 8×8 reference `r` with the candidates of 8 window rows × 32 columns
/// (top-left candidate at `ext` row `y`, column `x`), into `out[i·mx + j]`.
///
/// The 15 frame rows involved are read in order, each shifted row segment loaded once and used
/// by every window row it belongs to (row `i` with tap row `a = rr − i`), instead of once per
/// (window row, tap row): a quarter of the loads, most of which straddle a cache line. For each
/// output the fused multiply-adds still run over `a`, then `b`, ascending, from 0: the results
/// are bit for bit those of [`direct_dot`].
///
/// [`direct_dot`]: super::direct::direct_dot
#[target_feature(enable = "avx512f")]
fn dot_rows8x32_avx512(
    r: &[f32],
    ext: &[f32],
    ew: usize,
    y: usize,
    x: usize,
    out: &mut [f32],
    mx: usize,
) {
    use std::arch::x86_64::*;
    let r: &[f32; 64] = r[..64].try_into().expect("an 8x8 reference");
    let rows: [&[f32; 39]; 15] = std::array::from_fn(|rr| {
        ext[(y + rr) * ew + x..][..39]
            .try_into()
            .expect("39 values")
    });
    let mut acc = [_mm512_setzero_ps(); 16];
    macro_rules! tap_rows {
        ($($rr:literal)*) => { $( tap_row::<$rr>(r, rows[$rr], &mut acc); )* };
    }
    tap_rows!(0 1 2 3 4 5 6 7 8 9 10 11 12 13 14);
    let out = &mut out[..7 * mx + 32];
    for (i, pair) in acc.chunks_exact(2).enumerate() {
        let o = &mut out[i * mx..][..32];
        // SAFETY: `o` holds 32 values, the two 16-value unaligned stores.
        unsafe {
            _mm512_storeu_ps(o.as_mut_ptr(), pair[0]);
            _mm512_storeu_ps(o.as_mut_ptr().add(16), pair[1]);
        }
    }
}

/// Frame row `RR` of [`dot_rows8x32_avx512`]: for each tap `b`, the two 16-column segments
/// starting at `b` feed window rows `i` with `0 ≤ RR − i < 8` (tap row `RR − i`; the test is
/// resolved at compile time).
#[target_feature(enable = "avx512f")]
#[inline]
fn tap_row<const RR: usize>(
    r: &[f32; 64],
    row: &[f32; 39],
    acc: &mut [std::arch::x86_64::__m512; 16],
) {
    use std::arch::x86_64::*;
    // a loop kept as a loop (not unrolled across the frame rows, which makes the compiler keep
    // every loaded segment alive and spill), one tap per iteration
    let taps = std::hint::black_box(8usize).min(8);
    for b in 0..taps {
        // SAFETY: b + 32 ≤ 39: both 16-value loads lie inside `row`.
        let (s0, s1) = unsafe {
            (
                _mm512_loadu_ps(row.as_ptr().add(b)),
                _mm512_loadu_ps(row.as_ptr().add(b + 16)),
            )
        };
        macro_rules! window_rows {
            ($($i:literal)*) => { $(
                if RR.wrapping_sub($i) < 8 {
                    let c = _mm512_set1_ps(r[(RR.wrapping_sub($i)) * 8 + b]);
                    acc[2 * $i] = _mm512_fmadd_ps(c, s0, acc[2 * $i]);
                    acc[2 * $i + 1] = _mm512_fmadd_ps(c, s1, acc[2 * $i + 1]);
                }
            )* };
        }
        window_rows!(0 1 2 3 4 5 6 7);
    }
}

/// Pass 2 of [`select_nearest`](super::select::select_nearest) with AVX-512: every candidate with a distance ≤ `bound`, in
/// row-major order, compressed into `short.d` (distance) and `short.pos` (position key
/// `rowpos[i] + colpos[j]`); returns their number. `short.d` and `short.pos` must hold
/// `dist.len() + 16` values (each compressed store writes 16).
#[target_feature(enable = "avx512f")]
pub(super) fn shortlist_avx512(
    dist: &[f32],
    mx: usize,
    rowpos: &[u32],
    colpos: &[u32],
    bound: f32,
    short: &mut Shortlist,
) -> usize {
    use std::arch::x86_64::*;
    assert!(short.d.len() >= dist.len() + 16 && short.pos.len() >= dist.len() + 16);
    assert!(colpos.len() >= mx && rowpos.len() * mx >= dist.len());
    let b = _mm512_set1_ps(bound);
    let mut n = 0usize;
    for (drow, &rp) in dist.chunks_exact(mx).zip(rowpos) {
        let rpv = _mm512_set1_epi32(rp as i32);
        let mut j = 0;
        while j < mx {
            let lanes = (mx - j).min(16);
            let live: __mmask16 = if lanes == 16 {
                0xffff
            } else {
                (1u16 << lanes) - 1
            };
            // SAFETY: the masked loads read only the `lanes` values at `drow[j..]` and
            // `colpos[j..]`, inside the slices (j + lanes ≤ mx ≤ their lengths); masked-off
            // lanes are not accessed. The full 16-value stores at `n` stay inside the scratch
            // (n ≤ dist.len() − lanes before the store, and the scratch holds dist.len() + 16).
            unsafe {
                let d = _mm512_maskz_loadu_ps(live, drow.as_ptr().add(j));
                let hit = _mm512_mask_cmp_ps_mask::<_CMP_LE_OQ>(live, d, b);
                // stored whether or not there is a hit: no branch to mispredict
                let c = _mm512_maskz_loadu_epi32(live, colpos.as_ptr().add(j) as *const i32);
                let pos = _mm512_add_epi32(rpv, c);
                _mm512_storeu_ps(
                    short.d.as_mut_ptr().add(n),
                    _mm512_maskz_compress_ps(hit, d),
                );
                _mm512_storeu_si512(
                    short.pos.as_mut_ptr().add(n) as *mut __m512i,
                    _mm512_maskz_compress_epi32(hit, pos),
                );
                n += hit.count_ones() as usize;
            }
            j += lanes;
        }
    }
    n
}

/// [`lane_bound`](super::select::lane_bound) with AVX-512: 16 lanes (candidate index mod 16), each keeping its `DEPTH`
/// smallest values with the same compare-and-swap insertion (min/max with the operand order
/// of `if v < a`); lanes `l` and `l + 8` are then merged into the `DEPTH` smallest of their
/// union (the first half-cleaner of a bitonic merge of two ascending lists), which is lane `l`
/// of `lane_bound`: the same 32 values, so the same bound (up to the sign of a zero, which
/// the `≤` tests of pass 2 do not see).
#[target_feature(enable = "avx512f")]
pub(super) fn lane_bound_avx512(dist: &[f32], keep: usize) -> f32 {
    use std::arch::x86_64::*;
    const _: () = assert!(LANES == 8 && DEPTH == 4);
    let inf = _mm512_set1_ps(f32::INFINITY);
    let mut top = [inf; DEPTH];
    let mut offer = |mut x: __m512| {
        for a in top.iter_mut() {
            let lo = _mm512_min_ps(x, *a);
            x = _mm512_max_ps(*a, x);
            *a = lo;
        }
    };
    let mut chunks = dist.chunks_exact(16);
    for c in chunks.by_ref() {
        // SAFETY: `c` holds 16 values.
        offer(unsafe { _mm512_loadu_ps(c.as_ptr()) });
    }
    let rest = chunks.remainder();
    if !rest.is_empty() {
        let live: __mmask16 = (1u16 << rest.len()) - 1;
        // SAFETY: the masked load reads only the `rest.len()` values of `rest`.
        offer(unsafe { _mm512_mask_loadu_ps(inf, live, rest.as_ptr()) });
    }
    let mut all = [0f32; LANES * DEPTH];
    for (i, dst) in all.chunks_exact_mut(LANES).enumerate() {
        let a = _mm512_castps512_ps256(top[i]);
        let b = _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(
            top[DEPTH - 1 - i],
        )));
        // SAFETY: `dst` holds 8 values.
        unsafe { _mm256_storeu_ps(dst.as_mut_ptr(), _mm256_min_ps(a, b)) };
    }
    // the keep-th smallest of the 32: both halves sorted, merged into the 16 smallest and the
    // 16 largest, the half holding it sorted (branch-free compare-exchange networks; the same
    // value as a selection, up to the sign of a zero)
    // SAFETY: `all` holds 32 values, the two 16-value loads.
    let (v0, v1) = unsafe {
        (
            _mm512_loadu_ps(all.as_ptr()),
            _mm512_loadu_ps(all.as_ptr().add(16)),
        )
    };
    let (a, b) = (sort16(v0), sort16(v1));
    let rb = _mm512_permutexvar_ps(
        _mm512_setr_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0),
        b,
    );
    let half = if keep <= 16 {
        _mm512_min_ps(a, rb)
    } else {
        _mm512_max_ps(rb, a)
    };
    let mut sorted = [0f32; 16];
    // SAFETY: `sorted` holds 16 values.
    unsafe { _mm512_storeu_ps(sorted.as_mut_ptr(), merge16(half)) };
    sorted[(keep - 1) % 16]
}

/// One compare-exchange step of a bitonic network on 16 lanes: lane `i` and lane `i ^ J`,
/// the lower lane keeping the smaller value in blocks of `K` lanes sorted ascending (`i & K`
/// = 0, or `K` = 16) and the larger in the others. Each pair keeps both of its values.
#[target_feature(enable = "avx512f")]
#[inline]
fn exchange<const J: i32, const K: i32>(v: std::arch::x86_64::__m512) -> std::arch::x86_64::__m512 {
    use std::arch::x86_64::*;
    const fn takes_min(j: i32, k: i32) -> u16 {
        let mut mask = 0u16;
        let mut i = 0;
        while i < 16 {
            if ((i & j) == 0) == ((i & k) == 0) {
                mask |= 1 << i;
            }
            i += 1;
        }
        mask
    }
    let iota = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let partner = _mm512_permutexvar_ps(_mm512_xor_si512(iota, _mm512_set1_epi32(J)), v);
    // lane i: min(v_i, v_p) or max(v_i, v_p); its partner the other one, operands swapped, so
    // that equal values (±0) are kept, not duplicated
    let lo = _mm512_min_ps(v, partner);
    let hi = _mm512_max_ps(v, partner);
    _mm512_mask_blend_ps(takes_min(J, K), hi, lo)
}

/// The 16 lanes sorted ascending (bitonic sort).
#[target_feature(enable = "avx512f")]
#[inline]
fn sort16(v: std::arch::x86_64::__m512) -> std::arch::x86_64::__m512 {
    let v = exchange::<1, 2>(v);
    let v = exchange::<2, 4>(v);
    let v = exchange::<1, 4>(v);
    let v = exchange::<4, 8>(v);
    let v = exchange::<2, 8>(v);
    let v = exchange::<1, 8>(v);
    merge16(v)
}

/// A bitonic sequence of 16 lanes sorted ascending.
#[target_feature(enable = "avx512f")]
#[inline]
fn merge16(v: std::arch::x86_64::__m512) -> std::arch::x86_64::__m512 {
    let v = exchange::<8, 16>(v);
    let v = exchange::<4, 16>(v);
    let v = exchange::<2, 16>(v);
    exchange::<1, 16>(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matching::select::lane_bound;

    #[test]
    fn avx512_lane_bound_equals_the_portable_one() {
        if !super::super::has_avx512() {
            eprintln!("SKIPPED: this CPU has no AVX-512F; the AVX-512 lane bound cannot run");
            return;
        }
        let mut state = 777u64;
        let mut rnd = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as u32
        };
        for case in 0..300 {
            let len = [1024, 3, 16, 17, 65, 400][case % 6];
            let levels = 1 + rnd() % 40;
            let dist: Vec<f32> = (0..len)
                .map(|_| match rnd() % 25 {
                    0 => f32::INFINITY,
                    1 => -0.0,
                    _ => (rnd() % levels) as f32 * 0.5 - 2.0,
                })
                .collect();
            for keep in [1, 7, 15, 32.min(len)] {
                // SAFETY: the CPU has AVX-512F (checked above).
                let wide = unsafe { lane_bound_avx512(&dist, keep) };
                // equal as numbers: the bound is only compared with `<=`, so a −0 where the
                // portable pass has +0 (ties of zeros kept in another order) changes nothing
                assert_eq!(wide, lane_bound(&dist, keep), "case {case} keep {keep}");
            }
        }
    }
}
