//! Predictive controllers in pseudo-open loop: MMSE reconstruction with a leaky integrator
//! (POLC), a per-mode Kalman filter on an AR(2) disturbance model, and a data-driven linear
//! predictor (the empirical-orthogonal-function form, per mode).
//!
//! # Pseudo-open loop
//!
//! The loop measures m_k(t) = γ_k·e_k(t) + n_k(t), e(t) = φ(t) − u(t − d) (d the loop delay,
//! [`crate::closed_loop`]). Every controller here keeps its own last d commands and rebuilds the
//! **pseudo-open-loop measurement** y_k(t) = m_k(t)/γ_k + u_k(t − d) = φ_k(t) + n_k(t)/γ_k: the
//! disturbance plus white noise of variance r_k = σ_k²/γ_k², whatever the commands were. The
//! command u(t) reaches the DM at t + d, so the best command is the prediction
//! φ̂_k(t + d | y(≤ t)); each controller is a causal filter of y, and its residual is the d-step
//! prediction error. The sensitivity γ_k (PyWFS optical gain × a denoiser's modal gain) must be
//! known: a wrong γ leaves (γ_true/γ − 1)·e in y, small when the residual is small (Fowler et al.
//! 2023 blame most of predictive control's loss on sky on this).
//!
//! # The laws (per mode k; the loop applies u += increment, factor 1)
//!
//! - **POLC / MMSE** ([`PolcConfig`]): u(t) = (1 − g)·u(t − 1) + g·w·y(t), with the modal MMSE
//!   weight w = C_φ/(C_φ + r) (C_φ the disturbance variance, r the noise of y) and g a leaky
//!   integrator gain on the reconstructed disturbance (Gilles 2005: the minimum-variance
//!   reconstructor is stable in closed loop only in this pseudo-open-loop form). The diagonal
//!   modal form is exact when the modal noise is uncorrelated across modes.
//! - **Kalman / LQG** ([`KalmanConfig`]): the state x(t) = [φ(t), φ(t − 1)] of the AR(2) model
//!   φ(t + 1) = a₁φ(t) + a₂φ(t − 1) + w(t), var w = q, observed through y(t) = φ(t) + v(t),
//!   var v = r; the steady-state gain K from the Riccati equation (iterated to convergence), the
//!   filtered state x̂(t|t), and the command the prediction at the time it is applied,
//!   u(t) = [A^d x̂(t|t)]₀. The loop's d-frame delay enters as the d-step prediction (the
//!   controller knows its own past commands, so the delay states are not estimated). Its
//!   residual variance is [A^d P A^dᵀ + Σ_{j<d} A^j Q A^jᵀ]₀₀ with P the filtered covariance
//!   ([`KalmanMode::residual_var`]).
//! - **Linear predictor** ([`PredictorConfig`]): u(t) = Σ_{i<n} c_i·y(t − i), the coefficients
//!   fitted by ridge-regularised least squares of y(t + d) on the last n values of y in
//!   training telemetry (the EOF form of Guyon & Males 2017, one mode at a time; the neighbours'
//!   histories are not used). Optionally ([`OnlineConfig`], [`fit_online_predictor`]) the
//!   coefficients go on learning in the loop: recursive least squares of y(t) on
//!   y(t − d), …, y(t − d − n + 1) with a forgetting factor, from the fitted coefficients
//!   (O(n²) per mode and step).
//!
//! **Integral action.** A stationary model of a slow mode (or POLC's weight w < 1) predicts a
//! fraction of the disturbance's mean over a run: a bias the integrator's integral action
//! would remove. Each controller adds b(t) = b(t − 1) + g_I·m(t)/γ to its command (`integral`,
//! the fits use [`DEFAULT_INTEGRAL`]): the predictor's output depends on y only, so b sees
//! only the predictor's low-frequency error, and the loop it closes is an integrator of gain
//! g_I (stable for g_I < 1 at d = 2).
//!
//! Fits from telemetry: [`fit_polc`], [`fit_kalman`], [`fit_predictor`] (training seeds ≥ 1000;
//! γ_k and σ_k from the telemetry's true residual, as OMGI's, see [`super::mode_quality`]).

use serde::{Deserialize, Serialize};

use super::omgi::mean_var;
use super::{ControlError, Controller, ModalTelemetry, invalid, mode_quality};

/// An AR(2) process φ(t + 1) = a₁·φ(t) + a₂·φ(t − 1) + w(t), var w = `drive_var`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ar2 {
    /// a₁.
    pub a1: f64,
    /// a₂.
    pub a2: f64,
    /// Variance of the driving noise w.
    pub drive_var: f64,
}

impl Ar2 {
    /// Both poles (roots of z² − a₁z − a₂) strictly inside the unit circle.
    pub fn is_stable(&self) -> bool {
        self.a2.abs() < 1.0 && self.a1 + self.a2 < 1.0 && self.a2 - self.a1 < 1.0
    }

    /// No pole outside the unit circle (modulus ≤ 1 + 10⁻⁹): a stable or marginally stable
    /// (integrating) model, which a Kalman filter can run.
    pub fn is_admissible(&self) -> bool {
        self.pole_modulus() <= 1.0 + 1e-9
    }

    /// The stationary variance (a stable model): (1 − a₂)·q / ((1 + a₂)·((1 − a₂)² − a₁²)).
    pub fn variance(&self) -> f64 {
        let (a1, a2) = (self.a1, self.a2);
        (1.0 - a2) * self.drive_var / ((1.0 + a2) * ((1.0 - a2).powi(2) - a1 * a1))
    }

