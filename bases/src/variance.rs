//! Exact propagation of a per-voxel noise variance to the coefficients of the built-in
//! separable transforms ([`crate::SeparablePlan`], [`crate::TileDct`]).
//!
//! For independent voxel noise of variance `v`, coefficient `i` of a linear analysis `c = T x`
//! has `Var(cᵢ) = Σⱼ Tᵢⱼ² vⱼ`. Every coefficient of the built-in bases has a *separable* analysis
//! atom, a product of one 1-D atom per axis, so the sum factorises: the squared 1-D atoms are
//! applied along depth, rows and cols in turn, exactly as a separable transform, but with every
//! filter tap squared and without any subsampling trick (the squared atoms are read off the
//! rows of the 1-D analysis matrices, obtained by transforming unit impulses).
//!
//! **Nonstandard multi-level wavelet.** [`crate::SeparablePlan`] transforms all three axes at
//! level 1, then repeats on the gathered approximation sub-box. A coefficient produced at level
//! `l` has, along an axis with `L ≥ l` levels, the row of the `l`-level 1-D analysis matrix
//! (a level-`l` detail or approximation atom), and along an axis with `L < l` levels the row of
//! its `L`-level matrix (the approximation band carried along untransformed). So level `l` is
//! one separable pass with the squared `min(l, L)`-level matrices restricted to the rows that
//! level `l` writes (`n >> (l − 1)` along axes still being transformed, `n >> L` otherwise);
//! its results are kept only outside the level-`(l + 1)` box (and everywhere at the last level,
//! which also holds the final approximation band).
//!
//! **Tile DCT.** The atom is `D[u]·D[w]` on one tile times a Haar atom along depth; the squared
//! DCT matrix is applied along cols and rows inside each tile.
//!
//! Cost: a few sparse passes over the volume (well under the cost of the forward transform
//! times the filter length at level 1; deeper levels touch shrinking boxes).

use crate::wavelet::{Wavelet, wavedec_1d};
use crate::{BasisError, VolumeShape};

/// Squared rows of a 1-D analysis matrix, stored sparse (entries with a non-zero weight).
#[derive(Clone, Debug)]
pub(crate) struct SquaredRows {
    /// Row `r`'s entries are `cols[start[r]..start[r + 1]]`, `w2[...]`.
    start: Vec<usize>,
    cols: Vec<usize>,
    w2: Vec<f32>,
}

impl SquaredRows {
    /// The identity of size `n`.
    fn identity(n: usize) -> Self {
        SquaredRows {
            start: (0..=n).collect(),
            cols: (0..n).collect(),
            w2: vec![1.0; n],
        }
    }

    /// From a dense row-major `rows × n` matrix (squared here). Entries below 1e-12 of the
    /// row's largest squared weight are round-off of exact zeros and are dropped.
    fn from_dense(m: &[f64], rows: usize, n: usize) -> Self {
        let mut start = Vec::with_capacity(rows + 1);
        let mut cols = Vec::new();
        let mut w2 = Vec::new();
        start.push(0);
        for r in 0..rows {
            let row = &m[r * n..(r + 1) * n];
            let peak = row.iter().map(|v| v * v).fold(0.0, f64::max);
            for (j, v) in row.iter().enumerate() {
                let s = v * v;
                if s > 1e-12 * peak {
                    cols.push(j);
                    w2.push(s as f32);
                }
            }
            start.push(cols.len());
        }
        SquaredRows { start, cols, w2 }
    }

    /// The first `rows` rows of the `levels`-level 1-D analysis matrix of `w` on length `n`
    /// (row `i` = analysis atom of coefficient `i`, Mallat packing), squared.
    pub(crate) fn wavelet(w: Wavelet, n: usize, levels: usize, rows: usize) -> Self {
        if levels == 0 {
            return Self::identity(n);
        }
        // column j of the matrix is the transform of the unit impulse at j
        let mut dense = vec![0.0; rows * n];
        let mut e = vec![0.0; n];
        for j in 0..n {
            e.fill(0.0);
            e[j] = 1.0;
            let c = wavedec_1d(w, &e, levels);
            for r in 0..rows {
                dense[r * n + j] = c[r];
            }
        }
        Self::from_dense(&dense, rows, n)
    }

