//! The noise of one frame as the filter uses it: one σ, or a per-pixel variance map.

use ndarray::{Array2, ArrayView2};
use tetrad_noise::{NoiseModel, PhotonReadMap, PoissonGaussianFit, smooth_masked};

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

    /// The configured model on a frame (bad pixels already replaced; `good` marks trusted
    /// pixels). `gat` frames are filtered at σ = 1 and never come here.
    pub(crate) fn estimate(
        config: &DenoiseConfig,
        model: &dyn NoiseModel,
        frame: ArrayView2<'_, f32>,
        pilot: Option<ArrayView2<'_, f32>>,
        good: Option<ArrayView2<'_, bool>>,
    ) -> Result<Self, DenoiseError> {
        match config.noise {
            NoiseKind::Global | NoiseKind::Gat => {
                let est = model.estimate(frame)?;
                Ok(match est.uniform_sigma() {
                    Some(s) => FrameNoise::Uniform(s),
                    // a plugged-in per-pixel model: its σ map squared
                    None => Self::from_variance(est.sigma_map.mapv(|s| s * s)),
                })
            }
            NoiseKind::Map => {
                let m = PhotonReadMap {
                    detector: config.detector,
                    pilot_smoothing: config.pilot_smoothing,
                };
                Ok(Self::from_variance(m.variance_map(frame, pilot, good)?))
            }
            NoiseKind::Fit => {
                let f = PoissonGaussianFit {
                    pilot_smoothing: config.pilot_smoothing,
                    ..PoissonGaussianFit::default()
                };
                let (fit, smoothed) = f.fit(frame, good)?;
                let s = match pilot {
                    Some(p) => p.reborrow(),
                    None => smoothed.view(),
                };
                Ok(Self::from_variance(
                    s.mapv(|x| fit.variance(f64::from(x)) as f32),
                ))
            }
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
