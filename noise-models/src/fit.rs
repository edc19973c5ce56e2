//! Blind per-frame Poisson–Gaussian fit: `Var(x) = a·E[x] + b`, estimated from the frame itself
//! (after Foi et al., IEEE TIP 17(10), 2008, simplified).
//!
//! 1. Local noise samples: the 2×2 Haar diagonal detail `d = (x₀₀ − x₀₁ − x₁₀ + x₁₁)/2` at every
//!    (overlapping) 2×2 position. For independent pixels `Var(d)` is the mean variance of its
//!    four pixels, and smooth signal cancels in `d`.
//! 2. Local level: the mean of the smoothed pilot ([`crate::map::smooth_masked`]) over the same
//!    four pixels.
//! 3. The samples are sorted by level into [`PoissonGaussianFit::bins`] bins of equal count;
//!    in each, only the smoothest third is kept (lowest range of the pilot over the 6×6
//!    neighbourhood: pupil edges leak signal into `d`), and `Var(d)` is the mean of `d²` after
//!    rejecting samples beyond 5 robust σ
//!    (1.4826·MAD; none rejected when the MAD is 0), which removes pupil edges and hot pixels.
//! 4. Iteratively reweighted least squares of bin variance on bin level (weights count /
//!    model variance², from an equal-weight start; the sample variances themselves would make
//!    noisy weights) with
//!    `a, b ≥ 0` (the constrained solution on an edge when the free one leaves the quadrant).
//!
//! Positions touching a masked (bad) pixel are skipped. PyWFS frames span little dynamic range
//! at low flux (≈ 0 to 2 e- per pixel at magnitude 14), so `a` is then poorly constrained; `b`
//! (the read-noise floor) is well determined from the dark inter-pupil area.

use ndarray::{Array2, ArrayView2};

use crate::map::{check_finite, smooth_masked};
use crate::{FrameInput, FrameNoise, NoiseError, NoiseEstimate, NoiseModel};

/// Result of a fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PgFit {
    /// Variance per unit of mean.
    pub a: f64,
    /// Variance at zero mean.
    pub b: f64,
}

impl PgFit {
    /// The variance of a pixel of mean `s` (`a·max(s, 0) + b`).
    pub fn variance(&self, s: f64) -> f64 {
        self.a * s.max(0.0) + self.b
    }
}

/// The blind fit as a noise model (name `"fit"`): σ map `√(a·max(ŝ, 0) + b)` on the smoothed
/// pilot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoissonGaussianFit {
    /// Level bins (≥ 2).
    pub bins: usize,
    /// Gaussian std (px) of the pilot smoothing.
    pub pilot_smoothing: f64,
}

impl Default for PoissonGaussianFit {
    fn default() -> Self {
        PoissonGaussianFit {
            bins: 12,
            pilot_smoothing: 1.5,
        }
    }
}

