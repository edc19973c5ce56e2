//! The GAT inverse bias (Monte Carlo), the blind Poisson–Gaussian fit on synthetic frames, and
//! the photon + read variance map against the sample variance of simulated pixels.

use ndarray::Array2;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal, Poisson};
use rand_pcg::Pcg64Mcg;
use tetrad_noise::{DetectorNoise, Gat, GatInverse, PhotonReadMap, PoissonGaussianFit};

/// Mean of f(x) over `n` Monte Carlo draws of x = Poisson(λ) + N(0, σ²).
fn mc_mean_f(g: &Gat, lam: f64, sigma: f64, n: usize, seed: u64) -> f64 {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let p = Poisson::new(lam).unwrap();
    let r = Normal::new(0.0, sigma).unwrap();
    (0..n)
        .map(|_| {
            let x: f64 = p.sample(&mut rng) + r.sample(&mut rng);
            g.forward(x)
        })
        .sum::<f64>()
        / n as f64
}

/// "GAT inverse bias < 1 % of the mean at ≥ 2 counts per pixel": the inverse of the Monte
/// Carlo mean of f (what an ideal denoiser would return) against λ.
#[test]
fn exact_unbiased_inverse_bias_below_one_percent_from_two_counts() {
    let n = 400_000;
    for sigma in [0.1, 1.0, 3.0] {
        let g = Gat::new(1.0, sigma, 0.0).unwrap();
        for (i, lam) in [2.0, 3.0, 5.0, 20.0, 100.0].into_iter().enumerate() {
            let d = mc_mean_f(&g, lam, sigma, n, 100 + i as u64);
            let exact = g.inverse(d, GatInverse::Exact);
            let closed = g.inverse(d, GatInverse::ClosedForm);
            let alg = g.inverse(d, GatInverse::Algebraic);
            let bias = (exact - lam) / lam;
            eprintln!(
                "sigma {sigma} lambda {lam}: exact {:+.3} %, closed form {:+.3} %, algebraic {:+.2} %",
                100.0 * bias,
                100.0 * (closed - lam) / lam,
                100.0 * (alg - lam) / lam
            );
            assert!(bias.abs() < 0.01, "sigma {sigma}, lambda {lam}: {bias}");
            // the algebraic inverse is visibly biased at these counts (the test can fail)
            if lam <= 5.0 {
                assert!((alg - lam) / lam < -0.03);
            }
        }
    }
}

/// Gain and offset are honoured: x = α·Poisson(λ) + N(μ, σ²).
#[test]
fn gat_with_gain_and_offset() {
    let (alpha, sigma, mu) = (2.0, 1.5, -3.0);
    let g = Gat::new(alpha, sigma, mu).unwrap();
    let lam = 6.0;
    let mut rng = Pcg64Mcg::seed_from_u64(9);
    let p = Poisson::new(lam).unwrap();
    let r = Normal::new(mu, sigma).unwrap();
    let n = 300_000;
    let (mut s, mut s2) = (0.0, 0.0);
    for _ in 0..n {
        let x: f64 = alpha * p.sample(&mut rng) + r.sample(&mut rng);
        let f = g.forward(x);
        s += f;
        s2 += f * f;
    }
    let mean = s / n as f64;
    let var = s2 / n as f64 - mean * mean;
    // stabilised: variance ≈ 1 at a few counts
    assert!((var - 1.0).abs() < 0.06, "variance {var}");
    let back = g.inverse(mean, GatInverse::Exact);
    let want = alpha * lam + mu;
    assert!((back - want).abs() < 0.01 * alpha * lam, "{back} vs {want}");
}

