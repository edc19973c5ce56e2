//! The pseudo-open-loop predictive controllers against theory and against independent
//! simulations: the Kalman filter's analytic steady-state error and a brute-force integrator
//! scan, AR(2) identification, the linear predictor on frozen flow, bad input, and a diverging
//! predictive loop in the real loop.

use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use rand_pcg::Pcg64Mcg;
use tetrad_sim::control::predictive::{KalmanMode, fit_fir};
use tetrad_sim::control::{
    Ar2, Controller, Integrator, KalmanConfig, ModalTelemetry, OnlineConfig, PolcConfig,
    Predictive, PredictorConfig, fit_kalman, fit_online_predictor, fit_polc, fit_predictor,
};
use tetrad_sim::optics::atmosphere::{Atmosphere, AtmosphereConfig, Layer};
use tetrad_sim::{ControllerConfig, NoProcessing, ScaoConfig, System, preset};

const DELAY: usize = 2;

fn normals(seed: u64, n: usize, sigma: f64) -> Vec<f64> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let d = Normal::new(0.0, sigma).unwrap();
    (0..n).map(|_| d.sample(&mut rng)).collect()
}

fn ar2_series(m: Ar2, seed: u64, n: usize) -> Vec<f64> {
    let w = normals(seed, n + 1000, m.drive_var.sqrt());
    let (mut x1, mut x2) = (0.0, 0.0);
    let mut out = Vec::with_capacity(n);
    for (t, wt) in w.into_iter().enumerate() {
        let x = m.a1 * x1 + m.a2 * x2 + wt;
        (x2, x1) = (x1, x);
        if t >= 1000 {
            out.push(x);
        }
    }
    out
}

/// An independent one-mode loop: e(t) = φ(t) − u(t − d), m = γe + n, u += s·increment.
/// Returns the residual and the measurement.
fn simulate(
    phi: &[f64],
    noise: &[f64],
    gamma: f64,
    ctrl: &mut dyn Controller,
) -> (Vec<f64>, Vec<f64>) {
    ctrl.reset(1).unwrap();
    let (mut hist, mut u) = (vec![0.0; DELAY], 0.0);
    let (mut es, mut ms) = (Vec::new(), Vec::new());
    for (t, (&p, &n)) in phi.iter().zip(noise).enumerate() {
        let e = p - hist[t % DELAY];
        let m = gamma * e + n;
        let mut inc = [0.0];
        u += ctrl.update(&[m], &mut inc) * inc[0];
        hist[t % DELAY] = u;
        es.push(e);
        ms.push(m);
    }
    (es, ms)
}

fn mean_square(x: &[f64]) -> f64 {
    let x = &x[2000..];
    x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64
}

fn best_integrator(phi: &[f64], noise: &[f64], gamma: f64) -> (f64, f64) {
    let mut best = (0.0, f64::INFINITY);
    for i in 1..100 {
        let g = i as f64 * 0.01 / gamma;
        let (e, _) = simulate(phi, noise, gamma, &mut Integrator::new(g));
        let v = mean_square(&e);
        if v < best.1 {
            best = (g, v);
        }
    }
    best
}

fn kalman_config(m: Ar2, gamma: f64, sigma: f64) -> KalmanConfig {
    KalmanConfig {
        delay: DELAY,
        gamma: vec![gamma],
        noise_var: vec![sigma * sigma],
        ar: vec![[m.a1, m.a2]],
        drive_var: vec![m.drive_var],
        integral: 0.0,
    }
}

#[test]
fn kalman_reaches_its_analytic_error_and_beats_every_integrator_gain() {
    let n = 200_000;
    // a smooth, strongly correlated mode (poles at 0.97 ± 0.05i) seen through γ = 0.6
    let model = Ar2 {
        a1: 1.94,
        a2: -0.9434,
        drive_var: 1e-4,
    };
    assert!(model.is_stable());
    let phi = ar2_series(model, 1, n);
    for (gamma, sigma) in [(1.0, 0.05), (0.6, 0.3)] {
        let noise = normals(2, n, sigma);
        let cfg = kalman_config(model, gamma, sigma);
        let mut k = Predictive::kalman(&cfg).unwrap();
        let analytic = k.kalman_modes()[0].residual_var();
        let (e, _) = simulate(&phi, &noise, gamma, &mut k);
        let sim = mean_square(&e);
        let (g, integ) = best_integrator(&phi, &noise, gamma);
        eprintln!(
            "γ {gamma} σ {sigma}: Kalman residual {sim:.4e} (analytic {analytic:.4e}), best integrator g {g:.3}: {integ:.4e}"
        );
        assert!(
            (sim / analytic - 1.0).abs() < 0.03,
            "simulated {sim} vs analytic {analytic}"
        );
        assert!(sim < 0.9 * integ, "Kalman {sim} vs integrator {integ}");
    }
}

