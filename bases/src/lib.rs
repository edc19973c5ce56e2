//! # tetrad-bases
//!
//! Sparse 3D representations for tetrad's collaborative filter. A *basis* ([`Basis`]) is planned
//! for one volume shape into a [`VolumeTransform`]: an in-place linear analysis / synthesis of a
//! `[depth, rows, cols]` f32 volume (stored with depth contiguous, see [`VolumeShape`]) plus the exact noise gain of every coefficient (the standard
//! deviation a coefficient has when the input is unit white noise). The filter thresholds
//! coefficient `i` at `α·σ·gain[i]`; a gain of 0 marks coefficients that are never thresholded
//! (the final approximation band).
//!
//! Implementations:
//! - [`SeparableWavelet`]: separable, periodised, multi-level 3D DWT with Mallat packing; any of
//!   [`Wavelet::Haar`], [`Wavelet::Bior15`] (G-BM3D's default), [`Wavelet::Bior44`] (CDF 9/7) on
//!   the spatial axes and another wavelet along depth. Coefficients equal PyWavelets'
//!   `wavedecn(..., mode="periodization")` (checked against stored fixtures).
//! - [`TileDct`]: orthonormal 2D DCT-II on each N×N tile ⊗ Haar along depth.
//!
//! New bases (PCA, learned transforms) plug in by implementing [`Basis`] and
//! [`VolumeTransform`]; the filter only sees the traits.
//!
//! ```
//! use tetrad_bases::{Basis, BasisKind, VolumeShape};
//! let basis = BasisKind::Bior15.build(8, 3, 3);
//! let shape = VolumeShape { depth: 16, rows: 48, cols: 48 };
//! let plan = basis.plan(shape).unwrap();
//! let mut v: Vec<f32> = (0..shape.len()).map(|i| (i % 7) as f32).collect();
//! let orig = v.clone();
//! let mut scratch = Vec::new();
//! plan.forward(&mut v, &mut scratch).unwrap();
//! plan.inverse(&mut v, &mut scratch).unwrap();
//! assert!(v.iter().zip(&orig).all(|(a, b)| (a - b).abs() < 1e-4));
//! ```
#![warn(missing_docs)]

use std::fmt::Debug;
use std::str::FromStr;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

mod dct;
pub mod learned;
mod separable;
mod variance;
pub mod wavelet;

pub use dct::TileDct;
pub use learned::{BasisSpec, LearnedBasis};
pub use separable::{SeparablePlan, SeparableWavelet};
pub use wavelet::{AxisGains, FilterBank, Wavelet, axis_gains, wavedec_1d, waverec_1d};

/// Shape of a group volume: `depth` slices of `rows × cols`.
///
/// Storage is row-major `[row][col][depth]`: voxel `(z, y, x)` is at `(y·cols + x)·depth + z`, so
/// the `depth` values at one pixel (the K blocks of a group, or their coefficients) are
/// contiguous.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct VolumeShape {
    /// Number of slices (the group size K).
    pub depth: usize,
    /// Rows per slice.
    pub rows: usize,
    /// Columns per slice.
    pub cols: usize,
}

impl VolumeShape {
    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.depth * self.rows * self.cols
    }
    /// Whether the volume has no voxel.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// `[depth, rows, cols]`.
    pub fn dims(&self) -> [usize; 3] {
        [self.depth, self.rows, self.cols]
    }
}

impl std::fmt::Display for VolumeShape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}x{}x{}", self.depth, self.rows, self.cols)
    }
}

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum BasisError {
    /// The basis cannot be planned for this volume shape.
    #[error("basis {basis} cannot transform a {shape} volume: {reason}")]
    Shape {
        /// Basis name.
        basis: String,
        /// Requested shape.
        shape: VolumeShape,
        /// Why.
        reason: String,
    },
    /// A buffer passed to a transform has the wrong length.
    #[error("buffer of {got} values given to a transform planned for {expected} ({shape})")]
    BufferLength {
        /// Values expected.
        expected: usize,
        /// Values given.
        got: usize,
        /// Planned shape.
        shape: VolumeShape,
    },
    /// An unknown basis name.
    #[error(
        "unknown basis '{0}': expected one of bior1.5, bior4.4, haar, dct, pca:FILE.npz, dict:FILE.npz, kl:FILE.npz"
    )]
    UnknownBasis(String),
    /// A basis file cannot be read (corrupt, truncated, wrong format or version).
    #[error("basis file: {0}")]
    File(String),
    /// A basis does not fit the filter (block size, frame geometry, tile positions).
    #[error("basis mismatch: {0}")]
    Mismatch(String),
    /// Training parameters or training data that cannot give a basis (a sparsity out of
    /// range, too few tiles for a class).
    #[error("{0}")]
    Training(String),
    /// The transform does not offer this operation.
    #[error("basis {basis} does not support {what}")]
    Unsupported {
        /// Basis (plan) name.
        basis: String,
        /// The operation.
        what: String,
    },
}

