//! The paper's "adaptive multilayer wavelet + PCA" noise estimator, in our documented reading.
//!
//! # Algorithm (as implemented)
//! With `A_0` the frame and `L = levels`, for `j = 1..=L`:
//!
//! * stop adding layers as soon as `A_{j−1}` is smaller than 4×4;
//! * one orthonormal Haar level on `A_{j−1}` gives the approximation `A_j` (white-noise σ is
//!   preserved because the transform is orthonormal) and the diagonal band `HH_j`;
//! * `p_j = chen_sigma(A_{j−1}, patch_j)`, with
//!   `patch_j = min(patch, max(2, min(rows_j, cols_j) / 6))` and `rows_j × cols_j` the size of
//!   `A_{j−1}` (the patch shrinks with the layer so that there are enough patch positions);
//! * `m_j = median(|HH_j|) / 0.6745`.
//!
//! Layer selection: layer 1 is always kept; layer `j ≥ 2` is kept while
//! `m_{j−1} / m_j ≥ 0.6745`, and the first layer that fails is dropped together with every
//! deeper one. When `m_j = 0` the ratio counts as passing only if `m_{j−1} = 0` as well.
//! Then `σ² = mean(p_j²)` over the kept layers. Finally, if `m_1 < 0.6745 · σ` the
//! multilayer value is distrusted and `σ = p_1` ("PCA alone") is returned, with
//! [`MultilayerReport::fell_back_to_pca`] set.
//!
//! # Reading of the paper
//! The paper states that a layer is discarded once the attenuation between adjacent layers
//! crosses "the 0.6745 criterion" and that PCA alone is used otherwise; it does not spell out
//! the ratio's direction nor the fallback test. The choices above are ours. Note that 0.6745
//! is the Gaussian MAD constant (`median|X| = 0.6745σ`) **reused as an attenuation
//! threshold**; it has no derivation as such. For white noise `m_j ≈ σ` on every layer (the
//! ratio is ≈ 1 and every layer is kept); image structure leaks into the detail bands of the
//! coarser layers, `m_j` grows, the ratio drops and those layers are cut off.
//!
//! # Observed behaviour
//! On white noise it is within 2% (bias) of the truth, with a spread of 3% on 48×48 and 1.5%
//! on 128×128. On the 48×48 four-pupil test frame the 24×24 second layer usually passes the
//! ratio test while its PCA level already contains some pupil-edge structure, so the result is
//! 5–10% above Chen's single-layer value (flux 5 e-: 2.16 vs 2.05); at high flux (30 e-) the
//! fallback to `p_1` is taken and it equals Chen's. See `tests/survey.rs`.

use ndarray::ArrayView2;
use serde::{Deserialize, Serialize};

use crate::NoiseScratch;
use crate::chen::{DEFAULT_PATCH, check_patch, chen_sigma_plane_with};
use crate::error::NoiseError;
use crate::plane::{MAD_CONSTANT, mad_of_band_in_place, require_size};

/// Smallest layer (rows and columns) on which a Haar + PCA layer is still computed.
pub const MIN_LAYER_SIZE: usize = 4;

/// Parameters of [`multilayer_sigma`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MultilayerParams {
    /// Maximum number of wavelet layers (default 3, at least 1).
    pub levels: usize,
    /// Patch side of the PCA on the first layer (default 8); deeper layers use smaller patches.
    pub patch: usize,
}

impl Default for MultilayerParams {
    fn default() -> Self {
        Self {
            levels: 3,
            patch: DEFAULT_PATCH,
        }
    }
}

impl MultilayerParams {
    /// Check the parameters without running an estimate.
    ///
    /// # Errors
    /// [`NoiseError::InvalidParameter`] when `levels` is 0 or `patch` is outside
    /// `1..=`[`MAX_PATCH`](crate::chen::MAX_PATCH).
    pub fn validate(&self) -> Result<(), NoiseError> {
        if self.levels == 0 {
            return Err(NoiseError::InvalidParameter {
                name: "levels",
                reason: "must be at least 1".to_owned(),
            });
        }
        check_patch(self.patch)
    }
}

/// Everything the multilayer estimator computed, for diagnostics.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MultilayerReport {
    /// The final noise estimate σ (e-).
    pub sigma: f64,
    /// `p_j`: Chen PCA σ of each computed layer's input `A_{j−1}` (index 0 is layer 1).
    pub pca_per_layer: Vec<f64>,
    /// `m_j`: `median(|HH_j|)/0.6745` of each computed layer.
    pub mad_per_layer: Vec<f64>,
    /// Number of leading layers that entered `σ² = mean(p_j²)` (at least 1).
    pub layers_kept: usize,
    /// Whether `m_1 < 0.6745 σ` triggered the fallback `σ = p_1`.
    pub fell_back_to_pca: bool,
}

