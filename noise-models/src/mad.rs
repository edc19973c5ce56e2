//! Donoho–Johnstone MAD estimator on the finest diagonal Haar band.
//!
//! One level of the orthonormal 2-D Haar transform is taken (an odd last row or column is
//! dropped); its diagonal band `HH = (a − b − c + d)/2` over each 2×2 block `[a b; c d]`
//! cancels constants and linear ramps in both directions and keeps the white-noise σ
//! unchanged. Then `σ = median(|HH|) / 0.6745`, the Gaussian MAD constant.
//!
//! Because it is a median, the estimate follows the noise of the *majority* of the 2×2
//! blocks: on a pyramid-WFS frame where about half the pixels are dark background it sits
//! close to the read noise and well below the in-pupil photon noise.
//!
//! # Integer-valued frames
//! On pure photon counts (integers, no read noise) `|HH|` only takes multiples of 0.5, so the
//! estimate is quantised in steps of `0.5/0.6745 ≈ 0.74` e-: flat Poisson λ = 10 gives
//! 2.965 (σ = 3.162) on almost every frame, and below ~1 e-/px, where most 2×2 blocks are
//! all zero, it jumps between 0 and 0.74 from frame to frame (λ = 0.2, σ = 0.45: mean 0.19
//! over 20 frames). With read noise of ≳ 0.5 e- the
//! coefficients are continuous and this does not arise; prefer the Chen or multilayer
//! estimators for noiseless-readout photon counts.

use ndarray::ArrayView2;

use crate::NoiseScratch;
use crate::error::NoiseError;
use crate::plane::{haar_diagonal_of_frame_into, mad_of_band_in_place, require_size};

/// Global noise σ (e-) of a frame by `median(|HH|)/0.6745` on one orthonormal Haar level.
///
/// # Errors
/// [`NoiseError::FrameTooSmall`] for frames below 2×2, [`NoiseError::NonFinite`] on a NaN/inf
/// pixel.
pub fn mad_sigma(frame: ArrayView2<'_, f32>) -> Result<f64, NoiseError> {
    mad_sigma_with(frame, &mut NoiseScratch::default())
}

/// [`mad_sigma`] with the reusable buffers of `scratch`: the same σ, bit for bit, and no heap
/// allocation once `scratch` has served a frame of this size.
///
/// # Errors
/// As [`mad_sigma`].
pub fn mad_sigma_with(
    frame: ArrayView2<'_, f32>,
    scratch: &mut NoiseScratch,
) -> Result<f64, NoiseError> {
    let (rows, cols) = frame.dim();
    require_size(rows, cols, 2)?;
    haar_diagonal_of_frame_into(frame, &mut scratch.band)?;
    Ok(mad_of_band_in_place(&mut scratch.band))
}