    fn rows(&self) -> usize {
        self.start.len() - 1
    }

    fn row(&self, r: usize) -> (&[usize], &[f32]) {
        let (a, b) = (self.start[r], self.start[r + 1]);
        (&self.cols[a..b], &self.w2[a..b])
    }
}

/// The squared 1-D matrices of every level of a [`crate::SeparablePlan`].
#[derive(Clone, Debug)]
pub(crate) struct SeparableVariance {
    shape: VolumeShape,
    levels: [usize; 3],
    /// `per_level[l − 1][axis]`: the matrices of pass `l` (axes depth, rows, cols).
    per_level: Vec<[SquaredRows; 3]>,
}

impl SeparableVariance {
    /// Plan for a volume `shape` with wavelets `wav` and `levels` per axis (depth, rows, cols).
    pub(crate) fn new(shape: VolumeShape, wav: [Wavelet; 3], levels: [usize; 3]) -> Self {
        let dims = shape.dims();
        let lmax = levels.iter().copied().max().unwrap_or(0);
        let per_level = (1..=lmax)
            .map(|l| {
                std::array::from_fn(|a| {
                    let la = l.min(levels[a]);
                    let rows = if levels[a] >= l {
                        dims[a] >> (l - 1)
                    } else {
                        dims[a] >> levels[a]
                    };
                    SquaredRows::wavelet(wav[a], dims[a], la, rows)
                })
            })
            .collect();
        SeparableVariance {
            shape,
            levels,
            per_level,
        }
    }

    /// `out[i] = Σⱼ Tᵢⱼ² v[j]` in coefficient order.
    pub(crate) fn propagate(&self, v: &[f32], out: &mut [f32]) -> Result<(), BasisError> {
        check(self.shape, v.len(), out.len())?;
        let dims = self.shape.dims();
        if self.per_level.is_empty() {
            out.copy_from_slice(v);
            return Ok(());
        }
        let lmax = self.per_level.len();
        let [_, ny, nx] = dims;
        let nz = dims[0];
        let mut box_a = Vec::new();
        let mut box_b = Vec::new();
        for (li, m) in self.per_level.iter().enumerate() {
            let l = li + 1;
            let [rz, ry, rx] = [m[0].rows(), m[1].rows(), m[2].rows()];
            separable_pass(v, [nz, ny, nx], m, &mut box_a, &mut box_b);
            // box_b now holds the [ry][rx][rz] box of level-l variances
            // the next level's box (coefficients written later), per axis
            let next: [usize; 3] = std::array::from_fn(|a| {
                if l == lmax {
                    0
                } else if self.levels[a] > l {
                    dims[a] >> l
                } else {
                    dims[a] >> self.levels[a]
                }
            });
            for y in 0..ry {
                for x in 0..rx {
                    let src = &box_b[(y * rx + x) * rz..(y * rx + x + 1) * rz];
                    let dst = &mut out[(y * nx + x) * nz..(y * nx + x) * nz + rz];
                    let inner_yx = l < lmax && y < next[1] && x < next[2];
                    if inner_yx {
                        // only depth indices outside the next box belong to this level
                        dst[next[0]..].copy_from_slice(&src[next[0]..]);
                    } else {
                        dst.copy_from_slice(src);
                    }
                }
            }
        }
        Ok(())
    }
}

