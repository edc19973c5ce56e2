//! Manual diagnostics, not run by default (`cargo test -p tetrad-noise --release -- --ignored
//! --nocapture`): timing per 48×48 estimate and a many-seed accuracy survey. No assertions on
//! timing.

mod common;

use std::hint::black_box;
use std::time::Instant;

use common::*;
use tetrad_noise::*;

#[test]
#[ignore = "timing printout; run in release with --ignored --nocapture"]
fn timing_48x48() {
    let (frame, _) = four_pupils(5.0, 1.0, 12);
    let models: Vec<Box<dyn NoiseModel>> = vec![
        Box::new(Mad),
        Box::new(ChenPca::default()),
        Box::new(Multilayer::default()),
        Box::new(FixedSigma { sigma: 1.0 }),
    ];
    for model in &models {
        for _ in 0..50 {
            black_box(model.estimate(black_box(frame.view())).unwrap());
        }
        // Best and mean of 20 batches: the best batch is the least disturbed by other load.
        let (reps, batches) = (100u32, 20u32);
        let mut best = f64::MAX;
        let mut total = 0.0;
        for _ in 0..batches {
            let start = Instant::now();
            for _ in 0..reps {
                black_box(model.estimate(black_box(frame.view())).unwrap());
            }
            let us = start.elapsed().as_secs_f64() * 1e6 / f64::from(reps);
            best = best.min(us);
            total += us;
        }
        println!(
            "{:>6}: best {best:7.1} µs, mean {:7.1} µs per 48x48 estimate",
            model.name(),
            total / f64::from(batches)
        );
    }
}

/// A labelled frame generator (seed → frame) and its true σ.
type Case = (String, Box<dyn Fn(u64) -> ndarray::Array2<f32>>, f64);

fn summary(rel: &[f64]) -> String {
    let n = rel.len() as f64;
    let mean = rel.iter().sum::<f64>() / n;
    let sd = (rel.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    let worst = rel.iter().map(|x| (x - 1.0).abs()).fold(0.0, f64::max);
    format!("bias {:+.3} sd {:.3} worst {:.3}", mean - 1.0, sd, worst)
}

#[test]
#[ignore = "accuracy survey over many seeds; run with --ignored --nocapture"]
fn accuracy_survey() {
    let seeds = 200u64;
    let kinds = EstimatorKind::ALL;
    let mut cases: Vec<Case> = Vec::new();
    for size in [48usize, 128] {
        for sigma in [0.5, 1.0, 3.0] {
            let f = flat(size, size);
            cases.push((
                format!("{size} flat σ={sigma}"),
                Box::new(move |s| add_gaussian(&f, sigma, s)),
                sigma,
            ));
            let b = blobs(size, size);
            cases.push((
                format!("{size} blobs σ={sigma}"),
                Box::new(move |s| add_gaussian(&b, sigma, s)),
                sigma,
            ));
        }
        for lambda in [10.0f64, 50.0] {
            cases.push((
                format!("{size} Poisson λ={lambda}"),
                Box::new(move |s| poisson_flat(size, size, lambda, s)),
                lambda.sqrt(),
            ));
        }
    }
    for (label, make, truth) in &cases {
        let mut rel = vec![Vec::new(); kinds.len()];
        for seed in 0..seeds {
            let frame = make(seed * 7919 + 1);
            for (k, kind) in kinds.iter().enumerate() {
                let s = kind.build().estimate(frame.view()).unwrap().mean_sigma();
                rel[k].push(f64::from(s) / truth);
            }
        }
        let parts: Vec<String> = kinds
            .iter()
            .zip(&rel)
            .map(|(k, r)| format!("{}: {}", k.name(), summary(r)))
            .collect();
        println!("{label:>20} | {}", parts.join(" | "));
    }
    for seed in 0..seeds.min(20) {
        let (frame, _) = four_pupils(5.0, 1.0, seed + 5000);
        let parts: Vec<String> = kinds
            .iter()
            .map(|k| {
                format!(
                    "{}={:.3}",
                    k.name(),
                    k.build().estimate(frame.view()).unwrap().mean_sigma()
                )
            })
            .collect();
        println!("four pupils seed {seed}: {}", parts.join(" "));
    }
}

#[test]
#[ignore = "flux sweep on the four-pupil frame; run with --ignored --nocapture"]
fn flux_sweep() {
    let kinds = EstimatorKind::ALL;
    for flux in [0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0] {
        let mut mean = [0.0f64; 3];
        let mut inside = 0.0;
        let seeds = 20u64;
        for seed in 0..seeds {
            let (frame, fraction) = four_pupils(flux, 1.0, seed + 77);
            inside = fraction;
            for (k, kind) in kinds.iter().enumerate() {
                let s = kind.build().estimate(frame.view()).unwrap().mean_sigma();
                mean[k] += f64::from(s) / seeds as f64;
            }
        }
        println!(
            "four pupils, flux {flux:>4} e-, RON 1: pixel-averaged σ {:.3}, in-pupil σ {:.3} | paper {:.3} chen {:.3} mad {:.3}",
            (1.0 + inside * flux).sqrt(),
            (1.0 + flux).sqrt(),
            mean[0],
            mean[1],
            mean[2]
        );
    }
    for lambda in [0.2, 0.5, 1.0, 2.0] {
        let mut mean = [0.0f64; 3];
        for seed in 0..20u64 {
            let frame = poisson_flat(48, 48, lambda, seed + 5);
            for (k, kind) in kinds.iter().enumerate() {
                let s = kind.build().estimate(frame.view()).unwrap().mean_sigma();
                mean[k] += f64::from(s) / 20.0;
            }
        }
        println!(
            "48x48 flat Poisson λ={lambda}: σ_true {:.3} | paper {:.3} chen {:.3} mad {:.3}",
            lambda.sqrt(),
            mean[0],
            mean[1],
            mean[2]
        );
    }
}