/// Four bright disks on a dark background, Poisson–Gaussian noise.
fn pupils(peak: f64, a: f64, ron: f64, seed: u64) -> (Array2<f64>, Array2<f32>) {
    let clean = Array2::from_shape_fn((64, 64), |(r, c)| {
        let mut s = 0.0;
        for (cy, cx) in [(16.0, 16.0), (16.0, 48.0), (48.0, 48.0), (48.0, 16.0)] {
            let d = ((r as f64 - cy).powi(2) + (c as f64 - cx).powi(2)).sqrt();
            if d < 12.0 {
                s += peak * (0.4 + 0.6 * (1.0 - d / 12.0));
            }
        }
        s
    });
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let rd = Normal::new(0.0, ron).unwrap();
    let noisy = clean.mapv(|m| {
        let counts = if m > 0.0 {
            Poisson::new(m / a).unwrap().sample(&mut rng)
        } else {
            0.0
        };
        (a * counts + rd.sample(&mut rng)) as f32
    });
    (clean, noisy)
}

#[test]
fn blind_fit_recovers_gain_and_read_variance() {
    let fit = PoissonGaussianFit::default();
    for (peak, a, ron) in [(40.0, 1.0, 1.0), (60.0, 2.0, 3.0), (20.0, 1.0, 0.3)] {
        let mut ea = Vec::new();
        let mut eb = Vec::new();
        for seed in 0..4 {
            let (_, noisy) = pupils(peak, a, ron, seed);
            let (f, _) = fit.fit(noisy.view(), None).unwrap();
            ea.push(f.a);
            eb.push(f.b);
        }
        let ma = ea.iter().sum::<f64>() / 4.0;
        let mb = eb.iter().sum::<f64>() / 4.0;
        eprintln!("peak {peak} a {a} ron {ron}: fitted a {ma:.3}, b {mb:.3}");
        // pupil edges still leak some signal into the mid-level bins (see the fit docs)
        assert!((ma - a).abs() < 0.3 * a, "a: {ma} vs {a}");
        assert!(
            (mb - ron * ron).abs() < 0.2 * ron * ron + 0.05,
            "b: {mb} vs {}",
            ron * ron
        );
    }
    // a masked hot pixel does not move the fit
    let (_, mut noisy) = pupils(40.0, 1.0, 1.0, 0);
    let (clean_fit, _) = fit.fit(noisy.view(), None).unwrap();
    noisy[[20, 20]] = 5000.0;
    let mut mask = Array2::from_elem((64, 64), true);
    mask[[20, 20]] = false;
    let (masked_fit, _) = fit.fit(noisy.view(), Some(mask.view())).unwrap();
    assert!((masked_fit.a - clean_fit.a).abs() < 0.05 * clean_fit.a);
}

/// The map on the noiseless pilot is the per-pixel variance of the simulated detector.
#[test]
fn variance_map_matches_simulated_pixels() {
    let det = DetectorNoise {
        ron: 1.5,
        ..DetectorNoise::default()
    };
    let model = PhotonReadMap {
        detector: det,
        pilot_smoothing: 1.5,
    };
    let (clean, _) = pupils(10.0, 1.0, 1.5, 0);
    let pilot = clean.mapv(|v| v as f32);
    let v = model
        .variance_map(pilot.view(), Some(pilot.view()), None)
        .unwrap();
    let draws = 400;
    let mut acc = Array2::<f64>::zeros(clean.dim());
    for seed in 0..draws {
        let (_, noisy) = pupils(10.0, 1.0, 1.5, 1000 + seed);
        acc.zip_mut_with(&noisy, |a, &x| *a += 0.0 + f64::from(x));
    }
    let mean = acc.mapv(|s| s / draws as f64);
    let mut acc2 = Array2::<f64>::zeros(clean.dim());
    for seed in 0..draws {
        let (_, noisy) = pupils(10.0, 1.0, 1.5, 1000 + seed);
        ndarray::Zip::from(&mut acc2)
            .and(&noisy)
            .and(&mean)
            .for_each(|a, &x, &m| *a += (f64::from(x) - m).powi(2));
    }
    let ratio: f64 = acc2
        .iter()
        .zip(v.iter())
        .map(|(s, &p)| s / (draws - 1) as f64 / f64::from(p))
        .sum::<f64>()
        / v.len() as f64;
    assert!((ratio - 1.0).abs() < 0.02, "{ratio}");
    // a shape mismatch is an error naming the pilot
    let small = Array2::<f32>::zeros((4, 4));
    let e = model
        .variance_map(pilot.view(), Some(small.view()), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("pilot"), "{e}");
}
