//! Block matching on a periodic frame.
//!
//! Distances are `‖r‖² + ‖c‖² − 2⟨r, c⟩` with a norm map of all N×N blocks (periodic wrap) and
//! the inner products over the search window computed either directly (sliding inner products,
//! vectorised over the window's columns) or by one FFT cross-correlation per reference block.
//!
//! Both paths return *identical* matches: the FFT path (in f64) only shortlists the candidates
//! whose distance is within a safe tolerance of the K-th smallest, then recomputes their
//! distances with exactly the arithmetic of the direct path and selects among them. Ties are
//! broken by candidate position (row-major index), so integer-valued frames with many equal
//! blocks (dark background) match deterministically.
//!
//! [`MatchingMethod::Auto`] picks the path from a cost model measured on this code: the direct
//! path costs N²·M² multiply-adds per tile (vectorised), the FFT path three 2D FFTs of size
//! (M+N−1)²; direct wins for the paper's 8×8 blocks and 32×32 window.
//!
//! On CPUs with AVX-512F (detected at run time) three steps of the direct path have their own
//! kernels, each checked against the portable code by a test: the 8×8 inner products (blocks of
//! 8 window rows × 32 columns, read frame row by frame row so that every shifted row segment is
//! loaded once for all the window rows it feeds; the same fused multiply-adds in the same order
//! per output), the selection bound (16 lanes merged into the portable 8-lane lists, its k-th
//! value by a bitonic network) and the shortlist of the candidates within the bound (vector
//! compares and compressed stores, no branch per hit). Matches are bit for bit the same on
//! every CPU.

use std::sync::Arc;

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use crate::config::MatchingMethod;

/// Matches of one frame: for each reference tile (row-major over the tile grid) `k` block
/// positions `(row, col)` of top-left corners, the reference first.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Matches {
    /// Blocks per group.
    pub k: usize,
    /// Tile grid rows × cols.
    pub tiles: (usize, usize),
    /// `tiles.0 * tiles.1 * k` positions.
    pub positions: Vec<(u32, u32)>,
}

impl Matches {
    /// The `k` positions matched to tile `t`.
    pub fn group(&self, t: usize) -> &[(u32, u32)] {
        &self.positions[t * self.k..(t + 1) * self.k]
    }
}

/// A block matcher planned for one frame size.
#[derive(Clone)]
pub struct Matcher {
    rows: usize,
    cols: usize,
    block: usize,
    k: usize,
    /// Effective window (rows, cols), clamped to the frame.
    win: (usize, usize),
    method: MatchingMethod,
    fft: Option<FftPlan>,
}

impl std::fmt::Debug for Matcher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Matcher")
            .field("rows", &self.rows)
            .field("cols", &self.cols)
            .field("block", &self.block)
            .field("k", &self.k)
            .field("win", &self.win)
            .field("method", &self.method)
            .finish()
    }
}

#[derive(Clone)]
struct FftPlan {
    py: usize,
    px: usize,
    fwd_r: Arc<dyn Fft<f64>>,
    inv_r: Arc<dyn Fft<f64>>,
    fwd_c: Arc<dyn Fft<f64>>,
    inv_c: Arc<dyn Fft<f64>>,
}

/// Estimated cost (arbitrary units, measured ratio) of the direct and FFT paths for one tile.
pub fn path_costs(block: usize, win: (usize, usize)) -> (f64, f64) {
    let direct = (block * block * win.0 * win.1) as f64;
    let py = (win.0 + block - 1) as f64;
    let px = (win.1 + block - 1) as f64;
    // three complex f64 2D FFTs ≈ 3 · 5 · P² log2(P²) flops, each ≈ 8× a vectorised f32 madd
    let fft = 3.0 * 5.0 * py * px * (py * px).log2() * 8.0 / 5.0;
    (direct, fft)
}

impl Matcher {
    /// Plan matching of `block`×`block` blocks on a `rows`×`cols` periodic frame, keeping `k`
    /// per group within a `window`×`window` search window.
    pub fn new(
        rows: usize,
        cols: usize,
        block: usize,
        k: usize,
        window: usize,
        method: MatchingMethod,
    ) -> Self {
        let win = (window.min(rows).max(1), window.min(cols).max(1));
        let method = match method {
            MatchingMethod::Auto => {
                let (d, f) = path_costs(block, win);
                if f < d {
                    MatchingMethod::Fft
                } else {
                    MatchingMethod::Direct
                }
            }
            m => m,
        };
        let fft = (method == MatchingMethod::Fft).then(|| {
            let py = win.0 + block - 1;
            let px = win.1 + block - 1;
            let mut p = FftPlanner::<f64>::new();
            FftPlan {
                py,
                px,
                fwd_r: p.plan_fft_forward(px),
                inv_r: p.plan_fft_inverse(px),
                fwd_c: p.plan_fft_forward(py),
                inv_c: p.plan_fft_inverse(py),
            }
        });
        Matcher {
            rows,
            cols,
            block,
            k,
            win,
            method,
            fft,
        }
    }