/// The noise of each coefficient, as the filter hands it to [`VolumeTransform::shrink`].
#[derive(Clone, Copy, Debug)]
pub enum CoefficientNoise<'a> {
    /// White noise of standard deviation σ in the volume: coefficient `i` has
    /// `σ · noise_gains()[i]`.
    Uniform(f32),
    /// The standard deviation of every coefficient, in coefficient order (e.g. the square root of
    /// [`VolumeTransform::coefficient_variance`] for a per-pixel variance map).
    PerCoefficient(&'a [f32]),
}

/// Error unless `shape` can be cut into `n × n` tiles and its depth takes `depth_levels` Haar
/// levels (the tile bases: DCT, learned tile bases, dictionaries).
pub(crate) fn check_tile_volume(
    basis: &str,
    shape: VolumeShape,
    n: usize,
    depth_levels: usize,
) -> Result<(), BasisError> {
    let err = |reason: String| BasisError::Shape {
        basis: basis.to_string(),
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
    if depth_levels >= 32 || shape.depth == 0 || !shape.depth.is_multiple_of(1 << depth_levels) {
        return Err(err(format!(
            "depth {} is not a positive multiple of 2^{depth_levels}",
            shape.depth
        )));
    }
    Ok(())
}

/// Hard threshold: zero every coefficient with `|c| < α·σᵢ`, where `σᵢ` is the coefficient's
/// noise (see [`CoefficientNoise`]); coefficients with gain 0 are always kept.
pub fn hard_threshold(coeffs: &mut [f32], gains: &[f32], noise: CoefficientNoise<'_>, alpha: f32) {
    match noise {
        CoefficientNoise::Uniform(sigma) => {
            let thr = alpha * sigma;
            for (v, g) in coeffs.iter_mut().zip(gains) {
                if v.abs() < thr * g {
                    *v = 0.0;
                }
            }
        }
        CoefficientNoise::PerCoefficient(sd) => {
            for ((v, g), s) in coeffs.iter_mut().zip(gains).zip(sd) {
                if *g != 0.0 && v.abs() < alpha * s {
                    *v = 0.0;
                }
            }
        }
    }
}

/// How the coefficients are shrunk at the threshold `t = α·σᵢ` ([`threshold`]): `hard` keeps
/// every coefficient at or above it unchanged and zeroes the others (the paper's filter); `soft`
/// also moves the kept ones towards 0 by `t` (`sign(c)·(|c| − t)`); `garrote` (the non-negative
/// garrote) by `t²/c` (`c − t²/c`), between the two: close to `soft` near the threshold and to
/// `hard` far above it. All three zero the coefficients below the threshold (soft and garrote
/// also take one exactly at it to 0), and at α = 0 all three are the identity.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Shrinkage {
    /// Keep or kill (the paper).
    #[default]
    Hard,
    /// Keep and shrink by the threshold.
    Soft,
    /// The non-negative garrote.
    Garrote,
}

impl Shrinkage {
    /// The default (`hard`).
    pub fn is_hard(&self) -> bool {
        *self == Shrinkage::Hard
    }

    /// The name in configs.
    pub fn name(&self) -> &'static str {
        match self {
            Shrinkage::Hard => "hard",
            Shrinkage::Soft => "soft",
            Shrinkage::Garrote => "garrote",
        }
    }
}

impl std::fmt::Display for Shrinkage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Shrinkage {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "hard" => Ok(Shrinkage::Hard),
            "soft" => Ok(Shrinkage::Soft),
            "garrote" => Ok(Shrinkage::Garrote),
            other => Err(format!("unknown shrinkage '{other}' (hard, soft, garrote)")),
        }
    }
}

