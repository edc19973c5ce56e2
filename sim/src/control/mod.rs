//! Modal controllers for the closed loop, and modal gain optimisation.
//!
//! Loop model (as in [`crate::closed_loop`]): at step t the WFS sees the residual e(t) = φ(t) − DM(t);
//! the modal measurement is m_k(t) = γ_k·e_k(t) + n_k(t) (γ_k a sensitivity, e.g. PyWFS
//! optical gain × a denoiser's modal gain; n white noise); a [`Controller`] turns m(t) into the
//! command u(t), and the DM shows DM(t) = u(t − d) after a delay of d frames. An integrator
//! u(t) = u(t−1) + g·m(t) has the open-loop transfer H(z) = g·z^(−d)/(1 − z^(−1)), rejection
//! E = 1/(1 + γH) and noise transfer N = H/(1 + γH): the residual is E·φ − N·n. It is stable
//! for 0 < γ·g < 2·sin(π/(2(2d−1))) ([`max_stable_gain`]).
//!
//! Controllers: [`Integrator`] (one gain), [`ModalGains`] (one integrator gain per mode),
//! [`Close`], which drives per-mode gains online from the measurements' autocorrelation, and the
//! pseudo-open-loop predictive controllers of [`predictive`] ([`Predictive`]: POLC with the
//! modal MMSE reconstructor, a per-mode Kalman filter on AR(2) models, a linear predictor).
//! OMGI computes optimised modal gains off line from training telemetry: [`OmgiParams`] →
//! [`OmgiParams::check`] → [`Omgi::fit`] on a [`ModalTelemetry`] (or the kernels [`omgi_gain`] /
//! [`omgi_from_telemetry`]).
//!
//! # Why the lag-δ correlation tells the gain (CLOSE)
//!
//! CLOSE (Deo, Gendron, Vidal et al., A&A 650, A41, 2021) watches the normalised
//! autocovariance ρ_k = N_δ/N_0 of each mode's measurement at a lag δ equal to the loop delay
//! d, and raises or lowers the gain until ρ_k reaches a set point r ≈ 0:
//!
//! - **gain too low**: the loop removes only the slowest part of the disturbance, and the
//!   residual is dominated by under-corrected turbulence that drifts over many frames; its
//!   correlation time is much longer than d, so m(t) and m(t−d) have the same sign: ρ > 0.
//! - **gain too high**: a correction decided at t lands at t + d; with too much gain it
//!   overshoots, and the residual rings near the loop's resonance (a period of a few d, so a
//!   half period ≈ d frames): ρ < 0. Noise shows the same sign: a noise sample n(t) returns
//!   in the residual d frames later as −γ·g·n(t), the first echo of the loop, which adds
//!   −γ·g·σ² to the lag-d covariance, more the higher the gain.
//! - **balance**: a minimum-variance controller for a d-frame delay leaves as residual the
//!   d-step prediction error, which is uncorrelated at lags ≥ d; so ρ(d) = 0 marks the
//!   optimum. An integrator cannot reach it exactly, so r is a tuning knob near 0 (slightly
//!   negative values are often used for noisy modes; see [`CloseConfig::set_point`]).
//!
//! δ must not be below d: at shorter lags the under-corrected drift dominates at every gain,
//! ρ stays positive and the gain runs away to its bound (checked while choosing the defaults).
//!
//! Since only the sign and size of a correlation of m matter, and the gain moves by
//! multiplicative increments, an unknown sensitivity γ is compensated: the loop settles at the
//! same effective gain γ·g whatever γ (when noise is not dominant).

mod close;
mod omgi;
pub mod predictive;

pub use close::{Close, CloseConfig};
pub use omgi::{
    MAX_MODEL_DELAY, ModalTelemetry, ModeQuality, Omgi, OmgiMode, OmgiParams, max_stable_gain,
    mode_quality, modelled_residual, omgi_from_telemetry, omgi_gain, periodogram,
};
pub use predictive::{
    Ar2, KalmanConfig, OnlineConfig, PolcConfig, Predictive, PredictorConfig, fit_kalman,
    fit_online_predictor, fit_polc, fit_predictor,
};

