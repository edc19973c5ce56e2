//! Per-pixel variance maps: photon + read noise evaluated on a pilot estimate of the signal.
//!
//! `v(x) = g·F·(max(ŝ(x), 0) + dark + background) + RON² + Δ²/12`
//!
//! - `ŝ`: pilot estimate of the (dark- and background-subtracted) signal. [`PhotonReadMap`]
//!   uses a Gaussian-smoothed copy of the frame itself ([`smooth_masked`], σ = 1.5 px by
//!   default); the filter can also be handed another pilot (the previous denoised frame of a
//!   loop, or the loop's running mean frame).
//! - `g`: frame units per photo-electron (1 for frames in e-); `F`: excess-noise factor of
//!   the variance (1 for CCD/CMOS, 2 for a high-gain EMCCD).
//! - `dark`, `background`: mean dark current and sky background per pixel and frame, assumed
//!   already subtracted from the frame (as the simulator's calibrated detector does) but still
//!   contributing their shot noise. They go through the same gain chain as the signal, hence
//!   the factor `g·F` on them (with `g = F = 1` this is the plain sum of the formula).
//! - `RON`: read noise RMS in frame units (for an EMCCD, the output-amplifier noise divided by
//!   the EM gain); `Δ`: ADC step in frame units (0: no quantisation term).
//!
//! Why a pilot and not the frame: the photon variance is the *expectation* of the signal; the
//! noisy frame itself would put the noise into the threshold (bright noise spikes would get
//! high thresholds and survive less). Smoothing over ≈ 2 px keeps the pupil structure while
//! averaging the noise over ≈ 30 pixels.

use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};

use crate::{FrameInput, FrameNoise, NoiseError, NoiseEstimate, NoiseModel};

/// Detector noise parameters (frame units).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorNoise {
    /// Frame units per photo-electron `g` (1 for frames in e-).
    pub gain: f64,
    /// Excess-noise factor `F` of the signal variance (1: CCD/CMOS, 2: high-gain EMCCD).
    pub excess_factor: f64,
    /// Read noise RMS (frame units; for an EMCCD divided by the EM gain).
    pub ron: f64,
    /// Mean dark current per pixel and frame (subtracted, still shot noise).
    pub dark: f64,
    /// Mean sky background per pixel and frame (subtracted, still shot noise).
    pub background: f64,
    /// ADC step (0: none): adds Δ²/12.
    pub quantization_step: f64,
}

impl Default for DetectorNoise {
    fn default() -> Self {
        DetectorNoise {
            gain: 1.0,
            excess_factor: 1.0,
            ron: 1.0,
            dark: 0.0,
            background: 0.0,
            quantization_step: 0.0,
        }
    }
}