/// One coefficient shrunk at threshold `t` (`t ≥ 0`) as `kind` says.
#[inline(always)]
fn shrink_one(v: f32, t: f32, kind: Shrinkage) -> f32 {
    if v.abs() < t {
        return 0.0;
    }
    match kind {
        Shrinkage::Hard => v,
        Shrinkage::Soft => v - t.copysign(v),
        Shrinkage::Garrote => {
            if v == 0.0 {
                0.0
            } else {
                v - t * t / v
            }
        }
    }
}

/// Shrink every coefficient at `t = α·σᵢ` ([`Shrinkage`]); `σᵢ` as in [`hard_threshold`],
/// coefficients with gain 0 always kept. `Shrinkage::Hard` is [`hard_threshold`] itself.
pub fn threshold(
    coeffs: &mut [f32],
    gains: &[f32],
    noise: CoefficientNoise<'_>,
    alpha: f32,
    kind: Shrinkage,
) {
    if kind == Shrinkage::Hard {
        return hard_threshold(coeffs, gains, noise, alpha);
    }
    match noise {
        CoefficientNoise::Uniform(sigma) => {
            let thr = alpha * sigma;
            for (v, g) in coeffs.iter_mut().zip(gains) {
                *v = shrink_one(*v, thr * g, kind);
            }
        }
        CoefficientNoise::PerCoefficient(sd) => {
            for ((v, g), s) in coeffs.iter_mut().zip(gains).zip(sd) {
                if *g != 0.0 {
                    *v = shrink_one(*v, alpha * s, kind);
                }
            }
        }
    }
}

/// BM3D's Wiener shrinkage (its second stage): every coefficient multiplied by
/// `wᵢ = pᵢ² / (pᵢ² + σᵢ²)`, with `pᵢ` the same coefficient of the pilot (a first-stage
/// estimate, transformed like the data) and `σᵢ` its noise as in [`hard_threshold`] (α = 1);
/// coefficients with gain 0 are always kept. Where the pilot is zero the coefficient is zeroed,
/// and where the noise vanishes it is kept: with the hard-thresholded data as pilot and a
/// vanishing σ, the Wiener shrinkage is the hard threshold.
pub fn wiener(coeffs: &mut [f32], pilot: &[f32], gains: &[f32], noise: CoefficientNoise<'_>) {
    let weight = |v: &mut f32, p: f32, s: f32| {
        let p2 = p * p;
        let d = p2 + s * s;
        *v = if d > 0.0 { *v * (p2 / d) } else { 0.0 };
    };
    match noise {
        CoefficientNoise::Uniform(sigma) => {
            for ((v, &p), &g) in coeffs.iter_mut().zip(pilot).zip(gains) {
                if g != 0.0 {
                    weight(v, p, sigma * g);
                }
            }
        }
        CoefficientNoise::PerCoefficient(sd) => {
            for (((v, &p), &g), &s) in coeffs.iter_mut().zip(pilot).zip(gains).zip(sd) {
                if g != 0.0 {
                    weight(v, p, s);
                }
            }
        }
    }
}

/// Undo the depth Haar step of [`VolumeTransform::leading_depth_haar`] on every run of `k`
/// values (nothing for an odd `k`, which has no such step).
pub(crate) fn undo_depth_haar(data: &mut [f32], k: usize) {
    wavelet::haar_runs(data, k, false);
}

/// The depth Haar step of [`VolumeTransform::leading_depth_haar`] on every run of `k` values
/// (nothing for an odd `k`).
pub(crate) fn apply_depth_haar(data: &mut [f32], k: usize) {
    wavelet::haar_runs(data, k, true);
}

