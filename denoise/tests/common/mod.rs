//! Helpers shared by the denoiser's integration tests.

use ndarray::Array2;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal, Poisson};
use tetrad_denoise::{DenoiseConfig, Denoiser};

/// The noiseless mean of [`pupil_frame`] at pixel `(r, c)` (e-).
pub fn pupil_mean(h: usize, w: usize, level: f64, phase: f64, (r, c): (usize, usize)) -> f64 {
    let centres = [(0.27, 0.27), (0.27, 0.73), (0.73, 0.73), (0.73, 0.27)];
    let (y, x) = (r as f64 / h as f64, c as f64 / w as f64);
    centres
        .iter()
        .map(|(cy, cx)| {
            let d2 = ((y - cy).powi(2) + (x - cx).powi(2)) / 0.2f64.powi(2);
            if d2 < 1.0 {
                level * (1.0 + 0.3 * (9.0 * x + phase).sin() * (7.0 * y).cos())
            } else {
                0.0
            }
        })
        .sum()
}

/// A four-pupil-like noisy frame (Poisson + Gaussian read noise, some pixels negative): four
/// discs of `level` e- with a sinusoidal pattern whose phase `phase` lets a series drift.
pub fn pupil_frame(h: usize, w: usize, level: f64, phase: f64, seed: u64) -> Array2<f32> {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let read = Normal::new(0.0, 0.8).unwrap();
    Array2::from_shape_fn((h, w), |(r, c)| {
        let m = pupil_mean(h, w, level, phase, (r, c));
        let p = if m > 0.0 {
            Poisson::new(m).unwrap().sample(&mut rng)
        } else {
            0.0
        };
        (p + read.sample(&mut rng)) as f32
    })
}

/// A denoiser of a TOML config.
pub fn denoiser(toml: &str) -> Denoiser {
    Denoiser::new(DenoiseConfig::from_toml_str(toml).unwrap()).unwrap()
}
