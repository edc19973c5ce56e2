//! Noise models for pyramid wavefront sensor frames.
//!
//! A frame is a 2-D `f32` array `[row, col]` in electrons. The denoiser thresholds at `α·σ`,
//! with `σ` estimated per frame by one of the [`NoiseModel`]s here:
//!
//! | model | name | method |
//! | --- | --- | --- |
//! | [`Mad`] | `"mad"` | Donoho–Johnstone: `median(|HH|)/0.6745` on one Haar level ([`mad_sigma`]) |
//! | [`ChenPca`] | `"chen"` | Chen, Zhu & Heng (ICCV 2015) patch PCA, periodic patches ([`chen_sigma`]) |
//! | [`Multilayer`] | `"paper"` | the paper's multilayer wavelet + PCA estimator ([`multilayer_sigma`]) |
//! | [`FixedSigma`] | `"fixed"` | a known σ, e.g. a calibrated read noise |
//!
//! Per-pixel models (σ maps that follow the signal, see the [`map`] docs for the formula and
//! the pilot):
//!
//! | model | name | method |
//! | --- | --- | --- |
//! | [`PhotonReadMap`] | `"map"` | `v = g·F·(max(ŝ, 0) + dark + background) + RON² (+ Δ²/12)` on a smoothed pilot ŝ |
//! | [`PoissonGaussianFit`] | `"fit"` | blind per-frame fit of `v = a·mean + b` ([`fit`]) |
//!
//! and the variance-stabilising route: the generalised Anscombe transform with its exact
//! unbiased inverse ([`gat`], validity range documented there).
//!
//! The global estimators return a constant σ map; all are deterministic, allocation-light,
//! and return a typed [`NoiseError`] instead of panicking: non-finite pixels are reported with
//! their row and column, frames too small for an estimator are rejected, frames with negative
//! values are valid and an all-zero frame gives `σ = 0`.
//!
//! For streams of frames, [`mad_sigma_with`], [`chen_sigma_with`], [`multilayer_sigma_with`]
//! and [`NoiseModel::global_sigma_with`] take a caller-owned [`NoiseScratch`]: the same σ bit
//! for bit, with no heap allocation per frame once the scratch has seen the frame size.
//!
//! [`EstimatorKind`] is the serde-friendly configuration enum (`"paper" | "chen" | "mad"`).

#![warn(missing_docs)]

pub mod chen;
pub mod error;
pub mod fit;
pub mod gat;
pub mod linalg;
pub mod mad;
pub mod map;
pub mod multilayer;
mod plane;
mod scratch;

use std::fmt;
use std::str::FromStr;

use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};

pub use chen::{chen_sigma, chen_sigma_with};
pub use error::NoiseError;
pub use fit::{PgFit, PoissonGaussianFit};
pub use gat::{Gat, GatInverse};
pub use mad::{mad_sigma, mad_sigma_with};
pub use map::{DetectorNoise, PhotonReadMap, rounded_normal_variance, smooth_masked};
pub use multilayer::{MultilayerParams, MultilayerReport, multilayer_sigma, multilayer_sigma_with};
pub use scratch::NoiseScratch;