    /// The largest pole modulus.
    pub fn pole_modulus(&self) -> f64 {
        let disc = self.a1 * self.a1 + 4.0 * self.a2;
        if disc >= 0.0 {
            let s = disc.sqrt();
            ((self.a1 + s) / 2.0).abs().max(((self.a1 - s) / 2.0).abs())
        } else {
            (-self.a2).sqrt()
        }
    }

    /// Yule–Walker estimate from a series observed with additive white noise of variance
    /// `noise_var` (subtracted from the lag-0 autocovariance). A series with no signal above the
    /// noise gives the zero model (the mode is left uncontrolled); a non-stationary estimate
    /// falls back to the AR(1) fit a₁ = r₁/r₀ (at most 0.9999), a₂ = 0.
    pub fn fit(series: &[f64], noise_var: f64) -> Result<Ar2, ControlError> {
        if series.len() < 16 {
            return Err(ControlError::Data(format!(
                "AR(2) fit: {} samples, need at least 16",
                series.len()
            )));
        }
        if let Some(i) = series.iter().position(|v| !v.is_finite()) {
            return Err(ControlError::Data(format!(
                "AR(2) fit: non-finite value {} at step {i}",
                series[i]
            )));
        }
        let (mean, _) = mean_var(series);
        let r = |lag: usize| {
            series
                .iter()
                .zip(&series[lag..])
                .map(|(a, b)| (a - mean) * (b - mean))
                .sum::<f64>()
                / series.len() as f64
        };
        let (r0, r1, r2) = (r(0) - noise_var.max(0.0), r(1), r(2));
        let zero = Ar2 {
            a1: 0.0,
            a2: 0.0,
            drive_var: 0.0,
        };
        if r0.is_nan() || r0 <= 0.0 {
            return Ok(zero);
        }
        let det = r0 * r0 - r1 * r1;
        let yw = (det > 0.0).then(|| {
            let a1 = r1 * (r0 - r2) / det;
            let a2 = (r0 * r2 - r1 * r1) / det;
            Ar2 {
                a1,
                a2,
                drive_var: r0 - a1 * r1 - a2 * r2,
            }
        });
        match yw {
            Some(m) if m.is_stable() && m.drive_var > 0.0 => Ok(m),
            _ => {
                let a = (r1 / r0).clamp(-0.9999, 0.9999);
                Ok(Ar2 {
                    a1: a,
                    a2: 0.0,
                    drive_var: r0 * (1.0 - a * a),
                })
            }
        }
    }
}

/// One mode's steady-state Kalman predictor.
#[derive(Clone, Debug, PartialEq)]
pub struct KalmanMode {
    model: Ar2,
    noise: f64,
    gain: [f64; 2],
    predict: [f64; 2],
    filtered: [[f64; 2]; 2],
    delay: usize,
}

fn mat_mul(a: &[[f64; 2]; 2], b: &[[f64; 2]; 2]) -> [[f64; 2]; 2] {
    let mut c = [[0.0; 2]; 2];
    for i in 0..2 {
        for j in 0..2 {
            c[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j];
        }
    }
    c
}

fn transpose(a: &[[f64; 2]; 2]) -> [[f64; 2]; 2] {
    [[a[0][0], a[1][0]], [a[0][1], a[1][1]]]
}

impl KalmanMode {
    /// The steady-state filter of `model` observed with white noise of variance `noise`
    /// (the pseudo-open-loop measurement's: σ²/γ²), predicting `delay` steps ahead. A model with
    /// unit poles (integrating) has a steady state too when it is observed with finite noise.
    pub fn new(model: Ar2, noise: f64, delay: usize) -> Self {
        let a = [[model.a1, model.a2], [1.0, 0.0]];
        let at = transpose(&a);
        let q = model.drive_var.max(0.0);
        // prior covariance P (of x(t) given y(< t)), iterated from the stationary one
        let v = if model.is_stable() {
            model.variance().max(0.0)
        } else {
            q
        };
        let rho = model.a1 / (1.0 - model.a2);
        let mut p = [[v, rho * v], [rho * v, v]];
        let mut filtered = p;
        let mut gain = [0.0; 2];
        for _ in 0..100_000 {
            let s = p[0][0] + noise;
            gain = if s > 0.0 {
                [p[0][0] / s, p[1][0] / s]
            } else {
                [0.0, 0.0]
            };
            for i in 0..2 {
                for j in 0..2 {
                    filtered[i][j] = p[i][j] - gain[i] * p[0][j];
                }
            }
            let mut next = mat_mul(&mat_mul(&a, &filtered), &at);
            next[0][0] += q;
            let change = (0..2)
                .flat_map(|i| (0..2).map(move |j| (i, j)))
                .map(|(i, j)| (next[i][j] - p[i][j]).abs())
                .fold(0.0, f64::max);
            p = next;
            if change <= 1e-15 * p[0][0].abs().max(1e-300) {
                break;
            }
        }
        let mut ad = [[1.0, 0.0], [0.0, 1.0]];
        for _ in 0..delay {
            ad = mat_mul(&a, &ad);
        }
        KalmanMode {
            model,
            noise,
            gain,
            predict: ad[0],
            filtered,
            delay,
        }
    }

    /// The steady-state Kalman gain [K₀, K₁].
    pub fn gain(&self) -> [f64; 2] {
        self.gain
    }

    /// The model.
    pub fn model(&self) -> Ar2 {
        self.model
    }

    /// The analytic steady-state residual variance of the loop: the `delay`-step prediction
    /// error [A^d P A^dᵀ + Σ_{j<d} A^j Q A^jᵀ]₀₀ (P the filtered covariance, Q = diag(q, 0)).
    pub fn residual_var(&self) -> f64 {
        let a = [[self.model.a1, self.model.a2], [1.0, 0.0]];
        let q = self.model.drive_var.max(0.0);
        let mut aj = [[1.0, 0.0], [0.0, 1.0]];
        let mut drive = 0.0;
        for _ in 0..self.delay {
            // A^j Q A^jᵀ, (0,0) element: q·(A^j)₀₀²
            drive += q * aj[0][0] * aj[0][0];
            aj = mat_mul(&a, &aj);
        }
        let apa = mat_mul(&mat_mul(&aj, &self.filtered), &transpose(&aj));
        apa[0][0] + drive
    }

