//! The `fit` and `gat` noise models on frames whose noise is known exactly: vertical bands of
//! constant mean (no signal structure inside a band, so every pixel's variance is known),
//! `x = g·Poisson(L/g) + N(0, RON²)` (variance `g·L + RON²`). The tolerances follow from the
//! number of pixels (the statistical error of the estimate), not from what the code happens to
//! give: each is computed in the test from the frame's size and the true variances.

use ndarray::Array2;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal, Poisson};
use rand_pcg::Pcg64Mcg;
use tetrad_noise::{Gat, PoissonGaussianFit, mad_sigma};

const ROWS: usize = 128;
const BAND: usize = 16;

/// A `ROWS × levels.len()·BAND` frame: band j has mean `levels[j]` (frame units), photon
/// counts of gain `gain` (frame units per count) plus Gaussian read noise `ron`.
fn bands(levels: &[f64], gain: f64, ron: f64, seed: u64) -> Array2<f32> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let read = Normal::new(0.0, ron).unwrap();
    let poisson: Vec<Option<Poisson<f64>>> = levels
        .iter()
        .map(|&l| (l > 0.0).then(|| Poisson::new(l / gain).unwrap()))
        .collect();
    Array2::from_shape_fn((ROWS, levels.len() * BAND), |(_, c)| {
        let counts = poisson[c / BAND]
            .as_ref()
            .map_or(0.0, |p| p.sample(&mut rng));
        (gain * counts + read.sample(&mut rng)) as f32
    })
}

/// Standard errors of (a, b) of a fit of `Var = a·L + b` from the diagonal-detail samples the
/// fit uses: `(rows−1)(cols−1)` overlapping 2×2 positions, of which the fit keeps the smoothest
/// third. A sample d² of variance v has Var(d²) = 2v² (Gaussian); overlapping positions share
/// pixels (neighbours' d correlate at −½, so their d² at ¼; summed over the 8 neighbours the
/// variance of a mean of d² is ≈ 3× that of independent samples), hence each kept sample
/// carries the information 1/(3·2v²) on (a, b) through the regressor (L, 1). The positions are
/// spread evenly over the bands. Returns (SE(a), SE(b)).
fn fit_standard_errors(levels: &[f64], gain: f64, ron: f64) -> (f64, f64) {
    let positions = ((ROWS - 1) * (levels.len() * BAND - 1)) as f64;
    let per_band = positions / 3.0 / levels.len() as f64;
    let (mut i11, mut i12, mut i22) = (0.0, 0.0, 0.0);
    for &l in levels {
        let v = gain * l + ron * ron;
        let w = per_band / (3.0 * 2.0 * v * v);
        i11 += w * l * l;
        i12 += w * l;
        i22 += w;
    }
    let det = i11 * i22 - i12 * i12;
    ((i22 / det).sqrt(), (i11 / det).sqrt())
}