/// A linear transform of one volume shape. Object safe; every method takes `&self`, so one plan is
/// shared by all threads (each brings its own scratch).
pub trait VolumeTransform: Send + Sync + Debug {
    /// The shape this transform was planned for.
    fn shape(&self) -> VolumeShape;
    /// Human-readable name, e.g. `bior1.5x3-haarx3`.
    fn name(&self) -> &str;
    /// In-place analysis; `data.len()` must equal `shape().len()` (not checked).
    fn forward_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>);
    /// In-place synthesis, the exact inverse of [`VolumeTransform::forward_unchecked`].
    fn inverse_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>);
    /// Noise standard deviation of each coefficient for unit white noise in the input, in
    /// coefficient order; 0 for coefficients that must never be thresholded.
    fn noise_gains(&self) -> &[f32];

    /// Whether the analysis begins with one orthonormal Haar level along the whole depth axis:
    /// at every pixel the values `a`, `b` at depths `2o`, `2o + 1` become `h·(a + b)` at depth
    /// `o` and `h·(a − b)` at depth `depth/2 + o` (`h = 1/√2`, in f32: the sum or difference,
    /// then the product). A caller that builds the volume can apply that step as it writes it
    /// and call [`VolumeTransform::forward_after_depth_haar_unchecked`]. Default: false.
    fn leading_depth_haar(&self) -> bool {
        false
    }

    /// [`VolumeTransform::forward_unchecked`] of a volume whose depth runs already went through
    /// the Haar step of [`VolumeTransform::leading_depth_haar`]. The default, for transforms
    /// that do not start with that step, undoes it and runs the whole analysis.
    fn forward_after_depth_haar_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>) {
        undo_depth_haar(data, self.shape().depth);
        self.forward_unchecked(data, scratch);
    }

    /// [`VolumeTransform::inverse_unchecked`] without its last step, the inverse of the Haar
    /// step of [`VolumeTransform::leading_depth_haar`]: the result is the synthesised volume
    /// with that Haar step applied to every depth run (the caller undoes it as it reads the
    /// runs). The default, for transforms without that step, synthesises and applies it.
    fn inverse_before_depth_haar_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>) {
        self.inverse_unchecked(data, scratch);
        apply_depth_haar(data, self.shape().depth);
    }

    /// Shrink the coefficients of a forward-transformed volume in place, given their noise and the
    /// threshold factor α. The default is the hard threshold of [`hard_threshold`]; a learned
    /// dictionary overrides it with sparse coding to the noise level.
    fn shrink(&self, coeffs: &mut [f32], noise: CoefficientNoise<'_>, alpha: f32) {
        hard_threshold(coeffs, self.noise_gains(), noise, alpha);
    }

    /// [`VolumeTransform::shrink`] with the shrinkage `kind`: `hard` is `shrink` itself; the
    /// default for the others is [`threshold`] on the transform's noise gains. A learned
    /// dictionary codes sparsely instead of thresholding and supports `hard` only (the filter's
    /// config refuses the others with it).
    fn shrink_with(
        &self,
        coeffs: &mut [f32],
        noise: CoefficientNoise<'_>,
        alpha: f32,
        kind: Shrinkage,
    ) {
        match kind {
            Shrinkage::Hard => self.shrink(coeffs, noise, alpha),
            other => threshold(coeffs, self.noise_gains(), noise, alpha, other),
        }
    }

    /// BM3D's Wiener shrinkage of the coefficients with the pilot's coefficients `pilot` (same
    /// transform, same length) and the coefficients' noise: [`wiener`] on the transform's noise
    /// gains by default. A learned dictionary codes sparsely and has no Wiener stage (the
    /// filter's config refuses it).
    fn wiener_with(&self, coeffs: &mut [f32], pilot: &[f32], noise: CoefficientNoise<'_>) {
        wiener(coeffs, pilot, self.noise_gains(), noise);
    }

    /// Exact noise variance of every coefficient when the voxels carry independent noise of
    /// variance `voxel_variance` (volume order): `out[i] = Σⱼ Tᵢⱼ² · v[j]` for the analysis
    /// matrix `T`. Both slices have the volume's length. With a constant `v = σ²` this is
    /// `σ² · gain[i]²`.
    ///
    /// # Errors
    /// [`BasisError::Unsupported`] for a transform that does not implement it (the default), and
    /// [`BasisError::BufferLength`] for slices of the wrong length.
    fn coefficient_variance(
        &self,
        voxel_variance: &[f32],
        out: &mut [f32],
    ) -> Result<(), BasisError> {
        let _ = (voxel_variance, out);
        Err(BasisError::Unsupported {
            basis: self.name().to_string(),
            what: "per-coefficient variance propagation".into(),
        })
    }

    /// Scratch values the transforms use (a caller that keeps a scratch buffer of this length
    /// avoids any allocation or zeroing in [`VolumeTransform::forward_unchecked`] and
    /// [`VolumeTransform::inverse_unchecked`]).
    fn scratch_len(&self) -> usize {
        self.shape().len() + 8
    }

    /// Checked in-place analysis.
    fn forward(&self, data: &mut [f32], scratch: &mut Vec<f32>) -> Result<(), BasisError> {
        self.check_len(data.len())?;
        self.forward_unchecked(data, scratch);
        Ok(())
    }
    /// Checked in-place synthesis.
    fn inverse(&self, data: &mut [f32], scratch: &mut Vec<f32>) -> Result<(), BasisError> {
        self.check_len(data.len())?;
        self.inverse_unchecked(data, scratch);
        Ok(())
    }
    /// Error unless `len` is the planned volume size.
    fn check_len(&self, len: usize) -> Result<(), BasisError> {
        let shape = self.shape();
        if len != shape.len() {
            return Err(BasisError::BufferLength {
                expected: shape.len(),
                got: len,
                shape,
            });
        }
        Ok(())
    }
}

