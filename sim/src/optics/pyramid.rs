//! The modulated pyramid wavefront sensor (FFT optics).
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

use super::telescope::TelescopeConfig;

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
    tilts: Vec<Vec<Complex<f32>>>,
    /// The pyramid mask, transposed (`[u][v]`), as the focal field is held transposed.
    mask_t: Vec<Complex<f32>>,
    fwd: Arc<dyn Fft<f32>>,
    inv: Arc<dyn Fft<f32>>,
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
                        let c = Complex::from_polar(1.0, 2.0 * PI * (sx * j + sy * i) / n as f64);
                        Complex::new(c.re as f32, c.im as f32)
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
        // mask at focal pixel (row v, col u), stored transposed: index u * n + v
        let mask_t = (0..n * n)
            .map(|k| {
                let (u, v) = (freq(k / n), freq(k % n));
                let c = Complex::from_polar(
                    1.0,
                    -2.0 * PI * s * ((u - 0.5).abs() + (v - 0.5).abs()) / n as f64,
                );
                Complex::new(c.re as f32, c.im as f32)
            })
            .collect();
        let mut planner = FftPlanner::<f32>::new();
        Pyramid {
            n,
            res,
            bin: cfg.binning,
            pupil: tel.pupil(),
            tilts,
            mask_t,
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
        let field: Vec<Complex<f32>> = self
            .pupil
            .iter()
            .zip(opd)
            .map(|(a, o)| {
                let c = Complex::from_polar(*a, k * o);
                Complex::new(c.re as f32, c.im as f32)
            })
            .collect();
        let d = self.detector_size();
        let zero = Complex::new(0.0f32, 0.0);
        let scratch_len = self
            .fwd
            .get_inplace_scratch_len()
            .max(self.inv.get_inplace_scratch_len());
        let images: Vec<Vec<f64>> = self
            .tilts
            .par_iter()
            .map_init(
                // buffers reused by each worker: `a` is cleared below, `b` is fully overwritten
                || {
                    (
                        vec![zero; n * n],
                        vec![zero; n * n],
                        vec![zero; scratch_len],
                    )
                },
                |(a, b, scratch), tilt| {
                    a.fill(zero);
                    for i in 0..res {
                        let row = &mut a[(off + i) * n + off..(off + i) * n + off + res];
                        for (j, v) in row.iter_mut().enumerate() {
                            *v = field[i * res + j] * tilt[i * res + j];
                        }
                    }
                    // rows (only the pupil's rows are non-zero), transpose, rows again: b = FFT2(a)ᵀ
                    self.fwd
                        .process_with_scratch(&mut a[off * n..(off + res) * n], scratch);
                    transpose(a, b, n);
                    self.fwd.process_with_scratch(b, scratch);
                    for (x, m) in b.iter_mut().zip(&self.mask_t) {
                        *x *= m;
                    }
                    // inverse: rows of the transposed field, transpose back, rows
                    self.inv.process_with_scratch(b, scratch);
                    transpose(b, a, n);
                    self.inv.process_with_scratch(a, scratch);
                    // intensity binned to the detector
                    let mut img = vec![0.0f64; d * d];
                    for (i, row) in a.chunks_exact(n).enumerate() {
                        let orow = &mut img[(i / self.bin) * d..(i / self.bin + 1) * d];
                        for (o, px) in orow.iter_mut().zip(row.chunks_exact(self.bin)) {
                            *o += px.iter().map(|c| c.norm_sqr()).sum::<f32>() as f64;
                        }
                    }
                    img
                },
            )
            .collect();
        let mut out = vec![0.0; d * d];
        for img in &images {
            for (o, v) in out.iter_mut().zip(img) {
                *o += v;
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

/// `dst = srcᵀ` for `n × n` matrices, in 8 × 8 blocks.
fn transpose(src: &[Complex<f32>], dst: &mut [Complex<f32>], n: usize) {
    const B: usize = 8;
    if !n.is_multiple_of(B) {
        for i in 0..n {
            for j in 0..n {
                dst[j * n + i] = src[i * n + j];
            }
        }
        return;
    }
    for i0 in (0..n).step_by(B) {
        for j0 in (0..n).step_by(B) {
            let mut blk = [[Complex::new(0.0f32, 0.0); B]; B];
            for (r, brow) in blk.iter_mut().enumerate() {
                brow.copy_from_slice(&src[(i0 + r) * n + j0..(i0 + r) * n + j0 + B]);
            }
            for c in 0..B {
                let d = &mut dst[(j0 + c) * n + i0..(j0 + c) * n + i0 + B];
                for (r, v) in d.iter_mut().enumerate() {
                    *v = blk[r][c];
                }
            }
        }
    }
}
