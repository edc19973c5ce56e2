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
//! Controllers: [`Integrator`] (one gain), [`ModalGains`] (one integrator gain per mode) and
//! [`Close`], which drives per-mode gains online from the measurements' autocorrelation.
//! [`omgi_gain`] / [`omgi_from_telemetry`] compute optimised modal gains off line (OMGI).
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

use std::f64::consts::PI;

use rustfft::FftPlanner;
use rustfft::num_complex::Complex;
use serde::{Deserialize, Serialize};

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

fn invalid(key: &str, value: f64, reason: &str) -> ControlError {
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

/// Parameters of [`Close`]. Defaults are for the nominal delay d = 2 at ~1 kHz; they were
/// checked on synthetic AR(1) and AR(2) modes with noise from 3 % to 100 % of the disturbance
/// RMS and γ = 1 or 0.5, where CLOSE settled within 0–15 % (mean 4 %) of the OMGI residual.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CloseConfig {
    /// Gain of every mode at reset. Default 0.3: a third of the d = 2 limit, a safe bootstrap
    /// from which the gain can move either way.
    pub initial_gain: f64,
    /// Forgetting factor p of the covariance estimates, N ← p·N + (1−p)·x. Default 0.995: an
    /// averaging window of 1/(1−p) = 200 frames (0.2 s at 1 kHz), long enough for a usable
    /// correlation estimate (its noise ~1/√200 sets the gain jitter, ~5–7 %), shorter than the
    /// gain's own time constant (~1/q frames) so the two loops do not fight.
    pub forgetting: f64,
    /// Learning factor q when ρ − r > 0 (gain increases). Default 0.002: far from the
    /// optimum (ρ − r ≈ 0.5) the gain grows 0.1 % a frame, a factor e in ~1000 frames (1 s).
    pub q_plus: f64,
    /// Learning factor q when ρ − r ≤ 0 (gain decreases). Default 0.003, above q_plus:
    /// lowering a gain that is too high is the safe direction and should be quicker (the
    /// asymmetry also biases the gain slightly low under estimation noise).
    pub q_minus: f64,
    /// Set point r of ρ = N_δ/N_0. Default 0: the minimum-variance condition (module docs).
    /// A slightly negative r (−0.05) settles at higher gains, where the noise echo makes ρ < 0;
    /// in the tests above it helped the noisiest modes but cost more elsewhere (mean 6 %).
    pub set_point: f64,
    /// Lag δ (frames) of the correlation. Default 2 = the nominal loop delay d (the lag of the
    /// first noise echo): set it to d. δ < d lets the gain run away to `gain_max`.
    pub lag: usize,
    /// Lowest gain. Default 0.01 (must be > 0: the updates are multiplicative).
    pub gain_min: f64,
    /// Highest gain. Default 0.9, below the d = 2 limit γ·g < 1 for every γ ≤ 1; raise it
    /// (e.g. to 2–3) to compensate PyWFS optical gains γ < 1: the correlation feedback lowers
    /// the gain before γ·g reaches the limit.
    pub gain_max: f64,
    /// Steps during which the gains stay at `initial_gain` while the estimates fill. Default
    /// 400 (two averaging windows).
    pub warmup: usize,
}

impl Default for CloseConfig {
    fn default() -> Self {
        Self {
            initial_gain: 0.3,
            forgetting: 0.995,
            q_plus: 0.002,
            q_minus: 0.003,
            set_point: 0.0,
            lag: 2,
            gain_min: 0.01,
            gain_max: 0.9,
            warmup: 400,
        }
    }
}

impl CloseConfig {
    /// Check ranges; the error names the key and value.
    pub fn validate(&self) -> Result<(), ControlError> {
        let check = |ok: bool, key: &str, v: f64, reason: &str| match ok {
            true => Ok(()),
            false => Err(invalid(key, v, &format!("must be {reason}"))),
        };
        let (lo, hi, p) = (self.gain_min, self.gain_max, self.forgetting);
        let (qp, qm, r, g0) = (self.q_plus, self.q_minus, self.set_point, self.initial_gain);
        let (lag, nonneg) = (self.lag as f64, |v: f64| v >= 0.0 && v.is_finite());
        check((0.0..1.0).contains(&p), "forgetting", p, "in [0, 1)")?;
        check(nonneg(qp), "q_plus", qp, "finite and >= 0")?;
        check(nonneg(qm), "q_minus", qm, "finite and >= 0")?;
        check((-1.0..1.0).contains(&r), "set_point", r, "in [-1, 1)")?;
        check(lag >= 1.0, "lag", lag, ">= 1 (the loop delay)")?;
        check(lo > 0.0 && lo.is_finite(), "gain_min", lo, "finite and > 0")?;
        let (hi_ok, g0_ok) = (hi >= lo && hi.is_finite(), (lo..=hi).contains(&g0));
        check(hi_ok, "gain_max", hi, "finite and >= gain_min")?;
        check(g0_ok, "initial_gain", g0, "in [gain_min, gain_max]")
    }
}