/// A basis: something that can be planned for a volume shape.
pub trait Basis: Send + Sync + Debug {
    /// Name including its parameters.
    fn name(&self) -> String;
    /// Frame rows and columns must be multiples of this (the filter pads frames to it).
    fn spatial_multiple(&self) -> usize;
    /// Plan the transform for `shape`.
    fn plan(&self, shape: VolumeShape) -> Result<Arc<dyn VolumeTransform>, BasisError>;
    /// Plan the transform for a volume whose pixel `(0, 0)` sits at frame pixel `origin`
    /// (row, col): the filter's frame translations move the tile grid, and a position-aware
    /// basis (one trained per tile position of the pupil geometry) needs to know where each
    /// tile lies. Position-independent bases ignore `origin` (the default).
    fn plan_at(
        &self,
        shape: VolumeShape,
        origin: (usize, usize),
    ) -> Result<Arc<dyn VolumeTransform>, BasisError> {
        let _ = origin;
        self.plan(shape)
    }
}

/// The built-in bases, as named in configs and on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
pub enum BasisKind {
    /// bior1.5 on rows and columns × Haar along depth (G-BM3D's and the paper's default).
    #[default]
    #[serde(rename = "bior1.5")]
    Bior15,
    /// bior4.4 (CDF 9/7) on rows and columns × Haar along depth.
    #[serde(rename = "bior4.4")]
    Bior44,
    /// Haar on all three axes (orthonormal).
    #[serde(rename = "haar")]
    Haar,
    /// 2D DCT on each N×N tile × Haar along depth (orthonormal).
    #[serde(rename = "dct")]
    Dct,
}

impl BasisKind {
    /// Config / CLI name.
    pub fn name(self) -> &'static str {
        match self {
            BasisKind::Bior15 => "bior1.5",
            BasisKind::Bior44 => "bior4.4",
            BasisKind::Haar => "haar",
            BasisKind::Dct => "dct",
        }
    }

    /// Build the basis for block size `block`, `levels` spatial levels (wavelets) and
    /// `depth_levels` Haar levels along depth.
    pub fn build(self, block: usize, levels: usize, depth_levels: usize) -> Arc<dyn Basis> {
        match self {
            BasisKind::Bior15 => {
                Arc::new(SeparableWavelet::new(Wavelet::Bior15, levels, depth_levels))
            }
            BasisKind::Bior44 => {
                Arc::new(SeparableWavelet::new(Wavelet::Bior44, levels, depth_levels))
            }
            BasisKind::Haar => Arc::new(SeparableWavelet::new(Wavelet::Haar, levels, depth_levels)),
            BasisKind::Dct => Arc::new(TileDct {
                block,
                depth_levels,
            }),
        }
    }
}

impl FromStr for BasisKind {
    type Err = BasisError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "bior1.5" => Ok(BasisKind::Bior15),
            "bior4.4" => Ok(BasisKind::Bior44),
            "haar" => Ok(BasisKind::Haar),
            "dct" => Ok(BasisKind::Dct),
            other => Err(BasisError::UnknownBasis(other.to_string())),
        }
    }
}

#[cfg(test)]
mod shrinkage_tests {
    use super::*;

