//! Controller cost per loop step at one thread: the integrator, per-mode gains, POLC, the
//! per-mode Kalman filter and the linear predictor (orders 8 and 32, and 32 with the online
//! RLS update), for 78 and 250 modes.
//! `cargo run --release -p tetrad-sim --example bench_controllers` prints µs per step (median of
//! 31 batches of 2000 updates).

use std::time::Instant;

use tetrad_sim::control::{
    Controller, Integrator, KalmanConfig, ModalGains, OnlineConfig, PolcConfig, Predictive,
    PredictorConfig,
};

fn time(c: &mut dyn Controller, n: usize) -> f64 {
    c.reset(n).unwrap();
    let mut inc = vec![0.0; n];
    let mut m: Vec<f64> = (0..n).map(|k| 1e-9 * (k as f64 * 0.37).sin()).collect();
    let mut batches = Vec::new();
    for _ in 0..31 {
        let t0 = Instant::now();
        for step in 0..2000 {
            m[step % n] += 1e-12;
            let f = c.update(&m, &mut inc);
            std::hint::black_box((f, &inc));
        }
        batches.push(t0.elapsed().as_secs_f64() * 1e6 / 2000.0);
    }
    batches.sort_by(f64::total_cmp);
    batches[15]
}

/// The linear predictor of `order` on `n` modes, with the online update or not.
fn predictor(n: usize, order: usize, online: bool) -> Box<dyn Controller> {
    let c = PredictorConfig {
        delay: 2,
        gamma: vec![0.5; n],
        coefficients: vec![vec![1.0 / order as f64; order]; n],
        integral: 0.02,
        online: online.then(|| OnlineConfig {
            forgetting: 0.9995,
            prior_var: vec![1e15; n],
        }),
    };
    Box::new(Predictive::predictor(&c).unwrap())
}

/// A controller factory for a mode count.
type Make = Box<dyn Fn(usize) -> Box<dyn Controller>>;

fn main() {
    println!("| controller | 78 modes (µs/step) | 250 modes (µs/step) |\n|---|---|---|");
    let rows: Vec<(&str, Make)> = vec![
        ("integrator", Box::new(|_| Box::new(Integrator::new(0.4)))),
        (
            "per-mode gains (OMGI)",
            Box::new(|n| Box::new(ModalGains::new(vec![0.3; n]).unwrap())),
        ),
        (
            "POLC (modal MMSE)",
            Box::new(|n| {
                let c = PolcConfig {
                    delay: 2,
                    gamma: vec![0.5; n],
                    weights: vec![0.9; n],
                    gains: vec![0.5; n],
                    integral: 0.02,
                };
                Box::new(Predictive::polc(&c).unwrap())
            }),
        ),
        (
            "Kalman AR(2)",
            Box::new(|n| {
                let c = KalmanConfig {
                    delay: 2,
                    gamma: vec![0.5; n],
                    noise_var: vec![1e-16; n],
                    ar: vec![[1.99, -0.991]; n],
                    drive_var: vec![1e-20; n],
                    integral: 0.02,
                };
                Box::new(Predictive::kalman(&c).unwrap())
            }),
        ),
        ("predictor, order 8", Box::new(|n| predictor(n, 8, false))),
        ("predictor, order 32", Box::new(|n| predictor(n, 32, false))),
        (
            "predictor, order 32, online (RLS)",
            Box::new(|n| predictor(n, 32, true)),
        ),
    ];
    for (name, make) in &rows {
        let a = time(make(78).as_mut(), 78);
        let b = time(make(250).as_mut(), 250);
        println!("| {name} | {a:.2} | {b:.2} |");
    }
}
