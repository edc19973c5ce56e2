//! Synthetic frames with known noise for the integration tests (deterministic seeds).

#![allow(dead_code)]

use ndarray::Array2;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal, Poisson};
use rand_pcg::Pcg64Mcg;

/// Deterministic generator for a test case.
pub fn rng(seed: u64) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64(seed)
}

/// Constant background of 10 e-.
pub fn flat(rows: usize, cols: usize) -> Array2<f64> {
    Array2::from_elem((rows, cols), 10.0)
}

/// Smooth structure: four Gaussian blobs of amplitude 20 and width `min(rows, cols)/8`
/// centred at the quarter points.
pub fn blobs(rows: usize, cols: usize) -> Array2<f64> {
    let width = rows.min(cols) as f64 / 8.0;
    let centres = [(0.25, 0.25), (0.25, 0.75), (0.75, 0.75), (0.75, 0.25)];
    Array2::from_shape_fn((rows, cols), |(r, c)| {
        centres
            .iter()
            .map(|&(fr, fc)| {
                let dr = r as f64 - fr * rows as f64;
                let dc = c as f64 - fc * cols as f64;
                20.0 * (-(dr * dr + dc * dc) / (2.0 * width * width)).exp()
            })
            .sum()
    })
}

/// `clean + N(0, σ²)` as an `f32` frame.
pub fn add_gaussian(clean: &Array2<f64>, sigma: f64, seed: u64) -> Array2<f32> {
    let mut g = rng(seed);
    let normal = Normal::new(0.0, sigma).unwrap();
    clean.mapv(|v| (v + normal.sample(&mut g)) as f32)
}

/// Poisson counts of a flat image of mean `lambda`.
pub fn poisson_flat(rows: usize, cols: usize, lambda: f64, seed: u64) -> Array2<f32> {
    let mut g = rng(seed);
    let poisson = Poisson::new(lambda).unwrap();
    Array2::from_shape_fn((rows, cols), |_| poisson.sample(&mut g) as f32)
}

/// 48×48 four-pupil-like frame: discs of radius 10 px with mean `flux` e- centred at
/// (12,12), (12,36), (36,36), (36,12), Poisson photon noise inside, plus N(0, ron²) read noise
/// everywhere. Returns the frame and the fraction of pixels inside the pupils.
pub fn four_pupils(flux: f64, ron: f64, seed: u64) -> (Array2<f32>, f64) {
    let mut g = rng(seed);
    let poisson = Poisson::new(flux).unwrap();
    let read = Normal::new(0.0, ron).unwrap();
    let centres = [(12.0, 12.0), (12.0, 36.0), (36.0, 36.0), (36.0, 12.0)];
    let mut inside = 0usize;
    let frame = Array2::from_shape_fn((48, 48), |(r, c)| {
        // Pixel centres at integer coordinates.
        let (y, x) = (r as f64, c as f64);
        let in_pupil = centres
            .iter()
            .any(|&(cy, cx)| (y - cy).powi(2) + (x - cx).powi(2) <= 100.0);
        let photons = if in_pupil {
            inside += 1;
            poisson.sample(&mut g)
        } else {
            0.0
        };
        (photons + read.sample(&mut g)) as f32
    });
    (frame, inside as f64 / (48.0 * 48.0))
}
