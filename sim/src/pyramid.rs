//! Telescope pupil, source photometry and the modulated pyramid wavefront sensor (FFT optics).
//!
//! The PyWFS model: the pupil field `A·exp(2πi·OPD/λ)` (with the modulation tilt of each
//! modulation point and a half-pixel tilt that centres the PSF on the pyramid apex, which sits
//! between four focal-plane pixels) is zero-padded to `fft_size`, Fourier transformed to the
//! focal plane, multiplied by the four-faced pyramid phase mask
//! `exp(−2πi·s·(|u − ½| + |v − ½|)/N)` (faces that move the four pupil images by ±s pixels),
//! transformed back, and its intensity summed over the modulation points. The pupil-plane image
//! is binned to the detector and normalised to the photons of the frame (the FFT optics conserve
//! energy, so the normalisation is exact). For the paper's VLT system: 80 px pupil in 192 px
//! (2.4 px per λ/D), s = 48 px, 4×4 binning → 48×48 detector with 20 px pupils 4 px apart and a
//! 2 px edge, exactly OOPAO's geometry.

use std::f64::consts::PI;
use std::sync::Arc;

use rayon::prelude::*;
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};
use serde::{Deserialize, Serialize};

/// Telescope: circular pupil sampled on a square grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TelescopeConfig {
    /// Diameter (m).
    pub diameter: f64,
    /// Central obstruction (fraction of the diameter).
    pub obstruction: f64,
    /// Pixels across the pupil.
    pub resolution: usize,
    /// Loop rate (Hz): one WFS frame per loop step.
    pub frequency: f64,
}

impl TelescopeConfig {
    /// Pupil pixel size (m).
    pub fn pixel(&self) -> f64 {
        self.diameter / self.resolution as f64
    }

    /// Pupil transmission (0/1), row-major `resolution²`: pixel centres within the annulus.
    pub fn pupil(&self) -> Vec<f64> {
        let n = self.resolution;
        let c = (n as f64 - 1.0) / 2.0;
        let r_out = n as f64 / 2.0;
        let r_in = self.obstruction * r_out;
        (0..n * n)
            .map(|k| {
                let (i, j) = ((k / n) as f64 - c, (k % n) as f64 - c);
                let r = (i * i + j * j).sqrt();
                if r <= r_out && r >= r_in { 1.0 } else { 0.0 }
            })
            .collect()
    }

    /// Collecting area (m²) from the sampled pupil.
    pub fn area(&self) -> f64 {
        self.pupil().iter().sum::<f64>() * self.pixel().powi(2)
    }
}

/// Source photometry: photons on the WFS per frame from the magnitude.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Photometry {
    /// WFS band centre (m).
    pub wavelength: f64,
    /// Photons s⁻¹ m⁻² for a magnitude-0 star in the band (above the atmosphere).
    pub zero_point: f64,
    /// Total throughput to the WFS detector (optics × QE).
    pub throughput: f64,
}

impl Photometry {
    /// Photons per frame on the whole WFS detector.
    pub fn photons_per_frame(&self, magnitude: f64, tel: &TelescopeConfig) -> f64 {
        self.zero_point * 10f64.powf(-0.4 * magnitude) * tel.area() * self.throughput
            / tel.frequency
    }
}

/// Pyramid WFS parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PyramidConfig {
    /// FFT size (pixels); `fft_size / pupil resolution` pixels per λ/D in the focal plane.
    pub fft_size: usize,
    /// Pupil-image shift of each pyramid face (pixels of the FFT grid).
    pub face_shift: usize,
    /// Modulation radius (λ/D).
    pub modulation: f64,
    /// Modulation points on the circle.
    pub modulation_points: usize,
    /// Binning from the FFT grid to the detector.
    pub binning: usize,
}

/// A planned pyramid WFS.
pub struct Pyramid {
    n: usize,
    res: usize,
    bin: usize,
    pupil: Vec<f64>,
    /// Pupil-plane phasors of the modulation points (tilt + half-pixel centring), `res²` each.
    tilts: Vec<Vec<Complex<f64>>>,
    mask: Vec<Complex<f64>>,
    fwd: Arc<dyn Fft<f64>>,
    inv: Arc<dyn Fft<f64>>,
    wavelength: f64,
}

impl std::fmt::Debug for Pyramid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pyramid")
            .field("fft_size", &self.n)
            .field("resolution", &self.res)
            .field("binning", &self.bin)
            .field("modulation_points", &self.tilts.len())
            .finish()
    }
}

