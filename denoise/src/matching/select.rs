//! The selection of block matching: the K − 1 nearest candidates of a reference tile by
//! (distance, position), ties broken by position (row-major index), from the distances of
//! either path. A bound on the K − 1-th distance (8 lanes of 4 smallest values, or 16 lanes
//! with AVX-512) shortlists the candidates, whose keys are then sorted: the same selection as a
//! full sort.

#[cfg(target_arch = "x86_64")]
use super::x86;

/// The candidates of one reference tile: their distances (window row-major, `mx` per row; the
/// centre, the reference itself, at index `centre`) and the position keys of their window rows
/// (`rowpos[i]`, the row shifted by the key's column bits) and cols (`colpos[j]`).
#[derive(Clone, Copy)]
pub(super) struct Candidates<'a> {
    pub(super) dist: &'a [f32],
    pub(super) mx: usize,
    pub(super) centre: usize,
    pub(super) rowpos: &'a [u32],
    pub(super) colpos: &'a [u32],
}

/// The `keep` nearest candidates by (distance, position), ascending, as keys in `keys`.
///
/// `dist[centre]` must be +∞ (the centre is never selected). Two passes:
/// 1. a bound `T` on the `keep`-th smallest distance: each of 8 lanes (candidate index mod 8)
///    keeps its 4 smallest values by a branch-free min/max insertion (vectorised), and `T` is the
///    `keep`-th smallest of those 32 distinct candidates. At least `keep` candidates are ≤ `T`,
///    so the `keep` nearest all are; `T` is exact unless one lane holds more than 4 of them.
/// 2. every candidate with a distance ≤ `T` (tested 8 at a time; on CPUs with AVX-512, 16 at a
///    time and compressed into `short` without a branch per hit) is keyed by (distance,
///    position); the keys are sorted and the first `keep` kept.
///
/// The result is exactly that of sorting all candidates by (distance, position).
pub(super) fn select_nearest(
    c: &Candidates<'_>,
    keep: usize,
    keys: &mut Vec<u64>,
    short: &mut Shortlist,
) {
    let Candidates {
        dist,
        mx,
        centre,
        rowpos,
        colpos,
    } = *c;
    keys.clear();
    if keep == 0 {
        return;
    }
    let bound = if keep <= LANES * DEPTH {
        #[cfg(target_arch = "x86_64")]
        if short.avx512 {
            // SAFETY: `short.avx512` is set only when the CPU supports AVX-512F.
            unsafe { x86::lane_bound_avx512(dist, keep) }
        } else {
            lane_bound(dist, keep)
        }
        #[cfg(not(target_arch = "x86_64"))]
        lane_bound(dist, keep)
    } else {
        f32::INFINITY
    };
    // pass 2 with 512-bit compares and compressed stores (no branch per hit); a finite bound
    // leaves the centre (+∞) out by itself
    #[cfg(target_arch = "x86_64")]
    if short.avx512 && bound != f32::INFINITY {
        let need = dist.len() + 16;
        if short.d.len() < need {
            short.d.resize(need, 0.0);
            short.pos.resize(need, 0);
        }
        // SAFETY: `short.avx512` is set only when the CPU supports AVX-512F (see
        // `Shortlist::new`), the only requirement of the `target_feature` function.
        let n = unsafe { x86::shortlist_avx512(dist, mx, rowpos, colpos, bound, short) };
        keys.extend(
            short.d[..n]
                .iter()
                .zip(&short.pos[..n])
                .map(|(&d, &pos)| key(d, pos)),
        );
        finish_selection(keys, keep);
        return;
    }
    // pass 2, row by row (positions without divisions)
    for (i, (drow, &rp)) in dist.chunks_exact(mx).zip(rowpos).enumerate() {
        let mut push = |j: usize, d: f32| {
            if d <= bound && i * mx + j != centre {
                keys.push(key(d, rp + colpos[j]));
            }
        };
        let mut chunks = drow.chunks_exact(LANES);
        for (c, chunk) in chunks.by_ref().enumerate() {
            // one vector compare and test for the (usual) chunk without a hit
            if chunk.iter().fold(false, |any, &d| any | (d <= bound)) {
                for (l, &d) in chunk.iter().enumerate() {
                    push(c * LANES + l, d);
                }
            }
        }
        let tail = drow.len() - chunks.remainder().len();
        for (l, &d) in chunks.remainder().iter().enumerate() {
            push(tail + l, d);
        }
    }
    finish_selection(keys, keep);
}

/// The `keep` smallest of `keys`, ascending.
fn finish_selection(keys: &mut Vec<u64>, keep: usize) {
    if keys.len() <= 32 {
        // the usual few (a tight bound): one small sort (the keys are distinct positions, so
        // this is the same selection)
        keys.sort_unstable();
        keys.truncate(keep);
        return;
    }
    if keys.len() > keep {
        keys.select_nth_unstable(keep - 1);
        keys.truncate(keep);
    }
    keys.sort_unstable();
}