    /// The path actually used ([`MatchingMethod::Direct`] or [`MatchingMethod::Fft`]).
    pub fn method(&self) -> MatchingMethod {
        self.method
    }

    /// Squared norms of all N×N blocks (top-left at every pixel, periodic), row-major.
    pub fn norm_map(&self, frame: &[f32]) -> Vec<f32> {
        let mut out = Vec::new();
        self.norm_map_into(frame, &mut MatchScratch::default(), &mut out);
        out
    }

    /// [`Matcher::norm_map`] into `out` (resized to the frame's length), with the row sums in
    /// `scratch`: no allocation once the buffers have grown to the frame size.
    pub(crate) fn norm_map_into(
        &self,
        frame: &[f32],
        scratch: &mut MatchScratch,
        out: &mut Vec<f32>,
    ) {
        let (h, w, n) = (self.rows, self.cols, self.block);
        let (hs, sq) = (&mut scratch.norm_rows, &mut scratch.norm_sq);
        hs.clear();
        hs.resize(h * w, 0.0);
        // (`sq` is overwritten by every cyclic copy)
        sq.resize(w + n, 0.0);
        for y in 0..h {
            cyclic_copy(&frame[y * w..(y + 1) * w], 0, sq);
            for v in sq.iter_mut() {
                *v *= *v;
            }
            let o = &mut hs[y * w..(y + 1) * w];
            for b in 0..n {
                for (oi, si) in o.iter_mut().zip(&sq[b..b + w]) {
                    *oi += si;
                }
            }
        }
        out.clear();
        out.resize(h * w, 0.0);
        for y in 0..h {
            let o = &mut out[y * w..(y + 1) * w];
            for a in 0..n {
                let r = (y + a) % h;
                for (oi, si) in o.iter_mut().zip(&hs[r * w..(r + 1) * w]) {
                    *oi += si;
                }
            }
        }
    }

    /// Periodic extension of the frame so that every tile's window is a plain sub-array:
    /// `ext[u][v] = frame[(u − My/2) mod H][(v − Mx/2) mod W]`, written into `ext` (every value
    /// overwritten); returns the row length `ew`.
    fn extend_into(&self, frame: &[f32], ext: &mut Vec<f32>) -> usize {
        let (h, w) = (self.rows, self.cols);
        let eh = h + self.win.0 + self.block;
        let ew = w + self.win.1 + self.block;
        let (oy, ox) = (self.win.0 / 2, self.win.1 / 2);
        ext.resize(eh * ew, 0.0);
        let x0 = (w - ox % w) % w;
        for u in 0..eh {
            let sy = (u + h * 4 - oy % h) % h;
            cyclic_copy(
                &frame[sy * w..(sy + 1) * w],
                x0,
                &mut ext[u * ew..(u + 1) * ew],
            );
        }
        ew
    }

    /// Match every non-overlapping tile of `frame` (row-major `rows × cols`, periodic).
    pub fn match_frame(&self, frame: &[f32]) -> Matches {
        self.match_frame_with_norms(frame, &self.norm_map(frame))
    }

    /// [`Matcher::match_frame`] with the frame's [`Matcher::norm_map`] given (e.g. a norm map
    /// rolled with the frame: the norms of a circularly shifted frame are those of the frame,
    /// shifted, bit for bit). `norms` must have the frame's length.
    pub fn match_frame_with_norms(&self, frame: &[f32], norms: &[f32]) -> Matches {
        let (mut ext, mut norms_ext) = (Vec::new(), Vec::new());
        let ew = self.extend_into(frame, &mut ext);
        // the norm map extended like the frame: window norms of a tile are plain sub-rows
        self.extend_into(norms, &mut norms_ext);
        let ctx = self.row_context(frame, norms, &ext, ew, &norms_ext);
        let (ty, tx) = (self.rows / self.block, self.cols / self.block);
        // tile rows are independent: matched in parallel (on the current rayon pool), each with
        // its own buffers, and concatenated in order (identical for any number of threads)
        // the buffers of one tile row, allocated once per rayon job (not per row: fewer
        // allocations, and no heap growth and trimming per frame)
        let init = || {
            let mut s = RowScratch::default();
            self.prepare_row_scratch(&mut s);
            s
        };
        let rows: Vec<Vec<(u32, u32)>> = {
            use rayon::prelude::*;
            (0..ty)
                .into_par_iter()
                .map_init(init, |scratch, tyi| {
                    let mut positions = Vec::with_capacity(tx * self.k);
                    self.match_row(&ctx, scratch, tyi, &mut positions);
                    positions
                })
                .collect()
        };
        Matches {
            k: self.k,
            tiles: (ty, tx),
            positions: rows.concat(),
        }
    }