/// Errors of the controllers and the gain optimisation.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// A vector of the wrong length.
    #[error("{what}: expected length {expected}, got {got}")]
    Length {
        /// What was measured.
        what: String,
        /// Length required.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// A parameter, configuration key or element out of range.
    #[error("'{key}' = {value}: {reason}")]
    Invalid {
        /// Key, argument or element (e.g. `gains[3]`).
        key: String,
        /// Its value.
        value: f64,
        /// What is required of it.
        reason: String,
    },
    /// Data that cannot be used (empty or inconsistent series, non-finite samples).
    #[error("{0}")]
    Data(String),
}

pub(crate) fn invalid(key: &str, value: f64, reason: &str) -> ControlError {
    ControlError::Invalid {
        key: key.into(),
        value,
        reason: reason.into(),
    }
}

/// A modal controller: turns the modal measurement into a modal command increment.
pub trait Controller: Send {
    /// Name for reports.
    fn name(&self) -> String;
    /// Prepare for a run with `n_modes` controlled modes (clears any state). Err if the
    /// controller cannot handle that count; the message names the expected and got lengths.
    fn reset(&mut self, n_modes: usize) -> Result<(), ControlError>;
    /// One step: from the modal measurement `m` (len n_modes) write the modal command
    /// increment into `increment` (len n_modes) and return a scalar factor s; the loop applies
    /// u += s · increment. Entries the controller does not handle (past the shorter of `m` and
    /// the reset count) are set to 0.
    fn update(&mut self, m: &[f64], increment: &mut [f64]) -> f64;
    /// Current per-mode gains (effective gain applied to each mode), for reports.
    fn gains(&self) -> Vec<f64>;
    /// The loop delay (frames) the controller was made for, when it models the loop
    /// (the pseudo-open-loop controllers of [`predictive`]); the loop refuses a controller whose
    /// delay is not `control.delay`. None: any delay.
    fn delay(&self) -> Option<usize> {
        None
    }
}

/// The plain integrator u(t) = u(t−1) + gain·m(t): the increment is m itself and the factor
/// the gain, so the loop computes exactly `cmd += gain * (M2C·m)` as before.
#[derive(Clone, Debug)]
pub struct Integrator {
    /// Integrator gain.
    pub gain: f64,
    n_modes: usize,
}

impl Integrator {
    /// An integrator of gain `gain`.
    pub fn new(gain: f64) -> Self {
        Self { gain, n_modes: 0 }
    }
}

impl Controller for Integrator {
    fn name(&self) -> String {
        format!("integrator(g={})", self.gain)
    }
    fn reset(&mut self, n_modes: usize) -> Result<(), ControlError> {
        self.n_modes = n_modes;
        Ok(())
    }
    fn update(&mut self, m: &[f64], increment: &mut [f64]) -> f64 {
        increment.fill(0.0);
        for (inc, &mk) in increment.iter_mut().zip(m) {
            *inc = mk;
        }
        self.gain
    }
    fn gains(&self) -> Vec<f64> {
        vec![self.gain; self.n_modes]
    }
}

/// Per-mode integrator gains: increment_k = g_k·m_k, factor 1.
#[derive(Clone, Debug)]
pub struct ModalGains {
    gains: Vec<f64>,
}

impl ModalGains {
    /// Integrator gains per mode; each must be finite and ≥ 0.
    pub fn new(gains: Vec<f64>) -> Result<Self, ControlError> {
        match gains.iter().position(|g| !(*g >= 0.0 && g.is_finite())) {
            Some(i) => Err(invalid(
                &format!("gains[{i}]"),
                gains[i],
                "must be >= 0 and finite",
            )),
            None => Ok(Self { gains }),
        }
    }
}

impl Controller for ModalGains {
    fn name(&self) -> String {
        format!("modal-gains({} modes)", self.gains.len())
    }
    fn reset(&mut self, n_modes: usize) -> Result<(), ControlError> {
        if self.gains.len() != n_modes {
            return Err(ControlError::Length {
                what: "modal gains".into(),
                expected: n_modes,
                got: self.gains.len(),
            });
        }
        Ok(())
    }
    fn update(&mut self, m: &[f64], increment: &mut [f64]) -> f64 {
        increment.fill(0.0);
        for ((inc, &mk), &g) in increment.iter_mut().zip(m).zip(&self.gains) {
            *inc = g * mk;
        }
        1.0
    }
    fn gains(&self) -> Vec<f64> {
        self.gains.clone()
    }
}

