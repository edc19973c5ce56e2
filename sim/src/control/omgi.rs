//! OMGI: optimised modal integrator gains from the pseudo-open-loop disturbance, the noise and
//! the sensitivity of each mode, off line from training telemetry (Gendron & Léna 1994).

use std::f64::consts::PI;

use rustfft::FftPlanner;
use rustfft::num_complex::Complex;
use serde::Deserialize;
use serde::Serialize;

use super::{ControlError, invalid};

/// Largest stable integrator gain 2·sin(π/(2(2d−1)))/γ for a delay of d frames (d = 1: 2/γ,
/// d = 2: 1/γ). 0 when no positive gain is stable (d = 0, a non-causal loop, or γ ≤ 0).
pub fn max_stable_gain(gamma: f64, delay: usize) -> f64 {
    if delay == 0 || !(gamma > 0.0 && gamma.is_finite()) {
        return 0.0;
    }
    2.0 * (PI / (2.0 * (2 * delay - 1) as f64)).sin() / gamma
}

pub(crate) fn mean_var(x: &[f64]) -> (f64, f64) {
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

/// How well a measurement follows one mode ([`mode_quality`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModeQuality {
    /// Sensitivity γ = Σ m·e / Σ e² (1 when Σ e² = 0: a mode the run never moved gives no
    /// evidence against unit sensitivity).
    pub gamma: f64,
    /// Variance of the measurement noise n = m − γ·e.
    pub noise_var: f64,
    /// Variance of the true coefficient e.
    pub signal_var: f64,
}

impl ModeQuality {
    /// The modal SNR γ² Var(e) / Var(m − γe) (0 without sensitivity; +∞ without noise).
    pub fn snr(&self) -> f64 {
        if self.gamma <= 1e-6 {
            0.0
        } else if self.noise_var == 0.0 {
            f64::INFINITY
        } else {
            self.gamma * self.gamma * self.signal_var / self.noise_var
        }
    }

    /// The error of the unbiased-equivalent estimate m/γ, Var(m − γe)/γ² (+∞ without
    /// sensitivity): what the Cramér–Rao bound ([`crate::bounds`]) bounds.
    pub fn referred_error(&self) -> f64 {
        if self.gamma <= 1e-6 {
            f64::INFINITY
        } else {
            self.noise_var / (self.gamma * self.gamma)
        }
    }
}

/// The sensitivity, noise and modal SNR of every mode of a measurement `measurement` against
/// the truth `truth` (both `[steps][n_modes]` row-major): γ as OMGI estimates it
/// ([`omgi_from_telemetry`]). A filter that lowers the error by lowering γ lowers the SNR, and
/// the loop pays for it.
pub fn mode_quality(measurement: &[f64], truth: &[f64], n_modes: usize) -> Vec<ModeQuality> {
    let steps = truth.len().checked_div(n_modes).unwrap_or(0);
    (0..n_modes)
        .map(|k| {
            let e: Vec<f64> = (0..steps).map(|t| truth[t * n_modes + k]).collect();
            let m: Vec<f64> = (0..steps).map(|t| measurement[t * n_modes + k]).collect();
            let ee: f64 = e.iter().map(|x| x * x).sum();
            let me: f64 = m.iter().zip(&e).map(|(a, b)| a * b).sum();
            let gamma = if ee > 0.0 { me / ee } else { 1.0 };
            let noise: Vec<f64> = m.iter().zip(&e).map(|(a, b)| a - gamma * b).collect();
            ModeQuality {
                gamma,
                noise_var: mean_var(&noise).1,
                signal_var: mean_var(&e).1,
            }
        })
        .collect()
}

impl ModalTelemetry {
    /// [`mode_quality`] of the loop's measurement over the steps `from..` (e.g. after the
    /// discarded ones).
    pub fn mode_quality(&self, from: usize) -> Vec<ModeQuality> {
        let n = self.n_modes;
        let start = (from * n).min(self.residual.len());
        let end = self.residual.len().min(self.measurement.len());
        mode_quality(&self.measurement[start..end], &self.residual[start..end], n)
    }
}

/// Check a telemetry record: a non-empty whole number of steps, the three series of one length,
/// every sample finite (errors name the series, mode and step).
pub(crate) fn check_telemetry(t: &ModalTelemetry) -> Result<(), ControlError> {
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
    Ok(())
}

/// OMGI gains of every mode from telemetry: γ_k = Σm·e/Σe² (least squares; 1 if Σe² = 0),
/// noise n = m − γ_k·e, noise_var = var(n), then [`omgi_gain`] on φ_k.
pub fn omgi_from_telemetry(
    t: &ModalTelemetry,
    delay: usize,
    segment: usize,
) -> Result<Vec<OmgiMode>, ControlError> {
    check_telemetry(t)?;
    let nm = t.n_modes;
    let quality = mode_quality(&t.measurement, &t.residual, nm);
    (0..nm)
        .map(|k| {
            let phi: Vec<f64> = t.pol.iter().skip(k).step_by(nm).copied().collect();
            let ModeQuality {
                gamma, noise_var, ..
            } = quality[k];
            if gamma.is_nan() || gamma <= 1e-6 {
                // the measurement does not follow the mode (no sensitivity, or worse): do not
                // control it
                let (_, var) = mean_var(&phi);
                return Ok(OmgiMode {
                    gain: 0.0,
                    gamma,
                    noise_var,
                    open_loop_var: var,
                    residual_var: var,
                });
            }
            omgi_gain(&phi, noise_var, gamma, delay, segment)
                .map_err(|e| ControlError::Data(format!("mode {k}: {e}")))
        })
        .collect()
}

/// Parameters of OMGI from telemetry: the loop delay the gains are optimised for and the
/// periodogram segment of the pseudo-open-loop series.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OmgiParams {
    /// Loop delay in frames (1..=[`MAX_MODEL_DELAY`]).
    pub delay: usize,
    /// Welch segment of the periodogram (samples; 0: the whole series).
    pub segment: usize,
}

/// [`OmgiParams`] checked.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Omgi {
    params: OmgiParams,
}

impl OmgiParams {
    /// Check the delay.
    pub fn check(&self) -> Result<Omgi, ControlError> {
        if self.delay == 0 || self.delay > MAX_MODEL_DELAY {
            return Err(invalid(
                "delay",
                self.delay as f64,
                &format!("must be in 1..={MAX_MODEL_DELAY}"),
            ));
        }
        Ok(Omgi { params: *self })
    }
}

impl Omgi {
    /// The OMGI optimum of every mode of `telemetry` ([`omgi_from_telemetry`]).
    pub fn fit(&self, telemetry: &ModalTelemetry) -> Result<Vec<OmgiMode>, ControlError> {
        omgi_from_telemetry(telemetry, self.params.delay, self.params.segment)
    }
}