    /// The measurement noise variance of the model (of y).
    pub fn noise_var(&self) -> f64 {
        self.noise
    }

    /// One step: the filtered state from the previous one and y(t); returns the command
    /// (the d-step prediction).
    fn step(&self, x: &mut [f64; 2], y: f64) -> f64 {
        let prior = [self.model.a1 * x[0] + self.model.a2 * x[1], x[0]];
        let innov = y - prior[0];
        x[0] = prior[0] + self.gain[0] * innov;
        x[1] = prior[1] + self.gain[1] * innov;
        self.predict[0] * x[0] + self.predict[1] * x[1]
    }
}

/// POLC with the modal MMSE reconstructor ([`ControllerConfig`](crate::ControllerConfig)
/// `{ kind = "polc", ... }`); one entry per controlled mode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolcConfig {
    /// The loop delay (frames) the controller rebuilds the pseudo-open loop with; must equal
    /// `control.delay`.
    pub delay: usize,
    /// Sensitivity γ_k of the measurement (> 0).
    pub gamma: Vec<f64>,
    /// MMSE weight w_k = C_φ/(C_φ + r) in [0, 1].
    pub weights: Vec<f64>,
    /// Leaky-integrator gain g_k in [0, 1].
    pub gains: Vec<f64>,
    /// Gain of the integral action on the closed-loop measurement ([`Predictive`]); 0: none.
    #[serde(default)]
    pub integral: f64,
}

/// The per-mode Kalman controller (`{ kind = "kalman", ... }`); one entry per controlled mode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KalmanConfig {
    /// The loop delay (frames); must equal `control.delay`.
    pub delay: usize,
    /// Sensitivity γ_k of the measurement (> 0).
    pub gamma: Vec<f64>,
    /// Measurement noise variance σ_k² (in measurement units, ≥ 0): y's is σ_k²/γ_k².
    pub noise_var: Vec<f64>,
    /// AR(2) coefficients [a₁, a₂] of each mode's disturbance (poles inside the unit circle).
    pub ar: Vec<[f64; 2]>,
    /// Driving-noise variance of each AR(2) model (≥ 0).
    pub drive_var: Vec<f64>,
    /// Gain of the integral action on the closed-loop measurement ([`Predictive`]); 0: none.
    #[serde(default)]
    pub integral: f64,
}

/// The per-mode linear predictor (`{ kind = "predictor", ... }`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictorConfig {
    /// The loop delay (frames); must equal `control.delay`.
    pub delay: usize,
    /// Sensitivity γ_k of the measurement (> 0).
    pub gamma: Vec<f64>,
    /// Per mode, the coefficients c₀…c_{n−1} of y(t), …, y(t − n + 1) (all modes the same n).
    pub coefficients: Vec<Vec<f64>>,
    /// Gain of the integral action on the closed-loop measurement ([`Predictive`]); 0: none.
    #[serde(default)]
    pub integral: f64,
    /// The online update of the coefficients (recursive least squares from the loop's own
    /// pseudo-open-loop series); absent: the coefficients stay as given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub online: Option<OnlineConfig>,
}

/// The online recursive-least-squares (RLS) update of a linear predictor
/// ([`PredictorConfig::online`]): at every step the regression of y(t) on
/// [y(t − d), …, y(t − d − n + 1)] takes one more sample, the coefficients start from the
/// configured ones and the samples weigh λ^age. With λ = 1 and P₀ = p·I the coefficients after
/// T samples are exactly the ridge least squares of those samples with the penalty ‖c − c₀‖²/p
/// (tested against [`fit_fir`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnlineConfig {
    /// Forgetting factor λ ∈ (0, 1]: the fit's memory is about 1/(1 − λ) steps (1: every
    /// sample kept).
    pub forgetting: f64,
    /// Per mode, the initial covariance p_k of the coefficients (P₀ = p_k·I; finite, ≥ 0):
    /// the configured coefficients weigh about 1/(p_k·E(y²)) samples; 0 keeps the mode's
    /// coefficients fixed.
    pub prior_var: Vec<f64>,
}

fn check_len(key: &str, got: usize, expected: usize) -> Result<(), ControlError> {
    if got != expected {
        return Err(ControlError::Length {
            what: format!("'{key}'"),
            expected,
            got,
        });
    }
    Ok(())
}

fn check_values(
    key: &str,
    v: &[f64],
    ok: impl Fn(f64) -> bool,
    reason: &str,
) -> Result<(), ControlError> {
    match v.iter().position(|x| !ok(*x)) {
        Some(i) => Err(invalid(&format!("{key}[{i}]"), v[i], reason)),
        None => Ok(()),
    }
}

fn check_delay(delay: usize) -> Result<(), ControlError> {
    if delay == 0 || delay > super::MAX_MODEL_DELAY {
        return Err(invalid(
            "delay",
            delay as f64,
            &format!("must be in 1..={}", super::MAX_MODEL_DELAY),
        ));
    }
    Ok(())
}

fn check_integral(g: f64) -> Result<(), ControlError> {
    if !(0.0..1.0).contains(&g) {
        return Err(invalid("integral", g, "must be in [0, 1)"));
    }
    Ok(())
}

