//! A learned overcomplete dictionary (K-SVD) used inside the collaborative filter.
//!
//! The volume is transformed by an orthonormal Haar along depth only; then, in place of hard
//! thresholding ([`VolumeTransform::shrink`]), every N×N tile of every depth-coefficient slice is
//! sparse-coded over the dictionary with error-constrained OMP (Elad & Aharon 2006) and replaced by
//! its sparse approximation. The Haar along depth is orthonormal, so each tile slice carries white
//! noise of the input σ and the error target is `‖y − Dγ‖² ≤ N²·(C·σ)²` with
//! `C = α · 1.15 / 1.75`: the default α = 1.75 gives Elad & Aharon's C = 1.15, and α keeps its role
//! of a threshold in units of σ. With a per-coefficient noise the tile uses the mean variance of its
//! coefficients. At most N²/2 atoms are used per tile. As the approximation band of the other
//! bases, the tile mean of the depth-approximation slices is never shrunk: those slices are
//! coded mean-removed and get their mean back.

use std::sync::Arc;

use crate::learned::check_trained_frame;
use crate::learned::tile::haar_depth;
use crate::{Basis, BasisError, CoefficientNoise, VolumeShape, VolumeTransform, check_tile_volume};

/// Elad & Aharon's error factor at the default α = 1.75.
pub const ERROR_FACTOR_AT_DEFAULT_ALPHA: f32 = 1.15 / 1.75;

/// A dictionary of unit-norm atoms for N×N tiles.
#[derive(Clone, Debug, PartialEq)]
pub struct Dictionary {
    /// Name shown in results.
    pub label: String,
    /// Tile size N.
    pub block: usize,
    /// Frame geometry `(rows, cols)` it was trained for.
    pub frame: (usize, usize),
    /// Atoms, `[atoms][N²]` row-major, unit norm.
    pub atoms: Vec<f32>,
    /// Haar levels along depth.
    pub depth_levels: usize,
}

impl Dictionary {
    /// Number of atoms.
    pub fn n_atoms(&self) -> usize {
        self.atoms.len() / (self.block * self.block).max(1)
    }

    /// An OMP coder for this dictionary (precomputes the Gram matrix).
    pub fn coder(&self) -> Omp {
        Omp::new(&self.atoms, self.block * self.block)
    }
}

impl Basis for Dictionary {
    fn name(&self) -> String {
        format!("{}-haarx{}", self.label, self.depth_levels)
    }
    fn spatial_multiple(&self) -> usize {
        self.block
    }
    fn plan(&self, shape: VolumeShape) -> Result<Arc<dyn VolumeTransform>, BasisError> {
        let n = self.block;
        let name = self.name();
        check_trained_frame(&name, self.frame, shape)?;
        check_tile_volume(&name, shape, n, self.depth_levels)?;
        Ok(Arc::new(DictPlan {
            shape,
            name: self.name(),
            n,
            depth_levels: self.depth_levels,
            omp: self.coder(),
            gains: vec![1.0; shape.len()],
        }))
    }
}

/// Error-constrained orthogonal matching pursuit with an incrementally updated Cholesky factor of
/// the selected atoms' Gram matrix.
#[derive(Clone, Debug)]
pub struct Omp {
    dim: usize,
    n_atoms: usize,
    atoms: Vec<f32>,
    gram: Vec<f32>,
}

/// Work space of [`Omp::code`] (one per thread).
#[derive(Clone, Debug, Default)]
pub struct OmpScratch {
    corr0: Vec<f32>,
    corr: Vec<f32>,
    resid: Vec<f32>,
    chol: Vec<f32>,
    gamma: Vec<f32>,
    tmp: Vec<f32>,
    support: Vec<usize>,
}

impl OmpScratch {
    /// Atoms chosen by the last [`Omp::code`], in selection order.
    pub fn support(&self) -> &[usize] {
        &self.support
    }
    /// Their coefficients.
    pub fn gamma(&self) -> &[f32] {
        &self.gamma
    }
}

