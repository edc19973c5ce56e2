//! An orthonormal 3D basis: a 2D DCT-II on every N×N tile of every depth slice, then a
//! multi-level Haar transform along depth. Being orthonormal, every coefficient carries the input
//! noise σ unchanged (Parseval), so a single threshold α·σ applies to all of them.

use std::sync::Arc;

use crate::wavelet::lifting_lines;
use crate::{Basis, BasisError, VolumeShape, VolumeTransform, check_tile_volume};

/// 2D DCT on N×N tiles ⊗ Haar along depth.
#[derive(Clone, Debug, PartialEq)]
pub struct TileDct {
    /// Tile size N (the filter's block size).
    pub block: usize,
    /// Haar levels along depth.
    pub depth_levels: usize,
}

impl Basis for TileDct {
    fn name(&self) -> String {
        format!("dct{}-haarx{}", self.block, self.depth_levels)
    }

    fn spatial_multiple(&self) -> usize {
        self.block
    }

    fn plan(&self, shape: VolumeShape) -> Result<Arc<dyn VolumeTransform>, BasisError> {
        let n = self.block;
        check_tile_volume(&self.name(), shape, n, self.depth_levels)?;
        // Orthonormal DCT-II matrix: D[u][x] = s(u) cos(π (2x+1) u / 2N).
        let mut d = vec![0f32; n * n];
        for u in 0..n {
            let s = if u == 0 {
                (1.0 / n as f64).sqrt()
            } else {
                (2.0 / n as f64).sqrt()
            };
            for x in 0..n {
                d[u * n + x] = (s
                    * (std::f64::consts::PI * (2 * x + 1) as f64 * u as f64 / (2 * n) as f64).cos())
                    as f32;
            }
        }
        let mut gains = vec![1f32; shape.len()];
        let approx_depth = shape.depth >> self.depth_levels;
        for z in 0..approx_depth {
            for ty in (0..shape.rows).step_by(n) {
                for tx in (0..shape.cols).step_by(n) {
                    gains[(ty * shape.cols + tx) * shape.depth + z] = 0.0;
                }
            }
        }
        let mut dt = vec![0f32; n * n];
        for u in 0..n {
            for x in 0..n {
                dt[x * n + u] = d[u * n + x];
            }
        }
        Ok(Arc::new(TileDctPlan {
            shape,
            name: self.name(),
            n,
            depth_levels: self.depth_levels,
            d,
            dt,
            gains,
        }))
    }
}

#[derive(Debug)]
struct TileDctPlan {
    shape: VolumeShape,
    name: String,
    n: usize,
    depth_levels: usize,
    d: Vec<f32>,
    /// Dᵀ, row-major.
    dt: Vec<f32>,
    gains: Vec<f32>,
}

impl TileDctPlan {
    /// Apply `M` (forward: D, inverse: Dᵀ) to every tile along cols then rows: Y = M X Mᵀ, each
    /// "sample" being the contiguous run of `depth` values at a pixel.
    fn tiles(&self, data: &mut [f32], transpose: bool, tmp: &mut [f32]) {
        let n = self.n;
        let (rows, cols, k) = (self.shape.rows, self.shape.cols, self.shape.depth);
        let m = if transpose { &self.dt } else { &self.d };
        let tmp = &mut tmp[..n * k];
        // the default geometry (8×8 tiles, depth 16) with constant bounds: the 8 input runs and
        // the output accumulator stay in registers
        let fixed = n == 8 && k == 16;
        for ty in (0..rows).step_by(n) {
            for tx in (0..cols).step_by(n) {
                // along cols, one tile row at a time
                for a in 0..n {
                    let base = ((ty + a) * cols + tx) * k;
                    if fixed {
                        apply_fixed::<8, 16>(m, &mut data[base..], k);
                    } else {
                        apply(m, n, &mut data[base..base + n * k], k, k, tmp);
                    }
                }
                // along rows, one tile column at a time (stride cols·k)
                for b in 0..n {
                    let base = (ty * cols + tx + b) * k;
                    if fixed {
                        apply_fixed::<8, 16>(m, &mut data[base..], cols * k);
                    } else {
                        apply(m, n, &mut data[base..], cols * k, k, tmp);
                    }
                }
            }
        }
    }
}

/// `out[u] = Σ_x m[u][x] · in[x]` over `n` runs of `k` values spaced by `stride` (in place).
fn apply(m: &[f32], n: usize, data: &mut [f32], stride: usize, k: usize, tmp: &mut [f32]) {
    tmp.fill(0.0);
    for u in 0..n {
        let out = &mut tmp[u * k..(u + 1) * k];
        for x in 0..n {
            let c = m[u * n + x];
            for (o, v) in out.iter_mut().zip(&data[x * stride..x * stride + k]) {
                *o += c * v;
            }
        }
    }
    for u in 0..n {
        data[u * stride..u * stride + k].copy_from_slice(&tmp[u * k..(u + 1) * k]);
    }
}

/// [`apply`] with the tile size and depth fixed at compile time (same arithmetic, same order).
#[inline(always)]
fn apply_fixed<const N: usize, const K: usize>(m: &[f32], data: &mut [f32], stride: usize) {
    let mut inp = [[0f32; K]; N];
    for (x, v) in inp.iter_mut().enumerate() {
        v.copy_from_slice(&data[x * stride..x * stride + K]);
    }
    for u in 0..N {
        let mut acc = [0f32; K];
        for (x, v) in inp.iter().enumerate() {
            let c = m[u * N + x];
            for (o, w) in acc.iter_mut().zip(v) {
                *o += c * w;
            }
        }
        data[u * stride..u * stride + K].copy_from_slice(&acc);
    }
}

impl VolumeTransform for TileDctPlan {
    fn shape(&self) -> VolumeShape {
        self.shape
    }
    fn name(&self) -> &str {
        &self.name
    }
    fn forward_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>) {
        scratch.resize(self.n * self.shape.depth + 8, 0.0);
        self.tiles(data, false, scratch);
        let (k, px) = (self.shape.depth, self.shape.rows * self.shape.cols);
        for l in 0..self.depth_levels {
            lifting_lines((0.0, 0.0), data, k >> l, px, k, scratch, true);
        }
    }
    fn inverse_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>) {
        scratch.resize(self.n * self.shape.depth + 8, 0.0);
        let (k, px) = (self.shape.depth, self.shape.rows * self.shape.cols);
        for l in (0..self.depth_levels).rev() {
            lifting_lines((0.0, 0.0), data, k >> l, px, k, scratch, false);
        }
        self.tiles(data, true, scratch);
    }
    fn noise_gains(&self) -> &[f32] {
        &self.gains
    }
    fn scratch_len(&self) -> usize {
        self.n * self.shape.depth + 8
    }
    fn coefficient_variance(
        &self,
        voxel_variance: &[f32],
        out: &mut [f32],
    ) -> Result<(), BasisError> {
        crate::variance::tile_dct_variance(
            self.shape,
            self.n,
            &self.d,
            self.depth_levels,
            voxel_variance,
            out,
        )
    }
}
