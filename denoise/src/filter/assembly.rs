//! Stage 2 of the filter of §2.1 (G-BM3D), the group volume, and the frame geometry around it:
//! padding of the frame by mirror reflection to the plan's size, the circular roll of a
//! translation, the wrapped pixel indices of the matched blocks ([`BlockIndex`]), and the
//! assembly of the frame-sized volume of depth K (slice k holds the k-th match of every tile at
//! that tile's position), written directly with the (1, 1, 1) shift of the cycle-spinning pass
//! when asked ([`assemble_generic`]). The default geometry (8×8 blocks, K = 16) has fixed-size
//! paths from the frame extended by [`extend_for_blocks`] ([`assemble_fixed_from_ext`], and
//! [`assemble_8x16_haar_from_ext`], which also does the transform's leading Haar step along
//! depth); the frame plan picks one per translation.

use ndarray::ArrayView2;

use crate::matching::Matches;

/// The geometry of one group volume: the padded frame's rows `h` and cols `w`, the block size
/// `n` and the blocks per group `k`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Grid {
    pub(crate) h: usize,
    pub(crate) w: usize,
    pub(crate) n: usize,
    pub(crate) k: usize,
}

impl Grid {
    /// Whether the fixed-size paths apply: 8×8 blocks, 16 per group, a frame of at least a block.
    pub(crate) fn fixed(&self) -> bool {
        self.n == 8 && self.k == 16 && self.h >= self.n && self.w >= self.n
    }
}

/// Half-sample symmetric index into `0..n`.
fn reflect(i: usize, n: usize) -> usize {
    let m = i % (2 * n);
    if m < n { m } else { 2 * n - 1 - m }
}

/// Pad to `h × w` by mirror reflection at the bottom and right edges.
pub(crate) fn pad_reflect(frame: ArrayView2<'_, f32>, h: usize, w: usize) -> Vec<f32> {
    let mut out = Vec::new();
    pad_reflect_into(frame, h, w, &mut out);
    out
}

/// [`pad_reflect`] into `out` (resized; every value overwritten).
pub(crate) fn pad_reflect_into(frame: ArrayView2<'_, f32>, h: usize, w: usize, out: &mut Vec<f32>) {
    let (h0, w0) = frame.dim();
    out.resize(h * w, 0.0);
    // the columns inside the frame are copied as they are (reflect(x) = x there), the rest
    // reflected; a row of a strided view is read element by element
    let inside = w.min(w0);
    for (y, dst) in out.chunks_exact_mut(w).enumerate() {
        let row = frame.row(reflect(y, h0));
        match row.as_slice() {
            Some(src) => {
                dst[..inside].copy_from_slice(&src[..inside]);
                for (x, d) in dst.iter_mut().enumerate().skip(inside) {
                    *d = src[reflect(x, w0)];
                }
            }
            None => {
                for (x, d) in dst.iter_mut().enumerate() {
                    *d = row[reflect(x, w0)];
                }
            }
        }
    }
}

/// Wrapped row and column indices of the `n` pixels of every matched block (tile-major, then
/// block, then pixel), computed once per translation and shared by assembly and aggregation
/// (only the generic paths use it).
#[derive(Debug, Default)]
pub(crate) struct BlockIndex {
    ys: Vec<usize>,
    xs: Vec<usize>,
}

impl BlockIndex {
    /// Recompute for `m`, reusing the buffers.
    pub(crate) fn fill(&mut self, m: &Matches, n: usize, h: usize, w: usize) {
        let BlockIndex { ys, xs } = self;
        ys.clear();
        xs.clear();
        // positions are inside the frame and n ≤ h, w: one conditional subtraction wraps
        for &(my, mx) in &m.positions {
            let (my, mx) = (my as usize, mx as usize);
            ys.extend((0..n).map(|a| wrap_once(my + a, h)));
            xs.extend((0..n).map(|b| wrap_once(mx + b, w)));
        }
    }