/// CLOSE: per-mode integrator gains driven online by the lag-δ autocorrelation of the
/// measurement (see the module documentation). Call [`Controller::reset`] before a run.
#[derive(Clone, Debug)]
pub struct Close {
    config: CloseConfig,
    gains: Vec<f64>,
    n0: Vec<f64>,
    nd: Vec<f64>,
    /// `lag` slots of n_modes past measurements; slot `head` holds m(t − lag).
    history: Vec<f64>,
    head: usize,
    steps: usize,
}

impl Close {
    /// A CLOSE controller (validates the configuration).
    pub fn new(config: CloseConfig) -> Result<Self, ControlError> {
        config.validate()?;
        Ok(Self {
            config,
            gains: Vec::new(),
            n0: Vec::new(),
            nd: Vec::new(),
            history: Vec::new(),
            head: 0,
            steps: 0,
        })
    }
    /// The configuration.
    pub fn config(&self) -> &CloseConfig {
        &self.config
    }
    /// Current normalised autocovariances ρ_k = N_δ/N_0 (0 where N_0 = 0).
    pub fn correlations(&self) -> Vec<f64> {
        self.n0
            .iter()
            .zip(&self.nd)
            .map(|(&n0, &nd)| if n0 > 0.0 { nd / n0 } else { 0.0 })
            .collect()
    }
}

impl Controller for Close {
    fn name(&self) -> String {
        format!(
            "close(r={}, lag={})",
            self.config.set_point, self.config.lag
        )
    }
    fn reset(&mut self, n_modes: usize) -> Result<(), ControlError> {
        self.gains = vec![self.config.initial_gain; n_modes];
        self.n0 = vec![0.0; n_modes];
        self.nd = vec![0.0; n_modes];
        self.history = vec![0.0; n_modes * self.config.lag];
        self.head = 0;
        self.steps = 0;
        Ok(())
    }
    /// Non-finite measurements give a zero increment and leave the estimates untouched.
    fn update(&mut self, m: &[f64], increment: &mut [f64]) -> f64 {
        let c = &self.config;
        let n = self.gains.len();
        let (p, adapt) = (c.forgetting, self.steps >= c.warmup);
        let past = &mut self.history[self.head * n..(self.head + 1) * n];
        increment.fill(0.0);
        for (k, (inc, &mk)) in increment.iter_mut().zip(m).take(n).enumerate() {
            let old = std::mem::replace(&mut past[k], if mk.is_finite() { mk } else { 0.0 });
            let n0 = p * self.n0[k] + (1.0 - p) * mk * mk;
            let nd = p * self.nd[k] + (1.0 - p) * mk * old;
            if !(n0.is_finite() && nd.is_finite()) {
                continue;
            }
            (self.n0[k], self.nd[k]) = (n0, nd);
            if adapt && n0 > 0.0 {
                let x = nd / n0 - c.set_point;
                let q = if x > 0.0 { c.q_plus } else { c.q_minus };
                self.gains[k] = (self.gains[k] * (1.0 + q * x)).clamp(c.gain_min, c.gain_max);
            }
            *inc = self.gains[k] * mk;
        }
        self.head = (self.head + 1) % c.lag;
        self.steps += 1;
        1.0
    }
    fn gains(&self) -> Vec<f64> {
        self.gains.clone()
    }
}

/// Largest stable integrator gain 2·sin(π/(2(2d−1)))/γ for a delay of d frames (d = 1: 2/γ,
/// d = 2: 1/γ). 0 when no positive gain is stable (d = 0, a non-causal loop, or γ ≤ 0).
pub fn max_stable_gain(gamma: f64, delay: usize) -> f64 {
    if delay == 0 || !(gamma > 0.0 && gamma.is_finite()) {
        return 0.0;
    }
    2.0 * (PI / (2.0 * (2 * delay - 1) as f64)).sin() / gamma
}