impl Pyramid {
    /// Plan the sensor for a telescope and wavelength.
    pub fn new(cfg: &PyramidConfig, tel: &TelescopeConfig, wavelength: f64) -> Self {
        let (n, res) = (cfg.fft_size, tel.resolution);
        let sampling = n as f64 / res as f64; // focal-plane pixels per λ/D
        let r_px = cfg.modulation * sampling;
        let npts = cfg.modulation_points.max(1);
        let tilts = (0..npts)
            .map(|p| {
                let th = 2.0 * PI * p as f64 / npts as f64;
                let (sx, sy) = if cfg.modulation > 0.0 {
                    (r_px * th.cos() + 0.5, r_px * th.sin() + 0.5)
                } else {
                    (0.5, 0.5)
                };
                (0..res * res)
                    .map(|k| {
                        let (i, j) = ((k / res) as f64, (k % res) as f64);
                        Complex::from_polar(1.0, 2.0 * PI * (sx * j + sy * i) / n as f64)
                    })
                    .collect()
            })
            .collect();
        let s = cfg.face_shift as f64;
        let freq = |k: usize| {
            if k < n / 2 {
                k as f64
            } else {
                k as f64 - n as f64
            }
        };
        let mask = (0..n * n)
            .map(|k| {
                let (v, u) = (freq(k / n), freq(k % n));
                Complex::from_polar(
                    1.0,
                    -2.0 * PI * s * ((u - 0.5).abs() + (v - 0.5).abs()) / n as f64,
                )
            })
            .collect();
        let mut planner = FftPlanner::<f64>::new();
        Pyramid {
            n,
            res,
            bin: cfg.binning,
            pupil: tel.pupil(),
            tilts,
            mask,
            fwd: planner.plan_fft_forward(n),
            inv: planner.plan_fft_inverse(n),
            wavelength,
        }
    }

    /// Detector side (pixels).
    pub fn detector_size(&self) -> usize {
        self.n / self.bin
    }

    /// The noise-free detector frame (photons per pixel, row-major) for a pupil OPD (m,
    /// `resolution²`) and a photon budget.
    pub fn frame(&self, opd: &[f64], photons: f64) -> Vec<f64> {
        let (n, res) = (self.n, self.res);
        let off = (n - res) / 2;
        let k = 2.0 * PI / self.wavelength;
        let field: Vec<Complex<f64>> = self
            .pupil
            .iter()
            .zip(opd)
            .map(|(a, o)| Complex::from_polar(*a, k * o))
            .collect();
        let images: Vec<Vec<f64>> = self
            .tilts
            .par_iter()
            .map(|tilt| {
                let mut buf = vec![Complex::new(0.0, 0.0); n * n];
                for i in 0..res {
                    for j in 0..res {
                        buf[(off + i) * n + off + j] = field[i * res + j] * tilt[i * res + j];
                    }
                }
                fft2(&self.fwd, &mut buf, n, Some(off..off + res));
                for (b, m) in buf.iter_mut().zip(&self.mask) {
                    *b *= m;
                }
                fft2(&self.inv, &mut buf, n, None);
                buf.iter().map(|c| c.norm_sqr()).collect()
            })
            .collect();
        let d = self.detector_size();
        let mut out = vec![0.0; d * d];
        for img in &images {
            for i in 0..n {
                for j in 0..n {
                    out[(i / self.bin) * d + j / self.bin] += img[i * n + j];
                }
            }
        }
        let total: f64 = out.iter().sum();
        if total > 0.0 {
            let s = photons / total;
            for v in out.iter_mut() {
                *v *= s;
            }
        }
        out
    }
}

/// 2D FFT in place (rows, then columns); `rows` limits the row pass to the rows that can be
/// non-zero.
fn fft2(
    fft: &Arc<dyn Fft<f64>>,
    buf: &mut [Complex<f64>],
    n: usize,
    rows: Option<std::ops::Range<usize>>,
) {
    let rows = rows.unwrap_or(0..n);
    fft.process(&mut buf[rows.start * n..rows.end * n]);
    let mut col = vec![Complex::new(0.0, 0.0); n];
    for j in 0..n {
        for i in 0..n {
            col[i] = buf[i * n + j];
        }
        fft.process(&mut col);
        for i in 0..n {
            buf[i * n + j] = col[i];
        }
    }
}
