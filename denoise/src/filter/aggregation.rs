//! Stage 5 of the filter of §2.1 (G-BM3D), aggregation: every filtered group (averaged with its
//! cycle-spin pass and clipped as it is read) is added back at its matched positions with weight
//! 1/(TV₃D(group) + ε) times the separable window, into numerator and weight images
//! ([`tv3d`], [`aggregate_generic`]). The default geometry (8×8 blocks, K = 16) has fixed-size
//! paths with the same arithmetic in the same order ([`aggregate_fixed`], and
//! [`aggregate_8x16_haar`], which also undoes the transform's last Haar step along depth as it
//! reads); the frame plan picks one per translation.

use super::assembly::{BlockIndex, Grid, transpose8x8, wrap_once};
use super::shrinkage::unshift_average_pixel;
use crate::matching::Matches;

/// A filtered volume as aggregation reads it: the estimate, the volume of the cycle-spinning
/// pass (shifted by (1, 1, 1)) when there is one, and whether to clip to ≥ 0.
#[derive(Clone, Copy)]
pub(crate) struct Filtered<'a> {
    pub(crate) est: &'a [f32],
    pub(crate) spun: Option<&'a [f32]>,
    pub(crate) clip: bool,
}

/// The weights of aggregation: the separable window (`n × n`) and the ε of 1/(TV₃D + ε).
#[derive(Clone, Copy)]
pub(crate) struct AggWeights<'a> {
    pub(crate) window: &'a [f32],
    pub(crate) eps: f32,
}

/// 3D total variation of a filtered group stored `[a][b][z]` (row, col within the block, depth):
/// ¼Σ|Δ³ along cols| + ¼Σ|Δ³ along rows| + Σ|Δ along depth|.
#[inline(always)]
fn tv3d(group: &[f32], n: usize, k: usize, acc: &mut [f32]) -> f32 {
    // per-depth partial sums (vectorised over z), added up at the end
    let (acc_xy, acc_z) = acc[..2 * k].split_at_mut(k);
    acc_xy.fill(0.0);
    acc_z.fill(0.0);
    let at = |a: usize, b: usize| &group[(a * n + b) * k..(a * n + b + 1) * k];
    let third = |acc: &mut [f32], p: &[f32], q: &[f32], r: &[f32], s: &[f32]| {
        for z in 0..k {
            acc[z] += (s[z] - 3.0 * r[z] + 3.0 * q[z] - p[z]).abs();
        }
    };
    for a in 0..n {
        for b in 0..n.saturating_sub(3) {
            third(acc_xy, at(a, b), at(a, b + 1), at(a, b + 2), at(a, b + 3));
            third(acc_xy, at(b, a), at(b + 1, a), at(b + 2, a), at(b + 3, a));
        }
        for b in 0..n {
            let g = at(a, b);
            for z in 1..k {
                acc_z[z] += (g[z] - g[z - 1]).abs();
            }
        }
    }
    0.25 * acc_xy.iter().sum::<f32>() + acc_z.iter().sum::<f32>()
}