    /// [`Matcher::match_frame_with_norms`] on the calling thread (tile rows in order, no rayon)
    /// into `out`, with every buffer in `scratch`: the same matches, and no allocation once
    /// `scratch` and `out` have grown to this frame size (FFT path included).
    pub(crate) fn match_frame_into(
        &self,
        frame: &[f32],
        norms: &[f32],
        scratch: &mut MatchScratch,
        out: &mut Matches,
    ) {
        let ew = self.extend_into(frame, &mut scratch.ext);
        self.extend_into(norms, &mut scratch.norms_ext);
        let ctx = self.row_context(frame, norms, &scratch.ext, ew, &scratch.norms_ext);
        let (ty, tx) = (self.rows / self.block, self.cols / self.block);
        // as fresh as the parallel path's per-job buffers
        self.prepare_row_scratch(&mut scratch.row);
        out.k = self.k;
        out.tiles = (ty, tx);
        out.positions.clear();
        for tyi in 0..ty {
            self.match_row(&ctx, &mut scratch.row, tyi, &mut out.positions);
        }
    }

    /// The per-frame constants of [`Matcher::match_row`].
    fn row_context<'a>(
        &self,
        frame: &'a [f32],
        norms: &'a [f32],
        ext: &'a [f32],
        ew: usize,
        norms_ext: &'a [f32],
    ) -> RowContext<'a> {
        let (w, k) = (self.cols, self.k);
        let (my, mx) = self.win;
        // bits of a column index (the frame holds fewer than 2^31 pixels, as the u32 keys assume)
        let col_bits = usize::BITS - (w.max(2) - 1).leading_zeros();
        RowContext {
            frame,
            norms,
            ext,
            ew,
            norms_ext,
            col_bits,
            col_mask: (1u32 << col_bits) - 1,
            keep: (k - 1).min(my * mx - 1),
            centre: (my / 2) * mx + mx / 2,
        }
    }

    /// Size the buffers of one tile row for this matcher; the distance buffers are zeroed, as
    /// freshly allocated ones are.
    fn prepare_row_scratch(&self, s: &mut RowScratch) {
        let (my, mx) = self.win;
        let n = self.block;
        s.ip.clear();
        s.ip.resize(my * mx, 0.0);
        s.dist.clear();
        s.dist.resize(my * mx, 0.0);
        s.reference.clear();
        s.reference.resize(n * n, 0.0);
        s.keys.reserve(my * mx);
        s.rowpos.reserve(my);
        s.colpos.reserve(mx);
        s.ds.reserve(my * mx);
        s.sorted.reserve(my * mx);
    }

    /// Match the tiles of tile row `tyi`, appending their `k` positions each to `out`.
    fn match_row(
        &self,
        ctx: &RowContext<'_>,
        scratch: &mut RowScratch,
        tyi: usize,
        out: &mut Vec<(u32, u32)>,
    ) {
        let (h, w, n, k) = (self.rows, self.cols, self.block, self.k);
        let tx = w / n;
        let (my, mx) = self.win;
        let RowContext {
            frame,
            norms,
            ext,
            ew,
            norms_ext,
            col_bits,
            col_mask,
            keep,
            centre,
        } = *ctx;
        let RowScratch {
            ip,
            dist,
            reference,
            fft_buf,
            keys,
            short,
            rowpos,
            colpos,
            ds,
            sorted,
        } = scratch;
        for txi in 0..tx {
            let (py, px) = (tyi * n, txi * n);
            for a in 0..n {
                reference[a * n..(a + 1) * n]
                    .copy_from_slice(&frame[(py + a) * w + px..(py + a) * w + px + n]);
            }
            let nr = norms[py * w + px];
            // candidate (i, j) of the window has its top-left at ext (py + i, px + j), which is
            // frame pixel ((py + i − My/2) mod H, (px + j − Mx/2) mod W)
            // positions are keyed as (row << col_bits) | col: the same order as the
            // row-major index (col < 2^col_bits), decoded without a division
            let wrap = |i: usize, len: usize| if i >= len { i - len } else { i };
            rowpos.clear();
            let mut y = (py + h * 4 - my / 2) % h;
            for _ in 0..my {
                rowpos.push((y as u32) << col_bits);
                y = wrap(y + 1, h);
            }
            colpos.clear();
            let mut x = (px + w * 4 - mx / 2) % w;
            for _ in 0..mx {
                colpos.push(x as u32);
                x = wrap(x + 1, w);
            }
            match &self.fft {
                None => {
                    direct_inner_products(reference, n, ext, ew, py, px, my, mx, ip);
                    for i in 0..my {
                        let nrow = &norms_ext[(py + i) * ew + px..][..mx];
                        let drow = &mut dist[i * mx..(i + 1) * mx];
                        for ((d, nc), p) in drow.iter_mut().zip(nrow).zip(&ip[i * mx..]) {
                            *d = nr + nc - 2.0 * p;
                        }
                    }
                }
                Some(plan) => {
                    let approx = fft_buf.correlate(plan, reference, n, ext, ew, py, px, my, mx);
                    // approximate (f64) distances; then an exact recomputation, with the
                    // arithmetic of the direct path, of every candidate within a safe margin
                    // of the K-th smallest (the FFT error is far below the margin; f32
                    // direct distances differ from the true ones by < 1e-5·(‖r‖² + ‖c‖²))
                    let mut nmax = 0f32;
                    ds.clear();
                    for i in 0..my {
                        let nrow = &norms_ext[(py + i) * ew + px..][..mx];
                        for (j, &nc) in nrow.iter().enumerate() {
                            nmax = nmax.max(nc);
                            ds.push(nr as f64 + nc as f64 - 2.0 * approx[i * mx + j]);
                        }
                    }
                    ds[centre] = f64::INFINITY;
                    sorted.clear();
                    sorted.extend_from_slice(ds);
                    let limit = if keep > 0 {
                        sorted.select_nth_unstable_by(keep - 1, |a, b| a.total_cmp(b));
                        sorted[keep - 1] + 1e-4 * (nr as f64 + nmax as f64) + 1e-30
                    } else {
                        f64::NEG_INFINITY
                    };
                    for (idx, d) in dist.iter_mut().enumerate() {
                        *d = if ds[idx] <= limit {
                            let (i, j) = (idx / mx, idx % mx);
                            let dot = direct_dot(reference, n, ext, ew, py + i, px + j);
                            nr + norms_ext[(py + i) * ew + px + j] - 2.0 * dot
                        } else {
                            f32::INFINITY
                        };
                    }
                }
            }
            dist[centre] = f32::INFINITY;
            select_nearest(dist, mx, centre, keep, rowpos, colpos, keys, short);
            out.push((py as u32, px as u32));
            for &kk in keys.iter() {
                let pos = kk as u32;
                out.push((pos >> col_bits, pos & col_mask));
            }
            // fewer candidates than K − 1 (tiny frames): pad with the reference
            for _ in keys.len()..k - 1 {
                out.push((py as u32, px as u32));
            }
        }
    }
}