#[test]
fn kalman_analytic_error_matches_a_direct_riccati_free_case() {
    // no noise: the filtered state is exact and the d-step error is the AR(2) prediction error
    // q·(1 + a₁²) for d = 2
    let m = Ar2 {
        a1: 1.5,
        a2: -0.6,
        drive_var: 2.0,
    };
    let k = KalmanMode::new(m, 0.0, 2);
    let want = 2.0 * (1.0 + 1.5f64 * 1.5);
    assert!(
        (k.residual_var() / want - 1.0).abs() < 1e-9,
        "{}",
        k.residual_var()
    );
    assert!((k.gain()[0] - 1.0).abs() < 1e-12);
    // infinite noise: no information, the error is the stationary variance
    let k = KalmanMode::new(m, 1e30, 2);
    assert!((k.residual_var() / m.variance() - 1.0).abs() < 1e-6);
}

#[test]
fn ar2_parameters_of_a_known_process_are_identified_within_2_percent() {
    for (a1, a2, sigma) in [(1.6, -0.7, 0.0), (1.9, -0.91, 0.0), (1.6, -0.7, 0.5)] {
        let truth = Ar2 {
            a1,
            a2,
            drive_var: 1.0,
        };
        let x = ar2_series(truth, 7, 400_000);
        let noisy: Vec<f64> = x
            .iter()
            .zip(normals(8, x.len(), sigma))
            .map(|(a, b)| a + b)
            .collect();
        let fit = Ar2::fit(&noisy, sigma * sigma).unwrap();
        eprintln!("truth {truth:?} (σ {sigma}) → {fit:?}");
        assert!((fit.a1 / a1 - 1.0).abs() < 0.02, "{fit:?}");
        assert!((fit.a2 / a2 - 1.0).abs() < 0.02, "{fit:?}");
        assert!((fit.drive_var - 1.0).abs() < 0.1, "{fit:?}");
    }
    // no signal above the noise: the zero model
    let z = Ar2::fit(&normals(3, 10_000, 1.0), 1.2).unwrap();
    assert_eq!((z.a1, z.a2, z.drive_var), (0.0, 0.0, 0.0));
    assert!(Ar2::fit(&[1.0; 5], 0.0).is_err());
    assert!(
        Ar2::fit(
            &[
                1.0,
                f64::NAN,
                2.0,
                3.0,
                1.0,
                1.0,
                1.0,
                1.0,
                1.0,
                1.0,
                1.0,
                1.0,
                1.0,
                1.0,
                1.0,
                1.0
            ],
            0.0
        )
        .is_err()
    );
}

/// Tip, tilt and a few low orders of a frozen-flow screen moving across an 8 m pupil.
fn frozen_flow_modes(steps: usize) -> Vec<Vec<f64>> {
    let (res, dx) = (40usize, 0.2);
    let cfg = AtmosphereConfig {
        r0: 0.15,
        l0: 25.0,
        layers: vec![Layer {
            altitude: 0.0,
            cn2_fraction: 1.0,
            wind_speed: 10.0,
            wind_direction_deg: 30.0,
            boiling: None,
        }],
        screen_pixels: 256,
        oversampling: 1,
        boiling: 1.0,
        allow_repeat: false,
    };
    let atm = Atmosphere::new(cfg, dx, 5);
    let c = (res as f64 - 1.0) / 2.0;
    let mut pupil = Vec::new();
    for i in 0..res {
        for j in 0..res {
            let (y, x) = ((i as f64 - c) / c, (j as f64 - c) / c);
            if x * x + y * y <= 1.0 {
                pupil.push((i * res + j, x, y));
            }
        }
    }
    let shapes: [fn(f64, f64) -> f64; 5] = [
        |x, _| x,
        |_, y| y,
        |x, y| 2.0 * (x * x + y * y) - 1.0,
        |x, y| x * x - y * y,
        |x, y| 2.0 * x * y,
    ];
    let mut opd = vec![0.0; res * res];
    let mut out = vec![Vec::with_capacity(steps); shapes.len()];
    for t in 0..steps {
        atm.opd_into(t as f64 * 1e-3, res, &mut opd);
        for (k, f) in shapes.iter().enumerate() {
            let (mut num, mut den) = (0.0, 0.0);
            for &(p, x, y) in &pupil {
                num += opd[p] * f(x, y);
                den += f(x, y) * f(x, y);
            }
            out[k].push(num / den);
        }
    }
    out
}