    /// Rows and cols of the blocks of tile `t` (`k·n` each, block-major).
    pub(crate) fn tile(&self, t: usize, kn: usize) -> (&[usize], &[usize]) {
        (
            &self.ys[t * kn..(t + 1) * kn],
            &self.xs[t * kn..(t + 1) * kn],
        )
    }
}

/// `out[y][x] = v[(y + dy) mod h][(x + dx) mod w]` (a circular shift of an image), into `out`
/// (resized; every value overwritten).
pub(crate) fn roll2_into(v: &[f32], h: usize, w: usize, dy: usize, dx: usize, out: &mut Vec<f32>) {
    out.resize(h * w, 0.0);
    let dx = dx % w;
    for y in 0..h {
        let src = &v[((y + dy) % h) * w..((y + dy) % h + 1) * w];
        let dst = &mut out[y * w..(y + 1) * w];
        dst[..w - dx].copy_from_slice(&src[dx..]);
        dst[w - dx..].copy_from_slice(&src[..dx]);
    }
}

/// The `h × w` frame `g` extended periodically by `n − 1` columns (right) and rows (bottom), so
/// that the `n × n` block at any frame position is a plain sub-array of rows `w + n − 1` long.
/// Written into `ext` (resized; every value overwritten).
pub(crate) fn extend_for_blocks(g: &[f32], h: usize, w: usize, n: usize, ext: &mut Vec<f32>) {
    extend_stack_for_blocks(g, &[], h, w, n, ext);
}

/// The current frame `g` and the earlier frames `history` (each `h × w`), each extended as
/// [`extend_for_blocks`] does, stacked one below the other in `ext` (resized; every value
/// overwritten): the block at row `y`, col `x` of history frame `l` (1-based) is then the block
/// at row `y + l·(h + n − 1)` of the stack, which is how spatio-temporal matches address it
/// (rows ≥ `h` never name a block of the current frame).
pub(crate) fn extend_stack_for_blocks(
    g: &[f32],
    history: &[Vec<f32>],
    h: usize,
    w: usize,
    n: usize,
    ext: &mut Vec<f32>,
) {
    let len = (h + n - 1) * (w + n - 1);
    ext.resize(len * (history.len() + 1), 0.0);
    for (l, src) in std::iter::once(g)
        .chain(history.iter().map(|v| &v[..]))
        .enumerate()
    {
        let ew = w + n - 1;
        for (u, row) in ext[l * len..(l + 1) * len].chunks_exact_mut(ew).enumerate() {
            let s = &src[(u % h) * w..(u % h + 1) * w];
            row[..w].copy_from_slice(s);
            row[w..].copy_from_slice(&s[..n - 1]);
        }
    }
}

/// [`assemble_fixed_from_ext`] for 8×8 blocks and 16 per group, followed at every pixel by the Haar
/// step of [`VolumeTransform::leading_depth_haar`] (depths 2o, 2o+1 → `h·(a + b)` at o,
/// `h·(a − b)` at 8 + o), done on whole block rows before they are transposed into depth runs
/// (vertical vector operations instead of shuffles within each run). From the extended frame
/// `ext` (see [`extend_stack_for_blocks`]: match rows past the first frame's address the
/// stacked ones).
///
/// [`VolumeTransform::leading_depth_haar`]: tetrad_bases::VolumeTransform::leading_depth_haar
pub(crate) fn assemble_8x16_haar_from_ext(
    ext: &[f32],
    h: usize,
    w: usize,
    m: &Matches,
    vol: &mut [f32],
    shift: usize,
) {
    const N: usize = 8;
    const K: usize = 16;
    let ew = w + N - 1;
    let hs = std::f32::consts::FRAC_1_SQRT_2;
    let (ty, tx) = m.tiles;
    for t in 0..ty * tx {
        let (py, px) = ((t / tx) * N, (t % tx) * N);
        let group = m.group(t);
        // the blocks in depth order: with shift 1 the depth index moves by one
        let offs: [usize; K] = std::array::from_fn(|z| {
            let (my, mx) = group[(z + K - shift) % K];
            my as usize * ew + mx as usize
        });
        for a in 0..N {
            let mut lo = [[0f32; N]; K / 2];
            let mut hi = [[0f32; N]; K / 2];
            for o in 0..K / 2 {
                let p: &[f32; N] = ext[offs[2 * o] + a * ew..][..N]
                    .try_into()
                    .expect("N values");
                let q: &[f32; N] = ext[offs[2 * o + 1] + a * ew..][..N]
                    .try_into()
                    .expect("N values");
                for b in 0..N {
                    lo[o][b] = hs * (p[b] + q[b]);
                    hi[o][b] = hs * (p[b] - q[b]);
                }
            }
            let (lo, hi) = (transpose8x8(&lo), transpose8x8(&hi));
            let y = wrap_once(py + a + shift, h);
            for b in 0..N {
                let x = wrap_once(px + b + shift, w);
                let dst = &mut vol[(y * w + x) * K..][..K];
                dst[..N].copy_from_slice(&lo[b]);
                dst[N..].copy_from_slice(&hi[b]);
            }
        }
    }
}