/// Per-frame constants of [`Matcher::match_row`]: the frame, its norms, both extended, and the
/// position keys' layout.
#[derive(Clone, Copy)]
struct RowContext<'a> {
    frame: &'a [f32],
    norms: &'a [f32],
    ext: &'a [f32],
    ew: usize,
    norms_ext: &'a [f32],
    col_bits: u32,
    col_mask: u32,
    keep: usize,
    centre: usize,
}

/// Every buffer of one frame's block matching on the calling thread
/// ([`Matcher::match_frame_into`], [`Matcher::norm_map_into`]), reused from frame to frame.
#[derive(Default)]
pub(crate) struct MatchScratch {
    ext: Vec<f32>,
    norms_ext: Vec<f32>,
    norm_rows: Vec<f32>,
    norm_sq: Vec<f32>,
    row: RowScratch,
}

impl std::fmt::Debug for MatchScratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MatchScratch")
            .field("ext", &self.ext.len())
            .finish_non_exhaustive()
    }
}

/// Per-tile-row buffers of [`Matcher::match_frame_with_norms`].
#[derive(Default)]
struct RowScratch {
    ip: Vec<f32>,
    dist: Vec<f32>,
    reference: Vec<f32>,
    fft_buf: FftBuffers,
    keys: Vec<u64>,
    short: Shortlist,
    rowpos: Vec<u32>,
    colpos: Vec<u32>,
    /// Approximate distances of the FFT path, and their copy for the selection.
    ds: Vec<f64>,
    sorted: Vec<f64>,
}