impl DetectorNoise {
    /// Check every parameter (finite, gain and F > 0, others ≥ 0).
    ///
    /// # Errors
    /// [`NoiseError::InvalidParameter`] naming the parameter.
    pub fn validate(&self) -> Result<(), NoiseError> {
        let checks: [(&'static str, f64, bool); 6] = [
            ("gain", self.gain, true),
            ("excess_factor", self.excess_factor, true),
            ("ron", self.ron, false),
            ("dark", self.dark, false),
            ("background", self.background, false),
            ("quantization_step", self.quantization_step, false),
        ];
        for (name, v, strict) in checks {
            if !v.is_finite() || v < 0.0 || (strict && v == 0.0) {
                return Err(NoiseError::InvalidParameter {
                    name,
                    reason: format!(
                        "must be finite and {} 0, got {v}",
                        if strict { ">" } else { "≥" }
                    ),
                });
            }
        }
        Ok(())
    }

    /// `g·F`: variance per unit of expected signal.
    pub fn signal_factor(&self) -> f64 {
        self.gain * self.excess_factor
    }

    /// Variance that does not depend on the signal: `g·F·(dark + background) + RON² + Δ²/12`.
    pub fn floor_variance(&self) -> f64 {
        self.signal_factor() * (self.dark + self.background)
            + self.ron * self.ron
            + self.quantization_step * self.quantization_step / 12.0
    }

    /// Variance of a pixel of expected signal `s`.
    pub fn variance(&self, s: f64) -> f64 {
        self.signal_factor() * s.max(0.0) + self.floor_variance()
    }

    /// The variance map for a pilot signal.
    pub fn variance_map(&self, pilot: ArrayView2<'_, f32>) -> Array2<f32> {
        pilot.mapv(|s| self.variance(f64::from(s)) as f32)
    }
}

/// Variance of `round(N(0, σ²))` (read noise rounded to whole electrons, as OOPAO applies it):
/// `Σₖ k² P(k)`; 1.0833 at σ = 1.
pub fn rounded_normal_variance(sigma: f64) -> f64 {
    if sigma.is_nan() || sigma <= 0.0 {
        return 0.0;
    }
    let cdf = |x: f64| 0.5 * erfc(-x / (sigma * std::f64::consts::SQRT_2));
    let kmax = (10.0 * sigma).ceil() as i64 + 2;
    (1..=kmax)
        .map(|k| {
            let kf = k as f64;
            2.0 * kf * kf * (cdf(kf + 0.5) - cdf(kf - 0.5))
        })
        .sum()
}

/// Complementary error function (Numerical Recipes' Chebyshev fit, relative error < 1.2e-7).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let r = t
        * (-z * z - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98
                                    + t * (1.488_515_87
                                        + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
            .exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

/// Gaussian smoothing (std `sigma_px`, truncated at 3σ, mirror boundaries) by normalised
/// convolution over the pixels with `mask == true` (all pixels when `mask` is None): masked-out
/// pixels neither contribute nor keep their value, they get the weighted mean of their good
/// neighbours (0 where no good pixel is within reach). `sigma_px = 0` returns the frame (with
/// masked pixels still filled from their 3×3 neighbours).
pub fn smooth_masked(
    frame: ArrayView2<'_, f32>,
    sigma_px: f64,
    mask: Option<ArrayView2<'_, bool>>,
) -> Array2<f32> {
    let (h, w) = frame.dim();
    let radius = if sigma_px > 0.0 {
        (3.0 * sigma_px).ceil() as usize
    } else {
        1
    };
    let kernel: Vec<f64> = (0..=2 * radius)
        .map(|i| {
            let d = i as f64 - radius as f64;
            if sigma_px > 0.0 {
                (-0.5 * d * d / (sigma_px * sigma_px)).exp()
            } else {
                1.0
            }
        })
        .collect();
    let good = |y: usize, x: usize| mask.as_ref().is_none_or(|m| m[[y, x]]);
    let reflect = |i: isize, n: usize| -> usize {
        let n = n as isize;
        let mut i = i;
        // half-sample symmetric, repeated for radii larger than the frame
        loop {
            if i < 0 {
                i = -i - 1;
            } else if i >= n {
                i = 2 * n - 1 - i;
            } else {
                return i as usize;
            }
        }
    };
    // rows pass on value·weight and weight
    let mut num = vec![0f64; h * w];
    let mut den = vec![0f64; h * w];
    for y in 0..h {
        for x in 0..w {
            let (mut s, mut c) = (0.0, 0.0);
            for (i, k) in kernel.iter().enumerate() {
                let xx = reflect(x as isize + i as isize - radius as isize, w);
                if good(y, xx) {
                    s += k * f64::from(frame[[y, xx]]);
                    c += k;
                }
            }
            num[y * w + x] = s;
            den[y * w + x] = c;
        }
    }
    let mut out = Array2::<f32>::zeros((h, w));
    for y in 0..h {
        for x in 0..w {
            let (mut s, mut c) = (0.0, 0.0);
            for (i, k) in kernel.iter().enumerate() {
                let yy = reflect(y as isize + i as isize - radius as isize, h);
                s += k * num[yy * w + x];
                c += k * den[yy * w + x];
            }
            out[[y, x]] = if sigma_px == 0.0 && good(y, x) {
                frame[[y, x]]
            } else if c > 0.0 {
                (s / c) as f32
            } else {
                0.0
            };
        }
    }
    out
}

/// The photon + read variance-map model on a smoothed pilot (name `"map"`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhotonReadMap {
    /// Detector parameters.
    pub detector: DetectorNoise,
    /// Gaussian std (px) of the pilot smoothing.
    pub pilot_smoothing: f64,
}

impl PhotonReadMap {
    /// The variance map of `frame`, with `pilot` as the signal estimate when given (else the
    /// frame smoothed by `pilot_smoothing`), pixels outside `mask` ignored by the smoothing.
    ///
    /// # Errors
    /// Invalid detector parameters, a non-finite frame or pilot pixel, or a pilot or mask of
    /// another shape than the frame.
    pub fn variance_map(
        &self,
        frame: ArrayView2<'_, f32>,
        pilot: Option<ArrayView2<'_, f32>>,
        mask: Option<ArrayView2<'_, bool>>,
    ) -> Result<Array2<f32>, NoiseError> {
        self.detector.validate()?;
        if !self.pilot_smoothing.is_finite() || self.pilot_smoothing < 0.0 {
            return Err(NoiseError::InvalidParameter {
                name: "pilot_smoothing",
                reason: format!("must be finite and ≥ 0, got {}", self.pilot_smoothing),
            });
        }
        check_finite(frame)?;
        let shape_err = |what: &str, got: (usize, usize)| NoiseError::InvalidParameter {
            name: "shape",
            reason: format!(
                "{what} is {}x{}, frame is {}x{}",
                got.0,
                got.1,
                frame.nrows(),
                frame.ncols()
            ),
        };
        if let Some(m) = &mask
            && m.dim() != frame.dim()
        {
            return Err(shape_err("mask", m.dim()));
        }
        let s = match pilot {
            Some(p) => {
                if p.dim() != frame.dim() {
                    return Err(shape_err("pilot", p.dim()));
                }
                check_finite(p)?;
                p.to_owned()
            }
            None => smooth_masked(frame, self.pilot_smoothing, mask),
        };
        Ok(self.detector.variance_map(s.view()))
    }
}

impl NoiseModel for PhotonReadMap {
    fn name(&self) -> &str {
        "map"
    }

    fn estimate(&self, frame: ArrayView2<'_, f32>) -> Result<NoiseEstimate, NoiseError> {
        let v = self.variance_map(frame, None, None)?;
        Ok(NoiseEstimate {
            sigma_map: v.mapv(f32::sqrt),
        })
    }

    fn frame_noise(&self, input: &FrameInput<'_>) -> Result<FrameNoise, NoiseError> {
        Ok(FrameNoise::Variance(self.variance_map(
            input.frame,
            input.pilot,
            input.good,
        )?))
    }
}

pub(crate) fn check_finite(frame: ArrayView2<'_, f32>) -> Result<(), NoiseError> {
    for ((row, col), &value) in frame.indexed_iter() {
        if !value.is_finite() {
            return Err(NoiseError::NonFinite { row, col, value });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounded_read_noise_variance() {
        // Σ k² P(k) for round(N(0,1)) = 1.0833 (OOPAO's RON of 1 e-)
        assert!((rounded_normal_variance(1.0) - 1.0833).abs() < 5e-4);
        // large σ: σ² + 1/12
        let s = 5.0;
        assert!((rounded_normal_variance(s) - (s * s + 1.0 / 12.0)).abs() < 1e-3);
        assert_eq!(rounded_normal_variance(0.0), 0.0);
    }

    #[test]
    fn variance_formula_and_validation() {
        let d = DetectorNoise {
            gain: 1.0,
            excess_factor: 2.0,
            ron: 0.5,
            dark: 0.1,
            background: 0.4,
            quantization_step: 1.0,
        };
        let want = 2.0 * (3.0 + 0.5) + 0.25 + 1.0 / 12.0;
        assert!((d.variance(3.0) - want).abs() < 1e-12);
        assert!((d.variance(-3.0) - (2.0 * 0.5 + 0.25 + 1.0 / 12.0)).abs() < 1e-12);
        let bad = DetectorNoise {
            excess_factor: 0.0,
            ..d
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("excess_factor"), "{e}");
        assert!(DetectorNoise { ron: f64::NAN, ..d }.validate().is_err());
    }

    #[test]
    fn smoothing_ignores_masked_pixels() {
        let mut f = Array2::<f32>::from_elem((9, 9), 2.0);
        f[[4, 4]] = 1e6;
        let mut mask = Array2::from_elem((9, 9), true);
        mask[[4, 4]] = false;
        let s = smooth_masked(f.view(), 1.5, Some(mask.view()));
        assert!(s.iter().all(|v| (v - 2.0).abs() < 1e-5), "{s:?}");
        let s0 = smooth_masked(f.view(), 0.0, Some(mask.view()));
        assert_eq!(s0[[4, 4]], 2.0);
        assert_eq!(s0[[0, 0]], 2.0);
    }
}