fn check_gamma(gamma: &[f64]) -> Result<(), ControlError> {
    if gamma.is_empty() {
        return Err(ControlError::Data("'gamma' is empty: no modes".into()));
    }
    check_values(
        "gamma",
        gamma,
        |x| x.is_finite() && x > 0.0,
        "must be finite and > 0",
    )
}

impl PolcConfig {
    /// Check lengths and ranges (errors name the key and the element).
    pub fn validate(&self) -> Result<(), ControlError> {
        check_delay(self.delay)?;
        check_integral(self.integral)?;
        check_gamma(&self.gamma)?;
        let n = self.gamma.len();
        check_len("weights", self.weights.len(), n)?;
        check_len("gains", self.gains.len(), n)?;
        let unit = |x: f64| (0.0..=1.0).contains(&x);
        check_values("weights", &self.weights, unit, "must be in [0, 1]")?;
        check_values("gains", &self.gains, unit, "must be in [0, 1]")
    }
}

impl KalmanConfig {
    /// Check lengths, ranges and stability (errors name the key, the element and the value).
    pub fn validate(&self) -> Result<(), ControlError> {
        check_delay(self.delay)?;
        check_integral(self.integral)?;
        check_gamma(&self.gamma)?;
        let n = self.gamma.len();
        check_len("noise_var", self.noise_var.len(), n)?;
        check_len("ar", self.ar.len(), n)?;
        check_len("drive_var", self.drive_var.len(), n)?;
        let nonneg = |x: f64| x.is_finite() && x >= 0.0;
        check_values(
            "noise_var",
            &self.noise_var,
            nonneg,
            "must be finite and >= 0",
        )?;
        check_values(
            "drive_var",
            &self.drive_var,
            nonneg,
            "must be finite and >= 0",
        )?;
        for (k, &[a1, a2]) in self.ar.iter().enumerate() {
            for (j, a) in [a1, a2].into_iter().enumerate() {
                if !a.is_finite() {
                    return Err(invalid(&format!("ar[{k}][{j}]"), a, "must be finite"));
                }
            }
            let m = Ar2 {
                a1,
                a2,
                drive_var: 1.0,
            };
            if !m.is_admissible() {
                return Err(invalid(
                    &format!("ar[{k}]"),
                    m.pole_modulus(),
                    &format!(
                        "[{a1}, {a2}] has a pole of modulus {:.6} (must not be outside the unit circle)",
                        m.pole_modulus()
                    ),
                ));
            }
        }
        Ok(())
    }
}

impl PredictorConfig {
    /// Check lengths and values (errors name the key and the element).
    pub fn validate(&self) -> Result<(), ControlError> {
        check_delay(self.delay)?;
        check_integral(self.integral)?;
        check_gamma(&self.gamma)?;
        check_len("coefficients", self.coefficients.len(), self.gamma.len())?;
        let order = self.coefficients[0].len();
        if order == 0 {
            return Err(ControlError::Data(
                "'coefficients[0]' is empty: the order must be ≥ 1".into(),
            ));
        }
        for (k, c) in self.coefficients.iter().enumerate() {
            check_len(&format!("coefficients[{k}]"), c.len(), order)?;
            check_values(
                &format!("coefficients[{k}]"),
                c,
                f64::is_finite,
                "must be finite",
            )?;
        }
        if let Some(o) = &self.online {
            if !(o.forgetting > 0.0 && o.forgetting <= 1.0) {
                return Err(invalid(
                    "online.forgetting",
                    o.forgetting,
                    "must be in (0, 1]",
                ));
            }
            check_len("online.prior_var", o.prior_var.len(), self.gamma.len())?;
            check_values(
                "online.prior_var",
                &o.prior_var,
                |x| x.is_finite() && x >= 0.0,
                "must be finite and >= 0",
            )?;
        }
        Ok(())
    }
}

/// One mode's recursive-least-squares state ([`OnlineConfig`]).
#[derive(Clone, Debug)]
struct Rls {
    /// λ.
    forgetting: f64,
    /// P₀ = prior·I.
    prior: f64,
    /// The configured coefficients (the start of every run).
    initial: Vec<f64>,
    /// The coefficients' covariance P (n × n, row-major, kept exactly symmetric).
    p: Vec<f64>,
    /// Scratch: P·x.
    px: Vec<f64>,
}

impl Rls {
    fn new(forgetting: f64, prior: f64, initial: Vec<f64>) -> Self {
        let n = initial.len();
        let mut r = Rls {
            forgetting,
            prior,
            initial,
            p: vec![0.0; n * n],
            px: vec![0.0; n],
        };
        r.clear();
        r
    }

    fn clear(&mut self) {
        let n = self.initial.len();
        self.p.fill(0.0);
        for i in 0..n {
            self.p[i * n + i] = self.prior;
        }
    }

    /// One sample: the regressor `x` (len n), the target `y`; updates `c` in place. A sample
    /// whose update is not finite is skipped.
    fn update(&mut self, c: &mut [f64], x: &[f64], y: f64) {
        let n = c.len();
        for (i, pxi) in self.px.iter_mut().enumerate() {
            *pxi = self.p[i * n..(i + 1) * n]
                .iter()
                .zip(x)
                .map(|(a, b)| a * b)
                .sum();
        }
        let denom = self.forgetting + x.iter().zip(&self.px).map(|(a, b)| a * b).sum::<f64>();
        let err = y - c.iter().zip(x).map(|(a, b)| a * b).sum::<f64>();
        if !(denom.is_finite() && denom > 0.0 && err.is_finite()) {
            return;
        }
        let scale = err / denom;
        if self.px.iter().any(|v| !(v * scale).is_finite()) {
            return;
        }
        for (ci, pxi) in c.iter_mut().zip(&self.px) {
            *ci += pxi * scale;
        }
        let inv = 1.0 / self.forgetting;
        for i in 0..n {
            for j in 0..=i {
                let v = (self.p[i * n + j] - self.px[i] * self.px[j] / denom) * inv;
                self.p[i * n + j] = v;
                self.p[j * n + i] = v;
            }
        }
    }
}