/// `dst[i] = src[(start + i) mod src.len()]`, by segment copies.
fn cyclic_copy(src: &[f32], start: usize, dst: &mut [f32]) {
    let (mut pos, mut from) = (0, start);
    while pos < dst.len() {
        let len = (src.len() - from).min(dst.len() - pos);
        dst[pos..pos + len].copy_from_slice(&src[from..from + len]);
        pos += len;
        from = 0;
    }
}

/// `ip[i][j] = Σ_a Σ_b r[a][b] · ext[py+i+a][px+j+b]`, accumulated from 0 in the order a, b
/// (register-blocked over 32 and 8 columns; the per-element order is that of [`direct_dot`]).
#[allow(clippy::too_many_arguments)]
fn direct_inner_products(
    r: &[f32],
    n: usize,
    ext: &[f32],
    ew: usize,
    py: usize,
    px: usize,
    my: usize,
    mx: usize,
    ip: &mut [f32],
) {
    // the default block size gets constant loop bounds (fully unrolled tap loop)
    if n == 8 {
        #[cfg(target_arch = "x86_64")]
        if has_avx512() {
            // SAFETY: the CPU supports AVX-512F (checked just above), the only requirement of
            // the `target_feature` function; it is otherwise safe code (bounds-checked slices).
            unsafe { inner_products_8_avx512(r, ext, ew, py, px, my, mx, ip) };
            return;
        }
        inner_products_impl::<8, false>(r, 8, ext, ew, py, px, my, mx, ip)
    } else {
        inner_products_impl::<0, false>(r, n, ext, ew, py, px, my, mx, ip)
    }
}

/// [`direct_inner_products`] for 8×8 blocks with AVX-512: blocks of 8 window rows × 32 columns
/// by [`dot_rows8x32_avx512`], the remaining rows by [`inner_products_impl`] compiled with
/// 512-bit FMAs (four window rows at a time). The same fused multiply-adds in the same order,
/// so the same results.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
fn inner_products_8_avx512(
    r: &[f32],
    ext: &[f32],
    ew: usize,
    py: usize,
    px: usize,
    my: usize,
    mx: usize,
    ip: &mut [f32],
) {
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
    inner_products_impl::<8, true>(r, 8, ext, ew, py + i, px, my - i, mx, &mut ip[i * mx..])
}

/// Inner products of an 8×8 reference `r` with the candidates of 8 window rows × 32 columns
/// (top-left candidate at `ext` row `y`, column `x`), into `out[i·mx + j]`.
///
/// The 15 frame rows involved are read in order, each shifted row segment loaded once and used
/// by every window row it belongs to (row `i` with tap row `a = rr − i`), instead of once per
/// (window row, tap row): a quarter of the loads, most of which straddle a cache line. For each
/// output the fused multiply-adds still run over `a`, then `b`, ascending, from 0: the results
/// are bit for bit those of [`direct_dot`].
#[cfg(target_arch = "x86_64")]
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
#[cfg(target_arch = "x86_64")]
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

/// [`direct_inner_products`] with the block size `N` fixed at compile time (`N` = 0: `n` given
/// at run time); `QUAD`: blocks of four window rows first (for 512-bit vectors).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn inner_products_impl<const N: usize, const QUAD: bool>(
    r: &[f32],
    n: usize,
    ext: &[f32],
    ew: usize,
    py: usize,
    px: usize,
    my: usize,
    mx: usize,
    ip: &mut [f32],
) {
    let n = if N > 0 { N } else { n };
    let mut i = 0;
    // whole window rows of 32-column blocks, four rows at a time
    if QUAD && mx.is_multiple_of(32) {
        while i + 4 <= my {
            for j0 in (0..mx).step_by(32) {
                let (o0, rest) = ip[i * mx..].split_at_mut(mx);
                let (o1, rest) = rest.split_at_mut(mx);
                let (o2, o3) = rest.split_at_mut(mx);
                let outs = [&mut o0[j0..], &mut o1[j0..], &mut o2[j0..], &mut o3[j0..]];
                dot_block4::<32>(r, n, ext, ew, py + i, px + j0, outs);
            }
            i += 4;
        }
    }
    // two rows at a time: 8 independent FMA chains hide the FMA latency
    while i + 2 <= my {
        let mut j0 = 0;
        while j0 + 32 <= mx {
            let (o0, o1) = ip[i * mx..].split_at_mut(mx);
            dot_block2::<32>(r, n, ext, ew, py + i, px + j0, &mut o0[j0..], &mut o1[j0..]);
            j0 += 32;
        }
        for ii in i..i + 2 {
            let mut j = j0;
            while j + 8 <= mx {
                dot_block::<8>(r, n, ext, ew, py + ii, px + j, &mut ip[ii * mx + j..]);
                j += 8;
            }
            for jj in j..mx {
                ip[ii * mx + jj] = direct_dot(r, n, ext, ew, py + ii, px + jj);
            }
        }
        i += 2;
    }
    for ii in i..my {
        let mut j = 0;
        while j + 8 <= mx {
            dot_block::<8>(r, n, ext, ew, py + ii, px + j, &mut ip[ii * mx + j..]);
            j += 8;
        }
        for jj in j..mx {
            ip[ii * mx + jj] = direct_dot(r, n, ext, ew, py + ii, px + jj);
        }
    }
}