impl Omp {
    /// Coder for `atoms` (`[atoms][dim]`, unit norm).
    pub fn new(atoms: &[f32], dim: usize) -> Self {
        let n_atoms = atoms.len() / dim.max(1);
        let mut gram = vec![0f32; n_atoms * n_atoms];
        for i in 0..n_atoms {
            for j in 0..=i {
                let d: f32 = atoms[i * dim..(i + 1) * dim]
                    .iter()
                    .zip(&atoms[j * dim..(j + 1) * dim])
                    .map(|(a, b)| a * b)
                    .sum();
                gram[i * n_atoms + j] = d;
                gram[j * n_atoms + i] = d;
            }
        }
        Omp {
            dim,
            n_atoms,
            atoms: atoms.to_vec(),
            gram,
        }
    }

    /// Sparse-code `y` until `‖y − Dγ‖² ≤ max_err2` or `max_atoms` atoms; returns the support
    /// and coefficients (in `scratch.support`, `scratch.gamma`) and writes the approximation
    /// `Dγ` into `approx` (same length as `y`).
    pub fn code(
        &self,
        y: &[f32],
        max_err2: f32,
        max_atoms: usize,
        scratch: &mut OmpScratch,
        approx: &mut [f32],
    ) -> usize {
        let (dim, na) = (self.dim, self.n_atoms);
        approx.fill(0.0);
        scratch.support.clear();
        scratch.gamma.clear();
        let mut err: f32 = y.iter().map(|v| v * v).sum();
        if err <= max_err2 || max_atoms == 0 || na == 0 {
            return 0;
        }
        scratch.corr0.resize(na, 0.0);
        for (a, c) in scratch.corr0.iter_mut().enumerate() {
            *c = self.atoms[a * dim..(a + 1) * dim]
                .iter()
                .zip(y)
                .map(|(d, v)| d * v)
                .sum();
        }
        scratch.corr.clear();
        scratch.corr.extend_from_slice(&scratch.corr0);
        scratch.resid.clear();
        scratch.resid.extend_from_slice(y);
        let cap = max_atoms.min(dim).min(na);
        scratch.chol.clear();
        scratch.chol.resize(cap * cap, 0.0);
        scratch.tmp.resize(cap, 0.0);
        while scratch.support.len() < cap && err > max_err2 {
            // most correlated atom not yet selected
            let mut best = usize::MAX;
            let mut bv = -1f32;
            for (a, &c) in scratch.corr.iter().enumerate() {
                if c.abs() > bv && !scratch.support.contains(&a) {
                    bv = c.abs();
                    best = a;
                }
            }
            if best == usize::MAX || bv <= 1e-12 {
                break;
            }
            let s = scratch.support.len();
            // Cholesky update: L w = G[I, best]; new diagonal sqrt(1 − wᵀw)
            for i in 0..s {
                let mut acc = self.gram[scratch.support[i] * na + best];
                for j in 0..i {
                    acc -= scratch.chol[i * cap + j] * scratch.tmp[j];
                }
                scratch.tmp[i] = acc / scratch.chol[i * cap + i];
            }
            let ww: f32 = scratch.tmp[..s].iter().map(|v| v * v).sum();
            let diag = 1.0 - ww;
            if diag <= 1e-6 {
                break; // the atom is (numerically) in the span of the support
            }
            for j in 0..s {
                scratch.chol[s * cap + j] = scratch.tmp[j];
            }
            scratch.chol[s * cap + s] = diag.sqrt();
            scratch.support.push(best);
            let s = s + 1;
            // γ = (LLᵀ)⁻¹ Dᵀ_I y
            scratch.gamma.clear();
            scratch
                .gamma
                .extend(scratch.support.iter().map(|&a| scratch.corr0[a]));
            for i in 0..s {
                let mut acc = scratch.gamma[i];
                for j in 0..i {
                    acc -= scratch.chol[i * cap + j] * scratch.gamma[j];
                }
                scratch.gamma[i] = acc / scratch.chol[i * cap + i];
            }
            for i in (0..s).rev() {
                let mut acc = scratch.gamma[i];
                for j in i + 1..s {
                    acc -= scratch.chol[j * cap + i] * scratch.gamma[j];
                }
                scratch.gamma[i] = acc / scratch.chol[i * cap + i];
            }
            // residual and its correlations
            approx.fill(0.0);
            for (&a, &g) in scratch.support.iter().zip(&scratch.gamma) {
                for (o, d) in approx.iter_mut().zip(&self.atoms[a * dim..(a + 1) * dim]) {
                    *o += g * d;
                }
            }
            err = 0.0;
            for ((r, &v), &o) in scratch.resid.iter_mut().zip(y).zip(approx.iter()) {
                *r = v - o;
                err += *r * *r;
            }
            for (a, c) in scratch.corr.iter_mut().enumerate() {
                *c = self.atoms[a * dim..(a + 1) * dim]
                    .iter()
                    .zip(&scratch.resid)
                    .map(|(d, v)| d * v)
                    .sum();
            }
        }
        scratch.support.len()
    }
}