fn mean_var(x: &[f64]) -> (f64, f64) {
    let n = x.len().max(1) as f64;
    let mean = x.iter().sum::<f64>() / n;
    (mean, x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n)
}

/// Two-sided Welch periodogram of the mean-removed `series`: Hann-windowed segments of
/// `segment` samples (the series length if shorter, or if `segment` is 0) with 50 % overlap.
/// Bin j is at frequency j/L cycles per sample, j = 0..L (L the segment length used; bins
/// above L/2 are the negative frequencies). The result is scaled so that the **mean of the
/// bins equals the series variance** exactly (Parseval: variance = ∫ Φ(f) df over one unit of
/// frequency); the shape is the Welch estimate. Empty series: empty result.
pub fn periodogram(series: &[f64], segment: usize) -> Vec<f64> {
    let n = series.len();
    if n == 0 {
        return Vec::new();
    }
    let l = if segment == 0 { n } else { segment.min(n) };
    let (mean, var) = mean_var(series);
    let window: Vec<f64> = (0..l)
        .map(|t| (PI * t as f64 / l as f64).sin().powi(2))
        .collect();
    let fft = FftPlanner::<f64>::new().plan_fft_forward(l);
    let hop = (l / 2).max(1);
    let mut acc = vec![0.0; l];
    let mut buf = vec![Complex::new(0.0, 0.0); l];
    let mut start = 0;
    while start + l <= n {
        for ((b, &x), &w) in buf.iter_mut().zip(&series[start..start + l]).zip(&window) {
            *b = Complex::new((x - mean) * w, 0.0);
        }
        fft.process(&mut buf);
        for (a, b) in acc.iter_mut().zip(&buf) {
            *a += b.norm_sqr();
        }
        start += hop;
    }
    let total = acc.iter().sum::<f64>() / l as f64;
    if total > 0.0 && total.is_finite() {
        acc.iter().map(|a| a * var / total).collect()
    } else {
        vec![var; l]
    }
}

/// Stationary variance of y(t) = Σ_i a_i·y(t−i) + w(t), var(w) = 1, by Yule–Walker (`a[0]` is
/// a_1). None if singular or the result is not a positive finite number.
fn ar_variance(a: &[f64]) -> Option<f64> {
    let d = a.len();
    let s = d + 1;
    let mut mat = vec![0.0; s * s];
    let mut rhs = vec![0.0; s];
    rhs[0] = 1.0;
    for k in 0..s {
        mat[k * s + k] += 1.0;
        for (i, &ai) in a.iter().enumerate() {
            mat[k * s + k.abs_diff(i + 1)] -= ai;
        }
    }
    for col in 0..s {
        let piv =
            (col..s).max_by(|&x, &y| mat[x * s + col].abs().total_cmp(&mat[y * s + col].abs()))?;
        if mat[piv * s + col].abs() < 1e-300 {
            return None;
        }
        for j in 0..s {
            mat.swap(col * s + j, piv * s + j);
        }
        rhs.swap(col, piv);
        for row in col + 1..s {
            let f = mat[row * s + col] / mat[col * s + col];
            for j in col..s {
                mat[row * s + j] -= f * mat[col * s + j];
            }
            rhs[row] -= f * rhs[col];
        }
    }
    let mut x = vec![0.0; s];
    for row in (0..s).rev() {
        let tail: f64 = (row + 1..s).map(|j| mat[row * s + j] * x[j]).sum();
        x[row] = (rhs[row] - tail) / mat[row * s + row];
    }
    (x[0] >= 0.0 && x[0].is_finite()).then_some(x[0])
}

/// Longest loop delay (frames) [`modelled_residual`] and [`omgi_gain`] model (the noise term
/// solves a (d+1)² system).
pub const MAX_MODEL_DELAY: usize = 64;

/// Mean of |N(f)|² over one unit of frequency (= the noise power gain) of the integrator loop.
/// The noise residual y = N·n obeys y(t) = y(t−1) − γg·y(t−d) + g·n(t−d): an AR(d) process
/// whose variance is exact by Yule–Walker (a frequency grid under-resolves the narrow f = 0
/// peak of |N|² at low gain).
fn noise_gain(gamma: f64, gain: f64, delay: usize) -> Option<f64> {
    let mut a = vec![0.0; delay];
    a[0] += 1.0;
    a[delay - 1] -= gamma * gain;
    ar_variance(&a).map(|v| v * gain * gain)
}