/// Inverse-TV weighted aggregation of every group at its matched positions, for `N × N` blocks
/// and `K` per group (`N ≤ h, w`), into `bufs` (numerator and weight images in `bufs.tiles`).
/// The group is read from `f.est`, averaged with the un-shifted `f.spun` volume (the
/// cycle-spinning pass) when given, and clipped to ≥ 0 when `f.clip`: each pixel's depth run is
/// averaged with the un-shifted spun run as one fixed-length vector operation, and block rows
/// and cols are wrapped from the matched positions directly. The arithmetic and its order are
/// those of [`aggregate_generic`].
pub(crate) fn aggregate_fixed<const N: usize, const K: usize>(
    f: &Filtered<'_>,
    (h, w): (usize, usize),
    m: &Matches,
    wts: &AggWeights<'_>,
    bufs: &mut AggBuffers,
    parallel: bool,
) {
    let Filtered { est, spun, clip } = *f;
    let tiles = &mut bufs.tiles;
    let fill = |py: usize, px: usize, group: &mut [[f32; K]]| {
        for a in 0..N {
            let y = py + a;
            let src = &est[(y * w + px) * K..][..N * K];
            let dst = &mut group[a * N..(a + 1) * N];
            match spun {
                Some(c) => {
                    let ys = wrap_once(y + 1, h);
                    for (b, (e, o)) in src.chunks_exact(K).zip(dst.iter_mut()).enumerate() {
                        let xs = wrap_once(px + b + 1, w);
                        let base = (ys * w + xs) * K;
                        let e: &[f32; K] = e.try_into().expect("K values");
                        // the spun run's depth index is one ahead (see unshift_average_pixel):
                        // o[z] uses run[z + 1], and o[K − 1] run[0]. The K values from run[1]
                        // are one unaligned vector (its last lane, the next run's first value,
                        // is then replaced); the volume's last run has nothing after it
                        if base + K < c.len() {
                            let sv: &[f32; K] = c[base + 1..][..K].try_into().expect("K values");
                            for z in 0..K {
                                o[z] = (e[z] + sv[z]) * 0.5;
                            }
                        } else {
                            for z in 0..K - 1 {
                                o[z] = (e[z] + c[base + z + 1]) * 0.5;
                            }
                        }
                        o[K - 1] = (e[K - 1] + c[base]) * 0.5;
                        if clip {
                            for v in o.iter_mut() {
                                *v = v.max(0.0);
                            }
                        }
                    }
                }
                None => {
                    for (e, o) in src.chunks_exact(K).zip(dst.iter_mut()) {
                        o.copy_from_slice(e);
                        if clip {
                            for v in o.iter_mut() {
                                *v = v.max(0.0);
                            }
                        }
                    }
                }
            }
        }
    };
    aggregate_tiles::<N, K>(
        (h, w),
        m,
        wts,
        fill,
        // (`tv3d` zeroes the 2K values it uses)
        |group, acc| tv3d(group, N, K, acc),
        // [a][b][z] → [z][a][b], so each block row is contiguous
        transpose_runs::<K>,
        tiles,
        parallel,
    )
}

/// The buffers of one aggregation: [`TileBuffers`] and the TV accumulators.
#[derive(Debug, Default)]
pub(crate) struct AggBuffers {
    pub(crate) tiles: TileBuffers,
    acc: Vec<f32>,
}

/// The numerator and weight images of one aggregation and its per-group scratch (the group,
/// in pixel and in block order, and its weights).
#[derive(Debug, Default)]
pub(crate) struct TileBuffers {
    pub(crate) num: Vec<f32>,
    pub(crate) wgt: Vec<f32>,
    group: Vec<f32>,
    gt: Vec<f32>,
    ww: Vec<f32>,
    /// The TV accumulators (2K values).
    tv_acc: Vec<f32>,
    /// Parallel aggregation: every group in block order with its weights, and per tile row the
    /// group and TV scratch of one group.
    all_gt: Vec<f32>,
    all_ww: Vec<f32>,
    row_scratch: Vec<f32>,
}

