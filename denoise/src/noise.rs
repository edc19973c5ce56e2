//! The noise of one frame as the filter uses it: one σ, or a per-pixel variance map.

use ndarray::{Array2, ArrayView2};
use tetrad_noise::{FrameInput, NoiseModel, PhotonReadMap, PoissonGaussianFit, smooth_masked};

use crate::DenoiseError;
use crate::config::{DenoiseConfig, NoiseKind};

/// The noise of one frame.
#[derive(Clone, Debug)]
pub(crate) enum FrameNoise {
    /// White noise of this σ (e-).
    Uniform(f32),
    /// Independent noise of this variance per pixel; `sigma` (the RMS σ, √ of the mean
    /// variance) sets the aggregation ε.
    Map {
        /// Per-pixel variance, frame shape.
        variance: Array2<f32>,
        /// RMS σ.
        sigma: f32,
    },
}

impl FrameNoise {
    /// σ̂ of the frame (the RMS σ̂ for a map).
    pub(crate) fn sigma(&self) -> f32 {
        match self {
            FrameNoise::Uniform(s) => *s,
            FrameNoise::Map { sigma, .. } => *sigma,
        }
    }

    fn from_variance(variance: Array2<f32>) -> Self {
        let n = variance.len().max(1) as f64;
        let mean = variance.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        FrameNoise::Map {
            variance,
            sigma: mean.max(0.0).sqrt() as f32,
        }
    }

    /// The denoiser's noise model on a frame (bad pixels already replaced; `good` marks
    /// trusted pixels): the model's own [`NoiseModel::frame_noise`], whatever the model.
    pub(crate) fn estimate(
        model: &dyn NoiseModel,
        frame: ArrayView2<'_, f32>,
        pilot: Option<ArrayView2<'_, f32>>,
        good: Option<ArrayView2<'_, bool>>,
    ) -> Result<Self, DenoiseError> {
        // one lifetime for the three views (array views are invariant in it)
        let input = FrameInput {
            frame: frame.reborrow(),
            pilot: pilot.map(|p| p.reborrow()),
            good: good.map(|g| g.reborrow()),
        };
        Ok(match model.frame_noise(&input)? {
            tetrad_noise::FrameNoise::Uniform(s) => FrameNoise::Uniform(s),
            tetrad_noise::FrameNoise::Variance(v) => Self::from_variance(v),
        })
    }

    /// The noise model of a config: the `map` and `fit` models with the config's detector and
    /// pilot smoothing; else a fixed `sigma`, or the σ̂ estimator.
    pub(crate) fn model_of(config: &DenoiseConfig) -> std::sync::Arc<dyn NoiseModel> {
        use std::sync::Arc;
        match (config.noise, config.sigma) {
            (NoiseKind::Map, _) => Arc::new(PhotonReadMap {
                detector: config.detector,
                pilot_smoothing: config.pilot_smoothing,
            }),
            (NoiseKind::Fit, _) => Arc::new(PoissonGaussianFit {
                pilot_smoothing: config.pilot_smoothing,
                ..PoissonGaussianFit::default()
            }),
            (NoiseKind::Global | NoiseKind::Gat, Some(s)) => {
                Arc::new(tetrad_noise::FixedSigma { sigma: s as f32 })
            }
            (NoiseKind::Global | NoiseKind::Gat, None) => Arc::from(config.estimator.build()),
        }
    }
}

/// Replace bad pixels (`bad == true`) by the Gaussian-weighted (σ = 1 px) mean of their good
/// neighbours.
pub(crate) fn inpaint(frame: ArrayView2<'_, f32>, bad: ArrayView2<'_, bool>) -> Array2<f32> {
    let good = bad.mapv(|b| !b);
    let fill = smooth_masked(frame, 1.0, Some(good.view()));
    let mut out = frame.to_owned();
    ndarray::Zip::from(&mut out)
        .and(&bad)
        .and(&fill)
        .for_each(|o, &b, &f| {
            if b {
                *o = f;
            }
        });
    out
}

/// A pilot must have the frame's shape and finite values.
pub(crate) fn check_pilot(
    pilot: ArrayView2<'_, f32>,
    frame: (usize, usize),
) -> Result<(), DenoiseError> {
    if pilot.dim() != frame {
        return Err(DenoiseError::Parameter {
            key: "pilot".into(),
            reason: format!(
                "pilot is {}x{} for a {}x{} frame",
                pilot.nrows(),
                pilot.ncols(),
                frame.0,
                frame.1
            ),
        });
    }
    if let Some(((r, c), v)) = pilot.indexed_iter().find(|(_, v)| !v.is_finite()) {
        return Err(DenoiseError::Parameter {
            key: "pilot".into(),
            reason: format!("pixel (row {r}, col {c}) is not finite ({v})"),
        });
    }
    Ok(())
}
