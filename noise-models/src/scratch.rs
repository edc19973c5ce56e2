//! Reusable buffers of the global σ̂ estimators.

use crate::chen::ChenScratch;
use crate::plane::Plane;

/// The working memory of the global σ̂ estimators ([`mad_sigma_with`](crate::mad::mad_sigma_with),
/// [`chen_sigma_with`](crate::chen::chen_sigma_with),
/// [`multilayer_sigma_with`](crate::multilayer::multilayer_sigma_with) and
/// [`NoiseModel::global_sigma_with`](crate::NoiseModel::global_sigma_with)), owned by the
/// caller and kept between frames.
///
/// Its buffers grow to the largest frame seen and are never shrunk, so after one estimate on a
/// frame size, further estimates of that size (or smaller) with the same estimator make no
/// heap allocation. The results are bit for bit those of the allocating functions
/// ([`mad_sigma`](crate::mad_sigma), [`chen_sigma`](crate::chen_sigma),
/// [`multilayer_sigma`](crate::multilayer_sigma)): the same arithmetic in the same order. The
/// contents between calls are meaningless (always overwritten before use). One scratch serves
/// one estimate at a time; use one per thread.
#[derive(Clone, Debug, Default)]
pub struct NoiseScratch {
    /// The frame as `f64` (the current layer of the multilayer estimator).
    pub(crate) plane: Plane,
    /// The next layer of the multilayer estimator.
    pub(crate) next: Plane,
    /// A Haar detail band.
    pub(crate) band: Vec<f64>,
    /// The Chen estimator's lag table, covariance blocks and spectrum.
    pub(crate) chen: ChenScratch,
    /// Per-layer PCA and MAD σ of the multilayer estimator.
    pub(crate) pca: Vec<f64>,
    pub(crate) mad: Vec<f64>,
}

impl NoiseScratch {
    /// An empty scratch (no memory until the first estimate), the same as `Default`.
    pub fn new() -> Self {
        Self::default()
    }
}