/// Scratch of [`select_nearest`]'s vector pass: distances and positions of the candidates
/// within the bound, and whether the matcher planned the AVX-512F pass (only on CPUs that have
/// the feature).
#[derive(Default)]
pub(super) struct Shortlist {
    pub(super) avx512: bool,
    pub(super) d: Vec<f32>,
    pub(super) pos: Vec<u32>,
}

/// Lanes of the bound pass of [`select_nearest`].
pub(super) const LANES: usize = 8;
/// Smallest values kept per lane.
pub(super) const DEPTH: usize = 4;

/// The `keep`-th smallest (`keep` ≤ `LANES·DEPTH`) of the per-lane smallest values of `dist`
/// (+∞ when fewer values are finite). NaN never enters.
pub(super) fn lane_bound(dist: &[f32], keep: usize) -> f32 {
    let mut top = [[f32::INFINITY; LANES]; DEPTH];
    let mut offer = |c: &[f32; LANES]| {
        let mut x = *c;
        // insertion into each lane's ascending list: the smaller stays, the larger moves on
        // (a NaN compares false and moves on, out of the list)
        for level in top.iter_mut() {
            for (a, v) in level.iter_mut().zip(x.iter_mut()) {
                let (lo, hi) = if *v < *a { (*v, *a) } else { (*a, *v) };
                *a = lo;
                *v = hi;
            }
        }
    };
    let mut chunks = dist.chunks_exact(LANES);
    for c in chunks.by_ref() {
        offer(c.try_into().expect("LANES values"));
    }
    if !chunks.remainder().is_empty() {
        let mut c = [f32::INFINITY; LANES];
        c[..chunks.remainder().len()].copy_from_slice(chunks.remainder());
        offer(&c);
    }
    let mut all = [0f32; LANES * DEPTH];
    for (dst, level) in all.chunks_exact_mut(LANES).zip(&top) {
        dst.copy_from_slice(level);
    }
    let (_, kth, _) = all.select_nth_unstable_by(keep - 1, f32::total_cmp);
    *kth
}

/// Sort key of (distance, position): the f32 total order mapped to u32, then the position.
#[inline]
pub(super) fn key(d: f32, pos: u32) -> u64 {
    let b = d.to_bits();
    let ord = if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    };
    ((ord as u64) << 32) | pos as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The keys of the `keep` smallest (distance, position) pairs by a full sort.
    fn brute(
        dist: &[f32],
        mx: usize,
        centre: usize,
        keep: usize,
        rp: &[u32],
        cp: &[u32],
    ) -> Vec<u64> {
        let mut all: Vec<u64> = (0..dist.len())
            .filter(|&i| i != centre && !dist[i].is_nan())
            .map(|i| key(dist[i], rp[i / mx] + cp[i % mx]))
            .collect();
        all.sort_unstable();
        all.truncate(keep);
        all
    }

    #[test]
    fn selection_equals_a_full_sort_with_ties() {
        let mut state = 12345u64;
        let mut rnd = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as u32
        };
        let mut keys = Vec::new();
        for case in 0..400 {
            let (my, mx) = [(32, 32), (5, 7), (1, 3), (32, 13)][case % 4];
            let len = my * mx;
            let centre = (my / 2) * mx + mx / 2;
            // few distinct values (many ties), ±0, some +∞, shifted positions (wrapped window)
            let levels = 1 + rnd() % 12;
            let mut dist: Vec<f32> = (0..len)
                .map(|_| match rnd() % 20 {
                    0 => f32::INFINITY,
                    1 => -0.0,
                    _ => (rnd() % levels) as f32 - 1.0,
                })
                .collect();
            dist[centre] = f32::INFINITY;
            let rp: Vec<u32> = (0..my as u32)
                .map(|i| ((i + 7) % my as u32) * 100)
                .collect();
            let cp: Vec<u32> = (0..mx as u32).map(|j| (j + 3) % mx as u32).collect();
            for keep in [0, 1, 15.min(len - 1), len - 1] {
                // the portable pass and (where the CPU has it) the AVX-512 one
                for avx512 in [false, crate::matching::has_avx512()] {
                    let mut short = Shortlist {
                        avx512,
                        ..Shortlist::default()
                    };
                    let c = Candidates {
                        dist: &dist,
                        mx,
                        centre,
                        rowpos: &rp,
                        colpos: &cp,
                    };
                    select_nearest(&c, keep, &mut keys, &mut short);
                    assert_eq!(
                        keys,
                        brute(&dist, mx, centre, keep, &rp, &cp),
                        "case {case} keep {keep} avx512 {avx512}"
                    );
                }
            }
        }
    }
}
