//! Pyramid frames at any detector size, for timing and testing a frame processor at scale.
//!
//! [`scaled_frames`] makes the frames of the paper's VLT system (`vlt-paper`) scaled to a
//! detector of `size × size` pixels: the same 0.4 m subapertures, 0.1 m pupil pixels, 4 × 4
//! binning, modulation and photometry per subaperture, on a telescope of `8 m · size / 48`
//! (240² is a 40 m, 100-subaperture telescope, the ELT's first-light SCAO class; 480² an 80 m
//! one). So the photons per pixel at a magnitude, and with them the noise regime of every
//! pixel, are the same at every size: only the frame grows.
//!
//! The wavefront is what a corrected loop leaves at best, the *fitting error*: each frame's
//! atmosphere (frozen flow at the frame rate, the preset's five layers) with the spatial
//! frequencies a DM of 0.4 m pitch corrects (|fx|, |fy| ≤ 1/(2 · 0.4 m)) removed exactly (the
//! screens are periodic: one whole period is filtered by FFT, with no edge), and piston
//! removed. Its RMS matches the von Kármán spectrum integrated outside that band (85 nm; the
//! test checks it within 10 %). It is not a closed-loop residual (no servo lag, no noise
//! propagation), so it is smaller than the loop's; for a processor's cost, what matters is
//! the frame's size and its photon statistics, which are the loop's.
//!
//! Noisy frames draw photon and read noise as the loop's detector does (the preset's detector,
//! one draw per pixel in row-major order), from `seed`.

use rand::SeedableRng;
use rand_distr::Normal;
use rand_pcg::Pcg64Mcg;
use rustfft::FftPlanner;
use rustfft::num_complex::Complex;

use crate::config::ScaoConfig;
use crate::detector::{Defect, read_pixel};
use crate::error::SimError;
use crate::optics::atmosphere::Atmosphere;
use crate::optics::fft::fft2;
use crate::optics::pyramid::Pyramid;

/// The frames of [`scaled_frames`].
#[derive(Clone, Debug)]
pub struct ScaledFrames {
    /// Detector side (pixels).
    pub size: usize,
    /// Telescope diameter (m).
    pub diameter: f64,
    /// Subapertures across the pupil.
    pub subapertures: usize,
    /// The noiseless frames (photons per pixel), `frames × size²`, row-major.
    pub noiseless: Vec<Vec<f64>>,
    /// Per magnitude: the magnitude and its noisy frames (e- per pixel).
    pub noisy: Vec<(f64, Vec<Vec<f64>>)>,
    /// RMS of the fitting-error OPD over the pupil, mean over the frames (nm).
    pub opd_rms_nm: f64,
}

impl ScaledFrames {
    /// `frames` (e.g. [`ScaledFrames::noiseless`] or one magnitude's noisy frames) as an f32
    /// stack `[frames, size, size]`, as the denoiser and the `.npy` writers take them.
    pub fn stack(&self, frames: &[Vec<f64>]) -> ndarray::Array3<f32> {
        let d = self.size;
        ndarray::Array3::from_shape_fn((frames.len(), d, d), |(f, r, c)| {
            frames[f][r * d + c] as f32
        })
    }
}

/// The `vlt-paper` system scaled to a `size × size` detector (`size` a positive multiple of
/// 12, so that the pupil has a whole number of pixels and the FFT grid of the pyramid has
/// the preset's proportions), as a configuration (its atmosphere's screens cover the pupil).
pub fn scaled_config(size: usize) -> Result<ScaoConfig, SimError> {
    if size == 0 || !size.is_multiple_of(12) {
        return Err(SimError::Config {
            key: "size".into(),
            reason: format!("the detector side must be a positive multiple of 12, got {size}"),
        });
    }
    let text = crate::presets::preset("vlt-paper").expect("built-in preset");
    let mut cfg = ScaoConfig::from_toml_str(text)?;
    // vlt-paper: 48 px detector, 80 px pupil, FFT 192, face shift 48, binning 4
    cfg.telescope.resolution = size * 5 / 3;
    cfg.telescope.diameter = 8.0 * size as f64 / 48.0;
    cfg.pyramid.fft_size = size * 4;
    cfg.pyramid.face_shift = size;
    // periodic screens at least twice the pupil (a power of two)
    let need = 2 * cfg.telescope.resolution;
    cfg.atmosphere.screen_pixels = need.next_power_of_two().max(cfg.atmosphere.screen_pixels);
    cfg.dm.actuators = size * 5 / 12 + 1;
    Ok(cfg)
}