/// A per-frame noise estimator.
pub trait NoiseModel: Send + Sync + fmt::Debug {
    /// Short name, e.g. "mad", "chen", "paper", "fixed".
    fn name(&self) -> &str;
    /// Estimate the noise of one frame, returning σ per pixel.
    ///
    /// # Errors
    /// A [`NoiseError`] when the frame has a non-finite pixel, is too small for the estimator,
    /// or the model's parameters are invalid.
    fn estimate(&self, frame: ArrayView2<'_, f32>) -> Result<NoiseEstimate, NoiseError>;

    /// The noise of one frame as a filter uses it, from the frame, an optional pilot (the
    /// signal estimate ŝ, e.g. the previous denoised frame of a loop) and an optional mask of
    /// trusted pixels: one σ ([`FrameNoise::Uniform`]) or a per-pixel variance
    /// ([`FrameNoise::Variance`]). The default is [`NoiseModel::estimate`] on the frame (pilot
    /// and mask unused): its σ when the map is uniform, else the square of its σ map. The
    /// per-pixel models ([`PhotonReadMap`], [`PoissonGaussianFit`]) use the pilot and the mask.
    ///
    /// # Errors
    /// As [`NoiseModel::estimate`], and a pilot or mask of another shape than the frame.
    fn frame_noise(&self, input: &FrameInput<'_>) -> Result<FrameNoise, NoiseError> {
        let est = self.estimate(input.frame)?;
        Ok(match est.uniform_sigma() {
            Some(s) => FrameNoise::Uniform(s),
            None => FrameNoise::Variance(est.sigma_map.mapv(|s| s * s)),
        })
    }

    /// For a global model: the σ of [`NoiseModel::estimate`] (its map holds `σ as f32` in
    /// every pixel, and its errors are the same), computed with the reusable buffers of
    /// `scratch` so that repeated frames of one size allocate nothing. `None` when the model
    /// has no such path (the default: per-pixel models, or plugged-in ones that do not
    /// provide it); callers then use [`NoiseModel::estimate`].
    ///
    /// The built-in [`Mad`], [`ChenPca`], [`Multilayer`] and [`FixedSigma`] provide it.
    fn global_sigma_with(
        &self,
        frame: ArrayView2<'_, f32>,
        scratch: &mut NoiseScratch,
    ) -> Option<Result<f64, NoiseError>> {
        let _ = (frame, scratch);
        None
    }
}

/// What a noise model may look at for one frame ([`NoiseModel::frame_noise`]).
#[derive(Clone, Copy, Debug)]
pub struct FrameInput<'a> {
    /// The frame (e-).
    pub frame: ArrayView2<'a, f32>,
    /// The signal estimate ŝ, frame shape (None: the model's own, e.g. the smoothed frame).
    pub pilot: Option<ArrayView2<'a, f32>>,
    /// Trusted pixels (`false`: a bad pixel to leave out), frame shape.
    pub good: Option<ArrayView2<'a, bool>>,
}

/// The noise of one frame ([`NoiseModel::frame_noise`]).
#[derive(Clone, Debug, PartialEq)]
pub enum FrameNoise {
    /// White noise of this σ (e-).
    Uniform(f32),
    /// Independent noise of this variance per pixel (e-², frame shape).
    Variance(Array2<f32>),
}

/// σ per pixel (e-). Global estimators return a constant map.
#[derive(Clone, Debug, PartialEq)]
pub struct NoiseEstimate {
    /// Noise standard deviation of each pixel, same shape as the frame.
    pub sigma_map: Array2<f32>,
}

impl NoiseEstimate {
    /// A map of the given `(rows, cols)` shape with the same σ everywhere.
    pub fn uniform(shape: (usize, usize), sigma: f32) -> Self {
        Self {
            sigma_map: Array2::from_elem(shape, sigma),
        }
    }

    /// Some(σ) when every pixel has the same σ (None for an empty or non-constant map).
    pub fn uniform_sigma(&self) -> Option<f32> {
        let mut values = self.sigma_map.iter();
        let first = *values.next()?;
        values.all(|&v| v == first).then_some(first)
    }

    /// Mean σ over the map (0 for an empty map).
    pub fn mean_sigma(&self) -> f32 {
        let n = self.sigma_map.len();
        if n == 0 {
            return 0.0;
        }
        let sum: f64 = self.sigma_map.iter().map(|&v| f64::from(v)).sum();
        (sum / n as f64) as f32
    }
}

/// Convert a global σ into a constant map of the frame's shape.
fn uniform_for(frame: &ArrayView2<'_, f32>, sigma: f64) -> NoiseEstimate {
    NoiseEstimate::uniform(frame.dim(), sigma as f32)
}

/// Donoho–Johnstone MAD estimator ([`mad_sigma`]). Name: `"mad"`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Mad;

impl NoiseModel for Mad {
    fn name(&self) -> &str {
        "mad"
    }

    fn estimate(&self, frame: ArrayView2<'_, f32>) -> Result<NoiseEstimate, NoiseError> {
        Ok(uniform_for(&frame, mad_sigma(frame)?))
    }

    fn global_sigma_with(
        &self,
        frame: ArrayView2<'_, f32>,
        scratch: &mut NoiseScratch,
    ) -> Option<Result<f64, NoiseError>> {
        Some(mad_sigma_with(frame, scratch))
    }
}