#[test]
fn the_linear_predictor_recovers_frozen_flow() {
    let series = frozen_flow_modes(12_000);
    let (train, test) = (6_000, 6_000);
    for (k, s) in series.iter().enumerate() {
        let c = fit_fir(&s[..train], 8, DELAY, 1e-9).unwrap();
        let phi = &s[train..train + test];
        let cfg = PredictorConfig {
            delay: DELAY,
            gamma: vec![1.0],
            coefficients: vec![c],
            integral: 0.0,
            online: None,
        };
        let zeros = vec![0.0; test];
        let (e, _) = simulate(phi, &zeros, 1.0, &mut Predictive::predictor(&cfg).unwrap());
        let pred = mean_square(&e);
        // the best noiseless integrator (gain below the d = 2 limit of 1)
        let (g, integ) = best_integrator(phi, &zeros, 1.0);
        eprintln!(
            "mode {k}: predictor residual {pred:.3e}, best integrator (g {g:.2}) {integ:.3e}: ratio {:.4}",
            pred / integ
        );
        assert!(pred < 0.05 * integ, "mode {k}: {pred} vs {integ}");
    }
}

fn telemetry_of(phi: &[f64], noise: &[f64], gamma: f64, gain: f64) -> ModalTelemetry {
    let (e, m) = simulate(phi, noise, gamma, &mut Integrator::new(gain));
    ModalTelemetry {
        n_modes: 1,
        pol: phi.to_vec(),
        residual: e,
        measurement: m,
    }
}

#[test]
fn controllers_fitted_from_closed_loop_telemetry_recover_the_model_and_beat_the_integrator() {
    let n = 100_000;
    let model = Ar2 {
        a1: 1.94,
        a2: -0.9434,
        drive_var: 1e-4,
    };
    let (gamma, sigma) = (0.6, 0.3);
    let phi = ar2_series(model, 11, n);
    let noise = normals(12, n, sigma);
    // training telemetry from an integrator loop (the POL series does not depend on it)
    let tel = telemetry_of(&phi, &noise, gamma, 0.3);
    let k = fit_kalman(&tel, DELAY).unwrap();
    assert!((k.gamma[0] / gamma - 1.0).abs() < 0.02, "{k:?}");
    assert!(
        (k.noise_var[0] / (sigma * sigma) - 1.0).abs() < 0.03,
        "{k:?}"
    );
    assert!((k.ar[0][0] / model.a1 - 1.0).abs() < 0.02, "{k:?}");
    let polc = fit_polc(&tel, DELAY).unwrap();
    let fir = fit_predictor(&tel, DELAY, 10, 1e-6).unwrap();
    // evaluation on other draws
    let phi2 = ar2_series(model, 21, n);
    let noise2 = normals(22, n, sigma);
    let (_, integ) = best_integrator(&phi2, &noise2, gamma);
    let run = |c: Predictive| {
        let mut c = c;
        let (e, _) = simulate(&phi2, &noise2, gamma, &mut c);
        mean_square(&e)
    };
    let pure = |integral: f64| {
        (
            run(Predictive::kalman(&KalmanConfig {
                integral,
                ..k.clone()
            })
            .unwrap()),
            run(Predictive::polc(&PolcConfig {
                integral,
                ..polc.clone()
            })
            .unwrap()),
            run(Predictive::predictor(&PredictorConfig {
                integral,
                ..fir.clone()
            })
            .unwrap()),
        )
    };
    let (kf, pf, ff) = pure(k.integral);
    let (k0, p0, f0) = pure(0.0);
    eprintln!(
        "best integrator {integ:.4e}; as fitted (integral {}): Kalman {kf:.4e}, POLC {pf:.4e}, predictor {ff:.4e}; without integral action: {k0:.4e}, {p0:.4e}, {f0:.4e}",
        k.integral
    );
    assert!(k0 < 0.9 * integ, "Kalman {k0} vs {integ}");
    assert!(
        kf < 0.95 * integ,
        "Kalman with integral action {kf} vs {integ}"
    );
    assert!(f0 < 0.95 * integ, "predictor {f0} vs {integ}");
    // POLC does not predict: on one mode it is a leaky filter with the loop's lag, worse than
    // the best integrator here, but it corrects
    let open = mean_square(&phi2);
    assert!(
        p0 < 0.5 * open && pf < 0.5 * open,
        "POLC {p0} {pf} vs open loop {open}"
    );
}