/// `out[j][i] = rows[i][j]` for an 8×8 block.
#[inline(always)]
pub(crate) fn transpose8x8(rows: &[[f32; 8]; 8]) -> [[f32; 8]; 8] {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    {
        use std::arch::x86_64::*;
        let mut out = [[0f32; 8]; 8];
        // SAFETY: AVX2 is enabled for the whole build (the `cfg` above), so the intrinsics can
        // run; every load and store addresses one `[f32; 8]` of `rows` or `out` (8 values).
        unsafe {
            let r: [__m256; 8] = std::array::from_fn(|i| _mm256_loadu_ps(rows[i].as_ptr()));
            let t0 = _mm256_unpacklo_ps(r[0], r[1]);
            let t1 = _mm256_unpackhi_ps(r[0], r[1]);
            let t2 = _mm256_unpacklo_ps(r[2], r[3]);
            let t3 = _mm256_unpackhi_ps(r[2], r[3]);
            let t4 = _mm256_unpacklo_ps(r[4], r[5]);
            let t5 = _mm256_unpackhi_ps(r[4], r[5]);
            let t6 = _mm256_unpacklo_ps(r[6], r[7]);
            let t7 = _mm256_unpackhi_ps(r[6], r[7]);
            let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
            let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
            let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
            let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
            let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
            let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
            let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
            let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
            let v = [
                _mm256_permute2f128_ps::<0x20>(u0, u4),
                _mm256_permute2f128_ps::<0x20>(u1, u5),
                _mm256_permute2f128_ps::<0x20>(u2, u6),
                _mm256_permute2f128_ps::<0x20>(u3, u7),
                _mm256_permute2f128_ps::<0x31>(u0, u4),
                _mm256_permute2f128_ps::<0x31>(u1, u5),
                _mm256_permute2f128_ps::<0x31>(u2, u6),
                _mm256_permute2f128_ps::<0x31>(u3, u7),
            ];
            for (o, x) in out.iter_mut().zip(v) {
                _mm256_storeu_ps(o.as_mut_ptr(), x);
            }
        }
        out
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    {
        std::array::from_fn(|j| std::array::from_fn(|i| rows[i][j]))
    }
}

/// [`assemble_generic`] for `N × N` blocks and `K` per group, from the frame extended
/// periodically by `N − 1` rows and cols in `ext` ([`extend_for_blocks`], or the stack of
/// [`extend_stack_for_blocks`]), so that every row of every block is one plain slice of `N`
/// values, read once per tile row and transposed into the `N` pixels' depth runs.
// a transposition: both indices address arrays
#[allow(clippy::needless_range_loop)]
pub(crate) fn assemble_fixed_from_ext<const N: usize, const K: usize>(
    ext: &[f32],
    h: usize,
    w: usize,
    m: &Matches,
    vol: &mut [f32],
    shift: usize,
) {
    let ew = w + N - 1;
    let (ty, tx) = m.tiles;
    for t in 0..ty * tx {
        let (py, px) = ((t / tx) * N, (t % tx) * N);
        let group = m.group(t);
        let offs: [usize; K] = std::array::from_fn(|z| {
            let (my, mx) = group[z];
            my as usize * ew + mx as usize
        });
        for a in 0..N {
            let rows: [&[f32; N]; K] =
                std::array::from_fn(|z| ext[offs[z] + a * ew..][..N].try_into().expect("N values"));
            let y = wrap_once(py + a + shift, h);
            for b in 0..N {
                let x = wrap_once(px + b + shift, w);
                let dst: &mut [f32; K] = (&mut vol[(y * w + x) * K..][..K])
                    .try_into()
                    .expect("K values");
                // with shift 1 the depth index moves by one too
                if shift == 0 {
                    for z in 0..K {
                        dst[z] = rows[z][b];
                    }
                } else {
                    for z in 0..K - 1 {
                        dst[z + 1] = rows[z][b];
                    }
                    dst[0] = rows[K - 1][b];
                }
            }
        }
    }
}

/// The frame-sized volume (stored `[row][col][depth]`) for any geometry: slice z holds, at each
/// tile's position, the z-th block matched to it (pixels of frame `g` at the wrapped indices
/// `bi`). With `shift` = 1 the volume is written circularly shifted by (1, 1, 1) (the
/// cycle-spinning pass), without a separate copy. `idx` are per-tile index buffers.
#[inline(always)]
pub(crate) fn assemble_generic(
    g: &[f32],
    Grid { h, w, n, k }: Grid,
    m: &Matches,
    bi: &BlockIndex,
    vol: &mut [f32],
    shift: usize,
    (roff, col): &mut (Vec<usize>, Vec<usize>),
) {
    let (ty, tx) = m.tiles;
    // per tile, pixel-major: `roff[a][z]` frame offset of row a of block z, `col[b][z]` col b
    // (every entry written for every tile)
    roff.resize(n * k, 0);
    col.resize(n * k, 0);
    for t in 0..ty * tx {
        let (py, px) = ((t / tx) * n, (t % tx) * n);
        let (ys, xs) = bi.tile(t, k * n);
        for z in 0..k {
            for a in 0..n {
                roff[a * k + z] = ys[z * n + a] * w;
                col[a * k + z] = xs[z * n + a];
            }
        }
        for a in 0..n {
            let y = (py + a + shift) % h;
            let ra = &roff[a * k..(a + 1) * k];
            for b in 0..n {
                let cb = &col[b * k..(b + 1) * k];
                let x = (px + b + shift) % w;
                let dst = &mut vol[(y * w + x) * k..(y * w + x + 1) * k];
                // the k values of this pixel, one from each matched block; with shift 1 the
                // depth index moves by one too
                if shift == 0 {
                    for ((v, r), c) in dst.iter_mut().zip(ra).zip(cb) {
                        *v = g[r + c];
                    }
                } else {
                    for ((v, r), c) in dst[1..].iter_mut().zip(ra).zip(cb) {
                        *v = g[r + c];
                    }
                    dst[0] = g[ra[k - 1] + cb[k - 1]];
                }
            }
        }
    }
}

/// `i mod len` for `i < 2·len`.
#[inline(always)]
pub(crate) fn wrap_once(i: usize, len: usize) -> usize {
    if i >= len { i - len } else { i }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use tetrad_bases::VolumeShape;

    /// The block index of `m`.
    pub(crate) fn index(m: &Matches, grid: Grid) -> BlockIndex {
        let mut bi = BlockIndex::default();
        bi.fill(m, grid.n, grid.h, grid.w);
        bi
    }

    #[test]
    fn fixed_size_assembly_equals_the_generic_one() {
        // 16 blocks per tile, many wrapping at the bottom and right edges
        let (h, w, n, k) = (16, 24, 8, 16);
        let g: Vec<f32> = (0..h * w).map(|i| (i * 7 % 23) as f32 - 3.5).collect();
        let positions = (0..(h / n) * (w / n) * k)
            .map(|i| (((i * 5) % h) as u32, ((i * 11 + 3) % w) as u32))
            .collect();
        let m = Matches {
            k,
            tiles: (h / n, w / n),
            positions,
        };
        let grid = Grid { h, w, n, k };
        assert!(grid.fixed());
        let bi = index(&m, grid);
        let mut ext = Vec::new();
        extend_for_blocks(&g, h, w, n, &mut ext);
        for shift in [0, 1] {
            let mut fast = vec![0f32; h * w * k];
            let mut generic = vec![1f32; h * w * k];
            assemble_fixed_from_ext::<8, 16>(&ext, h, w, &m, &mut fast, shift);
            assemble_generic(
                &g,
                grid,
                &m,
                &bi,
                &mut generic,
                shift,
                &mut Default::default(),
            );
            assert_eq!(fast, generic, "shift {shift}");
        }
    }

    #[test]
    fn assembly_with_the_depth_haar_step_equals_assembly_then_the_step() {
        let (h, w, n, k) = (16, 24, 8, 16);
        let g: Vec<f32> = (0..h * w)
            .map(|i| (i * 7 % 23) as f32 * 0.61 - 3.5)
            .collect();
        let positions = (0..(h / n) * (w / n) * k)
            .map(|i| (((i * 5) % h) as u32, ((i * 11 + 3) % w) as u32))
            .collect();
        let m = Matches {
            k,
            tiles: (h / n, w / n),
            positions,
        };
        let grid = Grid { h, w, n, k };
        let bi = index(&m, grid);
        let mut ext = Vec::new();
        extend_for_blocks(&g, h, w, n, &mut ext);
        let hs = std::f32::consts::FRAC_1_SQRT_2;
        for shift in [0, 1] {
            let mut fused = vec![0f32; h * w * k];
            let mut plain = vec![1f32; h * w * k];
            assemble_8x16_haar_from_ext(&ext, h, w, &m, &mut fused, shift);
            assemble_generic(
                &g,
                grid,
                &m,
                &bi,
                &mut plain,
                shift,
                &mut Default::default(),
            );
            for run in plain.chunks_exact_mut(k) {
                let x = run.to_vec();
                for o in 0..k / 2 {
                    run[o] = hs * (x[2 * o] + x[2 * o + 1]);
                    run[k / 2 + o] = hs * (x[2 * o] - x[2 * o + 1]);
                }
            }
            assert_eq!(fused, plain, "shift {shift}");
        }
        // and the transform's forward from there equals the whole forward
        let shape = VolumeShape {
            depth: k,
            rows: h,
            cols: w,
        };
        let plan = tetrad_bases::BasisKind::Bior15
            .build(n, 3, 3)
            .plan(shape)
            .unwrap();
        assert!(plan.leading_depth_haar());
        let mut raw = vec![0f32; shape.len()];
        assemble_generic(&g, grid, &m, &bi, &mut raw, 0, &mut Default::default());
        let mut pre = vec![0f32; shape.len()];
        assemble_8x16_haar_from_ext(&ext, h, w, &m, &mut pre, 0);
        let mut scratch = Vec::new();
        plan.forward_unchecked(&mut raw, &mut scratch);
        plan.forward_after_depth_haar_unchecked(&mut pre, &mut scratch);
        assert_eq!(raw, pre);
        // the inverse without its last depth step, then that step, is the whole inverse
        let mut whole = raw.clone();
        plan.inverse_unchecked(&mut whole, &mut scratch);
        plan.inverse_before_depth_haar_unchecked(&mut pre, &mut scratch);
        for run in pre.chunks_exact_mut(k) {
            let x = run.to_vec();
            for o in 0..k / 2 {
                run[2 * o] = hs * (x[o] + x[k / 2 + o]);
                run[2 * o + 1] = hs * (x[o] - x[k / 2 + o]);
            }
        }
        assert_eq!(whole, pre);
    }
}