/// The law of each mode.
#[derive(Clone, Debug)]
enum Law {
    Polc { w: f64, g: f64 },
    Kalman(Box<KalmanMode>),
    Fir(Vec<f64>, Option<Box<Rls>>),
}

/// A pseudo-open-loop predictive controller (POLC, Kalman or linear predictor), built from
/// [`PolcConfig`], [`KalmanConfig`] or [`PredictorConfig`].
#[derive(Clone, Debug)]
pub struct Predictive {
    kind: &'static str,
    delay: usize,
    gamma: Vec<f64>,
    laws: Vec<Law>,
    /// The current command of each mode.
    u: Vec<f64>,
    /// The last `delay` commands, oldest first (u(t − d) at the front), row per step.
    past: std::collections::VecDeque<Vec<f64>>,
    /// Per mode, the Kalman state or the last n values of y (newest first).
    state: Vec<Vec<f64>>,
    /// Gain of the integral action.
    integral: f64,
    /// Per mode, the integral action's command (in the disturbance's units).
    bias: Vec<f64>,
    /// Per mode, the predictor's own command (without the integral action).
    law_u: Vec<f64>,
    /// Steps since the last reset.
    steps: usize,
}

impl Predictive {
    /// POLC with the modal MMSE weights.
    pub fn polc(c: &PolcConfig) -> Result<Self, ControlError> {
        c.validate()?;
        let laws = c
            .weights
            .iter()
            .zip(&c.gains)
            .map(|(&w, &g)| Law::Polc { w, g })
            .collect();
        Ok(Self::with(
            "polc",
            c.delay,
            c.gamma.clone(),
            laws,
            c.integral,
        ))
    }

    /// The per-mode Kalman controller.
    pub fn kalman(c: &KalmanConfig) -> Result<Self, ControlError> {
        c.validate()?;
        let laws = (0..c.gamma.len())
            .map(|k| {
                let model = Ar2 {
                    a1: c.ar[k][0],
                    a2: c.ar[k][1],
                    drive_var: c.drive_var[k],
                };
                let r = c.noise_var[k] / (c.gamma[k] * c.gamma[k]);
                Law::Kalman(Box::new(KalmanMode::new(model, r, c.delay)))
            })
            .collect();
        Ok(Self::with(
            "kalman",
            c.delay,
            c.gamma.clone(),
            laws,
            c.integral,
        ))
    }

    /// The linear predictor.
    pub fn predictor(c: &PredictorConfig) -> Result<Self, ControlError> {
        c.validate()?;
        let laws = c
            .coefficients
            .iter()
            .enumerate()
            .map(|(k, v)| {
                let rls = c
                    .online
                    .as_ref()
                    .filter(|o| o.prior_var[k] > 0.0)
                    .map(|o| Box::new(Rls::new(o.forgetting, o.prior_var[k], v.clone())));
                Law::Fir(v.clone(), rls)
            })
            .collect();
        Ok(Self::with(
            if c.online.is_some() {
                "predictor-online"
            } else {
                "predictor"
            },
            c.delay,
            c.gamma.clone(),
            laws,
            c.integral,
        ))
    }

    fn with(
        kind: &'static str,
        delay: usize,
        gamma: Vec<f64>,
        laws: Vec<Law>,
        integral: f64,
    ) -> Self {
        let mut p = Predictive {
            kind,
            delay,
            gamma,
            laws,
            u: Vec::new(),
            past: Default::default(),
            state: Vec::new(),
            integral,
            bias: Vec::new(),
            law_u: Vec::new(),
            steps: 0,
        };
        p.clear();
        p
    }

    fn clear(&mut self) {
        let n = self.laws.len();
        self.u = vec![0.0; n];
        self.bias = vec![0.0; n];
        self.law_u = vec![0.0; n];
        self.past = (0..self.delay).map(|_| vec![0.0; n]).collect();
        self.steps = 0;
        let delay = self.delay;
        for l in &mut self.laws {
            if let Law::Fir(c, Some(rls)) = l {
                c.copy_from_slice(&rls.initial);
                rls.clear();
            }
        }
        self.state = self
            .laws
            .iter()
            .map(|l| match l {
                // an online predictor keeps d more values: the regressor of y(t) is y(t − d), …
                Law::Fir(c, Some(_)) => vec![0.0; c.len() + delay],
                Law::Fir(c, None) => vec![0.0; c.len()],
                _ => vec![0.0; 2],
            })
            .collect();
    }

    /// The linear predictor's current coefficients per mode (those of the last step with the
    /// online update; empty for the other laws).
    pub fn coefficients(&self) -> Vec<&[f64]> {
        self.laws
            .iter()
            .filter_map(|l| match l {
                Law::Fir(c, _) => Some(c.as_slice()),
                _ => None,
            })
            .collect()
    }

    /// The Kalman modes (empty for the other laws).
    pub fn kalman_modes(&self) -> Vec<&KalmanMode> {
        self.laws
            .iter()
            .filter_map(|l| match l {
                Law::Kalman(k) => Some(k.as_ref()),
                _ => None,
            })
            .collect()
    }
}

impl Controller for Predictive {
    fn name(&self) -> String {
        format!(
            "{}({} modes, delay {})",
            self.kind,
            self.laws.len(),
            self.delay
        )
    }

    fn reset(&mut self, n_modes: usize) -> Result<(), ControlError> {
        if self.laws.len() != n_modes {
            return Err(ControlError::Length {
                what: format!("{} controller modes", self.kind),
                expected: n_modes,
                got: self.laws.len(),
            });
        }
        self.clear();
        Ok(())
    }

