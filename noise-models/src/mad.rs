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

use ndarray::ArrayView2;

use crate::error::NoiseError;
use crate::plane::{haar_diagonal_of_frame, mad_of_band, require_size};

/// Global noise σ (e-) of a frame by `median(|HH|)/0.6745` on one orthonormal Haar level.
///
/// # Errors
/// [`NoiseError::FrameTooSmall`] for frames below 2×2, [`NoiseError::NonFinite`] on a NaN/inf
/// pixel.
pub fn mad_sigma(frame: ArrayView2<'_, f32>) -> Result<f64, NoiseError> {
    let (rows, cols) = frame.dim();
    require_size(rows, cols, 2)?;
    let band = haar_diagonal_of_frame(frame)?;
    Ok(mad_of_band(band))
}