/// [`dot_block`] for two consecutive window rows at once (same per-element arithmetic).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn dot_block2<const L: usize>(
    r: &[f32],
    n: usize,
    ext: &[f32],
    ew: usize,
    y: usize,
    x: usize,
    out0: &mut [f32],
    out1: &mut [f32],
) {
    let mut acc0 = [0f32; L];
    let mut acc1 = [0f32; L];
    for a in 0..n {
        // slices of exactly the length read: the per-tap bounds checks fold away
        let ra = &r[a * n..(a + 1) * n];
        let row0 = &ext[(y + a) * ew + x..][..L + n - 1];
        let row1 = &ext[(y + 1 + a) * ew + x..][..L + n - 1];
        for (b, &c) in ra.iter().enumerate() {
            let e0: &[f32; L] = row0[b..b + L].try_into().expect("L values");
            let e1: &[f32; L] = row1[b..b + L].try_into().expect("L values");
            for l in 0..L {
                acc0[l] = c.mul_add(e0[l], acc0[l]);
                acc1[l] = c.mul_add(e1[l], acc1[l]);
            }
        }
    }
    out0[..L].copy_from_slice(&acc0);
    out1[..L].copy_from_slice(&acc1);
}

/// [`dot_block`] for four consecutive window rows at once (same per-element arithmetic).
#[inline(always)]
fn dot_block4<const L: usize>(
    r: &[f32],
    n: usize,
    ext: &[f32],
    ew: usize,
    y: usize,
    x: usize,
    out: [&mut [f32]; 4],
) {
    let (mut acc0, mut acc1, mut acc2, mut acc3) = ([0f32; L], [0f32; L], [0f32; L], [0f32; L]);
    for a in 0..n {
        let ra = &r[a * n..(a + 1) * n];
        let row0 = &ext[(y + a) * ew + x..][..L + n - 1];
        let row1 = &ext[(y + 1 + a) * ew + x..][..L + n - 1];
        let row2 = &ext[(y + 2 + a) * ew + x..][..L + n - 1];
        let row3 = &ext[(y + 3 + a) * ew + x..][..L + n - 1];
        for (b, &c) in ra.iter().enumerate() {
            let e0: &[f32; L] = row0[b..b + L].try_into().expect("L values");
            let e1: &[f32; L] = row1[b..b + L].try_into().expect("L values");
            let e2: &[f32; L] = row2[b..b + L].try_into().expect("L values");
            let e3: &[f32; L] = row3[b..b + L].try_into().expect("L values");
            for l in 0..L {
                acc0[l] = c.mul_add(e0[l], acc0[l]);
                acc1[l] = c.mul_add(e1[l], acc1[l]);
                acc2[l] = c.mul_add(e2[l], acc2[l]);
                acc3[l] = c.mul_add(e3[l], acc3[l]);
            }
        }
    }
    let [o0, o1, o2, o3] = out;
    o0[..L].copy_from_slice(&acc0);
    o1[..L].copy_from_slice(&acc1);
    o2[..L].copy_from_slice(&acc2);
    o3[..L].copy_from_slice(&acc3);
}