/// Chen, Zhu & Heng patch-PCA estimator ([`chen_sigma`]). Name: `"chen"`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChenPca {
    /// Patch side `p` (the PCA runs in `p²` dimensions); default 8.
    pub patch: usize,
}

impl Default for ChenPca {
    fn default() -> Self {
        Self {
            patch: chen::DEFAULT_PATCH,
        }
    }
}

impl NoiseModel for ChenPca {
    fn name(&self) -> &str {
        "chen"
    }

    fn estimate(&self, frame: ArrayView2<'_, f32>) -> Result<NoiseEstimate, NoiseError> {
        Ok(uniform_for(&frame, chen_sigma(frame, self.patch)?))
    }

    fn global_sigma_with(
        &self,
        frame: ArrayView2<'_, f32>,
        scratch: &mut NoiseScratch,
    ) -> Option<Result<f64, NoiseError>> {
        Some(chen_sigma_with(frame, self.patch, scratch))
    }
}

/// The paper's multilayer wavelet + PCA estimator ([`multilayer_sigma`]). Name: `"paper"`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Multilayer {
    /// Layers and patch size.
    pub params: MultilayerParams,
}

impl NoiseModel for Multilayer {
    fn name(&self) -> &str {
        "paper"
    }

    fn estimate(&self, frame: ArrayView2<'_, f32>) -> Result<NoiseEstimate, NoiseError> {
        let report = multilayer_sigma(frame, &self.params)?;
        Ok(uniform_for(&frame, report.sigma))
    }

    fn global_sigma_with(
        &self,
        frame: ArrayView2<'_, f32>,
        scratch: &mut NoiseScratch,
    ) -> Option<Result<f64, NoiseError>> {
        Some(multilayer_sigma_with(frame, &self.params, scratch))
    }
}

/// A known, fixed σ (e.g. a calibrated read noise). Name: `"fixed"`.
///
/// The frame is still checked for non-finite pixels, so that every model rejects the same
/// inputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FixedSigma {
    /// σ in electrons; must be finite and non-negative.
    pub sigma: f32,
}

impl FixedSigma {
    /// A validated fixed-σ model.
    ///
    /// # Errors
    /// [`NoiseError::InvalidParameter`] when `sigma` is negative or not finite.
    pub fn new(sigma: f32) -> Result<Self, NoiseError> {
        let model = Self { sigma };
        model.validate()?;
        Ok(model)
    }

    fn validate(&self) -> Result<(), NoiseError> {
        if !self.sigma.is_finite() || self.sigma < 0.0 {
            return Err(NoiseError::InvalidParameter {
                name: "sigma",
                reason: format!("must be finite and non-negative, got {}", self.sigma),
            });
        }
        Ok(())
    }
}

impl FixedSigma {
    /// The checks of [`NoiseModel::estimate`]: valid σ, finite pixels.
    fn check(&self, frame: ArrayView2<'_, f32>) -> Result<(), NoiseError> {
        self.validate()?;
        for (row, line) in frame.outer_iter().enumerate() {
            if let Some(col) = line.iter().position(|v| !v.is_finite()) {
                return Err(NoiseError::NonFinite {
                    row,
                    col,
                    value: line[col],
                });
            }
        }
        Ok(())
    }
}

impl NoiseModel for FixedSigma {
    fn name(&self) -> &str {
        "fixed"
    }

    fn estimate(&self, frame: ArrayView2<'_, f32>) -> Result<NoiseEstimate, NoiseError> {
        self.check(frame)?;
        Ok(NoiseEstimate::uniform(frame.dim(), self.sigma))
    }

    fn global_sigma_with(
        &self,
        frame: ArrayView2<'_, f32>,
        _scratch: &mut NoiseScratch,
    ) -> Option<Result<f64, NoiseError>> {
        Some(self.check(frame).map(|()| f64::from(self.sigma)))
    }
}

