//! Accuracy of every estimator on synthetic frames with known noise.
//!
//! Tolerances (relative error of σ) were set from a 200-seed survey (`tests/survey.rs`,
//! `accuracy_survey`), with margin over the worst case seen there:
//!
//! | frame | MAD | Chen | multilayer ("paper") |
//! | --- | --- | --- | --- |
//! | 128×128, Gaussian, flat or blobs | 10% | 10% | 10% |
//! | 48×48, Gaussian, flat or blobs | 20% | 20% | 20% |
//! | 128×128, Poisson λ = 10, 50 | 10% | 10% | 10% |
//! | 48×48, Poisson λ = 10, 50 | 20% | 20% | 20% |
//!
//! On 48×48 one σ estimate has a spread of ~5% (MAD: median of 576 diagonal coefficients) or
//! ~3% (Chen, multilayer), with a −2% bias for Chen; the MAD of integer Poisson counts is
//! also quantised (|HH| takes half-integer values), hence the looser 48×48 bounds.

mod common;

use common::*;
use ndarray::Array2;
use tetrad_noise::*;

const SIGMAS: [f64; 3] = [0.5, 1.0, 3.0];

fn models() -> Vec<Box<dyn NoiseModel>> {
    EstimatorKind::ALL
        .iter()
        .map(EstimatorKind::build)
        .collect()
}

fn tolerance(size: usize) -> f64 {
    if size >= 128 { 0.10 } else { 0.20 }
}

/// Checks every model on one frame and returns the σ per model, in [`EstimatorKind::ALL`] order.
fn check_all(frame: &Array2<f32>, truth: f64, tol: f64, what: &str) -> Vec<f64> {
    let mut out = Vec::new();
    for model in models() {
        let estimate = model.estimate(frame.view()).unwrap();
        assert_eq!(estimate.sigma_map.dim(), frame.dim());
        let sigma = f64::from(
            estimate
                .uniform_sigma()
                .expect("global estimators are uniform"),
        );
        let rel = sigma / truth - 1.0;
        assert!(
            rel.abs() <= tol,
            "{what}: {} gave σ = {sigma:.4} for σ_true = {truth:.4} ({:+.1}% > ±{:.0}%)",
            model.name(),
            100.0 * rel,
            100.0 * tol
        );
        out.push(sigma);
    }
    out
}

#[test]
fn gaussian_noise_flat_and_structured() {
    for size in [48usize, 128] {
        for (label, clean) in [("flat", flat(size, size)), ("blobs", blobs(size, size))] {
            for (i, &sigma) in SIGMAS.iter().enumerate() {
                let seed = 1000 * size as u64 + 10 * i as u64 + u64::from(label == "blobs");
                let frame = add_gaussian(&clean, sigma, seed);
                let what = format!("{size}x{size} {label} σ={sigma}");
                let got = check_all(&frame, sigma, tolerance(size), &what);
                println!("{what}: paper/chen/mad = {got:.4?}");
            }
        }
    }
}

#[test]
fn free_functions_agree_with_models() {
    let frame = add_gaussian(&blobs(64, 64), 1.0, 7);
    let report = multilayer_sigma(frame.view(), &MultilayerParams::default()).unwrap();
    let built: Vec<f32> = models()
        .iter()
        .map(|m| m.estimate(frame.view()).unwrap().uniform_sigma().unwrap())
        .collect();
    assert_eq!(built[0], report.sigma as f32);
    assert_eq!(built[1], chen_sigma(frame.view(), 8).unwrap() as f32);
    assert_eq!(built[2], mad_sigma(frame.view()).unwrap() as f32);
    assert_eq!(report.pca_per_layer.len(), 3);
    assert_eq!(report.mad_per_layer.len(), 3);
    assert!((1..=3).contains(&report.layers_kept));
}

#[test]
fn poisson_noise_flat() {
    for size in [48usize, 128] {
        for lambda in [10.0f64, 50.0] {
            let frame = poisson_flat(size, size, lambda, 77 + size as u64 + lambda as u64);
            let what = format!("{size}x{size} Poisson λ={lambda}");
            let got = check_all(&frame, lambda.sqrt(), tolerance(size), &what);
            println!(
                "{what} (σ_true = {:.4}): paper/chen/mad = {got:.4?}",
                lambda.sqrt()
            );
        }
    }
}

