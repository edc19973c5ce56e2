//! A learned orthonormal tile basis ⊗ Haar along depth: the in-plane part of the 3D transform is a
//! general orthonormal `N²×N²` matrix (PCA of noiseless frames, or a learned unitary transform)
//! applied to every N×N tile of every depth slice, so the whole-volume transform stays one global
//! orthonormal transform and `α·σ` thresholding keeps its meaning (every coefficient carries the
//! input σ).
//!
//! **Tile classes (geometry awareness).** A basis may hold one matrix for every tile
//! ([`TileClasses::Shared`]), one per tile position in the frame ([`TileClasses::Position`]: the
//! pupil edges fall at fixed places of the tile grid), or one per tile position modulo the
//! quadrant period, shared by the four pupils ([`TileClasses::Quadrant`]). The filter's
//! translations move the tile grid; [`crate::Basis::plan_at`] maps each tile of the translated
//! volume back to its frame position and so to its class. A position the basis was not trained
//! for is an error at planning time.
//!
//! The first atom of each class (the largest second-moment eigenvector, close to the tile mean)
//! at the depth-approximation slices plays the role of the approximation band: its gain is 0, it
//! is never thresholded.

use std::sync::Arc;

use crate::learned::check_trained_frame;
use crate::wavelet::lifting_lines;
use crate::{Basis, BasisError, CoefficientNoise, VolumeShape, VolumeTransform, check_tile_volume};

/// How tiles are assigned to the basis' matrices.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TileClasses {
    /// One matrix for all tiles.
    Shared,
    /// One matrix per tile position (row, col of the tile's top-left pixel in the frame).
    Position,
    /// One matrix per tile position modulo half the frame (the four pupils share it).
    Quadrant,
    /// One matrix per quarter of the frame (top-left, top-right, bottom-left, bottom-right,
    /// picked by the tile's top-left pixel): one per pupil, or with the denoiser's
    /// `pupils = "hadamard"` one per Hadamard channel (sum, x, y, cross).
    Quarter,
}

impl TileClasses {
    /// Config / CLI name.
    pub fn name(self) -> &'static str {
        match self {
            TileClasses::Shared => "shared",
            TileClasses::Position => "position",
            TileClasses::Quadrant => "quadrant",
            TileClasses::Quarter => "quarter",
        }
    }

    /// The class key of a tile whose top-left pixel is at frame position `(y, x)` in a
    /// `rows × cols` frame.
    pub fn key(self, (y, x): (usize, usize), (rows, cols): (usize, usize)) -> (usize, usize) {
        match self {
            TileClasses::Shared => (0, 0),
            TileClasses::Position => (y % rows, x % cols),
            TileClasses::Quadrant => (y % (rows / 2).max(1), x % (cols / 2).max(1)),
            TileClasses::Quarter => (
                usize::from(y % rows.max(1) >= rows / 2),
                usize::from(x % cols.max(1) >= cols / 2),
            ),
        }
    }
}

impl std::str::FromStr for TileClasses {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "shared" => Ok(TileClasses::Shared),
            "position" => Ok(TileClasses::Position),
            "quadrant" => Ok(TileClasses::Quadrant),
            "quarter" => Ok(TileClasses::Quarter),
            o => Err(format!(
                "unknown tile classes '{o}' (shared, position, quadrant, quarter)"
            )),
        }
    }
}

/// An orthonormal tile basis (see the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct TileBasis {
    /// Name shown in results, e.g. `pca8-shared`.
    pub label: String,
    /// Tile size N.
    pub block: usize,
    /// Frame geometry `(rows, cols)` the basis was trained for (after padding to the tile grid).
    pub frame: (usize, usize),
    /// Tile classes.
    pub classes: TileClasses,
    /// Class keys (see [`TileClasses::key`]), one per matrix.
    pub keys: Vec<(usize, usize)>,
    /// Per class, `N²×N²` row-major; row `u` is atom `u` (orthonormal rows).
    pub matrices: Vec<Vec<f32>>,
    /// Haar levels along depth.
    pub depth_levels: usize,
    /// Atoms kept: coefficients of atoms `keep..N²` are always set to zero (a projection on the
    /// leading `keep` atoms of each class); `N²` keeps all.
    pub keep: usize,
}