#[derive(Debug)]
struct DictPlan {
    shape: VolumeShape,
    name: String,
    n: usize,
    depth_levels: usize,
    omp: Omp,
    gains: Vec<f32>,
}

impl VolumeTransform for DictPlan {
    fn shape(&self) -> VolumeShape {
        self.shape
    }
    fn name(&self) -> &str {
        &self.name
    }
    fn forward_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>) {
        scratch.resize(self.scratch_len(), 0.0);
        haar_depth(data, self.shape, self.depth_levels, scratch, true);
    }
    fn inverse_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>) {
        scratch.resize(self.scratch_len(), 0.0);
        haar_depth(data, self.shape, self.depth_levels, scratch, false);
    }
    fn noise_gains(&self) -> &[f32] {
        &self.gains
    }
    fn scratch_len(&self) -> usize {
        self.shape.depth + 8
    }
    fn shrink(&self, coeffs: &mut [f32], noise: CoefficientNoise<'_>, alpha: f32) {
        let n = self.n;
        let n2 = n * n;
        let (cols, k) = (self.shape.cols, self.shape.depth);
        let tiles = (self.shape.rows / n) * (cols / n);
        let c = alpha * ERROR_FACTOR_AT_DEFAULT_ALPHA;
        let mut y = vec![0f32; n2];
        let mut approx = vec![0f32; n2];
        let mut scratch = OmpScratch::default();
        // offset of pixel x (row-major within the tile) from the tile's first voxel
        let offsets: Vec<usize> = (0..n2).map(|x| ((x / n) * cols + x % n) * k).collect();
        let approx_depth = k >> self.depth_levels;
        for t in 0..tiles {
            let base = ((t / (cols / n)) * n * cols + (t % (cols / n)) * n) * k;
            for z in 0..k {
                let idx = |x: usize| base + offsets[x] + z;
                for (x, v) in y.iter_mut().enumerate() {
                    *v = coeffs[idx(x)];
                }
                // the approximation band is never shrunk: at the depth-approximation slices the
                // tile mean is kept and only the mean-removed tile is coded
                let mean = if z < approx_depth {
                    let m = y.iter().sum::<f32>() / n2 as f32;
                    y.iter_mut().for_each(|v| *v -= m);
                    m
                } else {
                    0.0
                };
                let var = match noise {
                    CoefficientNoise::Uniform(s) => s * s,
                    CoefficientNoise::PerCoefficient(sd) => {
                        (0..n2).map(|x| sd[idx(x)].powi(2)).sum::<f32>() / n2 as f32
                    }
                };
                let max_err2 = n2 as f32 * c * c * var;
                self.omp
                    .code(&y, max_err2, n2 / 2, &mut scratch, &mut approx);
                for (x, &v) in approx.iter().enumerate() {
                    coeffs[idx(x)] = v + mean;
                }
            }
        }
    }
    fn coefficient_variance(
        &self,
        voxel_variance: &[f32],
        out: &mut [f32],
    ) -> Result<(), BasisError> {
        self.check_len(voxel_variance.len())?;
        self.check_len(out.len())?;
        out.copy_from_slice(voxel_variance);
        let (k, px) = (self.shape.depth, self.shape.rows * self.shape.cols);
        let mut tmp = vec![0f32; k];
        crate::learned::tile::haar_variance_lines(out, k, self.depth_levels, px, &mut tmp);
        Ok(())
    }
}