#[test]
fn low_flux_poisson_pca_estimators() {
    // Below 1 e-/px the PCA estimators still see the (pixel-averaged) variance; MAD does not
    // (see the `mad` module docs), so it is only printed here.
    for lambda in [0.2f64, 1.0] {
        let frame = poisson_flat(48, 48, lambda, 5150 + lambda as u64);
        let truth = lambda.sqrt();
        let chen = chen_sigma(frame.view(), 8).unwrap();
        let paper = multilayer_sigma(frame.view(), &MultilayerParams::default())
            .unwrap()
            .sigma;
        let mad = mad_sigma(frame.view()).unwrap();
        println!(
            "48x48 Poisson λ={lambda} (σ_true {truth:.3}): paper {paper:.3} chen {chen:.3} mad {mad:.3}"
        );
        for (name, sigma) in [("chen", chen), ("paper", paper)] {
            assert!(
                (sigma / truth - 1.0).abs() < 0.15,
                "{name}: {sigma} vs {truth}"
            );
        }
    }
}

#[test]
fn four_pupil_frame_between_read_noise_and_pupil_noise() {
    let (ron, flux) = (1.0f64, 5.0f64);
    let upper = (flux + ron * ron).sqrt() * 1.1;
    for seed in 0..5u64 {
        let (frame, inside) = four_pupils(flux, ron, 4242 + seed);
        let mut line = format!(
            "four pupils seed {seed} ({:.0}% in pupils):",
            100.0 * inside
        );
        for model in models() {
            let sigma = model.estimate(frame.view()).unwrap().mean_sigma();
            assert!(
                (0.9..=upper).contains(&f64::from(sigma)),
                "{}: σ = {sigma} outside [0.9, {upper:.3}]",
                model.name()
            );
            line += &format!(" {}={sigma:.3}", model.name());
        }
        let report = multilayer_sigma(frame.view(), &MultilayerParams::default()).unwrap();
        println!(
            "{line} | paper layers_kept={} fell_back={} pca={:.3?} mad={:.3?}",
            report.layers_kept, report.fell_back_to_pca, report.pca_per_layer, report.mad_per_layer
        );
    }
}

#[test]
fn white_noise_keeps_every_layer() {
    let frame = add_gaussian(&flat(128, 128), 1.0, 99);
    let report = multilayer_sigma(frame.view(), &MultilayerParams::default()).unwrap();
    assert_eq!(report.layers_kept, 3, "{report:?}");
    assert!(!report.fell_back_to_pca);
    // Orthonormal Haar keeps σ on every layer.
    for (p, m) in report.pca_per_layer.iter().zip(&report.mad_per_layer) {
        assert!(
            (p - 1.0).abs() < 0.12 && (m - 1.0).abs() < 0.12,
            "{report:?}"
        );
    }
}

#[test]
fn structure_cuts_deep_layers() {
    // 48×48 blobs: the 12×12 third layer is dominated by the blobs and must be cut off
    // (or the fallback to layer-1 PCA must catch it).
    let frame = add_gaussian(&blobs(48, 48), 0.5, 5);
    let report = multilayer_sigma(frame.view(), &MultilayerParams::default()).unwrap();
    assert!(report.pca_per_layer[2] > 5.0, "{report:?}");
    assert!(
        report.layers_kept < 3 || report.fell_back_to_pca,
        "{report:?}"
    );
    assert!((report.sigma / 0.5 - 1.0).abs() < 0.2, "{report:?}");
}

#[test]
fn offset_and_sign_invariance() {
    // Negative frames are valid; the estimators only see differences (Chen subtracts the
    // mean, Haar details cancel constants).
    let noisy = add_gaussian(&Array2::zeros((48, 48)), 1.0, 31);
    let shifted = noisy.mapv(|v| v - 50.0);
    let negated = noisy.mapv(|v| -v);
    for model in models() {
        let a = model.estimate(noisy.view()).unwrap().mean_sigma();
        let b = model.estimate(shifted.view()).unwrap().mean_sigma();
        let c = model.estimate(negated.view()).unwrap().mean_sigma();
        assert!((a - b).abs() < 1e-4 * a, "{}: {a} vs {b}", model.name());
        assert!((a - c).abs() < 1e-6 * a, "{}: {a} vs {c}", model.name());
    }
}

#[test]
fn views_need_not_be_contiguous() {
    let big = add_gaussian(&blobs(96, 100), 1.0, 3);
    let strided = big.slice(ndarray::s![..;2, 1..;2]);
    let copy = strided.to_owned();
    let transposed = copy.t();
    let transposed_copy = transposed.to_owned();
    for model in models() {
        let a = model.estimate(strided).unwrap();
        let b = model.estimate(copy.view()).unwrap();
        assert_eq!(a, b, "{}", model.name());
        let c = model.estimate(transposed).unwrap();
        let d = model.estimate(transposed_copy.view()).unwrap();
        assert_eq!(c, d, "{}", model.name());
    }
}

#[test]
fn deterministic() {
    let (frame, _) = four_pupils(5.0, 1.0, 1);
    for model in models() {
        let a = model.estimate(frame.view()).unwrap();
        let b = model.estimate(frame.view()).unwrap();
        assert_eq!(a, b, "{}", model.name());
    }
}