impl TileBasis {
    /// Largest deviation from orthonormality, `max |P Pᵀ − I|` over classes.
    pub fn orthonormality_error(&self) -> f64 {
        orthonormality_error(&self.matrices, self.block * self.block)
    }
}

/// `max |P Pᵀ − I|` over `n2 × n2` row-major matrices.
pub(crate) fn orthonormality_error(matrices: &[Vec<f32>], n2: usize) -> f64 {
    let mut worst = 0f64;
    for p in matrices {
        for u in 0..n2 {
            for v in 0..n2 {
                let d: f64 = (0..n2)
                    .map(|x| f64::from(p[u * n2 + x]) * f64::from(p[v * n2 + x]))
                    .sum();
                let e = if u == v { d - 1.0 } else { d };
                worst = worst.max(e.abs());
            }
        }
    }
    worst
}

impl Basis for TileBasis {
    fn name(&self) -> String {
        format!("{}-haarx{}", self.label, self.depth_levels)
    }

    fn spatial_multiple(&self) -> usize {
        self.block
    }

    fn plan(&self, shape: VolumeShape) -> Result<Arc<dyn VolumeTransform>, BasisError> {
        self.plan_at(shape, (0, 0))
    }

    fn plan_at(
        &self,
        shape: VolumeShape,
        origin: (usize, usize),
    ) -> Result<Arc<dyn VolumeTransform>, BasisError> {
        let n = self.block;
        let name = self.name();
        check_trained_frame(&name, self.frame, shape)?;
        check_tile_volume(&name, shape, n, self.depth_levels)?;
        let (ty, tx) = (shape.rows / n, shape.cols / n);
        let mut tile_class = Vec::with_capacity(ty * tx);
        for t in 0..ty * tx {
            let pos = ((t / tx) * n + origin.0, (t % tx) * n + origin.1);
            let key = self.classes.key(pos, self.frame);
            let c = self.keys.iter().position(|&k| k == key).ok_or_else(|| {
                BasisError::Mismatch(format!(
                    "basis {} has no matrix for the tile at frame position ({}, {}) \
                     (class {} key {:?}); it was trained for other tile positions or translations",
                    self.name(),
                    pos.0 % shape.rows,
                    pos.1 % shape.cols,
                    self.classes.name(),
                    key
                ))
            })?;
            tile_class.push(c);
        }
        let mut gains = vec![1f32; shape.len()];
        let approx_depth = shape.depth >> self.depth_levels;
        for t in 0..ty * tx {
            let (py, px) = ((t / tx) * n, (t % tx) * n);
            for z in 0..approx_depth {
                gains[(py * shape.cols + px) * shape.depth + z] = 0.0;
            }
        }
        let squared = self
            .matrices
            .iter()
            .map(|m| m.iter().map(|v| v * v).collect())
            .collect();
        let n2 = n * n;
        let transposed = self
            .matrices
            .iter()
            .map(|m| {
                let mut t = vec![0f32; n2 * n2];
                for u in 0..n2 {
                    for x in 0..n2 {
                        t[x * n2 + u] = m[u * n2 + x];
                    }
                }
                t
            })
            .collect();
        Ok(Arc::new(TilePlan {
            shape,
            name: self.name(),
            n,
            depth_levels: self.depth_levels,
            matrices: self.matrices.clone(),
            transposed,
            squared,
            tile_class,
            gains,
            keep: self.keep.min(n2),
        }))
    }
}

/// A [`TileBasis`] planned for one volume (and tile-grid origin).
#[derive(Debug)]
pub(crate) struct TilePlan {
    pub(crate) shape: VolumeShape,
    pub(crate) name: String,
    pub(crate) n: usize,
    pub(crate) depth_levels: usize,
    pub(crate) matrices: Vec<Vec<f32>>,
    pub(crate) transposed: Vec<Vec<f32>>,
    pub(crate) squared: Vec<Vec<f32>>,
    pub(crate) tile_class: Vec<usize>,
    pub(crate) gains: Vec<f32>,
    pub(crate) keep: usize,
}