    fn update(&mut self, m: &[f64], increment: &mut [f64]) -> f64 {
        increment.fill(0.0);
        let n = self.laws.len().min(m.len()).min(increment.len());
        let applied = self
            .past
            .pop_front()
            .unwrap_or_else(|| vec![0.0; self.u.len()]);
        for k in 0..n {
            let y = m[k] / self.gamma[k] + applied[k];
            let s = &mut self.state[k];
            let u = match &mut self.laws[k] {
                Law::Polc { w, g } => (1.0 - *g) * self.law_u[k] + *g * *w * y,
                Law::Kalman(km) => {
                    let mut x = [s[0], s[1]];
                    let u = km.step(&mut x, y);
                    s[0] = x[0];
                    s[1] = x[1];
                    u
                }
                Law::Fir(c, rls) => {
                    s.rotate_right(1);
                    s[0] = y;
                    let order = c.len();
                    if let Some(r) = rls {
                        // the regressor y(t − d), …, y(t − d − n + 1) once it is all measured
                        if self.steps + 1 >= order + self.delay {
                            r.update(c, &s[self.delay..self.delay + order], y);
                        }
                    }
                    c.iter().zip(&s[..order]).map(|(a, b)| a * b).sum()
                }
            };
            self.law_u[k] = u;
            self.bias[k] += self.integral * m[k] / self.gamma[k];
            let total = u + self.bias[k];
            increment[k] = total - self.u[k];
            self.u[k] = total;
        }
        let mut row = applied;
        row.copy_from_slice(&self.u);
        self.past.push_back(row);
        self.steps += 1;
        1.0
    }

    fn gains(&self) -> Vec<f64> {
        self.laws
            .iter()
            .map(|l| match l {
                Law::Polc { w, g } => w * g,
                Law::Kalman(k) => k.gain()[0],
                Law::Fir(c, _) => c.iter().sum(),
            })
            .collect()
    }

    fn delay(&self) -> Option<usize> {
        Some(self.delay)
    }
}

/// The per-mode pseudo-open-loop series of a telemetry record, with each mode's sensitivity
/// and the noise variance of y: y_k(t) = m_k(t)/γ_k + (φ_k(t) − e_k(t)) (the DM's coefficient
/// is the disturbance minus the residual). Modes with no usable sensitivity (γ ≤ 10⁻⁶) get
/// γ = 1 and an infinite noise (they stay uncontrolled).
pub struct PolSeries {
    /// γ_k.
    pub gamma: Vec<f64>,
    /// Noise variance of the measurement σ_k² (measurement units).
    pub noise_var: Vec<f64>,
    /// y_k(t), one series per mode.
    pub series: Vec<Vec<f64>>,
    /// The telemetry's true disturbance φ_k(t), one series per mode.
    pub disturbance: Vec<Vec<f64>>,
}

impl PolSeries {
    /// From telemetry (after the discarded steps); errors on an empty or inconsistent record or
    /// non-finite samples.
    pub fn from_telemetry(t: &ModalTelemetry) -> Result<Self, ControlError> {
        super::omgi::check_telemetry(t)?;
        let (nm, len) = (t.n_modes, t.pol.len());
        let q = mode_quality(&t.measurement, &t.residual, nm);
        let steps = len / nm;
        let mut gamma = Vec::with_capacity(nm);
        let mut noise_var = Vec::with_capacity(nm);
        let mut series = Vec::with_capacity(nm);
        let mut disturbance = Vec::with_capacity(nm);
        for (k, qk) in q.iter().enumerate() {
            disturbance.push((0..steps).map(|s| t.pol[s * nm + k]).collect());
            let usable = qk.gamma.is_finite() && qk.gamma > 1e-6;
            let g = if usable { qk.gamma } else { 1.0 };
            gamma.push(g);
            noise_var.push(if usable { qk.noise_var } else { f64::INFINITY });
            series.push(
                (0..steps)
                    .map(|s| {
                        let i = s * nm + k;
                        let m = if usable { t.measurement[i] / g } else { 0.0 };
                        m + t.pol[i] - t.residual[i]
                    })
                    .collect(),
            );
        }
        Ok(PolSeries {
            gamma,
            noise_var,
            series,
            disturbance,
        })
    }

    /// The noise variance of y_k: σ_k²/γ_k².
    pub fn y_noise(&self, k: usize) -> f64 {
        self.noise_var[k] / (self.gamma[k] * self.gamma[k])
    }
}

/// Integral-action gain of the fitted controllers.
pub const DEFAULT_INTEGRAL: f64 = 0.02;

/// Mean square d-step error of a causal filter of y against y itself, d steps on (the noise
/// of the target adds the same constant to every filter, so the minimum is the filter's).
fn offline_error(y: &[f64], delay: usize, mut filter: impl FnMut(f64) -> f64) -> f64 {
    let burn = (y.len() / 10).min(200);
    let (mut acc, mut count) = (0.0, 0usize);
    let mut pred = std::collections::VecDeque::with_capacity(delay + 1);
    for (t, &v) in y.iter().enumerate() {
        if pred.len() == delay {
            let p: f64 = pred.pop_front().unwrap_or(0.0);
            if t >= burn {
                acc += (v - p).powi(2);
                count += 1;
            }
        }
        pred.push_back(filter(v));
    }
    acc / count.max(1) as f64
}