/// Global noise σ (e-) of a frame by the multilayer wavelet + PCA estimator (see the
/// [module docs](self)), with the per-layer quantities.
///
/// # Errors
/// [`NoiseError::InvalidParameter`] on bad `params`, [`NoiseError::FrameTooSmall`] for frames
/// below 4×4, [`NoiseError::NonFinite`] on a NaN/inf pixel.
pub fn multilayer_sigma(
    frame: ArrayView2<'_, f32>,
    params: &MultilayerParams,
) -> Result<MultilayerReport, NoiseError> {
    let mut scratch = NoiseScratch::default();
    let outcome = multilayer_run(frame, params, &mut scratch)?;
    Ok(MultilayerReport {
        sigma: outcome.sigma,
        pca_per_layer: std::mem::take(&mut scratch.pca),
        mad_per_layer: std::mem::take(&mut scratch.mad),
        layers_kept: outcome.layers_kept,
        fell_back_to_pca: outcome.fell_back_to_pca,
    })
}

/// [`multilayer_sigma`]'s σ ([`MultilayerReport::sigma`]) with the reusable buffers of
/// `scratch`: the same value, bit for bit, and no heap allocation once `scratch` has served a
/// frame of this size with these parameters.
///
/// # Errors
/// As [`multilayer_sigma`].
pub fn multilayer_sigma_with(
    frame: ArrayView2<'_, f32>,
    params: &MultilayerParams,
    scratch: &mut NoiseScratch,
) -> Result<f64, NoiseError> {
    Ok(multilayer_run(frame, params, scratch)?.sigma)
}

/// The scalar results of one multilayer estimate (the per-layer values are left in the
/// scratch's `pca` and `mad`).
struct Outcome {
    sigma: f64,
    layers_kept: usize,
    fell_back_to_pca: bool,
}

/// The multilayer estimator on the buffers of `scratch`.
fn multilayer_run(
    frame: ArrayView2<'_, f32>,
    params: &MultilayerParams,
    scratch: &mut NoiseScratch,
) -> Result<Outcome, NoiseError> {
    params.validate()?;
    let (rows, cols) = frame.dim();
    require_size(rows, cols, MIN_LAYER_SIZE)?;
    let NoiseScratch {
        plane,
        next,
        band,
        chen,
        pca: pca_per_layer,
        mad: mad_per_layer,
    } = scratch;
    plane.fill_from_frame(frame)?;

    // (at most one layer per halving of the frame: no larger reservation is ever needed)
    let layers = params.levels.min(usize::BITS as usize);
    for per_layer in [&mut *pca_per_layer, &mut *mad_per_layer] {
        per_layer.clear();
        per_layer.reserve(layers);
    }
    for layer in 0..params.levels {
        // the layers alternate between the two planes (which keep their buffers: `plane` the
        // frame-sized one, as the other estimators expect)
        let (current, next) = if layer % 2 == 0 {
            (&*plane, &mut *next)
        } else {
            (&*next, &mut *plane)
        };
        if current.rows < MIN_LAYER_SIZE || current.cols < MIN_LAYER_SIZE {
            break;
        }
        let side = current.rows.min(current.cols);
        let patch = params.patch.min((side / 6).max(2));
        pca_per_layer.push(chen_sigma_plane_with(current, patch, chen)?);
        current.haar_level_into(next, band);
        mad_per_layer.push(mad_of_band_in_place(band));
    }

    let layers_kept = kept_layers(mad_per_layer);
    let mean_sq = pca_per_layer[..layers_kept]
        .iter()
        .map(|p| p * p)
        .sum::<f64>()
        / layers_kept as f64;
    let mut sigma = mean_sq.sqrt();
    let mut fell_back_to_pca = false;
    if mad_per_layer[0] < MAD_CONSTANT * sigma {
        sigma = pca_per_layer[0];
        fell_back_to_pca = true;
    }
    Ok(Outcome {
        sigma,
        layers_kept,
        fell_back_to_pca,
    })
}

/// Number of leading layers that pass the adjacent-layer attenuation test (at least 1).
fn kept_layers(mad: &[f64]) -> usize {
    let mut kept = 1;
    for pair in mad.windows(2) {
        let (prev, next) = (pair[0], pair[1]);
        let passes = if next == 0.0 {
            prev == 0.0
        } else {
            prev / next >= MAD_CONSTANT
        };
        if !passes {
            break;
        }
        kept += 1;
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layer_selection_rule() {
        assert_eq!(kept_layers(&[1.0]), 1);
        assert_eq!(kept_layers(&[1.0, 1.0, 1.0]), 3);
        // 1.0 / 1.6 = 0.625 < 0.6745: layer 2 and everything below is dropped.
        assert_eq!(kept_layers(&[1.0, 1.6, 1.0]), 1);
        assert_eq!(kept_layers(&[1.0, 1.2, 3.0]), 2);
        assert_eq!(kept_layers(&[0.0, 0.0, 0.0]), 3);
        assert_eq!(kept_layers(&[1.0, 0.0]), 1);
        assert_eq!(kept_layers(&[0.0, 1.0]), 1);
    }

    #[test]
    fn params_validation() {
        assert!(MultilayerParams::default().validate().is_ok());
        let bad = MultilayerParams {
            levels: 0,
            patch: 8,
        };
        assert!(matches!(
            bad.validate(),
            Err(NoiseError::InvalidParameter { name: "levels", .. })
        ));
        let bad = MultilayerParams {
            levels: 3,
            patch: 0,
        };
        assert!(matches!(
            bad.validate(),
            Err(NoiseError::InvalidParameter { name: "patch", .. })
        ));
    }
}