/// Which product a tile pass computes.
#[derive(Clone, Copy)]
enum Pass {
    /// `c = P x`.
    Forward,
    /// `x = Pᵀ c`.
    Inverse,
    /// `w = (P∘P) v`.
    Squared,
}

impl TilePlan {
    /// Zero every atom beyond the `keep` leading ones of each tile (all depths): the projection
    /// on the leading atoms of a basis with `keep < N²`.
    fn keep_leading(&self, coeffs: &mut [f32]) {
        let n = self.n;
        if self.keep >= n * n {
            return;
        }
        let (cols, k) = (self.shape.cols, self.shape.depth);
        let tx = cols / n;
        for t in 0..self.tile_class.len() {
            let (py, px) = ((t / tx) * n, (t % tx) * n);
            for u in self.keep..n * n {
                let i = ((py + u / n) * cols + px + u % n) * k;
                coeffs[i..i + k].fill(0.0);
            }
        }
    }

    /// Apply the pass to every tile; `tmp` holds `2·N²·depth` values.
    fn tiles(&self, data: &mut [f32], pass: Pass, tmp: &mut [f32]) {
        let n = self.n;
        let n2 = n * n;
        let (cols, k) = (self.shape.cols, self.shape.depth);
        let tx = cols / n;
        let (src, dst) = tmp[..2 * n2 * k].split_at_mut(n2 * k);
        for (t, &class) in self.tile_class.iter().enumerate() {
            let (py, px) = ((t / tx) * n, (t % tx) * n);
            for a in 0..n {
                let base = ((py + a) * cols + px) * k;
                src[a * n * k..(a + 1) * n * k].copy_from_slice(&data[base..base + n * k]);
            }
            let p = match pass {
                Pass::Forward => &self.matrices[class],
                Pass::Inverse => &self.transposed[class],
                Pass::Squared => &self.squared[class],
            };
            if k == 16 {
                matmul::<16>(p, n2, src, dst);
            } else {
                matmul_any(p, n2, k, src, dst);
            }
            for a in 0..n {
                let base = ((py + a) * cols + px) * k;
                data[base..base + n * k].copy_from_slice(&dst[a * n * k..(a + 1) * n * k]);
            }
        }
    }
}

/// `dst[u] = Σ_x p[u][x] · src[x]`, each "value" a run of `K` depth samples; four output rows at
/// a time so that eight independent accumulators hide the FMA latency.
#[inline(always)]
fn matmul<const K: usize>(p: &[f32], n2: usize, src: &[f32], dst: &mut [f32]) {
    let mut u = 0;
    while u + 4 <= n2 {
        let mut acc = [[0f32; K]; 4];
        let rows = [
            &p[u * n2..(u + 1) * n2],
            &p[(u + 1) * n2..(u + 2) * n2],
            &p[(u + 2) * n2..(u + 3) * n2],
            &p[(u + 3) * n2..(u + 4) * n2],
        ];
        for (x, s) in src.chunks_exact(K).take(n2).enumerate() {
            for (r, a) in rows.iter().zip(acc.iter_mut()) {
                let c = r[x];
                for (o, v) in a.iter_mut().zip(s) {
                    *o += c * v;
                }
            }
        }
        for (i, a) in acc.iter().enumerate() {
            dst[(u + i) * K..(u + i + 1) * K].copy_from_slice(a);
        }
        u += 4;
    }
    if u < n2 {
        matmul_rows(p, n2, K, src, dst, u);
    }
}

/// [`matmul`] for any depth.
fn matmul_any(p: &[f32], n2: usize, k: usize, src: &[f32], dst: &mut [f32]) {
    matmul_rows(p, n2, k, src, dst, 0);
}