#[cfg(test)]
mod tests {
    use std::f64::consts::PI;

    use super::omgi::mean_var;
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    use rand_pcg::Pcg64Mcg;

    const N: usize = 100_000;
    const BURN: usize = 2000;

    fn normals(seed: u64, n: usize, sigma: f64) -> Vec<f64> {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let dist = Normal::new(0.0, sigma).unwrap();
        (0..n).map(|_| dist.sample(&mut rng)).collect()
    }

    /// AR(1) φ(t) = a·φ(t−1) + w(t), var(w) = 1.
    fn ar1(seed: u64, n: usize, a: f64) -> Vec<f64> {
        let mut x = 0.0;
        let step = |w: f64| {
            x = a * x + w;
            x
        };
        normals(seed, n, 1.0).into_iter().map(step).collect()
    }

    /// Independent time-domain loop: e(t) = φ(t) − u(t−d), m = γe + n, u += s·increment.
    /// Returns (e, m, gain trace if `track`).
    fn simulate(
        phi: &[f64],
        noise: &[f64],
        gamma: f64,
        delay: usize,
        ctrl: &mut dyn Controller,
        track: bool,
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        ctrl.reset(1).unwrap();
        let (mut hist, mut u) = (vec![0.0; delay], 0.0);
        let (mut es, mut ms, mut gs) = (Vec::new(), Vec::new(), Vec::new());
        for (t, (&p, &n)) in phi.iter().zip(noise).enumerate() {
            let e = p - hist[t % delay]; // written d steps ago: u(t − d)
            let m = gamma * e + n;
            let mut inc = [0.0];
            u += ctrl.update(&[m], &mut inc) * inc[0];
            hist[t % delay] = u;
            es.push(e);
            ms.push(m);
            if track {
                gs.push(ctrl.gains()[0]);
            }
        }
        (es, ms, gs)
    }

    fn sim_residual(phi: &[f64], noise: &[f64], gamma: f64, delay: usize, gain: f64) -> f64 {
        let (e, _, _) = simulate(phi, noise, gamma, delay, &mut Integrator::new(gain), false);
        e[BURN..].iter().map(|x| x * x).sum::<f64>() / (e.len() - BURN) as f64
    }

    #[test]
    fn integrator_and_modal_gains() {
        let mut i = Integrator::new(0.4);
        i.reset(3).unwrap();
        let mut inc = [9.0; 3];
        assert_eq!(i.update(&[1.0, -2.0, 3.5], &mut inc), 0.4);
        assert_eq!(inc, [1.0, -2.0, 3.5]);
        assert_eq!(i.gains(), vec![0.4; 3]);
        for bad in [vec![0.1, -0.2], vec![f64::NAN], vec![0.3, f64::INFINITY]] {
            let e = ModalGains::new(bad).unwrap_err().to_string();
            assert!(e.contains("gains["), "{e}");
        }
        let e = ModalGains::new(vec![0.1, -0.2]).unwrap_err().to_string();
        assert!(e.contains("gains[1]") && e.contains("-0.2"), "{e}");
        let mut g = ModalGains::new(vec![0.5, 0.0, 2.0]).unwrap();
        let e = g.reset(2).unwrap_err().to_string();
        assert!(e.contains("expected length 2, got 3"), "{e}");
        g.reset(3).unwrap();
        assert_eq!(g.update(&[2.0, 5.0, -1.0], &mut inc), 1.0);
        assert_eq!(inc, [1.0, 0.0, -2.0]);
        assert_eq!(g.gains(), vec![0.5, 0.0, 2.0]);
    }

