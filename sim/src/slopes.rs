//! Quad-cell slopes maps of a 4-pupil PyWFS frame, in OOPAO's convention (the paper's S_X, S_Y
//! with the quadrants numbered differently and normalised by the mean rather than the sum).
//!
//! With the four pupil windows `I1 = F[a, a]`, `I2 = F[a, b]`, `I3 = F[b, b]`, `I4 = F[b, a]`
//! (`a`, `b` the row/column ranges of the two window positions):
//! `norm = mean over valid px of (I1+I2+I3+I4)`, `Sx = (I1 − I2 + I4 − I3)/norm`,
//! `Sy = (I1 − I4 + I2 − I3)/norm`; the slope vector is all valid Sx (row-major) then all valid
//! Sy, minus the reference slopes of a flat wavefront.
//!
//! **Zero-flux guard.** When `norm ≤ 0` (a frame with no photons, or read noise driving the
//! measured flux negative, which OOPAO crashes on at mag 17) the measurement carries no
//! information: the slopes returned are all zero after reference subtraction ("no measurement"),
//! never NaN. [`SlopeGeometry::slopes_checked`] reports the case instead.

use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};

/// Errors of slope computation.
#[derive(Debug, thiserror::Error)]
pub enum SlopeError {
    /// Frame shape differs from the geometry's.
    #[error("frame is {got:?}, the slope geometry expects {expected:?}")]
    Shape {
        /// Frame shape given.
        got: (usize, usize),
        /// Frame shape expected.
        expected: (usize, usize),
    },
    /// Geometry arrays are inconsistent.
    #[error("slope geometry: {0}")]
    Geometry(String),
    /// The mean valid intensity is ≤ 0.
    #[error("mean valid-pixel intensity is {0} ≤ 0: no slope measurement possible")]
    NoFlux(f64),
}

/// Where the four pupils are and which of their pixels are used.
#[derive(Clone, Debug, PartialEq)]
pub struct SlopeGeometry {
    /// Detector frame shape.
    pub frame_shape: (usize, usize),
    /// Side of one pupil window (px).
    pub pupil: usize,
    /// Row/column start of the first (`a`) and second (`b`) window position.
    pub starts: (usize, usize),
    /// Valid pixels of one pupil window, `pupil × pupil`.
    pub valid: Array2<bool>,
    /// Reference slopes (flat wavefront), `2 × n_valid`.
    pub reference: Vec<f64>,
}

impl SlopeGeometry {
    /// OOPAO's VLT geometry: 48×48 frame, 20 px pupils at 2 and 26 (4 px separation, 2 px edge),
    /// from the 48×48 valid-pixel mask and the `[40, 20]` reference slopes map.
    pub fn vlt_48(
        mask_48: ArrayView2<'_, bool>,
        reference_2d: ArrayView2<'_, f32>,
    ) -> Result<Self, SlopeError> {
        Self::from_mask(mask_48, reference_2d, 20, (2, 26))
    }

    /// A geometry from a full-frame valid mask (the same pattern in all four windows) and a
    /// `[2·pupil, pupil]` reference slopes map (Sx rows then Sy rows).
    pub fn from_mask(
        mask: ArrayView2<'_, bool>,
        reference_2d: ArrayView2<'_, f32>,
        pupil: usize,
        starts: (usize, usize),
    ) -> Result<Self, SlopeError> {
        let (a, b) = starts;
        let (h, w) = mask.dim();
        if a.max(b) + pupil > h.min(w) {
            return Err(SlopeError::Geometry(format!(
                "pupil windows at {a} and {b} of size {pupil} do not fit a {h}x{w} frame"
            )));
        }
        let valid = Array2::from_shape_fn((pupil, pupil), |(r, c)| mask[[a + r, a + c]]);
        for (r0, c0) in [(a, b), (b, b), (b, a)] {
            for r in 0..pupil {
                for c in 0..pupil {
                    if mask[[r0 + r, c0 + c]] != valid[[r, c]] {
                        return Err(SlopeError::Geometry(format!(
                            "valid mask differs between pupils at window ({r0},{c0}) pixel ({r},{c})"
                        )));
                    }
                }
            }
        }
        if reference_2d.dim() != (2 * pupil, pupil) {
            return Err(SlopeError::Geometry(format!(
                "reference slopes map is {:?}, expected {:?}",
                reference_2d.dim(),
                (2 * pupil, pupil)
            )));
        }
        let mut reference = Vec::new();
        for half in 0..2 {
            for r in 0..pupil {
                for c in 0..pupil {
                    if valid[[r, c]] {
                        reference.push(reference_2d[[half * pupil + r, c]] as f64);
                    }
                }
            }
        }
        Ok(SlopeGeometry {
            frame_shape: (h, w),
            pupil,
            starts,
            valid,
            reference,
        })
    }