/// The tile loop of the fixed-size aggregations: for every reference tile (top-left `py, px`)
/// `fill` writes its group (`[a][b]`, runs of `K`), `tv` gives the group's total variation (with
/// a scratch of 2K values) and `order` puts it in block order (`[z][a][b]`); the group is then
/// weighted by `window / (TV + ε)` and added in at its matched positions. The images and scratch
/// are `bufs` (the images zeroed first; the scratch is overwritten for every group).
///
/// `parallel` (on the current rayon pool): the groups are filtered and weighted in parallel over
/// tile rows, then added in by bands of image rows in parallel, each band taking from every
/// group, in group order, the block rows that fall in it. Every pixel receives the same terms
/// in the same order as on one thread: the same bits at any thread count.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn aggregate_tiles<const N: usize, const K: usize>(
    (h, w): (usize, usize),
    m: &Matches,
    &AggWeights { window, eps }: &AggWeights<'_>,
    fill: impl Fn(usize, usize, &mut [[f32; K]]) + Sync,
    tv: impl Fn(&[f32], &mut [f32]) -> f32 + Sync,
    order: impl Fn(&[[f32; K]], &mut [f32]) + Sync,
    bufs: &mut TileBuffers,
    parallel: bool,
) {
    let TileBuffers {
        num,
        wgt,
        group,
        gt,
        ww,
        tv_acc,
        all_gt,
        all_ww,
        row_scratch,
    } = bufs;
    num.clear();
    num.resize(h * w, 0.0);
    wgt.clear();
    wgt.resize(h * w, 0.0);
    let (ty, tx) = m.tiles;
    let (gsz, wsz) = (N * N * K, N * N);
    // one group: filled, weighted by window / (TV + ε) into `ww`, put in block order in `gt`
    let weigh = |py: usize,
                 px: usize,
                 group: &mut [[f32; K]],
                 acc: &mut [f32],
                 gt: &mut [f32],
                 ww: &mut [f32]| {
        fill(py, px, group);
        let wt = 1.0 / (tv(group.as_flattened(), acc) + eps);
        for (o, &wv) in ww.iter_mut().zip(window) {
            *o = wt * wv;
        }
        order(group, gt);
    };
    if parallel {
        use rayon::prelude::*;
        all_gt.resize(ty * tx * gsz, 0.0);
        all_ww.resize(ty * tx * wsz, 0.0);
        row_scratch.resize(ty * (gsz + 2 * K), 0.0);
        all_gt
            .par_chunks_mut(tx * gsz)
            .zip(all_ww.par_chunks_mut(tx * wsz))
            .zip(row_scratch.par_chunks_mut(gsz + 2 * K))
            .enumerate()
            .for_each(|(r, ((gts, wws), scratch))| {
                let (group, acc) = scratch.split_at_mut(gsz);
                let group: &mut [[f32; K]] = group.as_chunks_mut::<K>().0;
                for (c, (gt, ww)) in gts
                    .chunks_exact_mut(gsz)
                    .zip(wws.chunks_exact_mut(wsz))
                    .enumerate()
                {
                    weigh(r * N, c * N, group, acc, gt, ww);
                }
            });
        // bands of whole rows, one per thread (any split gives the same bits)
        let bands = rayon::current_num_threads().clamp(1, h);
        let rows = h.div_ceil(bands);
        let (all_gt, all_ww) = (&all_gt[..], &all_ww[..]);
        num.par_chunks_mut(rows * w)
            .zip(wgt.par_chunks_mut(rows * w))
            .enumerate()
            .for_each(|(b, (num, wgt))| {
                let r0 = b * rows;
                let band = r0..r0 + num.len() / w;
                for t in 0..ty * tx {
                    scatter_group_rows::<N>(
                        m.group(t),
                        &all_gt[t * gsz..][..gsz],
                        &all_ww[t * wsz..][..wsz],
                        (h, w),
                        &band,
                        num,
                        wgt,
                    );
                }
            });
        return;
    }
    group.resize(gsz, 0.0);
    let group: &mut [[f32; K]] = group.as_chunks_mut::<K>().0;
    gt.resize(gsz, 0.0);
    ww.resize(wsz, 0.0);
    tv_acc.resize(2 * K, 0.0);
    for t in 0..ty * tx {
        weigh((t / tx) * N, (t % tx) * N, group, tv_acc, gt, ww);
        scatter_group::<N>(m.group(t), gt, ww, (h, w), num, wgt);
    }
}

/// [`scatter_group`] restricted to the image rows `band` (`num` and `wgt` hold those rows
/// only): the same terms, in the same order, for each of their pixels. A block of an earlier
/// frame (row ≥ h, a spatio-temporal group) is side information only: skipped.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn scatter_group_rows<const N: usize>(
    group: &[(u32, u32)],
    gt: &[f32],
    ww: &[f32],
    (h, w): (usize, usize),
    band: &std::ops::Range<usize>,
    num: &mut [f32],
    wgt: &mut [f32],
) {
    for (z, &(my, mx)) in group.iter().enumerate() {
        let (my, mx) = (my as usize, mx as usize);
        if my >= h {
            continue;
        }
        let contiguous = mx + N <= w;
        // the block's rows my + a (a < h − my) and my + a − h (the wrapped ones), each run
        // cut to the band: a range of `a` each (a pixel takes one row of a block, so the runs'
        // order does not matter)
        let d = h - my;
        let direct = N.min(d);
        // direct rows my + a in the band: band.start − my ≤ a < band.end − my
        let lo = band.start.saturating_sub(my);
        let hi = direct.min(band.end.saturating_sub(my));
        // wrapped rows a − d in the band: band.start + d ≤ a < band.end + d
        let wlo = direct.max(band.start + d);
        let whi = N.min(band.end + d);
        for a in (lo..hi.max(lo)).chain(wlo..whi.max(wlo)) {
            let y = wrap_once(my + a, h);
            debug_assert!(band.contains(&y));
            let row = (y - band.start) * w;
            let win: &[f32; N] = ww[a * N..][..N].try_into().expect("N values");
            let blk: &[f32; N] = gt[(z * N + a) * N..][..N].try_into().expect("N values");
            if contiguous {
                let o: &mut [f32; N] = (&mut num[row + mx..][..N]).try_into().expect("N values");
                for b in 0..N {
                    o[b] += win[b] * blk[b];
                }
                let o: &mut [f32; N] = (&mut wgt[row + mx..][..N]).try_into().expect("N values");
                for b in 0..N {
                    o[b] += win[b];
                }
            } else {
                for b in 0..N {
                    let i = row + wrap_once(mx + b, w);
                    num[i] += win[b] * blk[b];
                    wgt[i] += win[b];
                }
            }
        }
    }
}