/// Modelled residual variance of one mode under an integrator of gain `gain`:
/// mean_j |E(f_j)|²·Φ_j + noise_var·∫|N(f)|² df, with Φ a two-sided [`periodogram`] of φ
/// (bins f_j = j/len) and z = exp(2πi f). E = (1 − z⁻¹)/(1 − z⁻¹ + γg·z^(−d)) is 0 at f = 0;
/// the noise term (white noise, flat spectrum of mean noise_var) is computed exactly (N → 1/γ
/// at f = 0). Gain 0 gives mean(Φ), the variance of φ. +∞ for an unstable loop (gain < 0,
/// γ·g ≥ [`max_stable_gain`], γ ≤ 0 with gain > 0, or delay 0), and for a delay above
/// [`MAX_MODEL_DELAY`]. An empty `psd` adds nothing.
pub fn modelled_residual(psd: &[f64], noise_var: f64, gamma: f64, gain: f64, delay: usize) -> f64 {
    residual_on(
        psd,
        &unit_circle(psd.len(), delay),
        noise_var,
        gamma,
        gain,
        delay,
    )
}

/// (z⁻¹, z^(−d)) at the periodogram bins.
fn unit_circle(nb: usize, delay: usize) -> Vec<(Complex<f64>, Complex<f64>)> {
    let d = delay.min(MAX_MODEL_DELAY) as u32;
    let z = |j: usize| Complex::from_polar(1.0, -2.0 * PI * j as f64 / nb as f64);
    (0..nb).map(|j| (z(j), z(j).powu(d))).collect()
}

fn residual_on(
    psd: &[f64],
    zs: &[(Complex<f64>, Complex<f64>)],
    noise_var: f64,
    gamma: f64,
    gain: f64,
    delay: usize,
) -> f64 {
    let nb = psd.len().max(1) as f64;
    if gain == 0.0 {
        return psd.iter().sum::<f64>() / nb;
    }
    if !(gain > 0.0 && gain < max_stable_gain(gamma, delay)) || delay > MAX_MODEL_DELAY {
        return f64::INFINITY;
    }
    let gg = gamma * gain;
    let mut dist = 0.0;
    for (&phi, &(zi, zd)) in psd.iter().zip(zs) {
        let num = Complex::new(1.0, 0.0) - zi;
        dist += phi * (num.norm_sqr() / (num + zd * gg).norm_sqr());
    }
    match noise_gain(gamma, gain, delay) {
        Some(ng) => dist / nb + noise_var * ng,
        None => f64::INFINITY,
    }
}

/// The OMGI optimum of one mode.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OmgiMode {
    /// Optimal integrator gain (0: not worth controlling).
    pub gain: f64,
    /// Sensitivity γ used.
    pub gamma: f64,
    /// Measurement-noise variance used.
    pub noise_var: f64,
    /// Variance of the pseudo-open-loop series φ.
    pub open_loop_var: f64,
    /// Modelled residual variance at `gain`.
    pub residual_var: f64,
}

/// OMGI (Gendron & Léna 1994) for one mode: the integrator gain minimising
/// [`modelled_residual`] for the pseudo-open-loop series `pol` (φ), white measurement noise of
/// variance `noise_var` and sensitivity `gamma`, over [0, 0.95·[`max_stable_gain`]]: a 400-point
/// grid, then golden-section refinement between the best point's neighbours.
pub fn omgi_gain(
    pol: &[f64],
    noise_var: f64,
    gamma: f64,
    delay: usize,
    segment: usize,
) -> Result<OmgiMode, ControlError> {
    if pol.is_empty() {
        return Err(ControlError::Data(
            "pseudo-open-loop series is empty".into(),
        ));
    }
    if let Some(i) = pol.iter().position(|v| !v.is_finite()) {
        return Err(ControlError::Data(format!(
            "pol: non-finite value {} at step {i}",
            pol[i]
        )));
    }
    if !(noise_var >= 0.0 && noise_var.is_finite()) {
        return Err(invalid("noise_var", noise_var, "must be finite and >= 0"));
    }
    if !(gamma > 0.0 && gamma.is_finite()) {
        return Err(invalid("gamma", gamma, "must be finite and > 0"));
    }
    if delay == 0 || delay > MAX_MODEL_DELAY {
        let reason = format!("must be in 1..={MAX_MODEL_DELAY} frames");
        return Err(invalid("delay", delay as f64, &reason));
    }
    let psd = periodogram(pol, segment);
    let zs = unit_circle(psd.len(), delay);
    let f = |g: f64| residual_on(&psd, &zs, noise_var, gamma, g, delay);
    let top = 0.95 * max_stable_gain(gamma, delay);
    const N: usize = 400;
    let grid: Vec<f64> = (0..N).map(|i| top * i as f64 / (N - 1) as f64).collect();
    let vals: Vec<f64> = grid.iter().map(|&g| f(g)).collect();
    let best = (0..N)
        .min_by(|&a, &b| vals[a].total_cmp(&vals[b]))
        .unwrap_or(0);
    let (mut gain, mut res) = (grid[best], vals[best]);
    let (mut a, mut b) = (grid[best.saturating_sub(1)], grid[(best + 1).min(N - 1)]);
    let r = (5f64.sqrt() - 1.0) / 2.0;
    let (mut c, mut d) = (b - r * (b - a), a + r * (b - a));
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..60 {
        if fc <= fd {
            (b, d, fd) = (d, c, fc);
            c = b - r * (b - a);
            fc = f(c);
        } else {
            (a, c, fc) = (c, d, fd);
            d = a + r * (b - a);
            fd = f(d);
        }
    }
    for (g, v) in [(c, fc), (d, fd)] {
        if v < res {
            (gain, res) = (g, v);
        }
    }
    Ok(OmgiMode {
        gain,
        gamma,
        noise_var,
        open_loop_var: mean_var(pol).1,
        residual_var: res,
    })
}