/// The fit's (a, b) on a 128×128 frame of eight bands, for four detectors (gain 0.5–2, read
/// noise 0.5–3 e-), six frames each: every estimate within 4 standard errors of the truth
/// ([`fit_standard_errors`]: 3.7 % of a and 9 % of b at gain 1, RON 1); the mean z-score over
/// the six frames within ±2 (its own standard error is 1/√6 ≈ 0.41: no bias beyond a fraction
/// of a standard error), and the z-scores' scatter below 2 (the fit is as precise as the
/// number of pixels allows, to a factor 2).
#[test]
fn blind_fit_recovers_gain_and_read_variance_within_the_statistical_error() {
    let fit = PoissonGaussianFit::default();
    let levels: Vec<f64> = (0..8).map(|j| 8.0 * j as f64).collect();
    for (gain, ron) in [(1.0, 1.0), (2.0, 3.0), (1.0, 0.5), (0.5, 2.0)] {
        let (se_a, se_b) = fit_standard_errors(&levels, gain, ron);
        let (mut za, mut zb) = (Vec::new(), Vec::new());
        for seed in 0..6 {
            let frame = bands(&levels, gain, ron, 100 + seed);
            let (f, _) = fit.fit(frame.view(), None).unwrap();
            let (a, b) = ((f.a - gain) / se_a, (f.b - ron * ron) / se_b);
            eprintln!(
                "gain {gain}, ron {ron}, seed {seed}: a {:.4} ({a:+.2} SE), b {:.4} ({b:+.2} SE); SE {se_a:.4}, {se_b:.4}",
                f.a, f.b
            );
            assert!(
                a.abs() < 4.0,
                "gain {gain} ron {ron} seed {seed}: a {} ({a:+.1} SE)",
                f.a
            );
            assert!(
                b.abs() < 4.0,
                "gain {gain} ron {ron} seed {seed}: b {} ({b:+.1} SE)",
                f.b
            );
            za.push(a);
            zb.push(b);
        }
        for (what, z) in [("a", &za), ("b", &zb)] {
            let n = z.len() as f64;
            let mean = z.iter().sum::<f64>() / n;
            let sd = (z.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
            assert!(
                mean.abs() < 2.0,
                "gain {gain} ron {ron}: {what} biased, mean z {mean:+.2}"
            );
            assert!(
                sd < 2.0,
                "gain {gain} ron {ron}: {what} scatter {sd:.2} standard errors"
            );
        }
    }
}

/// Variance of the GAT of `x = g·p + n`, p ~ Poisson(λ), n ~ N(0, σ²), by a direct sum over the
/// counts and a quadrature of the Gaussian (independent of the crate's tables).
fn gat_variance(lambda: f64, gain: f64, sigma: f64) -> f64 {
    let f = |x: f64| {
        let r = gain * x + 0.375 * gain * gain + sigma * sigma;
        if r > 0.0 { 2.0 / gain * r.sqrt() } else { 0.0 }
    };
    let (mut m1, mut m2) = (0.0, 0.0);
    let mut pk = (-lambda).exp();
    let steps = 400;
    for k in 0..(lambda + 12.0 * lambda.sqrt() + 30.0) as usize {
        if k > 0 {
            pk *= lambda / k as f64;
        }
        // Gaussian quadrature on ±8σ (midpoint rule)
        let (mut e1, mut e2, mut wsum) = (0.0, 0.0, 0.0);
        for i in 0..steps {
            let t = -8.0 + 16.0 * (i as f64 + 0.5) / steps as f64;
            let w = (-0.5 * t * t).exp();
            let v = f(gain * k as f64 + sigma * t);
            e1 += w * v;
            e2 += w * v * v;
            wsum += w;
        }
        m1 += pk * e1 / wsum;
        m2 += pk * e2 / wsum;
    }
    m2 - m1 * m1
}

/// The GAT with the detector's gain and read noise makes the noise of every band unit: each
/// band's sample variance (2048 pixels) equals the exact variance of the transform (computed
/// here by direct sums) within 4 standard errors (SE = v·√(2/(n−1)), 3.1 %), the exact
/// variance is within 10 % of 1 from 3 counts per pixel and within 1 % from 20 (what the
/// denoiser's `gat` model assumes: σ = 1 in the stabilised domain), and the MAD σ̂ of the whole
/// stabilised frame is 1 within 4 of its standard errors (1.166/√n for n Haar coefficients).
#[test]
fn gat_stabilises_known_poisson_gaussian_frames_to_unit_variance() {
    let levels = [6.0, 10.0, 20.0, 40.0, 80.0];
    for (gain, ron) in [(1.0, 1.0), (2.0, 3.0), (0.5, 0.5)] {
        let g = Gat::new(gain, ron, 0.0).unwrap();
        let frame = bands(&levels, gain, ron, 7);
        let z = frame.mapv(|x| g.forward(f64::from(x)) as f32);
        let mut exact_mean = 0.0;
        for (j, &l) in levels.iter().enumerate() {
            let band: Vec<f64> = z
                .slice(ndarray::s![.., j * BAND..(j + 1) * BAND])
                .iter()
                .map(|&v| f64::from(v))
                .collect();
            let n = band.len() as f64;
            let mean = band.iter().sum::<f64>() / n;
            let var = band.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
            let counts = l / gain;
            let exact = gat_variance(counts, gain, ron);
            exact_mean += exact / levels.len() as f64;
            let se = exact * (2.0 / (n - 1.0)).sqrt();
            eprintln!(
                "gain {gain}, ron {ron}, {counts} counts: sample variance {var:.4}, exact {exact:.4}, SE {se:.4}"
            );
            assert!(
                (var - exact).abs() < 4.0 * se,
                "gain {gain} ron {ron} {counts} counts: variance {var} vs exact {exact} (SE {se})"
            );
            if counts >= 3.0 {
                assert!((exact - 1.0).abs() < 0.1, "{counts} counts: {exact}");
            }
            if counts >= 20.0 {
                assert!((exact - 1.0).abs() < 0.01, "{counts} counts: {exact}");
            }
        }
        let sigma = mad_sigma(z.view()).unwrap();
        let n_hh = (z.nrows() / 2 * (z.ncols() / 2)) as f64;
        let se = 1.166 / n_hh.sqrt();
        eprintln!("gain {gain}, ron {ron}: MAD σ̂ {sigma:.4} (SE {se:.4})");
        assert!(
            (sigma - exact_mean.sqrt()).abs() < 4.0 * se,
            "gain {gain} ron {ron}: MAD σ̂ {sigma} vs {}",
            exact_mean.sqrt()
        );
    }
}