/// Which estimator a configuration asks for; serialised in lowercase
/// (`"paper" | "chen" | "mad"`).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
#[serde(rename_all = "lowercase")]
pub enum EstimatorKind {
    /// The paper's multilayer wavelet + PCA estimator ([`Multilayer`]), the default.
    #[default]
    Paper,
    /// Chen et al. patch PCA ([`ChenPca`], 8×8 patches).
    Chen,
    /// Donoho–Johnstone MAD ([`Mad`]).
    Mad,
}

impl EstimatorKind {
    /// Every kind, in the order of their names in error messages.
    pub const ALL: [EstimatorKind; 3] = [Self::Paper, Self::Chen, Self::Mad];

    /// The model with its default parameters.
    pub fn build(&self) -> Box<dyn NoiseModel> {
        match self {
            Self::Paper => Box::new(Multilayer::default()),
            Self::Chen => Box::new(ChenPca::default()),
            Self::Mad => Box::new(Mad),
        }
    }

    /// The configuration name (`"paper"`, `"chen"` or `"mad"`), equal to the built model's
    /// [`NoiseModel::name`].
    pub fn name(&self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Chen => "chen",
            Self::Mad => "mad",
        }
    }
}

impl fmt::Display for EstimatorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for EstimatorKind {
    type Err = NoiseError;

    /// Accepts `paper`, `chen` or `mad` (ASCII case and surrounding spaces ignored).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let wanted = s.trim();
        Self::ALL
            .into_iter()
            .find(|kind| kind.name().eq_ignore_ascii_case(wanted))
            .ok_or_else(|| NoiseError::UnknownEstimator { name: s.to_owned() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimate_helpers() {
        let e = NoiseEstimate::uniform((3, 4), 1.5);
        assert_eq!(e.sigma_map.dim(), (3, 4));
        assert_eq!(e.uniform_sigma(), Some(1.5));
        assert_eq!(e.mean_sigma(), 1.5);
        let mut m = e.clone();
        m.sigma_map[[0, 0]] = 3.5;
        assert_eq!(m.uniform_sigma(), None);
        assert!((m.mean_sigma() - (1.5 + 2.0 / 12.0)).abs() < 1e-6);
        let empty = NoiseEstimate::uniform((0, 5), 1.0);
        assert_eq!(empty.uniform_sigma(), None);
        assert_eq!(empty.mean_sigma(), 0.0);
    }

    #[test]
    fn kinds_parse_build_and_name() {
        for kind in EstimatorKind::ALL {
            assert_eq!(kind.name().parse::<EstimatorKind>().unwrap(), kind);
            assert_eq!(kind.build().name(), kind.name());
            assert_eq!(kind.to_string(), kind.name());
        }
        assert_eq!(
            " Paper ".parse::<EstimatorKind>().unwrap(),
            EstimatorKind::Paper
        );
        let err = "wavelet".parse::<EstimatorKind>().unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("wavelet") && msg.contains("paper, chen, mad"),
            "{msg}"
        );
        assert_eq!(EstimatorKind::default(), EstimatorKind::Paper);
    }

    #[test]
    fn kinds_deserialize_from_lowercase_names() {
        use serde::de::IntoDeserializer;
        use serde::de::value::{Error as DeError, StrDeserializer};
        for kind in EstimatorKind::ALL {
            let de: StrDeserializer<'_, DeError> = kind.name().into_deserializer();
            assert_eq!(EstimatorKind::deserialize(de).unwrap(), kind);
        }
        let de: StrDeserializer<'_, DeError> = "Paper".into_deserializer();
        assert!(EstimatorKind::deserialize(de).is_err());
    }

    #[test]
    fn fixed_sigma_validation() {
        assert!(FixedSigma::new(-1.0).is_err());
        assert!(FixedSigma::new(f32::NAN).is_err());
        assert!(FixedSigma::new(f32::INFINITY).is_err());
        let frame = Array2::<f32>::zeros((4, 5));
        let e = FixedSigma::new(1.25)
            .unwrap()
            .estimate(frame.view())
            .unwrap();
        assert_eq!(e.uniform_sigma(), Some(1.25));
        assert_eq!(e.sigma_map.dim(), (4, 5));
        let bad = FixedSigma { sigma: -0.5 };
        assert!(matches!(
            bad.estimate(frame.view()),
            Err(NoiseError::InvalidParameter { name: "sigma", .. })
        ));
    }
}