#[test]
fn bad_models_are_errors_naming_the_key_and_value() {
    let good = KalmanConfig {
        delay: 2,
        gamma: vec![1.0, 0.5],
        noise_var: vec![0.1, 0.1],
        ar: vec![[1.5, -0.6], [0.9, 0.0]],
        drive_var: vec![1.0, 1.0],
        integral: 0.0,
    };
    Predictive::kalman(&good).unwrap();
    type Case = (&'static str, fn(&mut KalmanConfig));
    let cases: [Case; 6] = [
        ("'ar[1]'", |c| c.ar[1] = [1.2, 0.0]),
        ("'ar[0][1]'", |c| c.ar[0][1] = f64::NAN),
        ("'gamma[1]'", |c| c.gamma[1] = 0.0),
        ("'noise_var'", |c| c.noise_var.pop().map(drop).unwrap_or(())),
        ("'drive_var[0]'", |c| c.drive_var[0] = f64::INFINITY),
        ("'delay'", |c| c.delay = 0),
    ];
    for (key, set) in cases {
        let mut c = good.clone();
        set(&mut c);
        let e = Predictive::kalman(&c).unwrap_err().to_string();
        assert!(e.contains(key), "{key}: {e}");
    }
    let mut c = good.clone();
    c.ar[1] = [1.2, 0.0];
    let e = Predictive::kalman(&c).unwrap_err().to_string();
    assert!(
        e.contains("1.2") && e.contains("outside the unit circle"),
        "{e}"
    );
    // a unit root (integrating model) is admissible
    let mut c = good.clone();
    c.ar[0] = [2.0, -1.0];
    Predictive::kalman(&c).unwrap();
    let p = PredictorConfig {
        delay: 2,
        gamma: vec![1.0, 1.0],
        coefficients: vec![vec![0.5, 0.5], vec![0.5]],
        integral: 0.0,
        online: None,
    };
    let e = Predictive::predictor(&p).unwrap_err().to_string();
    assert!(
        e.contains("'coefficients[1]'") && e.contains("expected length 2, got 1"),
        "{e}"
    );
    // the online update: forgetting in (0, 1], one finite prior ≥ 0 per mode
    let online = |forgetting: f64, prior_var: Vec<f64>| PredictorConfig {
        coefficients: vec![vec![0.5, 0.5]; 2],
        online: Some(OnlineConfig {
            forgetting,
            prior_var,
        }),
        ..p.clone()
    };
    Predictive::predictor(&online(1.0, vec![1.0, 0.0])).unwrap();
    for (cfg, key, value) in [
        (online(0.0, vec![1.0, 1.0]), "'online.forgetting'", "0"),
        (online(1.5, vec![1.0, 1.0]), "'online.forgetting'", "1.5"),
        (online(0.99, vec![1.0, -2.0]), "'online.prior_var[1]'", "-2"),
        (
            online(0.99, vec![f64::NAN, 1.0]),
            "'online.prior_var[0]'",
            "NaN",
        ),
    ] {
        let e = Predictive::predictor(&cfg).unwrap_err().to_string();
        assert!(e.contains(key) && e.contains(value), "{e}");
    }
    let e = Predictive::predictor(&online(0.99, vec![1.0]))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("'online.prior_var'") && e.contains("expected length 2, got 1"),
        "{e}"
    );
    let p = PolcConfig {
        delay: 2,
        gamma: vec![1.0],
        weights: vec![1.5],
        gains: vec![0.5],
        integral: 0.0,
    };
    let e = Predictive::polc(&p).unwrap_err().to_string();
    assert!(e.contains("'weights[0]'") && e.contains("1.5"), "{e}");
    // a TOML controller with a wrong key is refused by the config parser
    let t = "kind = \"kalman\"\ndelay = 2\ngamma = [1.0]\nnoise_var = [0.1]\nar = [[0.5, 0.1]]\ndrive_var = [1.0]\nextra = 1";
    assert!(toml::from_str::<ControllerConfig>(t).is_err());
    let ok = t.replace("\nextra = 1", "");
    let c: ControllerConfig = toml::from_str(&ok).unwrap();
    assert!(matches!(c, ControllerConfig::Kalman(_)));
}