fn matmul_rows(p: &[f32], n2: usize, k: usize, src: &[f32], dst: &mut [f32], from: usize) {
    for u in from..n2 {
        let out = &mut dst[u * k..(u + 1) * k];
        out.fill(0.0);
        for (x, &c) in p[u * n2..(u + 1) * n2].iter().enumerate() {
            for (o, v) in out.iter_mut().zip(&src[x * k..(x + 1) * k]) {
                *o += c * v;
            }
        }
    }
}

/// The orthonormal multi-level Haar along the depth of a volume (forward or inverse), in the
/// packing of [`lifting_lines`].
pub(crate) fn haar_depth(
    data: &mut [f32],
    shape: VolumeShape,
    levels: usize,
    scratch: &mut [f32],
    forward: bool,
) {
    let (k, px) = (shape.depth, shape.rows * shape.cols);
    if forward {
        for l in 0..levels {
            lifting_lines((0.0, 0.0), data, k >> l, px, k, scratch, true);
        }
    } else {
        for l in (0..levels).rev() {
            lifting_lines((0.0, 0.0), data, k >> l, px, k, scratch, false);
        }
    }
}

/// The squared multi-level Haar along depth: the variance of the orthonormal Haar coefficients
/// of independent values with variances `v` (each approximation and detail pair gets the mean
/// of its two inputs' variances), in the packing of [`lifting_lines`].
pub(crate) fn haar_variance_lines(
    v: &mut [f32],
    depth: usize,
    levels: usize,
    pixels: usize,
    tmp: &mut [f32],
) {
    for l in 0..levels {
        let len = depth >> l;
        let m = len / 2;
        for p in 0..pixels {
            let line = &mut v[p * depth..p * depth + len];
            for o in 0..m {
                tmp[o] = 0.5 * (line[2 * o] + line[2 * o + 1]);
            }
            line[..m].copy_from_slice(&tmp[..m]);
            line[m..len].copy_from_slice(&tmp[..m]);
        }
    }
}

impl VolumeTransform for TilePlan {
    fn shape(&self) -> VolumeShape {
        self.shape
    }
    fn name(&self) -> &str {
        &self.name
    }
    fn forward_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>) {
        scratch.resize(self.scratch_len(), 0.0);
        self.tiles(data, Pass::Forward, scratch);
        haar_depth(data, self.shape, self.depth_levels, scratch, true);
    }
    fn inverse_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>) {
        scratch.resize(self.scratch_len(), 0.0);
        haar_depth(data, self.shape, self.depth_levels, scratch, false);
        self.tiles(data, Pass::Inverse, scratch);
    }
    fn noise_gains(&self) -> &[f32] {
        &self.gains
    }
    fn scratch_len(&self) -> usize {
        2 * self.n * self.n * self.shape.depth + 8
    }
    fn shrink(&self, coeffs: &mut [f32], noise: CoefficientNoise<'_>, alpha: f32) {
        crate::hard_threshold(coeffs, &self.gains, noise, alpha);
        self.keep_leading(coeffs);
    }
    fn shrink_with(
        &self,
        coeffs: &mut [f32],
        noise: CoefficientNoise<'_>,
        alpha: f32,
        kind: crate::Shrinkage,
    ) {
        crate::threshold(coeffs, &self.gains, noise, alpha, kind);
        self.keep_leading(coeffs);
    }
    fn wiener_with(&self, coeffs: &mut [f32], pilot: &[f32], noise: CoefficientNoise<'_>) {
        crate::wiener(coeffs, pilot, &self.gains, noise);
        self.keep_leading(coeffs);
    }
    fn coefficient_variance(
        &self,
        voxel_variance: &[f32],
        out: &mut [f32],
    ) -> Result<(), BasisError> {
        self.check_len(voxel_variance.len())?;
        self.check_len(out.len())?;
        out.copy_from_slice(voxel_variance);
        let mut tmp = vec![0f32; self.scratch_len()];
        self.tiles(out, Pass::Squared, &mut tmp);
        let (k, px) = (self.shape.depth, self.shape.rows * self.shape.cols);
        haar_variance_lines(out, k, self.depth_levels, px, &mut tmp);
        Ok(())
    }
}