/// POLC from telemetry: per mode the MMSE weight from the pseudo-open-loop variance and noise,
/// and the leaky gain g ∈ {0.01, …, 1} of the lowest d-step error on the training series.
pub fn fit_polc(t: &ModalTelemetry, delay: usize) -> Result<PolcConfig, ControlError> {
    check_delay(delay)?;
    let pol = PolSeries::from_telemetry(t)?;
    let (mut weights, mut gains) = (Vec::new(), Vec::new());
    for (k, y) in pol.series.iter().enumerate() {
        let r = pol.y_noise(k);
        let (_, var) = mean_var(y);
        let c = (var - r).max(0.0);
        let w = if r.is_finite() && var > 0.0 {
            c / (c + r)
        } else {
            0.0
        };
        let (mut best, mut best_err) = (0.0, f64::INFINITY);
        if w > 0.0 {
            for i in 1..=100 {
                let g = i as f64 / 100.0;
                let mut u = 0.0;
                let err = offline_error(y, delay, |v| {
                    u = (1.0 - g) * u + g * w * v;
                    u
                });
                if err < best_err {
                    (best, best_err) = (g, err);
                }
            }
        }
        weights.push(w);
        gains.push(best);
    }
    Ok(PolcConfig {
        delay,
        gamma: pol.gamma,
        weights,
        gains,
        integral: DEFAULT_INTEGRAL,
    })
}

/// The Kalman controller from telemetry: per mode the AR(2) model of the disturbance and the
/// measurement's γ and noise. As OMGI here, the model's poles are identified on the
/// telemetry's true disturbance ([`ModalTelemetry::pol`]): least squares of φ(t + 1) on φ(t),
/// φ(t − 1) (the best one-step predictor, no pole outside the unit circle:
/// [`ar2_least_squares`]), Yule–Walker ([`Ar2::fit`]) if that is singular; the drive variance
/// is the one-step residual's. (Scaling the drive to the value whose filter best predicts the
/// noisy pseudo-open-loop series offline was tried and lowered the closed-loop SR at mags 15
/// and 16: the PyWFS's measurement error is not the white noise of the model.) A real
/// system has only y; [`Ar2::fit`] with y's noise variance is the estimate for it (less
/// accurate at low SNR: the corrected lag-0 term is the difference of two large numbers).
pub fn fit_kalman(t: &ModalTelemetry, delay: usize) -> Result<KalmanConfig, ControlError> {
    check_delay(delay)?;
    let pol = PolSeries::from_telemetry(t)?;
    let mut cfg = KalmanConfig {
        delay,
        gamma: pol.gamma.clone(),
        noise_var: Vec::new(),
        ar: Vec::new(),
        drive_var: Vec::new(),
        integral: DEFAULT_INTEGRAL,
    };
    for (k, phi) in pol.disturbance.iter().enumerate() {
        let r = pol.y_noise(k);
        let m = if r.is_finite() {
            ar2_least_squares(phi)
                .map_or_else(|| Ar2::fit(phi, 0.0), Ok)
                .map_err(|e| ControlError::Data(format!("mode {k}: {e}")))?
        } else {
            Ar2 {
                a1: 0.0,
                a2: 0.0,
                drive_var: 0.0,
            }
        };
        cfg.ar.push([m.a1, m.a2]);
        cfg.drive_var.push(m.drive_var);
        // an unusable mode: any finite noise with a zero model gives a zero gain
        cfg.noise_var
            .push(if r.is_finite() { pol.noise_var[k] } else { 1.0 });
    }
    Ok(cfg)
}

/// Largest pole modulus of a fitted AR(2) model ([`ar2_least_squares`]): 1, so a disturbance
/// that drifts over the training record keeps a unit root (the Kalman filter then follows its
/// mean: a stationary model with poles at 0.999 pulls the prediction of a slow mode towards 0
/// and leaves a bias that the integrator's integral action would have removed).
pub const MAX_POLE: f64 = 1.0;

/// The least-squares AR(2) fit (one-step prediction) of a series, its poles pulled inside the
/// closed unit disc when the fit is explosive (a smooth disturbance over a short record fits
/// as a double unit root: a constant-velocity model), the drive variance from the residuals of the final model. None if too
/// short or singular.
pub fn ar2_least_squares(x: &[f64]) -> Option<Ar2> {
    if x.len() < 16 || x.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let (mean, _) = mean_var(x);
    let c: Vec<f64> = x.iter().map(|v| v - mean).collect();
    let a = fit_fir(&c, 2, 1, 0.0)?;
    let (mut a1, mut a2) = (a[0], a[1]);
    if !(a1.is_finite() && a2.is_finite()) {
        return None;
    }
    let rho = MAX_POLE;
    let disc = a1 * a1 + 4.0 * a2;
    if disc < 0.0 {
        let m = (-a2).sqrt();
        if m > rho {
            (a1, a2) = (a1 * rho / m, a2 * (rho / m).powi(2));
        }
    } else {
        let s = disc.sqrt();
        let (p1, p2) = (
            ((a1 + s) / 2.0).clamp(-rho, rho),
            ((a1 - s) / 2.0).clamp(-rho, rho),
        );
        (a1, a2) = (p1 + p2, -p1 * p2);
    }
    let n = c.len() - 2;
    let drive_var = (2..c.len())
        .map(|t| (c[t] - a1 * c[t - 1] - a2 * c[t - 2]).powi(2))
        .sum::<f64>()
        / n as f64;
    let m = Ar2 { a1, a2, drive_var };
    (m.is_admissible() && drive_var.is_finite()).then_some(m)
}