/// Recursive least squares against the batch normal equations: with λ = 1, P₀ = p·I and
/// c₀ = 0, the coefficients after T samples are the ridge least squares of those samples with
/// the penalty ‖c‖²/p, which [`fit_fir`] computes by Cholesky (its ridge is relative to the
/// normal matrix's mean diagonal: converted here).
#[test]
fn online_predictor_with_no_forgetting_is_the_batch_ridge_fit() {
    let model = Ar2 {
        a1: 1.6,
        a2: -0.7,
        drive_var: 1.0,
    };
    let (order, prior) = (6, 0.05);
    let phi: Vec<f64> = ar2_series(model, 31, 3000)
        .iter()
        .zip(normals(32, 3000, 0.5))
        .map(|(a, b)| a + b)
        .collect();
    let cfg = PredictorConfig {
        delay: DELAY,
        gamma: vec![1.0],
        coefficients: vec![vec![0.0; order]],
        integral: 0.0,
        online: Some(OnlineConfig {
            forgetting: 1.0,
            prior_var: vec![prior],
        }),
    };
    let mut ctrl = Predictive::predictor(&cfg).unwrap();
    for len in [40, 500, 3000] {
        // a noiseless loop with γ = 1: the controller's pseudo-open-loop series is phi (up to
        // rounding)
        simulate(&phi[..len], &vec![0.0; len], 1.0, &mut ctrl);
        let got = ctrl.coefficients()[0].to_vec();
        // batch: samples t = n − 1 …, target y(t + d); mean diagonal of the normal matrix
        let y = &phi[..len];
        let diag: f64 = (0..order)
            .map(|i| {
                ((order - 1)..(len - DELAY))
                    .map(|t| y[t - i] * y[t - i])
                    .sum::<f64>()
            })
            .sum::<f64>()
            / order as f64;
        let batch = fit_fir(y, order, DELAY, 1.0 / (prior * diag)).unwrap();
        let scale = batch.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        for (g, b) in got.iter().zip(&batch) {
            assert!(
                (g - b).abs() < 1e-8 * scale,
                "after {len} samples: RLS {got:?} vs batch {batch:?}"
            );
        }
    }
    // a reset starts again from the configured coefficients
    ctrl.reset(1).unwrap();
    assert_eq!(ctrl.coefficients(), vec![&[0.0; 6][..]]);
}

/// A mode whose dynamics change half way: the batch predictor fitted on the first half keeps
/// predicting the old process; the online one (λ = 0.995) re-learns and its error on the last
/// quarter approaches that of a predictor fitted on the new process; a prior of 0 keeps the
/// coefficients fixed (the batch predictor's commands, bit for bit).
#[test]
fn online_predictor_tracks_a_change_of_dynamics() {
    let (n, order) = (20_000, 8);
    let before = Ar2 {
        a1: 1.9,
        a2: -0.95,
        drive_var: 1e-2,
    };
    let after = Ar2 {
        a1: 0.5,
        a2: 0.3,
        drive_var: 1.0,
    };
    let mut phi = ar2_series(before, 41, n / 2);
    phi.extend(ar2_series(after, 42, n / 2));
    let old = fit_fir(&phi[..n / 2], order, DELAY, 1e-6).unwrap();
    let new = fit_fir(&phi[n / 2..], order, DELAY, 1e-6).unwrap();
    let config = |c: &[f64], online: Option<OnlineConfig>| PredictorConfig {
        delay: DELAY,
        gamma: vec![1.0],
        coefficients: vec![c.to_vec()],
        integral: 0.0,
        online,
    };
    let zeros = vec![0.0; n];
    let tail = |ctrl: &mut Predictive| {
        let (e, _) = simulate(&phi, &zeros, 1.0, ctrl);
        let e = &e[3 * n / 4..];
        e.iter().map(|v| v * v).sum::<f64>() / e.len() as f64
    };
    let batch = tail(&mut Predictive::predictor(&config(&old, None)).unwrap());
    let oracle = tail(&mut Predictive::predictor(&config(&new, None)).unwrap());
    let online = Some(OnlineConfig {
        forgetting: 0.995,
        prior_var: vec![1.0],
    });
    let rls = tail(&mut Predictive::predictor(&config(&old, online)).unwrap());
    eprintln!("last quarter: batch (old fit) {batch:.4}, online {rls:.4}, new fit {oracle:.4}");
    assert!(rls < 0.5 * batch, "online {rls} vs batch {batch}");
    assert!(rls < 1.15 * oracle, "online {rls} vs the new fit {oracle}");
    let frozen = Some(OnlineConfig {
        forgetting: 0.995,
        prior_var: vec![0.0],
    });
    let mut a = Predictive::predictor(&config(&old, None)).unwrap();
    let mut b = Predictive::predictor(&config(&old, frozen)).unwrap();
    let (ea, _) = simulate(&phi, &zeros, 1.0, &mut a);
    let (eb, _) = simulate(&phi, &zeros, 1.0, &mut b);
    assert_eq!(ea, eb);
}