/// Apply squared matrices along depth, then rows, then cols: `v` is the full `[ny][nx][nz]`
/// volume; the result `[ry][rx][rz]` is left in `b` (`a` is scratch).
fn separable_pass(
    v: &[f32],
    [nz, ny, nx]: [usize; 3],
    m: &[SquaredRows; 3],
    a: &mut Vec<f32>,
    b: &mut Vec<f32>,
) {
    let [rz, ry, rx] = [m[0].rows(), m[1].rows(), m[2].rows()];
    // depth: a[y][x][r] over the full plane
    a.clear();
    a.resize(ny * nx * rz, 0.0);
    for p in 0..ny * nx {
        let src = &v[p * nz..(p + 1) * nz];
        let dst = &mut a[p * rz..(p + 1) * rz];
        for (r, d) in dst.iter_mut().enumerate() {
            let (cols, w2) = m[0].row(r);
            *d = cols.iter().zip(w2).map(|(&j, &w)| w * src[j]).sum();
        }
    }
    // rows: b[r][x][z] = Σ_j w2 a[j][x][z]
    b.clear();
    b.resize(ry * nx * rz, 0.0);
    let plane = nx * rz;
    for r in 0..ry {
        let (cols, w2) = m[1].row(r);
        let dst = &mut b[r * plane..(r + 1) * plane];
        for (&j, &w) in cols.iter().zip(w2) {
            for (d, s) in dst.iter_mut().zip(&a[j * plane..(j + 1) * plane]) {
                *d += w * s;
            }
        }
    }
    // cols: a[y][r][z] = Σ_j w2 b[y][j][z]
    a.clear();
    a.resize(ry * rx * rz, 0.0);
    for y in 0..ry {
        for r in 0..rx {
            let (cols, w2) = m[2].row(r);
            let dst = &mut a[(y * rx + r) * rz..(y * rx + r + 1) * rz];
            for (&j, &w) in cols.iter().zip(w2) {
                let src = &b[(y * nx + j) * rz..(y * nx + j + 1) * rz];
                for (d, s) in dst.iter_mut().zip(src) {
                    *d += w * s;
                }
            }
        }
    }
    std::mem::swap(a, b);
}

/// Variance propagation for the tile DCT ⊗ Haar basis: `d` is the orthonormal `n × n` DCT-II
/// matrix (row-major), `depth_levels` the Haar levels along depth.
pub(crate) fn tile_dct_variance(
    shape: VolumeShape,
    n: usize,
    d: &[f32],
    depth_levels: usize,
    v: &[f32],
    out: &mut [f32],
) -> Result<(), BasisError> {
    check(shape, v.len(), out.len())?;
    let (rows, cols, k) = (shape.rows, shape.cols, shape.depth);
    let haar = SquaredRows::wavelet(Wavelet::Haar, k, depth_levels, k);
    let d2: Vec<f32> = d.iter().map(|x| x * x).collect();
    // depth
    let mut a = vec![0f32; shape.len()];
    for p in 0..rows * cols {
        let src = &v[p * k..(p + 1) * k];
        for (r, o) in a[p * k..(p + 1) * k].iter_mut().enumerate() {
            let (cj, w2) = haar.row(r);
            *o = cj.iter().zip(w2).map(|(&j, &w)| w * src[j]).sum();
        }
    }
    // along cols inside each tile row segment, then along rows inside each tile column
    out.fill(0.0);
    for y in 0..rows {
        for tx in (0..cols).step_by(n) {
            for u in 0..n {
                let dst = (y * cols + tx + u) * k;
                for x in 0..n {
                    let w = d2[u * n + x];
                    let src = (y * cols + tx + x) * k;
                    for z in 0..k {
                        out[dst + z] += w * a[src + z];
                    }
                }
            }
        }
    }
    a.fill(0.0);
    for ty in (0..rows).step_by(n) {
        for u in 0..n {
            for yy in 0..n {
                let w = d2[u * n + yy];
                let src = (ty + yy) * cols * k;
                let dst = (ty + u) * cols * k;
                for i in 0..cols * k {
                    a[dst + i] += w * out[src + i];
                }
            }
        }
    }
    out.copy_from_slice(&a);
    Ok(())
}

fn check(shape: VolumeShape, got_v: usize, got_out: usize) -> Result<(), BasisError> {
    for got in [got_v, got_out] {
        if got != shape.len() {
            return Err(BasisError::BufferLength {
                expected: shape.len(),
                got,
                shape,
            });
        }
    }
    Ok(())
}