    /// Number of valid pixels per pupil.
    pub fn n_valid(&self) -> usize {
        self.reference.len() / 2
    }

    /// Sum of the frame over the valid pixels of all four pupils.
    pub fn valid_flux(&self, frame: ArrayView2<'_, f32>) -> f64 {
        let (a, b) = self.starts;
        let mut s = 0.0;
        for (r, c) in self.valid_pixels() {
            for (r0, c0) in [(a, a), (a, b), (b, b), (b, a)] {
                s += frame[[r0 + r, c0 + c]] as f64;
            }
        }
        s
    }

    fn valid_pixels(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.valid
            .indexed_iter()
            .filter(|(_, v)| **v)
            .map(|(p, _)| p)
    }

    /// Slopes with the zero-flux guard (all zero when the mean valid intensity is ≤ 0).
    pub fn slopes(&self, frame: ArrayView2<'_, f32>) -> Result<Vec<f64>, SlopeError> {
        match self.slopes_checked(frame) {
            Err(SlopeError::NoFlux(_)) => Ok(vec![0.0; self.reference.len()]),
            other => other,
        }
    }

    /// Slopes normalised by a given mean valid intensity `norm` (a running-mean or calibrated
    /// flux) instead of the frame's own; all zero when `norm` is not finite and > 0.
    pub fn slopes_with_norm(
        &self,
        frame: ArrayView2<'_, f32>,
        norm: f64,
    ) -> Result<Vec<f64>, SlopeError> {
        match self.slopes_by(frame, Some(norm)) {
            Err(SlopeError::NoFlux(_)) => Ok(vec![0.0; self.reference.len()]),
            other => other,
        }
    }

    /// Slopes, or [`SlopeError::NoFlux`] when the mean valid intensity is ≤ 0.
    pub fn slopes_checked(&self, frame: ArrayView2<'_, f32>) -> Result<Vec<f64>, SlopeError> {
        self.slopes_by(frame, None)
    }

    fn slopes_by(
        &self,
        frame: ArrayView2<'_, f32>,
        given: Option<f64>,
    ) -> Result<Vec<f64>, SlopeError> {
        if frame.dim() != self.frame_shape {
            return Err(SlopeError::Shape {
                got: frame.dim(),
                expected: self.frame_shape,
            });
        }
        let (a, b) = self.starts;
        let nv = self.n_valid();
        let mut quads = Vec::with_capacity(nv);
        let mut total = 0.0;
        for (r, c) in self.valid_pixels() {
            let i1 = frame[[a + r, a + c]] as f64;
            let i2 = frame[[a + r, b + c]] as f64;
            let i3 = frame[[b + r, b + c]] as f64;
            let i4 = frame[[b + r, a + c]] as f64;
            total += i1 + i2 + i3 + i4;
            quads.push((i1, i2, i3, i4));
        }
        let norm = given.unwrap_or(total / nv as f64);
        if norm <= 0.0 || !norm.is_finite() {
            return Err(SlopeError::NoFlux(norm));
        }
        let mut s = vec![0.0; 2 * nv];
        for (i, (i1, i2, i3, i4)) in quads.into_iter().enumerate() {
            s[i] = (i1 - i2 + i4 - i3) / norm - self.reference[i];
            s[nv + i] = (i1 - i4 + i2 - i3) / norm - self.reference[nv + i];
        }
        Ok(s)
    }
}