/// Add one filtered group back into the aggregation images: block `z` of `gt` (`[z][a][b]`,
/// rows contiguous) at its matched position `group[z]`, weighted by `ww` (`[a][b]`), with
/// periodic wrap; `num += ww·block`, `wgt += ww`.
#[inline(always)]
fn scatter_group<const N: usize>(
    group: &[(u32, u32)],
    gt: &[f32],
    ww: &[f32],
    (h, w): (usize, usize),
    num: &mut [f32],
    wgt: &mut [f32],
) {
    scatter_group_rows::<N>(group, gt, ww, (h, w), &(0..h), num, wgt)
}

/// [`aggregate_fixed`] for 8×8 blocks and 16 per group, on volumes whose depth runs still have
/// the Haar step of [`VolumeTransform::leading_depth_haar`] (as
/// `inverse_before_depth_haar_unchecked` leaves them): each run is synthesised here, with the
/// arithmetic of the transform's own last step, into its even depths (`h·(s + d)`) and odd
/// depths (`h·(s − d)`), which the group keeps apart (`[even | odd]`): the cycle-spin average of
/// depth z with the spun depth z + 1 is then a vertical operation, and the TV and the
/// transposition read that order. Same results as the synthesis followed by [`aggregate_fixed`].
/// Into `bufs`.
///
/// [`VolumeTransform::leading_depth_haar`]: tetrad_bases::VolumeTransform::leading_depth_haar
pub(crate) fn aggregate_8x16_haar(
    f: &Filtered<'_>,
    (h, w): (usize, usize),
    m: &Matches,
    wts: &AggWeights<'_>,
    bufs: &mut TileBuffers,
    parallel: bool,
) {
    let Filtered { est, spun, clip } = *f;
    const N: usize = 8;
    const K: usize = 16;
    const H: usize = K / 2;
    let hs = std::f32::consts::FRAC_1_SQRT_2;
    let fill = |py: usize, px: usize, group: &mut [[f32; K]]| {
        for a in 0..N {
            let y = py + a;
            let src = &est[(y * w + px) * K..][..N * K];
            let ys = wrap_once(y + 1, h);
            for (b, (e, o)) in src
                .chunks_exact(K)
                .zip(group[a * N..].iter_mut())
                .enumerate()
            {
                let (el, eh) = e.split_at(H);
                let el: &[f32; H] = el.try_into().expect("H values");
                let eh: &[f32; H] = eh.try_into().expect("H values");
                // even and odd depths of this pixel's run
                let mut ev = [0f32; H];
                let mut od = [0f32; H];
                for i in 0..H {
                    ev[i] = hs * (el[i] + eh[i]);
                    od[i] = hs * (el[i] - eh[i]);
                }
                if let Some(c) = spun {
                    // spun depth z + 1: its odd depths for z = 2i, its even depths i + 1
                    // (mod H) for z = 2i + 1
                    let xs = wrap_once(px + b + 1, w);
                    let base = (ys * w + xs) * K;
                    let sl: &[f32; H] = c[base..][..H].try_into().expect("H values");
                    let sh: &[f32; H] = c[base + H..][..H].try_into().expect("H values");
                    let last = (od[H - 1] + hs * (sl[0] + sh[0])) * 0.5;
                    for i in 0..H {
                        ev[i] = (ev[i] + hs * (sl[i] - sh[i])) * 0.5;
                    }
                    if base + K < c.len() {
                        // from one value on: lane H − 1 (the next run's value) is replaced
                        let s1: &[f32; H] = c[base + 1..][..H].try_into().expect("H values");
                        let s2: &[f32; H] = c[base + H + 1..][..H].try_into().expect("H values");
                        for i in 0..H {
                            od[i] = (od[i] + hs * (s1[i] + s2[i])) * 0.5;
                        }
                    } else {
                        for i in 0..H - 1 {
                            od[i] = (od[i] + hs * (sl[i + 1] + sh[i + 1])) * 0.5;
                        }
                    }
                    od[H - 1] = last;
                }
                if clip {
                    for i in 0..H {
                        ev[i] = ev[i].max(0.0);
                        od[i] = od[i].max(0.0);
                    }
                }
                o[..H].copy_from_slice(&ev);
                o[H..].copy_from_slice(&od);
            }
        }
    };
    // [a][b][even | odd] → [z][a][b]
    let order = |group: &[[f32; K]], gt: &mut [f32]| {
        for (a, row) in group.chunks_exact(N).enumerate() {
            for half in 0..2 {
                let blk: [[f32; 8]; 8] = std::array::from_fn(|b| {
                    row[b][half * H..half * H + H].try_into().expect("8 values")
                });
                let tr = transpose8x8(&blk);
                for (i, v) in tr.iter().enumerate() {
                    let z = 2 * i + half;
                    gt[(z * N + a) * N..][..N].copy_from_slice(v);
                }
            }
        }
    };
    aggregate_tiles::<N, K>(
        (h, w),
        m,
        wts,
        fill,
        |group, _| tv3d_split(group, N),
        order,
        bufs,
        parallel,
    )
}