impl PoissonGaussianFit {
    /// Fit `(a, b)` on a frame, skipping 2×2 positions that touch a pixel outside `mask`.
    /// Returns the fit and the smoothed pilot it used.
    ///
    /// # Errors
    /// A non-finite pixel, a frame smaller than 4×4, a mask of another shape, fewer than
    /// `2·bins` usable positions, or invalid parameters.
    pub fn fit(
        &self,
        frame: ArrayView2<'_, f32>,
        mask: Option<ArrayView2<'_, bool>>,
    ) -> Result<(PgFit, Array2<f32>), NoiseError> {
        check_finite(frame)?;
        let (h, w) = frame.dim();
        if h < 4 || w < 4 {
            return Err(NoiseError::FrameTooSmall {
                rows: h,
                cols: w,
                min: 4,
            });
        }
        if self.bins < 2 {
            return Err(NoiseError::InvalidParameter {
                name: "bins",
                reason: format!("must be ≥ 2, got {}", self.bins),
            });
        }
        if !self.pilot_smoothing.is_finite() || self.pilot_smoothing < 0.0 {
            return Err(NoiseError::InvalidParameter {
                name: "pilot_smoothing",
                reason: format!("must be finite and ≥ 0, got {}", self.pilot_smoothing),
            });
        }
        if let Some(m) = &mask
            && m.dim() != frame.dim()
        {
            return Err(NoiseError::InvalidParameter {
                name: "shape",
                reason: format!("mask is {:?}, frame is {:?}", m.dim(), frame.dim()),
            });
        }
        let pilot = smooth_masked(frame, self.pilot_smoothing, mask);
        let good = |y: usize, x: usize| mask.as_ref().is_none_or(|m| m[[y, x]]);
        // (level, d, roughness): roughness = range of the pilot over the 6×6 neighbourhood
        let mut samples: Vec<(f64, f64, f64)> = Vec::with_capacity((h - 1) * (w - 1));
        for y in 0..h - 1 {
            for x in 0..w - 1 {
                if !(good(y, x) && good(y, x + 1) && good(y + 1, x) && good(y + 1, x + 1)) {
                    continue;
                }
                let f = |a: usize, b: usize| f64::from(frame[[a, b]]);
                let d = 0.5 * (f(y, x) - f(y, x + 1) - f(y + 1, x) + f(y + 1, x + 1));
                let p = |a: usize, b: usize| f64::from(pilot[[a, b]]);
                let level = 0.25 * (p(y, x) + p(y, x + 1) + p(y + 1, x) + p(y + 1, x + 1));
                let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
                for yy in y.saturating_sub(2)..(y + 4).min(h) {
                    for xx in x.saturating_sub(2)..(x + 4).min(w) {
                        lo = lo.min(p(yy, xx));
                        hi = hi.max(p(yy, xx));
                    }
                }
                samples.push((level, d, hi - lo));
            }
        }
        if samples.len() < 2 * self.bins {
            return Err(NoiseError::InvalidParameter {
                name: "bins",
                reason: format!(
                    "{} usable 2x2 positions for {} bins",
                    samples.len(),
                    self.bins
                ),
            });
        }
        samples.sort_by(|p, q| p.0.total_cmp(&q.0));
        let per = samples.len() / self.bins;
        let mut pts: Vec<(f64, f64, f64)> = Vec::with_capacity(self.bins); // level, var, count
        for bin in 0..self.bins {
            let lo = bin * per;
            let hi = if bin + 1 == self.bins {
                samples.len()
            } else {
                lo + per
            };
            // the smoothest third of the bin: edges of the pupils leak signal into d
            let mut s: Vec<(f64, f64, f64)> = samples[lo..hi].to_vec();
            s.sort_by(|p, q| p.2.total_cmp(&q.2));
            s.truncate(s.len().div_ceil(3));
            let mut ad: Vec<f64> = s.iter().map(|p| p.1.abs()).collect();
            ad.sort_by(f64::total_cmp);
            let mad = ad[ad.len() / 2];
            let cut = if mad > 0.0 {
                5.0 * 1.4826 * mad
            } else {
                f64::INFINITY
            };
            let kept: Vec<&(f64, f64, f64)> = s.iter().filter(|p| p.1.abs() <= cut).collect();
            let n = kept.len() as f64;
            let var = kept.iter().map(|p| p.1 * p.1).sum::<f64>() / n;
            let level = kept.iter().map(|p| p.0).sum::<f64>() / n;
            let wgt = n;
            pts.push((level, var, wgt));
        }
        // iteratively reweighted: weights count / (model variance)², from an equal-weight start
        let mut fit = wls_nonneg(&pts);
        for _ in 0..4 {
            let re: Vec<(f64, f64, f64)> = pts
                .iter()
                .map(|&(x, y, n)| (x, y, n / fit.variance(x).max(1e-6).powi(2)))
                .collect();
            fit = wls_nonneg(&re);
        }
        Ok((fit, pilot))
    }
}

/// Weighted least squares `var = a·level + b` with `a, b ≥ 0`.
fn wls_nonneg(pts: &[(f64, f64, f64)]) -> PgFit {
    let (mut sw, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(x, y, w) in pts {
        sw += w;
        sx += w * x;
        sy += w * y;
        sxx += w * x * x;
        sxy += w * x * y;
    }
    let det = sw * sxx - sx * sx;
    if det > 1e-12 * sw * sxx.max(1e-300) {
        let a = (sw * sxy - sx * sy) / det;
        let b = (sy - a * sx) / sw;
        if a >= 0.0 && b >= 0.0 {
            return PgFit { a, b };
        }
    }
    // edges of the quadrant: a = 0 (b = weighted mean) or b = 0 (a through the origin); keep
    // the one with the smaller weighted residual
    let cost = |f: PgFit| {
        pts.iter()
            .map(|&(x, y, w)| w * (y - f.a * x - f.b).powi(2))
            .sum::<f64>()
    };
    let flat = PgFit {
        a: 0.0,
        b: (sy / sw).max(0.0),
    };
    let through = PgFit {
        a: if sxx > 0.0 { (sxy / sxx).max(0.0) } else { 0.0 },
        b: 0.0,
    };
    if cost(through) < cost(flat) {
        through
    } else {
        flat
    }
}

impl NoiseModel for PoissonGaussianFit {
    fn name(&self) -> &str {
        "fit"
    }

    fn estimate(&self, frame: ArrayView2<'_, f32>) -> Result<NoiseEstimate, NoiseError> {
        let (fit, pilot) = self.fit(frame, None)?;
        Ok(NoiseEstimate {
            sigma_map: pilot.mapv(|s| fit.variance(f64::from(s)).sqrt() as f32),
        })
    }

    /// The fit on the trusted pixels of the frame, evaluated at the pilot (else the smoothed
    /// frame of the fit).
    fn frame_noise(&self, input: &FrameInput<'_>) -> Result<FrameNoise, NoiseError> {
        let (fit, smoothed) = self.fit(input.frame, input.good)?;
        let s = match input.pilot {
            Some(p) => p.reborrow(),
            None => smoothed.view(),
        };
        Ok(FrameNoise::Variance(
            s.mapv(|x| fit.variance(f64::from(x)) as f32),
        ))
    }
}