/// The fit from telemetry: the batch coefficients, the forgetting, and a prior that weighs
/// them as `prior_steps` samples of the series.
#[test]
fn online_predictor_fit_from_telemetry() {
    let n = 20_000;
    let model = Ar2 {
        a1: 1.94,
        a2: -0.9434,
        drive_var: 1e-4,
    };
    let phi = ar2_series(model, 51, n);
    let noise = normals(52, n, 0.3);
    let tel = telemetry_of(&phi, &noise, 0.6, 0.3);
    let batch = fit_predictor(&tel, DELAY, 10, 1e-3).unwrap();
    let on = fit_online_predictor(&tel, DELAY, 10, 1e-3, 0.999, 2000.0).unwrap();
    assert_eq!(on.coefficients, batch.coefficients);
    let o = on.online.as_ref().unwrap();
    assert_eq!(o.forgetting, 0.999);
    // y = m/γ + (φ − e): its mean square from the same telemetry
    let y: Vec<f64> = (0..n)
        .map(|t| tel.measurement[t] / on.gamma[0] + tel.pol[t] - tel.residual[t])
        .collect();
    let ms = y.iter().map(|v| v * v).sum::<f64>() / n as f64;
    assert!((o.prior_var[0] * 2000.0 * ms - 1.0).abs() < 1e-9, "{o:?}");
    for (f, w, key) in [(0.0, 2000.0, "'forgetting'"), (0.99, 0.0, "'prior_steps'")] {
        let e = fit_online_predictor(&tel, DELAY, 10, 1e-3, f, w)
            .unwrap_err()
            .to_string();
        assert!(e.contains(key), "{e}");
    }
    // the online controller in closed loop on other draws stays close to the batch one
    let phi2 = ar2_series(model, 61, n);
    let noise2 = normals(62, n, 0.3);
    let run = |c: &PredictorConfig| {
        let (e, _) = simulate(&phi2, &noise2, 0.6, &mut Predictive::predictor(c).unwrap());
        mean_square(&e)
    };
    let (vb, vo) = (run(&batch), run(&on));
    eprintln!("stationary AR(2): batch {vb:.4e}, online {vo:.4e}");
    assert!(vo < 1.1 * vb, "online {vo} vs batch {vb}");
}

fn small_loop(mag: f64) -> ScaoConfig {
    let mut cfg = ScaoConfig::from_toml_str(preset("vlt-paper").unwrap()).unwrap();
    cfg.run.magnitude = mag;
    cfg.run.iterations = 120;
    cfg.run.discard = 20;
    cfg.control.modes = Some(20);
    cfg
}

#[test]
fn in_the_real_loop_a_wrong_delay_is_refused_and_a_diverging_predictive_loop_is_flagged() {
    let mut cfg = small_loop(10.0);
    let n = 20;
    // a model that believes the measurement 50× weaker than it is: the loop runs away
    let bad = KalmanConfig {
        delay: 2,
        gamma: vec![0.02; n],
        noise_var: vec![1e-20; n],
        ar: vec![[0.999, 0.0]; n],
        drive_var: vec![1e-14; n],
        integral: 0.0,
    };
    cfg.control.controller = ControllerConfig::Kalman(bad.clone());
    let sys = System::new(cfg.clone()).unwrap();
    let r = sys.run(&mut NoProcessing, |_| {}).unwrap();
    assert!(r.diverged, "{r:?}");
    assert!(r.diverged_step.is_some() && r.sr_marechal_2200nm == 0.0);
    // a model made for another delay is refused before the first step
    let mut wrong = bad;
    wrong.delay = 3;
    cfg.control.controller = ControllerConfig::Kalman(wrong);
    let sys = System::new(cfg).unwrap();
    let e = sys.run(&mut NoProcessing, |_| {}).unwrap_err().to_string();
    assert!(
        e.contains("control.controller.delay") && e.contains("delay of 3"),
        "{e}"
    );
}