/// Solve the symmetric positive-definite system `a x = b` (n × n row-major) by Cholesky;
/// None if not positive definite.
fn solve_spd(a: &[f64], b: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let s = a[i * n + j] - (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum::<f64>();
            if i == j {
                if s.is_nan() || s <= 0.0 {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    let mut z = vec![0.0; n];
    for i in 0..n {
        z[i] = (b[i] - (0..i).map(|k| l[i * n + k] * z[k]).sum::<f64>()) / l[i * n + i];
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        x[i] = (z[i] - (i + 1..n).map(|k| l[k * n + i] * x[k]).sum::<f64>()) / l[i * n + i];
    }
    Some(x)
}

/// Ridge least squares of y(t + d) on [y(t), …, y(t − n + 1)]: the coefficients, with the
/// regularisation `ridge` relative to the mean diagonal of the normal matrix.
pub fn fit_fir(y: &[f64], order: usize, delay: usize, ridge: f64) -> Option<Vec<f64>> {
    let n = order;
    if n == 0 || y.len() < n + delay + 1 {
        return None;
    }
    let mut ata = vec![0.0; n * n];
    let mut atb = vec![0.0; n];
    for t in (n - 1)..(y.len() - delay) {
        let target = y[t + delay];
        for i in 0..n {
            let xi = y[t - i];
            atb[i] += xi * target;
            for j in 0..=i {
                ata[i * n + j] += xi * y[t - j];
            }
        }
    }
    for i in 0..n {
        for j in 0..i {
            ata[j * n + i] = ata[i * n + j];
        }
    }
    let diag = (0..n).map(|i| ata[i * n + i]).sum::<f64>() / n as f64;
    if diag.is_nan() || diag <= 0.0 {
        return Some(vec![0.0; n]);
    }
    for i in 0..n {
        ata[i * n + i] += ridge.max(0.0) * diag;
    }
    solve_spd(&ata, &atb, n)
}

/// The linear predictor from telemetry: per mode, ridge least squares of order `order`
/// ([`fit_fir`]) on the pseudo-open-loop series, the ridge chosen per mode among `ridge` × 10^j
/// (j = 0…4) by the d-step error on the second half of the series of a fit on the first half,
/// then refitted on the whole series. Modes with no usable sensitivity get zero coefficients.
pub fn fit_predictor(
    t: &ModalTelemetry,
    delay: usize,
    order: usize,
    ridge: f64,
) -> Result<PredictorConfig, ControlError> {
    fit_predictor_on(&PolSeries::from_telemetry(t)?, delay, order, ridge)
}

/// [`fit_predictor`] on the telemetry's pseudo-open-loop series.
fn fit_predictor_on(
    pol: &PolSeries,
    delay: usize,
    order: usize,
    ridge: f64,
) -> Result<PredictorConfig, ControlError> {
    check_delay(delay)?;
    if order == 0 {
        return Err(invalid("order", 0.0, "must be >= 1"));
    }
    if !(ridge.is_finite() && ridge > 0.0) {
        return Err(invalid("ridge", ridge, "must be finite and > 0"));
    }
    let coefficients = pol
        .series
        .iter()
        .enumerate()
        .map(|(k, y)| {
            if !pol.noise_var[k].is_finite() {
                return Ok(vec![0.0; order]);
            }
            let half = y.len() / 2;
            let (train, test) = (&y[..half], &y[half..]);
            let mut best = (ridge, f64::INFINITY);
            for j in 0..5 {
                let lam = ridge * 10f64.powi(j);
                if let Some(c) = fit_fir(train, order, delay, lam) {
                    let mut hist = vec![0.0; order];
                    let err = offline_error(test, delay, |v| {
                        hist.rotate_right(1);
                        hist[0] = v;
                        c.iter().zip(&hist).map(|(a, b)| a * b).sum()
                    });
                    if err < best.1 {
                        best = (lam, err);
                    }
                }
            }
            fit_fir(y, order, delay, best.0).ok_or_else(|| {
                ControlError::Data(format!(
                    "mode {k}: {} steps are too few for order {order} at delay {delay}",
                    y.len()
                ))
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(PredictorConfig {
        delay,
        gamma: pol.gamma.clone(),
        coefficients,
        integral: DEFAULT_INTEGRAL,
        online: None,
    })
}

/// Forgetting factor of the fitted online predictors: a memory of about 2000 steps, the
/// training record's length.
pub const DEFAULT_FORGETTING: f64 = 0.9995;

/// The linear predictor of [`fit_predictor`] with the online update ([`OnlineConfig`]):
/// forgetting λ = `forgetting`, and per mode the prior P₀ = I/(prior_steps·E(y²)) that gives the fitted
/// coefficients the weight of `prior_steps` samples (E(y²) the training series' mean square;
/// the batch fit's normal matrix has the diagonal T·E(y²) after T samples). Modes with no
/// usable sensitivity keep their (zero) coefficients.
pub fn fit_online_predictor(
    t: &ModalTelemetry,
    delay: usize,
    order: usize,
    ridge: f64,
    forgetting: f64,
    prior_steps: f64,
) -> Result<PredictorConfig, ControlError> {
    if !(forgetting > 0.0 && forgetting <= 1.0) {
        return Err(invalid("forgetting", forgetting, "must be in (0, 1]"));
    }
    if !(prior_steps.is_finite() && prior_steps > 0.0) {
        return Err(invalid(
            "prior_steps",
            prior_steps,
            "must be finite and > 0",
        ));
    }
    let pol = PolSeries::from_telemetry(t)?;
    let mut cfg = fit_predictor_on(&pol, delay, order, ridge)?;
    let prior_var = pol
        .series
        .iter()
        .zip(&pol.noise_var)
        .map(|(y, r)| {
            let ms = y.iter().map(|v| v * v).sum::<f64>() / y.len().max(1) as f64;
            if r.is_finite() && ms > 0.0 && ms.is_finite() {
                1.0 / (prior_steps * ms)
            } else {
                0.0
            }
        })
        .collect();
    cfg.online = Some(OnlineConfig {
        forgetting,
        prior_var,
    });
    Ok(cfg)
}