/// [`tv3d`] of a group of `n × n` runs of 16 that hold the even depths, then the odd ones
/// (`[even | odd]`, see [`aggregate_8x16_haar`]): the same sums in the same order.
#[inline(always)]
fn tv3d_split(group: &[f32], n: usize) -> f32 {
    const K: usize = 16;
    const H: usize = K / 2;
    // lanes in the group's order: lane z/2 holds even depth z, lane H + z/2 odd depth z
    let mut acc_xy = [0f32; K];
    // depth differences at z = 2i + 1 (odd − even) and z = 2i, i ≥ 1 (even − previous odd);
    // lane 0 of `acc_e` (z = 0) stays 0, as in `tv3d`
    let mut acc_o = [0f32; H];
    let mut acc_e = [0f32; H];
    let at = |a: usize, b: usize| -> &[f32; K] {
        group[(a * n + b) * K..][..K].try_into().expect("K values")
    };
    #[inline(always)]
    fn third(acc: &mut [f32; 16], p: &[f32; 16], q: &[f32; 16], r: &[f32; 16], s: &[f32; 16]) {
        for z in 0..16 {
            acc[z] += (s[z] - 3.0 * r[z] + 3.0 * q[z] - p[z]).abs();
        }
    }
    for a in 0..n {
        for b in 0..n.saturating_sub(3) {
            third(
                &mut acc_xy,
                at(a, b),
                at(a, b + 1),
                at(a, b + 2),
                at(a, b + 3),
            );
            third(
                &mut acc_xy,
                at(b, a),
                at(b + 1, a),
                at(b + 2, a),
                at(b + 3, a),
            );
        }
        for b in 0..n {
            let (ev, od) = at(a, b).split_at(H);
            for i in 0..H {
                acc_o[i] += (od[i] - ev[i]).abs();
            }
            for i in 1..H {
                acc_e[i] += (ev[i] - od[i - 1]).abs();
            }
        }
    }
    let xy = (0..K)
        .map(|z| acc_xy[if z % 2 == 0 { z / 2 } else { H + z / 2 }])
        .sum::<f32>();
    let zs = (0..K)
        .map(|z| {
            if z % 2 == 0 {
                acc_e[z / 2]
            } else {
                acc_o[z / 2]
            }
        })
        .sum::<f32>();
    0.25 * xy + zs
}