/// How slopes are normalised (`control.normalisation`, [`crate::ControlConfig::normalisation`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Normalisation {
    /// The mean valid-pixel intensity of each frame (OOPAO; noisy at low flux).
    #[default]
    Frame,
    /// A running mean of the measured mean valid intensity: the plain mean over the first
    /// 100 frames, then an exponential mean with weight 1/100 (time constant 0.1 s at 1 kHz).
    Mean,
    /// The expected mean valid intensity: the calibration frame's (flat wavefront) scaled to the
    /// star's photon count. No noise, but it does not follow the seeing or the residual.
    Calibrated,
}

/// The slope divisor of the loop's [`Normalisation`], frame after frame (the running mean
/// keeps its state): what the loop divides the slopes by, for measuring a series of frames the
/// way the loop does ([`crate::System::slope_norm`]).
#[derive(Clone, Debug)]
pub struct SlopeNorm {
    kind: Normalisation,
    calibrated: f64,
    count: usize,
    mean: f64,
}

impl SlopeNorm {
    const WARMUP: usize = 100;

    /// A new series under `kind`; `calibrated` is the divisor of [`Normalisation::Calibrated`].
    pub fn new(kind: Normalisation, calibrated: f64) -> Self {
        SlopeNorm {
            kind,
            calibrated,
            count: 0,
            mean: 0.0,
        }
    }

    /// The divisor for this frame (None: the frame's own, the default path).
    pub fn update(
        &mut self,
        geometry: &SlopeGeometry,
        frame: ndarray::ArrayView2<'_, f32>,
    ) -> Option<f64> {
        match self.kind {
            Normalisation::Frame => None,
            Normalisation::Calibrated => Some(self.calibrated),
            Normalisation::Mean => {
                let measured = geometry.valid_flux(frame) / geometry.n_valid() as f64;
                self.count += 1;
                let w = 1.0 / self.count.min(Self::WARMUP) as f64;
                self.mean += w * (measured - self.mean);
                Some(self.mean)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry() -> SlopeGeometry {
        let mut mask = Array2::from_elem((12, 12), false);
        for (r0, c0) in [(1, 1), (1, 7), (7, 7), (7, 1)] {
            for r in 0..4 {
                for c in 0..4 {
                    mask[[r0 + r, c0 + c]] = (r, c) != (0, 0);
                }
            }
        }
        let reference = Array2::zeros((8, 4));
        SlopeGeometry::from_mask(mask.view(), reference.view(), 4, (1, 7)).unwrap()
    }

    #[test]
    fn flat_frame_has_zero_slopes_and_tilt_has_sign() {
        let g = geometry();
        let f = Array2::from_elem((12, 12), 2.0f32);
        assert!(g.slopes(f.view()).unwrap().iter().all(|s| s.abs() < 1e-12));
        // all light in pupil 1 (top-left): Sx = Sy = 4 (norm = mean of the sum = I1)
        let mut f = Array2::zeros((12, 12));
        for r in 1..5 {
            for c in 1..5 {
                f[[r, c]] = 1.0f32;
            }
        }
        let s = g.slopes(f.view()).unwrap();
        assert!(s.iter().all(|v| (v - 1.0).abs() < 1e-12));
    }

    #[test]
    fn zero_flux_gives_zero_slopes_not_nan() {
        let g = geometry();
        let f = Array2::zeros((12, 12));
        assert!(matches!(
            g.slopes_checked(f.view()),
            Err(SlopeError::NoFlux(_))
        ));
        assert!(g.slopes(f.view()).unwrap().iter().all(|v| *v == 0.0));
        let neg = Array2::from_elem((12, 12), -1.0f32);
        assert!(g.slopes(neg.view()).unwrap().iter().all(|v| v.is_finite()));
    }
}