    #[test]
    fn close_config_validation_and_serde() {
        CloseConfig::default().validate().unwrap();
        type Case = (&'static str, fn(&mut CloseConfig));
        let cases: [Case; 5] = [
            ("forgetting", |c| c.forgetting = 1.0),
            ("lag", |c| c.lag = 0),
            ("gain_min", |c| c.gain_min = 0.0),
            ("q_minus", |c| c.q_minus = f64::NAN),
            ("initial_gain", |c| c.initial_gain = 5.0),
        ];
        for (key, set) in cases {
            let mut cfg = CloseConfig::default();
            set(&mut cfg);
            let e = Close::new(cfg).unwrap_err().to_string();
            assert!(e.starts_with(&format!("'{key}'")), "{e}");
        }
        // non-finite measurements: zero increment, gains and estimates untouched
        let mut close = Close::new(CloseConfig::default()).unwrap();
        close.reset(2).unwrap();
        let mut inc = [1.0; 3];
        assert_eq!(close.update(&[f64::NAN, 2.0], &mut inc), 1.0);
        assert_eq!(inc, [0.0, 0.6, 0.0]);
        assert_eq!(close.gains(), vec![0.3, 0.3]);
        assert!(close.correlations().iter().all(|r| r.is_finite()));
        let cfg: CloseConfig = toml::from_str("q_plus = 0.01\nlag = 3").unwrap();
        assert_eq!((cfg.q_plus, cfg.lag, cfg.forgetting), (0.01, 3, 0.995));
        assert!(toml::from_str::<CloseConfig>("gian = 1.0").is_err());
        let back: CloseConfig = toml::from_str(&toml::to_string(&cfg).unwrap()).unwrap();
        assert_eq!(back, cfg);
    }

    #[test]
    fn periodogram_parseval_and_edge_cases() {
        let x = normals(3, 20_000, 2.0);
        let p = periodogram(&x, 256);
        assert_eq!(p.len(), 256);
        let (mean, var) = mean_var(&p);
        assert!((mean - mean_var(&x).1).abs() < 1e-9 * mean);
        assert!(
            var.sqrt() < 0.2 * mean,
            "white noise should be flat: {mean} ± {}",
            var.sqrt()
        );
        let sine: Vec<f64> = (0..4096)
            .map(|t| (2.0 * PI * t as f64 / 16.0).sin())
            .collect();
        let p = periodogram(&sine, 256);
        let peak = (0..256).max_by(|&a, &b| p[a].total_cmp(&p[b])).unwrap();
        assert!(peak == 16 || peak == 240, "{peak}");
        let line: f64 = [15, 16, 17, 239, 240, 241].iter().map(|&j| p[j]).sum();
        assert!(
            line / 256.0 > 0.49,
            "the Hann main lobe holds the 0.5 variance"
        );
        let short = &x[..100];
        let p = periodogram(short, 256);
        assert_eq!(p.len(), 100);
        assert!((mean_var(&p).0 - mean_var(short).1).abs() < 1e-9);
        assert!(periodogram(&[], 64).is_empty());
        assert!(periodogram(&[3.0; 50], 16).iter().all(|&v| v == 0.0));
        assert_eq!(periodogram(&[1.0], 16), vec![0.0]);
    }

    #[test]
    fn modelled_residual_limits_and_stability() {
        assert_eq!(max_stable_gain(1.0, 1), 2.0);
        assert!((max_stable_gain(1.0, 2) - 1.0).abs() < 1e-12);
        assert!((max_stable_gain(0.5, 2) - 2.0).abs() < 1e-12);
        assert!((max_stable_gain(1.0, 3) - 2.0 * (PI / 10.0).sin()).abs() < 1e-12);
        assert_eq!(
            (max_stable_gain(1.0, 0), max_stable_gain(0.0, 2)),
            (0.0, 0.0)
        );
        let phi = ar1(4, N, 0.99);
        let psd = periodogram(&phi, 4096);
        let v0 = modelled_residual(&psd, 1.0, 1.0, 0.0, 2);
        assert!((v0 / mean_var(&phi).1 - 1.0).abs() < 1e-9);
        assert!(
            (v0 / (1.0 / (1.0 - 0.99f64.powi(2))) - 1.0).abs() < 0.1,
            "{v0} vs AR(1) 50.25"
        );
        for (gamma, gain, d) in [(1.0, 1.0, 2), (0.4, 2.6, 2), (1.0, -0.1, 2), (1.0, 0.1, 0)] {
            assert_eq!(modelled_residual(&psd, 1.0, gamma, gain, d), f64::INFINITY);
        }
        assert!(modelled_residual(&psd, 1.0, 0.4, 2.4, 2).is_finite());
    }

    #[test]
    fn noise_only_residual_matches_closed_forms_and_simulation() {
        let (zeros, s2) = (vec![0.0; 64], 2.5);
        for (gamma, gain) in [(1.0f64, 0.05), (1.0, 0.5), (0.4, 1.2), (0.7, 1.3)] {
            let c = gamma * gain;
            let d1 = gain * s2 / (gamma * (2.0 - c));
            let got = modelled_residual(&zeros, s2, gamma, gain, 1);
            assert!(
                (got / d1 - 1.0).abs() < 1e-9,
                "d=1 γ={gamma} g={gain}: {got} vs {d1}"
            );
            if c < 1.0 {
                let d2 = gain * s2 * (1.0 + c) / (gamma * (1.0 - c) * (2.0 + c));
                let got = modelled_residual(&zeros, s2, gamma, gain, 2);
                assert!(
                    (got / d2 - 1.0).abs() < 1e-9,
                    "d=2 γ={gamma} g={gain}: {got} vs {d2}"
                );
            }
        }
        let (phi, noise) = (vec![0.0; 200_000], normals(5, 200_000, s2.sqrt()));
        for (gamma, gain, d) in [(1.0, 0.5, 2), (0.5, 0.8, 3), (0.8, 0.3, 4)] {
            let model = modelled_residual(&zeros, s2, gamma, gain, d);
            let sim = sim_residual(&phi, &noise, gamma, d, gain);
            assert!(
                (sim / model - 1.0).abs() < 0.03,
                "d={d}: sim {sim} vs model {model}"
            );
        }
    }

    /// OMGI on φ with the true noise variance against a brute-force gain scan of the simulated
    /// loop (same draws for every gain), for two sensitivities and two noise levels.
    #[test]
    fn omgi_agrees_with_simulated_loop() {
        let phi = ar1(1, N, 0.99);
        for gamma in [1.0, 0.4] {
            let mut found = Vec::new();
            for sigma in [0.3, 10.0] {
                let noise = normals(2, N, sigma);
                let lim = max_stable_gain(gamma, 2);
                let (mut g_best, mut v_best) = (0.0, f64::INFINITY);
                for g in (1..)
                    .map(|i| i as f64 * 0.01)
                    .take_while(|&g| g < lim - 1e-9)
                {
                    let v = sim_residual(&phi, &noise, gamma, 2, g);
                    if v < v_best {
                        (g_best, v_best) = (g, v);
                    }
                }
                let o = omgi_gain(&phi, sigma * sigma, gamma, 2, 4096).unwrap();
                let v = sim_residual(&phi, &noise, gamma, 2, o.gain);
                let what =
                    format!("γ={gamma} σ={sigma}: omgi {o:?} sim {v}, scan {g_best} {v_best}");
                assert!(v <= 1.02 * v_best, "{what}");
                assert!((o.gain - g_best).abs() <= 0.03, "{what}");
                assert!((o.residual_var / v - 1.0).abs() < 0.05, "{what}");
                found.push(o.gain);
            }
            assert!(
                found[0] > 4.0 * found[1],
                "low noise → high gain: {found:?}"
            );
        }
    }

    #[test]
    fn omgi_from_telemetry_recovers_gamma_and_noise() {
        let mut tel = ModalTelemetry {
            n_modes: 2,
            ..Default::default()
        };
        let runs = [(0.6, 1.0, 0.5), (1.0, 3.0, 0.3)]; // (γ, σ, gain of the training loop)
        let cols: Vec<_> = runs
            .iter()
            .enumerate()
            .map(|(k, &(gamma, sigma, gain))| {
                let phi = ar1(10 + k as u64, N, 0.99);
                let noise = normals(20 + k as u64, N, sigma);
                let (e, m, _) = simulate(&phi, &noise, gamma, 2, &mut Integrator::new(gain), false);
                (phi, e, m)
            })
            .collect();
        for t in 0..N {
            for (phi, e, m) in &cols {
                tel.pol.push(phi[t]);
                tel.residual.push(e[t]);
                tel.measurement.push(m[t]);
            }
        }
        let modes = omgi_from_telemetry(&tel, 2, 4096).unwrap();
        // the checked parameters fit the same gains; a delay the model cannot take is refused
        let params = OmgiParams {
            delay: 2,
            segment: 4096,
        };
        assert_eq!(params.check().unwrap().fit(&tel).unwrap(), modes);
        for delay in [0, MAX_MODEL_DELAY + 1] {
            let e = OmgiParams { delay, ..params }
                .check()
                .unwrap_err()
                .to_string();
            assert!(e.contains("'delay'"), "{e}");
        }
        for ((o, &(gamma, sigma, _)), (phi, _, _)) in modes.iter().zip(&runs).zip(&cols) {
            assert!((o.gamma / gamma - 1.0).abs() < 0.03, "{o:?}");
            assert!((o.noise_var / (sigma * sigma) - 1.0).abs() < 0.05, "{o:?}");
            let truth = omgi_gain(phi, sigma * sigma, gamma, 2, 4096).unwrap();
            assert!(
                (o.gain / truth.gain - 1.0).abs() < 0.05,
                "{o:?} vs {truth:?}"
            );
        }
        let mut bad = tel.clone();
        bad.measurement[2 * 77 + 1] = f64::NAN;
        let e = omgi_from_telemetry(&bad, 2, 4096).unwrap_err().to_string();
        assert!(e.contains("mode 1, step 77"), "{e}");
        bad.measurement.pop();
        let e = omgi_from_telemetry(&bad, 2, 4096).unwrap_err().to_string();
        assert!(e.contains("expected length"), "{e}");
        bad.pol.pop();
        assert!(omgi_from_telemetry(&bad, 2, 4096).is_err());
        assert!(omgi_gain(&tel.pol, 1.0, 0.0, 2, 256).is_err());
        assert!(omgi_gain(&[], 1.0, 1.0, 2, 256).is_err());
    }

    /// CLOSE on one mode: mean and relative spread of the gain over the last 20 % of a run.
    fn close_run(phi: &[f64], noise: &[f64], gamma: f64, cfg: CloseConfig) -> (f64, f64) {
        let mut close = Close::new(cfg).unwrap();
        let (_, _, gains) = simulate(phi, noise, gamma, 2, &mut close, true);
        let (mean, var) = mean_var(&gains[gains.len() * 4 / 5..]);
        (mean, var.sqrt() / mean)
    }

    #[test]
    fn close_converges_to_a_stable_near_optimal_gain() {
        let (phi, noise) = (ar1(1, N, 0.99), normals(2, N, 1.0));
        let cfg = CloseConfig {
            initial_gain: 0.1,
            ..Default::default()
        };
        let (g, spread) = close_run(&phi, &noise, 1.0, cfg);
        assert!(spread < 0.1, "gain {g} spread {spread}");
        assert!(g > 0.2 && g < 0.9 * max_stable_gain(1.0, 2), "gain {g}");
        let best = omgi_gain(&phi, 1.0, 1.0, 2, 4096).unwrap();
        let (v, v_best) = (
            sim_residual(&phi, &noise, 1.0, 2, g),
            sim_residual(&phi, &noise, 1.0, 2, best.gain),
        );
        assert!(
            v < 1.1 * v_best,
            "CLOSE gain {g}: {v} vs OMGI {} {v_best}",
            best.gain
        );
        // pure noise: every gain gives ρ < 0, so the gain falls to gain_min
        let (g, _) = close_run(&vec![0.0; N], &noise, 1.0, CloseConfig::default());
        assert!(g < 0.02, "{g}");
    }

    #[test]
    fn close_compensates_a_sensitivity_factor() {
        let (phi, noise) = (ar1(1, N, 0.99), normals(2, N, 0.3));
        let cfg = CloseConfig {
            gain_max: 3.0,
            ..Default::default()
        };
        let (g1, s1) = close_run(&phi, &noise, 1.0, cfg.clone());
        let (g05, s05) = close_run(&phi, &noise, 0.5, cfg);
        assert!(s1 < 0.1 && s05 < 0.1, "spreads {s1} {s05}");
        assert!(
            g1 < max_stable_gain(1.0, 2) && g05 < max_stable_gain(0.5, 2),
            "{g1} {g05}"
        );
        assert!(
            (0.5 * g05 / g1 - 1.0).abs() < 0.15,
            "γ·g: {g1} (γ=1) vs {} (γ=0.5)",
            0.5 * g05
        );
    }
}