/// `L` consecutive inner products held in registers (independent accumulation chains).
#[inline(always)]
fn dot_block<const L: usize>(
    r: &[f32],
    n: usize,
    ext: &[f32],
    ew: usize,
    y: usize,
    x: usize,
    out: &mut [f32],
) {
    let mut acc = [0f32; L];
    for a in 0..n {
        let ra = &r[a * n..(a + 1) * n];
        let row = &ext[(y + a) * ew + x..][..L + n - 1];
        for (b, &c) in ra.iter().enumerate() {
            let e: &[f32; L] = row[b..b + L].try_into().expect("L values");
            for l in 0..L {
                acc[l] = c.mul_add(e[l], acc[l]);
            }
        }
    }
    out[..L].copy_from_slice(&acc);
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
#[allow(clippy::too_many_arguments)]
fn select_nearest(
    dist: &[f32],
    mx: usize,
    centre: usize,
    keep: usize,
    rowpos: &[u32],
    colpos: &[u32],
    keys: &mut Vec<u64>,
    short: &mut Shortlist,
) {
    keys.clear();
    if keep == 0 {
        return;
    }
    let bound = if keep <= LANES * DEPTH {
        #[cfg(target_arch = "x86_64")]
        if short.avx512 {
            // SAFETY: `short.avx512` is set only when the CPU supports AVX-512F.
            unsafe { lane_bound_avx512(dist, keep) }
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
        let n = unsafe { shortlist_avx512(dist, mx, rowpos, colpos, bound, short) };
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
/// within the bound, and whether the CPU has AVX-512F for it.
struct Shortlist {
    avx512: bool,
    d: Vec<f32>,
    pos: Vec<u32>,
}

impl Default for Shortlist {
    fn default() -> Self {
        Self::new()
    }
}

impl Shortlist {
    fn new() -> Self {
        Self {
            avx512: has_avx512(),
            d: Vec::new(),
            pos: Vec::new(),
        }
    }
}

/// Whether this CPU runs the AVX-512F kernels of this module (detected once, then cached by
/// the standard library).
fn has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx512f");
    #[cfg(not(target_arch = "x86_64"))]
    return false;
}

/// Pass 2 of [`select_nearest`] with AVX-512: every candidate with a distance ≤ `bound`, in
/// row-major order, compressed into `short.d` (distance) and `short.pos` (position key
/// `rowpos[i] + colpos[j]`); returns their number. `short.d` and `short.pos` must hold
/// `dist.len() + 16` values (each compressed store writes 16).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn shortlist_avx512(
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

/// Lanes of the bound pass of [`select_nearest`].
const LANES: usize = 8;
/// Smallest values kept per lane.
const DEPTH: usize = 4;

/// The `keep`-th smallest (`keep` ≤ `LANES·DEPTH`) of the per-lane smallest values of `dist`
/// (+∞ when fewer values are finite). NaN never enters.
fn lane_bound(dist: &[f32], keep: usize) -> f32 {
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

/// [`lane_bound`] with AVX-512: 16 lanes (candidate index mod 16), each keeping its `DEPTH`
/// smallest values with the same compare-and-swap insertion (min/max with the operand order
/// of `if v < a`); lanes `l` and `l + 8` are then merged into the `DEPTH` smallest of their
/// union (the first half-cleaner of a bitonic merge of two ascending lists), which is lane `l`
/// of [`lane_bound`]: the same 32 values, so the same bound (up to the sign of a zero, which
/// the `≤` tests of pass 2 do not see).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn lane_bound_avx512(dist: &[f32], keep: usize) -> f32 {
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
#[cfg(target_arch = "x86_64")]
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
#[cfg(target_arch = "x86_64")]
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
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn merge16(v: std::arch::x86_64::__m512) -> std::arch::x86_64::__m512 {
    let v = exchange::<8, 16>(v);
    let v = exchange::<4, 16>(v);
    let v = exchange::<2, 16>(v);
    exchange::<1, 16>(v)
}

/// Sort key of (distance, position): the f32 total order mapped to u32, then the position.
#[inline]
fn key(d: f32, pos: u32) -> u64 {
    let b = d.to_bits();
    let ord = if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    };
    ((ord as u64) << 32) | pos as u64
}

/// One inner product with exactly the arithmetic of [`direct_inner_products`].
fn direct_dot(r: &[f32], n: usize, ext: &[f32], ew: usize, y: usize, x: usize) -> f32 {
    let mut s = 0f32;
    for a in 0..n {
        for b in 0..n {
            s = r[a * n + b].mul_add(ext[(y + a) * ew + x + b], s);
        }
    }
    s
}

#[derive(Default)]
struct FftBuffers {
    win: Vec<Complex<f64>>,
    refb: Vec<Complex<f64>>,
    col: Vec<Complex<f64>>,
    out: Vec<f64>,
    /// Scratch of the FFTs (`process_with_scratch`: what `process` allocates per call).
    scratch: Vec<Complex<f64>>,
}

impl FftBuffers {
    /// Cross-correlation of the reference with its window by 2D FFTs (f64).
    #[allow(clippy::too_many_arguments)]
    fn correlate(
        &mut self,
        plan: &FftPlan,
        r: &[f32],
        n: usize,
        ext: &[f32],
        ew: usize,
        py: usize,
        px: usize,
        my: usize,
        mx: usize,
    ) -> &[f64] {
        let (ph, pw) = (plan.py, plan.px);
        self.win.clear();
        self.win.resize(ph * pw, Complex::new(0.0, 0.0));
        self.refb.clear();
        self.refb.resize(ph * pw, Complex::new(0.0, 0.0));
        for u in 0..ph {
            for v in 0..pw {
                self.win[u * pw + v].re = ext[(py + u) * ew + px + v] as f64;
            }
        }
        for a in 0..n {
            for b in 0..n {
                self.refb[a * pw + b].re = r[a * n + b] as f64;
            }
        }
        self.fft2(plan, true, true);
        self.fft2(plan, false, true);
        for (wv, rv) in self.win.iter_mut().zip(&self.refb) {
            *wv *= rv.conj();
        }
        self.fft2(plan, true, false);
        let scale = 1.0 / (ph * pw) as f64;
        self.out.clear();
        self.out.resize(my * mx, 0.0);
        for i in 0..my {
            for j in 0..mx {
                self.out[i * mx + j] = self.win[i * pw + j].re * scale;
            }
        }
        &self.out
    }

    fn fft2(&mut self, plan: &FftPlan, window: bool, forward: bool) {
        let (ph, pw) = (plan.py, plan.px);
        let buf = if window {
            &mut self.win
        } else {
            &mut self.refb
        };
        let (row_fft, col_fft) = if forward {
            (&plan.fwd_r, &plan.fwd_c)
        } else {
            (&plan.inv_r, &plan.inv_c)
        };
        let need = row_fft
            .get_inplace_scratch_len()
            .max(col_fft.get_inplace_scratch_len());
        if self.scratch.len() < need {
            self.scratch.resize(need, Complex::new(0.0, 0.0));
        }
        row_fft.process_with_scratch(buf, &mut self.scratch);
        self.col.resize(ph, Complex::new(0.0, 0.0));
        for v in 0..pw {
            for u in 0..ph {
                self.col[u] = buf[u * pw + v];
            }
            col_fft.process_with_scratch(&mut self.col, &mut self.scratch);
            for u in 0..ph {
                buf[u * pw + v] = self.col[u];
            }
        }
    }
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
    fn inner_product_kernels_agree_bit_for_bit() {
        // the runtime-dispatched kernel (AVX-512 where the CPU has it), the four-row blocking
        // and the two-row one, against the scalar reference, on a window of 32 × 32 and 5 × 13
        let (n, ew) = (8, 64 + 8 + 16);
        let ext: Vec<f32> = (0..ew * ew)
            .map(|i| ((i * 7919) % 1013) as f32 * 0.0137 - 5.0)
            .collect();
        let r: Vec<f32> = (0..n * n)
            .map(|i| ((i * 31) % 17) as f32 * 0.21 - 1.3)
            .collect();
        for (my, mx) in [(32, 32), (5, 13), (13, 64), (8, 32)] {
            let mut reference = vec![0f32; my * mx];
            for i in 0..my {
                for j in 0..mx {
                    reference[i * mx + j] = direct_dot(&r, n, &ext, ew, 3 + i, 5 + j);
                }
            }
            let mut a = vec![0f32; my * mx];
            direct_inner_products(&r, n, &ext, ew, 3, 5, my, mx, &mut a);
            let mut b = vec![0f32; my * mx];
            inner_products_impl::<8, false>(&r, n, &ext, ew, 3, 5, my, mx, &mut b);
            let mut c = vec![0f32; my * mx];
            inner_products_impl::<8, true>(&r, n, &ext, ew, 3, 5, my, mx, &mut c);
            let mut d = vec![0f32; my * mx];
            inner_products_impl::<0, false>(&r, n, &ext, ew, 3, 5, my, mx, &mut d);
            assert_eq!(a, reference);
            assert_eq!(b, reference);
            assert_eq!(c, reference);
            assert_eq!(d, reference);
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx512_lane_bound_equals_the_portable_one() {
        if !has_avx512() {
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
                for avx512 in [false, has_avx512()] {
                    let mut short = Shortlist::new();
                    short.avx512 = avx512;
                    select_nearest(&dist, mx, centre, keep, &rp, &cp, &mut keys, &mut short);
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