    #[test]
    fn soft_and_garrote_zero_what_hard_zeroes_and_reduce_to_it() {
        let c: Vec<f32> = vec![-3.0, -1.25, -0.5, 0.0, 0.4, 0.9, 1.5, 2.5, 10.0, 100.0];
        let gains = vec![1.0f32; c.len()];
        let run = |kind, alpha: f32| {
            let mut v = c.clone();
            threshold(&mut v, &gains, CoefficientNoise::Uniform(1.0), alpha, kind);
            v
        };
        let hard = run(Shrinkage::Hard, 1.0);
        let mut plain = c.clone();
        hard_threshold(&mut plain, &gains, CoefficientNoise::Uniform(1.0), 1.0);
        assert_eq!(hard, plain);
        for kind in [Shrinkage::Soft, Shrinkage::Garrote] {
            let v = run(kind, 1.0);
            for i in 0..c.len() {
                // the same coefficients are zeroed
                assert_eq!(v[i] == 0.0, hard[i] == 0.0, "{kind}: {v:?} vs {hard:?}");
                // kept ones move towards 0 and keep their sign, by at most the threshold
                if hard[i] != 0.0 {
                    assert!(
                        v[i].abs() <= c[i].abs() && v[i].signum() == c[i].signum() || v[i] == 0.0
                    );
                    assert!(c[i].abs() - v[i].abs() <= 1.0 + 1e-6);
                }
            }
            // at α = 0 every shrinkage is the identity, bit for bit
            assert_eq!(run(kind, 0.0), c);
        }
        let soft = run(Shrinkage::Soft, 1.0);
        assert_eq!((soft[0], soft[7], soft[9]), (-2.0, 1.5, 99.0));
        // the garrote tends to hard far above the threshold and is between soft and hard
        let g = run(Shrinkage::Garrote, 1.0);
        assert!((g[9] - 100.0).abs() < 0.011 && (g[7] - 2.1).abs() < 1e-6);
        assert!(g[7] > soft[7] && g[7] < hard[7]);
        // per-coefficient noise: a gain of 0 keeps the coefficient
        let mut v = vec![0.5f32, 0.5];
        threshold(
            &mut v,
            &[0.0, 1.0],
            CoefficientNoise::PerCoefficient(&[1.0, 0.25]),
            1.0,
            Shrinkage::Soft,
        );
        assert_eq!(v, vec![0.5, 0.25]);
        assert_eq!("garrote".parse::<Shrinkage>(), Ok(Shrinkage::Garrote));
        assert!(
            "wiener"
                .parse::<Shrinkage>()
                .unwrap_err()
                .contains("hard, soft, garrote")
        );
    }

    #[test]
    fn wiener_with_the_hard_estimate_as_pilot_and_vanishing_noise_is_the_hard_threshold() {
        let c: Vec<f32> = vec![-3.0, -1.25, -0.5, 0.0, 0.4, 0.9, 1.5, 2.5, 10.0, 100.0];
        let gains = vec![1.0f32; c.len()];
        let mut hard = c.clone();
        hard_threshold(&mut hard, &gains, CoefficientNoise::Uniform(1.0), 1.0);
        let mut v = c.clone();
        wiener(&mut v, &hard, &gains, CoefficientNoise::Uniform(1e-6));
        for (a, b) in v.iter().zip(&hard) {
            assert!((a - b).abs() <= 1e-6 * b.abs(), "{v:?} vs {hard:?}");
        }
        // the weight p²/(p² + σ²): a pilot at the noise level halves the coefficient; the
        // per-coefficient σ and a gain of 0 (kept) as in the thresholds
        let mut v = vec![2.0f32, 2.0, 2.0];
        wiener(
            &mut v,
            &[1.0, 3.0, 0.0],
            &[1.0, 1.0, 1.0],
            CoefficientNoise::Uniform(1.0),
        );
        assert_eq!(v, vec![1.0, 2.0 * 0.9, 0.0]);
        let mut v = vec![2.0f32, 2.0];
        wiener(
            &mut v,
            &[1.0, 1.0],
            &[0.0, 1.0],
            CoefficientNoise::PerCoefficient(&[5.0, 2.0]),
        );
        assert_eq!(v, vec![2.0, 2.0 * 0.2]);
    }
}