/// `out[z·P + p] = runs[p][z]` for the `P = runs.len()` depth runs of a group.
fn transpose_runs<const K: usize>(runs: &[[f32; K]], out: &mut [f32]) {
    let p = runs.len();
    if K == 16 && p == 64 {
        // 8×8 groups: blocks of 8 runs × 8 depths
        for (a, row) in runs.chunks_exact(8).enumerate() {
            for zh in 0..2 {
                let blk: [[f32; 8]; 8] = std::array::from_fn(|b| {
                    row[b][zh * 8..zh * 8 + 8].try_into().expect("8 values")
                });
                let t = transpose8x8(&blk);
                for (i, v) in t.iter().enumerate() {
                    out[(zh * 8 + i) * 64 + a * 8..][..8].copy_from_slice(v);
                }
            }
        }
        return;
    }
    for (ab, g) in runs.iter().enumerate() {
        for (z, v) in g.iter().enumerate() {
            out[z * p + ab] = *v;
        }
    }
}

/// Inverse-TV weighted aggregation of every group at its matched positions, for any geometry
/// (the block pixels' wrapped indices in `bi`), into `bufs` (the images zeroed first, the
/// scratch overwritten per group). The group is read from `f.est`, averaged with the
/// un-shifted `f.spun` volume (the cycle-spinning pass) when given, and clipped to ≥ 0 when
/// `f.clip`.
#[inline(always)]
pub(crate) fn aggregate_generic(
    f: &Filtered<'_>,
    Grid { h, w, n, k }: Grid,
    m: &Matches,
    bi: &BlockIndex,
    &AggWeights { window, eps }: &AggWeights<'_>,
    bufs: &mut AggBuffers,
) {
    let Filtered { est, spun, clip } = *f;
    let AggBuffers {
        tiles:
            TileBuffers {
                num,
                wgt,
                group,
                gt,
                ww,
                ..
            },
        acc,
    } = bufs;
    num.clear();
    num.resize(h * w, 0.0);
    wgt.clear();
    wgt.resize(h * w, 0.0);
    let (ty, tx) = m.tiles;
    group.resize(k * n * n, 0.0);
    gt.resize(k * n * n, 0.0);
    ww.resize(n * n, 0.0);
    acc.resize(2 * k, 0.0);
    for t in 0..ty * tx {
        let (py, px) = ((t / tx) * n, (t % tx) * n);
        for a in 0..n {
            let y = py + a;
            let src = &est[(y * w + px) * k..(y * w + px + n) * k];
            let dst = &mut group[a * n * k..(a + 1) * n * k];
            match spun {
                Some(c) => {
                    let ys = if y + 1 == h { 0 } else { y + 1 };
                    for (b, (e, o)) in src.chunks_exact(k).zip(dst.chunks_exact_mut(k)).enumerate()
                    {
                        let xs = if px + b + 1 == w { 0 } else { px + b + 1 };
                        let s = &c[(ys * w + xs) * k..(ys * w + xs + 1) * k];
                        unshift_average_pixel(e, s, clip, o);
                    }
                }
                None => {
                    dst.copy_from_slice(src);
                    if clip {
                        for o in dst.iter_mut() {
                            *o = o.max(0.0);
                        }
                    }
                }
            }
        }
        let wt = 1.0 / (tv3d(group, n, k, acc) + eps);
        for (o, &wv) in ww.iter_mut().zip(window) {
            *o = wt * wv;
        }
        // [a][b][z] → [z][a][b], so each block row is contiguous
        for (ab, g) in group.chunks_exact(k).enumerate() {
            for (z, v) in g.iter().enumerate() {
                gt[z * n * n + ab] = *v;
            }
        }
        let (ys, xs) = bi.tile(t, k * n);
        for z in 0..k {
            let x0 = xs[z * n];
            let contiguous = x0 + n <= w;
            for a in 0..n {
                let row = ys[z * n + a] * w;
                let win = &ww[a * n..(a + 1) * n];
                let blk = &gt[(z * n + a) * n..(z * n + a + 1) * n];
                if contiguous {
                    for ((o, &wv), &v) in num[row + x0..row + x0 + n].iter_mut().zip(win).zip(blk) {
                        *o += wv * v;
                    }
                    for (o, &wv) in wgt[row + x0..row + x0 + n].iter_mut().zip(win) {
                        *o += wv;
                    }
                } else {
                    for b in 0..n {
                        let i = row + xs[z * n + b];
                        num[i] += win[b] * blk[b];
                        wgt[i] += win[b];
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tv_of_constant_and_ramp_is_zero_in_plane() {
        let (n, k) = (8, 4);
        let group = |f: &dyn Fn(usize, usize, usize) -> f32| -> Vec<f32> {
            let mut g = vec![0f32; k * n * n];
            for a in 0..n {
                for b in 0..n {
                    for z in 0..k {
                        g[(a * n + b) * k + z] = f(a, b, z);
                    }
                }
            }
            g
        };
        let mut acc = vec![0f32; 2 * k];
        assert_eq!(tv3d(&group(&|_, _, _| 3.0), n, k, &mut acc), 0.0);
        // quadratic ramps have zero third differences
        assert_eq!(
            tv3d(&group(&|_, b, _| (b as f32).powi(2)), n, k, &mut acc),
            0.0
        );
        assert_eq!(
            tv3d(&group(&|a, _, _| (a as f32).powi(2)), n, k, &mut acc),
            0.0
        );
        // a cubic along cols costs |Δ³| = 6 at each of the n·(n−3)·k places, times ¼
        let c = tv3d(&group(&|_, b, _| (b as f32).powi(3)), n, k, &mut acc);
        assert!(
            (c - 0.25 * 6.0 * (n * (n - 3) * k) as f32).abs() < 1e-3,
            "{c}"
        );
        // a step along depth costs its size times the slice area
        let s = tv3d(
            &group(&|_, _, z| if z >= 1 { 1.0 } else { 0.0 }),
            n,
            k,
            &mut acc,
        );
        assert!((s - (n * n) as f32).abs() < 1e-4);
    }

    /// The three kernels into fresh buffers: (numerator, weight).
    fn generic(f: &Filtered<'_>, grid: Grid, m: &Matches, wts: &AggWeights<'_>) -> NumWgt {
        let mut bi = BlockIndex::default();
        bi.fill(m, grid.n, grid.h, grid.w);
        let mut b = AggBuffers::default();
        aggregate_generic(f, grid, m, &bi, wts, &mut b);
        (b.tiles.num, b.tiles.wgt)
    }

    fn fixed(f: &Filtered<'_>, grid: Grid, m: &Matches, wts: &AggWeights<'_>) -> NumWgt {
        let mut b = AggBuffers::default();
        aggregate_fixed::<8, 16>(f, (grid.h, grid.w), m, wts, &mut b, false);
        (b.tiles.num, b.tiles.wgt)
    }

    fn haar(f: &Filtered<'_>, grid: Grid, m: &Matches, wts: &AggWeights<'_>) -> NumWgt {
        let mut b = TileBuffers::default();
        aggregate_8x16_haar(f, (grid.h, grid.w), m, wts, &mut b, false);
        (b.num, b.wgt)
    }

    type NumWgt = (Vec<f32>, Vec<f32>);

    /// Matches of every tile of `grid`, match `i` (tile-major) at `at(i)`.
    fn matches(Grid { h, w, n, k }: Grid, at: impl Fn(usize) -> (u32, u32)) -> Matches {
        Matches {
            k,
            tiles: (h / n, w / n),
            positions: (0..(h / n) * (w / n) * k).map(at).collect(),
        }
    }

    /// A volume of `grid`'s shape, value `i` = `f(i)`.
    fn volume(Grid { h, w, k, .. }: Grid, f: impl Fn(usize) -> f32) -> Vec<f32> {
        (0..h * w * k).map(f).collect()
    }

    #[test]
    fn fixed_size_aggregation_equals_the_generic_one() {
        // blocks wrapping at the bottom and right edges, negative values (clip), both spins
        let (h, w, n, k) = (16, 24, 8, 16);
        let grid = Grid { h, w, n, k };
        let m = matches(grid, |i| (((i * 5) % h) as u32, ((i * 11 + 3) % w) as u32));
        let vol = |seed: usize| volume(grid, |i| ((i * 7 + seed) % 29) as f32 * 0.37 - 2.0);
        let (est, spun) = (vol(1), vol(5));
        let window: Vec<f32> = (0..n * n).map(|i| 0.2 + (i % 5) as f32 * 0.1).collect();
        let wts = AggWeights {
            window: &window,
            eps: 0.3,
        };
        for s in [None, Some(&spun[..])] {
            for clip in [false, true] {
                let f = Filtered {
                    est: &est,
                    spun: s,
                    clip,
                };
                let fast = fixed(&f, grid, &m, &wts);
                assert_eq!(
                    fast,
                    generic(&f, grid, &m, &wts),
                    "spun {} clip {clip}",
                    s.is_some()
                );
            }
        }
        // volumes that still carry the depth Haar step, synthesised as they are read
        let hs = std::f32::consts::FRAC_1_SQRT_2;
        let haar_step = |v: &[f32]| -> Vec<f32> {
            let mut out = v.to_vec();
            for (run, src) in out.chunks_exact_mut(k).zip(v.chunks_exact(k)) {
                for o in 0..k / 2 {
                    run[o] = hs * (src[2 * o] + src[2 * o + 1]);
                    run[k / 2 + o] = hs * (src[2 * o] - src[2 * o + 1]);
                }
            }
            out
        };
        // the reference: the runs synthesised back exactly as the transform's last step does
        let synth = |c: &[f32]| -> Vec<f32> {
            let mut out = c.to_vec();
            for (run, src) in out.chunks_exact_mut(k).zip(c.chunks_exact(k)) {
                for o in 0..k / 2 {
                    run[2 * o] = hs * (src[o] + src[k / 2 + o]);
                    run[2 * o + 1] = hs * (src[o] - src[k / 2 + o]);
                }
            }
            out
        };
        let (ce, cs) = (haar_step(&est), haar_step(&spun));
        let (se, ss) = (synth(&ce), synth(&cs));
        for s in [None, Some((&cs[..], &ss[..]))] {
            for clip in [false, true] {
                let carried = Filtered {
                    est: &ce,
                    spun: s.map(|p| p.0),
                    clip,
                };
                let plain = Filtered {
                    est: &se,
                    spun: s.map(|p| p.1),
                    clip,
                };
                let fused = haar(&carried, grid, &m, &wts);
                assert_eq!(
                    fused,
                    fixed(&plain, grid, &m, &wts),
                    "spun {} clip {clip}",
                    s.is_some()
                );
            }
        }
    }

    #[test]
    fn parallel_aggregation_gives_the_bits_of_one_thread_at_any_thread_count() {
        // blocks wrapping at every edge, a band split that does not fall on tile rows (3 and 5
        // threads), an earlier-frame block (row ≥ h) that is skipped
        let (h, w, n, k) = (40, 48, 8, 16);
        let grid = Grid { h, w, n, k };
        let m = matches(grid, |i| {
            if i % 37 == 5 {
                ((h + 3) as u32, 0)
            } else {
                (((i * 13 + 1) % h) as u32, ((i * 7 + 2) % w) as u32)
            }
        });
        let vol = |seed: usize| volume(grid, |i| ((i * 11 + seed) % 31) as f32 * 0.29 - 1.5);
        let (est, spun) = (vol(2), vol(9));
        let window: Vec<f32> = (0..n * n).map(|i| 0.3 + (i % 7) as f32 * 0.05).collect();
        let wts = AggWeights {
            window: &window,
            eps: 0.2,
        };
        let f = Filtered {
            est: &est,
            spun: Some(&spun),
            clip: true,
        };
        let run = |threads: usize, parallel: bool| -> (NumWgt, NumWgt) {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            pool.install(|| {
                let mut a = AggBuffers::default();
                aggregate_fixed::<8, 16>(&f, (h, w), &m, &wts, &mut a, parallel);
                let mut b = TileBuffers::default();
                aggregate_8x16_haar(&f, (h, w), &m, &wts, &mut b, parallel);
                ((a.tiles.num, a.tiles.wgt), (b.num, b.wgt))
            })
        };
        let one = run(1, false);
        assert!(one.0.0.iter().any(|&v| v != 0.0));
        for threads in [1, 2, 3, 5] {
            assert_eq!(run(threads, true), one, "{threads} threads");
        }
    }
}