/// `n_frames` consecutive frames of the scaled system ([`scaled_config`]) at 1 kHz: noiseless,
/// and noisy at each of `magnitudes` (photon + read noise as the loop's detector), with the
/// atmosphere from `seed` and the noise from `seed + 1`. The photons of a noiseless frame are
/// those of the first magnitude (or of magnitude 10 with none).
pub fn scaled_frames(
    size: usize,
    n_frames: usize,
    magnitudes: &[f64],
    seed: u64,
) -> Result<ScaledFrames, SimError> {
    let cfg = scaled_config(size)?;
    for (i, m) in magnitudes.iter().enumerate() {
        if !m.is_finite() {
            return Err(SimError::Config {
                key: format!("magnitudes[{i}]"),
                reason: format!("must be finite, got {m}"),
            });
        }
    }
    let tel = &cfg.telescope;
    let res = tel.resolution;
    let pyramid = Pyramid::new(&cfg.pyramid, tel, cfg.photometry.wavelength);
    let atmosphere = Atmosphere::new(cfg.atmosphere.clone(), tel.pixel(), seed);
    let pupil = tel.pupil();
    let inside: Vec<usize> = (0..res * res).filter(|&p| pupil[p] > 0.0).collect();
    // the DM's correctable band |fx|, |fy| ≤ 1/(2 pitch), removed exactly: the screens are
    // periodic, so the pupil-pixel sampling of one whole period (m pupil pixels, m · ovs
    // screen pixels) is a periodic field and its FFT has no edge to ring at
    let ovs = cfg.atmosphere.oversampling.max(1);
    let m = cfg.atmosphere.screen_pixels / ovs;
    if m < res {
        return Err(SimError::Config {
            key: "atmosphere.screen_pixels".into(),
            reason: format!(
                "a screen period of {m} pupil pixels is smaller than the pupil ({res})"
            ),
        });
    }
    let pitch = tel.diameter / (cfg.dm.actuators - 1) as f64;
    let f_cut = 1.0 / (2.0 * pitch);
    let df = 1.0 / (m as f64 * tel.pixel());
    let mut planner = FftPlanner::<f64>::new();
    let (fwd, inv) = (planner.plan_fft_forward(m), planner.plan_fft_inverse(m));
    let freq = |k: usize| {
        (if k < m / 2 {
            k as f64
        } else {
            k as f64 - m as f64
        }) * df
    };
    let mut opd = vec![0.0; m * m];
    let mut buf = vec![Complex::new(0.0, 0.0); m * m];
    let mut wavefronts = Vec::with_capacity(n_frames);
    let mut rms_sum = 0.0;
    for f in 0..n_frames {
        atmosphere.opd_into(f as f64 / tel.frequency, m, &mut opd);
        for (b, &o) in buf.iter_mut().zip(&opd) {
            *b = Complex::new(o, 0.0);
        }
        fft2(fwd.as_ref(), &mut buf, m, 0..m);
        for (k, v) in buf.iter_mut().enumerate() {
            if freq(k / m).abs() <= f_cut && freq(k % m).abs() <= f_cut {
                *v = Complex::new(0.0, 0.0);
            }
        }
        fft2(inv.as_ref(), &mut buf, m, 0..m);
        let scale = 1.0 / (m * m) as f64;
        let mut hp: Vec<f64> = (0..res * res)
            .map(|p| buf[(p / res) * m + p % res].re * scale)
            .collect();
        let mean = inside.iter().map(|&p| hp[p]).sum::<f64>() / inside.len() as f64;
        let mut ss = 0.0;
        for (p, v) in hp.iter_mut().enumerate() {
            if pupil[p] > 0.0 {
                *v -= mean;
                ss += *v * *v;
            } else {
                *v = 0.0;
            }
        }
        rms_sum += (ss / inside.len() as f64).sqrt();
        wavefronts.push(hp);
    }
    let photons = |mag: f64| cfg.photometry.photons_per_frame(mag, tel);
    let ref_mag = magnitudes.first().copied().unwrap_or(10.0);
    let unit: Vec<Vec<f64>> = wavefronts.iter().map(|w| pyramid.frame(w, 1.0)).collect();
    let scaled = |v: &[f64], s: f64| v.iter().map(|x| x * s).collect::<Vec<f64>>();
    let noiseless = unit.iter().map(|u| scaled(u, photons(ref_mag))).collect();
    let det = &cfg.detector;
    let ron = Normal::new(0.0, det.ron.max(0.0)).map_err(|e| SimError::Config {
        key: "detector.ron".into(),
        reason: e.to_string(),
    })?;
    let mut noisy = Vec::with_capacity(magnitudes.len());
    for (mi, &mag) in magnitudes.iter().enumerate() {
        let mut rng = Pcg64Mcg::seed_from_u64((seed + 1) ^ ((mi as u64) << 40));
        let p = photons(mag);
        let frames = unit
            .iter()
            .map(|u| {
                u.iter()
                    .map(|&e| read_pixel(det, e * p, Defect::Good, &mut rng, &ron))
                    .collect()
            })
            .collect();
        noisy.push((mag, frames));
    }
    Ok(ScaledFrames {
        size,
        diameter: tel.diameter,
        subapertures: size * 5 / 12,
        noiseless,
        noisy,
        opd_rms_nm: rms_sum / n_frames.max(1) as f64 * 1e9,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scaled_system_at_48_is_the_preset_and_frames_keep_photons_per_pixel() {
        let cfg = scaled_config(48).unwrap();
        let preset =
            ScaoConfig::from_toml_str(crate::presets::preset("vlt-paper").unwrap()).unwrap();
        assert_eq!(cfg.telescope, preset.telescope);
        assert_eq!(cfg.pyramid, preset.pyramid);
        assert_eq!(cfg.dm, preset.dm);
        assert!(scaled_config(50).is_err());
        let a = scaled_frames(48, 2, &[12.0], 3).unwrap();
        let b = scaled_frames(96, 2, &[12.0], 3).unwrap();
        assert_eq!(a.noiseless[0].len(), 48 * 48);
        assert_eq!(b.noiseless[0].len(), 96 * 96);
        assert_eq!(b.subapertures, 40);
        // the flux per pupil area is the same: total photons scale with the pixel count
        let sum = |v: &[f64]| v.iter().sum::<f64>();
        let ratio = sum(&b.noiseless[0]) / sum(&a.noiseless[0]);
        let area = scaled_config(96).unwrap().telescope.area()
            / scaled_config(48).unwrap().telescope.area();
        assert!((ratio / area - 1.0).abs() < 1e-9, "{ratio} vs {area}");
        assert!((3.9..4.1).contains(&ratio), "{ratio}");
        // the fitting error against theory: the von Kármán phase PSD (500 nm) integrated
        // outside the DM's square band |fx|, |fy| ≤ 1/(2·0.4 m), up to the screens' Nyquist
        // frequency (10 m⁻¹ at 0.05 m; point sampling at 0.1 m folds that power back in)
        let (r0, l0) = (0.15, 25.0);
        let (fc, fmax, df) = (1.25, 10.0, 0.01);
        let n = (fmax / df) as i64;
        let mut var = 0.0;
        for i in -n..n {
            for j in -n..n {
                let (fx, fy) = ((i as f64 + 0.5) * df, (j as f64 + 0.5) * df);
                if fx.abs() > fc || fy.abs() > fc {
                    let f = (fx * fx + fy * fy).sqrt();
                    var += crate::optics::atmosphere::von_karman_psd(f, r0, l0) * df * df;
                }
            }
        }
        let theory_nm = var.sqrt() * 500.0 / (2.0 * std::f64::consts::PI);
        let rel = a.opd_rms_nm / theory_nm - 1.0;
        assert!(
            rel.abs() < 0.1,
            "fitting error {} nm vs {theory_nm} nm",
            a.opd_rms_nm
        );
        // noise: the noisy frame's mean over the detector is the noiseless one's within noise
        let (_, frames) = &a.noisy[0];
        let d = sum(&frames[0]) - sum(&a.noiseless[0]);
        let sd = (sum(&a.noiseless[0]) + 48.0 * 48.0).sqrt();
        assert!(d.abs() < 5.0 * sd, "{d} vs {sd}");
        // seeded
        let again = scaled_frames(48, 2, &[12.0], 3).unwrap();
        assert_eq!(again.noisy[0].1, a.noisy[0].1);
    }
}