/// Modal telemetry of a training run, each `[steps][n_modes]` row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModalTelemetry {
    /// Number of modes.
    pub n_modes: usize,
    /// Pseudo-open-loop (true disturbance) modal coefficients φ_k(t).
    pub pol: Vec<f64>,
    /// True residual e_k(t).
    pub residual: Vec<f64>,
    /// Measurement m_k(t).
    pub measurement: Vec<f64>,
}

/// OMGI gains of every mode from telemetry: γ_k = Σm·e/Σe² (least squares; 1 if Σe² = 0),
/// noise n = m − γ_k·e, noise_var = var(n), then [`omgi_gain`] on φ_k.
pub fn omgi_from_telemetry(
    t: &ModalTelemetry,
    delay: usize,
    segment: usize,
) -> Result<Vec<OmgiMode>, ControlError> {
    let (nm, len) = (t.n_modes, t.pol.len());
    if nm == 0 || len == 0 || !len.is_multiple_of(nm) {
        let msg = format!("telemetry: {len} pol values are not a non-empty multiple of {nm} modes");
        return Err(ControlError::Data(msg));
    }
    for (what, v) in [("residual", &t.residual), ("measurement", &t.measurement)] {
        if v.len() != len {
            let what = format!("telemetry {what}");
            return Err(ControlError::Length {
                what,
                expected: len,
                got: v.len(),
            });
        }
    }
    for (what, v) in [
        ("pol", &t.pol),
        ("residual", &t.residual),
        ("measurement", &t.measurement),
    ] {
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            let (mode, step, x) = (i % nm, i / nm, v[i]);
            let msg = format!("telemetry {what}: non-finite value {x} at mode {mode}, step {step}");
            return Err(ControlError::Data(msg));
        }
    }
    let col = |v: &[f64], k: usize| -> Vec<f64> { v.iter().skip(k).step_by(nm).copied().collect() };
    (0..nm)
        .map(|k| {
            let (phi, e, m) = (col(&t.pol, k), col(&t.residual, k), col(&t.measurement, k));
            let ee: f64 = e.iter().map(|x| x * x).sum();
            let me: f64 = m.iter().zip(&e).map(|(a, b)| a * b).sum();
            let gamma = if ee > 0.0 { me / ee } else { 1.0 };
            let noise: Vec<f64> = m.iter().zip(&e).map(|(a, b)| a - gamma * b).collect();
            if gamma.is_nan() || gamma <= 1e-6 {
                // the measurement does not follow the mode (no sensitivity, or worse): do not
                // control it
                let (_, var) = mean_var(&phi);
                return Ok(OmgiMode {
                    gain: 0.0,
                    gamma,
                    noise_var: mean_var(&noise).1,
                    open_loop_var: var,
                    residual_var: var,
                });
            }
            omgi_gain(&phi, mean_var(&noise).1, gamma, delay, segment)
                .map_err(|e| ControlError::Data(format!("mode {k}: {e}")))
        })
        .collect()
}

#[cfg(test)]
mod tests {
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
