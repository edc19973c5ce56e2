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
//!
//! The path and the kernels are chosen once, when a [`Matcher`] is planned for a frame size
//! (not per tile). The code is laid out by path, behind the one entry of [`Matcher`]:
//! `direct.rs` (the inner products of the direct path), `fft.rs` (the FFT cross-correlation),
//! `select.rs` (the nearest K − 1 by distance and position, shared by both paths) and `x86.rs`
//! (the AVX-512F kernels).

mod direct;
mod fft;
mod select;
#[cfg(target_arch = "x86_64")]
mod x86;

use crate::config::MatchingMethod;
use direct::{InnerKernel, Window, direct_dot};
use fft::{FftBuffers, FftPlan};
use select::{Candidates, Shortlist, select_nearest};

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
    /// The kernels of the direct path and of the selection, chosen at planning.
    kernels: Kernels,
}

/// The kernels of one matcher, chosen once for its block size and the CPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Kernels {
    /// The inner products of the direct path.
    inner: InnerKernel,
    /// The selection's bound and shortlist by AVX-512F.
    select_avx512: bool,
}

impl Kernels {
    fn plan(block: usize) -> Self {
        Kernels {
            inner: InnerKernel::for_block(block),
            select_avx512: has_avx512(),
        }
    }

    /// The portable kernels, whatever the CPU (tests compare them with the planned ones).
    #[cfg(test)]
    fn portable(block: usize) -> Self {
        Kernels {
            inner: if block == 8 {
                InnerKernel::Block8
            } else {
                InnerKernel::Generic
            },
            select_avx512: false,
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

impl std::fmt::Debug for Matcher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Matcher")
            .field("rows", &self.rows)
            .field("cols", &self.cols)
            .field("block", &self.block)
            .field("k", &self.k)
            .field("win", &self.win)
            .field("method", &self.method)
            .field("kernels", &self.kernels)
            .finish()
    }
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
        let fft = (method == MatchingMethod::Fft).then(|| FftPlan::new(block, win));
        Matcher {
            rows,
            cols,
            block,
            k,
            win,
            method,
            fft,
            kernels: Kernels::plan(block),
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
        s.short.avx512 = self.kernels.select_avx512;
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
            let win = Window {
                ext,
                ew,
                py,
                px,
                my,
                mx,
            };
            match &self.fft {
                None => {
                    direct::inner_products(self.kernels.inner, reference, n, win, ip);
                    for i in 0..my {
                        let nrow = &norms_ext[(py + i) * ew + px..][..mx];
                        let drow = &mut dist[i * mx..(i + 1) * mx];
                        for ((d, nc), p) in drow.iter_mut().zip(nrow).zip(&ip[i * mx..]) {
                            *d = nr + nc - 2.0 * p;
                        }
                    }
                }
                Some(plan) => {
                    let approx = fft_buf.correlate(plan, reference, n, win);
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
            let candidates = Candidates {
                dist: dist.as_slice(),
                mx,
                centre,
                rowpos: rowpos.as_slice(),
                colpos: colpos.as_slice(),
            };
            select_nearest(&candidates, keep, keys, short);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The whole matcher with the kernels planned for this CPU (AVX-512F where it has it) against
    /// the same matcher forced onto the portable kernels: the same matches, bit for bit, on
    /// pyramid-like frames with ties (integer electrons) and without, on both paths and several
    /// block sizes. Without AVX-512F both are the portable code and the test says `SKIPPED`.
    #[test]
    fn planned_kernels_match_exactly_as_the_portable_ones() {
        if !has_avx512() {
            eprintln!(
                "SKIPPED: this CPU has no AVX-512F; planned and portable kernels are the same code"
            );
        }
        let mut state = 12345u64;
        let mut rnd = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        for (side, block, k, window, method) in [
            (48usize, 8usize, 16usize, 39usize, MatchingMethod::Direct),
            (48, 8, 16, 39, MatchingMethod::Fft),
            (40, 4, 8, 21, MatchingMethod::Direct),
            (64, 8, 32, 25, MatchingMethod::Direct),
        ] {
            for integer in [false, true] {
                let frame: Vec<f32> = (0..side * side)
                    .map(|p| {
                        let (i, j) = ((p / side) as f32, (p % side) as f32);
                        let v = 20.0 * ((i * 0.3).sin() * (j * 0.2).cos()).abs() + 5.0 * rnd();
                        if integer { v.round() } else { v }
                    })
                    .collect();
                let planned = Matcher::new(side, side, block, k, window, method);
                let mut portable = planned.clone();
                portable.kernels = Kernels::portable(block);
                assert_eq!(
                    planned.match_frame(&frame),
                    portable.match_frame(&frame),
                    "{side}² block {block} k {k} {method:?} integer {integer}"
                );
            }
        }
    }
}
