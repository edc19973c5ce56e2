//! An orthonormal 3D basis: a 2D DCT-II on every N×N tile of every depth slice, then a
//! multi-level Haar transform along depth. Being orthonormal, every coefficient carries the input
//! noise σ unchanged (Parseval), so a single threshold α·σ applies to all of them.

use std::sync::Arc;

use crate::wavelet::{AxisFilters, Lines, Wavelet, analyze_rows, synthesize_rows};
use crate::{Basis, BasisError, VolumeShape, VolumeTransform};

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
        let err = |reason: String| BasisError::Shape {
            basis: self.name(),
            shape,
            reason,
        };
        if n == 0
            || !shape.rows.is_multiple_of(n)
            || !shape.cols.is_multiple_of(n)
            || shape.rows == 0
            || shape.cols == 0
        {
            return Err(err(format!(
                "rows and cols must be positive multiples of the tile size {n}"
            )));
        }
        if self.depth_levels >= 32
            || shape.depth == 0
            || !shape.depth.is_multiple_of(1 << self.depth_levels)
        {
            return Err(err(format!(
                "depth {} is not a positive multiple of 2^{}",
                shape.depth, self.depth_levels
            )));
        }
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
                    gains[(z * shape.rows + ty) * shape.cols + tx] = 0.0;
                }
            }
        }
        Ok(Arc::new(TileDctPlan {
            shape,
            name: self.name(),
            n,
            depth_levels: self.depth_levels,
            d,
            haar: AxisFilters::new(Wavelet::Haar),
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
    haar: AxisFilters,
    gains: Vec<f32>,
}

impl TileDctPlan {
    /// Apply `M` (forward: D, inverse: Dᵀ) to every tile of every slice: Y = M X Mᵀ.
    fn tiles(&self, data: &mut [f32], transpose: bool) {
        let n = self.n;
        let (rows, cols) = (self.shape.rows, self.shape.cols);
        let m = |u: usize, x: usize| {
            if transpose {
                self.d[x * n + u]
            } else {
                self.d[u * n + x]
            }
        };
        let mut tile = vec![0f32; n * n];
        let mut tmp = vec![0f32; n * n];
        for z in 0..self.shape.depth {
            let slice = &mut data[z * rows * cols..(z + 1) * rows * cols];
            for ty in (0..rows).step_by(n) {
                for tx in (0..cols).step_by(n) {
                    for a in 0..n {
                        tile[a * n..(a + 1) * n].copy_from_slice(
                            &slice[(ty + a) * cols + tx..(ty + a) * cols + tx + n],
                        );
                    }
                    // tmp = X Mᵀ (rows)
                    for a in 0..n {
                        for u in 0..n {
                            let mut s = 0.0;
                            for x in 0..n {
                                s += m(u, x) * tile[a * n + x];
                            }
                            tmp[a * n + u] = s;
                        }
                    }
                    // Y = M tmp (columns)
                    for u in 0..n {
                        let out = &mut slice[(ty + u) * cols + tx..(ty + u) * cols + tx + n];
                        out.fill(0.0);
                        for a in 0..n {
                            let c = m(u, a);
                            for (o, t) in out.iter_mut().zip(&tmp[a * n..(a + 1) * n]) {
                                *o += c * t;
                            }
                        }
                    }
                }
            }
        }
    }

    fn depth_lines(&self, level: usize) -> Lines {
        let plane = self.shape.rows * self.shape.cols;
        Lines {
            n: self.shape.depth >> level,
            stride: plane,
            width: plane,
            groups: 1,
            group_stride: 0,
        }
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
        scratch.resize(self.shape.len(), 0.0);
        self.tiles(data, false);
        for l in 0..self.depth_levels {
            analyze_rows(&self.haar, data, self.depth_lines(l), scratch);
        }
    }
    fn inverse_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>) {
        scratch.resize(self.shape.len(), 0.0);
        for l in (0..self.depth_levels).rev() {
            synthesize_rows(&self.haar, data, self.depth_lines(l), scratch);
        }
        self.tiles(data, true);
    }
    fn noise_gains(&self) -> &[f32] {
        &self.gains
    }
}
